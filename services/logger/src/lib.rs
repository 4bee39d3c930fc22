//! # isfm-logger: recordings of the bus
//!
//! - [`run`]: records every `isfm/{vehicle}/**` message to an MCAP file
//!   (a channel per key, a schema per message type and version, see
//!   [`mcap_file`]), flushed about every second so that a kill -9 loses at
//!   most the last second and leaves a readable file. Malformed messages
//!   are not recorded: they are counted by cause on
//!   `isfm/{vehicle}/health/logger`.
//! - [`replay()`]: republishes a recording with its original timing (× a
//!   rate) or flat out, optionally only some message kinds and onto
//!   another vehicle.
//! - [`export_tum`]: the recorded state estimates (or ground truth) as a
//!   TUM trajectory.
#![deny(missing_docs)]

pub mod cli;
pub mod foxglove;
pub mod mcap_file;
pub mod replay;
pub mod ros2;

pub use cli::{export_cli, replay_cli, run_cli, ExportArgs, LoggerArgs, ReplayArgs};
pub use mcap_file::{read, RecordedMessage, Recording, RecordingWriter};
pub use replay::{replay, replay_recording, ReplayConfig, ReplayReport};

use isfm_bus::{Event, Events, HealthCounters, Sequence, SequenceGaps, Shutdown};
use isfm_proto::{DecodeError, Header, Message, MessageKind, VehicleId};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};
use zenoh::handlers::FifoChannel;

/// The service's name on its health topic.
pub const SERVICE: &str = "logger";

/// How many received messages wait for the file: several seconds of every
/// topic, so a slow disk shows as latency, not loss.
const QUEUE: usize = 16 * 1024;

/// What can go wrong recording, replaying or exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoggerError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library refused.
    #[error("{path}: {reason}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The library's message.
        reason: String,
    },
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] isfm_bus::BusError),
    /// A trajectory could not be written.
    #[error(transparent)]
    Dataset(#[from] isfm_dataset::Error),
    /// Nothing usable in the input.
    #[error("{0}")]
    Empty(String),
}

impl LoggerError {
    fn io(path: &Path, source: std::io::Error) -> LoggerError {
        LoggerError::Io {
            path: path.to_owned(),
            source,
        }
    }

    fn mcap(path: &Path, e: mcap::McapError) -> LoggerError {
        LoggerError::Mcap {
            path: path.to_owned(),
            reason: e.to_string(),
        }
    }
}

/// What the logger records.
#[derive(Clone, Debug)]
pub struct LoggerConfig {
    /// Whose topics: everything under `isfm/{vehicle}/`.
    pub vehicle: VehicleId,
    /// The MCAP file. When it exists and holds anything, and `overwrite`
    /// is off, the recording goes to the first free `NAME.N.mcap` beside
    /// it instead ([`output_path`]).
    pub output: PathBuf,
    /// Truncate an existing `output` rather than keep it.
    pub overwrite: bool,
    /// How often the file is flushed; a kill loses at most this much.
    pub flush_every: Duration,
}

/// Where a recording asked for at `output` goes: `output` itself when it
/// is new (or empty, or `overwrite` says so), else the first of
/// `NAME.1.mcap`, `NAME.2.mcap`, … that does not exist. A logger that a
/// supervisor restarts after a crash thus never truncates the recording
/// of the run before, which a reader can still read up to the crash.
pub fn output_path(output: &Path, overwrite: bool) -> PathBuf {
    let in_use = |p: &Path| std::fs::metadata(p).is_ok_and(|m| m.len() > 0);
    if overwrite || !in_use(output) {
        return output.to_owned();
    }
    let stem = output
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let ext = output
        .extension()
        .map_or_else(|| "mcap".into(), |s| s.to_string_lossy().into_owned());
    (1u32..)
        .map(|n| output.with_file_name(format!("{stem}.{n}.{ext}")))
        .find(|p| !p.exists())
        .unwrap_or_else(|| output.to_owned())
}

/// What a recording run did.
#[derive(Clone, Debug)]
pub struct LoggerReport {
    /// The file written (see [`output_path`]).
    pub file: PathBuf,
    /// Messages written.
    pub written: u64,
    /// The final health counters.
    pub health: isfm_proto::Health,
}

impl std::fmt::Display for LoggerReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} messages written to {}; {}",
            self.written,
            self.file.display(),
            self.health.summary()
        )
    }
}

