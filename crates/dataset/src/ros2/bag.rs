//! ROS 2 bags in MCAP storage: the IMU and the camera images of a run.
//!
//! A bag is either one `.mcap` file or the folder `ros2 bag record`
//! writes (a `metadata.yaml` listing its `.mcap` files in
//! `relative_file_paths`). Its messages are read with
//! [`isfm_recording::read_messages`], which trusts no length in the file;
//! a topic's messages must be CDR (`message_encoding: cdr`). Topics are
//! chosen by type unless named: the one `sensor_msgs/msg/Imu` topic, and
//! for each camera an `Image` or `CompressedImage` topic.
//!
//! Stamps are the messages' `header.stamp` (sensor time), never the log
//! time (when the recorder got them). A message that does not decode, or
//! that repeats a stamp of its topic, is skipped and recorded with its
//! file, topic and index in [`Bag::bad`].

use super::messages::{CompressedImage, Image, Imu};
use crate::{Error, Result};
use isfm_proto::ImuSample;
use std::path::{Path, PathBuf};

/// `sensor_msgs/msg/Imu`'s schema name.
pub const IMU_TYPE: &str = "sensor_msgs/msg/Imu";
/// `sensor_msgs/msg/Image`'s schema name.
pub const IMAGE_TYPE: &str = "sensor_msgs/msg/Image";
/// `sensor_msgs/msg/CompressedImage`'s schema name.
pub const COMPRESSED_IMAGE_TYPE: &str = "sensor_msgs/msg/CompressedImage";

/// Which topics to read; `None` or empty: chosen by type.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TopicChoice {
    /// The IMU topic.
    pub imu: Option<String>,
    /// The image topic of camera 0, 1, … in that order.
    pub images: Vec<String>,
}

/// A message skipped, and where it is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BadMessage {
    /// The `.mcap` file.
    pub file: PathBuf,
    /// Its topic.
    pub topic: String,
    /// Its index among its topic's messages in the bag, from 0.
    pub index: usize,
    /// What was wrong.
    pub reason: String,
}

impl std::fmt::Display for BadMessage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: {} message {}: {}",
            self.file.display(),
            self.topic,
            self.index,
            self.reason
        )
    }
}

/// An image message, decoded from CDR but not to pixels.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ImageMessage {
    /// `sensor_msgs/msg/Image`.
    Raw(Image),
    /// `sensor_msgs/msg/CompressedImage`.
    Compressed(CompressedImage),
}

/// One image of a camera.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BagImage {
    /// `header.stamp`, ns.
    pub stamp_ns: i64,
    /// Its topic.
    pub topic: String,
    /// Its index among its topic's messages, from 0.
    pub index: usize,
    /// The message.
    pub message: ImageMessage,
}

impl BagImage {
    /// Its pixels as 8-bit grey at 1/`factor` of its size (1, 2, 4 or 8),
    /// as [`crate::gray::decode_gray_scaled_bytes`] gives a file of it: a
    /// raw image through [`Image::gray8`], a compressed one through the
    /// image decoders. An error with the reason when it cannot be.
    pub fn gray_scaled(&self, factor: u32) -> std::result::Result<(u32, u32, Vec<u8>), String> {
        match &self.message {
            ImageMessage::Raw(image) => {
                let (w, h, px) = image.gray8().map_err(|e| e.to_string())?;
                crate::gray::reduce(w, h, px, factor)
            }
            ImageMessage::Compressed(image) => {
                crate::gray::decode_gray_scaled_bytes(&image.data, factor)
            }
        }
    }
}

/// What a bag held for a run.
#[derive(Clone, Debug, Default)]
pub struct Bag {
    /// The IMU topic read.
    pub imu_topic: String,
    /// Its samples, in stamp order.
    pub imu: Vec<ImuSample>,
    /// Each camera's topic and images in stamp order, camera 0 first.
    pub cameras: Vec<(String, Vec<BagImage>)>,
    /// Messages skipped on the topics read.
    pub bad: Vec<BadMessage>,
    /// Files whose reading stopped at damage, and where.
    pub damage: Vec<String>,
    /// Messages in the bag, on every topic.
    pub messages: usize,
}

