//! Republishing a recording.

use crate::{read, LoggerError, Recording};
use isfm_bus::{BusError, Pacer, Pacing, Shutdown};
use isfm_proto::topics::{self, Topic};
use isfm_proto::{MessageKind, VehicleId};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;
use zenoh::pubsub::Publisher;

/// What [`replay`] does.
#[derive(Clone, Debug)]
pub struct ReplayConfig {
    /// The recording.
    pub input: PathBuf,
    /// At the recorded timing (reception times) × a rate, or flat out.
    pub pacing: Pacing,
    /// Only these message kinds (all when `None`): replaying IMU and
    /// features into a fresh estimator must not replay the old estimator's
    /// state too.
    pub kinds: Option<Vec<MessageKind>>,
    /// Publish onto this vehicle's keys instead of the recorded ones.
    pub vehicle: Option<VehicleId>,
    /// Before the first message, wait this long at most for a subscriber to
    /// its key; `None` starts at once.
    pub wait_for_subscriber: Option<Duration>,
    /// At the end, wait for every service that takes input to have
    /// handled the last message, giving up on one that has not moved for
    /// this long ([`isfm_bus::DrainWatch`]); `None` closes at once. Off
    /// when the recording's own health messages are replayed, which would
    /// speak for services that are not there.
    pub drain_timeout: Option<Duration>,
}

/// What a replay did.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayReport {
    /// Messages published.
    pub published: u64,
    /// Messages left out by the kind filter.
    pub skipped: u64,
    /// Where the recording was cut short, if it was.
    pub damage: Option<String>,
    /// Whether shutdown stopped the replay before the end.
    pub interrupted: bool,
    /// The services that had not handled the last message when the wait
    /// for them ended.
    pub behind: Vec<isfm_bus::Behind>,
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} messages published, {} skipped{}{}{}",
            self.published,
            self.skipped,
            if self.interrupted {
                " (interrupted)"
            } else {
                ""
            },
            self.damage
                .as_ref()
                .map_or(String::new(), |d| format!("; the file is damaged: {d}")),
            if self.behind.is_empty() {
                String::new()
            } else {
                let names: Vec<&str> = self.behind.iter().map(|b| b.service.as_str()).collect();
                format!(
                    "; not yet handled by {} when the drain wait ended",
                    names.join(", ")
                )
            }
        )
    }
}

/// The key `topic` has on `vehicle`.
fn retarget(topic: &Topic, vehicle: &VehicleId) -> Option<String> {
    Some(match topic.kind {
        MessageKind::Imu => topics::imu(vehicle),
        MessageKind::Image => topics::image(vehicle, topic.camera?),
        MessageKind::Features => topics::features(vehicle, topic.camera?),
        MessageKind::State if topic.fast => topics::state_fast(vehicle),
        MessageKind::State => topics::state(vehicle),
        MessageKind::Calibration => topics::calibration(vehicle),
        MessageKind::GroundTruth => topics::groundtruth(vehicle),
        MessageKind::Health => topics::health(vehicle, topic.service.as_deref()?),
        MessageKind::Metrics => topics::metrics(vehicle),
        MessageKind::Points => topics::points(vehicle),
        _ => return None,
    })
}

/// Republishes the recording's messages, byte for byte, on their keys.
pub async fn replay(
    session: &isfm_bus::Session,
    config: ReplayConfig,
    shutdown: Shutdown,
) -> Result<ReplayReport, LoggerError> {
    let recording = open(&config.input)?;
    replay_recording(session, &recording, config, shutdown).await
}

