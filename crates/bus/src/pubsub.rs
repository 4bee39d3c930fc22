//! Typed publishers and subscribers: the envelope codec, sequence numbers,
//! validation and counting in one place, so that no service handles raw
//! bytes.

use crate::{BusError, HealthCounters, SequenceGaps};
use isfm_proto::{Envelope, Invalid, Message, Validate};
use std::marker::PhantomData;
use std::time::Duration;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;

/// How many received messages a subscriber buffers before Zenoh's receive
/// path waits for it: two seconds of 200 Hz IMU with room to spare, so a
/// slow consumer is noticed as latency, not as loss.
pub const DEFAULT_SUBSCRIBER_CAPACITY: usize = 4096;

/// Publishes messages of type `T` on one key, numbering them 0, 1, 2, … so
/// that a receiver sees loss as a gap.
pub struct TypedPublisher<T> {
    publisher: Publisher<'static>,
    /// A second publisher on the same key that drops for a full link,
    /// for [`TypedPublisher::put_as`]; the sequence numbers are shared.
    dropping: Option<Publisher<'static>>,
    key: String,
    seq: u64,
    counters: Option<HealthCounters>,
    cache: Option<crate::PublicationCache>,
    _type: PhantomData<fn(&T)>,
}

/// What a publisher does when a reader's link is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Congestion {
    /// Wait for room: nothing is lost, and a stalled reader holds the
    /// publisher (and, through it, every other reader) back until Zenoh
    /// closes the stalled link. For sources whose pace the readers set
    /// (flat out).
    Block,
    /// Drop the message for that reader (it sees a sequence gap and
    /// counts it): for streams at a clock's pace, where a gap is better
    /// than a stall.
    Drop,
}

impl Congestion {
    fn zenoh(self) -> zenoh::qos::CongestionControl {
        match self {
            Congestion::Block => zenoh::qos::CongestionControl::Block,
            Congestion::Drop => zenoh::qos::CongestionControl::Drop,
        }
    }
}

impl<T: Message> TypedPublisher<T> {
    /// Declares a publisher on `key` (build it with `isfm_proto::topics`),
    /// with [`declare_publisher`]'s settings.
    pub async fn new(session: &zenoh::Session, key: String) -> Result<Self, BusError> {
        Self::with_congestion(session, key, Congestion::Block).await
    }

    /// Declares a publisher on `key` that, when a reader cannot keep up,
    /// does as `congestion` says.
    pub async fn with_congestion(
        session: &zenoh::Session,
        key: String,
        congestion: Congestion,
    ) -> Result<Self, BusError> {
        let publisher = declare_publisher_with(session, &key, congestion).await?;
        Ok(TypedPublisher {
            publisher,
            dropping: None,
            key,
            seq: 0,
            counters: None,
            cache: None,
            _type: PhantomData,
        })
    }

    /// Declares a publisher on `key` that chooses at each put what to do
    /// with a reader that cannot keep up ([`TypedPublisher::put_as`]): a
    /// service whose pace its inputs set (the estimator) waits for slow
    /// readers when its inputs come flat out and drops for them when they
    /// come at a clock's pace.
    pub async fn adaptive(session: &zenoh::Session, key: String) -> Result<Self, BusError> {
        let mut p = Self::with_congestion(session, key, Congestion::Block).await?;
        p.dropping = Some(declare_publisher_with(session, &p.key, Congestion::Drop).await?);
        Ok(p)
    }

    /// Encodes and publishes one message as `congestion` says (on a
    /// publisher that is not [`TypedPublisher::adaptive`], as declared).
    pub async fn put_as(&mut self, msg: &T, congestion: Congestion) -> Result<(), BusError> {
        let bytes = isfm_proto::encode(self.seq, msg)?;
        self.send(bytes, congestion == Congestion::Drop).await
    }

    /// Counts every message put as `published` on `counters`.
    pub fn with_counters(mut self, counters: &HealthCounters) -> Self {
        self.counters = Some(counters.clone());
        self
    }

    /// Keeps every message put in `cache` too (which
    /// [`crate::PublicationCache::serve`] answers from).
    pub fn with_cache(mut self, cache: &crate::PublicationCache) -> Self {
        self.cache = Some(cache.clone());
        self
    }

    /// The key published on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The sequence number the next message gets.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Encodes and publishes one message.
    pub async fn put(&mut self, msg: &T) -> Result<(), BusError> {
        let bytes = isfm_proto::encode(self.seq, msg)?;
        self.put_encoded(bytes).await
    }

    /// Publishes bytes already encoded (replay, or tests that send
    /// malformed payloads on purpose). Still takes a sequence number.
    pub async fn put_encoded(&mut self, bytes: Vec<u8>) -> Result<(), BusError> {
        self.send(bytes, false).await
    }

