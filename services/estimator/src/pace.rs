//! The pace of the estimator's inputs, which decides what its state and
//! calibration publishers do with a reader that cannot keep up.

use std::time::Instant;

/// See [`crate::cli::ServiceOptions::slow_readers`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SlowReaders {
    /// Wait while the inputs come faster than real time, drop otherwise.
    Auto,
    /// Always wait.
    Wait,
    /// Always drop.
    Drop,
}

/// How fast the filter's time goes against the wall clock, measured over
/// about a second of the samples it used: faster than real time means a
/// replay (or the catch-up after a warm-up), whose readers set the pace.
/// Measured on the samples used rather than on those received, so that a
/// burst of states after a pause of the input counts as fast; a pause
/// itself keeps the last verdict.
#[derive(Debug, Default)]
pub(crate) struct PaceMeter {
    window: Option<(Instant, i64)>,
    fast: Option<bool>,
}

impl PaceMeter {
    pub(crate) fn imu(&mut self, stamp_ns: i64) {
        let now = Instant::now();
        let Some((t0, s0)) = self.window else {
            self.window = Some((now, stamp_ns));
            return;
        };
        let wall = now.duration_since(t0).as_secs_f64();
        if wall >= 2.0 {
            // A pause (a warm-up holding the input, a stalled source):
            // it says nothing of the pace; measure afresh from here.
            self.window = Some((now, stamp_ns));
        } else if wall >= 1.0 {
            let sensor = (stamp_ns - s0) as f64 * 1e-9;
            self.fast = Some(sensor > 1.5 * wall);
            self.window = Some((now, stamp_ns));
        }
    }

    /// Until a second has been measured, yes: a replay's first second
    /// must not be lost, and a vehicle's is not yet busy.
    pub(crate) fn faster_than_real_time(&self) -> bool {
        self.fast.unwrap_or(true)
    }
}
