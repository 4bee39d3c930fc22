//! What the IMU's readings say of its white noise: an upper bound.
//!
//! The second difference `x₀ − 2x₁ + x₂` of three evenly spaced readings
//! has variance `6σ²` from a white noise of σ per sample, plus whatever the
//! motion puts in it, so `E[d²] / 6` bounds σ² from above. A configured
//! noise density above that bound is one the readings contradict: a
//! datasheet value for another part, or a value inflated for another
//! estimator (`docs/experiments.md` has a recording's). A bound far above
//! the datasheet says nothing (vibration
//! and fast motion fill the second differences), and a stream that was
//! interpolated (merged gyro and accelerometer streams) is smoother than
//! its sensor: the bound is reported, not applied.

use nalgebra::Vector3;

/// Readings before the bound is reported.
const MIN_SAMPLES: u64 = 200;
/// A triple counts only when both of its steps are within this fraction
/// of the nominal step (stamps a microsecond apart, gaps).
const STEP_TOLERANCE: f64 = 0.1;

/// The bounds, as noise densities (the configuration's units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuNoiseBounds {
    /// The gyro's white noise is at most this, rad/s/√Hz.
    pub gyro_density: f64,
    /// The accelerometer's, m/s²/√Hz.
    pub accel_density: f64,
    /// Second differences behind them.
    pub samples: u64,
}

/// How far above its bound a configured density may be before it counts
/// as contradicted: the bound's own spread over a short recording.
pub const MARGIN: f64 = 1.5;

/// A configured density the readings contradict.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contradiction {
    /// `gyro` or `accelerometer`.
    pub sensor: &'static str,
    /// The configured density.
    pub configured: f64,
    /// The readings' bound on it.
    pub bound: f64,
    /// Their unit.
    pub unit: &'static str,
}

impl std::fmt::Display for Contradiction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the configured {} white-noise density, {:.3e} {}, is above what the readings' \
             second differences allow ({:.3e}; an interpolated stream is smoother than its \
             sensor): check the IMU noise values",
            self.sensor, self.configured, self.unit, self.bound
        )
    }
}

impl ImuNoiseBounds {
    /// The configured densities of `imu` more than [`MARGIN`] above their
    /// bounds.
    pub fn contradictions(&self, imu: &crate::config::ImuNoise) -> Vec<Contradiction> {
        [
            (
                "gyro",
                imu.gyro_noise_density,
                self.gyro_density,
                "rad/s/√Hz",
            ),
            (
                "accelerometer",
                imu.accel_noise_density,
                self.accel_density,
                "m/s²/√Hz",
            ),
        ]
        .into_iter()
        .filter(|&(_, configured, bound, _)| configured > MARGIN * bound)
        .map(|(sensor, configured, bound, unit)| Contradiction {
            sensor,
            configured,
            bound,
            unit,
        })
        .collect()
    }
}

/// Running sums of the squared second differences of the raw readings.
#[derive(Clone, Debug)]
pub struct ImuNoiseBound {
    nominal_step_ns: f64,
    last: Vec<(i64, Vector3<f64>, Vector3<f64>)>,
    gyro_sq: Vector3<f64>,
    accel_sq: Vector3<f64>,
    samples: u64,
}

impl ImuNoiseBound {
    /// For a stream at `rate_hz`.
    pub fn new(rate_hz: f64) -> ImuNoiseBound {
        ImuNoiseBound {
            nominal_step_ns: 1e9 / rate_hz.max(1e-9),
            last: Vec::with_capacity(3),
            gyro_sq: Vector3::zeros(),
            accel_sq: Vector3::zeros(),
            samples: 0,
        }
    }

    /// Takes one reading; stamps must increase.
    pub fn push(&mut self, stamp_ns: i64, gyro: Vector3<f64>, accel: Vector3<f64>) {
        self.last.push((stamp_ns, gyro, accel));
        if self.last.len() < 3 {
            return;
        }
        let [(t0, g0, a0), (t1, g1, a1), (t2, g2, a2)] = [self.last[0], self.last[1], self.last[2]];
        self.last.remove(0);
        let even = |step: i64| {
            ((step as f64 - self.nominal_step_ns) / self.nominal_step_ns).abs() <= STEP_TOLERANCE
        };
        if !(even(t1 - t0) && even(t2 - t1)) {
            return;
        }
        let dg = g0 - 2.0 * g1 + g2;
        let da = a0 - 2.0 * a1 + a2;
        self.gyro_sq += dg.component_mul(&dg);
        self.accel_sq += da.component_mul(&da);
        self.samples += 1;
    }

    /// The bounds, once enough readings came: the smallest axis's (a
    /// density is one number for all three axes).
    pub fn bounds(&self) -> Option<ImuNoiseBounds> {
        if self.samples < MIN_SAMPLES {
            return None;
        }
        let n = self.samples as f64;
        let rate = 1e9 / self.nominal_step_ns;
        let density = |sq: &Vector3<f64>| (sq.min() / n / 6.0).sqrt() / rate.sqrt();
        Some(ImuNoiseBounds {
            gyro_density: density(&self.gyro_sq),
            accel_density: density(&self.accel_sq),
            samples: self.samples,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, Rng, SeedableRng};
    use rand_distr::StandardNormal;

    #[test]
    fn white_noise_at_rest_is_bounded_at_its_own_density() {
        let mut rng = StdRng::seed_from_u64(5);
        let (rate, gd, ad) = (200.0, 1.7e-4, 2.0e-3);
        let mut b = ImuNoiseBound::new(rate);
        let mut noise = |d: f64| {
            Vector3::from_fn(|_, _| d * rate.sqrt() * rng.sample::<f64, _>(StandardNormal))
        };
        for k in 0..20_000 {
            b.push(
                k * 5_000_000,
                noise(gd),
                Vector3::new(0.0, 0.0, 9.81) + noise(ad),
            );
        }
        let got = b.bounds().expect("enough readings");
        assert!((got.gyro_density / gd - 1.0).abs() < 0.05, "{got:?}");
        assert!((got.accel_density / ad - 1.0).abs() < 0.05, "{got:?}");
    }

    #[test]
    fn the_smallest_axis_bounds_and_uneven_steps_are_skipped() {
        let mut b = ImuNoiseBound::new(200.0);
        for k in 0..1000i64 {
            let t = k as f64 / 200.0;
            let w = Vector3::new((3.0 * t).sin(), 0.0, 0.0);
            b.push(k * 5_000_000, w, w * 10.0);
            // A second reading a microsecond later, as merged streams
            // give: its triples are not used.
            b.push(k * 5_000_000 + 1_000, w, w * 10.0);
        }
        assert_eq!(b.bounds(), None, "no even triple at all");
        let mut b = ImuNoiseBound::new(200.0);
        for k in 0..1000i64 {
            let t = k as f64 / 200.0;
            let w = Vector3::new((3.0 * t).sin(), 0.2, 0.1);
            b.push(k * 5_000_000, w, w * 10.0);
        }
        let got = b.bounds().expect("enough readings");
        // Noiseless: the smallest axis is constant.
        assert!(
            got.gyro_density < 1e-12 && got.accel_density < 1e-12,
            "{got:?}"
        );
    }
}
