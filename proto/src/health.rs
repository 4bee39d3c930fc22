//! Service health.
//!
//! Every service publishes one on [`crate::topics::health`] about once a
//! second, and a last one when it stops. Subscribed by the logger and by
//! operators.

use serde::{Deserialize, Serialize};

/// A counter with the reason it counts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CauseCount {
    /// Short stable label, e.g. `malformed_payload`, `non_finite`,
    /// `time_backwards`, `late`.
    pub cause: String,
    /// How many, since the service started.
    pub count: u64,
}

/// A service's counters.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Health {
    /// Sensor-clock time of the newest data the service handled (0 before
    /// any), ns.
    pub stamp_ns: i64,
    /// The service's name (`estimator`, `tracker`, …).
    pub service: String,
    /// Milliseconds since the service started (wall clock).
    pub uptime_ms: u64,
    /// Messages received.
    pub received: u64,
    /// Messages published.
    pub published: u64,
    /// Well-formed input that was not used, by cause (late, overflow, …).
    /// `gap` counts messages that never arrived: the numbers missing
    /// between two a publisher sent on one key.
    pub dropped: Vec<CauseCount>,
    /// Malformed or implausible input, by cause.
    pub invalid: Vec<CauseCount>,
    /// One line on the service's state, for an operator.
    pub status: String,
}

impl crate::Message for Health {
    const KIND: crate::MessageKind = crate::MessageKind::Health;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}

impl Health {
    /// What the counters say, in one line: messages in and out, and the
    /// dropped and invalid ones by cause.
    pub fn summary(&self) -> String {
        let causes = |c: &[CauseCount]| -> String {
            if c.is_empty() {
                return "none".to_owned();
            }
            c.iter()
                .map(|c| format!("{} {}", c.cause, c.count))
                .collect::<Vec<_>>()
                .join(", ")
        };
        format!(
            "received {}, published {}, dropped: {}, invalid: {}",
            self.received,
            self.published,
            causes(&self.dropped),
            causes(&self.invalid)
        )
    }
}