impl Bag {
    /// One line for a log or an error about the skipped messages: how
    /// many and the first few with file, topic and index. `None` when
    /// nothing was skipped.
    pub fn bad_report(&self) -> Option<String> {
        const FIRST: usize = 3;
        if self.bad.is_empty() {
            return None;
        }
        let first: Vec<String> = self.bad.iter().take(FIRST).map(|b| b.to_string()).collect();
        Some(format!(
            "skipped {} bag message(s): {}{}",
            self.bad.len(),
            first.join("; "),
            if self.bad.len() > FIRST { "; …" } else { "" }
        ))
    }
}

/// Whether `path` is a ROS 2 bag: a file that starts with the MCAP magic,
/// or a folder with a `metadata.yaml` (and no EuRoC `mav0`).
pub fn is_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file() && !path.join("mav0").exists();
    }
    let mut magic = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
        .is_ok_and(|()| &magic == isfm_recording::MAGIC)
}

/// The `.mcap` files of a bag, in recording order: the file itself, or
/// the folder's `metadata.yaml` `relative_file_paths` (its `.mcap` files
/// by name when it lists none).
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>> {
    if !path.is_dir() {
        return Ok(vec![path.to_owned()]);
    }
    let meta = path.join("metadata.yaml");
    let v = crate::yaml::parse_yaml(&meta)?;
    let listed: Vec<PathBuf> = v
        .get("rosbag2_bagfile_information")
        .and_then(|i| i.get("relative_file_paths"))
        .and_then(|p| p.as_sequence())
        .map(|s| {
            s.iter()
                .filter_map(|f| f.as_str())
                .map(|f| path.join(f))
                .collect()
        })
        .unwrap_or_default();
    let files = if listed.is_empty() {
        let mut found: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|e| Error::io(path, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        found.sort();
        found
    } else {
        listed
    };
    if files.is_empty() {
        return Err(Error::invalid(&meta, "a ROS 2 bag without an .mcap file"));
    }
    if let Some(f) = files
        .iter()
        .find(|f| f.extension().is_none_or(|x| x != "mcap"))
    {
        return Err(Error::invalid(
            f,
            "not MCAP storage (isfm reads ROS 2 bags in MCAP, not sqlite3: \
             `ros2 bag convert` or record with `-s mcap`)",
        ));
    }
    Ok(files)
}

/// A topic: its name, type (schema name) and message encoding.
struct TopicInfo {
    name: String,
    schema: String,
    encoding: String,
}

/// A message's content with where it came from, until it is put in stamp
/// order.
struct Stamped<T> {
    stamp_ns: i64,
    file: usize,
    index: usize,
    item: T,
}

/// A bag's messages, read but not decoded.
pub struct BagFiles {
    path: PathBuf,
    files: Vec<PathBuf>,
    raw: Vec<(usize, isfm_recording::RawMessage)>,
    topics: Vec<TopicInfo>,
    damage: Vec<String>,
}

impl BagFiles {
    /// Reads the messages of the bag at `path` (see [`bag_files`]); an
    /// error when a file cannot be read or is not MCAP.
    pub fn open(path: &Path) -> Result<BagFiles> {
        let files = bag_files(path)?;
        let mut raw = Vec::new();
        let mut damage = Vec::new();
        for (i, file) in files.iter().enumerate() {
            let bytes = std::fs::read(file).map_err(|e| Error::io(file, e))?;
            let found =
                isfm_recording::read_messages(&bytes).map_err(|r| Error::invalid(file, r))?;
            if let Some(d) = found.damage {
                damage.push(format!("{}: reading stopped at {d}", file.display()));
            }
            raw.extend(found.messages.into_iter().map(|m| (i, m)));
        }
        let mut topics: Vec<TopicInfo> = Vec::new();
        for (_, m) in &raw {
            if !topics.iter().any(|t| t.name == m.topic) {
                topics.push(TopicInfo {
                    name: m.topic.clone(),
                    schema: m.schema.clone(),
                    encoding: m.encoding.clone(),
                });
            }
        }
        Ok(BagFiles {
            path: path.to_owned(),
            files,
            raw,
            topics,
            damage,
        })
    }

    /// The topics whose type is one of `types`, in order of their first
    /// message.
    pub fn topics_of_type(&self, types: &[&str]) -> Vec<String> {
        self.topics
            .iter()
            .filter(|t| types.contains(&t.schema.as_str()))
            .map(|t| t.name.clone())
            .collect()
    }

    /// Decodes the IMU and `cameras` cameras' images. An error when a
    /// topic to read is missing or not CDR, or when topics by type are
    /// ambiguous (naming the choices).
    pub fn read(&self, choice: &TopicChoice, cameras: usize) -> Result<Bag> {
        let (path, files, raw, topics) = (&self.path, &self.files, &self.raw, &self.topics);
        let mut bag = Bag {
            damage: self.damage.clone(),
            messages: raw.len(),
            ..Bag::default()
        };
        bag.imu_topic = pick(
            path,
            topics,
            choice.imu.as_deref(),
            &[IMU_TYPE],
            "--imu-topic",
        )?;
        let image_types = [IMAGE_TYPE, COMPRESSED_IMAGE_TYPE];
        for c in 0..cameras {
            let named = choice.images.get(c).map(String::as_str);
            if named.is_none() && (cameras > 1 || !choice.images.is_empty()) {
                return Err(Error::invalid(
                    path,
                    format!(
                        "camera {c} has no image topic: give one --image-topic per camera, camera 0 \
                         first; {}",
                        listing(topics)
                    ),
                ));
            }
            let topic = pick(path, topics, named, &image_types, "--image-topic")?;
            bag.cameras.push((topic, Vec::new()));
        }
        let mut counts: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
        let mut imu: Vec<Stamped<ImuSample>> = Vec::new();
        let mut images: Vec<Vec<Stamped<BagImage>>> =
            bag.cameras.iter().map(|_| Vec::new()).collect();
        for (file, m) in raw {
            let index = {
                let n = counts.entry(m.topic.as_str()).or_insert(0);
                *n += 1;
                *n - 1
            };
            let at = |stamp_ns: i64| (stamp_ns, *file, index);
            let outcome = if m.topic == bag.imu_topic {
                Imu::decode(&m.data)
                    .and_then(|i| i.sample())
                    .map(|s| imu.push(Stamped::new(at(s.stamp_ns), s)))
            } else if let Some(c) = bag.cameras.iter().position(|(t, _)| *t == m.topic) {
                let decoded = if m.schema == IMAGE_TYPE {
                    Image::decode(&m.data).map(ImageMessage::Raw)
                } else {
                    CompressedImage::decode(&m.data).map(ImageMessage::Compressed)
                };
                decoded.and_then(|message| {
                    let header = match &message {
                        ImageMessage::Raw(i) => &i.header,
                        ImageMessage::Compressed(i) => &i.header,
                    };
                    let t = header.stamp.ns()?;
                    let image = BagImage {
                        stamp_ns: t,
                        topic: m.topic.clone(),
                        index,
                        message,
                    };
                    images[c].push(Stamped::new(at(t), image));
                    Ok(())
                })
            } else {
                Ok(())
            };
            if let Err(e) = outcome {
                bag.bad.push(BadMessage {
                    file: files[*file].clone(),
                    topic: m.topic.clone(),
                    index,
                    reason: e.to_string(),
                });
            }
        }
        bag.imu = in_stamp_order(imu, files, &bag.imu_topic, &mut bag.bad);
        for ((topic, out), stamped) in bag.cameras.iter_mut().zip(images) {
            let in_order = in_stamp_order(stamped, files, topic, &mut bag.bad);
            *out = in_order;
        }
        Ok(bag)
    }
}

impl<T> Stamped<T> {
    fn new((stamp_ns, file, index): (i64, usize, usize), item: T) -> Stamped<T> {
        Stamped {
            stamp_ns,
            file,
            index,
            item,
        }
    }
}

/// Reads the IMU and `cameras` cameras' images of the bag at `path`
/// ([`BagFiles::open`], then [`BagFiles::read`]).
pub fn read_bag(path: &Path, choice: &TopicChoice, cameras: usize) -> Result<Bag> {
    BagFiles::open(path)?.read(choice, cameras)
}

/// The topic to read: the one named, or the one of a type in `types`;
/// an error naming the bag's topics when there is none, or several, or
/// when it is not CDR.
fn pick(
    path: &Path,
    topics: &[TopicInfo],
    named: Option<&str>,
    types: &[&str],
    flag: &str,
) -> Result<String> {
    let of_type: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| types.contains(&t.schema.as_str()))
        .collect();
    let found = match named {
        Some(n) => match topics.iter().find(|t| t.name == n) {
            Some(t) => t,
            None => {
                return Err(Error::invalid(
                    path,
                    format!("no topic {n}; {}", listing(topics)),
                ))
            }
        },
        None => match of_type.as_slice() {
            [one] => one,
            [] => {
                return Err(Error::invalid(
                    path,
                    format!("no {} topic; {}", types.join(" or "), listing(topics)),
                ))
            }
            several => {
                let names: Vec<&str> = several.iter().map(|t| t.name.as_str()).collect();
                return Err(Error::invalid(
                    path,
                    format!(
                        "several {} topics ({}): name one with {flag}",
                        types.join(" or "),
                        names.join(", ")
                    ),
                ));
            }
        },
    };
    if !types.contains(&found.schema.as_str()) {
        return Err(Error::invalid(
            path,
            format!(
                "topic {} is {}, not {}",
                found.name,
                found.schema,
                types.join(" or ")
            ),
        ));
    }
    if found.encoding != "cdr" {
        return Err(Error::invalid(
            path,
            format!(
                "topic {} is encoded as {:?}, not cdr",
                found.name, found.encoding
            ),
        ));
    }
    Ok(found.name.clone())
}

