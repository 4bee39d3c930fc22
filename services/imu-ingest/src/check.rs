//! The checks every IMU sample passes before it is published.

use isfm_proto::{ImuSample, Validate};
use std::time::Duration;

/// What [`ImuChecker::check`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Publish it.
    Ok,
    /// Publish it, but more than the allowed gap (this many ns) passed
    /// since the previous good sample.
    Gap(i64),
    /// Drop it, for this cause (a health counter label).
    Invalid(&'static str),
}

/// Checks a stream of samples: each one on its own
/// ([`isfm_proto::Validate`]: finite, plausible, non-negative time) and
/// against the previous good one (time strictly increasing, no gap longer
/// than `max_gap`).
#[derive(Clone, Debug)]
pub struct ImuChecker {
    max_gap_ns: i64,
    last_ns: Option<i64>,
}

impl ImuChecker {
    /// A checker that calls an interval longer than `max_gap` a gap.
    pub fn new(max_gap: Duration) -> ImuChecker {
        ImuChecker {
            max_gap_ns: i64::try_from(max_gap.as_nanos()).unwrap_or(i64::MAX),
            last_ns: None,
        }
    }

    /// Judges the next sample. Only samples that are not
    /// [`Verdict::Invalid`] move the reference time on, so one wild stamp
    /// cannot make every sample after it look like it goes backwards.
    pub fn check(&mut self, s: &ImuSample) -> Verdict {
        if let Err(e) = s.validate() {
            return Verdict::Invalid(e.cause());
        }
        let verdict = match self.last_ns {
            Some(last) if s.stamp_ns == last => return Verdict::Invalid("duplicate_time"),
            Some(last) if s.stamp_ns < last => return Verdict::Invalid("time_backwards"),
            Some(last) if s.stamp_ns - last > self.max_gap_ns => Verdict::Gap(s.stamp_ns - last),
            _ => Verdict::Ok,
        };
        self.last_ns = Some(s.stamp_ns);
        verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(stamp_ns: i64, gz: f64, az: f64) -> ImuSample {
        ImuSample {
            stamp_ns,
            gyro_rad_s: [0.0, 0.0, gz],
            accel_m_s2: [0.0, 0.0, az],
        }
    }

    #[test]
    fn each_defect_has_its_cause() {
        // 30 ms: the four bad samples dropped between 0 and 25 ms leave a
        // 25 ms hole, which is not yet a gap.
        let mut c = ImuChecker::new(Duration::from_millis(30));
        let ms = 1_000_000;
        let verdicts: Vec<Verdict> = [
            s(0, 0.0, 9.81),
            s(5 * ms, f64::NAN, 9.81),
            s(10 * ms, 0.0, f64::INFINITY),
            s(15 * ms, 100.0, 9.81),
            s(20 * ms, 0.0, 1e4),
            s(25 * ms, 0.0, 9.81),
            s(25 * ms, 0.0, 9.81),
            s(24 * ms, 0.0, 9.81),
            s(-1, 0.0, 9.81),
            s(100 * ms, 0.0, 9.81),
            s(105 * ms, 0.0, 9.81),
        ]
        .iter()
        .map(|x| c.check(x))
        .collect();
        assert_eq!(
            verdicts,
            [
                Verdict::Ok,
                Verdict::Invalid("non_finite"),
                Verdict::Invalid("non_finite"),
                Verdict::Invalid("implausible"),
                Verdict::Invalid("implausible"),
                Verdict::Ok,
                Verdict::Invalid("duplicate_time"),
                Verdict::Invalid("time_backwards"),
                Verdict::Invalid("negative_stamp"),
                Verdict::Gap(75 * ms),
                Verdict::Ok,
            ]
        );
    }

    #[test]
    fn a_wild_stamp_does_not_poison_the_rest() {
        let mut c = ImuChecker::new(Duration::from_secs(1));
        assert_eq!(c.check(&s(10, 0.0, 9.8)), Verdict::Ok);
        assert_eq!(c.check(&s(5, 0.0, 9.8)), Verdict::Invalid("time_backwards"));
        assert_eq!(c.check(&s(11, 0.0, 9.8)), Verdict::Ok);
    }
}
