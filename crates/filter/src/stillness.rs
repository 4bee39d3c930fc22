//! Is the body standing still? The images and the IMU both have to say so.
//!
//! At a standstill nothing measures the velocity directly: the IMU gives
//! its derivative, and the camera gives the translation only over the
//! depth of points that, at the start, are known to a factor of a few. A
//! common shift of the bearings can then be explained by a rotation or by
//! a translation, and in the first fraction of a second each camera update
//! moved the estimate along that ambiguity while σ shrank (the worst
//! position NEES of the simulated runs came from there). Knowing that the
//! body does not move closes it: a zero-velocity update, as OpenVINS and
//! most ground-vehicle VIO make.
//!
//! A false detection is worse than a missed one (it tells the filter, with
//! confidence, a velocity that is wrong), so both tests are conservative:
//!
//! - **Images.** Since a reference frame, the tracks' displacements must be
//!   what the pixel noise alone gives. A common shift (translation across
//!   the view, rotation) moves their median; a divergence (translation
//!   along it) moves their spread. The statistic is the lower quartile of
//!   `|z − z_ref|² / 2σ²`, which is χ²₂ when nothing moves (quartile
//!   0.58); a low quantile, so that outlier tracks (a fifth of them and
//!   more) do not make a still body look moving. The reference is kept as long as the
//!   test passes: the longer the window, the slower a creep it catches.
//! - **IMU.** The mean of the readings of the last 0.2 s must not have
//!   left that of the window before it, in units of the window's own
//!   spread: a smooth start from rest shows there first, long before the
//!   images see it, and a camera whose images froze cannot vouch for a
//!   body that moves. The spread itself is only bounded loosely (a
//!   vehicle's vibration at rest is many times the datasheet's noise).
//!
//! Neither test alone would do: at constant velocity the IMU reads as if
//! still, and far-away points barely move in the image.

use nalgebra::{Vector2, Vector3};
use std::collections::HashMap;

/// What makes a standstill, and when it is believed.
#[derive(Clone, Debug)]
pub struct StillnessConfig {
    /// How long both tests must have passed before the body counts as
    /// still, s.
    pub min_window_s: f64,
    /// Tracks the image test needs, seen in the reference and now.
    pub min_tracks: usize,
    /// The spread of the IMU readings may reach this many times their
    /// white noise (see `FilterConfig::stillness_imu_noise_factor`).
    pub imu_noise_factor: f64,
    /// Gyroscope white noise per sample, rad/s (density × √rate).
    pub gyro_sigma: f64,
    /// Accelerometer white noise per sample, m/s².
    pub accel_sigma: f64,
}

/// How many frame intervals make the "recent" part of the IMU window:
/// 0.2 s at 20 Hz. Longer averages see a slower start (the circle's
/// speed-up from rest grows its acceleration as t²); shorter ones see a
/// sudden one a frame earlier.
const RECENT_FRAMES: usize = 4;

/// Running sums of one 3-axis signal over the window, and of its samples
/// in each of the last few frame intervals.
#[derive(Clone, Debug, Default)]
struct Spread {
    n: u64,
    sum: Vector3<f64>,
    sum_sq: Vector3<f64>,
    /// Count and sum per frame interval, oldest first; the last is the
    /// interval still being filled.
    recent: std::collections::VecDeque<(u64, Vector3<f64>)>,
}

impl Spread {
    fn add(&mut self, x: &Vector3<f64>) {
        self.n += 1;
        self.sum += x;
        self.sum_sq += x.component_mul(x);
        if self.recent.is_empty() {
            self.recent.push_back((0, Vector3::zeros()));
        }
        if let Some(last) = self.recent.back_mut() {
            last.0 += 1;
            last.1 += x;
        }
    }

    /// Mean over the axes of the sample variance.
    fn variance(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let var = (self.sum_sq - mean.component_mul(&mean) * n) / (n - 1.0);
        var.sum() / 3.0
    }

    /// χ²₃ of the change of the mean between the last few frame intervals
    /// and the rest of the window, in units of the window's own spread:
    /// zero until both parts have samples.
    fn change(&self) -> f64 {
        let (nr, sr) = self
            .recent
            .iter()
            .fold((0u64, Vector3::zeros()), |(n, s), (m, x)| (n + m, s + x));
        let earlier = self.n - nr;
        let var = self.variance();
        if earlier < 2 || nr == 0 || var <= 0.0 {
            return 0.0;
        }
        let (nr_f, ne) = (nr as f64, earlier as f64);
        let d = sr / nr_f - (self.sum - sr) / ne;
        d.norm_squared() / (var * (1.0 / nr_f + 1.0 / ne))
    }

