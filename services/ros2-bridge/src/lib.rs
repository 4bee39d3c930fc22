//! # isfm-ros2-bridge: the state for ROS 2
//!
//! Subscribes to a vehicle's state (`isfm/{vehicle}/state`, or
//! `state/fast` for the low-latency stream) and publishes each estimate
//! as ROS 2 messages in CDR ([`isfm_dataset::ros2::odometry`] says which
//! isfm frame is which ROS frame and how the covariances are turned):
//!
//! | Zenoh key (default) | ROS topic | message |
//! | --- | --- | --- |
//! | `odom` | `/odom` | `nav_msgs/msg/Odometry`, one per state |
//! | `tf` | `/tf` | `tf2_msgs/msg/TFMessage`: `odom → imu`, one per state |
//! | `tf_static` | `/tf_static` | `tf2_msgs/msg/TFMessage`: `imu → cam{n}` for every camera, at the first state and then every [`BridgeConfig::static_period`] |
//! | `points` | `/points` | `sensor_msgs/msg/PointCloud2`: the points in the state (`isfm/{vehicle}/points`), in `odom`, as often as the estimator publishes them ([`isfm_dataset::ros2::points`] has the fields) |
//!
//! The keys are what `zenoh-bridge-ros2dds` maps to those topics (ROS
//! topic `/a/b` ↔ Zenoh key `a/b`, the payload the CDR bytes with their
//! encapsulation header), so a ROS 2 graph sees isfm through that bridge
//! with no isfm code on its side. A namespace prefixes every key.
//!
//! The camera mounting goes on `/tf_static` because that is where ROS
//! looks for a sensor's mounting, though isfm estimates it on line: tf2
//! keeps the newest static transform of a frame pair, so republishing it
//! carries the refinement, and the period is also how long a late-joining
//! ROS node waits for it (nothing on the Zenoh side keeps a latched copy).
//!
//! A state that does not decode is counted by the bus subscriber; one
//! that decodes but cannot be published (a NaN, a zero quaternion, a
//! stamp before the epoch) is counted `invalid` by cause on
//! `isfm/{vehicle}/health/ros2-bridge` and skipped. A point set is
//! treated the same way, but a point with a non-finite position only
//! leaves itself out of its cloud (counted `non_finite_points`, once per
//! cloud). All are survived.
#![deny(missing_docs)]

mod cli;

pub use cli::{run_cli, Ros2BridgeArgs};
pub use isfm_dataset::ros2::Frames;

use isfm_bus::{BusError, Congestion, Event, Events, HealthCounters, Shutdown, TypedSubscriber};
use isfm_dataset::ros2::{odometry, points};
use isfm_proto::{Health, MapPoints, StateEstimate, VehicleId};
use std::time::Duration;
use zenoh::pubsub::Publisher;

/// The service's name on its health topic.
pub const SERVICE: &str = "ros2-bridge";

/// A ROS topic or namespace that is not a ROS name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0:?} is not a ROS topic name: use '/'-separated names of letters, digits and '_', each not starting with a digit")]
pub struct InvalidTopic(pub String);

/// The Zenoh key `zenoh-bridge-ros2dds` maps to the ROS topic `topic`
/// under `namespace` (either may start with `/`, either may be empty but
/// not both): `("/mav1", "/odom")` → `mav1/odom`.
pub fn ros2_key(namespace: &str, topic: &str) -> Result<String, InvalidTopic> {
    let chunks: Vec<&str> = [namespace, topic]
        .iter()
        .flat_map(|s| s.trim_matches('/').split('/'))
        .filter(|c| !c.is_empty())
        .collect();
    let name_ok = |c: &&str| {
        c.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
            && !c.starts_with(|ch: char| ch.is_ascii_digit())
    };
    // Empty chunks in the middle ("a//b") are not ROS names either.
    let doubled = [namespace, topic]
        .iter()
        .any(|s| s.trim_matches('/').contains("//"));
    if chunks.is_empty() || doubled || !chunks.iter().all(name_ok) {
        return Err(InvalidTopic(format!("{namespace}{topic}")));
    }
    Ok(chunks.join("/"))
}

