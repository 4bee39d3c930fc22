//! Datasets in the EuRoC ASL layout.
//!
//! ```text
//! DIR/mav0/imu0/data.csv                         #timestamp [ns],w_RS_S_x [rad s^-1],…,a_RS_S_z [m s^-2]
//! DIR/mav0/imu0/sensor.yaml                      noise densities
//! DIR/mav0/cam{n}/sensor.yaml                    intrinsics, distortion, T_BS, rate
//! DIR/mav0/cam{n}/data.csv + data/*.png          images, or
//! DIR/mav0/cam{n}/features.csv                   #timestamp [ns],feature_id,u [px],v [px]
//! DIR/mav0/state_groundtruth_estimate0/data.csv  17 columns: p, q (w x y z), v, b_w, b_a
//! DIR/mav0/mocap0/data.csv                       8 columns: p, q (TUM-VI; where there is no state_groundtruth)
//! DIR/mav0/points0/data.csv                      #point_id,p_W_x [m],p_W_y [m],p_W_z [m] (simulator)
//! DIR/mav0/cam{n}/tracks.csv                     #feature_id,point_id (simulator; -1 = outlier track)
//! ```
//!
//! `DIR` may be the folder holding `mav0` or `mav0` itself.

use crate::rows::{data_lines, floats, read_text, stamp};
use crate::yaml::{read_camera_sensor, read_imu_sensor, CameraSensor, ImuNoise};
use crate::{Error, Loaded, Rejected, Result};
use isfm_proto::{CameraIntrinsics, Feature, FeatureFrame, GroundTruth, ImuSample, Pose, Quat};
use nalgebra::{UnitQuaternion, Vector3};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// The header EuRoC puts on `imu0/data.csv`.
pub const IMU_HEADER: &str = "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]";
/// The header of a pre-tracked `cam{n}/features.csv`.
pub const FEATURES_HEADER: &str = "#timestamp [ns],feature_id,u [px],v [px]";
/// The header EuRoC puts on `state_groundtruth_estimate0/data.csv`.
pub const GROUNDTRUTH_HEADER: &str = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]";
/// The header of the simulator's `points0/data.csv`.
pub const POINTS_HEADER: &str = "#point_id,p_W_x [m],p_W_y [m],p_W_z [m]";
/// The header of the simulator's `cam{n}/tracks.csv`.
pub const TRACKS_HEADER: &str = "#feature_id,point_id";
/// Gravity in EuRoC's world frame (z up), for ground truth read from a file.
pub const EUROC_GRAVITY_M_S2: [f64; 3] = [0.0, 0.0, -9.81];

/// One image of a camera: its time and file.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageEntry {
    /// Exposure time, ns.
    pub stamp_ns: i64,
    /// The image file.
    pub path: PathBuf,
}

/// A point of the simulator's point field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldPoint {
    /// Its id (the feature ids of its tracks are derived from it).
    pub id: u64,
    /// Position in the world frame, m.
    pub world_m: [f64; 3],
}

/// Which point a simulated track follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrackPoint {
    /// The track (`feature_id` in `features.csv`).
    pub track_id: u64,
    /// The point it follows in `points0/data.csv`; `None` for a gross
    /// outlier track, which follows no point (written `-1`).
    pub point_id: Option<u64>,
}

/// An opened dataset: where its files are and the calibration it ships.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The `mav0` folder.
    pub mav0: PathBuf,
    /// The cameras with a `sensor.yaml`, by index.
    pub cameras: Vec<(u8, CameraSensor)>,
    /// The IMU noise from `imu0/sensor.yaml`, when present.
    pub imu_noise: Option<ImuNoise>,
}

impl Dataset {
    /// Opens `dir` (the folder holding `mav0`, or `mav0` itself) and reads
    /// its calibration files. A camera folder without `sensor.yaml` is not a
    /// camera; a `sensor.yaml` that cannot be used is an error.
    pub fn open(dir: &Path) -> Result<Dataset> {
        let mav0 = if dir.join("mav0").is_dir() {
            dir.join("mav0")
        } else if dir.join("imu0").is_dir() {
            dir.to_owned()
        } else if !dir.exists() {
            return Err(Error::Missing {
                path: dir.to_owned(),
                what: "dataset folder",
            });
        } else {
            return Err(Error::Missing {
                path: dir.join("mav0"),
                what: "EuRoC `mav0` folder with `imu0/`",
            });
        };
        let mut cameras = Vec::new();
        for n in 0..10u8 {
            let yaml = mav0.join(format!("cam{n}")).join("sensor.yaml");
            if yaml.is_file() {
                cameras.push((n, read_camera_sensor(&yaml)?));
            }
        }
        let imu_yaml = mav0.join("imu0").join("sensor.yaml");
        let imu_noise = if imu_yaml.is_file() {
            Some(read_imu_sensor(&imu_yaml)?)
        } else {
            None
        };
        Ok(Dataset {
            mav0,
            cameras,
            imu_noise,
        })
    }

