//! Replay of a pre-tracked `features.csv` through the [`Tracker`] trait.
//!
//! A dataset may ship tracks made elsewhere (another tracker, the
//! simulator); replaying them behind the same trait lets every consumer
//! treat them exactly like live tracking.

use crate::{ImageInput, Result, TrackError, Tracker};
use isfm_dataset::Dataset;
use isfm_proto::FeatureFrame;

/// Inputs whose stamp is within this of a recorded frame get that frame.
/// EuRoC stamps of one instant differ by up to 256 ns between files (a
/// rounding artefact), so exact equality would miss frames.
pub const STAMP_TOLERANCE_NS: i64 = 1_000;

/// Plays back recorded feature frames of one camera, matched by time stamp.
#[derive(Clone, Debug)]
pub struct CsvReplay {
    camera: u8,
    /// Sorted by stamp.
    frames: Vec<FeatureFrame>,
    /// Index of the first frame not yet passed; inputs come in time order,
    /// so the search resumes here.
    cursor: usize,
    missing: u64,
}

impl CsvReplay {
    /// Replays `frames` (any order) as camera `camera`.
    pub fn new(camera: u8, mut frames: Vec<FeatureFrame>) -> CsvReplay {
        frames.sort_by_key(|f| f.stamp_ns);
        for f in &mut frames {
            f.camera = camera;
        }
        CsvReplay {
            camera,
            frames,
            cursor: 0,
            missing: 0,
        }
    }

    /// Reads `mav0/cam{camera}/features.csv` of `dataset`, undistorting
    /// with its calibration. Also returns the number of rows the reader
    /// skipped (malformed, out of order, not undistortable).
    pub fn open(dataset: &Dataset, camera: u8) -> Result<(CsvReplay, usize)> {
        let loaded = dataset.read_features(camera)?;
        Ok((CsvReplay::new(camera, loaded.rows), loaded.rejected.len()))
    }

    /// The stamps of the recorded frames, in order: what a runner without
    /// images drives the replay with.
    pub fn stamps(&self) -> Vec<i64> {
        self.frames.iter().map(|f| f.stamp_ns).collect()
    }

    /// Inputs that matched no recorded frame (answered with an empty
    /// frame).
    pub fn missing(&self) -> u64 {
        self.missing
    }
}

impl Tracker for CsvReplay {
    fn track(&mut self, input: &ImageInput<'_>) -> Result<FeatureFrame> {
        if input.camera != self.camera {
            return Err(TrackError::WrongCamera {
                expected: self.camera,
                got: input.camera,
            });
        }
        let t = input.stamp_ns;
        while self.cursor < self.frames.len()
            && self.frames[self.cursor].stamp_ns < t.saturating_sub(STAMP_TOLERANCE_NS)
        {
            self.cursor += 1;
        }
        match self.frames.get(self.cursor) {
            Some(f) if (f.stamp_ns - t).abs() <= STAMP_TOLERANCE_NS => {
                let mut out = f.clone();
                // The caller's clock is the one the rest of the system uses.
                out.stamp_ns = t;
                self.cursor += 1;
                Ok(out)
            }
            _ => {
                self.missing += 1;
                Ok(FeatureFrame {
                    stamp_ns: t,
                    camera: self.camera,
                    features: Vec::new(),
                })
            }
        }
    }

    /// Rewinds to the start of the recording.
    fn reset(&mut self) {
        self.cursor = 0;
    }
}