/// Where the messages go: one Zenoh key per ROS topic, `None` for a topic
/// not published.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ros2Keys {
    /// `nav_msgs/msg/Odometry`.
    pub odom: String,
    /// The body's transform.
    pub tf: Option<String>,
    /// The cameras' transforms.
    pub tf_static: Option<String>,
    /// The points in the state.
    pub points: Option<String>,
}

impl Default for Ros2Keys {
    fn default() -> Self {
        Ros2Keys {
            odom: "odom".to_owned(),
            tf: Some("tf".to_owned()),
            tf_static: Some("tf_static".to_owned()),
            points: Some("points".to_owned()),
        }
    }
}

/// What [`run`] does.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// The vehicle whose state is read.
    pub vehicle: VehicleId,
    /// Read `state/fast` (the low-latency stream a controller steers by)
    /// instead of the filter's own `state`.
    pub fast: bool,
    /// The keys published on.
    pub keys: Ros2Keys,
    /// The ROS frame names.
    pub frames: Frames,
    /// How often the cameras' transforms are published again.
    pub static_period: Duration,
}

/// What a run ended with.
#[derive(Clone, Debug)]
pub struct BridgeReport {
    /// States published as Odometry.
    pub states: u64,
    /// Point sets published as PointCloud2.
    pub point_clouds: u64,
    /// The final health counters.
    pub health: Health,
}

impl std::fmt::Display for BridgeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} states published as Odometry, {} point sets as PointCloud2; {}",
            self.states,
            self.point_clouds,
            self.health.summary()
        )
    }
}

/// Why the bridge failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BridgeError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Publishes the vehicle's states as ROS 2 messages until `shutdown` (or
/// the session closing).
pub async fn run(
    session: &isfm_bus::Session,
    config: BridgeConfig,
    shutdown: Shutdown,
) -> Result<BridgeReport, BridgeError> {
    let counters = HealthCounters::new(SERVICE);
    let (states, point_clouds) = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        bridge(session, &config, &counters, shutdown),
        |r| match r {
            Ok(_) => "stopped".to_owned(),
            Err(e) => format!("failed: {e}"),
        },
    )
    .await?;
    Ok(BridgeReport {
        states,
        point_clouds,
        health: counters.snapshot(),
    })
}

/// One raw publisher of CDR bytes.
struct Raw {
    publisher: Publisher<'static>,
    key: String,
}

impl Raw {
    async fn new(
        session: &isfm_bus::Session,
        key: &str,
        congestion: Congestion,
    ) -> Result<Raw, BusError> {
        Ok(Raw {
            publisher: isfm_bus::declare_publisher_with(session, key, congestion).await?,
            key: key.to_owned(),
        })
    }

    /// A publisher on `key`, or none for no key.
    async fn optional(
        session: &isfm_bus::Session,
        key: &Option<String>,
        congestion: Congestion,
    ) -> Result<Option<Raw>, BusError> {
        match key {
            Some(k) => Ok(Some(Raw::new(session, k, congestion).await?)),
            None => Ok(None),
        }
    }

    async fn put(&self, bytes: Vec<u8>, counters: &HealthCounters) -> Result<(), BusError> {
        self.publisher
            .put(bytes)
            .encoding(zenoh::bytes::Encoding::APPLICATION_CDR)
            .await
            .map_err(|e| BusError::Put {
                key: self.key.clone(),
                reason: e.to_string(),
            })?;
        counters.published();
        Ok(())
    }
}

/// Counts a state that cannot be published, logging each cause once.
fn refused(counters: &HealthCounters, e: &isfm_proto::Invalid, stamp_ns: i64) {
    if counters.invalid(e.cause()) {
        tracing::warn!(cause = e.cause(), error = %e, stamp_ns,
            "state not published (logged once per cause)");
    }
}

/// What the bridge reads.
enum Input {
    State(Box<StateEstimate>),
    Points(MapPoints),
}

