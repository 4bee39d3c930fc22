//! `isfm`: the command line of every isfm service and tool.
//!
//! `main` only parses, sets up tracing and dispatches; each subcommand's
//! arguments and work live in the crate that owns it, as
//! `XxxArgs: clap::Args` plus `run_cli(args) -> anyhow::Result<()>`. To add
//! one, add a variant to [`Command`] with its doc comment (that is its
//! `--help` line) and one arm to the `match` in [`run`].

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// isfm: visual-inertial navigation with camera-IMU autocalibration.
///
/// Every service is a subcommand and a separate process; they talk over
/// Zenoh topics `isfm/{vehicle}/…`. Every bus subcommand takes the same
/// session flags (--zenoh-config, --mode, --connect, --listen,
/// --no-multicast-scouting, --vehicle). Log verbosity comes from RUST_LOG
/// (default `info`).
#[derive(Debug, Parser)]
#[command(name = "isfm", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a Zenoh router where vehicles and base stations meet (no zenohd
    /// install needed); listens on tcp/127.0.0.1:7447 unless --listen or
    /// --zenoh-config opens it to other hosts (e.g. --listen
    /// tcp/0.0.0.0:7447).
    Router(isfm_bus::router::RouterArgs),
    /// Publish IMU samples from an EuRoC csv on isfm/{vehicle}/imu, paced at
    /// dataset time × --rate or --flat-out; bad samples (NaN, time going
    /// backwards or repeating, implausible values) are dropped and counted,
    /// gaps counted, on isfm/{vehicle}/health/imu-ingest.
    ImuIngest(isfm_imu_ingest::ImuIngestArgs),
    /// Compare an estimated TUM trajectory with ground truth: ATE and RPE
    /// tables as evo_ape / evo_rpe print them (evo's timestamp association,
    /// --align se3|sim3|scale|posyaw|none), or --json.
    Eval(isfm_validator::cli::EvalArgs),
    /// Compare isfm/{vehicle}/state with isfm/{vehicle}/groundtruth live and
    /// publish running ATE, NEES, calibration and gravity error on
    /// isfm/{vehicle}/metrics; --reference-calib FILE for the
    /// calibration error. --live IP:PORT shows the vehicle and the
    /// metrics in Foxglove.
    Validator(isfm::validator::ValidatorCmd),
    /// Track features in one camera's images of an EuRoC dataset (OpenCV
    /// KLT: bucketed corners, forward-backward and epipolar checks) and
    /// write mav0/cam<N>/features.csv or --out FILE; unreadable images are
    /// skipped and counted. --camchain takes a Kalibr or OpenVINS camchain
    /// or isfm's calibration.yaml.
    #[cfg(feature = "opencv")]
    Track(isfm_tracker::cli::TrackArgs),
    /// The tracker service: images of camera --cam from --dataset DIR (paced
    /// at dataset time × --rate, or --flat-out) or --from-bus, through
    /// --tracker klt|replay, as features on isfm/{vehicle}/cam/N/features;
    /// bad images are counted by cause on isfm/{vehicle}/health/tracker.
    #[cfg(feature = "opencv")]
    Tracker(isfm_tracker::service::TrackerServiceArgs),
    /// Record every isfm/{vehicle}/** topic to an MCAP file (a channel per
    /// key, schema = message type and version), flushed every second so a
    /// kill -9 loses at most the last second; malformed messages are counted
    /// on isfm/{vehicle}/health/logger, not recorded.
    Logger(isfm_logger::LoggerArgs),
    /// Republish a recording onto the bus with its original timing (× --rate)
    /// or --flat-out; --only imu,features and --as-vehicle ID select what and
    /// where. A recording cut short is replayed up to the cut.
    Replay(isfm_logger::ReplayArgs),
    /// Publish isfm/{vehicle}/state for ROS 2: nav_msgs/Odometry on Zenoh
    /// key `odom`, TF on `tf` and `tf_static` and the state's points as
    /// sensor_msgs/PointCloud2 on `points` (CDR, the keys
    /// zenoh-bridge-ros2dds maps to /odom, /tf, /tf_static, /points);
    /// --namespace, --odom-frame, --body-frame move them. States that
    /// cannot be published are counted on isfm/{vehicle}/health/ros2-bridge.
    Ros2Bridge(isfm_ros2_bridge::Ros2BridgeArgs),
    /// Export the state estimates of a recording: --tum OUT.tum, --groundtruth
    /// OUT.tum, or --ros2-bag OUT.mcap (Odometry, TF and PointCloud2).
    Export(isfm_logger::ExportArgs),
    /// Simulate a rig (IMU + cameras) with ground truth and write it as an
    /// EuRoC dataset: the paper's circle, generic exciting motion, the
    /// degenerate planar, cruise, rotation, still, or --trajectory FILE.tum;
    /// IMU and pixel noise, outlier tracks, dropouts. Same seed, same bytes.
    Sim(isfm_sim::cli::SimArgs),
    /// The estimator service: IMU and features from the bus, reordered by
    /// time within --reorder-window-ms, through the filter; publishes the
    /// state at IMU rate (--state-decimation N), the calibration at 1 Hz
    /// and health. --dataset DIR or --calib FILE give the reference
    /// calibration, --calib-prior truth|perturbed:DEG,M|file:PATH where the
    /// filter starts from it.
    Estimator(isfm_estimator::service::EstimatorArgs),
    /// The main job: sim → estimator → logger → validator in one process
    /// over Zenoh peer sessions on loopback, flat out, on the generic
    /// scenario with a perturbed calibration prior; prints ATE, calibration
    /// and gravity errors and the real-time factor, and writes trajectories,
    /// calibration.yaml, recording.mcap and PNG plots to --out.
    Demo(isfm::demo::DemoArgs),
    /// Run the filter over an EuRoC dataset (features.csv where a camera has
    /// one, else its images through the KLT tracker) or a ROS 2 bag (MCAP,
    /// with --camchain; --imu-topic, --image-topic): writes
    /// trajectory.tum, calibration.yaml, states.csv and summary.json (and
    /// with ground truth groundtruth.tum and consistency.csv) to --out. --calib-prior truth|identity|perturbed:DEG,M|file:PATH says
    /// where the camera-IMU calibration starts (wider than 5°: hand-eye
    /// first); --no-vision runs inertial only.
    Run(isfm::run::RunArgs),
    /// Seeded simulations of a scenario, each through the filter: a table of
    /// mean / median / max of the run summaries (--json for all of it).
    Montecarlo(isfm::montecarlo::MonteCarloArgs),
    /// Print a completion script for a shell, e.g. `isfm completions bash >
    /// ~/.local/share/bash-completion/completions/isfm`.
    Completions {
        /// bash, zsh, fish, elvish or powershell.
        shell: clap_complete::Shell,
    },
}

