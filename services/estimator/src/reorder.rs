//! Putting the IMU and feature streams back in time order for the filter
//! ([`Reorderer`]): two topics over a bus arrive interleaved arbitrarily,
//! and the filter needs its inputs in time order, each frame at the IMU
//! time its image was taken.

use isfm_proto::{FeatureFrame, ImuSample};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::time::Duration;

/// One input of the filter.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// An IMU sample.
    Imu(ImuSample),
    /// A feature frame.
    Frame(FeatureFrame),
}

impl Input {
    /// Sensor time, ns.
    pub fn stamp_ns(&self) -> i64 {
        match self {
            Input::Imu(s) => s.stamp_ns,
            Input::Frame(f) => f.stamp_ns,
        }
    }

    /// At equal stamps the IMU sample goes first, as in
    /// [`isfm_filter::runner::replay`]: the filter refuses an IMU sample that is
    /// not after its time, and a frame sets that time.
    pub(crate) fn rank(&self) -> u8 {
        match self {
            Input::Imu(_) => 0,
            Input::Frame(_) => 1,
        }
    }
}

/// Heap entry: ordered by (stamp, rank, arrival).
struct Held {
    key: (i64, u8, u64),
    input: Input,
}

impl PartialEq for Held {
    fn eq(&self, other: &Self) -> bool {
        self.key == other.key
    }
}
impl Eq for Held {}
impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Held {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.key.cmp(&other.key)
    }
}

/// The least margin [`CameraClock::margin_ns`] allows, ns.
const MIN_MARGIN_NS: f64 = 0.5e6;

/// When a camera's frames come.
#[derive(Clone, Copy, Debug)]
struct CameraClock {
    last_ns: i64,
    /// The frame interval, smoothed over the frames that came about on
    /// time (a gap of dropped frames is not a new rate).
    interval_ns: Option<f64>,
    /// Mean deviation of those intervals from it.
    jitter_ns: f64,
}

impl CameraClock {
    fn new(t: i64) -> CameraClock {
        CameraClock {
            last_ns: t,
            interval_ns: None,
            jitter_ns: 0.0,
        }
    }

    fn frame(&mut self, t: i64) {
        if t <= self.last_ns {
            return;
        }
        let d = (t - self.last_ns) as f64;
        self.last_ns = t;
        match self.interval_ns {
            None => self.interval_ns = Some(d),
            Some(i) if d < 0.5 * i => {
                // The camera got faster: start over from this interval.
                self.interval_ns = Some(d);
                self.jitter_ns = 0.0;
            }
            Some(i) if d <= 1.5 * i => {
                self.jitter_ns = 0.9 * self.jitter_ns + 0.1 * (d - i).abs();
                self.interval_ns = Some(0.9 * i + 0.1 * d);
            }
            Some(_) => {}
        }
    }

    /// How early before its expected stamp the next frame may come: four
    /// times the observed jitter, at least half a millisecond, at most a
    /// quarter of the interval. A frame earlier than that is refused as
    /// late and counted.
    fn margin_ns(&self, interval: f64) -> f64 {
        (4.0 * self.jitter_ns).clamp(MIN_MARGIN_NS, (0.25 * interval).max(MIN_MARGIN_NS))
    }
}

/// Why [`Reorderer::push`] refused an input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    /// Older than what was already released: the filter cannot use it.
    Late {
        /// How far behind the released time, ns.
        behind_ns: i64,
    },
}