    /// The calibration of camera `n`, if the dataset has it.
    pub fn camera(&self, n: u8) -> Option<&CameraSensor> {
        self.cameras.iter().find(|(i, _)| *i == n).map(|(_, c)| c)
    }

    /// `mav0/imu0/data.csv`.
    pub fn imu_csv(&self) -> PathBuf {
        self.mav0.join("imu0").join("data.csv")
    }

    /// `mav0/cam{n}`.
    pub fn camera_dir(&self, n: u8) -> PathBuf {
        self.mav0.join(format!("cam{n}"))
    }

    /// `mav0/cam{n}/features.csv`.
    pub fn features_csv(&self, n: u8) -> PathBuf {
        self.camera_dir(n).join("features.csv")
    }

    /// The ground truth: `mav0/state_groundtruth_estimate0/data.csv`
    /// (EuRoC), else `mav0/mocap0/data.csv` (TUM-VI's motion capture, the
    /// IMU's pose) when only that is there.
    pub fn groundtruth_csv(&self) -> PathBuf {
        let euroc = self
            .mav0
            .join("state_groundtruth_estimate0")
            .join("data.csv");
        let mocap = self.mav0.join("mocap0").join("data.csv");
        if !euroc.is_file() && mocap.is_file() {
            mocap
        } else {
            euroc
        }
    }

    /// `mav0/points0/data.csv`.
    pub fn points_csv(&self) -> PathBuf {
        self.mav0.join("points0").join("data.csv")
    }

    /// `mav0/cam{n}/tracks.csv` (simulator: track → point).
    pub fn tracks_csv(&self, n: u8) -> PathBuf {
        self.camera_dir(n).join("tracks.csv")
    }

    /// Whether camera `n` has a pre-tracked feature file.
    pub fn has_features(&self, n: u8) -> bool {
        self.features_csv(n).is_file()
    }

    /// Reads the IMU samples.
    pub fn read_imu(&self) -> Result<Loaded<ImuSample>> {
        read_imu(&self.imu_csv())
    }

    /// Reads camera `n`'s `features.csv`, undistorting with its intrinsics.
    pub fn read_features(&self, n: u8) -> Result<Loaded<FeatureFrame>> {
        let cam = self.camera(n).ok_or_else(|| Error::Missing {
            path: self.camera_dir(n).join("sensor.yaml"),
            what: "camera calibration",
        })?;
        read_features(&self.features_csv(n), n, &cam.intrinsics)
    }

    /// Lists camera `n`'s images from `cam{n}/data.csv`.
    pub fn read_images(&self, n: u8) -> Result<Loaded<ImageEntry>> {
        read_images(&self.camera_dir(n))
    }

    /// Reads the ground truth, if the dataset has it.
    pub fn read_groundtruth(&self) -> Result<Option<Loaded<GroundTruth>>> {
        let path = self.groundtruth_csv();
        if !path.is_file() {
            return Ok(None);
        }
        read_groundtruth(&path).map(Some)
    }
}

fn reject(rejected: &mut Vec<Rejected>, line: usize, cause: &'static str, detail: String) {
    rejected.push(Rejected {
        line,
        cause,
        detail,
    });
}

/// A row of a time stamp and `n` finite numbers, or `None` with the row
/// recorded as `malformed` or `non_finite`.
fn stamped_row(
    f: &[&str],
    n: usize,
    line: usize,
    rejected: &mut Vec<Rejected>,
) -> Option<(i64, Vec<f64>)> {
    match stamp(f[0]).and_then(|t| floats(&f[1..], n).map(|v| (t, v))) {
        Err(e) => {
            reject(rejected, line, "malformed", e);
            None
        }
        Ok((_, v)) if v.iter().any(|x| !x.is_finite()) => {
            reject(rejected, line, "non_finite", "non-finite value".into());
            None
        }
        Ok(row) => Some(row),
    }
}

