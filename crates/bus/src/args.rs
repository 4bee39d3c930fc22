//! The command-line arguments every service shares to reach the bus, and
//! their translation into a [`zenoh::Config`].
//!
//! The argument names follow the Zenoh examples (`--mode`, `--connect`,
//! `--listen`, `--no-multicast-scouting`, `--cfg KEY:VALUE`) so that whoever
//! knows `z_pub` knows these; the Zenoh file is `--zenoh-config`, because
//! `--config` is isfm's own configuration file on every command. A config file is read first; the
//! flags then override its keys, so one file per site plus a few flags per
//! process is enough.

use crate::BusError;
use isfm_proto::VehicleId;
use std::path::PathBuf;

/// What a Zenoh session is to the others.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Talks directly to other peers (the embedded default, no router
    /// needed).
    Peer,
    /// Talks only through a router.
    Client,
    /// Routes for clients and peers: where vehicles and base stations meet.
    Router,
}

impl Mode {
    /// The name Zenoh's config uses.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// On or off, for `--scouting`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

/// How to reach the bus: flatten this into every service's arguments with
/// `#[command(flatten)]`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ZenohArgs {
    /// A Zenoh configuration file (JSON5, see `deploy/*.json5`); the flags
    /// below override its keys.
    #[arg(long, value_name = "FILE", env = "ISFM_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// The session's mode; the file's (or Zenoh's default, peer) when absent.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// An endpoint to connect to, e.g. `tcp/127.0.0.1:7447`; repeatable.
    #[arg(short = 'e', long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// An endpoint to listen on, e.g. `tcp/0.0.0.0:7447`; repeatable.
    /// Without it and without a file, a peer listens on loopback only
    /// (`tcp/127.0.0.1:0`, a router on `tcp/127.0.0.1:7447`): nothing is
    /// reachable from another host unless a flag or the file says so.
    #[arg(short = 'l', long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Disable multicast scouting (the same as `--scouting off`): peers are
    /// then found only through `--connect`, the way tests and containers
    /// without multicast need it.
    #[arg(long, conflicts_with = "scouting")]
    pub no_multicast_scouting: bool,
    /// Multicast scouting on or off; the file's when absent, and off
    /// without a file (Zenoh's own default, on, answers anyone on the
    /// LAN).
    #[arg(long, value_enum, value_name = "on|off")]
    pub scouting: Option<OnOff>,
    /// Any other Zenoh config key as `KEY:JSON5VALUE`, e.g.
    /// `--cfg 'transport/unicast/max_links:2'`; repeatable, applied last.
    #[arg(long = "cfg", value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
    /// The vehicle whose topics (`isfm/{vehicle}/…`) this process reads and
    /// writes.
    #[arg(long, default_value = "isfm0", env = "ISFM_VEHICLE")]
    pub vehicle: VehicleId,
}

impl ZenohArgs {
    /// A peer with multicast scouting off that listens on `listen` and
    /// connects to `connect`: what tests and `isfm demo` use.
    pub fn loopback_peer(listen: &[String], connect: &[String]) -> ZenohArgs {
        ZenohArgs {
            mode: Some(Mode::Peer),
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            no_multicast_scouting: true,
            ..ZenohArgs::default()
        }
    }

    /// Whether multicast scouting was switched on (`Some(true)`), off
    /// (`Some(false)`) or left to the file.
    pub fn multicast_scouting(&self) -> Option<bool> {
        if self.no_multicast_scouting {
            return Some(false);
        }
        self.scouting.map(|s| s == OnOff::On)
    }

    /// Builds the Zenoh configuration: the file (or, without one, Zenoh's
    /// defaults closed down to loopback: no multicast scouting, listening
    /// on 127.0.0.1 only), then each flag on top. Every error names the
    /// file or key at fault.
    pub fn to_config(&self) -> Result<zenoh::Config, BusError> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::ConfigFile {
                path: path.clone(),
                reason: e.to_string(),
            })?,
            None => {
                let mut c = zenoh::Config::default();
                insert(&mut c, "scouting/multicast/enabled", "false")?;
                let local = match self.mode {
                    Some(Mode::Router) => Some("tcp/127.0.0.1:7447"),
                    Some(Mode::Client) => None,
                    Some(Mode::Peer) | None => Some("tcp/127.0.0.1:0"),
                };
                if let Some(ep) = local {
                    insert(&mut c, "listen/endpoints", &json_list(&[ep.to_owned()]))?;
                }
                c
            }
        };
        if let Some(mode) = self.mode {
            insert(&mut config, "mode", &json_string(mode.as_str()))?;
        }
        if !self.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if let Some(on) = self.multicast_scouting() {
            insert(
                &mut config,
                "scouting/multicast/enabled",
                if on { "true" } else { "false" },
            )?;
        }
        for kv in &self.cfg {
            let (key, value) = kv.split_once(':').ok_or_else(|| BusError::Config {
                key: kv.clone(),
                reason: "expected KEY:VALUE".to_owned(),
            })?;
            insert(&mut config, key, value)?;
        }
        Ok(config)
    }
}

