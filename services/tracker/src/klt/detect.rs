//! Stages 6 and 7 of a frame: tracks that converged onto one another
//! merged, then new corners detected where the grid's cells lack
//! features (see the module above for the order of the stages).

use super::*;

impl KltTracker {
    /// Stage 6a: drops tracks that converged onto an older one.
    pub(super) fn merge_close_tracks(&mut self) -> Result<()> {
        let r = self.config.min_distance_px as f32 * 0.5;
        let r2 = r * r;
        let mut order: Vec<usize> = (0..self.tracks.len()).collect();
        // Oldest first; ids break ties so the result does not depend on
        // the sort's stability.
        order.sort_by_key(|&i| (std::cmp::Reverse(self.tracks[i].age), self.tracks[i].id));
        let mut keep = vec![true; self.tracks.len()];
        let mut kept_points: Vec<Point2f> = Vec::with_capacity(order.len());
        for &i in &order {
            let p = self.points.get(i)?;
            let close = kept_points.iter().any(|q| {
                let (dx, dy) = (p.x - q.x, p.y - q.y);
                dx * dx + dy * dy < r2
            });
            if close {
                keep[i] = false;
                self.stats.merged += 1;
            } else {
                kept_points.push(p);
            }
        }
        if keep.iter().all(|&k| k) {
            return Ok(());
        }
        let mut tracks = Vec::with_capacity(self.tracks.len());
        let mut points = Vector::<Point2f>::with_capacity(self.tracks.len());
        for (i, k) in keep.iter().enumerate() {
            if *k {
                tracks.push(self.tracks[i]);
                points.push(self.points.get(i)?);
            }
        }
        self.tracks = tracks;
        self.points = points;
        Ok(())
    }

    fn cell_of(&self, p: Point2f) -> usize {
        let (w, h) = (self.work_width, self.work_height);
        let cx = ((p.x.max(0.0) as u32 * self.config.grid_cols) / w).min(self.config.grid_cols - 1);
        let cy = ((p.y.max(0.0) as u32 * self.config.grid_rows) / h).min(self.config.grid_rows - 1);
        (cy * self.config.grid_cols + cx) as usize
    }

    fn cell_rect(&self, cell: usize) -> Rect {
        let (w, h) = (self.work_width, self.work_height);
        let (cols, rows) = (self.config.grid_cols, self.config.grid_rows);
        let (cx, cy) = (cell as u32 % cols, cell as u32 / cols);
        let (x0, x1) = (cx * w / cols, (cx + 1) * w / cols);
        let (y0, y1) = (cy * h / rows, (cy + 1) * h / rows);
        Rect::new(x0 as i32, y0 as i32, (x1 - x0) as i32, (y1 - y0) as i32)
    }

    /// Clears a disc of radius `min_distance_px` round `p` in the
    /// detection mask, so no new feature starts next to an existing one.
    /// A new track at `p` (tracked image): `false`, and none, where the
    /// lens model has no ray for it.
    fn start_track(&mut self, p: Point2f) -> bool {
        let Some(n) = self.intrinsics.pixel_to_normalized(self.tracked_to_full(p)) else {
            return false;
        };
        self.tracks.push(Track {
            id: self.next_id,
            age: 0,
            normalized: n,
        });
        self.next_id += 1;
        self.points.push(p);
        self.stats.detected += 1;
        true
    }

    fn block_disc(&mut self, p: Point2f) {
        let (w, h) = (self.work_width as i64, self.work_height as i64);
        let r = self.config.min_distance_px;
        let ri = r.ceil() as i64;
        let (cx, cy) = (p.x.round() as i64, p.y.round() as i64);
        for y in (cy - ri).max(0)..=(cy + ri).min(h - 1) {
            let dy = (y - cy) as f64;
            // One run of the row per disc row, not a test per pixel.
            let half = (r * r - dy * dy).max(0.0).sqrt().floor() as i64;
            let (x0, x1) = ((cx - half).max(0), (cx + half).min(w - 1));
            if x0 <= x1 {
                let row = (y * w) as usize;
                self.detect_mask[row + x0 as usize..=row + x1 as usize].fill(0);
            }
        }
    }