async fn bridge(
    session: &isfm_bus::Session,
    config: &BridgeConfig,
    counters: &HealthCounters,
    shutdown: Shutdown,
) -> Result<(u64, u64), BridgeError> {
    let v = &config.vehicle;
    let key = if config.fast {
        isfm_proto::topics::state_fast(v)
    } else {
        isfm_proto::topics::state(v)
    };
    let states = TypedSubscriber::<StateEstimate>::new(session, key, counters).await?;
    // Odometry, /tf and the points follow the state's clock: a ROS reader
    // that stalls loses messages rather than holding the bridge (and,
    // behind it, the estimator's publisher) back. The static transforms
    // are rare and each one matters.
    let odom = Raw::new(session, &config.keys.odom, Congestion::Drop).await?;
    let tf = Raw::optional(session, &config.keys.tf, Congestion::Drop).await?;
    let tf_static = Raw::optional(session, &config.keys.tf_static, Congestion::Block).await?;
    let cloud = Raw::optional(session, &config.keys.points, Congestion::Drop).await?;
    let mut events = Events::new(shutdown)
        .input(states, |e| Input::State(Box::new(e.payload)))
        .every(config.static_period);
    if cloud.is_some() {
        let points =
            TypedSubscriber::<MapPoints>::new(session, isfm_proto::topics::points(v), counters)
                .await?;
        events = events.input(points, |e| Input::Points(e.payload));
    }
    let frames = &config.frames;
    let mut published = 0u64;
    let mut clouds = 0u64;
    // The cameras' transforms of the newest state that had any.
    let mut cameras: Option<Vec<u8>> = None;
    counters.set_status("bridging");
    while let Some(event) = events.next().await {
        match event {
            Event::Input(Input::State(s)) => {
                let odometry = match odometry::odometry(&s, frames) {
                    Ok(m) => m,
                    Err(e) => {
                        refused(counters, &e, s.stamp_ns);
                        continue;
                    }
                };
                // The same checks as the odometry's, so these cannot fail
                // where it did not; a camera's mounting is checked here.
                let body = odometry::body_transform(&s, frames);
                let mounts = odometry::camera_transforms(&s, frames);
                let (body, mounts) = match (body, mounts) {
                    (Ok(b), Ok(m)) => (b, m),
                    (Err(e), _) | (_, Err(e)) => {
                        refused(counters, &e, s.stamp_ns);
                        continue;
                    }
                };
                odom.put(odometry.encode(), counters).await?;
                published += 1;
                if let Some(tf) = &tf {
                    tf.put(body.encode(), counters).await?;
                }
                if !mounts.transforms.is_empty() {
                    let first = cameras.is_none();
                    let bytes = mounts.encode();
                    if let (true, Some(p)) = (first, &tf_static) {
                        p.put(bytes.clone(), counters).await?;
                    }
                    cameras = Some(bytes);
                }
            }
            Event::Input(Input::Points(p)) => {
                let Some(out) = &cloud else { continue };
                match points::point_cloud(&p, frames) {
                    Ok(c) => {
                        if c.left_out > 0 && counters.invalid("non_finite_points") {
                            tracing::warn!(
                                left_out = c.left_out,
                                stamp_ns = p.stamp_ns,
                                "points with a non-finite position left out of their cloud \
                                 (logged once)"
                            );
                        }
                        out.put(c.cloud.encode(), counters).await?;
                        clouds += 1;
                    }
                    Err(e) => refused(counters, &e, p.stamp_ns),
                }
            }
            Event::Tick => {
                if let (Some(p), Some(bytes)) = (&tf_static, &cameras) {
                    p.put(bytes.clone(), counters).await?;
                }
            }
            Event::Stop => break,
        }
    }
    tracing::info!(published, clouds, "ros2 bridge stopped");
    Ok((published, clouds))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_topics_map_to_the_keys_the_ros2dds_bridge_uses() {
        assert_eq!(ros2_key("", "/odom"), Ok("odom".to_owned()));
        assert_eq!(ros2_key("/mav1", "/odom"), Ok("mav1/odom".to_owned()));
        assert_eq!(
            ros2_key("mav1/", "tf_static"),
            Ok("mav1/tf_static".to_owned())
        );
        assert_eq!(ros2_key("/a/b", "c/d"), Ok("a/b/c/d".to_owned()));
        for (ns, t) in [
            ("", ""),
            ("", "/"),
            ("", "a//b"),
            ("", "odom*"),
            ("", "a/**"),
            ("", "1odom"),
            ("x y", "odom"),
        ] {
            assert!(ros2_key(ns, t).is_err(), "{ns:?} {t:?}");
        }
    }
}