    fn next_frame(&mut self) {
        self.recent.push_back((0, Vector3::zeros()));
        while self.recent.len() > RECENT_FRAMES {
            self.recent.pop_front();
        }
    }
}

/// The 99.9 % point of χ²₃.
pub(crate) const CHI2_3_999: f64 = 16.27;

/// The detector: feed it every IMU sample and the frames of one camera.
#[derive(Clone, Debug)]
pub struct Stillness {
    cfg: StillnessConfig,
    reference_ns: Option<i64>,
    /// Each track's normalised coordinates when it was first seen since
    /// the reference.
    reference: HashMap<u64, Vector2<f64>>,
    gyro: Spread,
    accel: Spread,
    still: bool,
    /// See [`Stillness::is_quiet`].
    quiet: bool,
    /// The image statistic of the last frame (see [`Stillness::last_statistic`]).
    last_statistic: f64,
}

/// The lower quartile of χ²₂, `−2 ln(3/4)`.
const CHI2_2_QUARTILE: f64 = 0.575_364_145;

impl Stillness {
    /// A detector that has seen nothing: not still.
    pub fn new(cfg: StillnessConfig) -> Stillness {
        Stillness {
            cfg,
            reference_ns: None,
            reference: HashMap::new(),
            gyro: Spread::default(),
            accel: Spread::default(),
            still: false,
            quiet: false,
            last_statistic: 0.0,
        }
    }

    /// One IMU sample (rad/s, m/s²).
    pub fn imu(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>) {
        if self.reference_ns.is_some() {
            self.gyro.add(gyro);
            self.accel.add(accel);
        }
    }

    /// One frame of the camera: its tracks' normalised coordinates and the
    /// camera's pixel noise in normalised units. Returns whether the body
    /// is still now.
    pub fn frame(&mut self, stamp_ns: i64, features: &[(u64, Vector2<f64>)], sigma_n: f64) -> bool {
        let still = self.test(stamp_ns, features, sigma_n);
        self.gyro.next_frame();
        self.accel.next_frame();
        if still.is_none() {
            self.restart(stamp_ns, features);
        } else {
            for (id, z) in features {
                self.reference.entry(*id).or_insert(*z);
            }
            // Tracks that ended leave the reference (a set: this runs at
            // every frame, with a hundred and more tracks).
            let now: std::collections::HashSet<u64> = features.iter().map(|(id, _)| *id).collect();
            self.reference.retain(|id, _| now.contains(id));
        }
        self.quiet = still.is_some();
        self.still = still.unwrap_or(false);
        self.still
    }

    /// `None`: moving (or cannot tell), start a new window. `Some(still)`:
    /// nothing moved since the reference; still once the window is long
    /// enough.
    fn test(
        &mut self,
        stamp_ns: i64,
        features: &[(u64, Vector2<f64>)],
        sigma_n: f64,
    ) -> Option<bool> {
        let t0 = self.reference_ns?;
        let mut d2: Vec<f64> = features
            .iter()
            .filter_map(|(id, z)| self.reference.get(id).map(|r| (z - r).norm_squared()))
            .collect();
        if d2.len() < self.cfg.min_tracks.max(1) || sigma_n <= 0.0 {
            return None;
        }
        let n = d2.len() as f64;
        let quarter = d2.len() / 4;
        let (_, low, _) = d2.select_nth_unstable_by(quarter, f64::total_cmp);
        let statistic = *low / (2.0 * sigma_n * sigma_n);
        self.last_statistic = statistic;
        // The sample quartile of χ²₂ has σ ≈ √(q(1−q)/N) / f(x_q)
        // = 1.155/√N (the density there is 3/8); allow four of them, the
        // small-sample distribution having a long right tail.
        let bound = CHI2_2_QUARTILE + 4.0 * 1.155 / n.sqrt();
        if statistic > bound {
            return None;
        }
        let f2 = self.cfg.imu_noise_factor.powi(2);
        if self.gyro.variance() > f2 * self.cfg.gyro_sigma.powi(2)
            || self.accel.variance() > f2 * self.cfg.accel_sigma.powi(2)
        {
            return None;
        }
        // A body that starts moving smoothly from rest (continuous jerk)
        // spreads the readings of a window little, but the mean of the
        // last readings leaves that of the ones before at once.
        if self.gyro.change() > CHI2_3_999 || self.accel.change() > CHI2_3_999 {
            return None;
        }
        Some((stamp_ns - t0) as f64 * 1e-9 >= self.cfg.min_window_s)
    }