/// Fully decodes `bytes` as the message type `kind` names, returning its
/// header: a recording holds only messages its readers can decode.
pub fn check_payload(kind: MessageKind, bytes: &[u8]) -> Result<Header, DecodeError> {
    fn full<T: Message>(bytes: &[u8]) -> Result<Header, DecodeError> {
        isfm_proto::decode::<T>(bytes).map(|e| e.header)
    }
    use isfm_proto as p;
    match kind {
        MessageKind::Imu => full::<p::ImuSample>(bytes),
        MessageKind::Image => full::<p::CameraImage>(bytes),
        MessageKind::Features => full::<p::FeatureFrame>(bytes),
        MessageKind::State => full::<p::StateEstimate>(bytes),
        MessageKind::Calibration => full::<p::CalibrationEstimate>(bytes),
        MessageKind::GroundTruth => full::<p::GroundTruth>(bytes),
        MessageKind::Health => full::<p::Health>(bytes),
        MessageKind::Metrics => full::<p::Metrics>(bytes),
        MessageKind::Points => full::<p::MapPoints>(bytes),
        // A kind added to proto after this match: the header at least.
        _ => isfm_proto::decode_header(bytes).map(|(h, _)| h),
    }
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Records until `shutdown`, then closes the file properly (summary and
/// footer) and publishes a last health message.
///
/// The health topic's `published` counts messages written to the file.
pub async fn run(
    session: &isfm_bus::Session,
    config: LoggerConfig,
    shutdown: Shutdown,
) -> Result<LoggerReport, LoggerError> {
    let counters = HealthCounters::new(SERVICE);
    let key = isfm_proto::topics::vehicle_all(&config.vehicle);
    let subscriber = session
        .declare_subscriber(key.clone())
        .with(FifoChannel::new(QUEUE))
        .await
        .map_err(|e| isfm_bus::BusError::Declare {
            key: key.clone(),
            reason: e.to_string(),
        })?;
    let output = output_path(&config.output, config.overwrite);
    if output != config.output {
        tracing::warn!(
            asked = %config.output.display(),
            file = %output.display(),
            "the output holds a recording already (a restart?): kept, recording beside it"
        );
    }
    let mut writer = RecordingWriter::create(&output, config.flush_every)?;
    tracing::info!(key, file = %output.display(), "recording");
    counters.set_status(format!("recording to {}", output.display()));

    let mut events = Events::new(shutdown)
        .raw(subscriber, |sample| sample)
        // Flush on a timer too, so a quiet bus does not leave the last
        // messages in memory.
        .every(config.flush_every);
    let mut gaps = SequenceGaps::new();
    let recording = async {
        while let Some(event) = events.next().await {
            match event {
                Event::Input(sample) => {
                    record(session, &mut writer, &counters, &mut gaps, &sample).await?
                }
                Event::Tick => writer.flush()?,
                Event::Stop => {
                    // What was received before the signal is recorded: a
                    // flat-out source can be thousands of messages ahead
                    // of the file. What arrives after it is not, so that
                    // a busy bus cannot keep the logger from stopping.
                    let backlog = events.backlog();
                    for sample in &backlog {
                        record(session, &mut writer, &counters, &mut gaps, sample).await?;
                    }
                    tracing::info!(
                        backlog = backlog.len(),
                        "recorded the backlog before stopping"
                    );
                }
            }
        }
        writer.finish()
    };
    // Health starts once the subscriber is declared, so a first health
    // message tells a watcher that recording has begun.
    let written = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        recording,
        |r: &Result<u64, LoggerError>| match r {
            Ok(n) => format!("stopped, {n} messages in {}", output.display()),
            Err(e) => format!("failed: {e}"),
        },
    )
    .await?;
    tracing::info!(written, file = %output.display(), "recording closed");
    Ok(LoggerReport {
        file: output,
        written,
        health: counters.snapshot(),
    })
}

/// How long the logger waits for a publication cache's answer.
const RECOVERY_TIMEOUT: Duration = Duration::from_secs(5);

/// Checks and writes one received sample. A gap in the filter's state
/// stream is first asked back from the estimator's publication cache
/// ([`isfm_bus::cache`]), so that what a partition or a router restart
/// kept from the base is recorded after all, in sequence order; only what
/// the cache no longer had is counted as `gap`.
async fn record(
    session: &zenoh::Session,
    writer: &mut RecordingWriter,
    counters: &HealthCounters,
    gaps: &mut SequenceGaps,
    sample: &zenoh::sample::Sample,
) -> Result<(), LoggerError> {
    counters.received();
    let key = sample.key_expr().as_str();
    let Some(topic) = isfm_proto::topics::parse(key) else {
        if counters.invalid("unknown_topic") {
            tracing::warn!(key, "not an isfm topic; not recorded (logged once)");
        }
        return Ok(());
    };
    let bytes = sample.payload().to_bytes();
    match check_payload(topic.kind, &bytes) {
        Ok(header) => {
            // What the recording misses, it says: a gap on any key is
            // counted, so a recording that looks whole but is not shows it.
            let cached = topic.kind == MessageKind::State && !topic.fast;
            match gaps.check(key, header.seq) {
                Sequence::Gap(n) if cached => {
                    let from = header.seq - n;
                    let got = recover(
                        session,
                        writer,
                        counters,
                        key,
                        topic.kind,
                        from,
                        header.seq - 1,
                    )
                    .await?;
                    isfm_bus::sequence::count_lost(key, n - got, counters);
                }
                Sequence::Gap(n) => isfm_bus::sequence::count_lost(key, n, counters),
                Sequence::InOrder | Sequence::Restarted => {}
            }
            writer.write(key, topic.kind, &header, unix_ns(), &bytes)?;
            counters.published();
            counters.stamp(header.stamp_ns);
        }
        Err(e) => {
            if counters.invalid(e.cause()) {
                tracing::warn!(key, cause = e.cause(), error = %e,
                    "malformed message not recorded (logged once per cause)");
            }
        }
    }
    Ok(())
}

/// Asks `key`'s publication cache for messages `from..=to` and writes the
/// ones that come back, checked as any received message is, in sequence
/// order; returns how many were written.
async fn recover(
    session: &zenoh::Session,
    writer: &mut RecordingWriter,
    counters: &HealthCounters,
    key: &str,
    kind: MessageKind,
    from: u64,
    to: u64,
) -> Result<u64, LoggerError> {
    let replies = match isfm_bus::cache::recover(session, key, from, to, RECOVERY_TIMEOUT).await {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(key, error = %e, "cannot ask the publication cache");
            return Ok(0);
        }
    };
    let mut good: Vec<_> = replies
        .iter()
        .filter_map(|bytes| match check_payload(kind, bytes) {
            Ok(h) if (from..=to).contains(&h.seq) => Some((h, bytes)),
            Ok(_) => None,
            Err(e) => {
                if counters.invalid(e.cause()) {
                    tracing::warn!(key, cause = e.cause(), error = %e,
                        "malformed recovered message not recorded (logged once per cause)");
                }
                None
            }
        })
        .collect();
    good.sort_by_key(|(h, _)| h.seq);
    good.dedup_by_key(|(h, _)| h.seq);
    for (h, bytes) in &good {
        writer.write(key, kind, h, unix_ns(), bytes)?;
        counters.published();
    }
    tracing::info!(
        key,
        missed = to - from + 1,
        recovered = good.len(),
        "asked the publication cache for a gap"
    );
    Ok(good.len() as u64)
}

