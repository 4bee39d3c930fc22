//! A ROS 2 bag as a recording to replay: its `sensor_msgs/msg/Imu` as
//! isfm IMU samples and its `sensor_msgs/msg/Image` and `CompressedImage`
//! topics as 8-bit grey camera images (decoded as `isfm run` decodes
//! them), on the keys of the default vehicle (`--as-vehicle`
//! moves them), in the order of their sensor stamps, which are also the
//! replay's timing.

use crate::{LoggerError, RecordedMessage, Recording};
use isfm_dataset::ros2::bag::{COMPRESSED_IMAGE_TYPE, IMAGE_TYPE, IMU_TYPE};
use isfm_dataset::ros2::{BagFiles, TopicChoice};
use isfm_proto::{topics, CameraImage, ImuSample, Message, MessageKind, PixelFormat, VehicleId};
use std::path::Path;

/// The bag at `path` as a recording, or `None` when it holds no ROS 2
/// IMU or image topic (an MCAP file of something else). Its image topics
/// are cameras 0, 1, … in the order of their names. Compressed images are
/// left out with a warning: decoding them needs the tracker's image
/// decoders, which a base station's replay does not carry.
pub fn recording(path: &Path) -> Result<Option<Recording>, LoggerError> {
    let files = BagFiles::open(path)?;
    let mut images = files.topics_of_type(&[IMAGE_TYPE]);
    images.sort();
    let compressed = files.topics_of_type(&[COMPRESSED_IMAGE_TYPE]);
    if files.topics_of_type(&[IMU_TYPE]).is_empty() && images.is_empty() && compressed.is_empty() {
        return Ok(None);
    }
    if !compressed.is_empty() {
        tracing::warn!(
            topics = compressed.join(", "),
            "replay publishes a bag's raw images only: its CompressedImage topics are left out \
             (`isfm run --dataset BAG` tracks them)"
        );
    }
    let choice = TopicChoice {
        imu: None,
        images: images.clone(),
    };
    let bag = files.read(&choice, images.len())?;
    for d in &bag.damage {
        tracing::warn!("{d}; replaying the messages before it");
    }
    if let Some(r) = bag.bad_report() {
        tracing::warn!("{r}");
    }
    let vehicle = VehicleId::default();
    let encoded = |e: isfm_proto::EncodeError| LoggerError::Mcap {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let mut messages: Vec<RecordedMessage> = Vec::new();
    // Sequence numbers count per key, as a live publisher's do.
    for (seq, s) in bag.imu.iter().enumerate() {
        let data = isfm_proto::encode(seq as u64, s).map_err(encoded)?;
        messages.push(recorded(
            topics::imu(&vehicle),
            ImuSample::KIND,
            s.stamp_ns,
            data,
        ));
    }
    let mut unusable = 0usize;
    for (camera, (topic, list)) in bag.cameras.iter().enumerate() {
        let camera = u8::try_from(camera).unwrap_or(u8::MAX);
        let mut seq = 0u64;
        for image in list {
            let (width, height, data) = match image.gray_scaled(1) {
                Ok(g) => g,
                Err(e) => {
                    tracing::warn!(topic, index = image.index, cause = %e, "image left out");
                    unusable += 1;
                    continue;
                }
            };
            let msg = CameraImage {
                stamp_ns: image.stamp_ns,
                camera,
                width,
                height,
                format: PixelFormat::Mono8,
                data,
            };
            let data = isfm_proto::encode(seq, &msg).map_err(encoded)?;
            seq += 1;
            messages.push(recorded(
                topics::image(&vehicle, camera),
                CameraImage::KIND,
                image.stamp_ns,
                data,
            ));
        }
    }
    // Sensor order across topics, as the sensors produced them; a stable
    // sort keeps an IMU sample before an image of the same stamp.
    messages.sort_by_key(|m| m.stamp_ns);
    tracing::info!(
        imu = bag.imu.len(),
        images = messages.len() - bag.imu.len(),
        left_out = unusable + bag.bad.len(),
        "ROS 2 bag to replay"
    );
    Ok(Some(Recording {
        messages,
        damage: bag.damage.first().cloned(),
    }))
}

/// A message as the logger would have recorded it, received at its
/// sensor stamp.
fn recorded(key: String, kind: MessageKind, stamp_ns: i64, data: Vec<u8>) -> RecordedMessage {
    let t = u64::try_from(stamp_ns).unwrap_or(0);
    RecordedMessage {
        key,
        schema: kind.schema_name().to_owned(),
        log_time_ns: t,
        stamp_ns: t,
        data,
    }
}