    /// A tick of the IMU alone, for when no images come (an inertial-only
    /// run): the IMU test, at the frames' pace, without the image test.
    /// Weaker (constant velocity passes it), so the caller uses it only
    /// where there is nothing else. Returns whether the body is still now.
    pub fn imu_only(&mut self, stamp_ns: i64) -> bool {
        let still = self.reference_ns.and_then(|t0| {
            let f2 = self.cfg.imu_noise_factor.powi(2);
            let quiet = self.gyro.variance() <= f2 * self.cfg.gyro_sigma.powi(2)
                && self.accel.variance() <= f2 * self.cfg.accel_sigma.powi(2)
                && self.gyro.change() <= CHI2_3_999
                && self.accel.change() <= CHI2_3_999;
            quiet.then(|| (stamp_ns - t0) as f64 * 1e-9 >= self.cfg.min_window_s)
        });
        self.gyro.next_frame();
        self.accel.next_frame();
        if still.is_none() {
            self.restart(stamp_ns, &[]);
        }
        self.still = still.unwrap_or(false);
        self.still
    }

    fn restart(&mut self, stamp_ns: i64, features: &[(u64, Vector2<f64>)]) {
        self.reference_ns = Some(stamp_ns);
        self.reference = features.iter().copied().collect();
        self.gyro = Spread::default();
        self.accel = Spread::default();
    }

    /// Whether the last frame found the body still.
    pub fn is_still(&self) -> bool {
        self.still
    }

    /// Whether nothing in the images or the IMU has moved since the
    /// detector's window began: still, or not long enough to tell yet.
    pub fn is_quiet(&self) -> bool {
        self.quiet
    }

    /// The image statistic of the last tested frame: the lower quartile
    /// of `|z − z_ref|² / 2σ²`, about 0.58 when nothing moves.
    pub fn last_statistic(&self) -> f64 {
        self.last_statistic
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIGMA: f64 = 0.7 / 458.0;

    fn cfg() -> StillnessConfig {
        StillnessConfig {
            min_window_s: 0.5,
            min_tracks: 10,
            imu_noise_factor: 60.0,
            gyro_sigma: 1.7e-4 * 200f64.sqrt(),
            accel_sigma: 2.0e-3 * 200f64.sqrt(),
        }
    }

    /// A seeded Gaussian (Box–Muller on a splitmix stream).
    struct Gauss(u64);
    impl Gauss {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let u = self.uniform().max(1e-300);
            let v = self.uniform();
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    /// Runs `seconds` of a camera at 20 Hz looking at 40 points at depth
    /// `depth` (a grid in the view) while the body translates at `v`
    /// (camera frame) and the IMU reads `imu_sigma`× its noise, plus from
    /// 1 s on an acceleration `accel(t − 1)` m/s² (too little, at first,
    /// to move the images); returns for each frame whether it was found
    /// still.
    fn run_with(
        v: Vector3<f64>,
        depth: f64,
        imu_sigma: f64,
        outliers: usize,
        accel: fn(f64) -> f64,
        seed: u64,
    ) -> Vec<bool> {
        let c = cfg();
        let mut g = Gauss(seed);
        let mut s = Stillness::new(c.clone());
        let points: Vec<Vector3<f64>> = (0..40)
            .map(|i| {
                let (x, y) = ((i % 8) as f64 / 7.0 - 0.5, (i / 8) as f64 / 4.0 - 0.5);
                Vector3::new(x * depth, y * depth * 0.6, depth)
            })
            .collect();
        let mut out = Vec::new();
        for f in 0..40 {
            let t = f as f64 * 0.05;
            for i in 0..10 {
                let n = |g: &mut Gauss| Vector3::new(g.next(), g.next(), g.next());
                let ti = t - 0.05 + 0.005 * (i + 1) as f64;
                let ramp = Vector3::new(if ti > 1.0 { accel(ti - 1.0) } else { 0.0 }, 0.0, 0.0);
                s.imu(
                    &(n(&mut g) * c.gyro_sigma * imu_sigma),
                    &(Vector3::new(0.0, 0.0, 9.81) + ramp + n(&mut g) * c.accel_sigma * imu_sigma),
                );
            }
            let feats: Vec<(u64, Vector2<f64>)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let q = p - v * t;
                    let mut z = Vector2::new(q.x / q.z, q.y / q.z)
                        + Vector2::new(g.next(), g.next()) * SIGMA;
                    if i < outliers {
                        // A gross outlier: anywhere in the view.
                        z = Vector2::new(g.uniform() - 0.5, g.uniform() - 0.5);
                    }
                    (i as u64, z)
                })
                .collect();
            out.push(s.frame((t * 1e9) as i64, &feats, SIGMA));
        }
        out
    }

