//! `isfm ros2-bridge`.

use crate::{ros2_key, BridgeConfig, Frames, Ros2Keys};
use anyhow::{bail, Context};
use isfm_bus::ZenohArgs;

/// Arguments of `isfm ros2-bridge`.
#[derive(Clone, Debug, clap::Args)]
pub struct Ros2BridgeArgs {
    /// Read the low-latency stream (`isfm/{vehicle}/state/fast`, what a
    /// controller steers by) instead of the filter's own in-order one.
    #[arg(long)]
    pub fast: bool,
    /// A ROS namespace put before every topic, e.g. `/mav1` for
    /// `/mav1/odom` (Zenoh key `mav1/odom`).
    #[arg(long, default_value = "", value_name = "NS")]
    pub namespace: String,
    /// The Odometry's ROS topic.
    #[arg(long, default_value = "/odom", value_name = "TOPIC")]
    pub odom_topic: String,
    /// The body transform's ROS topic.
    #[arg(long, default_value = "/tf", value_name = "TOPIC")]
    pub tf_topic: String,
    /// The camera mountings' ROS topic.
    #[arg(long, default_value = "/tf_static", value_name = "TOPIC")]
    pub tf_static_topic: String,
    /// Publish no body transform (another node owns `odom → imu`).
    #[arg(long)]
    pub no_tf: bool,
    /// Publish no camera mountings.
    #[arg(long)]
    pub no_tf_static: bool,
    /// The state's points' ROS topic (`sensor_msgs/msg/PointCloud2`).
    #[arg(long, default_value = "/points", value_name = "TOPIC")]
    pub points_topic: String,
    /// Publish no points.
    #[arg(long)]
    pub no_points: bool,
    /// The ROS frame of isfm's world (the IMU frame at start; not
    /// gravity-aligned): the Odometry's header frame.
    #[arg(long, default_value = "odom", value_name = "FRAME")]
    pub odom_frame: String,
    /// The ROS frame of the IMU: the Odometry's child frame.
    #[arg(long, default_value = "imu", value_name = "FRAME")]
    pub body_frame: String,
    /// Camera n's ROS frame is this followed by n.
    #[arg(long, default_value = "cam", value_name = "PREFIX")]
    pub camera_frame_prefix: String,
    /// How often the camera mountings are published again, s (the
    /// longest a ROS node started later waits for them).
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub static_period: f64,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// A tf2 frame id: not empty, no leading `/` (tf2 refuses one), no space.
fn frame(flag: &str, name: &str) -> anyhow::Result<String> {
    if name.is_empty() || name.starts_with('/') || name.chars().any(char::is_whitespace) {
        bail!("{flag} {name:?} is not a tf2 frame id (non-empty, no leading '/', no spaces)");
    }
    Ok(name.to_owned())
}

impl Ros2BridgeArgs {
    /// The service configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<BridgeConfig> {
        let key = |topic: &str| ros2_key(&self.namespace, topic).context("a ROS topic flag");
        let keys = Ros2Keys {
            odom: key(&self.odom_topic)?,
            tf: (!self.no_tf).then(|| key(&self.tf_topic)).transpose()?,
            tf_static: (!self.no_tf_static)
                .then(|| key(&self.tf_static_topic))
                .transpose()?,
            points: (!self.no_points)
                .then(|| key(&self.points_topic))
                .transpose()?,
        };
        let frames = Frames {
            odom: frame("--odom-frame", &self.odom_frame)?,
            body: frame("--body-frame", &self.body_frame)?,
            // The prefix is completed by the camera index.
            camera_prefix: frame(
                "--camera-frame-prefix",
                &format!("{}0", self.camera_frame_prefix),
            )
            .map(|_| self.camera_frame_prefix.clone())?,
        };
        let static_period = std::time::Duration::try_from_secs_f64(self.static_period)
            .ok()
            .filter(|d| !d.is_zero())
            .with_context(|| {
                format!(
                    "--static-period {} is not a positive number of seconds",
                    self.static_period
                )
            })?;
        Ok(BridgeConfig {
            vehicle: self.zenoh.vehicle.clone(),
            fast: self.fast,
            keys,
            frames,
            static_period,
        })
    }
}

/// `isfm ros2-bridge`: publishes the state for ROS 2 until ctrl-c.
pub fn run_cli(args: Ros2BridgeArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    tracing::info!(
        odom = config.keys.odom,
        tf = config.keys.tf.as_deref().unwrap_or("-"),
        tf_static = config.keys.tf_static.as_deref().unwrap_or("-"),
        points = config.keys.points.as_deref().unwrap_or("-"),
        "publishing the state as ROS 2 Odometry, TF and PointCloud2 on these Zenoh keys"
    );
    isfm_bus::run_cli(&args.zenoh, "ros2 bridge", |session, shutdown| async move {
        crate::run(&session, config, shutdown).await
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: Ros2BridgeArgs,
    }

    fn config(flags: &[&str]) -> anyhow::Result<BridgeConfig> {
        let cli = Cli::try_parse_from([&["x"], flags].concat())?;
        cli.args.config()
    }

    #[test]
    fn the_defaults_are_the_ros_conventions() {
        let c = config(&[]).expect("defaults");
        assert_eq!(c.keys, Ros2Keys::default());
        assert_eq!(c.frames, Frames::default());
        assert!(!c.fast);
    }

    #[test]
    fn flags_move_the_keys_and_frames() {
        let c = config(&[
            "--namespace",
            "/mav1",
            "--no-tf-static",
            "--points-topic",
            "map/points",
            "--odom-frame",
            "world",
            "--body-frame",
            "imu_link",
        ])
        .expect("valid");
        assert_eq!(c.keys.odom, "mav1/odom");
        assert_eq!(c.keys.tf.as_deref(), Some("mav1/tf"));
        assert_eq!(c.keys.tf_static, None);
        assert_eq!(c.keys.points.as_deref(), Some("mav1/map/points"));
        assert_eq!(config(&["--no-points"]).expect("valid").keys.points, None);
        assert_eq!(
            (c.frames.odom.as_str(), c.frames.body.as_str()),
            ("world", "imu_link")
        );
    }

    #[test]
    fn bad_flags_are_clear_errors() {
        for flags in [
            &["--odom-frame", "/odom"][..],
            &["--body-frame", ""],
            &["--odom-topic", "a/**"],
            &["--namespace", "1x"],
            &["--static-period", "0"],
            &["--static-period", "-1"],
            &["--camera-frame-prefix", "cam era"],
        ] {
            assert!(config(flags).is_err(), "{flags:?}");
        }
    }
}
