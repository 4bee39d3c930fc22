//! Stamps far from the stream's clock: one IMU sample stamped far ahead
//! would be propagated to (the state thrown off by the whole interval)
//! and one stamped seconds back would start the filter over; one frame stamped
//! far ahead would hold the reorder buffer's clock there, and every
//! frame after it would be late. A jump of the IMU clock is believed only
//! when the next sample goes on from it (a source that really restarted
//! or came back after a gap); a lone sample off the clock is refused and
//! counted, and so is a frame far from the IMU's clock.

use isfm_proto::ImuSample;

/// What [`ImuClock::take`] makes of a sample.
#[derive(Clone, Debug, PartialEq)]
pub enum ClockStep {
    /// These samples go on, in order (a held sample the new one confirmed,
    /// then the new one).
    Pass(Vec<ImuSample>),
    /// The sample jumps away from the clock: held until the next says
    /// whether the jump is real.
    Held,
    /// The sample held before was alone off the clock (`ahead`: it was
    /// in the future) and is refused; these go on.
    Refused {
        /// Whether the refused sample was ahead of the clock.
        ahead: bool,
        /// The samples that go on.
        pass: Vec<ImuSample>,
    },
}

/// The IMU stream's clock as the samples let through set it.
#[derive(Clone, Debug)]
pub struct ImuClock {
    bound_ns: i64,
    last_ns: Option<i64>,
    held: Option<ImuSample>,
}

impl ImuClock {
    /// A clock on which a jump of more than `bound_ns` either way needs a
    /// second sample to be believed.
    pub fn new(bound_ns: i64) -> ImuClock {
        ImuClock {
            bound_ns,
            last_ns: None,
            held: None,
        }
    }

    /// The stamp of the newest sample let through.
    pub fn now_ns(&self) -> Option<i64> {
        self.last_ns
    }

    /// Whether `stamp_ns` is within the bound of the IMU clock (any stamp
    /// is, before the first sample).
    pub fn near(&self, stamp_ns: i64) -> bool {
        self.last_ns
            .is_none_or(|l| stamp_ns.abs_diff(l) <= self.bound_ns.unsigned_abs())
    }

    /// Whether `b` goes on from `a`: after it, within the bound.
    fn follows(&self, a: i64, b: i64) -> bool {
        b > a && b - a <= self.bound_ns
    }

    /// Takes the next sample from the bus.
    pub fn take(&mut self, s: ImuSample) -> ClockStep {
        if let Some(h) = self.held.take() {
            if self.follows(h.stamp_ns, s.stamp_ns) {
                self.last_ns = Some(s.stamp_ns);
                return ClockStep::Pass(vec![h, s]);
            }
            let ahead = self.last_ns.is_some_and(|l| h.stamp_ns > l);
            let pass = match self.take_fresh(s) {
                ClockStep::Pass(p) => p,
                _ => Vec::new(),
            };
            return ClockStep::Refused { ahead, pass };
        }
        self.take_fresh(s)
    }

    fn take_fresh(&mut self, s: ImuSample) -> ClockStep {
        if self.near(s.stamp_ns) {
            // Late samples (at or before the clock) pass too: the
            // reorderer refuses those, and counts them, as it always has.
            self.last_ns = Some(self.last_ns.map_or(s.stamp_ns, |l| l.max(s.stamp_ns)));
            ClockStep::Pass(vec![s])
        } else {
            self.held = Some(s);
            ClockStep::Held
        }
    }

    /// A sample still held at the end of the input: nothing came to
    /// refute it.
    pub fn release(&mut self) -> Option<ImuSample> {
        self.held.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(ms: i64) -> ImuSample {
        ImuSample {
            stamp_ns: ms * 1_000_000,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        }
    }

    fn stamps(v: &[ImuSample]) -> Vec<i64> {
        v.iter().map(|x| x.stamp_ns / 1_000_000).collect()
    }

    #[test]
    fn a_lone_sample_off_the_clock_is_refused_a_real_jump_believed() {
        let mut c = ImuClock::new(1_000_000_000);
        assert_eq!(c.take(s(0)), ClockStep::Pass(vec![s(0)]));
        assert_eq!(c.take(s(5)), ClockStep::Pass(vec![s(5)]));
        // +1000 s, then back on the clock: refused.
        assert_eq!(c.take(s(1_000_005)), ClockStep::Held);
        assert_eq!(
            c.take(s(10)),
            ClockStep::Refused {
                ahead: true,
                pass: vec![s(10)]
            }
        );
        // −1000 s alone: refused too (it would start the filter over).
        assert_eq!(c.take(s(-999_990)), ClockStep::Held);
        match c.take(s(15)) {
            ClockStep::Refused { ahead, pass } => {
                assert!(!ahead);
                assert_eq!(stamps(&pass), [15]);
            }
            other => panic!("{other:?}"),
        }
        // A gap of 5 s that the stream goes on from: believed, one sample
        // late.
        assert_eq!(c.take(s(5_015)), ClockStep::Held);
        match c.take(s(5_020)) {
            ClockStep::Pass(p) => assert_eq!(stamps(&p), [5_015, 5_020]),
            other => panic!("{other:?}"),
        }
        assert_eq!(c.now_ns(), Some(5_020_000_000));
        // Two lone outliers in a row: the first refused, the second held.
        assert_eq!(c.take(s(900_000)), ClockStep::Held);
        assert_eq!(
            c.take(s(-900_000)),
            ClockStep::Refused {
                ahead: true,
                pass: vec![]
            }
        );
        assert_eq!(c.release(), Some(s(-900_000)));
        assert!(c.near(5_500_000_000) && !c.near(7_000_000_000));
    }
}
