//! The ROS 2 messages isfm reads, decoded from CDR ([`super::cdr`]), with
//! their fields in the order of their `.msg` definitions (ROS 2 Humble and
//! later; these layouts have not changed since Foxy). The header types
//! write themselves too, for the messages isfm publishes
//! ([`super::odometry`]).

use super::cdr::{CdrError, CdrReader, CdrWriter};
use crate::gray::luma_bt601;
use isfm_proto::ImuSample;

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds (of the Unix epoch for a sensor's clock).
    pub sec: i32,
    /// Nanoseconds within the second, `< 1e9`.
    pub nanosec: u32,
}

impl Time {
    /// Reads one.
    pub fn read(r: &mut CdrReader<'_>) -> Result<Time, CdrError> {
        Ok(Time {
            sec: r.i32("stamp.sec")?,
            nanosec: r.u32("stamp.nanosec")?,
        })
    }

    /// The time `ns` nanoseconds after the epoch; an error for a negative
    /// time (rclcpp refuses one) or one past `int32` seconds (2038).
    pub fn from_ns(ns: i64) -> Result<Time, CdrError> {
        let sec = i32::try_from(ns.div_euclid(1_000_000_000))
            .ok()
            .filter(|&s| s >= 0)
            .ok_or_else(|| {
                CdrError::Invalid(format!(
                    "stamp {ns} ns is not a ROS time (0 to 2^31 s after the epoch)"
                ))
            })?;
        // In 0..1e9 by `rem_euclid`, so the conversion cannot fail.
        let nanosec = u32::try_from(ns.rem_euclid(1_000_000_000)).unwrap_or(0);
        Ok(Time { sec, nanosec })
    }

    /// Writes it.
    pub fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }

    /// Nanoseconds; an error for `nanosec` of a second or more, which no
    /// clock writes.
    pub fn ns(&self) -> Result<i64, CdrError> {
        if self.nanosec >= 1_000_000_000 {
            return Err(CdrError::Invalid(format!(
                "stamp.nanosec {} is a second or more",
                self.nanosec
            )));
        }
        Ok(i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec))
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// When the data was taken (sensor time).
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

impl Header {
    /// Reads one.
    pub fn read(r: &mut CdrReader<'_>) -> Result<Header, CdrError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?.to_owned(),
        })
    }

    /// Writes it.
    pub fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
}

/// `sensor_msgs/msg/Imu`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Imu {
    /// Stamp and frame.
    pub header: Header,
    /// Orientation, x y z w (unused by isfm).
    pub orientation: [f64; 4],
    /// Its covariance, row-major (`[0] = -1`: no orientation).
    pub orientation_covariance: [f64; 9],
    /// Angular velocity, rad/s.
    pub angular_velocity: [f64; 3],
    /// Its covariance.
    pub angular_velocity_covariance: [f64; 9],
    /// Specific force, m/s².
    pub linear_acceleration: [f64; 3],
    /// Its covariance.
    pub linear_acceleration_covariance: [f64; 9],
}

impl Imu {
    /// Decodes a payload.
    pub fn decode(payload: &[u8]) -> Result<Imu, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Ok(Imu {
            header: Header::read(&mut r)?,
            orientation: r.f64s("orientation")?,
            orientation_covariance: r.f64s("orientation_covariance")?,
            angular_velocity: r.f64s("angular_velocity")?,
            angular_velocity_covariance: r.f64s("angular_velocity_covariance")?,
            linear_acceleration: r.f64s("linear_acceleration")?,
            linear_acceleration_covariance: r.f64s("linear_acceleration_covariance")?,
        })
    }

    /// The sample isfm runs on: header stamp, gyro and accelerometer; an
    /// error for a bad stamp or a non-finite reading.
    pub fn sample(&self) -> Result<ImuSample, CdrError> {
        let s = ImuSample {
            stamp_ns: self.header.stamp.ns()?,
            gyro_rad_s: self.angular_velocity,
            accel_m_s2: self.linear_acceleration,
        };
        if !s
            .gyro_rad_s
            .iter()
            .chain(&s.accel_m_s2)
            .all(|v| v.is_finite())
        {
            return Err(CdrError::Invalid(
                "a non-finite angular velocity or acceleration".into(),
            ));
        }
        Ok(s)
    }
}

/// `sensor_msgs/msg/Image`: raw pixels.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Image {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`mono8`, `bgr8`, … of `sensor_msgs/image_encodings.hpp`).
    pub encoding: String,
    /// Whether multi-byte pixels are big endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// `step × height` bytes.
    pub data: Vec<u8>,
}

/// The encodings [`Image::gray8`] reads, for error messages.
pub const IMAGE_ENCODINGS: &str = "mono8, 8UC1, mono16, 16UC1, rgb8, bgr8";

