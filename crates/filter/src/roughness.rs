//! How hard the body jerks, from the accelerometer: the density of the
//! jerk random walk that the motion model should use now.
//!
//! The model (paper §4) makes the acceleration an integrated random walk,
//! `α̇ = ξ`, `ξ̇ = n_ξ`, and the density of `n_ξ` is what lets α follow the
//! accelerometer. A car on a smooth road and a hand-held or a multicopter's
//! IMU differ in it by two orders of magnitude, and a wrong value costs
//! either way:
//!
//! - too stiff, the accelerometer readings the model cannot follow are
//!   explained by turning the body, the only other state that reading sees
//!   (`Rᵀ(α − γ)`): on recorded hand-held motion the inertial-only
//!   attitude drifts by degrees while its σ claims a fraction of one;
//! - too loose, the model stops smoothing the accelerometer, and a long
//!   smooth run grows over-confident in its position.
//!
//! (The figures are in `docs/experiments.md`.)
//!
//! So the density is measured. For an integrated random walk of density
//! `q` sampled every `h`, the second difference `αₖ₊₁ − 2αₖ + αₖ₋₁` has
//! variance `⅔ q² h³` per axis, and the accelerometer's white noise of
//! variance `σ²` adds `6σ²`. The second differences of the specific force
//! in the world frame (the body's rotation removed, gravity constant) give
//! `q²` by subtracting the noise's share; their running mean over
//! `jerk_roughness_window_s` sets the density, held between the
//! configured floor and ceiling.

use nalgebra::Vector3;

/// The running estimate of the jerk density, fed one accelerometer
/// reading (in the world frame) at a time.
#[derive(Clone, Debug)]
pub struct JerkDensity {
    floor: f64,
    ceiling: f64,
    window_s: f64,
    /// Variance of one accelerometer reading's white noise, per axis.
    noise_var: f64,
    /// The nominal sample period, s: a longer gap starts the estimate's
    /// differences over.
    nominal_dt_s: f64,
    /// The last two readings, with their stamps (ns).
    last: Vec<(i64, Vector3<f64>)>,
    /// Running mean of the per-sample estimate of `q²`.
    q2: f64,
}

impl JerkDensity {
    /// Between `floor` and `ceiling` (m/s⁴/√Hz), averaged over `window_s`;
    /// the accelerometer's white noise has density `accel_noise_density`
    /// (m/s²/√Hz) at `rate_hz`. Starts at the ceiling, and the running
    /// mean decays from there: until the readings have shown how smooth
    /// the motion is, the model assumes the worst, and smooth motion takes
    /// the density down to the floor within a few seconds.
    pub fn new(
        floor: f64,
        ceiling: f64,
        window_s: f64,
        accel_noise_density: f64,
        rate_hz: f64,
    ) -> JerkDensity {
        JerkDensity {
            floor,
            ceiling: ceiling.max(floor),
            window_s,
            noise_var: accel_noise_density.powi(2) * rate_hz,
            nominal_dt_s: 1.0 / rate_hz,
            last: Vec::with_capacity(3),
            q2: ceiling.max(floor).powi(2),
        }
    }

    /// The density to use now, m/s⁴/√Hz.
    pub fn density(&self) -> f64 {
        // The running mean can dip below zero: the noise's share is
        // subtracted sample by sample so that the mean is unbiased.
        self.q2.max(0.0).sqrt().clamp(self.floor, self.ceiling)
    }