/// Reads an EuRoC IMU csv. Rows that do not parse, hold a non-finite value
/// or whose time does not increase are skipped and reported.
pub fn read_imu(path: &Path) -> Result<Loaded<ImuSample>> {
    let text = read_text(path)?;
    let mut rows: Vec<ImuSample> = Vec::new();
    let mut rejected = Vec::new();
    for (line, f) in data_lines(&text, false) {
        let Some((t, v)) = stamped_row(&f, 6, line, &mut rejected) else {
            continue;
        };
        if let Some(last) = rows.last() {
            if t == last.stamp_ns {
                reject(
                    &mut rejected,
                    line,
                    "duplicate_time",
                    format!("time {t} repeats"),
                );
                continue;
            }
            if t < last.stamp_ns {
                reject(
                    &mut rejected,
                    line,
                    "time_backwards",
                    format!("time {t} before {}", last.stamp_ns),
                );
                continue;
            }
        }
        rows.push(ImuSample {
            stamp_ns: t,
            gyro_rad_s: [v[0], v[1], v[2]],
            accel_m_s2: [v[3], v[4], v[5]],
        });
    }
    Ok(Loaded { rows, rejected })
}

/// Reads a `features.csv` (rows grouped by time stamp, one frame per
/// stamp) and undistorts each pixel with `intrinsics`.
pub fn read_features(
    path: &Path,
    camera: u8,
    intrinsics: &CameraIntrinsics,
) -> Result<Loaded<FeatureFrame>> {
    let text = read_text(path)?;
    let mut rows: Vec<FeatureFrame> = Vec::new();
    let mut rejected = Vec::new();
    let mut ids: HashSet<u64> = HashSet::new();
    for (line, f) in data_lines(&text, false) {
        if f.len() < 4 {
            reject(
                &mut rejected,
                line,
                "malformed",
                format!("{} fields, 4 expected", f.len()),
            );
            continue;
        }
        let t = match stamp(f[0]) {
            Ok(t) => t,
            Err(e) => {
                reject(&mut rejected, line, "malformed", e);
                continue;
            }
        };
        let Ok(id) = f[1].trim().parse::<u64>() else {
            reject(
                &mut rejected,
                line,
                "malformed",
                format!("feature id {:?}", f[1]),
            );
            continue;
        };
        let uv = match floats(&f[2..], 2) {
            Ok(v) => [v[0], v[1]],
            Err(e) => {
                reject(&mut rejected, line, "malformed", e);
                continue;
            }
        };
        if !uv[0].is_finite() || !uv[1].is_finite() {
            reject(&mut rejected, line, "non_finite", "non-finite pixel".into());
            continue;
        }
        let new_frame = match rows.last() {
            Some(last) if t == last.stamp_ns => false,
            Some(last) if t < last.stamp_ns => {
                reject(
                    &mut rejected,
                    line,
                    "time_backwards",
                    format!("time {t} before {}", last.stamp_ns),
                );
                continue;
            }
            _ => true,
        };
        if new_frame {
            ids.clear();
            rows.push(FeatureFrame {
                stamp_ns: t,
                camera,
                features: Vec::new(),
            });
        }
        if !ids.insert(id) {
            reject(
                &mut rejected,
                line,
                "duplicate_track",
                format!("track {id} twice at {t}"),
            );
            continue;
        }
        let Some(normalized) = intrinsics.pixel_to_normalized(uv) else {
            reject(
                &mut rejected,
                line,
                "undistort_failed",
                format!("pixel {uv:?} cannot be undistorted"),
            );
            continue;
        };
        if let Some(frame) = rows.last_mut() {
            frame.features.push(Feature {
                track_id: id,
                pixel: uv,
                normalized,
            });
        }
    }
    Ok(Loaded { rows, rejected })
}

