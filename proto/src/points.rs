//! The points in the estimator's state.
//!
//! Published by the estimator on [`crate::topics::points`] at a few hertz
//! of sensor time (every point of the state each time), for viewers on
//! another host: the state message carries only their number.

use serde::{Deserialize, Serialize};

/// One point of the state, where the estimate puts it now.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapPoint {
    /// The camera whose track it is.
    pub camera: u8,
    /// That camera's track id (as in [`crate::Feature::track_id`]).
    pub track_id: u64,
    /// Position in the estimator's world frame, m.
    pub position_world_m: [f64; 3],
    /// 1σ of the logarithm of its depth from the camera that anchors it
    /// (the filter's parametrisation): the depth's 1σ is about the depth
    /// times this.
    pub log_depth_sigma: f64,
}

/// Every point in the state at one instant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapPoints {
    /// Sensor-clock time of the state they belong to, ns.
    pub stamp_ns: i64,
    /// The points, in no particular order.
    pub points: Vec<MapPoint>,
}

impl crate::Message for MapPoints {
    const KIND: crate::MessageKind = crate::MessageKind::Points;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