impl TryFrom<&ZenohArgs> for zenoh::Config {
    type Error = BusError;
    fn try_from(args: &ZenohArgs) -> Result<Self, Self::Error> {
        args.to_config()
    }
}

fn insert(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), BusError> {
    config
        .insert_json5(key, value)
        .map_err(|e| BusError::Config {
            key: key.to_owned(),
            reason: format!("{value}: {e}"),
        })
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_owned()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::Array(
        items
            .iter()
            .map(|s| serde_json::Value::String(s.clone()))
            .collect(),
    )
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        zenoh: ZenohArgs,
    }

    #[test]
    fn flags_land_in_the_config() {
        let cli = Cli::try_parse_from([
            "x",
            "--mode",
            "client",
            "--connect",
            "tcp/127.0.0.1:7447",
            "--listen",
            "tcp/127.0.0.1:0",
            "--no-multicast-scouting",
            "--vehicle",
            "mav-2",
        ])
        .unwrap();
        let config = cli.zenoh.to_config().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(
            config.get_json("connect/endpoints").unwrap(),
            "[\"tcp/127.0.0.1:7447\"]"
        );
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert_eq!(cli.zenoh.vehicle.as_str(), "mav-2");
    }

    #[test]
    fn without_a_file_nothing_is_open_beyond_loopback() {
        let peer = ZenohArgs::default().to_config().unwrap();
        assert_eq!(
            peer.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        let listen = peer.get_json("listen/endpoints").unwrap();
        assert!(
            listen.contains("tcp/127.0.0.1:0")
                && !listen.contains("[::]")
                && !listen.contains("0.0.0.0"),
            "{listen}"
        );
        let router = ZenohArgs {
            mode: Some(Mode::Router),
            ..ZenohArgs::default()
        };
        let listen = router
            .to_config()
            .unwrap()
            .get_json("listen/endpoints")
            .unwrap();
        assert!(listen.contains("tcp/127.0.0.1:7447"), "{listen}");
        // The flags open what they say.
        let open = ZenohArgs {
            listen: vec!["tcp/0.0.0.0:7447".to_owned()],
            scouting: Some(OnOff::On),
            ..ZenohArgs::default()
        };
        let c = open.to_config().unwrap();
        assert!(c
            .get_json("listen/endpoints")
            .unwrap()
            .contains("0.0.0.0:7447"));
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "true");
    }

    #[test]
    fn bad_input_is_a_clear_error() {
        let bad_endpoint = ZenohArgs {
            connect: vec!["nonsense".to_owned()],
            ..ZenohArgs::default()
        };
        let err = bad_endpoint.to_config().unwrap_err().to_string();
        assert!(err.contains("connect/endpoints"), "{err}");

        let missing = ZenohArgs {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohArgs::default()
        };
        let err = missing.to_config().unwrap_err().to_string();
        assert!(err.contains("/nonexistent/zenoh.json5"), "{err}");

        let no_colon = ZenohArgs {
            cfg: vec!["mode".to_owned()],
            ..ZenohArgs::default()
        };
        assert!(no_colon.to_config().is_err());

        assert!(Cli::try_parse_from(["x", "--vehicle", "a/b"]).is_err());
        assert!(Cli::try_parse_from(["x", "--no-multicast-scouting", "--scouting", "on"]).is_err());
    }
}

/// `--json [FILE]`, the one JSON convention of every command that prints
/// a report (`eval`, `montecarlo`): `--json` alone prints the report as
/// JSON on stdout in place of its table (the table goes to stderr, so a
/// pipe gets JSON only); `--json FILE` writes the JSON into FILE and
/// prints the table as without it.
#[derive(clap::Args, Debug, Clone, Default, PartialEq)]
pub struct JsonArgs {
    /// The report as JSON: on stdout instead of the table (`--json`), or
    /// into FILE with the table still printed (`--json FILE`).
    #[arg(long, value_name = "FILE", num_args = 0..=1)]
    pub json: Option<Option<PathBuf>>,
}

impl JsonArgs {
    /// Whether stdout carries the JSON, so that the table must not.
    pub fn on_stdout(&self) -> bool {
        matches!(self.json, Some(None))
    }

    /// Writes `report` where the flag says (nothing without it). A closed
    /// pipe (`| head`) is not an error.
    pub fn write<T: serde::Serialize>(&self, report: &T) -> anyhow::Result<()> {
        use anyhow::Context;
        use std::io::Write;
        let Some(target) = &self.json else {
            return Ok(());
        };
        let text = serde_json::to_string_pretty(report)? + "\n";
        match target {
            Some(path) => {
                std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
            }
            None => match std::io::stdout().lock().write_all(text.as_bytes()) {
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                r => r.context("writing the JSON report"),
            },
        }
    }

    /// Where the table goes: stdout, or stderr when stdout has the JSON.
    pub fn table(&self) -> Box<dyn std::io::Write> {
        if self.on_stdout() {
            Box::new(std::io::stderr())
        } else {
            Box::new(std::io::stdout())
        }
    }
}
