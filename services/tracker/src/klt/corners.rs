//! Shi–Tomasi corners as OpenCV's `goodFeaturesToTrack` finds them
//! (minimum eigenvalue of the 3 × 3-summed structure tensor of 3 × 3
//! Sobel derivatives, a quality threshold relative to the strongest
//! allowed corner, 3 × 3 non-maximum suppression, strongest first, a
//! minimum distance), computed once per frame into buffers the tracker
//! keeps.
//!
//! OpenCV recomputes the eigenvalue image at every call and allocates its
//! temporaries each time; ranked detection calls it twice when the first
//! quality bar lets too few corners through. Here the eigenvalue image is
//! made once and [`MinEigen::select`] may run on it any number of times.
//! Unlike OpenCV's, derivatives are not taken on the image's outermost
//! row and column (they are left zero there): the tracker never detects
//! within `border_px` of the edge, where those would matter.

use opencv::core::Point2f;

/// The minimum-eigenvalue image of the last frame and its buffers.
#[derive(Debug, Default)]
pub(crate) struct MinEigen {
    width: usize,
    height: usize,
    /// Per pixel: dx², dx·dy, dy², summed over 3 × 3 along rows only.
    row_sums: Vec<[f32; 3]>,
    /// The minimum eigenvalue per pixel.
    eig: Vec<f32>,
    /// One row of products, reused.
    products: Vec<[f32; 3]>,
}

