//! # isfm-proto: the contracts on the bus
//!
//! Everything that crosses a process boundary in isfm is defined here and
//! nowhere else: the message types (one module per publishing service), the
//! Zenoh key expressions they travel on ([`topics`]), and the one wire codec
//! ([`encode`] / [`decode`]) that wraps every payload in a versioned
//! [`Envelope`]. This crate does no I/O.
//!
//! ## Conventions
//!
//! - **Time** is `i64` nanoseconds on the sensor's own clock (the EuRoC
//!   convention); fields end in `_ns`.
//! - **Units** are SI and appear in field names: `gyro_rad_s`, `accel_m_s2`.
//! - **Frames** are named `a_from_b`: a [`Pose`] `a_from_b` maps coordinates
//!   in frame `b` to frame `a` (`p_a = R p_b + t`). `W` is the world (the
//!   IMU frame at start for the estimator; the simulator's or dataset's own
//!   world for ground truth), `B` is the body = the IMU, `C{n}` is camera n.
//!   EuRoC's `T_BS` is `body_from_camera`; the paper's `g_cb` is
//!   `camera_from_body`.
//! - **Rotations** travel as unit Hamilton quaternions ([`Quat`]).
//!
//! ## Wire format
//!
//! `encode` writes an [`Envelope`] header (schema version, message kind,
//! sequence number, stamp) followed by the payload, both with bincode 2's
//! standard configuration (little-endian, variable-length integers). `decode`
//! checks the size limit, the schema version and the message kind before it
//! looks at the payload, and rejects trailing bytes. It never panics: every
//! malformed input is a [`DecodeError`] with a short [`DecodeError::cause`]
//! that services count on their health topic. The bytes are pinned by
//! `tests/wire_format.rs`.
#![deny(missing_docs)]

pub mod calibration;
pub mod camera;
pub mod features;
pub mod geometry;
pub mod groundtruth;
pub mod health;
pub mod image;
pub mod imu;
pub mod metrics;
pub mod points;
pub mod state;
pub mod topics;
mod validate;

pub use calibration::{CalibrationEstimate, CameraCalibration};
pub use camera::{CameraIntrinsics, Distortion};
pub use features::{Feature, FeatureFrame};
pub use geometry::{Pose, Quat};
pub use groundtruth::GroundTruth;
pub use health::{CauseCount, Health};
pub use image::{CameraImage, PixelFormat};
pub use imu::{ImuNoise, ImuSample};
pub use metrics::Metrics;
pub use points::{MapPoint, MapPoints};
pub use state::{CameraExtrinsics, Covariance, StateEstimate, StatusFlags};
pub use topics::VehicleId;
pub use validate::{Invalid, Validate};

use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// The schema version this build writes and accepts.
///
/// History (bump on any change to a message's fields or their order, and
/// update the golden bytes in `tests/wire_format.rs` in the same commit):
/// - 1: first version.
/// - 2: the camera-IMU time offset and its σ in `StateEstimate` and
///   `CalibrationEstimate` (after `cameras` and after `gravity_sigma_m_s2`).
///   Later in 2, a new kind, [`MapPoints`] (9): no message changed, and a
///   reader without it refuses kind 9 as unknown.
pub const SCHEMA_VERSION: u16 = 2;

/// The largest encoded message accepted, in bytes. Big enough for an
/// uncompressed 1920×1200 RGB image; small enough that a corrupt length
/// prefix cannot make a decoder allocate gigabytes.
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;

/// bincode's configuration for every isfm payload. The limit makes bincode
/// refuse a length prefix larger than the message could hold before it
/// allocates anything.
fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Which message an envelope carries. The numbers are part of the wire
/// format: never reuse or renumber one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
#[repr(u16)]
pub enum MessageKind {
    /// [`ImuSample`]
    Imu = 1,
    /// [`CameraImage`]
    Image = 2,
    /// [`FeatureFrame`]
    Features = 3,
    /// [`StateEstimate`]
    State = 4,
    /// [`CalibrationEstimate`]
    Calibration = 5,
    /// [`GroundTruth`]
    GroundTruth = 6,
    /// [`Health`]
    Health = 7,
    /// [`Metrics`]
    Metrics = 8,
    /// [`MapPoints`]
    Points = 9,
}

