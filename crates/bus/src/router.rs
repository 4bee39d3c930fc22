//! `isfm router`: a Zenoh session in router mode from our own binary, where
//! vehicles and base stations meet, so that no separate `zenohd` install is
//! needed.

use crate::{BusError, Mode, Shutdown, ZenohArgs};

/// Where a router listens when neither `--listen` nor a file says: Zenoh's
/// usual port, on loopback only. Where vehicles and base stations meet
/// across hosts, say so: `--listen tcp/0.0.0.0:7447`, or a config file.
pub const DEFAULT_ROUTER_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Arguments of `isfm router`.
#[derive(Clone, Debug, clap::Args)]
pub struct RouterArgs {
    /// How to reach the bus; `--mode` is forced to `router`.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RouterArgs {
    /// The session arguments with the mode set to router and the default
    /// listen endpoint when neither the flags nor a file give one.
    pub fn router_args(&self) -> ZenohArgs {
        let mut z = self.zenoh.clone();
        z.mode = Some(Mode::Router);
        if z.listen.is_empty() && z.zenoh_config.is_none() {
            z.listen.push(DEFAULT_ROUTER_LISTEN.to_owned());
        }
        z
    }
}

/// Runs a router until `shutdown` fires, then closes the session.
pub async fn run(args: &RouterArgs, mut shutdown: Shutdown) -> Result<(), BusError> {
    let z = args.router_args();
    let session = crate::open(&z).await?;
    tracing::info!(zid = %session.zid(), listen = ?z.listen, "router running");
    shutdown.wait().await;
    session
        .close()
        .await
        .map_err(|e| BusError::Open(format!("closing the router: {e}")))?;
    tracing::info!("router stopped");
    Ok(())
}

/// `isfm router`: builds a runtime and runs [`run`] until ctrl-c.
pub fn run_cli(args: RouterArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let rt = crate::runtime().context("cannot start the tokio runtime")?;
    rt.block_on(async { run(&args, Shutdown::ctrl_c()).await })?;
    Ok(())
}
