//! Runs a filter over recorded streams in time order, timing each update.
//!
//! In memory only: the offline command, the Monte Carlo sweeps and the
//! tests read or simulate the data, then call [`replay`].

use crate::filter::Filter;
use isfm_proto::{FeatureFrame, ImuSample};
use std::time::{Duration, Instant};

/// One step of a replay, passed to the observer after the filter used it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    /// The IMU sample at this index was processed (`accepted` = used).
    Imu {
        /// Index in the IMU slice.
        index: usize,
        /// Whether the filter used it.
        accepted: bool,
    },
    /// The feature frame at this index was processed.
    Frame {
        /// Index in the frame slice.
        index: usize,
        /// Whether the filter used it.
        accepted: bool,
    },
}

/// Where the time went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timing {
    /// Time in IMU steps (prediction and IMU update).
    pub imu: Duration,
    /// IMU steps timed.
    pub imu_steps: u64,
    /// Time in camera steps (prediction, update, point management).
    pub camera: Duration,
    /// Camera steps timed.
    pub camera_steps: u64,
}

impl Timing {
    /// Mean IMU step, µs.
    pub fn mean_imu_us(&self) -> f64 {
        self.imu.as_secs_f64() * 1e6 / self.imu_steps.max(1) as f64
    }

    /// Mean camera step, ms.
    pub fn mean_camera_ms(&self) -> f64 {
        self.camera.as_secs_f64() * 1e3 / self.camera_steps.max(1) as f64
    }
}

/// One input of a merged pair of streams, with its index in its stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Merged<'a> {
    /// The IMU sample at this index.
    Imu(usize, &'a ImuSample),
    /// The frame at this index.
    Frame(usize, &'a FeatureFrame),
}

/// `imu` and `frames` (each in time order) merged by time stamp, an IMU
/// sample before a frame of the same stamp: the filter refuses an IMU
/// sample that is not after its time, and a frame sets that time.
pub fn merged<'a>(
    imu: &'a [ImuSample],
    frames: &'a [FeatureFrame],
) -> impl Iterator<Item = Merged<'a>> {
    let (mut i, mut j) = (0, 0);
    std::iter::from_fn(move || {
        let take_imu = match (imu.get(i), frames.get(j)) {
            (Some(a), Some(b)) => a.stamp_ns <= b.stamp_ns,
            (Some(_), None) => true,
            (None, Some(_)) => false,
            (None, None) => return None,
        };
        if take_imu {
            i += 1;
            Some(Merged::Imu(i - 1, &imu[i - 1]))
        } else {
            j += 1;
            Some(Merged::Frame(j - 1, &frames[j - 1]))
        }
    })
}

/// Feeds `imu` and `frames` (each in time order) to `filter` merged by
/// time, calling `observe` after every step. A frame goes in at the IMU
/// time its image was taken as the filter estimates it then (its stamp
/// plus the filter's camera-IMU time offset, [`Filter::frame_time_ns`]),
/// after an IMU sample of the same time.
pub fn replay(
    filter: &mut Filter,
    imu: &[ImuSample],
    frames: &[FeatureFrame],
    mut observe: impl FnMut(&Filter, Step),
) -> Timing {
    let mut timing = Timing::default();
    let (mut i, mut j) = (0, 0);
    while i < imu.len() || j < frames.len() {
        let take_imu = filter.imu_goes_first(imu.get(i), frames.get(j));
        let t0 = Instant::now();
        if take_imu {
            let accepted = filter.process_imu(&imu[i]);
            timing.imu += t0.elapsed();
            timing.imu_steps += 1;
            observe(filter, Step::Imu { index: i, accepted });
            i += 1;
        } else {
            let accepted = filter.process_frame(&frames[j]);
            timing.camera += t0.elapsed();
            timing.camera_steps += 1;
            observe(filter, Step::Frame { index: j, accepted });
            j += 1;
        }
    }
    timing
}