impl MessageKind {
    /// Every kind, in wire-number order.
    pub const ALL: [MessageKind; 9] = [
        MessageKind::Imu,
        MessageKind::Image,
        MessageKind::Features,
        MessageKind::State,
        MessageKind::Calibration,
        MessageKind::GroundTruth,
        MessageKind::Health,
        MessageKind::Metrics,
        MessageKind::Points,
    ];

    /// The kind with this wire number, if any.
    pub fn from_u16(n: u16) -> Option<MessageKind> {
        MessageKind::ALL.into_iter().find(|k| *k as u16 == n)
    }

    /// The type's schema name, as recorded in MCAP files (`isfm.ImuSample`).
    pub fn schema_name(self) -> &'static str {
        match self {
            MessageKind::Imu => "isfm.ImuSample",
            MessageKind::Image => "isfm.CameraImage",
            MessageKind::Features => "isfm.FeatureFrame",
            MessageKind::State => "isfm.StateEstimate",
            MessageKind::Calibration => "isfm.CalibrationEstimate",
            MessageKind::GroundTruth => "isfm.GroundTruth",
            MessageKind::Health => "isfm.Health",
            MessageKind::Metrics => "isfm.Metrics",
            MessageKind::Points => "isfm.MapPoints",
        }
    }
}

impl std::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.schema_name())
    }
}

/// A type that travels on the bus.
pub trait Message: Serialize + DeserializeOwned {
    /// The kind written into the envelope, checked on decode.
    const KIND: MessageKind;
    /// The sensor-clock time the message refers to; copied into the
    /// envelope so that loggers and reorderers need not decode the payload.
    fn stamp_ns(&self) -> i64;
}

/// The header in front of every payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// [`SCHEMA_VERSION`] of the writer.
    pub schema_version: u16,
    /// [`MessageKind`] as its wire number.
    pub kind: u16,
    /// Per-publisher sequence number, starting at 0; a gap means loss.
    pub seq: u64,
    /// The payload's [`Message::stamp_ns`].
    pub stamp_ns: i64,
}

/// A decoded message with its header.
#[derive(Clone, Debug, PartialEq)]
pub struct Envelope<T> {
    /// The header as it came off the wire.
    pub header: Header,
    /// The message.
    pub payload: T,
}

/// Why a message could not be encoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// The encoded message would exceed [`MAX_MESSAGE_BYTES`].
    #[error("{kind} message exceeds the {limit}-byte limit")]
    TooLarge {
        /// What was being encoded.
        kind: MessageKind,
        /// [`MAX_MESSAGE_BYTES`].
        limit: usize,
    },
    /// bincode refused the value.
    #[error("cannot encode {kind}: {reason}")]
    Bincode {
        /// What was being encoded.
        kind: MessageKind,
        /// bincode's message.
        reason: String,
    },
}

/// Why bytes could not be decoded. Every variant is a property of the input;
/// none is a bug in the decoder.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// More bytes than [`MAX_MESSAGE_BYTES`].
    #[error("message of {len} bytes exceeds the {limit}-byte limit")]
    TooLarge {
        /// The input's length.
        len: usize,
        /// [`MAX_MESSAGE_BYTES`].
        limit: usize,
    },
    /// The header is truncated or malformed.
    #[error("malformed envelope header: {reason}")]
    Header {
        /// bincode's message.
        reason: String,
    },
    /// The writer speaks another schema version.
    #[error(
        "schema version {found} on the wire, this build speaks version {expected}: \
         upgrade the older side so that every service runs the same isfm release"
    )]
    VersionMismatch {
        /// The writer's version.
        found: u16,
        /// [`SCHEMA_VERSION`].
        expected: u16,
    },
    /// The envelope holds another message type than the one asked for
    /// (a publisher on the wrong topic, or a wire number this build does not
    /// know).
    #[error("envelope holds message kind {found} where {expected} was expected")]
    WrongKind {
        /// The wire number found.
        found: u16,
        /// The kind asked for.
        expected: MessageKind,
    },
    /// The payload does not decode as the expected type.
    #[error("malformed {kind} payload: {reason}")]
    Payload {
        /// The kind asked for.
        kind: MessageKind,
        /// bincode's message.
        reason: String,
    },
    /// Bytes are left over after a complete payload.
    #[error("{extra} trailing bytes after the {kind} payload")]
    TrailingBytes {
        /// The kind asked for.
        kind: MessageKind,
        /// How many bytes were left.
        extra: usize,
    },
}

