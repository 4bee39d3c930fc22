//! Resuming after a restart: a killed ingest started again must go on
//! from where it stopped, not from the start of its file.
//!
//! Read from the start again, a restarted ingest sends the estimator
//! samples seconds old: the estimator takes the time going back for a
//! source that started over and begins a new filter from nothing, while
//! the tracker has gone on, so the new filter runs blind (the figures:
//! docs/experiments.md). With a resume file the ingest
//! writes, every [`PERIOD_NS`] of sensor time, the stamp of a sample it
//! published, replacing the file atomically so that a kill at any instant
//! leaves the previous one whole; started again on the same file, it
//! publishes only what comes after that stamp.
//!
//! The stamp written is the one published a period before the newest:
//! a put returns once the sample is queued, and a kill takes what Zenoh
//! still had queued with it. The restart sends again between one and two
//! periods of samples, which the estimator has and refuses as `late`
//! (counted on its health), rather than leaving a hole nobody counts.
//! At the end of the source the last stamp is written: a finished ingest
//! started again publishes nothing.

use isfm_bus::StateFile;
use std::path::{Path, PathBuf};

/// Sensor time between two writes of the resume file, ns.
pub const PERIOD_NS: i64 = 50_000_000;

/// The stamp in a resume file, `None` when there is no file yet.
pub fn read(path: &Path) -> Result<Option<i64>, String> {
    let bytes = match StateFile::new(path.to_owned()).read() {
        Ok(Some(b)) => b,
        Ok(None) => return Ok(None),
        Err(e) => return Err(format!("reading the resume file {}: {e}", path.display())),
    };
    let text = String::from_utf8_lossy(&bytes);
    text.trim().parse::<i64>().map(Some).map_err(|e| {
        format!(
            "the resume file {} holds no stamp ({e}): not an imu-ingest resume file?",
            path.display()
        )
    })
}

/// The resume file of a running ingest.
#[derive(Debug)]
pub struct Progress {
    file: StateFile,
    /// The stamp published at the last write, written at the next.
    pending_ns: Option<i64>,
}

impl Progress {
    /// Writes to `path`.
    pub fn new(path: PathBuf) -> Progress {
        Progress {
            file: StateFile::new(path),
            pending_ns: None,
        }
    }

    /// A sample stamped `stamp_ns` was published: once a period has
    /// passed since the last write, writes the stamp published then.
    pub fn published(&mut self, stamp_ns: i64) {
        match self.pending_ns {
            None => self.pending_ns = Some(stamp_ns),
            Some(p) if stamp_ns.saturating_sub(p) >= PERIOD_NS => {
                self.write(p);
                self.pending_ns = Some(stamp_ns);
            }
            Some(_) => {}
        }
    }

    /// Everything up to `stamp_ns` was published and handled.
    pub fn finished(&mut self, stamp_ns: i64) {
        self.write(stamp_ns);
        self.pending_ns = None;
    }

    /// Replaces the file; a failure is logged by [`StateFile`] and the
    /// ingest goes on: it can still publish, only not resume.
    fn write(&mut self, stamp_ns: i64) {
        let _ = self.file.replace(format!("{stamp_ns}\n").as_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_lags_the_newest_sample_by_one_to_two_periods() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ingest.resume");
        assert_eq!(read(&path), Ok(None));
        let mut p = Progress::new(path.clone());
        let ms = 1_000_000;
        let mut lags = Vec::new();
        for t in (1000..1300).step_by(5) {
            p.published(t * ms);
            if let Ok(Some(r)) = read(&path) {
                lags.push(t * ms - r);
            }
        }
        assert!(!lags.is_empty());
        assert!(
            lags.iter()
                .all(|&l| (PERIOD_NS..2 * PERIOD_NS).contains(&l)),
            "{lags:?}"
        );
        p.finished(1295 * ms);
        assert_eq!(read(&path), Ok(Some(1295 * ms)));
    }

    #[test]
    fn a_file_without_a_stamp_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("not-ours");
        std::fs::write(&path, "[estimator]\n").unwrap();
        assert!(read(&path).unwrap_err().contains("holds no stamp"));
    }
}
