//! # isfm-bus: how every isfm service reaches the bus
//!
//! - [`ZenohArgs`]: the shared command-line arguments (`--zenoh-config`,
//!   `--mode`, `--connect`, `--listen`, `--no-multicast-scouting`,
//!   `--vehicle`, …) and their translation into a [`zenoh::Config`];
//!   [`open`] turns them into a session. No service calls `zenoh::open`
//!   itself.
//! - [`TypedPublisher`] / [`TypedSubscriber`]: the `isfm-proto` envelope
//!   codec with per-publisher sequence numbers on one side, decoding,
//!   validation and counting by cause on the other, loss seen as
//!   sequence gaps ([`SequenceGaps`]) counted as `gap`.
//! - [`HealthCounters`] and [`spawn_health`]: a service's counters,
//!   published as [`isfm_proto::Health`] about once a second.
//! - [`Events`]: a service's inputs, timer ticks and stop signal as one
//!   stream; [`run_cli`]: a service's command line around its `run`.
//! - [`Pacer`] and [`PacingArgs`]: replaying a recorded stream at its
//!   timing × a rate, or flat out, and the flags that say which.
//! - [`Shutdown`]: the stop signal a service's `run` takes (ctrl-c in
//!   `main`, a trigger in tests).
#![deny(missing_docs)]

mod args;
pub mod cache;
pub mod drain;
pub mod events;
mod health;
mod pacing;
mod pubsub;
pub mod router;
pub mod sequence;
mod shutdown;
mod state_file;
pub mod testing;

pub use args::{JsonArgs, Mode, OnOff, ZenohArgs};
pub use cache::PublicationCache;
pub use drain::{Behind, Drain, DrainWatch};
pub use events::{Event, Events};
pub use health::{
    finished_or_stopped, publish_health, spawn_health, with_health, HealthCounters, HEALTH_PERIOD,
};
pub use pacing::{Pacer, Pacing, PacingArgs};
pub use pubsub::{
    declare_publisher, declare_publisher_with, subscribe_callback, wait_for_subscriber, Congestion,
    LatestPublisher, TypedPublisher, TypedSubscriber, DEFAULT_SUBSCRIBER_CAPACITY,
};
/// The handle of a [`subscribe_callback`] subscription.
pub type CallbackSubscriber = zenoh::pubsub::Subscriber<()>;
pub use sequence::{Sequence, SequenceGaps};
pub use shutdown::{Shutdown, ShutdownTrigger};
pub use state_file::StateFile;
pub use zenoh::Session;

use std::path::PathBuf;

/// What can go wrong on the way to or on the bus.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// The config file is missing or does not parse.
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// Zenoh's message.
        reason: String,
    },
    /// A flag's value does not fit its config key.
    #[error("zenoh config key {key}: {reason}")]
    Config {
        /// The key.
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// Zenoh refused to open the session (an endpoint in use, a bad
    /// certificate, …).
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
    /// A publisher or subscriber could not be declared.
    #[error("cannot declare on {key}: {reason}")]
    Declare {
        /// The key expression.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] isfm_proto::EncodeError),
    /// A put failed (the session is closed).
    #[error("cannot publish on {key}: {reason}")]
    Put {
        /// The key.
        key: String,
        /// Zenoh's message.
        reason: String,
    },
}

/// Opens a Zenoh session as `args` say. Must run inside a multi-threaded
/// tokio runtime (Zenoh's own tasks need one).
pub async fn open(args: &ZenohArgs) -> Result<Session, BusError> {
    open_config(args.to_config()?).await
}

/// Opens a Zenoh session from a ready config.
pub async fn open_config(config: zenoh::Config) -> Result<Session, BusError> {
    let session = zenoh::open(config)
        .await
        .map_err(|e| BusError::Open(e.to_string()))?;
    tracing::debug!(zid = %session.zid(), "zenoh session open");
    Ok(session)
}

/// A service's command line around its `run`: a [`runtime`], a session
/// opened as `args` say, `work` on it, and the session closed afterwards
/// whatever `work` returned (its error first, if both fail).
pub fn with_session<T, F, Fut>(args: &ZenohArgs, work: F) -> anyhow::Result<T>
where
    F: FnOnce(Session) -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<T>>,
{
    use anyhow::Context;
    let rt = runtime().context("cannot start the tokio runtime")?;
    rt.block_on(async {
        let session = open(args).await?;
        let out = work(session.clone()).await;
        let closed = session.close().await;
        let out = out?;
        closed.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
        Ok(out)
    })
}

/// A service's whole command line around its `run`: a runtime, a session
/// opened as `zenoh` says, `work` on it with a [`Shutdown`] that fires on
/// ctrl-c or SIGTERM, the session closed afterwards, and the report's
/// one-line summary logged as `"{what} done: {report}"` (an error gets
/// `what` as its context).
pub fn run_cli<R, E, F, Fut>(zenoh: &ZenohArgs, what: &str, work: F) -> anyhow::Result<()>
where
    R: std::fmt::Display,
    E: Into<anyhow::Error>,
    F: FnOnce(Session, Shutdown) -> Fut,
    Fut: std::future::Future<Output = Result<R, E>>,
{
    with_session(zenoh, |session| async move {
        let report = work(session, Shutdown::ctrl_c())
            .await
            .map_err(|e| e.into().context(what.to_owned()))?;
        tracing::info!("{what} done: {report}");
        Ok(())
    })
}

/// The tokio runtime a service's `run_cli` drives its `run` on: multi-
/// threaded, because Zenoh's own tasks need it, and with timers and I/O.
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
}
