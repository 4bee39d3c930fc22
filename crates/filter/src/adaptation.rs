//! Noise the filter learns: each camera's pixel noise, and a scale on the
//! IMU's white-noise densities, from the innovations. A datasheet (or a
//! guess) that is off by a factor of a few makes the filter over- or
//! under-confident; the innovations say by how much.
//!
//! The statistic is the normalised innovation squared `ν = rᵀS⁻¹r` of the
//! observations whose innovation covariance `S = H·P·Hᵀ + R` is mostly
//! the measurement noise `R` (so that a wrong `R` shows in it, and an
//! uncertain state does not): with the noise off by a factor `k` in σ, and
//! `f` the share of `R` in `S`, `ν` is `χ²` scaled by about `1 − f + f·k²`.
//! A frame's median of `ν` (robust to outlier tracks: it is taken before
//! any gate) over the χ² median gives that scale, and the noise's variance
//! moves by its logarithm over `f`, at a rate that averages over many
//! frames. The fixed point is the true noise when the state's covariance
//! is right; the bounds keep a run of bad frames from taking it anywhere.

use serde::{Deserialize, Serialize};

/// How the noise is learnt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptationOptions {
    /// Learn each camera's pixel noise (starting from
    /// `camera.pixel_sigma_px`).
    pub pixel_noise: bool,
    /// Frames the pixel noise's estimate averages over (its time constant).
    pub pixel_frames: f64,
    /// The learnt pixel noise stays within these bounds, px.
    pub pixel_sigma_min_px: f64,
    /// The upper bound, px.
    pub pixel_sigma_max_px: f64,
    /// Learn a scale on the IMU's white-noise densities (gyro and
    /// accelerometer apart).
    pub imu_noise: bool,
    /// Seconds the IMU scales' estimates average over.
    pub imu_window_s: f64,
    /// The IMU scales stay within `[1 / imu_scale_max, imu_scale_max]`
    /// (on σ).
    pub imu_scale_max: f64,
    /// Length of the windows over which the images' corrections of each
    /// bias are summed and tested against what its covariance allowed
    /// (`drift.rs`), s (0: never).
    pub bias_drift_window_s: f64,
    /// The χ² (3 dof) of a window's sum beyond which the bias has moved
    /// by more than its model says (raised by how far the recent windows'
    /// median is above χ²'s); twice in a row, the same way, it is widened
    /// by what it moved.
    pub bias_drift_chi2: f64,
}

impl Default for AdaptationOptions {
    fn default() -> Self {
        AdaptationOptions {
            pixel_noise: true,
            pixel_frames: 40.0,
            pixel_sigma_min_px: 0.1,
            pixel_sigma_max_px: 10.0,
            imu_noise: false,
            imu_window_s: 10.0,
            imu_scale_max: 10.0,
            bias_drift_window_s: 0.25,
            // χ² with 3 dof beyond its 99.99 % point.
            bias_drift_chi2: 21.11,
        }
    }
}

/// The median of χ² with two degrees of freedom.
const CHI2_2_MEDIAN: f64 = 1.386_294_361;
/// The median of χ² with three degrees of freedom.
pub(crate) const CHI2_3_MEDIAN: f64 = 2.365_973_884;
/// An observation counts when `R` is at least this share of `S`.
const MIN_NOISE_SHARE: f64 = 0.5;
/// Observations a frame needs before it says anything of the noise.
const MIN_OBSERVATIONS: usize = 8;
/// The most a single step moves a log-variance.
const MAX_STEP: f64 = 0.5;

/// The median of `x` (sorted in place), `None` if empty.
pub(crate) fn median(x: &mut [f64]) -> Option<f64> {
    if x.is_empty() {
        return None;
    }
    x.sort_by(f64::total_cmp);
    let n = x.len();
    Some(if n % 2 == 1 {
        x[n / 2]
    } else {
        0.5 * (x[n / 2 - 1] + x[n / 2])
    })
}

/// Beyond this many medians a `ν` is a gross outlier (a track that let
/// go), not noise: an inlier gets there with a chance of about 0.4 %.
const TRIM_MEDIANS: f64 = 8.0;

/// The median of `x` once the gross outliers (beyond [`TRIM_MEDIANS`]
/// times the whole set's median) are left out: outliers otherwise push
/// the median up by their share, and the noise with it.
fn trimmed_median(x: &mut [f64]) -> Option<f64> {
    let m0 = median(x)?;
    let mut kept: Vec<f64> = x
        .iter()
        .copied()
        .filter(|v| *v <= TRIM_MEDIANS * m0)
        .collect();
    median(&mut kept)
}

