//! `isfm logger`, `isfm replay` and `isfm export`.

use crate::{LoggerConfig, ReplayConfig};
use anyhow::Context;
use isfm_bus::{PacingArgs, ZenohArgs};
use isfm_proto::{MessageKind, VehicleId};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `isfm logger`.
#[derive(Clone, Debug, clap::Args)]
pub struct LoggerArgs {
    /// The MCAP file to write. If it already holds a recording (a
    /// restarted logger), that one is kept and this run writes the first
    /// free FILE.N.mcap beside it, unless --overwrite.
    #[arg(short, long, value_name = "FILE.mcap")]
    pub output: PathBuf,
    /// Truncate an existing --output instead of keeping it.
    #[arg(long)]
    pub overwrite: bool,
    /// Flush to disk at least this often, s: a kill -9 loses at most this
    /// much.
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub flush_every: f64,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Arguments of `isfm replay`.
#[derive(Clone, Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub input: PathBuf,
    /// How fast to replay.
    #[command(flatten)]
    pub pacing: PacingArgs,
    /// Only these message kinds, comma-separated: imu, image, features,
    /// state, calibration, points, groundtruth, health, metrics (default:
    /// all).
    #[arg(long, value_delimiter = ',', value_parser = parse_kind, value_name = "KIND,…")]
    pub only: Vec<MessageKind>,
    /// Publish onto this vehicle's topics instead of the recorded ones.
    #[arg(long, value_name = "ID")]
    pub as_vehicle: Option<VehicleId>,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Arguments of `isfm export`.
#[derive(Clone, Debug, clap::Args)]
pub struct ExportArgs {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub input: PathBuf,
    /// Write the recorded state estimates here as a TUM trajectory
    /// (`t tx ty tz qx qy qz qw`, readable by evo).
    #[arg(long, value_name = "OUT.tum", required_unless_present_any = ["groundtruth", "ros2_bag"])]
    pub tum: Option<PathBuf>,
    /// Write the recorded ground truth (what `isfm sim --publish` sends)
    /// here as a TUM trajectory, the reference for `isfm eval`.
    #[arg(long, value_name = "OUT.tum")]
    pub groundtruth: Option<PathBuf>,
    /// Write the recorded state estimates here as a ROS 2 bag (one MCAP
    /// file, CDR): `/odom` as nav_msgs/Odometry, `/tf` (odom → imu),
    /// `/tf_static` (`imu → cam<n>`) and `/points` (the state's points as
    /// sensor_msgs/PointCloud2), what `isfm ros2-bridge` publishes, for
    /// rosbags, `ros2 bag play`, RViz or `evo_traj bag2`.
    #[arg(long, value_name = "OUT.mcap")]
    pub ros2_bag: Option<PathBuf>,
}

/// Parses a message kind name (`imu`, `features`, …).
fn parse_kind(s: &str) -> Result<MessageKind, String> {
    Ok(match s.trim() {
        "imu" => MessageKind::Imu,
        "image" => MessageKind::Image,
        "features" => MessageKind::Features,
        "state" => MessageKind::State,
        "calibration" => MessageKind::Calibration,
        "groundtruth" => MessageKind::GroundTruth,
        "health" => MessageKind::Health,
        "metrics" => MessageKind::Metrics,
        "points" => MessageKind::Points,
        other => return Err(format!("unknown message kind {other:?}")),
    })
}

fn seconds(flag: &str, s: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s).with_context(|| format!("{flag} {s} is not a duration"))
}

/// `isfm logger`: records until ctrl-c or SIGTERM.
pub fn run_cli(args: LoggerArgs) -> anyhow::Result<()> {
    let config = LoggerConfig {
        vehicle: args.zenoh.vehicle.clone(),
        output: args.output.clone(),
        overwrite: args.overwrite,
        flush_every: seconds("--flush-every", args.flush_every)?,
    };
    let what = format!("recording to {}", args.output.display());
    isfm_bus::run_cli(&args.zenoh, &what, |session, shutdown| async move {
        crate::run(&session, config, shutdown).await
    })
}

