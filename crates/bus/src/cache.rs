//! A publisher's recent messages, kept so that a reader cut off for a
//! while (a partition between vehicle and base station, a router restart)
//! can ask for what it missed instead of only counting it.
//!
//! The publisher side is a [`PublicationCache`]: the last N encoded
//! messages of one key by sequence number, answered on the query key
//! `isfm/{vehicle}/cache/{topic}` ([`cache_key`]) with the selector
//! parameters `from=A;to=B` (both included). The reader side is
//! [`recover`]: after a [`crate::Sequence::Gap`] it asks for the missing
//! range and gets back the messages, bytes as they were published.
//!
//! Own sequence numbers and a plain queryable rather than zenoh-ext's
//! advanced publisher: the wire stays isfm's (a recovered message is the
//! same bytes, with the same header, as the live one would have been), and
//! zenoh's `unstable` API stays out of the build.

use crate::BusError;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The query key under which `key`'s cache answers: `isfm/{vehicle}/cache/…`
/// for `isfm/{vehicle}/…`, so that it is not under any subscriber's topic
/// and an access-control rule can name it.
pub fn cache_key(key: &str) -> String {
    match key.split_once('/').and_then(|(root, rest)| {
        let (vehicle, topic) = rest.split_once('/')?;
        Some(format!("{root}/{vehicle}/cache/{topic}"))
    }) {
        Some(k) => k,
        None => format!("{key}/cache"),
    }
}

/// Encoded messages by sequence number, oldest first.
type Messages = VecDeque<(u64, Vec<u8>)>;

/// The last messages of one key, shared by the publisher (which adds) and
/// the queryable task (which answers).
#[derive(Clone, Debug)]
pub struct PublicationCache {
    inner: Arc<Mutex<Messages>>,
    capacity: usize,
}

impl PublicationCache {
    /// A cache of at most `capacity` messages (0 keeps nothing).
    pub fn new(capacity: usize) -> PublicationCache {
        PublicationCache {
            inner: Arc::new(Mutex::new(VecDeque::with_capacity(capacity.min(1 << 16)))),
            capacity,
        }
    }

    /// Keeps message `seq`, forgetting the oldest beyond the capacity.
    pub fn push(&self, seq: u64, bytes: &[u8]) {
        if self.capacity == 0 {
            return;
        }
        let mut q = self.lock();
        while q.len() >= self.capacity {
            q.pop_front();
        }
        q.push_back((seq, bytes.to_vec()));
    }

    /// The cached messages with `from <= seq <= to`, oldest first.
    pub fn range(&self, from: u64, to: u64) -> Vec<(u64, Vec<u8>)> {
        self.lock()
            .iter()
            .filter(|(s, _)| (from..=to).contains(s))
            .cloned()
            .collect()
    }

    /// How many messages are kept now.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether nothing is kept.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Messages> {
        // A panic while holding the lock leaves a valid deque behind.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Answers queries on [`cache_key`]`(key)` until the returned task is
    /// dropped or aborted: each reply is one cached message, on the cache
    /// key (a reply must match its query's key; the asker knows which
    /// topic it asked about).
    pub async fn serve(
        &self,
        session: &zenoh::Session,
        key: &str,
    ) -> Result<tokio::task::JoinHandle<()>, BusError> {
        let query_key = cache_key(key);
        let queryable = session
            .declare_queryable(query_key.clone())
            .await
            .map_err(|e| BusError::Declare {
                key: query_key.clone(),
                reason: e.to_string(),
            })?;
        let cache = self.clone();
        Ok(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let Some((from, to)) = parse_range(query.parameters().as_str()) else {
                    tracing::warn!(
                        query = %query.selector(),
                        "cache query without from=A;to=B: not answered"
                    );
                    continue;
                };
                for (_, bytes) in cache.range(from, to) {
                    if let Err(e) = query.reply(query_key.as_str(), bytes).await {
                        tracing::warn!(key = query_key, error = %e, "cache reply failed");
                        break;
                    }
                }
            }
        }))
    }
}

/// `from=A;to=B` (either order, other parameters ignored).
fn parse_range(parameters: &str) -> Option<(u64, u64)> {
    let p = zenoh::query::Parameters::from(parameters);
    let from = p.get("from")?.parse().ok()?;
    let to = p.get("to")?.parse().ok()?;
    (from <= to).then_some((from, to))
}

/// Asks `key`'s publication cache for messages `from..=to` and returns
/// the bytes it still had, in the order they came; waits at most
/// `timeout` for the last reply. An empty answer is not an error: the
/// cache may have forgotten them, or there is none.
pub async fn recover(
    session: &zenoh::Session,
    key: &str,
    from: u64,
    to: u64,
    timeout: Duration,
) -> Result<Vec<Vec<u8>>, BusError> {
    let selector = format!("{}?from={from};to={to}", cache_key(key));
    let replies = session
        .get(selector.as_str())
        // Every reply is on the same key: the default consolidation
        // would keep only the latest.
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|e| BusError::Declare {
            key: selector.clone(),
            reason: e.to_string(),
        })?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => out.push(sample.payload().to_bytes().into_owned()),
            Err(e) => {
                tracing::warn!(selector, error = %e.payload().try_to_string().unwrap_or_default(), "cache replied with an error");
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cache_keeps_the_last_messages_and_answers_ranges() {
        let c = PublicationCache::new(3);
        for seq in 0..5u64 {
            c.push(seq, &[seq as u8]);
        }
        assert_eq!(c.len(), 3);
        let got: Vec<u64> = c.range(0, 10).into_iter().map(|(s, _)| s).collect();
        assert_eq!(got, [2, 3, 4]);
        assert_eq!(c.range(3, 3), vec![(3, vec![3u8])]);
        assert!(PublicationCache::new(0).is_empty());
    }

    #[test]
    fn cache_keys_sit_beside_the_topics() {
        assert_eq!(cache_key("isfm/v1/state"), "isfm/v1/cache/state");
        assert_eq!(
            cache_key("isfm/v1/cam/0/features"),
            "isfm/v1/cache/cam/0/features"
        );
        assert_eq!(parse_range("from=4;to=9"), Some((4, 9)));
        assert_eq!(parse_range("to=9;from=4"), Some((4, 9)));
        assert_eq!(parse_range("from=9;to=4"), None);
        assert_eq!(parse_range("from=x;to=4"), None);
        assert_eq!(parse_range(""), None);
    }
}