impl Image {
    /// Decodes a payload, checking that its data holds `step × height`
    /// bytes.
    pub fn decode(payload: &[u8]) -> Result<Image, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let header = Header::read(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let encoding = r.string("encoding")?.to_owned();
        let is_bigendian = r.u8("is_bigendian")?;
        let step = r.u32("step")?;
        let data = r.bytes("data")?;
        // An image of no pixels is nothing to track, and one of 0 × 2³²
        // rows of no bytes adds up (`0 = 0 × h`) while its conversion
        // would walk four billion empty rows (found by `decode_ros2`).
        if width == 0 || height == 0 {
            return Err(CdrError::Invalid(format!(
                "an image of {width} × {height} pixels holds nothing"
            )));
        }
        let need = u64::from(step) * u64::from(height);
        if data.len() as u64 != need {
            return Err(CdrError::Invalid(format!(
                "{} bytes of data for {height} rows of {step} bytes",
                data.len()
            )));
        }
        Ok(Image {
            header,
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data: data.to_vec(),
        })
    }

    /// The image as 8-bit grey, row-major (width, height, pixels), as
    /// isfm's file decoder gives a PNG of it: 16-bit grey keeps its high
    /// byte, colour is [`luma_bt601`]. An encoding not in
    /// [`IMAGE_ENCODINGS`] (Bayer, float, YUV) is an error.
    pub fn gray8(&self) -> Result<(u32, u32, Vec<u8>), CdrError> {
        let bytes_per_px: usize = match self.encoding.as_str() {
            "mono8" | "8UC1" => 1,
            "mono16" | "16UC1" => 2,
            "rgb8" | "bgr8" => 3,
            other => {
                return Err(CdrError::Invalid(format!(
                    "image encoding {other:?} is not one isfm reads ({IMAGE_ENCODINGS})"
                )))
            }
        };
        let (w, h) = (self.width as usize, self.height as usize);
        let row = w
            .checked_mul(bytes_per_px)
            .filter(|&n| n <= self.step as usize)
            .ok_or_else(|| {
                CdrError::Invalid(format!(
                    "rows of {} bytes hold no {w} {} pixels",
                    self.step, self.encoding
                ))
            })?;
        let mut out = Vec::with_capacity(w * h);
        for y in 0..h {
            let start = y * self.step as usize;
            let Some(px) = self.data.get(start..start + row) else {
                return Err(CdrError::Invalid(format!("row {y} is past the data")));
            };
            match self.encoding.as_str() {
                "mono8" | "8UC1" => out.extend_from_slice(px),
                "mono16" | "16UC1" => {
                    let high = usize::from(self.is_bigendian == 0);
                    out.extend(px.chunks_exact(2).map(|p| p[high]));
                }
                "rgb8" => out.extend(px.chunks_exact(3).map(|p| luma_bt601(p[0], p[1], p[2]))),
                _ => out.extend(px.chunks_exact(3).map(|p| luma_bt601(p[2], p[1], p[0]))),
            }
        }
        Ok((self.width, self.height, out))
    }
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// What image_transport says of it (`jpeg`, `png`, `mono8; png
    /// compressed`, …); the decoder goes by the bytes, not by this.
    pub format: String,
    /// The file's bytes.
    pub data: Vec<u8>,
}

