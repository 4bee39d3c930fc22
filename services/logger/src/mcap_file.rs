//! isfm recordings as MCAP files: how they are written so that a killed
//! logger leaves a readable file, and how they are read back, footer or
//! not.
//!
//! Layout: one schema per message kind (name = `MessageKind::schema_name`,
//! e.g. `isfm.ImuSample`; encoding `isfm-bincode`; data = the name and the
//! schema version as text), one channel per Zenoh key (topic = the key,
//! metadata `schema_version`), and each message's bytes exactly as they
//! were on the wire (envelope included), so replay republishes them
//! unchanged. `log_time` is the wall-clock time of reception (UNIX ns),
//! `publish_time` the envelope's sensor stamp, `sequence` its sequence
//! number (truncated to 32 bits). Beside the states and the ground truth,
//! the same poses in Foxglove's schemas, JSON-encoded
//! ([`crate::foxglove`]); [`read`] leaves those out.
//!
//! Crash safety: the mcap crate's `Writer::flush` ends the current chunk
//! and flushes the file, so everything before a flush is on disk as whole
//! records. With `disable_seeking` the writer builds each chunk in memory
//! and writes it in one piece, so a kill between flushes leaves at most one
//! partial record at the end, never a placeholder chunk header pointing
//! past the file's end. [`read`] stops at the first damaged record and
//! keeps everything before it.

use crate::LoggerError;
use isfm_proto::{Header, MessageKind, SCHEMA_VERSION};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The message and schema encoding written into the file.
pub const ENCODING: &str = "isfm-bincode";

/// The MCAP profile written into the header.
pub const PROFILE: &str = "isfm";

/// How often a recording is flushed by default: a kill -9 loses at most
/// this much.
pub const DEFAULT_FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Writes a recording.
pub struct RecordingWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<MessageKind, u16>,
    channels: HashMap<String, u16>,
    /// Foxglove's schemas and channels, by name and by topic.
    json_schemas: HashMap<&'static str, u16>,
    json_channels: HashMap<String, u16>,
    flush_every: Duration,
    last_flush: Instant,
    unflushed: u64,
    written: u64,
}

impl RecordingWriter {
    /// Creates (or truncates) `path`; chunks are flushed to disk at least
    /// every `flush_every` while messages come in.
    pub fn create(path: &Path, flush_every: Duration) -> Result<RecordingWriter, LoggerError> {
        let file = File::create(path).map_err(|e| LoggerError::io(path, e))?;
        let writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .compression(Some(mcap::Compression::Zstd))
            // Compress in the logger's own thread: the machine's cores
            // belong to the estimator.
            .compression_threads(0)
            // Build each chunk in memory and write it whole (see the module
            // comment).
            .disable_seeking(true)
            .create(BufWriter::new(file))
            .map_err(|e| LoggerError::mcap(path, e))?;
        Ok(RecordingWriter {
            writer,
            path: path.to_owned(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            json_schemas: HashMap::new(),
            json_channels: HashMap::new(),
            flush_every,
            last_flush: Instant::now(),
            unflushed: 0,
            written: 0,
        })
    }

    /// Messages written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    fn channel(&mut self, key: &str, kind: MessageKind) -> Result<u16, LoggerError> {
        if let Some(id) = self.channels.get(key) {
            return Ok(*id);
        }
        let schema = match self.schemas.get(&kind) {
            Some(id) => *id,
            None => {
                let text = format!("{} schema_version={SCHEMA_VERSION}", kind.schema_name());
                let id = self
                    .writer
                    .add_schema(kind.schema_name(), ENCODING, text.as_bytes())
                    .map_err(|e| LoggerError::mcap(&self.path, e))?;
                self.schemas.insert(kind, id);
                id
            }
        };
        let metadata = BTreeMap::from([("schema_version".to_owned(), SCHEMA_VERSION.to_string())]);
        let id = self
            .writer
            .add_channel(schema, key, ENCODING, &metadata)
            .map_err(|e| LoggerError::mcap(&self.path, e))?;
        self.channels.insert(key.to_owned(), id);
        Ok(id)
    }