impl MinEigen {
    /// Computes the minimum-eigenvalue image of `rows` (`height` rows of
    /// `width` grey pixels each).
    pub(crate) fn compute<'a>(
        &mut self,
        width: usize,
        height: usize,
        rows: impl Fn(usize) -> &'a [u8],
    ) {
        self.width = width;
        self.height = height;
        let n = width * height;
        self.row_sums.clear();
        self.row_sums.resize(n, [0.0; 3]);
        self.eig.clear();
        self.eig.resize(n, 0.0);
        self.products.clear();
        self.products.resize(width, [0.0; 3]);
        if width < 3 || height < 3 {
            return;
        }
        // OpenCV's scale for 8-bit input, 3 × 3 Sobel and a 3 × 3 block:
        // it only changes the eigenvalues' unit, but keeps them comparable
        // with OpenCV's.
        let scale = 1.0f32 / (4.0 * 3.0 * 255.0);
        for y in 1..height - 1 {
            let (a, b, c) = (rows(y - 1), rows(y), rows(y + 1));
            for x in 1..width - 1 {
                let px = |r: &[u8], i: usize| f32::from(r[i]);
                let dx = (px(a, x + 1) - px(a, x - 1))
                    + 2.0 * (px(b, x + 1) - px(b, x - 1))
                    + (px(c, x + 1) - px(c, x - 1));
                let dy = (px(c, x - 1) + 2.0 * px(c, x) + px(c, x + 1))
                    - (px(a, x - 1) + 2.0 * px(a, x) + px(a, x + 1));
                let (dx, dy) = (dx * scale, dy * scale);
                self.products[x] = [dx * dx, dx * dy, dy * dy];
            }
            let out = &mut self.row_sums[y * width + 1..(y + 1) * width - 1];
            for (o, p) in out.iter_mut().zip(self.products.windows(3)) {
                let (l, m, r) = (p[0], p[1], p[2]);
                *o = [l[0] + m[0] + r[0], l[1] + m[1] + r[1], l[2] + m[2] + r[2]];
            }
        }
        for y in 1..height - 1 {
            for x in 1..width - 1 {
                let at = |yy: usize| self.row_sums[yy * width + x];
                let (u, m, d) = (at(y - 1), at(y), at(y + 1));
                let a = (u[0] + m[0] + d[0]) * 0.5;
                let b = u[1] + m[1] + d[1];
                let c = (u[2] + m[2] + d[2]) * 0.5;
                self.eig[y * width + x] = (a + c) - ((a - c) * (a - c) + b * b).sqrt();
            }
        }
    }

    /// Up to `max_corners` corners, strongest first, where `mask` (one
    /// byte per pixel, zero = not here) allows: each at least
    /// `quality` × the strongest allowed eigenvalue, a local maximum of
    /// its 3 × 3 neighbourhood, and at least `min_distance` pixels from
    /// every stronger corner taken.
    pub(crate) fn select(
        &self,
        mask: &[u8],
        max_corners: usize,
        quality: f64,
        min_distance: f64,
    ) -> Vec<Point2f> {
        let (w, h) = (self.width, self.height);
        if w < 3 || h < 3 || mask.len() != w * h || max_corners == 0 {
            return Vec::new();
        }
        let strongest = self
            .eig
            .iter()
            .zip(mask)
            .filter(|(_, &m)| m != 0)
            .map(|(&e, _)| e)
            .fold(0.0f32, f32::max);
        let threshold = (f64::from(strongest) * quality) as f32;
        if strongest <= 0.0 {
            return Vec::new();
        }
        // OpenCV zeroes what is below the bar before the 3 × 3 dilation,
        // so a corner next to a stronger one is suppressed, and one next
        // only to weak pixels is not.
        let kept = |i: usize| {
            let e = self.eig[i];
            if e > threshold {
                e
            } else {
                0.0
            }
        };
        let mut candidates: Vec<(f32, u32, u32)> = Vec::new();
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let i = y * w + x;
                let e = kept(i);
                if e <= 0.0 || mask[i] == 0 {
                    continue;
                }
                let is_max = [
                    i - w - 1,
                    i - w,
                    i - w + 1,
                    i - 1,
                    i + 1,
                    i + w - 1,
                    i + w,
                    i + w + 1,
                ]
                .iter()
                .all(|&j| kept(j) <= e);
                if is_max {
                    candidates.push((e, x as u32, y as u32));
                }
            }
        }
        // Strongest first; position breaks ties so the order does not
        // depend on the sort.
        candidates.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then((a.2, a.1).cmp(&(b.2, b.1))));
        let mut out = Vec::with_capacity(max_corners.min(candidates.len()));
        if min_distance < 1.0 {
            out.extend(
                candidates
                    .iter()
                    .take(max_corners)
                    .map(|&(_, x, y)| Point2f::new(x as f32, y as f32)),
            );
            return out;
        }
        // A grid of cells `min_distance` wide: a corner's rivals are in its
        // cell and the eight around it.
        let cell = min_distance.ceil() as usize;
        let (gw, gh) = (w.div_ceil(cell), h.div_ceil(cell));
        let mut grid: Vec<Vec<(f32, f32)>> = vec![Vec::new(); gw * gh];
        let d2 = (min_distance * min_distance) as f32;
        for &(_, x, y) in &candidates {
            let (gx, gy) = (x as usize / cell, y as usize / cell);
            let (px, py) = (x as f32, y as f32);
            let near = (gy.saturating_sub(1)..=(gy + 1).min(gh - 1)).any(|cy| {
                (gx.saturating_sub(1)..=(gx + 1).min(gw - 1)).any(|cx| {
                    grid[cy * gw + cx].iter().any(|&(qx, qy)| {
                        let (dx, dy) = (px - qx, py - qy);
                        dx * dx + dy * dy < d2
                    })
                })
            });
            if near {
                continue;
            }
            grid[gy * gw + gx].push((px, py));
            out.push(Point2f::new(px, py));
            if out.len() == max_corners {
                break;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Mat, Vector};
    use opencv::imgproc;
    use opencv::prelude::*;

    /// A textured test image: blobs and edges of several strengths.
    fn image(w: usize, h: usize) -> Vec<u8> {
        let mut px = vec![0u8; w * h];
        let mut state = 0x2545_f491_u32;
        for (i, p) in px.iter_mut().enumerate() {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let checks = if ((x / 9.0) as i32 + (y / 7.0) as i32) % 2 == 0 {
                60.0
            } else {
                0.0
            };
            let wave = 40.0 * ((x * 0.21).sin() * (y * 0.17).cos());
            *p = (100.0 + checks + wave + (state % 9) as f32).clamp(0.0, 255.0) as u8;
        }
        px
    }

    #[test]
    fn the_corners_are_opencvs() {
        let (w, h) = (97usize, 73usize);
        let px = image(w, h);
        let mut mask = vec![255u8; w * h];
        // A border as the tracker's, and a hole.
        for y in 0..h {
            for x in 0..w {
                if x < 5
                    || y < 5
                    || x >= w - 5
                    || y >= h - 5
                    || (40..55).contains(&x) && (30..40).contains(&y)
                {
                    mask[y * w + x] = 0;
                }
            }
        }
        let mut eig = MinEigen::default();
        eig.compute(w, h, |y| &px[y * w..(y + 1) * w]);
        for (max, quality, distance) in [(60, 0.01, 10.0), (200, 0.001, 5.0), (15, 0.3, 0.0)] {
            let ours = eig.select(&mask, max, quality, distance);
            let image = Mat::new_rows_cols_with_data(h as i32, w as i32, &px).expect("image");
            let m = Mat::new_rows_cols_with_data(h as i32, w as i32, &mask).expect("mask");
            let mut theirs = Vector::<Point2f>::new();
            imgproc::good_features_to_track(
                &image,
                &mut theirs,
                max as i32,
                quality,
                distance,
                &m,
                3,
                false,
                0.04,
            )
            .expect("opencv");
            let theirs: Vec<Point2f> = theirs.to_vec();
            // The same corners; float rounding may swap two of nearly
            // equal strength, so compare as sets, with a little slack.
            let missing = theirs
                .iter()
                .filter(|p| {
                    !ours
                        .iter()
                        .any(|q| (p.x - q.x).abs() < 0.5 && (p.y - q.y).abs() < 0.5)
                })
                .count();
            assert!(
                ours.len().abs_diff(theirs.len()) <= 1 && missing * 20 <= theirs.len().max(1),
                "max {max}, quality {quality}: {} ours, {} OpenCV's, {missing} of theirs missing",
                ours.len(),
                theirs.len()
            );
            assert!(ours
                .iter()
                .all(|p| mask[p.y as usize * w + p.x as usize] != 0));
        }
    }

    #[test]
    fn a_flat_or_tiny_image_has_no_corners() {
        let mut eig = MinEigen::default();
        let flat = vec![128u8; 40 * 30];
        eig.compute(40, 30, |y| &flat[y * 40..(y + 1) * 40]);
        assert!(eig.select(&[255; 1200], 50, 0.01, 5.0).is_empty());
        let tiny = [1u8, 2, 3, 4];
        eig.compute(2, 2, |y| &tiny[y * 2..(y + 1) * 2]);
        assert!(eig.select(&[255; 4], 50, 0.01, 5.0).is_empty());
        // A mask of the wrong size selects nothing rather than panicking.
        let px = image(40, 30);
        eig.compute(40, 30, |y| &px[y * 40..(y + 1) * 40]);
        assert!(eig.select(&[255; 10], 50, 0.01, 5.0).is_empty());
    }
}
