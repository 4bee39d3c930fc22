//! A live view of isfm for [Foxglove](https://foxglove.dev): a WebSocket
//! server speaking Foxglove's ws-protocol v1 ([`protocol`], [`server`])
//! with the channels of [`view`] — the IMU pose and the world → IMU
//! transform (the recording's own messages), the trajectory so far, the
//! position's covariance ellipsoid, the points in the state, the
//! calibration's convergence and the validator's metrics.
//!
//! `isfm run`, `isfm demo` and `isfm validator` take `--live IP:PORT`
//! ([`LiveArgs`]); the first two feed a [`LiveView`] directly or through
//! the bus ([`bus::show`]). Nothing here waits for a client: a client that
//! falls behind loses messages (counted), never the estimator time.
//!
//! Implemented on `tokio-tungstenite` rather than the `foxglove` crate:
//! that crate builds here, but drops a slow client's messages without a
//! count the caller can read, and brings a protobuf and MCAP stack this
//! server does not use.

#![deny(missing_docs)]

pub mod bus;
pub mod protocol;
pub mod scene;
pub mod server;
pub mod view;

pub use server::{LiveHandle, LiveServer};
pub use view::{LiveView, Reference};

use anyhow::Context;
use std::net::SocketAddr;
use std::time::Duration;

/// `--live`, shared by the commands that serve a live view.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct LiveArgs {
    /// Serve a live view for Foxglove (ws-protocol v1) on this address,
    /// an explicit IP:PORT such as 127.0.0.1:8765 (port 0 picks a free one
    /// and logs it); in Foxglove: Open connection → Foxglove WebSocket →
    /// ws://127.0.0.1:8765. 0.0.0.0 opens it to every host that can reach
    /// this one.
    #[arg(long, value_name = "IP:PORT", value_parser = parse_addr)]
    pub live: Option<SocketAddr>,
}

/// `--live`'s value: an IP address and a port, nothing else (no host name
/// to resolve, no bare port that would pick an interface for the user).
pub fn parse_addr(s: &str) -> Result<SocketAddr, String> {
    s.parse::<SocketAddr>()
        .map_err(|_| format!("{s:?}: expected IP:PORT, e.g. 127.0.0.1:8765 or [::1]:8765"))
}

/// How long a closing server lets its clients receive what was queued.
pub const CLOSE_GRACE: Duration = Duration::from_secs(2);

/// Starts the server of `vehicle`'s live view on `addr` on the current
/// runtime, and says where (the line a user, and the tests, look for).
pub async fn start(addr: SocketAddr, vehicle: &str) -> anyhow::Result<LiveServer> {
    if addr.ip().is_unspecified() {
        tracing::warn!(%addr, "live view: listening on every interface, as asked");
    }
    let server = LiveServer::bind(addr, view::channels(vehicle))
        .await
        .context("starting the live view")?;
    tracing::info!(
        "live view on ws://{} (Foxglove: Open connection → Foxglove WebSocket)",
        server.local_addr()
    );
    Ok(server)
}

/// A live view for a caller without a runtime (`isfm run`'s loop): the
/// server on a runtime of its own with one worker thread, so that it
/// takes no core from the filter but the one it needs.
pub struct BlockingLive {
    runtime: tokio::runtime::Runtime,
    server: LiveServer,
}

impl BlockingLive {
    /// Starts the server on `addr` for `vehicle`.
    pub fn start(addr: SocketAddr, vehicle: &str) -> anyhow::Result<BlockingLive> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("isfm-live")
            .enable_all()
            .build()
            .context("starting the live view's runtime")?;
        let server = runtime.block_on(start(addr, vehicle))?;
        Ok(BlockingLive { runtime, server })
    }

    /// The producer's handle.
    pub fn handle(&self) -> LiveHandle {
        self.server.handle()
    }

    /// Lets the clients receive what is queued, closes them and stops.
    pub fn close(self) {
        let BlockingLive { runtime, server } = self;
        runtime.block_on(server.close(CLOSE_GRACE));
    }
}

#[cfg(test)]
mod tests {
    use super::parse_addr;

    #[test]
    fn live_takes_only_an_explicit_address_and_port() {
        assert_eq!(parse_addr("127.0.0.1:8765").unwrap().port(), 8765);
        assert!(parse_addr("[::1]:0").is_ok());
        for bad in ["8765", "localhost:8765", "127.0.0.1", ":8765", ""] {
            assert!(parse_addr(bad).is_err(), "{bad:?}");
        }
    }
}