    /// Writes one message received on `key` at `log_time_ns` (UNIX ns);
    /// flushes if the last flush is older than the flush period.
    pub fn write(
        &mut self,
        key: &str,
        kind: MessageKind,
        header: &Header,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), LoggerError> {
        let channel_id = self.channel(key, kind)?;
        let header = mcap::records::MessageHeader {
            channel_id,
            // MCAP's sequence is 32 bits; the envelope's full 64 stay in
            // the data.
            sequence: header.seq as u32,
            log_time: log_time_ns,
            publish_time: u64::try_from(header.stamp_ns).unwrap_or(0),
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| LoggerError::mcap(&self.path, e))?;
        self.write_foxglove(key, kind, data, log_time_ns)?;
        self.written += 1;
        self.unflushed += 1;
        if self.last_flush.elapsed() >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Beside a state estimate (the filter's stream) or a ground-truth
    /// sample, the same pose in Foxglove's schemas, beside the state's
    /// points a point cloud ([`crate::foxglove`]).
    /// A payload that does not decode has none (the logger checked it).
    fn write_foxglove(
        &mut self,
        key: &str,
        kind: MessageKind,
        data: &[u8],
        log_time_ns: u64,
    ) -> Result<(), LoggerError> {
        let Some(topic) = isfm_proto::topics::parse(key) else {
            return Ok(());
        };
        let vehicle = topic.vehicle.as_str();
        let derived = match kind {
            MessageKind::State if !topic.fast => {
                isfm_proto::decode::<isfm_proto::StateEstimate>(data)
                    .map(|e| crate::foxglove::from_state(vehicle, &e.payload))
                    .unwrap_or_default()
            }
            MessageKind::GroundTruth => isfm_proto::decode::<isfm_proto::GroundTruth>(data)
                .map(|e| crate::foxglove::from_groundtruth(vehicle, &e.payload))
                .unwrap_or_default(),
            MessageKind::Points => isfm_proto::decode::<isfm_proto::MapPoints>(data)
                .map(|e| crate::foxglove::from_points(vehicle, &e.payload))
                .unwrap_or_default(),
            _ => return Ok(()),
        };
        for d in derived {
            let channel_id = self.json_channel(&d.topic, d.schema)?;
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: 0,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            };
            self.writer
                .write_to_known_channel(&header, &d.data)
                .map_err(|e| LoggerError::mcap(&self.path, e))?;
        }
        Ok(())
    }

    fn json_channel(
        &mut self,
        topic: &str,
        (name, schema): (&'static str, &'static str),
    ) -> Result<u16, LoggerError> {
        if let Some(id) = self.json_channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match self.json_schemas.get(name) {
            Some(id) => *id,
            None => {
                let id = self
                    .writer
                    .add_schema(name, "jsonschema", schema.as_bytes())
                    .map_err(|e| LoggerError::mcap(&self.path, e))?;
                self.json_schemas.insert(name, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| LoggerError::mcap(&self.path, e))?;
        self.json_channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Ends the current chunk and flushes it to the file, if anything was
    /// written since the last flush.
    pub fn flush(&mut self) -> Result<(), LoggerError> {
        self.last_flush = Instant::now();
        if self.unflushed == 0 {
            return Ok(());
        }
        self.writer
            .flush()
            .map_err(|e| LoggerError::mcap(&self.path, e))?;
        self.unflushed = 0;
        Ok(())
    }

    /// Writes the summary and footer and closes the file.
    pub fn finish(mut self) -> Result<u64, LoggerError> {
        self.writer
            .finish()
            .map_err(|e| LoggerError::mcap(&self.path, e))?;
        Ok(self.written)
    }
}

/// One message of a recording.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedMessage {
    /// The Zenoh key it was received on.
    pub key: String,
    /// Its schema name (`isfm.ImuSample`, …).
    pub schema: String,
    /// Wall-clock time of reception, UNIX ns.
    pub log_time_ns: u64,
    /// The envelope's sensor stamp, ns.
    pub stamp_ns: u64,
    /// The wire bytes, envelope included.
    pub data: Vec<u8>,
}

/// A recording read back.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// The messages, in file order.
    pub messages: Vec<RecordedMessage>,
    /// Why reading stopped before the end, for a file the logger did not
    /// close (killed, or the disk filled up): everything before it is in
    /// `messages`.
    pub damage: Option<String>,
}

/// Reads a recording; a file cut short (no footer, a partial last record)
/// gives what it holds up to the cut, with [`Recording::damage`] saying
/// where it stopped.
pub fn read(path: &Path) -> Result<Recording, LoggerError> {
    let bytes = std::fs::read(path).map_err(|e| LoggerError::io(path, e))?;
    let found = isfm_recording::read_messages(&bytes).map_err(|reason| LoggerError::Mcap {
        path: path.to_owned(),
        reason,
    })?;
    let damage = found.damage.map(|d| {
        format!(
            "{}: reading stopped at {d}, after {} messages",
            path.display(),
            found.messages.len()
        )
    });
    // isfm's own messages only: the Foxglove copies beside them are for
    // other tools, and replay or export would only have to skip them.
    let messages = found
        .messages
        .into_iter()
        .filter(|m| m.schema.starts_with("isfm."))
        .map(|m| RecordedMessage {
            key: m.topic,
            schema: m.schema,
            log_time_ns: m.log_time,
            stamp_ns: m.publish_time,
            data: m.data,
        })
        .collect();
    Ok(Recording { messages, damage })
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::ImuSample;
    use isfm_recording::MAGIC;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn imu(i: i64) -> (Header, Vec<u8>) {
        let s = ImuSample {
            stamp_ns: i * 5_000_000,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        };
        let bytes = isfm_proto::encode(i as u64, &s).unwrap();
        (isfm_proto::decode_header(&bytes).unwrap().0, bytes)
    }

    #[test]
    fn round_trip_with_and_without_footer() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut w = RecordingWriter::create(&path, Duration::from_secs(3600)).unwrap();
        let mut first_flush_len = 0;
        for i in 0..100 {
            let (h, b) = imu(i);
            w.write("isfm/v/imu", MessageKind::Imu, &h, 1000 + i as u64, &b)
                .unwrap();
            if i == 49 {
                w.flush().unwrap();
                first_flush_len = std::fs::metadata(&path).unwrap().len() as usize;
            }
        }
        w.flush().unwrap();
        // Unflushed messages after the flush stand for what a kill loses.
        for i in 100..110 {
            let (h, b) = imu(i);
            w.write("isfm/v/imu", MessageKind::Imu, &h, 1000 + i as u64, &b)
                .unwrap();
        }
        // A copy of the file as it is now: no footer, as after kill -9.
        let cut = dir.path().join("cut.mcap");
        std::fs::copy(&path, &cut).unwrap();
        assert_eq!(w.finish().unwrap(), 110);

        let whole = read(&path).unwrap();
        assert_eq!(whole.messages.len(), 110);
        assert!(whole.damage.is_none(), "{:?}", whole.damage);
        assert_eq!(whole.messages[3].schema, "isfm.ImuSample");
        assert_eq!(whole.messages[3].data, imu(3).1);

        let partial = read(&cut).unwrap();
        assert_eq!(partial.messages.len(), 100);
        assert!(partial.damage.is_some());

        // Cut halfway through the second chunk: the first is still there.
        let bytes = std::fs::read(&cut).unwrap();
        std::fs::write(&cut, &bytes[..(first_flush_len + bytes.len()) / 2]).unwrap();
        let torn = read(&cut).unwrap();
        assert_eq!(torn.messages.len(), 50);
        assert!(torn.damage.is_some());
    }

    /// A closed recording of `n` IMU messages flushed into several chunks.
    fn recording(dir: &Path, n: i64) -> (PathBuf, Vec<u8>) {
        let path = dir.join("whole.mcap");
        let mut w = RecordingWriter::create(&path, Duration::from_secs(3600)).unwrap();
        for i in 0..n {
            let (h, b) = imu(i);
            w.write("isfm/v/imu", MessageKind::Imu, &h, 1000 + i as u64, &b)
                .unwrap();
            if i % 100 == 99 {
                w.flush().unwrap();
            }
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        (path, bytes)
    }

    /// Reads `bytes` as a file and checks what any reading of a damaged
    /// copy must give: no panic, and the messages a prefix of the
    /// original's, since every chunk is checked against its CRC.
    fn read_damaged(dir: &Path, bytes: &[u8], original: &[RecordedMessage]) -> Option<Recording> {
        let path = dir.join("damaged.mcap");
        std::fs::write(&path, bytes).unwrap();
        match read(&path) {
            Ok(r) => {
                assert!(r.messages.len() <= original.len());
                assert!(
                    r.messages[..] == original[..r.messages.len()],
                    "a message read from a damaged file differs from the original"
                );
                if r.damage.is_none() {
                    assert_eq!(r.messages.len(), original.len());
                }
                Some(r)
            }
            Err(e) => {
                // Only a file whose start is gone is not a recording at all.
                assert!(e.to_string().contains("not an MCAP file"), "{e}");
                None
            }
        }
    }

    #[test]
    fn the_reported_damage_is_read_up_to_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let (_, bytes) = recording(dir.path(), 1000);
        let whole = read(&dir.path().join("whole.mcap")).unwrap();
        assert_eq!(whole.messages.len(), 1000);
        assert!(whole.damage.is_none(), "{:?}", whole.damage);

        // 4 KiB of 0xFF in the middle (it made the mcap crate's reader
        // panic on a capacity overflow).
        let mut ff = bytes.clone();
        let mid = bytes.len() / 2;
        ff[mid..mid + 4096].fill(0xFF);
        let r = read_damaged(dir.path(), &ff, &whole.messages).unwrap();
        let d = r.damage.expect("damage named");
        assert!(d.contains("damaged.mcap") && d.contains("byte "), "{d}");
        assert!(
            r.messages.len() > 100 && r.messages.len() < 1000,
            "{}",
            r.messages.len()
        );

        // Random bytes after the magic (an allocation of exabytes before).
        let mut rng = ChaCha8Rng::seed_from_u64(26);
        let mut noise = MAGIC.to_vec();
        noise.extend((0..65536).map(|_| rng.random::<u8>()));
        let r = read_damaged(dir.path(), &noise, &whole.messages).unwrap();
        assert!(r.messages.is_empty() && r.damage.is_some());

        // Random bytes from the start: not a recording at all.
        let noise: Vec<u8> = (0..65536).map(|_| rng.random::<u8>()).collect();
        assert!(read_damaged(dir.path(), &noise, &whole.messages).is_none());
    }

    #[test]
    fn any_byte_damage_is_survived_and_loses_only_what_follows_it() {
        let dir = tempfile::tempdir().unwrap();
        let (path, bytes) = recording(dir.path(), 600);
        let original = read(&path).unwrap().messages;
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut damaged_runs = 0;
        for case in 0..1500 {
            let mut b = bytes.clone();
            let at = rng.random_range(0..b.len());
            match case % 5 {
                // A span of 0xFF or of noise, as a bad sector or a copy
                // gone wrong leaves.
                0 | 1 => {
                    let end = (at + rng.random_range(1..4096)).min(b.len());
                    for x in &mut b[at..end] {
                        *x = if case % 5 == 0 { 0xFF } else { rng.random() };
                    }
                }
                // One bit.
                2 => b[at] ^= 1 << rng.random_range(0..8),
                // Cut anywhere.
                3 => b.truncate(at),
                // A length-sized field made huge, where lengths live.
                _ => {
                    let end = (at + 8).min(b.len());
                    for x in &mut b[at..end] {
                        *x = rng.random_range(0x80..=0xFF);
                    }
                }
            }
            if let Some(r) = read_damaged(dir.path(), &b, &original) {
                damaged_runs += usize::from(r.damage.is_some());
            }
        }
        // Most damage lands in a chunk and is found; some lands in the
        // summary or the chunk times, where it changes no message.
        assert!(damaged_runs > 900, "{damaged_runs} of 1500 found damaged");
    }
}
