//! Camera intrinsics and the lens models they name.
//!
//! The models are the ones EuRoC and Kalibr write: `pinhole` projection with
//! `radial-tangential` (OpenCV's k1, k2, p1, p2) or `equidistant` (OpenCV's
//! fisheye k1..k4) distortion. The functions here define what the parameters
//! mean, so that the simulator, the tracker and the dataset tools agree.

use serde::{Deserialize, Serialize};

/// Lens distortion, applied to normalised coordinates before the pinhole
/// intrinsics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
// Not `non_exhaustive`: a new model is a schema change (SCHEMA_VERSION),
// and every match on it must be revisited.
pub enum Distortion {
    /// An ideal pinhole.
    None,
    /// Radial-tangential (Brown–Conrady, OpenCV's first four coefficients).
    RadTan {
        /// r² coefficient.
        k1: f64,
        /// r⁴ coefficient.
        k2: f64,
        /// First tangential coefficient.
        p1: f64,
        /// Second tangential coefficient.
        p2: f64,
    },
    /// Equidistant fisheye (Kannala–Brandt, OpenCV `fisheye`).
    Equidistant {
        /// θ³ coefficient.
        k1: f64,
        /// θ⁵ coefficient.
        k2: f64,
        /// θ⁷ coefficient.
        k3: f64,
        /// θ⁹ coefficient.
        k4: f64,
    },
}

/// A camera's intrinsic calibration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
}

/// Iterations allowed when inverting the distortion. Real lenses converge
/// in under ten; the cap only bounds a pathological input.
const UNDISTORT_ITERATIONS: usize = 30;

impl Distortion {
    /// Distorts normalised coordinates `(x, y)`.
    pub fn distort(&self, p: [f64; 2]) -> [f64; 2] {
        self.distort_with_jacobian(p).0
    }

    /// Distorts `(x, y)` and returns the 2×2 Jacobian `∂(xd, yd)/∂(x, y)`,
    /// row-major.
    pub fn distort_with_jacobian(&self, p: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
        let [x, y] = p;
        match *self {
            Distortion::None => (p, [[1.0, 0.0], [0.0, 1.0]]),
            Distortion::RadTan { k1, k2, p1, p2 } => {
                let r2 = x * x + y * y;
                let radial = 1.0 + k1 * r2 + k2 * r2 * r2;
                let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                // d radial / dx = (k1 + 2 k2 r2) * 2x
                let dr = k1 + 2.0 * k2 * r2;
                let j00 = radial + x * dr * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
                let j01 = x * dr * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
                let j10 = y * dr * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
                let j11 = radial + y * dr * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
                ([xd, yd], [[j00, j01], [j10, j11]])
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-12 {
                    return (p, [[1.0, 0.0], [0.0, 1.0]]);
                }
                let th = r.atan();
                let t2 = th * th;
                let poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
                let thd = th * poly;
                let s = thd / r;
                // d thd / d th, then d th / d r = 1 / (1 + r²)
                let dthd =
                    1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
                let ds_dr = (dthd / (1.0 + r * r) - s) / r;
                let (ux, uy) = (x / r, y / r);
                (
                    [x * s, y * s],
                    [
                        [s + x * ds_dr * ux, x * ds_dr * uy],
                        [y * ds_dr * ux, s + y * ds_dr * uy],
                    ],
                )
            }
        }
    }

    /// Inverts [`Distortion::distort`] by Gauss–Newton from the distorted
    /// point. Returns `None` when it does not converge (a point outside the
    /// region where the model is invertible).
    pub fn undistort(&self, pd: [f64; 2]) -> Option<[f64; 2]> {
        if !(pd[0].is_finite() && pd[1].is_finite()) {
            return None;
        }
        if let Distortion::None = self {
            return Some(pd);
        }
        let mut p = pd;
        for _ in 0..UNDISTORT_ITERATIONS {
            let (d, j) = self.distort_with_jacobian(p);
            let (ex, ey) = (pd[0] - d[0], pd[1] - d[1]);
            if ex * ex + ey * ey < 1e-24 {
                return Some(p);
            }
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.abs() < 1e-12 || !det.is_finite() {
                return None;
            }
            p[0] += (j[1][1] * ex - j[0][1] * ey) / det;
            p[1] += (-j[1][0] * ex + j[0][0] * ey) / det;
        }
        let d = self.distort(p);
        let err = ((pd[0] - d[0]).powi(2) + (pd[1] - d[1]).powi(2)).sqrt();
        (err < 1e-9).then_some(p)
    }
}