    /// Stage 6b: detects new features in under-populated cells.
    pub(super) fn detect(&mut self, image: &Mat) -> Result<()> {
        let target = self.config.target_features;
        if self.tracks.len() >= target
            || (self.tracks.len() as f64) >= self.config.detect_below_fraction * target as f64
        {
            return Ok(());
        }
        let frame = self.stats.frames;
        let cells = self.cell_retry_at.len();
        let quota = target.div_ceil(cells);
        let mut counts = vec![0usize; cells];
        for i in 0..self.points.len() {
            counts[self.cell_of(self.points.get(i)?)] += 1;
        }
        let mut wanted: Vec<(usize, usize)> = (0..cells)
            .filter(|&c| counts[c] < quota && self.cell_retry_at[c] <= frame)
            .map(|c| (c, quota - counts[c]))
            .collect();
        if self.config.detection == Detection::Ranked {
            return self.detect_ranked(image, &counts, quota);
        }
        if wanted.is_empty() {
            return Ok(());
        }
        // Emptiest cells first, so that when the global target is reached
        // part-way the features went where they were missing most.
        wanted.sort_by_key(|&(c, n)| (std::cmp::Reverse(n), c));

        self.detect_mask.clone_from(&self.static_mask);
        // Only tracks that can reach into a cell searched now matter.
        let reach = self.config.min_distance_px as f32 + 1.0;
        let rects: Vec<Rect> = wanted.iter().map(|&(c, _)| self.cell_rect(c)).collect();
        for i in 0..self.points.len() {
            let p = self.points.get(i)?;
            let near = rects.iter().any(|r| {
                p.x >= r.x as f32 - reach
                    && p.y >= r.y as f32 - reach
                    && p.x <= (r.x + r.width) as f32 + reach
                    && p.y <= (r.y + r.height) as f32 + reach
            });
            if near {
                self.block_disc(p);
            }
        }
        let (w, h) = (self.work_width as i32, self.work_height as i32);
        let mut corners = Vector::<Point2f>::new();
        for (cell, n) in wanted {
            let room = target.saturating_sub(self.tracks.len());
            if room == 0 {
                break;
            }
            let rect = self.cell_rect(cell);
            {
                let mask = Mat::new_rows_cols_with_data(h, w, &self.detect_mask)?;
                let mask_roi = mask.roi(rect)?;
                let image_roi = image.roi(rect)?;
                corners.clear();
                imgproc::good_features_to_track(
                    &image_roi,
                    &mut corners,
                    n.min(room) as i32,
                    self.config.quality_level,
                    self.config.min_distance_px,
                    &mask_roi,
                    self.config.block_size,
                    false,
                    0.04,
                )?;
            }
            if corners.is_empty() {
                self.cell_retry_at[cell] = frame + self.config.empty_cell_backoff_frames as u64;
                continue;
            }
            for c in corners.iter() {
                let p = Point2f::new(c.x + rect.x as f32, c.y + rect.y as f32);
                if !self.start_track(p) {
                    continue;
                }
                // Later cells must keep their distance from these too.
                self.block_disc(p);
            }
        }
        Ok(())
    }

    /// Stage 6b with [`Detection::Ranked`]: one `goodFeaturesToTrack` over
    /// the whole image, then the cells' shares, then the rest.
    fn detect_ranked(&mut self, image: &Mat, counts: &[usize], quota: usize) -> Result<()> {
        let target = self.config.target_features;
        let room = target.saturating_sub(self.tracks.len());
        self.detect_mask.clone_from(&self.static_mask);
        for i in 0..self.points.len() {
            let p = self.points.get(i)?;
            self.block_disc(p);
        }
        let (w, h) = (self.work_width as usize, self.work_height as usize);
        if self.config.block_size == 3 {
            let rows = (0..h)
                .map(|y| image.at_row::<u8>(y as i32))
                .collect::<std::result::Result<Vec<&[u8]>, _>>()?;
            self.min_eigen.compute(w, h, |y| rows[y]);
        }
        let mut corners = Vec::new();
        // The quality level is relative to the strongest corner OpenCV
        // sees, and it sees only the unmasked image: on a first frame the
        // strongest corners of all set the bar, later the strongest left
        // untracked. So when too few pass, the bar is lowered once, for
        // this pass only.
        for quality in [self.config.quality_level, 0.1 * self.config.quality_level] {
            // More candidates than room, so each cell's share can be
            // picked from them before the strongest elsewhere.
            corners = if self.config.block_size == 3 {
                self.min_eigen.select(
                    &self.detect_mask,
                    room * 3,
                    quality,
                    self.config.min_distance_px,
                )
            } else {
                let mask = Mat::new_rows_cols_with_data(h as i32, w as i32, &self.detect_mask)?;
                let mut found = Vector::<Point2f>::new();
                imgproc::good_features_to_track(
                    image,
                    &mut found,
                    (room * 3) as i32,
                    quality,
                    self.config.min_distance_px,
                    &mask,
                    self.config.block_size,
                    false,
                    0.04,
                )?;
                found.to_vec()
            };
            if (self.tracks.len() + corners.len()) * 4 >= target * 3 {
                break;
            }
        }
        // `goodFeaturesToTrack` returns the strongest first.
        let mut taken = vec![false; corners.len()];
        let mut counts = counts.to_vec();
        let mut chosen = Vec::with_capacity(room);
        for (i, &c) in corners.iter().enumerate() {
            if chosen.len() == room {
                break;
            }
            let cell = self.cell_of(c);
            if counts[cell] < quota {
                counts[cell] += 1;
                taken[i] = true;
                chosen.push(c);
            }
        }
        for (i, &c) in corners.iter().enumerate() {
            if chosen.len() == room {
                break;
            }
            if !taken[i] {
                chosen.push(c);
            }
        }
        for p in chosen {
            self.start_track(p);
        }
        Ok(())
    }
}