/// Puts the IMU and feature streams back in time order within a bounded
/// window, releasing each input as soon as nothing older can still come.
///
/// The filter needs its inputs in time order, but two topics over a bus
/// arrive interleaved arbitrarily, and a tracker's frames come later than
/// the IMU samples of the same instant. Waiting a fixed window for every
/// input would delay every state by the window, so instead:
///
/// - a frame is released once an IMU sample at or after its stamp has
///   arrived (the IMU is the clock);
/// - an IMU sample is released unless a camera that is delivering may send
///   a frame at or before it (its last frame plus its interval, less a
///   margin for the jitter it has shown) — then it waits for that frame, so
///   that only the samples at or after a frame's instant wait, not the
///   ones before it;
/// - whatever waited `window` of sensor time behind the newest input is
///   released regardless, and a camera that has been silent for longer
///   than its interval plus the window no longer holds anything up (vision
///   lost: the IMU goes on alone).
///
/// Anything older than what was released is refused as late.
///
/// A frame's instant is its stamp plus the camera-IMU time offset
/// ([`Reorderer::set_frame_offset`]): the IMU time its image was taken.
/// The offset is applied when the frame is released, not when it comes
/// in, so that frames held while the filter's estimate of the offset moves
/// still go to the filter in the order it takes them.
pub struct Reorderer {
    window_ns: i64,
    imu: BinaryHeap<Reverse<Held>>,
    /// Keyed by their raw stamps (the offset moves all frames alike).
    frames: BinaryHeap<Reverse<Held>>,
    frame_offset_ns: i64,
    arrivals: u64,
    newest_ns: i64,
    imu_watermark_ns: i64,
    /// Each camera's clock, in raw stamps.
    cameras: BTreeMap<u8, CameraClock>,
    /// (instant, rank) of the last input released.
    released: Option<(i64, u8)>,
}

impl Reorderer {
    /// A reorderer that holds inputs at most `window` of sensor time.
    pub fn new(window: Duration) -> Reorderer {
        Reorderer {
            window_ns: i64::try_from(window.as_nanos()).unwrap_or(i64::MAX),
            imu: BinaryHeap::new(),
            frames: BinaryHeap::new(),
            frame_offset_ns: 0,
            arrivals: 0,
            newest_ns: i64::MIN,
            imu_watermark_ns: i64::MIN,
            cameras: BTreeMap::new(),
            released: None,
        }
    }

    /// Inputs waiting.
    pub fn len(&self) -> usize {
        self.imu.len() + self.frames.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.imu.is_empty() && self.frames.is_empty()
    }

    /// The instant of the last input released, if any.
    pub fn released_ns(&self) -> Option<i64> {
        self.released.map(|(t, _)| t)
    }

    /// The camera-IMU time offset frames are released by from now on, ns
    /// (an image stamped `t` was taken at IMU time `t` plus this).
    pub fn set_frame_offset(&mut self, offset_ns: i64) {
        self.frame_offset_ns = offset_ns;
    }

    /// The instant an input is put in order at.
    fn instant(&self, input: &Input) -> i64 {
        match input {
            Input::Imu(s) => s.stamp_ns,
            Input::Frame(f) => f.stamp_ns.saturating_add(self.frame_offset_ns),
        }
    }

    /// Takes an input in; refuses it (and hands it back) if it is older
    /// than what was released.
    pub fn push(&mut self, input: Input) -> Result<(), (Refused, Input)> {
        let rank = input.rank();
        let t = self.instant(&input);
        if let Some((rt, rr)) = self.released {
            // Equal stamps: an IMU sample after a frame (or a second IMU
            // sample) at the same instant is as late as an older one.
            if (t, rank) < (rt, rr) || (t == rt && rank == 0) {
                let behind_ns = rt.saturating_sub(t);
                return Err((Refused::Late { behind_ns }, input));
            }
        }
        self.newest_ns = self.newest_ns.max(t);
        self.arrivals += 1;
        let stamp = input.stamp_ns();
        let held = Reverse(Held {
            key: (stamp, rank, self.arrivals),
            input,
        });
        match &held.0.input {
            Input::Imu(_) => {
                self.imu_watermark_ns = self.imu_watermark_ns.max(t);
                self.imu.push(held);
            }
            Input::Frame(f) => {
                self.cameras
                    .entry(f.camera)
                    .or_insert_with(|| CameraClock::new(stamp))
                    .frame(stamp);
                self.frames.push(held);
            }
        }
        Ok(())
    }

