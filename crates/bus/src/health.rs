//! A service's counters and the task that publishes them as
//! [`isfm_proto::Health`] about once a second.

use crate::{BusError, Shutdown, TypedPublisher};
use isfm_proto::{CauseCount, Health, VehicleId};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How often health is published.
pub const HEALTH_PERIOD: Duration = Duration::from_secs(1);

#[derive(Debug, Default)]
struct Counts {
    stamp_ns: i64,
    received: u64,
    published: u64,
    // BTreeMap, so the causes come out in the same order every time.
    dropped: BTreeMap<String, u64>,
    invalid: BTreeMap<String, u64>,
    status: String,
}

/// The counters of one service, shared by its tasks (clone it freely: the
/// clones count into the same numbers).
#[derive(Clone, Debug)]
pub struct HealthCounters {
    service: Arc<str>,
    started: Instant,
    counts: Arc<Mutex<Counts>>,
}

impl HealthCounters {
    /// Counters for the service called `service` (`imu-ingest`, `logger`,
    /// …: the last chunk of its health topic).
    pub fn new(service: &str) -> HealthCounters {
        HealthCounters {
            service: service.into(),
            started: Instant::now(),
            counts: Arc::new(Mutex::new(Counts {
                status: "starting".to_owned(),
                ..Counts::default()
            })),
        }
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }

    fn lock(&self) -> MutexGuard<'_, Counts> {
        // A panic elsewhere while holding the lock leaves plain integers
        // behind, which are still worth reporting.
        self.counts.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Counts one message received (valid or not).
    pub fn received(&self) {
        self.lock().received += 1;
    }

    /// Counts one message published.
    pub fn published(&self) {
        self.lock().published += 1;
    }

    /// Counts one well-formed message not used, by cause. Returns `true` the
    /// first time this cause is seen, so the caller can log it once.
    pub fn dropped(&self, cause: &str) -> bool {
        bump(&mut self.lock().dropped, cause)
    }

    /// Counts `n` messages not used (lost in a sequence gap, …), by
    /// cause; `true` the first time this cause is seen.
    pub fn dropped_many(&self, cause: &str, n: u64) -> bool {
        let mut c = self.lock();
        let first = !c.dropped.contains_key(cause);
        *c.dropped.entry(cause.to_owned()).or_insert(0) += n;
        first
    }

    /// Counts one malformed or implausible message, by cause. Returns `true`
    /// the first time this cause is seen, so the caller can log it once.
    pub fn invalid(&self, cause: &str) -> bool {
        bump(&mut self.lock().invalid, cause)
    }

    /// Records the sensor time of the newest data handled.
    pub fn stamp(&self, stamp_ns: i64) {
        let mut c = self.lock();
        c.stamp_ns = c.stamp_ns.max(stamp_ns);
    }

    /// Sets the one-line status an operator reads.
    pub fn set_status(&self, status: impl Into<String>) {
        self.lock().status = status.into();
    }

    /// How many messages of this cause were counted invalid so far.
    pub fn invalid_count(&self, cause: &str) -> u64 {
        self.lock().invalid.get(cause).copied().unwrap_or(0)
    }

    /// How many messages of this cause were counted dropped so far.
    pub fn dropped_count(&self, cause: &str) -> u64 {
        self.lock().dropped.get(cause).copied().unwrap_or(0)
    }

    /// The counters as a health message.
    pub fn snapshot(&self) -> Health {
        let c = self.lock();
        let list = |m: &BTreeMap<String, u64>| {
            m.iter()
                .map(|(cause, count)| CauseCount {
                    cause: cause.clone(),
                    count: *count,
                })
                .collect()
        };
        Health {
            stamp_ns: c.stamp_ns,
            service: self.service.to_string(),
            uptime_ms: u64::try_from(self.started.elapsed().as_millis()).unwrap_or(u64::MAX),
            received: c.received,
            published: c.published,
            dropped: list(&c.dropped),
            invalid: list(&c.invalid),
            status: c.status.clone(),
        }
    }
}

fn bump(map: &mut BTreeMap<String, u64>, cause: &str) -> bool {
    match map.get_mut(cause) {
        Some(n) => {
            *n += 1;
            false
        }
        None => {
            map.insert(cause.to_owned(), 1);
            true
        }
    }
}

/// Publishes `counters` on `isfm/{vehicle}/health/{service}` every
/// [`HEALTH_PERIOD`], and once more when `shutdown` fires, then returns.
/// Spawn it next to the service's work.
pub async fn publish_health(
    session: zenoh::Session,
    vehicle: VehicleId,
    counters: HealthCounters,
    mut shutdown: Shutdown,
) -> Result<(), BusError> {
    let key = isfm_proto::topics::health(&vehicle, counters.service());
    // Periodic: a reader that stalls loses one (it sees the gap), and the
    // service never waits for it.
    let mut publisher =
        TypedPublisher::<Health>::with_congestion(&session, key, crate::Congestion::Drop).await?;
    let mut tick = tokio::time::interval(HEALTH_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => publisher.put(&counters.snapshot()).await?,
            _ = shutdown.wait() => break,
        }
    }
    // The last word: the final counts, so a recording shows how it ended.
    publisher.put(&counters.snapshot()).await
}

/// Spawns [`publish_health`] on the current runtime, logging its error.
pub fn spawn_health(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    counters: &HealthCounters,
    shutdown: &Shutdown,
) -> tokio::task::JoinHandle<()> {
    let (session, vehicle, counters, shutdown) = (
        session.clone(),
        vehicle.clone(),
        counters.clone(),
        shutdown.clone(),
    );
    tokio::spawn(async move {
        if let Err(e) = publish_health(session, vehicle, counters, shutdown).await {
            tracing::warn!(error = %e, "health publisher stopped");
        }
    })
}

/// Runs a service's `work` with its health task beside it: health goes
/// out about once a second while `work` runs; when it ends, `status` says
/// how in the counters' status line, and the task sends a last message with
/// the final counts before this returns. Every service's `run` has this
/// shape, so a watcher reads all of them the same way.
pub async fn with_health<T, E>(
    session: &zenoh::Session,
    vehicle: &VehicleId,
    counters: &HealthCounters,
    work: impl std::future::Future<Output = Result<T, E>>,
    status: impl FnOnce(&Result<T, E>) -> String,
) -> Result<T, E> {
    let (done, health_shutdown) = Shutdown::new();
    let health = spawn_health(session, vehicle, counters, &health_shutdown);
    let result = work.await;
    counters.set_status(status(&result));
    done.trigger();
    if health.await.is_err() {
        tracing::warn!("health task panicked");
    }
    result
}

/// The status line of a service whose work returns whether shutdown cut it
/// short: "finished", "stopped" or "failed: …".
pub fn finished_or_stopped<E: std::fmt::Display>(result: &Result<bool, E>) -> String {
    match result {
        Ok(false) => "finished".to_owned(),
        Ok(true) => "stopped".to_owned(),
        Err(e) => format!("failed: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn causes_are_counted_and_first_seen_once() {
        let h = HealthCounters::new("test");
        assert!(h.invalid("non_finite"));
        assert!(!h.invalid("non_finite"));
        assert!(h.dropped("late"));
        h.received();
        h.stamp(5);
        h.stamp(3);
        let s = h.snapshot();
        assert_eq!(s.service, "test");
        assert_eq!(s.received, 1);
        assert_eq!(s.stamp_ns, 5);
        assert_eq!(
            s.invalid,
            vec![CauseCount {
                cause: "non_finite".into(),
                count: 2
            }]
        );
        assert_eq!(s.dropped[0].cause, "late");
    }
}