/// Reads a recording for [`replay_recording`], refusing one that holds
/// no message. (A command line reads it before it joins the bus, so that
/// a bad file fails at once.)
pub fn open(input: &Path) -> Result<Recording, LoggerError> {
    // A ROS 2 bag: its sensor messages as isfm's (the folder form is not
    // an MCAP file at all; the file form holds no isfm message).
    if input.is_dir() && isfm_dataset::ros2::is_bag(input) {
        return crate::ros2::recording(input)?.ok_or_else(|| {
            LoggerError::Empty(format!(
                "{}: a ROS 2 bag without an IMU or image topic to replay",
                input.display()
            ))
        });
    }
    let recording = read(input)?;
    if recording.messages.is_empty() {
        if let Some(bag) = crate::ros2::recording(input)? {
            return Ok(bag);
        }
    }
    // Garbage after a valid start is a recording of nothing: that is a
    // failure to report, not a replay that succeeded.
    if recording.messages.is_empty() {
        return Err(LoggerError::Empty(format!(
            "{}: no message to replay{}",
            input.display(),
            recording
                .damage
                .as_ref()
                .map_or(String::new(), |d| format!(" ({d})"))
        )));
    }
    Ok(recording)
}

/// Republishes the messages of a recording already read.
pub async fn replay_recording(
    session: &isfm_bus::Session,
    recording: &Recording,
    config: ReplayConfig,
    mut shutdown: Shutdown,
) -> Result<ReplayReport, LoggerError> {
    if let Some(d) = &recording.damage {
        tracing::warn!(damage = %d, "recording cut short; replaying what it holds");
    }
    let mut publishers: HashMap<String, Publisher<'static>> = HashMap::new();
    let mut pacer = Pacer::new(config.pacing);
    let mut report = ReplayReport {
        published: 0,
        skipped: 0,
        damage: recording.damage.clone(),
        interrupted: false,
        behind: Vec::new(),
    };
    let replays_health = config
        .kinds
        .as_ref()
        .is_none_or(|k| k.contains(&MessageKind::Health));
    let own = config.vehicle.clone().unwrap_or_else(|| {
        recording
            .messages
            .iter()
            .find_map(|m| topics::parse(&m.key).map(|t| t.vehicle))
            .unwrap_or_default()
    });
    let stall = config.drain_timeout.filter(|_| !replays_health);
    let mut drain = isfm_bus::Drain::start(session, &own, "replay", stall).await?;
    let mut last_stamp = i64::MIN;
    let mut waited = config.wait_for_subscriber.is_none();
    for m in &recording.messages {
        let Some(topic) = topics::parse(&m.key) else {
            report.skipped += 1;
            continue;
        };
        if config
            .kinds
            .as_ref()
            .is_some_and(|k| !k.contains(&topic.kind))
        {
            report.skipped += 1;
            continue;
        }
        let key = match &config.vehicle {
            Some(v) => match retarget(&topic, v) {
                Some(k) => k,
                None => {
                    report.skipped += 1;
                    continue;
                }
            },
            None => m.key.clone(),
        };
        if !publishers.contains_key(&key) {
            let p =
                isfm_bus::declare_publisher_with(session, &key, config.pacing.congestion()).await?;
            publishers.insert(key.clone(), p);
        }
        let Some(publisher) = publishers.get(&key) else {
            continue;
        };
        if !waited {
            waited = true;
            if let Some(wait) = config.wait_for_subscriber {
                if !isfm_bus::wait_for_subscriber(publisher, wait).await? {
                    tracing::warn!(key, ?wait, "no subscriber yet; replaying anyway");
                }
            }
        }
        // Reception times fit an i64 until 2262.
        if !pacer
            .wait(
                i64::try_from(m.log_time_ns).unwrap_or(i64::MAX),
                &mut shutdown,
            )
            .await
        {
            report.interrupted = true;
            break;
        }
        publisher
            .put(m.data.clone())
            .await
            .map_err(|e| BusError::Put {
                key: key.clone(),
                reason: e.to_string(),
            })?;
        report.published += 1;
        last_stamp = last_stamp.max(i64::try_from(m.stamp_ns).unwrap_or(i64::MAX));
    }
    if !report.interrupted {
        report.behind = drain.finish(last_stamp).await;
    }
    Ok(report)
}