impl CameraIntrinsics {
    /// Projects a point in camera coordinates to raw pixels; `None` behind
    /// the camera.
    pub fn project(&self, p_camera: [f64; 3]) -> Option<[f64; 2]> {
        if p_camera[2] <= 1e-9 || !p_camera.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(self.normalized_to_pixel([p_camera[0] / p_camera[2], p_camera[1] / p_camera[2]]))
    }

    /// Normalised (undistorted) coordinates to raw pixels.
    pub fn normalized_to_pixel(&self, n: [f64; 2]) -> [f64; 2] {
        let d = self.distortion.distort(n);
        [self.fx * d[0] + self.cx, self.fy * d[1] + self.cy]
    }

    /// Raw pixels to normalised (undistorted) coordinates; `None` where the
    /// distortion cannot be inverted.
    pub fn pixel_to_normalized(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        self.distortion
            .undistort([(px[0] - self.cx) / self.fx, (px[1] - self.cy) / self.fy])
    }

    /// Whether a pixel lies inside the image (pixel centres at integers,
    /// the image spanning `[-0.5, width - 0.5)`).
    pub fn contains(&self, px: [f64; 2]) -> bool {
        px[0] >= -0.5
            && px[1] >= -0.5
            && px[0] < self.width as f64 - 0.5
            && px[1] < self.height as f64 - 0.5
    }

    /// The EuRoC V1_01 cam0 calibration, the default camera of the
    /// simulator.
    pub fn euroc_cam0() -> CameraIntrinsics {
        CameraIntrinsics {
            width: 752,
            height: 480,
            fx: 458.654,
            fy: 457.296,
            cx: 367.215,
            cy: 248.375,
            distortion: Distortion::RadTan {
                k1: -0.28340811,
                k2: 0.07395907,
                p1: 0.00019359,
                p2: 1.76187114e-05,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn models() -> Vec<Distortion> {
        vec![
            Distortion::None,
            Distortion::RadTan {
                k1: -0.28340811,
                k2: 0.07395907,
                p1: 0.00019359,
                p2: 1.76187114e-05,
            },
            Distortion::Equidistant {
                k1: -0.0139,
                k2: 0.0207,
                k3: -0.0118,
                k4: 0.0023,
            },
        ]
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        for m in models() {
            for i in -10..=10 {
                for j in -10..=10 {
                    let p = [i as f64 * 0.06, j as f64 * 0.04];
                    let back = m.undistort(m.distort(p)).expect("converges");
                    assert!(
                        (back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9,
                        "{m:?} at {p:?}: {back:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn distortion_jacobian_matches_finite_differences() {
        let h = 1e-7;
        for m in models() {
            for p in [[0.3, -0.2], [-0.5, 0.35], [0.01, 0.02]] {
                let (_, j) = m.distort_with_jacobian(p);
                for c in 0..2 {
                    let mut a = p;
                    let mut b = p;
                    a[c] += h;
                    b[c] -= h;
                    let (da, db) = (m.distort(a), m.distort(b));
                    for r in 0..2 {
                        let fd = (da[r] - db[r]) / (2.0 * h);
                        assert!((fd - j[r][c]).abs() < 1e-6, "{m:?} {p:?} J[{r}][{c}]");
                    }
                }
            }
        }
    }

    #[test]
    fn pixel_round_trip_on_the_euroc_camera() {
        let k = CameraIntrinsics::euroc_cam0();
        for px in [[10.0, 10.0], [376.0, 240.0], [740.0, 470.0]] {
            let n = k.pixel_to_normalized(px).expect("inside the image");
            let back = k.normalized_to_pixel(n);
            assert!((back[0] - px[0]).abs() < 1e-6 && (back[1] - px[1]).abs() < 1e-6);
        }
    }
}