    /// Takes the specific force `accel_world` (m/s², world frame) measured
    /// at `stamp_ns`; stamps must increase (the filter refuses others
    /// before they get here).
    pub fn push(&mut self, stamp_ns: i64, accel_world: Vector3<f64>) {
        if !accel_world.iter().all(|x| x.is_finite()) {
            return;
        }
        if let Some(&(t1, _)) = self.last.last() {
            let h = (stamp_ns - t1) as f64 * 1e-9;
            // A gap (dropped samples, a pause) would read as one huge
            // jerk: start the differences over.
            if !(h > 0.0 && h <= 10.0 * self.nominal_dt_s) {
                self.last.clear();
            }
        }
        self.last.push((stamp_ns, accel_world));
        if self.last.len() < 3 {
            return;
        }
        let [(t0, a0), (t1, a1), (t2, a2)] = [self.last[0], self.last[1], self.last[2]];
        self.last.remove(0);
        let h1 = (t1 - t0) as f64 * 1e-9;
        let h2 = (t2 - t1) as f64 * 1e-9;
        // The second divided difference, and what the white noise alone
        // puts into it.
        let c0 = 2.0 / (h1 * (h1 + h2));
        let c1 = -2.0 / (h1 * h2);
        let c2 = 2.0 / (h2 * (h1 + h2));
        let d = a0 * c0 + a1 * c1 + a2 * c2;
        let noise = self.noise_var * (c0 * c0 + c1 * c1 + c2 * c2);
        // Var(d) = 2q²/(3h) for an integrated random walk, h the mean step.
        let h = 0.5 * (h1 + h2);
        let sample = (d.norm_squared() / 3.0 - noise) * 1.5 * h;
        let w = (h2 / self.window_s).min(1.0);
        self.q2 += w * (sample - self.q2);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    use rand_distr::StandardNormal;

    /// 30 s of an integrated random walk of density `q` sampled at 200 Hz
    /// with white noise of density `nd`, through the estimator: the mean
    /// and the largest density over the last 10 s.
    fn measure(q: f64, nd: f64, seed: u64) -> (f64, f64) {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut e = JerkDensity::new(40.0, 1e4, 1.0, nd, 200.0);
        let h: f64 = 0.005;
        let (mut a, mut j) = (Vector3::<f64>::zeros(), Vector3::<f64>::zeros());
        let mut gauss = || Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
        let (mut sum, mut max) = (0.0, 0.0f64);
        let n = 6000;
        for k in 0..n {
            // Exact discretisation of ξ̇ = n: (α, ξ) with the joint
            // covariance of one step.
            let (z1, z2) = (gauss(), gauss());
            let s_j = q * h.sqrt();
            let dj = z1 * s_j;
            let da = j * h + (z1 * 0.5 + z2 * (1.0f64 / 12.0).sqrt()) * s_j * h;
            a += da;
            j += dj;
            let z = a + gauss() * (nd * 200f64.sqrt());
            e.push(k as i64 * 5_000_000, z);
            if k >= 4000 {
                sum += e.density();
                max = max.max(e.density());
            }
        }
        (sum / (n - 4000) as f64, max)
    }

    #[test]
    fn an_integrated_random_walk_is_measured_at_its_density() {
        for (q, seed) in [(300.0, 1), (1000.0, 2), (3000.0, 3)] {
            let (m, _) = measure(q, 2e-3, seed);
            assert!((m / q - 1.0).abs() < 0.1, "q {q}: measured {m}");
        }
    }

    #[test]
    fn smooth_motion_and_noise_alone_stay_at_the_floor() {
        // q = 10 is far below what the 200 Hz noise lets one see: the
        // noise's own scatter lifts the density off the floor at times,
        // never by much.
        let (m, max) = measure(10.0, 2e-3, 4);
        assert!(m < 50.0 && max < 120.0, "mean {m}, max {max}");
        let mut e = JerkDensity::new(40.0, 4000.0, 0.3, 2e-3, 200.0);
        for k in 0..2000 {
            let t = k as f64 * 0.005;
            let a = Vector3::new((0.5 * t).sin(), (0.3 * t).cos(), 9.81);
            e.push(k * 5_000_000, a);
        }
        assert_eq!(e.density(), 40.0);
    }

    #[test]
    fn the_density_starts_at_the_ceiling_and_comes_down() {
        let mut e = JerkDensity::new(40.0, 4000.0, 0.3, 2e-3, 200.0);
        let a = Vector3::new(0.0, 0.0, 9.81);
        assert_eq!(e.density(), 4000.0);
        let mut floor_at = None;
        for k in 0..1000 {
            e.push(k * 5_000_000, a);
            if floor_at.is_none() && e.density() == 40.0 {
                floor_at = Some(k as f64 * 0.005);
            }
        }
        // e-folding time 0.3 s: 4000² → 40² in 0.3·ln(10⁴) = 2.8 s, or
        // sooner, as these readings have no noise for the mean to lose.
        let t = floor_at.expect("reaches the floor");
        assert!((1.0..2.8).contains(&t), "{t} s");
    }

    #[test]
    fn a_gap_in_the_readings_is_not_read_as_a_jerk() {
        let mut e = JerkDensity::new(40.0, 4000.0, 0.3, 2e-3, 200.0);
        let a = Vector3::new(0.0, 0.0, 9.81);
        for k in 0..1000 {
            e.push(k * 5_000_000, a);
        }
        // A second without readings, and the body now accelerating.
        for k in 0..100 {
            e.push(
                6_000_000_000 + k * 5_000_000,
                a + Vector3::new(3.0, 0.0, 0.0),
            );
        }
        e.push(7_000_000_000, Vector3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(e.density(), 40.0);
    }
}
