//! A source's end: waiting until what it published has been handled.
//!
//! A put returns once the message is queued, and Zenoh batches small
//! messages: a source that closes its session right after its last put
//! takes the messages still queued with it, thousands of them flat out.
//! Nothing on the bus
//! acknowledges a message, but every service says on its health topic
//! the sensor time of the newest data it has handled; a source waits,
//! before it closes, until every service that takes input has handled
//! its last stamp, or a timeout passes, and says which did not.

use crate::{BusError, HealthCounters, TypedSubscriber, HEALTH_PERIOD};
use isfm_proto::{topics, Health, VehicleId};
use std::collections::HashMap;
use std::time::Duration;

/// Follows the health of every service of a vehicle from a source's start.
pub struct DrainWatch {
    health: TypedSubscriber<Health>,
    own: String,
    latest: HashMap<String, Health>,
}

/// A service that had not handled the source's last stamp when the wait
/// ended.
#[derive(Clone, Debug, PartialEq)]
pub struct Behind {
    /// The service.
    pub service: String,
    /// The newest sensor time it had handled, ns.
    pub stamp_ns: i64,
}

impl DrainWatch {
    /// Starts following `vehicle`'s health topics; `own` is the source's
    /// own service name, left out.
    pub async fn new(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        own: &str,
    ) -> Result<DrainWatch, BusError> {
        // Its own counters: the source's `received` counts its inputs.
        let counters = HealthCounters::new(own);
        let health = TypedSubscriber::new(session, topics::health_all(vehicle), &counters).await?;
        Ok(DrainWatch {
            health,
            own: own.to_owned(),
            latest: HashMap::new(),
        })
    }

    fn take(&mut self, h: Health) {
        if h.service != self.own {
            self.latest.insert(h.service.clone(), h);
        }
    }

    /// The services still to catch up with `last_ns`: those that have
    /// received input, are not stopped, and report an older stamp.
    fn behind(&self, last_ns: i64) -> Vec<Behind> {
        let mut v: Vec<Behind> = self
            .latest
            .values()
            .filter(|h| h.received > 0 && !is_stopped(h) && h.stamp_ns < last_ns)
            .map(|h| Behind {
                service: h.service.clone(),
                stamp_ns: h.stamp_ns,
            })
            .collect();
        v.sort_by(|a, b| a.service.cmp(&b.service));
        v
    }

    /// Waits until every service that takes input has handled data up to
    /// `last_ns`, as long as one of those behind keeps moving: the wait
    /// ends when none has for `stall` (a slow consumer is waited for, a
    /// stuck or gone one is not). Returns those that had not caught up.
    pub async fn wait(&mut self, last_ns: i64, stall: Duration) -> Vec<Behind> {
        // Every live service sends its health once a period: one period
        // and a half after the end, every consumer has been heard from
        // with what it had by then, even one that had said nothing yet.
        let heard = tokio::time::Instant::now() + HEALTH_PERIOD + HEALTH_PERIOD / 2;
        while let Ok(Some(h)) = tokio::time::timeout_at(heard, self.health.recv()).await {
            self.take(h.payload);
        }
        let mut deadline = tokio::time::Instant::now() + stall;
        loop {
            let behind = self.behind(last_ns);
            if behind.is_empty() {
                return behind;
            }
            match tokio::time::timeout_at(deadline, self.health.recv()).await {
                Ok(Some(h)) => {
                    let moved = behind
                        .iter()
                        .any(|b| b.service == h.payload.service && h.payload.stamp_ns > b.stamp_ns);
                    if moved {
                        deadline = tokio::time::Instant::now() + stall;
                    }
                    self.take(h.payload);
                }
                Ok(None) | Err(_) => return behind,
            }
        }
    }
}

/// A source's drain at its end, as its `--drain-timeout` asks: `None`
/// when it asked for none.
pub struct Drain {
    watch: Option<DrainWatch>,
    stall: Duration,
}

impl Drain {
    /// Starts following the consumers' health when `stall` is set; call
    /// it before the first message, so that every consumer is heard from.
    pub async fn start(
        session: &zenoh::Session,
        vehicle: &VehicleId,
        own: &str,
        stall: Option<Duration>,
    ) -> Result<Drain, BusError> {
        let watch = match stall {
            Some(_) => Some(DrainWatch::new(session, vehicle, own).await?),
            None => None,
        };
        Ok(Drain {
            watch,
            stall: stall.unwrap_or_default(),
        })
    }

    /// Waits for the consumers to have handled `last_ns` (see
    /// [`DrainWatch::wait`]) and warns of each that had not; returns
    /// them.
    pub async fn finish(&mut self, last_ns: i64) -> Vec<Behind> {
        let Some(watch) = &mut self.watch else {
            return Vec::new();
        };
        let behind = watch.wait(last_ns, self.stall).await;
        for b in &behind {
            tracing::warn!(
                service = b.service,
                behind_s = last_ns.saturating_sub(b.stamp_ns) as f64 * 1e-9,
                stall = ?self.stall,
                "had not handled the last message when the drain wait ended"
            );
        }
        behind
    }
}

fn is_stopped(h: &Health) -> bool {
    h.status.starts_with("stopped") || h.status.starts_with("failed") || h.status == "finished"
}
