//! One event stream per service: its inputs, its timer ticks and the stop
//! signal as a single stream, after dora's node events. A service's loop
//! is then the same everywhere:
//!
//! ```ignore
//! let mut events = Events::new(shutdown)
//!     .input(imu, Input::Imu)
//!     .input(features, Input::Frame)
//!     .every(Duration::from_millis(100));
//! while let Some(event) = events.next().await {
//!     match event {
//!         Event::Input(input) => { /* use it */ }
//!         Event::Tick => { /* periodic work */ }
//!         Event::Stop => break,
//!     }
//! }
//! ```
//!
//! The stream ends (`None`) after [`Event::Stop`], or when an input's
//! session closes. When several inputs have messages waiting, the one
//! whose last message is oldest goes first: a consumer slower than its
//! inputs then takes them merged by time instead of letting one run ahead
//! of the other by a whole queue. The stop signal goes before anything
//! else, the ticks after the inputs.

use crate::{Shutdown, TypedSubscriber};
use isfm_proto::{Envelope, Message};
use std::future::Future;
use std::pin::Pin;
use std::task::Poll;
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

/// What a service wakes up for.
#[derive(Debug, PartialEq)]
pub enum Event<M> {
    /// A message from one of the inputs.
    Input(M),
    /// The timer of [`Events::every`] fired.
    Tick,
    /// The stop signal fired; the stream ends after this.
    Stop,
}

type Recv<'a, M> = Pin<Box<dyn Future<Output = Option<(i64, M)>> + Send + 'a>>;

/// One input of an event stream.
trait Source<M>: Send {
    /// The next message and its stamp; `None` once the session is closed.
    fn recv(&mut self) -> Recv<'_, M>;
    /// A message already waiting, if any, without waiting.
    fn try_recv(&mut self) -> Option<M>;
    /// How many messages are waiting.
    fn backlog(&self) -> usize;
}

struct Typed<T, M> {
    subscriber: TypedSubscriber<T>,
    wrap: fn(Envelope<T>) -> M,
}

impl<T: Message + Send + 'static, M: Send + 'static> Source<M> for Typed<T, M> {
    fn recv(&mut self) -> Recv<'_, M> {
        let wrap = self.wrap;
        Box::pin(async move {
            let env = self.subscriber.recv().await?;
            Some((env.header.stamp_ns, wrap(env)))
        })
    }

    fn try_recv(&mut self) -> Option<M> {
        self.subscriber.try_recv().map(self.wrap)
    }

    fn backlog(&self) -> usize {
        self.subscriber.backlog()
    }
}

struct Raw<M> {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    wrap: fn(Sample) -> M,
}

impl<M: Send + 'static> Source<M> for Raw<M> {
    fn recv(&mut self) -> Recv<'_, M> {
        let wrap = self.wrap;
        Box::pin(async move {
            let sample = self.subscriber.recv_async().await.ok()?;
            // Raw samples carry no stamp this side of decoding: they are
            // taken as they come.
            Some((i64::MIN, wrap(sample)))
        })
    }

    fn try_recv(&mut self) -> Option<M> {
        self.subscriber.try_recv().ok().flatten().map(self.wrap)
    }

    fn backlog(&self) -> usize {
        self.subscriber.handler().len()
    }
}

/// A service's inputs, ticks and stop signal as one stream (see the
/// module docs).
pub struct Events<M> {
    sources: Vec<Box<dyn Source<M>>>,
    /// The stamp of each source's last message.
    last_ns: Vec<i64>,
    tick: Option<tokio::time::Interval>,
    shutdown: Shutdown,
    ended: bool,
}

impl<M: Send + 'static> Events<M> {
    /// A stream with no inputs yet, that stops when `shutdown` fires.
    pub fn new(shutdown: Shutdown) -> Events<M> {
        Events {
            sources: Vec::new(),
            last_ns: Vec::new(),
            tick: None,
            shutdown,
            ended: false,
        }
    }

    /// Adds an input: the subscriber's valid messages, each turned into
    /// the service's message type by `wrap`.
    pub fn input<T: Message + Send + 'static>(
        mut self,
        subscriber: TypedSubscriber<T>,
        wrap: fn(Envelope<T>) -> M,
    ) -> Events<M> {
        self.sources.push(Box::new(Typed { subscriber, wrap }));
        self.last_ns.push(i64::MIN);
        self
    }

    /// Adds an input of undecoded samples (a recorder of every topic).
    pub fn raw(
        mut self,
        subscriber: Subscriber<FifoChannelHandler<Sample>>,
        wrap: fn(Sample) -> M,
    ) -> Events<M> {
        self.sources.push(Box::new(Raw { subscriber, wrap }));
        self.last_ns.push(i64::MIN);
        self
    }

    /// Adds a tick every `period` of wall time (a late tick is delayed,
    /// not bunched).
    pub fn every(mut self, period: Duration) -> Events<M> {
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        self.tick = Some(tick);
        self
    }

    /// The next event; `None` once the stream has ended (after
    /// [`Event::Stop`], or once an input's session is closed).
    pub async fn next(&mut self) -> Option<Event<M>> {
        if self.ended {
            return None;
        }
        let Events {
            sources,
            last_ns,
            tick,
            shutdown,
            ..
        } = self;
        let mut receiving: Vec<(usize, Recv<'_, M>)> = sources
            .iter_mut()
            .enumerate()
            .map(|(i, s)| (i, s.recv()))
            .collect();
        // The input that is behind first (stable: ties keep their order).
        receiving.sort_by_key(|(i, _)| last_ns[*i]);
        let mut stop = std::pin::pin!(shutdown.wait());
        let event = std::future::poll_fn(|cx| {
            if stop.as_mut().poll(cx).is_ready() {
                return Poll::Ready(Some(Event::Stop));
            }
            for (i, r) in receiving.iter_mut() {
                if let Poll::Ready(got) = r.as_mut().poll(cx) {
                    return Poll::Ready(got.map(|(stamp, m)| {
                        last_ns[*i] = stamp;
                        Event::Input(m)
                    }));
                }
            }
            if let Some(t) = tick.as_mut() {
                if t.poll_tick(cx).is_ready() {
                    return Poll::Ready(Some(Event::Tick));
                }
            }
            Poll::Pending
        })
        .await;
        if matches!(event, None | Some(Event::Stop)) {
            self.ended = true;
        }
        event
    }

    /// What the inputs had already received and not yet delivered, without
    /// waiting: for a service that finishes what arrived before its stop
    /// signal (the logger records it) but not what arrives after.
    pub fn backlog(&mut self) -> Vec<M> {
        let mut out = Vec::new();
        for s in &mut self.sources {
            for _ in 0..s.backlog() {
                match s.try_recv() {
                    Some(m) => out.push(m),
                    None => break,
                }
            }
        }
        out
    }
}