/// Lists the images of a camera folder (`data.csv`: `#timestamp [ns],filename`).
pub fn read_images(camera_dir: &Path) -> Result<Loaded<ImageEntry>> {
    let text = read_text(&camera_dir.join("data.csv"))?;
    let mut rows: Vec<ImageEntry> = Vec::new();
    let mut rejected = Vec::new();
    for (line, f) in data_lines(&text, false) {
        if f.len() < 2 {
            reject(&mut rejected, line, "malformed", "no file name".into());
            continue;
        }
        let t = match stamp(f[0]) {
            Ok(t) => t,
            Err(e) => {
                reject(&mut rejected, line, "malformed", e);
                continue;
            }
        };
        if let Some(last) = rows.last() {
            if t <= last.stamp_ns {
                reject(&mut rejected, line, "time_backwards", format!("time {t}"));
                continue;
            }
        }
        rows.push(ImageEntry {
            stamp_ns: t,
            path: camera_dir.join("data").join(f[1]),
        });
    }
    Ok(Loaded { rows, rejected })
}

/// Reads ground truth in the ASL layout: EuRoC's
/// `state_groundtruth_estimate0` (17 columns: pose, velocity, biases), or
/// a pose-only motion-capture file such as TUM-VI's `mocap0` (8 columns:
/// the IMU's pose), told apart by the first row. Neither has angular
/// velocity; it is derived from consecutive orientations (central
/// differences), as a mocap file's velocity is from its positions, and its
/// biases are left at zero (unknown; nothing compares them). Gravity is
/// the room's (z up).
pub fn read_groundtruth(path: &Path) -> Result<Loaded<GroundTruth>> {
    let text = read_text(path)?;
    let mut rows: Vec<GroundTruth> = Vec::new();
    let mut rejected = Vec::new();
    // 16 numbers after the stamp (EuRoC state) or 7 (pose only).
    let pose_only = data_lines(&text, false)
        .next()
        .is_some_and(|(_, f)| f.len() == 8);
    let width = if pose_only { 7 } else { 16 };
    for (line, f) in data_lines(&text, false) {
        let Some((t, v)) = stamped_row(&f, width, line, &mut rejected) else {
            continue;
        };
        if let Some(last) = rows.last() {
            if t <= last.stamp_ns {
                reject(&mut rejected, line, "time_backwards", format!("time {t}"));
                continue;
            }
        }
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[3], v[4], v[5], v[6]));
        let (velocity, gyro_bias, accel_bias) = if pose_only {
            ([0.0; 3], [0.0; 3], [0.0; 3])
        } else {
            (
                [v[7], v[8], v[9]],
                [v[10], v[11], v[12]],
                [v[13], v[14], v[15]],
            )
        };
        rows.push(GroundTruth {
            stamp_ns: t,
            world_from_body: Pose {
                translation: [v[0], v[1], v[2]],
                rotation: Quat::from_nalgebra(&q),
            },
            velocity_world_m_s: velocity,
            angular_velocity_body_rad_s: [0.0; 3],
            gyro_bias_rad_s: gyro_bias,
            accel_bias_m_s2: accel_bias,
            gravity_world_m_s2: EUROC_GRAVITY_M_S2,
        });
    }
    if pose_only {
        let n = rows.len();
        let p: Vec<Vector3<f64>> = rows
            .iter()
            .map(|r| Vector3::from(r.world_from_body.translation))
            .collect();
        for i in 0..n {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            if a == b {
                continue;
            }
            let dt = (rows[b].stamp_ns - rows[a].stamp_ns) as f64 * 1e-9;
            let v = (p[b] - p[a]) / dt;
            rows[i].velocity_world_m_s = [v.x, v.y, v.z];
        }
    }
    let n = rows.len();
    if n >= 2 {
        let rots: Vec<UnitQuaternion<f64>> = rows
            .iter()
            .map(|r| {
                r.world_from_body
                    .rotation
                    .to_nalgebra()
                    .unwrap_or_else(UnitQuaternion::identity)
            })
            .collect();
        for i in 0..n {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            let dt = (rows[b].stamp_ns - rows[a].stamp_ns) as f64 * 1e-9;
            let w: Vector3<f64> = (rots[a].inverse() * rots[b]).scaled_axis() / dt;
            rows[i].angular_velocity_body_rad_s = [w.x, w.y, w.z];
        }
    }
    Ok(Loaded { rows, rejected })
}