/// The step of a log-variance from a set of `(ν, share of R)` of 2-dof
/// observations, at gain `gain`; `None` with too few usable ones.
pub(crate) fn pixel_step(samples: &[(f64, f64)], gain: f64) -> Option<f64> {
    let usable: Vec<(f64, f64)> = samples
        .iter()
        .copied()
        .filter(|(nu, f)| nu.is_finite() && *f >= MIN_NOISE_SHARE)
        .collect();
    if usable.len() < MIN_OBSERVATIONS {
        return None;
    }
    let mut nus: Vec<f64> = usable.iter().map(|s| s.0).collect();
    let share = usable.iter().map(|s| s.1).sum::<f64>() / usable.len() as f64;
    let q = trimmed_median(&mut nus)? / CHI2_2_MEDIAN;
    (q > 0.0).then(|| (gain * q.ln() / share).clamp(-MAX_STEP, MAX_STEP))
}

/// The running scale on one IMU sensor's white-noise variance.
#[derive(Clone, Debug)]
pub(crate) struct ImuScale {
    /// Log of the variance's scale.
    log_var: f64,
    /// Recent `ν` of R-dominated samples, for the median.
    window: Vec<f64>,
    /// Recent shares of `R`.
    shares: Vec<f64>,
}

impl Default for ImuScale {
    fn default() -> Self {
        ImuScale {
            log_var: 0.0,
            window: Vec::new(),
            shares: Vec::new(),
        }
    }
}

impl ImuScale {
    /// The scale on the variance.
    pub(crate) fn variance_scale(&self) -> f64 {
        self.log_var.exp()
    }

    /// Takes a 3-dof sample's `ν` and share of `R`; every `batch` samples
    /// moves the scale by the batch's median at gain `gain`, held within
    /// `max` on σ.
    pub(crate) fn push(&mut self, nu: f64, share: f64, batch: usize, gain: f64, max: f64) {
        if !nu.is_finite() || share < MIN_NOISE_SHARE {
            return;
        }
        self.window.push(nu);
        self.shares.push(share);
        if self.window.len() < batch.max(MIN_OBSERVATIONS) {
            return;
        }
        let share = self.shares.iter().sum::<f64>() / self.shares.len() as f64;
        if let Some(m) = trimmed_median(&mut self.window) {
            let q = m / CHI2_3_MEDIAN;
            if q > 0.0 {
                let step = (gain * q.ln() / share).clamp(-MAX_STEP, MAX_STEP);
                let bound = 2.0 * max.max(1.0).ln();
                self.log_var = (self.log_var + step).clamp(-bound, bound);
            }
        }
        self.window.clear();
        self.shares.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::StandardNormal;

    /// Samples of ν for observations whose noise is `k²` times what `S`
    /// assumes, with a share `f` of `R` in `S`, plus `outliers` huge ones.
    fn frame(k: f64, f: f64, n: usize, outliers: usize, rng: &mut impl Rng) -> Vec<(f64, f64)> {
        let mut out: Vec<(f64, f64)> = (0..n)
            .map(|_| {
                let scale = 1.0 - f + f * k * k;
                let (a, b): (f64, f64) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
                (scale * (a * a + b * b), f)
            })
            .collect();
        out.extend((0..outliers).map(|_| (1e4, f)));
        out
    }

    #[test]
    fn the_pixel_noise_converges_to_the_truth_from_either_side() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for (assumed, truth) in [(0.3f64, 1.0), (2.0, 1.0), (0.7, 0.7)] {
            let mut log_var: f64 = (assumed * assumed).ln();
            for _ in 0..400 {
                let k = truth / log_var.exp().sqrt();
                // A fifth of the tracks are outliers.
                let samples = frame(k, 0.7, 80, 20, &mut rng);
                log_var += pixel_step(&samples, 1.0 / 40.0).expect("enough samples");
            }
            let sigma = log_var.exp().sqrt();
            assert!(
                (sigma / truth - 1.0).abs() < 0.12,
                "from {assumed} px: {sigma} px, truth {truth}"
            );
        }
    }

    #[test]
    fn too_few_or_state_dominated_observations_say_nothing() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        assert!(pixel_step(&frame(2.0, 0.8, 5, 0, &mut rng), 0.1).is_none());
        assert!(pixel_step(&frame(2.0, 0.2, 100, 0, &mut rng), 0.1).is_none());
    }

    #[test]
    fn the_imu_scale_follows_a_wrong_density_and_stays_bounded() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut s = ImuScale::default();
        for _ in 0..20_000 {
            let k2 = 4.0 / s.variance_scale();
            let nu: f64 = (0..3)
                .map(|_| {
                    let a: f64 = rng.sample(StandardNormal);
                    a * a
                })
                .sum::<f64>()
                * (0.2 + 0.8 * k2);
            s.push(nu, 0.8, 200, 0.5, 10.0);
        }
        let got = s.variance_scale();
        assert!((got / 4.0 - 1.0).abs() < 0.15, "{got}");
        let mut wild = ImuScale::default();
        for _ in 0..100_000 {
            wild.push(1e6, 1.0, 10, 1.0, 3.0);
        }
        assert!(
            wild.variance_scale() <= 9.0 + 1e-9,
            "{}",
            wild.variance_scale()
        );
    }
}
