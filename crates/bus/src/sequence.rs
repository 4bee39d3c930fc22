//! Loss seen as sequence gaps: every publisher numbers its messages 0, 1,
//! 2, … per key, so a receiver that sees 7 after 4 knows two were lost on
//! the way (congestion, a router restart, a partition) even though nobody
//! on the path said so.

use crate::HealthCounters;
use std::collections::HashMap;

/// The `dropped` cause under which messages lost in a sequence gap are
/// counted on a service's health topic.
pub const GAP: &str = "gap";

/// Keys followed at most; a sender that invents keys under a wildcard
/// cannot grow the table without bound (it is cleared and starts again).
const MAX_KEYS: usize = 4096;

/// What one message's sequence number says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sequence {
    /// The first message seen on this key, or the one after the last.
    InOrder,
    /// This many messages before it never arrived.
    Gap(u64),
    /// The number went back: the publisher restarted (or a second one
    /// shares the key). Loss across a restart cannot be told.
    Restarted,
}

/// Follows the sequence numbers of each key and counts what is lost as
/// [`GAP`] on the service's counters.
#[derive(Debug, Default)]
pub struct SequenceGaps {
    next: HashMap<String, u64>,
}

impl SequenceGaps {
    /// A table that has seen nothing.
    pub fn new() -> SequenceGaps {
        SequenceGaps::default()
    }

    /// Takes in message `seq` of `key`; a gap is counted on `counters`
    /// (every lost message once) and a restart logged.
    pub fn observe(&mut self, key: &str, seq: u64, counters: &HealthCounters) -> Sequence {
        let verdict = self.check(key, seq);
        if let Sequence::Gap(n) = verdict {
            count_lost(key, n, counters);
        }
        verdict
    }

    /// As [`SequenceGaps::observe`], but a gap is left for the caller to
    /// count ([`count_lost`]) once it knows how much of it it could get
    /// back (from a [`crate::PublicationCache`]).
    pub fn check(&mut self, key: &str, seq: u64) -> Sequence {
        let expected = self.next.get(key).copied();
        let verdict = match expected {
            None => Sequence::InOrder,
            Some(e) if seq == e => Sequence::InOrder,
            Some(e) if seq > e => Sequence::Gap(seq - e),
            Some(_) => Sequence::Restarted,
        };
        if verdict == Sequence::Restarted {
            tracing::info!(
                key,
                seq,
                "sequence number went back: the publisher restarted"
            );
        }
        if expected.is_none() && self.next.len() >= MAX_KEYS {
            self.next.clear();
        }
        self.next.insert(key.to_owned(), seq.saturating_add(1));
        verdict
    }
}

/// Counts `n` messages of `key` as lost ([`GAP`]), warning the first time.
pub fn count_lost(key: &str, n: u64, counters: &HealthCounters) {
    if n > 0 && counters.dropped_many(GAP, n) {
        tracing::warn!(
            key,
            lost = n,
            "sequence gap: messages lost on the way (logged once; counted as `gap`)"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_the_lost_and_restarts_start_again() {
        let h = HealthCounters::new("t");
        let mut s = SequenceGaps::new();
        let verdicts: Vec<Sequence> = [
            (0, "a"),
            (1, "a"),
            (5, "a"),
            (0, "b"),
            (6, "a"),
            (0, "a"),
            (2, "a"),
        ]
        .into_iter()
        .map(|(seq, key)| s.observe(key, seq, &h))
        .collect();
        assert_eq!(
            verdicts,
            [
                Sequence::InOrder,
                Sequence::InOrder,
                Sequence::Gap(3),
                Sequence::InOrder,
                Sequence::InOrder,
                Sequence::Restarted,
                Sequence::Gap(1),
            ]
        );
        assert_eq!(h.dropped_count(GAP), 4);
        // A subscriber that joins late starts from what it first sees.
        let mut late = SequenceGaps::new();
        assert_eq!(late.observe("a", 1000, &h), Sequence::InOrder);
    }
}