/// Reads the simulator's point file.
pub fn read_points(path: &Path) -> Result<Loaded<WorldPoint>> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    let mut rejected = Vec::new();
    for (line, f) in data_lines(&text, false) {
        let Ok(id) = f[0].trim().parse::<u64>() else {
            reject(
                &mut rejected,
                line,
                "malformed",
                format!("point id {:?}", f[0]),
            );
            continue;
        };
        match floats(&f[1..], 3) {
            Ok(v) if v.iter().all(|x| x.is_finite()) => rows.push(WorldPoint {
                id,
                world_m: [v[0], v[1], v[2]],
            }),
            Ok(_) => reject(&mut rejected, line, "non_finite", "non-finite point".into()),
            Err(e) => reject(&mut rejected, line, "malformed", e),
        }
    }
    Ok(Loaded { rows, rejected })
}

/// Reads a simulator `tracks.csv`; `-1` or an empty field is an outlier
/// track.
pub fn read_tracks(path: &Path) -> Result<Loaded<TrackPoint>> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    let mut rejected = Vec::new();
    let mut ids: HashSet<u64> = HashSet::new();
    for (line, f) in data_lines(&text, false) {
        let Ok(track_id) = f[0].trim().parse::<u64>() else {
            reject(
                &mut rejected,
                line,
                "malformed",
                format!("feature id {:?}", f[0]),
            );
            continue;
        };
        let point = f.get(1).map(|s| s.trim()).unwrap_or("");
        let point_id = match point {
            "" | "-1" => None,
            p => match p.parse::<u64>() {
                Ok(p) => Some(p),
                Err(_) => {
                    reject(&mut rejected, line, "malformed", format!("point id {p:?}"));
                    continue;
                }
            },
        };
        if !ids.insert(track_id) {
            reject(
                &mut rejected,
                line,
                "duplicate_track",
                format!("track {track_id} listed twice"),
            );
            continue;
        }
        rows.push(TrackPoint { track_id, point_id });
    }
    Ok(Loaded { rows, rejected })
}

/// Writes a simulator `tracks.csv` (`-1` for an outlier track).
pub fn write_tracks(path: &Path, tracks: &[TrackPoint]) -> Result<()> {
    let mut s = String::with_capacity(tracks.len() * 16 + 32);
    s.push_str(TRACKS_HEADER);
    s.push('\n');
    for t in tracks {
        match t.point_id {
            Some(p) => {
                let _ = writeln!(s, "{},{p}", t.track_id);
            }
            None => {
                let _ = writeln!(s, "{},-1", t.track_id);
            }
        }
    }
    write_file(path, s.as_bytes())
}

/// Writes `text` to `path`, creating the parent folders.
pub fn write_file(path: &Path, text: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let mut f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(text).map_err(|e| Error::io(path, e))
}

/// Formats a float with enough digits to read back the same `f64`.
fn g(x: f64) -> String {
    format!("{x:e}")
}

/// Writes an EuRoC IMU csv.
pub fn write_imu(path: &Path, samples: &[ImuSample]) -> Result<()> {
    let mut s = String::with_capacity(samples.len() * 120);
    s.push_str(IMU_HEADER);
    s.push('\n');
    for m in samples {
        let [wx, wy, wz] = m.gyro_rad_s;
        let [ax, ay, az] = m.accel_m_s2;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{}",
            m.stamp_ns,
            g(wx),
            g(wy),
            g(wz),
            g(ax),
            g(ay),
            g(az)
        );
    }
    write_file(path, s.as_bytes())
}

/// Writes a `features.csv` (raw pixels; readers undistort them again).
pub fn write_features(path: &Path, frames: &[FeatureFrame]) -> Result<()> {
    let mut s = String::new();
    s.push_str(FEATURES_HEADER);
    s.push('\n');
    for fr in frames {
        for f in &fr.features {
            let _ = writeln!(
                s,
                "{},{},{},{}",
                fr.stamp_ns,
                f.track_id,
                g(f.pixel[0]),
                g(f.pixel[1])
            );
        }
    }
    write_file(path, s.as_bytes())
}

/// Writes EuRoC ground truth (17 columns; angular velocity and gravity are
/// not part of the format).
pub fn write_groundtruth(path: &Path, rows: &[GroundTruth]) -> Result<()> {
    let mut s = String::new();
    s.push_str(GROUNDTRUTH_HEADER);
    s.push('\n');
    for r in rows {
        let p = r.world_from_body.translation;
        let q = r.world_from_body.rotation;
        let v = r.velocity_world_m_s;
        let bg = r.gyro_bias_rad_s;
        let ba = r.accel_bias_m_s2;
        let vals = [
            p[0], p[1], p[2], q.w, q.x, q.y, q.z, v[0], v[1], v[2], bg[0], bg[1], bg[2], ba[0],
            ba[1], ba[2],
        ];
        let _ = write!(s, "{}", r.stamp_ns);
        for x in vals {
            let _ = write!(s, ",{}", g(x));
        }
        s.push('\n');
    }
    write_file(path, s.as_bytes())
}