    /// Whether a camera that is delivering may still send a frame at an
    /// instant before `t`: its next frame is expected one interval after
    /// the last, give or take its jitter. Samples before that go at once,
    /// so that only the IMU samples at or after a frame's instant wait for
    /// it.
    fn frame_due_before(&self, t: i64) -> bool {
        let offset = self.frame_offset_ns as f64;
        self.cameras.values().any(|c| {
            let Some(interval) = c.interval_ns else {
                return false;
            };
            let silent_too_long = (self.newest_ns as f64 - (c.last_ns as f64 + offset))
                > interval + self.window_ns as f64;
            let expected_early = c.last_ns as f64 + offset + interval - c.margin_ns(interval);
            !silent_too_long && expected_early < t as f64
        })
    }

    /// Which queue holds the next input in time order, and its instant:
    /// `true` for the IMU. At equal instants the IMU sample goes first.
    fn head(&self) -> Option<(bool, i64)> {
        let imu = self.imu.peek().map(|h| h.0.key.0);
        let frame = self
            .frames
            .peek()
            .map(|h| h.0.key.0.saturating_add(self.frame_offset_ns));
        match (imu, frame) {
            (Some(a), Some(b)) if a <= b => Some((true, a)),
            (Some(a), None) => Some((true, a)),
            (_, Some(b)) => Some((false, b)),
            (None, None) => None,
        }
    }

    /// Takes back an input released earlier that the caller could not
    /// use yet (what the hand-eye warm-up held), without the lateness
    /// check: it goes out again in time order with what waits.
    pub fn push_back(&mut self, input: Input) {
        let rank = input.rank();
        let stamp = input.stamp_ns();
        self.arrivals += 1;
        let held = Reverse(Held {
            key: (stamp, rank, self.arrivals),
            input,
        });
        match &held.0.input {
            Input::Imu(_) => self.imu.push(held),
            Input::Frame(_) => self.frames.push(held),
        }
    }

    /// The next input that may go to the filter, if any.
    pub fn pop_ready(&mut self) -> Option<Input> {
        let (is_imu, t) = self.head()?;
        let waited_enough = self.newest_ns.saturating_sub(t) >= self.window_ns;
        let ready = waited_enough
            || if is_imu {
                !self.frame_due_before(t)
            } else {
                self.imu_watermark_ns >= t
            };
        if ready {
            self.pop()
        } else {
            None
        }
    }

    /// The oldest input, ready or not (end of stream, shutdown).
    pub fn pop(&mut self) -> Option<Input> {
        let (is_imu, t) = self.head()?;
        let Reverse(held) = if is_imu {
            self.imu.pop()?
        } else {
            self.frames.pop()?
        };
        self.released = Some((t, held.key.1));
        Some(held.input)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(ms: i64) -> Input {
        Input::Imu(ImuSample {
            stamp_ns: ms * 1_000_000,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        })
    }

    fn frame(ms: i64) -> Input {
        Input::Frame(FeatureFrame {
            stamp_ns: ms * 1_000_000,
            camera: 0,
            features: vec![],
        })
    }

    fn drain(r: &mut Reorderer) -> Vec<(i64, bool)> {
        std::iter::from_fn(|| r.pop_ready())
            .map(|i| (i.stamp_ns() / 1_000_000, matches!(i, Input::Imu(_))))
            .collect()
    }

    #[test]
    fn imu_goes_straight_through_without_cameras() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        for t in [0, 5, 10] {
            r.push(imu(t)).unwrap();
            assert_eq!(drain(&mut r), vec![(t, true)]);
        }
    }

