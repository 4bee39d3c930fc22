//! Pacing a recorded stream: at its own timing scaled by a rate, or flat
//! out. Shared by the sources that replay files (imu-ingest, replay, sim).

use crate::Shutdown;
use std::time::Duration;
use tokio::time::Instant;

/// How fast recorded messages go out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pacing {
    /// At the recording's own timing times this factor (1 = real time,
    /// 2 = twice as fast). Must be finite and positive.
    Rate(f64),
    /// As fast as the bus takes them.
    FlatOut,
}

impl Pacing {
    /// What a publisher at this pace does when a reader cannot keep up:
    /// flat out the readers set the pace, so it waits for them; at a
    /// clock's pace a reader that stalls (a stopped logger) must not hold
    /// the others back, so its messages are dropped, which it counts as a
    /// sequence `gap`.
    pub fn congestion(&self) -> crate::Congestion {
        match self {
            Pacing::FlatOut => crate::Congestion::Block,
            Pacing::Rate(_) => crate::Congestion::Drop,
        }
    }

    /// `Rate(rate)`, or `FlatOut` when `flat_out`; an error for a rate that
    /// is not a positive number.
    pub fn new(rate: f64, flat_out: bool) -> Result<Pacing, String> {
        if flat_out {
            Ok(Pacing::FlatOut)
        } else if rate.is_finite() && rate > 0.0 {
            Ok(Pacing::Rate(rate))
        } else {
            Err(format!("rate {rate} must be a positive number"))
        }
    }
}

/// The flags of every source that replays a recorded stream onto the bus
/// (`imu-ingest`, `tracker --dataset`, `replay`, `sim --publish`): flatten
/// this into its arguments with `#[command(flatten)]`.
#[derive(Clone, Debug, clap::Args)]
pub struct PacingArgs {
    /// Replay speed: 1 = the recording's own timing, 2 = twice as fast.
    #[arg(long, default_value_t = 1.0, conflicts_with = "flat_out")]
    pub rate: f64,
    /// As fast as the bus takes the messages.
    #[arg(long)]
    pub flat_out: bool,
    /// Before the first message, wait up to this many seconds for a
    /// subscriber (0: start at once), so that nothing is published to
    /// nobody.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub wait_for_subscriber: f64,
    /// At the end, wait until every service that takes input says (on
    /// its health topic) it has handled the last message, so that nothing
    /// still queued is lost when the source closes; give up on one that
    /// has not moved for this many seconds (0: close at once).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub drain_timeout: f64,
}

impl PacingArgs {
    /// The pacing these flags ask for.
    pub fn pacing(&self) -> anyhow::Result<Pacing> {
        Pacing::new(self.rate, self.flat_out).map_err(|e| anyhow::anyhow!("--rate: {e}"))
    }

    /// How long to wait at the end for the consumers to drain, if at all.
    pub fn drain_timeout(&self) -> anyhow::Result<Option<Duration>> {
        optional_seconds("--drain-timeout", self.drain_timeout)
    }

    /// How long to wait for a subscriber, if at all.
    pub fn wait_for_subscriber(&self) -> anyhow::Result<Option<Duration>> {
        optional_seconds("--wait-for-subscriber", self.wait_for_subscriber)
    }
}

/// A flag's seconds as a wait: `None` for 0, an error unless finite and
/// not negative.
fn optional_seconds(flag: &str, s: f64) -> anyhow::Result<Option<Duration>> {
    anyhow::ensure!(
        s.is_finite() && s >= 0.0,
        "{flag} {s}: need a number of seconds, 0 or more"
    );
    Ok((s > 0.0).then(|| Duration::from_secs_f64(s)))
}

/// Waits until each message of a stream is due.
#[derive(Debug)]
pub struct Pacer {
    pacing: Pacing,
    // (wall time, stream time in ns) of the first message.
    origin: Option<(Instant, i64)>,
}

impl Pacer {
    /// A pacer; the first message is due at once.
    pub fn new(pacing: Pacing) -> Pacer {
        Pacer {
            pacing,
            origin: None,
        }
    }

    /// Waits until the message stamped `stamp_ns` (in the stream's own
    /// clock) is due. Returns `false` if `shutdown` fired first.
    ///
    /// Due times are counted from the first message, not the previous one,
    /// so sleep overshoot does not accumulate into drift.
    pub async fn wait(&mut self, stamp_ns: i64, shutdown: &mut Shutdown) -> bool {
        let Pacing::Rate(rate) = self.pacing else {
            return !shutdown.is_shutdown();
        };
        let (wall0, t0) = *self.origin.get_or_insert((Instant::now(), stamp_ns));
        let ahead_s = (stamp_ns.saturating_sub(t0)) as f64 * 1e-9 / rate;
        // A stamp before the first one is due at once.
        let due = wall0 + Duration::try_from_secs_f64(ahead_s).unwrap_or(Duration::ZERO);
        tokio::select! {
            _ = tokio::time::sleep_until(due) => true,
            _ = shutdown.wait() => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn rate_scales_the_recorded_timing() {
        let (_trigger, mut shutdown) = Shutdown::new();
        // 2 s of recording at 100 times the speed: 20 ms of wall time.
        let mut pacer = Pacer::new(Pacing::Rate(100.0));
        let start = Instant::now();
        assert!(pacer.wait(1_000_000_000, &mut shutdown).await);
        assert!(pacer.wait(3_000_000_000, &mut shutdown).await);
        let took = start.elapsed();
        assert!(took >= Duration::from_millis(20), "{took:?}");
        assert!(took < Duration::from_secs(2), "{took:?}");
    }

    #[tokio::test]
    async fn shutdown_cuts_a_wait_short() {
        let (trigger, mut shutdown) = Shutdown::new();
        let mut pacer = Pacer::new(Pacing::Rate(1.0));
        assert!(pacer.wait(0, &mut shutdown).await);
        trigger.trigger();
        assert!(!pacer.wait(3_600_000_000_000, &mut shutdown).await);
        assert!(Pacing::new(0.0, false).is_err());
        assert_eq!(Pacing::new(f64::NAN, true), Ok(Pacing::FlatOut));
    }
}