    /// Puts on the dropping publisher when asked and there is one.
    async fn send(&mut self, bytes: Vec<u8>, dropping: bool) -> Result<(), BusError> {
        let publisher = match (&self.dropping, dropping) {
            (Some(d), true) => d,
            _ => &self.publisher,
        };
        if let Some(c) = &self.cache {
            // Cached before the put: a reader that sees the gap at once
            // must find the message.
            c.push(self.seq, &bytes);
        }
        publisher.put(bytes).await.map_err(|e| BusError::Put {
            key: self.key.clone(),
            reason: e.to_string(),
        })?;
        self.seq += 1;
        if let Some(c) = &self.counters {
            c.published();
        }
        Ok(())
    }

    /// Waits until at least one subscriber matches this publisher, or
    /// `timeout` passes (then `false`): see [`wait_for_subscriber`].
    pub async fn wait_for_subscriber(&self, timeout: Duration) -> Result<bool, BusError> {
        wait_for_subscriber(&self.publisher, timeout).await
    }

    /// A source's start: waits for a subscriber when `wait` says so, and
    /// goes on (with a warning) when none came in time, so that a source
    /// started before its consumers does not publish into the void.
    pub async fn wait_for_subscriber_or_warn(
        &self,
        wait: Option<Duration>,
    ) -> Result<(), BusError> {
        if let Some(wait) = wait {
            if !self.wait_for_subscriber(wait).await? {
                tracing::warn!(
                    key = self.key(),
                    ?wait,
                    "no subscriber yet; publishing anyway"
                );
            }
        }
        Ok(())
    }
}

/// Declares an untyped publisher on `key`, for services that forward wire
/// bytes (replay).
///
/// Congestion control is [`Congestion::Block`]: when a link is full the
/// put waits instead of dropping the message (Zenoh's default), so a
/// flat-out replay runs as fast as the consumers. A source at a clock's
/// pace declares [`Congestion::Drop`] instead ([`declare_publisher_with`],
/// [`crate::Pacing::congestion`]): a stalled reader would otherwise hold
/// every other one back for seconds, until Zenoh closes its link.
pub async fn declare_publisher(
    session: &zenoh::Session,
    key: &str,
) -> Result<Publisher<'static>, BusError> {
    declare_publisher_with(session, key, Congestion::Block).await
}

/// Declares an untyped publisher on `key` with the given [`Congestion`].
pub async fn declare_publisher_with(
    session: &zenoh::Session,
    key: &str,
    congestion: Congestion,
) -> Result<Publisher<'static>, BusError> {
    session
        .declare_publisher(key.to_owned())
        .congestion_control(congestion.zenoh())
        .await
        .map_err(|e| BusError::Declare {
            key: key.to_owned(),
            reason: e.to_string(),
        })
}

/// Waits until at least one subscriber matches `publisher`, or `timeout`
/// passes (then `false`). What a test or a flat-out source awaits instead
/// of sleeping before its first message.
pub async fn wait_for_subscriber(
    publisher: &Publisher<'_>,
    timeout: Duration,
) -> Result<bool, BusError> {
    let declare = |e: zenoh::Error| BusError::Declare {
        key: publisher.key_expr().to_string(),
        reason: e.to_string(),
    };
    let listener = publisher.matching_listener().await.map_err(declare)?;
    if publisher
        .matching_status()
        .await
        .map_err(declare)?
        .matching()
    {
        return Ok(true);
    }
    let wait = async {
        while let Ok(status) = listener.recv_async().await {
            if status.matching() {
                return true;
            }
        }
        false
    };
    Ok(tokio::time::timeout(timeout, wait).await.unwrap_or(false))
}

/// A plausibility check run on each decoded message.
type Check<T> = fn(&T) -> Result<(), Invalid>;

/// Receives messages of type `T` from a key expression: decodes, optionally
/// validates, counts `received` and `invalid` by cause on the service's
/// [`HealthCounters`] (and messages lost in sequence gaps as `gap`) and
/// logs each cause the first time it appears. Bad messages never reach the
/// caller.
pub struct TypedSubscriber<T> {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    key: String,
    counters: HealthCounters,
    validate: Option<Check<T>>,
    sequence: SequenceGaps,
}

impl<T: Message> TypedSubscriber<T> {
    /// Subscribes to `key` (a key or a key expression with wildcards).
    pub async fn new(
        session: &zenoh::Session,
        key: String,
        counters: &HealthCounters,
    ) -> Result<Self, BusError> {
        let subscriber = session
            .declare_subscriber(key.clone())
            .with(FifoChannel::new(DEFAULT_SUBSCRIBER_CAPACITY))
            .await
            .map_err(|e| BusError::Declare {
                key: key.clone(),
                reason: e.to_string(),
            })?;
        Ok(TypedSubscriber {
            subscriber,
            key,
            counters: counters.clone(),
            validate: None,
            sequence: SequenceGaps::new(),
        })
    }