impl CompressedImage {
    /// Decodes a payload.
    pub fn decode(payload: &[u8]) -> Result<CompressedImage, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Ok(CompressedImage {
            header: Header::read(&mut r)?,
            format: r.string("format")?.to_owned(),
            data: r.bytes("data")?.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(w: &mut CdrWriter, sec: i32, nanosec: u32, frame: &str) {
        w.i32(sec);
        w.u32(nanosec);
        w.string(frame);
    }

    fn imu_payload() -> Vec<u8> {
        let mut w = CdrWriter::default();
        header(&mut w, 1_403_715_273, 262_142_976, "imu0");
        w.f64s(&[0.0, 0.0, 0.0, 1.0]);
        w.f64s(&[-1.0; 9]);
        w.f64s(&[0.1, 0.2, 0.3]);
        w.f64s(&[0.0; 9]);
        w.f64s(&[9.0, 0.5, -0.25]);
        w.f64s(&[0.0; 9]);
        w.finish()
    }

    /// The same bytes with every multi-byte field swapped: a big-endian
    /// payload laid out by hand from the little-endian one (offsets of a
    /// header with a 5-byte frame id: 0 sec, 4 nanosec, 8 length, 12
    /// "imu0\0", pad to 24, then 37 float64s).
    fn to_big_endian(le: &[u8]) -> Vec<u8> {
        let mut be = vec![0, 0, 0, 0];
        let body = &le[4..];
        for range in [0..4, 4..8, 8..12] {
            be.extend(body[range].iter().rev());
        }
        be.extend_from_slice(&body[12..24]);
        for f in body[24..].chunks_exact(8) {
            be.extend(f.iter().rev());
        }
        be
    }

    #[test]
    fn an_imu_message_decodes_in_both_byte_orders() {
        let le = imu_payload();
        for p in [le.clone(), to_big_endian(&le)] {
            let m = Imu::decode(&p).expect("decodes");
            assert_eq!(m.header.frame_id, "imu0");
            let s = m.sample().expect("usable");
            assert_eq!(s.stamp_ns, 1_403_715_273_262_142_976);
            assert_eq!(s.gyro_rad_s, [0.1, 0.2, 0.3]);
            assert_eq!(s.accel_m_s2, [9.0, 0.5, -0.25]);
        }
        for cut in 0..le.len() {
            assert!(Imu::decode(&le[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn a_time_from_ns_is_a_ros_time_or_an_error() {
        assert_eq!(
            Time::from_ns(1_403_715_273_262_142_976),
            Ok(Time {
                sec: 1_403_715_273,
                nanosec: 262_142_976
            })
        );
        assert_eq!(Time::from_ns(0), Ok(Time::default()));
        assert!(Time::from_ns(-1).is_err());
        assert!(Time::from_ns((i64::from(i32::MAX) + 1) * 1_000_000_000).is_err());
    }

    #[test]
    fn a_bad_stamp_or_reading_is_an_error() {
        let mut m = Imu::decode(&imu_payload()).expect("decodes");
        m.header.stamp.nanosec = 1_000_000_000;
        assert!(m.sample().is_err());
        m.header.stamp.nanosec = 0;
        m.angular_velocity[1] = f64::NAN;
        assert!(m.sample().is_err());
    }

    fn image_payload(encoding: &str, w: u32, h: u32, step: u32, data: &[u8]) -> Vec<u8> {
        let mut c = CdrWriter::default();
        header(&mut c, 5, 7, "cam0");
        c.u32(h);
        c.u32(w);
        c.string(encoding);
        c.u8(0);
        c.u32(step);
        c.bytes(data);
        c.finish()
    }

    #[test]
    fn images_turn_grey_as_the_file_decoder_turns_them() {
        // Two rows of two pixels, rows padded to 8 bytes.
        let rgb = [200, 100, 50, 0, 0, 0, 9, 9, 10, 20, 30, 255, 255, 255, 1, 1];
        let grey = Image::decode(&image_payload("rgb8", 2, 2, 8, &rgb))
            .expect("decodes")
            .gray8()
            .expect("rgb8");
        assert_eq!(
            grey,
            (
                2,
                2,
                vec![luma_bt601(200, 100, 50), 0, luma_bt601(10, 20, 30), 255]
            )
        );
        let bgr = Image::decode(&image_payload("bgr8", 1, 1, 3, &[50, 100, 200]))
            .expect("decodes")
            .gray8()
            .expect("bgr8");
        assert_eq!(bgr.2, vec![luma_bt601(200, 100, 50)]);
        let mut deep = Image::decode(&image_payload("mono16", 2, 1, 4, &[0x34, 0x12, 0xff, 0x8f]))
            .expect("decodes");
        assert_eq!(deep.gray8().expect("mono16").2, vec![0x12, 0x8f]);
        deep.is_bigendian = 1;
        assert_eq!(deep.gray8().expect("mono16").2, vec![0x34, 0xff]);
        let mono = Image::decode(&image_payload("mono8", 3, 1, 3, &[1, 2, 3])).expect("decodes");
        assert_eq!(mono.header.stamp.ns(), Ok(5_000_000_007));
        assert_eq!(mono.gray8().expect("mono8").2, vec![1, 2, 3]);
    }

    #[test]
    fn an_image_that_does_not_add_up_is_an_error() {
        // Data shorter than step × height.
        assert!(Image::decode(&image_payload("mono8", 3, 2, 3, &[1, 2, 3])).is_err());
        // A row shorter than its pixels.
        let narrow = Image::decode(&image_payload("rgb8", 3, 1, 4, &[0; 4])).expect("decodes");
        assert!(narrow.gray8().is_err());
        // An encoding isfm does not read, named in the error.
        let bayer = Image::decode(&image_payload("bayer_rggb8", 1, 1, 1, &[0])).expect("decodes");
        let e = bayer.gray8().expect_err("bayer").to_string();
        assert!(e.contains("bayer_rggb8") && e.contains("mono8"), "{e}");
        // No pixels: refused at once, not walked row by empty row.
        for (w, h, step) in [(0, u32::MAX, 0), (4, 0, 4), (0, 0, 0)] {
            let e = Image::decode(&image_payload("mono8", w, h, step, &[]))
                .expect_err("an empty image")
                .to_string();
            assert!(e.contains("holds nothing"), "{e}");
        }
        let p = image_payload("mono8", 3, 1, 3, &[1, 2, 3]);
        for cut in 0..p.len() {
            assert!(Image::decode(&p[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn a_compressed_image_keeps_its_bytes() {
        let mut c = CdrWriter::default();
        header(&mut c, 1, 2, "cam0");
        c.string("png");
        c.bytes(b"\x89PNG...");
        let p = c.finish();
        let m = CompressedImage::decode(&p).expect("decodes");
        assert_eq!(
            (m.format.as_str(), m.data.as_slice()),
            ("png", &b"\x89PNG..."[..])
        );
        for cut in 0..p.len() {
            assert!(CompressedImage::decode(&p[..cut]).is_err(), "cut at {cut}");
        }
    }
}