    fn run(v: Vector3<f64>, depth: f64, imu_sigma: f64, outliers: usize, seed: u64) -> Vec<bool> {
        run_with(v, depth, imu_sigma, outliers, |_| 0.0, seed)
    }

    /// The longest run of frames found still.
    fn longest_still(still: &[bool]) -> usize {
        still.split(|&s| !s).map(<[bool]>::len).max().unwrap_or(0)
    }

    #[test]
    fn a_smooth_start_from_rest_ends_the_standstill_at_once() {
        for seed in 1..=10 {
            // 1 m/s³ from 1 s on: caught within 0.15 s, when the body moves
            // at 11 mm/s and has gone 0.6 mm, nothing the images can see.
            let still = run_with(Vector3::zeros(), 5.0, 1.0, 0, |t| t, seed);
            assert!(
                still[10..20].iter().filter(|&&s| s).count() >= 5,
                "seed {seed}: {still:?}"
            );
            assert!(!still[23..].iter().any(|&s| s), "seed {seed}: {still:?}");
            // The circle's speed-up: an acceleration growing as t² is
            // caught within 0.8 s, before the body reaches 1.5 cm/s.
            let still = run_with(Vector3::zeros(), 5.0, 1.0, 0, |t| 0.0834 * t * t, seed);
            assert!(!still[36..].iter().any(|&s| s), "seed {seed}: {still:?}");
        }
    }

    #[test]
    fn a_body_at_rest_is_found_still_once_the_window_has_passed() {
        let mut total = 0;
        for seed in 1..=10 {
            let still = run(Vector3::zeros(), 5.0, 1.0, 0, seed);
            // Frame 0 starts the window; 0.5 s later it is long enough.
            assert!(!still[..10].iter().any(|&s| s), "seed {seed}: {still:?}");
            // A false alarm costs a window.
            let after = still[10..].iter().filter(|&&s| s).count();
            assert!(after >= 20, "seed {seed}: {still:?}");
            total += after;
        }
        assert!(total >= 280, "{total} of 300 frames found still");
    }

    #[test]
    fn outlier_tracks_do_not_hide_a_standstill() {
        // 8 of the 40 tracks anywhere in the view at every frame.
        let mut total = 0;
        for seed in 1..=10 {
            total += run(Vector3::zeros(), 5.0, 1.0, 8, seed)[10..]
                .iter()
                .filter(|&&s| s)
                .count();
        }
        assert!(total >= 230, "{total} of 300 frames found still");
    }

    #[test]
    fn motion_is_not_taken_for_a_standstill() {
        // The IMU reads as if still in all of these.
        for seed in 1..=10 {
            for (v, depth) in [
                // 10 cm/s across the view of points 5 m away.
                (Vector3::new(0.1, 0.0, 0.0), 5.0),
                (Vector3::new(0.0, 0.1, 0.0), 5.0),
                // The cruise scenario: 1.5 m/s toward points 12 m away.
                (Vector3::new(0.0, 0.0, 1.5), 12.0),
            ] {
                let still = run(v, depth, 1.0, 0, seed);
                assert!(!still.iter().any(|&s| s), "seed {seed}, v {v:?}: {still:?}");
            }
            // A creep of 3 cm/s is at the edge of what the shortest window
            // sees (hence the σ of the zero-velocity update).
            let still = run(Vector3::new(0.03, 0.0, 0.0), 5.0, 1.0, 0, seed);
            assert!(longest_still(&still) <= 3, "seed {seed}: {still:?}");
        }
    }

    #[test]
    fn frozen_images_do_not_vouch_for_a_shaking_imu() {
        for seed in 1..=5 {
            // Vibration at rest (20× the white noise) is still; shaking
            // at 100× is not.
            let still = run(Vector3::zeros(), 5.0, 20.0, 0, seed);
            assert!(
                still[10..].iter().filter(|&&s| s).count() >= 20,
                "seed {seed}: {still:?}"
            );
            let still = run(Vector3::zeros(), 5.0, 100.0, 0, seed);
            assert!(!still.iter().any(|&s| s), "seed {seed}: {still:?}");
        }
    }

    #[test]
    fn too_few_tracks_cannot_tell() {
        let mut s = Stillness::new(cfg());
        let feats: Vec<(u64, Vector2<f64>)> = (0..5)
            .map(|i| (i, Vector2::new(0.01 * i as f64, 0.0)))
            .collect();
        for f in 0..20 {
            assert!(!s.frame(f * 50_000_000, &feats, SIGMA));
        }
    }
}