    /// The key expression subscribed to.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The next valid message; `None` once the session is closed.
    pub async fn recv(&mut self) -> Option<Envelope<T>> {
        loop {
            let sample = self.subscriber.recv_async().await.ok()?;
            if let Some(msg) = self.accept(&sample) {
                return Some(msg);
            }
        }
    }

    /// A valid message already waiting, if any, without waiting.
    pub fn try_recv(&mut self) -> Option<Envelope<T>> {
        loop {
            let sample = self.subscriber.try_recv().ok()??;
            if let Some(msg) = self.accept(&sample) {
                return Some(msg);
            }
        }
    }

    /// How many messages are waiting (valid or not).
    pub fn backlog(&self) -> usize {
        self.subscriber.handler().len()
    }

    /// Decodes, validates and counts one sample.
    fn accept(&mut self, sample: &Sample) -> Option<Envelope<T>> {
        self.counters.received();
        let bytes = sample.payload().to_bytes();
        let envelope = match isfm_proto::decode::<T>(&bytes) {
            Ok(e) => e,
            Err(e) => {
                if self.counters.invalid(e.cause()) {
                    tracing::warn!(key = %sample.key_expr(), cause = e.cause(), error = %e,
                        "dropping malformed message (logged once per cause)");
                }
                return None;
            }
        };
        // A message that decodes carries its publisher's number, valid
        // payload or not: loss is judged before plausibility.
        self.sequence.observe(
            sample.key_expr().as_str(),
            envelope.header.seq,
            &self.counters,
        );
        if let Some(check) = self.validate {
            if let Err(e) = check(&envelope.payload) {
                if self.counters.invalid(e.cause()) {
                    tracing::warn!(key = %sample.key_expr(), cause = e.cause(), error = %e,
                        "dropping implausible message (logged once per cause)");
                }
                return None;
            }
        }
        self.counters.stamp(envelope.header.stamp_ns);
        Some(envelope)
    }
}

impl<T: Message + Validate> TypedSubscriber<T> {
    /// Also drops messages that fail [`Validate::validate`].
    pub fn validated(mut self) -> Self {
        self.validate = Some(|m: &T| m.validate());
        self
    }
}

/// Publishes messages of type `T` from any thread without awaiting: for a
/// latest-value stream sent from a subscriber's callback. Congestion drops
/// the message instead of blocking (a callback must not wait, and only the
/// newest value of such a stream matters).
pub struct LatestPublisher<T> {
    publisher: Publisher<'static>,
    key: String,
    seq: std::sync::atomic::AtomicU64,
    _type: PhantomData<fn(&T)>,
}

impl<T: Message> LatestPublisher<T> {
    /// Declares a publisher on `key` that drops under congestion.
    pub async fn new(session: &zenoh::Session, key: String) -> Result<Self, BusError> {
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(|e| BusError::Declare {
                key: key.clone(),
                reason: e.to_string(),
            })?;
        Ok(LatestPublisher {
            publisher,
            key,
            seq: std::sync::atomic::AtomicU64::new(0),
            _type: PhantomData,
        })
    }

    /// Encodes and publishes one message on the calling thread.
    pub fn put(&self, msg: &T) -> Result<(), BusError> {
        use zenoh::Wait;
        let n = self.seq.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let bytes = isfm_proto::encode(n, msg)?;
        self.publisher.put(bytes).wait().map_err(|e| BusError::Put {
            key: self.key.clone(),
            reason: e.to_string(),
        })
    }
}

/// A subscription whose messages are handled on Zenoh's receive thread
/// (or, for a publisher in the same process, on the publisher's), with no
/// channel and no async wake-up in between: for the few handlers whose
/// latency matters and that never block. Messages that do not decode are
/// skipped without counting, so use it beside a [`TypedSubscriber`] of
/// the same key that counts them; validating is the handler's call.
/// Dropping the returned handle ends the subscription.
pub async fn subscribe_callback<T, F>(
    session: &zenoh::Session,
    key: String,
    handle: F,
) -> Result<Subscriber<()>, BusError>
where
    T: Message,
    F: Fn(Envelope<T>) + Send + Sync + 'static,
{
    session
        .declare_subscriber(key.clone())
        .callback(move |sample: Sample| {
            let bytes = sample.payload().to_bytes();
            if let Ok(env) = isfm_proto::decode::<T>(&bytes) {
                handle(env);
            }
        })
        .await
        .map_err(|e| BusError::Declare {
            key,
            reason: e.to_string(),
        })
}
