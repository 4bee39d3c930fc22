//! Camera images.
//!
//! Published by a camera driver or by `isfm replay`, on
//! [`crate::topics::image`]. Subscribed by the tracker and the logger.

use serde::{Deserialize, Serialize};

/// How the pixels of a [`CameraImage`] are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum PixelFormat {
    /// 8-bit grey, one byte a pixel.
    Mono8,
    /// 8-bit red, green, blue, three bytes a pixel.
    Rgb8,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Rgb8 => 3,
        }
    }
}

/// One raw (distorted) image, rows top to bottom, no padding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraImage {
    /// Sensor-clock time of the exposure, ns.
    pub stamp_ns: i64,
    /// Camera index `n` (`cam{n}` in the dataset).
    pub camera: u8,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel layout.
    pub format: PixelFormat,
    /// `width × height × bytes_per_pixel` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl crate::Message for CameraImage {
    const KIND: crate::MessageKind = crate::MessageKind::Image;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