fn main() -> ExitCode {
    keep_freed_memory();
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // `{:#}` prints the whole context chain on one line.
            eprintln!("isfm: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// Tells glibc's allocator to keep what is freed instead of handing it
/// back to the kernel. Every frame allocates and frees image-sized
/// buffers (a decoded JPEG, OpenCV's temporaries), and by default glibc
/// returns them (`brk`, `munmap`) and the next frame faults fresh pages
/// in: system time the size of the tracking itself. The heap then stays
/// at its high-water mark, which for isfm is a few image buffers.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc's largest allowed mmap threshold on 64-bit, above any
        // image buffer.
        const ABOVE_ANY_FRAME: libc::c_int = 32 << 20;
        // SAFETY: mallopt only sets allocator parameters, under the
        // allocator's lock. A refusal (0) leaves glibc's defaults, which
        // only cost time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, ABOVE_ANY_FRAME);
            libc::mallopt(libc::M_TRIM_THRESHOLD, ABOVE_ANY_FRAME);
        }
    }
}

fn run() -> anyhow::Result<()> {
    // clap prints usage errors and --help itself and exits with code 2 / 0.
    let cli = Cli::parse();
    init_tracing();
    match cli.command {
        Command::Router(args) => isfm_bus::router::run_cli(args),
        Command::ImuIngest(args) => isfm_imu_ingest::run_cli(args),
        Command::Eval(args) => isfm_validator::cli::run_cli(args),
        Command::Validator(args) => isfm::validator::run_cli(args),
        #[cfg(feature = "opencv")]
        Command::Track(args) => isfm_tracker::cli::run_cli(args),
        #[cfg(feature = "opencv")]
        Command::Tracker(args) => isfm_tracker::service::run_cli(args),
        Command::Logger(args) => isfm_logger::run_cli(args),
        Command::Replay(args) => isfm_logger::replay_cli(args),
        Command::Export(args) => isfm_logger::export_cli(args),
        Command::Ros2Bridge(args) => isfm_ros2_bridge::run_cli(args),
        Command::Sim(args) => isfm_sim::cli::run_cli(args),
        Command::Estimator(args) => isfm_estimator::service::run_cli(args),
        Command::Demo(args) => isfm::demo::run_cli(args),
        Command::Run(args) => isfm::run::run_cli(args),
        Command::Montecarlo(args) => isfm::montecarlo::run_cli(args),
        Command::Completions { shell } => {
            use clap::CommandFactory;
            clap_complete::generate(shell, &mut Cli::command(), "isfm", &mut std::io::stdout());
            Ok(())
        }
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (`info` when unset). Zenoh's
/// own info lines are noise for an operator, so they start at `warn`; two
/// of its warnings say only that a peer without a router works as
/// configured (no gossip, scouting off), which is every `isfm demo`.
/// Colour only on a terminal, and never with `NO_COLOR` set
/// (no-color.org): a log redirected to a file or a journal must not carry
/// escape codes.
fn init_tracing() {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        EnvFilter::new(
            "info,zenoh=warn,zenoh_transport=warn,zenoh::net::routing::hat=error,\
             zenoh::net::runtime::orchestrator=error",
        )
    });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(colour_logs(
            std::io::stderr().is_terminal(),
            std::env::var_os("NO_COLOR"),
        ))
        .init();
}

/// Whether log lines may carry colour codes: on a terminal, unless
/// `NO_COLOR` is set to anything but the empty string.
fn colour_logs(terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    terminal && no_color.is_none_or(|v| v.is_empty())
}

#[cfg(test)]
mod tests {
    use super::{colour_logs, Cli};
    use clap::CommandFactory;

    /// clap checks a command's definition (unique argument ids, valid
    /// defaults) only when that command is parsed; this checks every
    /// subcommand at once, so that two flattened argument sets that clash
    /// fail here and not in a service at start-up.
    #[test]
    fn every_subcommand_is_well_formed() {
        Cli::command().debug_assert();
    }

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(colour_logs(true, None));
        assert!(colour_logs(true, Some("".into())));
        assert!(!colour_logs(true, Some("1".into())));
        assert!(!colour_logs(false, None));
    }
}
