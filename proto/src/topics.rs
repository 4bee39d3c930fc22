//! Zenoh key expressions, one function per topic. Services never build a
//! key with `format!` themselves.
//!
//! Every topic lives under `isfm/{vehicle}/`, so that one router can carry
//! several vehicles and a base station can subscribe to one of them with
//! [`vehicle_all`] or to all with [`EVERYTHING`].

use crate::MessageKind;
use std::fmt;

/// Every isfm topic of every vehicle.
pub const EVERYTHING: &str = "isfm/**";

/// A vehicle's name: one non-empty key-expression chunk (letters, digits,
/// `-` and `_`), so that it cannot widen or break the key expressions built
/// from it.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct VehicleId(String);

/// Why a vehicle name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid vehicle name {0:?}: use 1-64 letters, digits, '-' or '_'")]
pub struct InvalidVehicleId(pub String);

impl VehicleId {
    /// Validates a vehicle name.
    pub fn new(name: &str) -> Result<VehicleId, InvalidVehicleId> {
        let ok = !name.is_empty()
            && name.len() <= 64
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if ok {
            Ok(VehicleId(name.to_owned()))
        } else {
            Err(InvalidVehicleId(name.to_owned()))
        }
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for VehicleId {
    fn default() -> Self {
        VehicleId("isfm0".to_owned())
    }
}

impl fmt::Display for VehicleId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for VehicleId {
    type Err = InvalidVehicleId;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        VehicleId::new(s)
    }
}

/// `isfm/{vehicle}/imu`: [`crate::ImuSample`].
pub fn imu(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/imu")
}

/// `isfm/{vehicle}/cam/{n}/image`: [`crate::CameraImage`].
pub fn image(vehicle: &VehicleId, camera: u8) -> String {
    format!("isfm/{vehicle}/cam/{camera}/image")
}

/// `isfm/{vehicle}/cam/{n}/features`: [`crate::FeatureFrame`].
pub fn features(vehicle: &VehicleId, camera: u8) -> String {
    format!("isfm/{vehicle}/cam/{camera}/features")
}

/// `isfm/{vehicle}/cam/*/features`: the features of every camera.
pub fn features_all(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/cam/*/features")
}

/// `isfm/{vehicle}/cam/*/image`: the images of every camera.
pub fn image_all(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/cam/*/image")
}

/// `isfm/{vehicle}/state`: [`crate::StateEstimate`].
pub fn state(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/state")
}

/// `isfm/{vehicle}/state/fast`: [`crate::StateEstimate`] too, but
/// published the moment each IMU sample arrives: the filter's last state
/// carried forward by the samples it has not used yet (flagged
/// [`crate::StatusFlags::PREDICTED`]). The filter's in-order stream on
/// [`state`] waits for each frame's tracking; this one does not, so it is
/// what a controller steers by. It is not reproducible by a replay, since
/// it depends on when the inputs arrived.
pub fn state_fast(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/state/fast")
}

/// `isfm/{vehicle}/calibration`: [`crate::CalibrationEstimate`].
pub fn calibration(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/calibration")
}

/// `isfm/{vehicle}/points`: [`crate::MapPoints`].
pub fn points(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/points")
}

/// `isfm/{vehicle}/groundtruth`: [`crate::GroundTruth`].
pub fn groundtruth(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/groundtruth")
}

/// `isfm/{vehicle}/health/{service}`: [`crate::Health`].
pub fn health(vehicle: &VehicleId, service: &str) -> String {
    format!("isfm/{vehicle}/health/{service}")
}

/// `isfm/{vehicle}/health/*`: every service's health.
pub fn health_all(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/health/*")
}

/// `isfm/{vehicle}/metrics`: [`crate::Metrics`].
pub fn metrics(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/metrics")
}

/// `isfm/{vehicle}/**`: everything of one vehicle.
pub fn vehicle_all(vehicle: &VehicleId) -> String {
    format!("isfm/{vehicle}/**")
}

/// A key expression taken apart.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topic {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// What travels on it.
    pub kind: MessageKind,
    /// The camera index, for image and feature topics.
    pub camera: Option<u8>,
    /// The service name, for health topics.
    pub service: Option<String>,
    /// For a state topic: the low-latency stream ([`state_fast`]) rather
    /// than the filter's own.
    pub fast: bool,
}

/// Parses a concrete key built by the functions above; `None` for anything
/// else.
pub fn parse(key: &str) -> Option<Topic> {
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 3 || parts[0] != "isfm" {
        return None;
    }
    let vehicle = VehicleId::new(parts[1]).ok()?;
    let topic = |kind, camera, service| {
        Some(Topic {
            vehicle: vehicle.clone(),
            kind,
            camera,
            service,
            fast: false,
        })
    };
    match &parts[2..] {
        ["imu"] => topic(MessageKind::Imu, None, None),
        ["state"] => topic(MessageKind::State, None, None),
        ["state", "fast"] => {
            topic(MessageKind::State, None, None).map(|t| Topic { fast: true, ..t })
        }
        ["calibration"] => topic(MessageKind::Calibration, None, None),
        ["points"] => topic(MessageKind::Points, None, None),
        ["groundtruth"] => topic(MessageKind::GroundTruth, None, None),
        ["metrics"] => topic(MessageKind::Metrics, None, None),
        ["health", s] if !s.is_empty() => topic(MessageKind::Health, None, Some(s.to_string())),
        ["cam", n, "image"] => topic(MessageKind::Image, Some(n.parse().ok()?), None),
        ["cam", n, "features"] => topic(MessageKind::Features, Some(n.parse().ok()?), None),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_parses_back() {
        let v = VehicleId::new("mav-1").unwrap();
        let cases = [
            (imu(&v), MessageKind::Imu),
            (image(&v, 1), MessageKind::Image),
            (features(&v, 0), MessageKind::Features),
            (state(&v), MessageKind::State),
            (state_fast(&v), MessageKind::State),
            (calibration(&v), MessageKind::Calibration),
            (points(&v), MessageKind::Points),
            (groundtruth(&v), MessageKind::GroundTruth),
            (health(&v, "tracker"), MessageKind::Health),
            (metrics(&v), MessageKind::Metrics),
        ];
        for (key, kind) in cases {
            let t = parse(&key).unwrap_or_else(|| panic!("{key} does not parse"));
            assert_eq!(t.kind, kind, "{key}");
            assert_eq!(t.vehicle, v);
        }
        assert_eq!(parse(&image(&v, 1)).unwrap().camera, Some(1));
        assert!(parse(&state_fast(&v)).unwrap().fast);
        assert!(!parse(&state(&v)).unwrap().fast);
        assert_eq!(
            parse(&health(&v, "tracker")).unwrap().service.as_deref(),
            Some("tracker")
        );
    }

    #[test]
    fn vehicle_names_cannot_widen_a_key() {
        for bad in ["", "a/b", "*", "**", "a$b", "a b", "é"] {
            assert!(VehicleId::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(parse("isfm/v/cam/x/image").is_none());
        assert!(parse("other/v/imu").is_none());
        assert!(parse("isfm/v/imu/extra").is_none());
    }
}
