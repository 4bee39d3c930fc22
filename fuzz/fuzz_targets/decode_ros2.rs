//! Any bytes offered as a ROS 2 bag message (CDR `sensor_msgs/msg/Imu`,
//! `Image`, `CompressedImage`), as `isfm run` and `isfm replay` read them
//! from a bag: decoded or refused, never a panic, an abort or an
//! allocation the bytes cannot back. The first byte picks the type, so
//! one corpus reaches all three and the image's conversion to grey.
#![no_main]

use isfm_dataset::ros2::messages::{CompressedImage, Image, Imu};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&kind, payload)) = data.split_first() else {
        return;
    };
    match kind % 3 {
        0 => {
            let _ = Imu::decode(payload);
        }
        1 => {
            if let Ok(image) = Image::decode(payload) {
                let _ = image.gray8();
            }
        }
        _ => {
            if let Ok(image) = CompressedImage::decode(payload) {
                // The PNG or JPEG inside, as the tracker decodes it.
                let _ = isfm_dataset::gray::decode_gray_bytes(&image.data);
            }
        }
    }
});