impl DecodeError {
    /// A short, stable label of the cause, used as a health counter name.
    pub fn cause(&self) -> &'static str {
        match self {
            DecodeError::TooLarge { .. } => "too_large",
            DecodeError::Header { .. } => "malformed_header",
            DecodeError::VersionMismatch { .. } => "schema_version",
            DecodeError::WrongKind { .. } => "wrong_kind",
            DecodeError::Payload { .. } => "malformed_payload",
            DecodeError::TrailingBytes { .. } => "trailing_bytes",
        }
    }
}

/// Encodes `msg` with sequence number `seq` into one wire message.
pub fn encode<T: Message>(seq: u64, msg: &T) -> Result<Vec<u8>, EncodeError> {
    let header = Header {
        schema_version: SCHEMA_VERSION,
        kind: T::KIND as u16,
        seq,
        stamp_ns: msg.stamp_ns(),
    };
    let mut out =
        bincode::serde::encode_to_vec(header, config()).map_err(|e| EncodeError::Bincode {
            kind: T::KIND,
            reason: e.to_string(),
        })?;
    // Encoding has no limit of its own in bincode; the size is checked after.
    let body = bincode::serde::encode_to_vec(msg, bincode::config::standard()).map_err(|e| {
        EncodeError::Bincode {
            kind: T::KIND,
            reason: e.to_string(),
        }
    })?;
    if out.len() + body.len() > MAX_MESSAGE_BYTES {
        return Err(EncodeError::TooLarge {
            kind: T::KIND,
            limit: MAX_MESSAGE_BYTES,
        });
    }
    out.extend_from_slice(&body);
    Ok(out)
}

/// Reads only the header of a wire message, with the size and version
/// checks; for services (the logger, the reorderer) that route messages
/// without needing their contents. Returns the header and the offset where
/// the payload starts.
pub fn decode_header(bytes: &[u8]) -> Result<(Header, usize), DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge {
            len: bytes.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    let (header, used): (Header, usize) = bincode::serde::decode_from_slice(bytes, config())
        .map_err(|e| DecodeError::Header {
            reason: e.to_string(),
        })?;
    if header.schema_version != SCHEMA_VERSION {
        return Err(DecodeError::VersionMismatch {
            found: header.schema_version,
            expected: SCHEMA_VERSION,
        });
    }
    Ok((header, used))
}

/// Decodes one wire message of type `T`: size limit, header, version, kind,
/// payload, and no trailing bytes.
pub fn decode<T: Message>(bytes: &[u8]) -> Result<Envelope<T>, DecodeError> {
    let (header, used) = decode_header(bytes)?;
    if header.kind != T::KIND as u16 {
        return Err(DecodeError::WrongKind {
            found: header.kind,
            expected: T::KIND,
        });
    }
    let rest = &bytes[used..];
    let (payload, n): (T, usize) =
        bincode::serde::decode_from_slice(rest, config()).map_err(|e| DecodeError::Payload {
            kind: T::KIND,
            reason: e.to_string(),
        })?;
    if n != rest.len() {
        return Err(DecodeError::TrailingBytes {
            kind: T::KIND,
            extra: rest.len() - n,
        });
    }
    Ok(Envelope { header, payload })
}