/// `isfm replay`: republishes a recording until its end or ctrl-c.
pub fn replay_cli(args: ReplayArgs) -> anyhow::Result<()> {
    let config = ReplayConfig {
        input: args.input.clone(),
        pacing: args.pacing.pacing()?,
        kinds: (!args.only.is_empty()).then(|| args.only.clone()),
        vehicle: args.as_vehicle.clone(),
        wait_for_subscriber: args.pacing.wait_for_subscriber()?,
        drain_timeout: args.pacing.drain_timeout()?,
    };
    let recording = crate::replay::open(&args.input)?;
    let what = format!("replaying {}", args.input.display());
    isfm_bus::run_cli(&args.zenoh, &what, |session, shutdown| async move {
        crate::replay_recording(&session, &recording, config, shutdown).await
    })
}

/// `isfm export`: the recorded state estimates as a TUM file or a ROS 2
/// bag, the ground truth as a TUM file.
pub fn export_cli(args: ExportArgs) -> anyhow::Result<()> {
    // Every error of export_tum already names the file at fault.
    for (out, stream) in [
        (&args.tum, crate::ExportStream::State),
        (&args.groundtruth, crate::ExportStream::GroundTruth),
    ] {
        if let Some(out) = out {
            let n = crate::export_tum(&args.input, out, stream)?;
            tracing::info!(poses = n, file = %out.display(), "trajectory written");
        }
    }
    if let Some(out) = &args.ros2_bag {
        export_ros2_bag(&args.input, out)?;
    }
    Ok(())
}

/// The messages of one kind in a recording (on `keep`'s keys), decoded;
/// those that do not decode are counted in a warning and skipped.
fn decoded<T: isfm_proto::Message>(
    recording: &crate::Recording,
    keep: impl Fn(&str) -> bool,
) -> Vec<T> {
    let schema = T::KIND.schema_name();
    let mut undecodable = 0usize;
    let out = recording
        .messages
        .iter()
        .filter(|m| m.schema == schema && keep(&m.key))
        .filter_map(|m| match isfm_proto::decode::<T>(&m.data) {
            Ok(e) => Some(e.payload),
            Err(_) => {
                undecodable += 1;
                None
            }
        })
        .collect();
    if undecodable > 0 {
        tracing::warn!(
            undecodable,
            schema,
            "messages that did not decode were skipped"
        );
    }
    out
}

/// The filter's own state stream of a recording (not `state/fast`, which
/// no replay reproduces) and the state's points as a ROS 2 bag in the
/// default frames.
fn export_ros2_bag(input: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    use isfm_proto::{MapPoints, StateEstimate};
    let recording = crate::read(input)?;
    if let Some(d) = &recording.damage {
        tracing::warn!(damage = %d, "recording cut short; exporting what it holds");
    }
    let states: Vec<StateEstimate> = decoded(&recording, |key| {
        isfm_proto::topics::parse(key).is_none_or(|t| !t.fast)
    });
    let points: Vec<MapPoints> = decoded(&recording, |_| true);
    anyhow::ensure!(
        !states.is_empty(),
        "{}: no state messages ({} messages in all)",
        input.display(),
        recording.messages.len()
    );
    let frames = isfm_dataset::ros2::Frames::default();
    let report = isfm_dataset::ros2::write_state_bag(out, &states, &points, &frames)?;
    if let Some((stamp, e)) = report.skipped.first() {
        tracing::warn!(skipped = report.skipped.len(), first_stamp_ns = stamp, cause = %e,
            "states or point sets that are no ROS message were left out");
    }
    tracing::info!(
        odometry = report.odometry,
        tf_static = report.tf_static,
        point_clouds = report.point_clouds,
        points_left_out = report.points_left_out,
        file = %out.display(),
        "ROS 2 bag written"
    );
    Ok(())
}