/// Writes the simulator's point file.
pub fn write_points(path: &Path, points: &[WorldPoint]) -> Result<()> {
    let mut s = String::new();
    s.push_str(POINTS_HEADER);
    s.push('\n');
    for p in points {
        let [x, y, z] = p.world_m;
        let _ = writeln!(s, "{},{},{},{}", p.id, g(x), g(y), g(z));
    }
    write_file(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_rows_out_of_order_are_rejected_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("imu.csv");
        std::fs::write(
            &p,
            format!(
                "{IMU_HEADER}\n10,0,0,0,0,0,9.81\n20,0,0,0,0,0,9.81\n20,0,0,0,0,0,9.81\n15,0,0,0,0,0,9.81\n\
                 30,nan,0,0,0,0,9.81\n40,x,0,0,0,0,9.81\n50,0,0,0\n60,0,0,0,0,0,9.81\n"
            ),
        )
        .unwrap();
        let l = read_imu(&p).unwrap();
        assert_eq!(
            l.rows.iter().map(|r| r.stamp_ns).collect::<Vec<_>>(),
            [10, 20, 60]
        );
        let causes = l.rejected_by_cause();
        assert_eq!(
            causes,
            [
                ("duplicate_time", 1),
                ("time_backwards", 1),
                ("non_finite", 1),
                ("malformed", 2)
            ]
        );
    }

    #[test]
    fn imu_and_features_round_trip_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let samples: Vec<ImuSample> = (0..50)
            .map(|i| ImuSample {
                stamp_ns: 1_000_000 + i * 5_000_000,
                gyro_rad_s: [0.1 * i as f64, -1.0 / 3.0, std::f64::consts::PI],
                accel_m_s2: [1e-9, 9.81, -0.123456789012345],
            })
            .collect();
        let p = dir.path().join("imu0/data.csv");
        write_imu(&p, &samples).unwrap();
        assert_eq!(read_imu(&p).unwrap().rows, samples);

        let k = CameraIntrinsics::euroc_cam0();
        let frames: Vec<FeatureFrame> = (0..3)
            .map(|i| FeatureFrame {
                stamp_ns: i * 50_000_000,
                camera: 0,
                features: (0..4)
                    .map(|j| {
                        let pixel = [100.0 + 10.5 * j as f64, 200.0 + i as f64 / 7.0];
                        Feature {
                            track_id: j,
                            pixel,
                            normalized: k.pixel_to_normalized(pixel).unwrap(),
                        }
                    })
                    .collect(),
            })
            .collect();
        let p = dir.path().join("features.csv");
        write_features(&p, &frames).unwrap();
        let back = read_features(&p, 0, &k).unwrap();
        assert!(back.rejected.is_empty());
        assert_eq!(back.rows, frames);
    }

    #[test]
    fn duplicate_track_in_a_frame_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("features.csv");
        std::fs::write(
            &p,
            format!(
                "{FEATURES_HEADER}\n5,1,100,100\n5,1,101,100\n5,2,nan,1\n4,3,10,10\n6,1,100,100\n"
            ),
        )
        .unwrap();
        let l = read_features(&p, 0, &CameraIntrinsics::euroc_cam0()).unwrap();
        assert_eq!(l.rows.len(), 2);
        assert_eq!(
            l.rejected_by_cause(),
            [
                ("duplicate_track", 1),
                ("non_finite", 1),
                ("time_backwards", 1)
            ]
        );
    }

    #[test]
    fn tracks_round_trip_and_outliers_are_none() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cam0/tracks.csv");
        let tracks = vec![
            TrackPoint {
                track_id: 0,
                point_id: Some(17),
            },
            TrackPoint {
                track_id: 1,
                point_id: None,
            },
            TrackPoint {
                track_id: 5,
                point_id: Some(0),
            },
        ];
        write_tracks(&p, &tracks).unwrap();
        let back = read_tracks(&p).unwrap();
        assert!(back.rejected.is_empty());
        assert_eq!(back.rows, tracks);
        std::fs::write(&p, format!("{TRACKS_HEADER}\n3,\n4,x\n3,2\n")).unwrap();
        let l = read_tracks(&p).unwrap();
        assert_eq!(
            l.rows,
            [TrackPoint {
                track_id: 3,
                point_id: None
            }]
        );
        assert_eq!(
            l.rejected_by_cause(),
            [("malformed", 1), ("duplicate_track", 1)]
        );
    }

    #[test]
    fn missing_dataset_is_a_clear_error() {
        let err = Dataset::open(Path::new("/nonexistent/isfm")).unwrap_err();
        assert!(err.to_string().contains("missing"), "{err}");
    }

    #[test]
    fn tum_vi_mocap_is_the_ground_truth_where_there_is_no_state_estimate() {
        let dir = tempfile::tempdir().unwrap();
        let mav0 = dir.path().join("mav0");
        std::fs::create_dir_all(mav0.join("imu0")).unwrap();
        std::fs::create_dir_all(mav0.join("mocap0")).unwrap();
        // TUM-VI's header and rows: the IMU moving +x at 2 m/s, turned 90°
        // about z, 100 Hz; one row with a word in it.
        let mut csv = String::from(
            "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n",
        );
        let h = std::f64::consts::FRAC_1_SQRT_2;
        for i in 0..5i64 {
            let t = 1_520_530_308_199_447_626 + i * 10_000_000;
            csv += &format!("{t},{},0.5,1.0,{h},0,0,{h}\n", 0.02 * i as f64);
        }
        csv += "1520530308249447626,x,0,0,1,0,0,0\n";
        std::fs::write(mav0.join("mocap0/data.csv"), csv).unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        assert_eq!(ds.groundtruth_csv(), mav0.join("mocap0/data.csv"));
        let gt = ds.read_groundtruth().unwrap().expect("mocap ground truth");
        assert_eq!(gt.rows.len(), 5);
        assert_eq!(gt.rejected.len(), 1, "{:?}", gt.rejected);
        let r = &gt.rows[2];
        assert!((r.world_from_body.translation[0] - 0.04).abs() < 1e-12);
        assert!(
            (r.velocity_world_m_s[0] - 2.0).abs() < 1e-6,
            "{:?}",
            r.velocity_world_m_s
        );
        let yaw = r
            .world_from_body
            .rotation
            .to_nalgebra()
            .unwrap()
            .euler_angles()
            .2;
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert_eq!(r.gyro_bias_rad_s, [0.0; 3]);

        // With EuRoC's own file beside it, that one is the ground truth.
        std::fs::create_dir_all(mav0.join("state_groundtruth_estimate0")).unwrap();
        write_groundtruth(&mav0.join("state_groundtruth_estimate0/data.csv"), &gt.rows).unwrap();
        assert_eq!(
            ds.groundtruth_csv(),
            mav0.join("state_groundtruth_estimate0/data.csv")
        );
        let euroc = ds.read_groundtruth().unwrap().expect("EuRoC ground truth");
        assert_eq!(euroc.rows.len(), 5);
        assert!(euroc.rejected.is_empty());
    }

    #[test]
    fn real_euroc_micro_opens_when_present() {
        let data = std::env::var("ISFM_DATA").unwrap_or_else(|_| "../../../shared/data".into());
        let dir = Path::new(&data).join("euroc-v101-micro");
        if !dir.is_dir() {
            eprintln!("skipping: {} not found (set ISFM_DATA)", dir.display());
            return;
        }
        let ds = Dataset::open(&dir).unwrap();
        assert_eq!(ds.cameras.len(), 2);
        let imu = ds.read_imu().unwrap();
        assert!(imu.rows.len() > 25_000, "{} IMU rows", imu.rows.len());
        assert!(imu.rejected.is_empty());
        let gt = ds.read_groundtruth().unwrap().expect("ground truth");
        assert!(gt.rejected.is_empty());
        // The MAV stands still: derived angular velocity is tiny.
        let w = gt.rows[10].angular_velocity_body_rad_s;
        assert!(w.iter().all(|x| x.abs() < 0.2), "{w:?}");
        let images = ds.read_images(0).unwrap();
        assert_eq!(images.rows.len(), 95);
    }
}