    #[test]
    fn a_frame_waits_for_the_imu_and_the_imu_for_a_due_frame() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        // Frames at 0 and 50 ms set the camera's interval.
        r.push(imu(0)).unwrap();
        r.push(frame(0)).unwrap();
        assert_eq!(drain(&mut r), vec![(0, true), (0, false)]);
        // The frame arrives before the IMU sample of its instant: it waits.
        r.push(frame(50)).unwrap();
        assert!(drain(&mut r).is_empty());
        r.push(imu(50)).unwrap();
        assert_eq!(drain(&mut r), vec![(50, true), (50, false)]);
        // IMU before the next frame's instant passes at once…
        r.push(imu(80)).unwrap();
        assert_eq!(drain(&mut r), vec![(80, true)]);
        r.push(imu(95)).unwrap();
        assert_eq!(drain(&mut r), vec![(95, true)]);
        // …at and after it, it waits for the frame.
        r.push(imu(100)).unwrap();
        r.push(imu(105)).unwrap();
        assert!(drain(&mut r).is_empty());
        r.push(frame(100)).unwrap();
        assert_eq!(drain(&mut r), vec![(100, true), (100, false), (105, true)]);
        // Older than what was used: late.
        assert!(matches!(r.push(frame(99)), Err((Refused::Late { .. }, _))));
        assert!(matches!(r.push(imu(100)), Err((Refused::Late { .. }, _))));
    }

    #[test]
    fn frames_go_at_the_offset_of_their_release() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        r.push(imu(0)).unwrap();
        r.push(frame(0)).unwrap();
        assert_eq!(drain(&mut r), vec![(0, true), (0, false)]);
        // A frame stamped 50 comes in while the offset is zero…
        r.push(frame(50)).unwrap();
        for t in [40, 45, 50, 55, 60] {
            r.push(imu(t)).unwrap();
        }
        // …and the filter's offset then moves to −8 ms: the frame's image
        // was taken at IMU time 42, so it goes after the sample at 40 and
        // before the one at 45, none of which is refused.
        r.set_frame_offset(-8_000_000);
        let out: Vec<(i64, bool)> = std::iter::from_fn(|| r.pop_ready())
            .map(|i| (i.stamp_ns() / 1_000_000, matches!(i, Input::Imu(_))))
            .collect();
        assert_eq!(
            out,
            vec![
                (40, true),
                (50, false),
                (45, true),
                (50, true),
                (55, true),
                (60, true)
            ]
        );
        assert!(r.push(imu(61)).is_ok());
    }

    #[test]
    fn a_jittery_camera_holds_the_imu_earlier_than_a_regular_one() {
        // Frames every 50 ms, one camera exact, the other ±3 ms.
        let stamps = |jitter: i64| -> Vec<i64> {
            (0..20)
                .map(|k| 50 * k + if k % 2 == 0 { 0 } else { jitter })
                .collect()
        };
        let held_at = |jitter: i64| -> bool {
            let mut r = Reorderer::new(Duration::from_millis(100));
            let frames = stamps(jitter);
            for &t in &frames {
                r.push(imu(t)).unwrap();
                r.push(frame(t)).unwrap();
                drain(&mut r);
            }
            // The next frame is expected near 1000 ms: a sample 4 ms
            // before it goes past a regular camera, not a jittery one.
            r.push(imu(996)).unwrap();
            drain(&mut r).is_empty()
        };
        assert!(!held_at(0));
        assert!(held_at(3));
    }

    #[test]
    fn a_silent_camera_holds_the_imu_only_for_the_window() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        for t in [0, 50] {
            r.push(imu(t)).unwrap();
            r.push(frame(t)).unwrap();
        }
        drain(&mut r);
        // The camera goes quiet: samples wait, then go once the window
        // has passed behind the newest one.
        let mut out = Vec::new();
        for t in (55..=400).step_by(5) {
            r.push(imu(t)).unwrap();
            out.extend(drain(&mut r));
        }
        assert!(out.iter().all(|(_, is_imu)| *is_imu));
        let first = out.first().copied().unwrap();
        assert_eq!(first.0, 55);
        // Once the camera counts as lost, nothing waits any more.
        assert_eq!(out.last().copied().unwrap().0, 400);
        // A frame that finally comes, too old, is refused.
        assert!(r.push(frame(100)).is_err());
        // A new frame is used and the camera holds the IMU again.
        r.push(frame(405)).unwrap();
        r.push(imu(405)).unwrap();
        assert_eq!(drain(&mut r), vec![(405, true), (405, false)]);
    }
}