/// Which recorded poses [`export_tum`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportStream {
    /// The filter's state estimates (its own stream, not the low-latency
    /// predictions that repeat its stamps).
    State,
    /// The ground truth a simulator or a dataset source published.
    GroundTruth,
}

impl ExportStream {
    fn kind(self) -> MessageKind {
        match self {
            Self::State => MessageKind::State,
            Self::GroundTruth => MessageKind::GroundTruth,
        }
    }

    fn decode(self, data: &[u8]) -> Option<isfm_dataset::tum::StampedPose> {
        let (stamp_ns, pose) = match self {
            Self::State => {
                let e = isfm_proto::decode::<isfm_proto::StateEstimate>(data).ok()?;
                (e.payload.stamp_ns, e.payload.world_from_body)
            }
            Self::GroundTruth => {
                let e = isfm_proto::decode::<isfm_proto::GroundTruth>(data).ok()?;
                (e.payload.stamp_ns, e.payload.world_from_body)
            }
        };
        Some(isfm_dataset::tum::StampedPose {
            stamp_ns,
            world_from_body: pose.to_nalgebra()?,
        })
    }
}

/// Writes the state estimates (or the ground truth) of a recording as a
/// TUM trajectory; returns how many poses were written. A recording cut
/// short is used up to the cut (with a warning).
pub fn export_tum(input: &Path, output: &Path, stream: ExportStream) -> Result<usize, LoggerError> {
    let recording = read(input)?;
    if let Some(d) = &recording.damage {
        tracing::warn!(damage = %d, "recording cut short; exporting what it holds");
    }
    let schema = stream.kind().schema_name();
    let mut poses = Vec::new();
    let mut bad = 0usize;
    let filtered = |key: &str| isfm_proto::topics::parse(key).is_none_or(|t| !t.fast);
    for m in recording
        .messages
        .iter()
        .filter(|m| m.schema == schema && filtered(&m.key))
    {
        match stream.decode(&m.data) {
            Some(p) => poses.push(p),
            None => bad += 1,
        }
    }
    if bad > 0 {
        tracing::warn!(bad, "messages that did not decode were skipped");
    }
    if poses.is_empty() {
        let what = match stream {
            ExportStream::State => "state",
            ExportStream::GroundTruth => "ground-truth",
        };
        return Err(LoggerError::Empty(format!(
            "{}: no {what} messages ({} messages in all){}",
            input.display(),
            recording.messages.len(),
            recording
                .damage
                .as_ref()
                .map_or(String::new(), |d| format!("; {d}"))
        )));
    }
    isfm_dataset::tum::write(output, &poses)?;
    Ok(poses.len())
}

#[cfg(test)]
mod tests {
    use super::output_path;

    #[test]
    fn an_existing_recording_is_never_the_output_unless_asked() {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("rec.mcap");
        assert_eq!(output_path(&rec, false), rec);
        std::fs::write(&rec, b"").unwrap();
        assert_eq!(
            output_path(&rec, false),
            rec,
            "an empty file is not a recording"
        );
        std::fs::write(&rec, b"MCAP").unwrap();
        assert_eq!(output_path(&rec, false), dir.path().join("rec.1.mcap"));
        std::fs::write(dir.path().join("rec.1.mcap"), b"MCAP").unwrap();
        assert_eq!(output_path(&rec, false), dir.path().join("rec.2.mcap"));
        assert_eq!(output_path(&rec, true), rec);
    }
}
