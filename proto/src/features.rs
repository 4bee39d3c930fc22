//! Tracked point features.
//!
//! Published by the tracker (KLT on images, or a replayed `features.csv`)
//! and by `sim`, on [`crate::topics::features`]. Subscribed by the estimator
//! and the logger. The estimator needs no distortion model: every feature
//! carries its undistorted normalised coordinates.

use serde::{Deserialize, Serialize};

/// One feature in one image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// Stable across the frames of one track; a new track gets a new id,
    /// never a reused one.
    pub track_id: u64,
    /// Raw (distorted) pixel coordinates, `u` right and `v` down, pixels.
    pub pixel: [f64; 2],
    /// Undistorted normalised image coordinates `(x/z, y/z)` in the camera
    /// frame.
    pub normalized: [f64; 2],
}

/// The features one camera saw at one instant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureFrame {
    /// Sensor-clock time of the image, ns.
    pub stamp_ns: i64,
    /// Camera index.
    pub camera: u8,
    /// The features, in no particular order, each track id at most once.
    pub features: Vec<Feature>,
}

impl crate::Message for FeatureFrame {
    const KIND: crate::MessageKind = crate::MessageKind::Features;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