/// The bag's topics with their types, for an error message.
fn listing(topics: &[TopicInfo]) -> String {
    if topics.is_empty() {
        return "the bag holds no message".to_owned();
    }
    let all: Vec<String> = topics
        .iter()
        .map(|t| format!("{} ({})", t.name, t.schema))
        .collect();
    format!("its topics: {}", all.join(", "))
}

/// A topic's messages in the order of their sensor stamps. A recorder
/// logs in arrival order, which transport jitter can make differ from the
/// sensor's, so they are sorted rather than refused; a repeated stamp is
/// skipped as the EuRoC reader skips a repeated row.
fn in_stamp_order<T>(
    mut items: Vec<Stamped<T>>,
    files: &[PathBuf],
    topic: &str,
    bad: &mut Vec<BadMessage>,
) -> Vec<T> {
    items.sort_by_key(|s| s.stamp_ns);
    let mut out = Vec::with_capacity(items.len());
    let mut last: Option<i64> = None;
    for s in items {
        if last == Some(s.stamp_ns) {
            bad.push(BadMessage {
                file: files.get(s.file).cloned().unwrap_or_default(),
                topic: topic.to_owned(),
                index: s.index,
                reason: format!("stamp {} ns repeats the previous one", s.stamp_ns),
            });
            continue;
        }
        last = Some(s.stamp_ns);
        out.push(s.item);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::cdr::CdrWriter;
    use super::*;
    use std::collections::BTreeMap;

    fn imu(stamp_ns: i64) -> Vec<u8> {
        let mut w = CdrWriter::default();
        w.i32((stamp_ns / 1_000_000_000) as i32);
        w.u32((stamp_ns % 1_000_000_000) as u32);
        w.string("imu");
        w.f64s(&[0.0, 0.0, 0.0, 1.0]);
        w.f64s(&[0.0; 9]);
        w.f64s(&[0.0, 0.0, 0.1]);
        w.f64s(&[0.0; 9]);
        w.f64s(&[0.5, 0.0, 9.8]);
        w.f64s(&[0.0; 9]);
        w.finish()
    }

    /// A bag file of `(topic, type, encoding, payloads)` channels.
    fn bag(path: &Path, channels: &[(&str, &str, &str, Vec<Vec<u8>>)]) {
        let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
        let mut w = mcap::Writer::new(file).expect("writer");
        for (topic, ty, enc, payloads) in channels {
            let schema = w.add_schema(ty, "ros2msg", b"").expect("schema");
            let ch = w
                .add_channel(schema, topic, enc, &BTreeMap::new())
                .expect("channel");
            for (i, p) in payloads.iter().enumerate() {
                let header = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: i as u32,
                    log_time: 1_000 + i as u64,
                    publish_time: 1_000 + i as u64,
                };
                w.write_to_known_channel(&header, p).expect("message");
            }
        }
        w.finish().expect("finish");
    }

    #[test]
    fn bad_messages_are_named_and_stamps_put_in_order() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("b.mcap");
        let mut payloads: Vec<Vec<u8>> = [30, 10, 20, 20].iter().map(|&t| imu(t)).collect();
        payloads.insert(2, imu(40)[..50].to_vec());
        bag(&path, &[("/imu", IMU_TYPE, "cdr", payloads)]);
        assert!(is_bag(&path));
        let b = read_bag(&path, &TopicChoice::default(), 0).expect("reads");
        let stamps: Vec<i64> = b.imu.iter().map(|s| s.stamp_ns).collect();
        assert_eq!(stamps, [10, 20, 30]);
        assert_eq!(b.imu[0].gyro_rad_s, [0.0, 0.0, 0.1]);
        assert_eq!(b.imu[0].accel_m_s2, [0.5, 0.0, 9.8]);
        assert_eq!(b.bad.len(), 2, "{:?}", b.bad);
        assert_eq!((b.bad[0].topic.as_str(), b.bad[0].index), ("/imu", 2));
        assert_eq!(b.bad[0].file, path);
        assert!(b.bad[1].reason.contains("repeats"), "{}", b.bad[1]);
        let report = b.bad_report().expect("a report");
        assert!(report.contains("/imu message 2"), "{report}");
    }

    #[test]
    fn topics_are_chosen_by_type_or_refused_with_the_choices() {
        let dir = tempfile::tempdir().expect("temp dir");
        let two = dir.path().join("two.mcap");
        bag(
            &two,
            &[
                ("/a", IMU_TYPE, "cdr", vec![imu(1), imu(2)]),
                ("/b", IMU_TYPE, "cdr", vec![imu(1)]),
            ],
        );
        let e = read_bag(&two, &TopicChoice::default(), 0)
            .expect_err("ambiguous")
            .to_string();
        assert!(e.contains("/a, /b") && e.contains("--imu-topic"), "{e}");
        let named = TopicChoice {
            imu: Some("/b".into()),
            images: Vec::new(),
        };
        assert_eq!(read_bag(&two, &named, 0).expect("named").imu.len(), 1);
        let e = read_bag(&two, &TopicChoice::default(), 1);
        assert!(e.is_err(), "no image topic for camera 0");

        let json = dir.path().join("json.mcap");
        bag(&json, &[("/a", IMU_TYPE, "json", vec![b"{}".to_vec()])]);
        let e = read_bag(&json, &TopicChoice::default(), 0)
            .expect_err("not cdr")
            .to_string();
        assert!(e.contains("not cdr"), "{e}");

        let not_mcap = dir.path().join("x.mcap");
        std::fs::write(&not_mcap, b"not a bag").expect("write");
        assert!(!is_bag(&not_mcap));
        assert!(read_bag(&not_mcap, &TopicChoice::default(), 0).is_err());
    }
}
