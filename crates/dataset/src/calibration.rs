//! Calibration files, whichever tool wrote them: a EuRoC camera
//! `sensor.yaml` (`T_BS`), a Kalibr `camchain-imucam.yaml` (`cam0:` …
//! `T_cam_imu`, `timeshift_cam_imu`), OpenVINS's `kalibr_imucam_chain.yaml`
//! (`T_imu_cam`), isfm's own `calibration.yaml` (a Kalibr camchain with
//! isfm's σ beside), and for the IMU a Kalibr `imu.yaml` (`update_rate`,
//! optionally under `imu0:`) or a EuRoC IMU `sensor.yaml` (`rate_hz`).
//!
//! isfm writes its calibration as a Kalibr camchain ([`camchain_yaml`]),
//! so the estimate goes straight into Kalibr, OpenVINS or VINS-Fusion,
//! and reads back ([`read_cameras`]).

use crate::yaml::{camera_from_yaml_value, rigid_from_rows, CameraSensor, ImuNoise};
use crate::{Error, Result};
use isfm_proto::Distortion;
use nalgebra::Isometry3;
use serde_norway::Value;
use std::fmt::Write as _;
use std::path::Path;

/// One camera of a calibration file.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibratedCamera {
    /// Its index (`camN`; 0 for a single `sensor.yaml`).
    pub camera: u8,
    /// Intrinsics and mounting.
    pub sensor: CameraSensor,
    /// The camera-IMU time offset, s (`t_imu = t_cam + offset`), where the
    /// file gives one.
    pub time_offset_s: Option<f64>,
}

/// What a file's format is, by its keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    EurocSensor,
    /// Kalibr (`T_cam_imu`) or OpenVINS (`T_imu_cam`) camchain.
    Camchain,
}

/// The `camN` keys of a camchain, by index.
fn camera_keys(v: &Value) -> Vec<u8> {
    let mut out: Vec<u8> = v
        .as_mapping()
        .map(|m| {
            m.keys()
                .filter_map(|k| k.as_str()?.strip_prefix("cam")?.parse::<u8>().ok())
                .collect()
        })
        .unwrap_or_default();
    out.sort_unstable();
    out
}

fn format_of(v: &Value, path: &Path) -> Result<Format> {
    if v.get("T_BS").is_some() {
        return Ok(Format::EurocSensor);
    }
    if !camera_keys(v).is_empty() {
        return Ok(Format::Camchain);
    }
    Err(Error::invalid(
        path,
        "neither a EuRoC sensor.yaml (T_BS) nor a Kalibr or OpenVINS camchain (cam0: with \
         T_cam_imu or T_imu_cam)",
    ))
}

/// Every camera of a calibration file, in index order; a camchain's
/// cameras take `rate_hz` (a camchain has no rate).
pub fn read_cameras(path: &Path, rate_hz: f64) -> Result<Vec<CalibratedCamera>> {
    let v = crate::yaml::parse_yaml(path)?;
    match format_of(&v, path)? {
        Format::EurocSensor => Ok(vec![CalibratedCamera {
            camera: 0,
            sensor: crate::yaml::read_camera_sensor(path)?,
            time_offset_s: None,
        }]),
        Format::Camchain => {
            let mut out = Vec::new();
            for i in camera_keys(&v) {
                let Some(cam) = v.get(format!("cam{i}")) else {
                    continue;
                };
                let what = |k: &str| format!("cam{i}.{k}");
                let numbers =
                    |key: &str| -> Result<Vec<f64>> { crate::yaml::numbers_of(cam, key, path) };
                let body_from_camera = if cam.get("T_cam_imu").is_some() {
                    rigid_from_rows(&numbers("T_cam_imu")?, path, &what("T_cam_imu"))?.inverse()
                } else if cam.get("T_imu_cam").is_some() {
                    rigid_from_rows(&numbers("T_imu_cam")?, path, &what("T_imu_cam"))?
                } else {
                    return Err(Error::invalid(
                        path,
                        format!("cam{i} has neither T_cam_imu (Kalibr) nor T_imu_cam (OpenVINS)"),
                    ));
                };
                let intrinsics =
                    camera_from_yaml_value(cam, path, "distortion_model", "distortion_coeffs")?;
                let time_offset_s = match cam.get("timeshift_cam_imu") {
                    None => None,
                    Some(t) => Some(t.as_f64().filter(|t| t.is_finite()).ok_or_else(|| {
                        Error::invalid(
                            path,
                            format!("{} is not a number", what("timeshift_cam_imu")),
                        )
                    })?),
                };
                out.push(CalibratedCamera {
                    camera: i,
                    sensor: CameraSensor {
                        intrinsics,
                        body_from_camera,
                        rate_hz,
                    },
                    time_offset_s,
                });
            }
            Ok(out)
        }
    }
}

/// Camera `camera` of a calibration file (a single `sensor.yaml` serves
/// any index).
pub fn read_camera(path: &Path, camera: u8, rate_hz: f64) -> Result<CalibratedCamera> {
    let all = read_cameras(path, rate_hz)?;
    if all.len() == 1 && all[0].camera == 0 {
        let mut only = all[0].clone();
        only.camera = camera;
        return Ok(only);
    }
    all.into_iter()
        .find(|c| c.camera == camera)
        .ok_or_else(|| Error::invalid(path, format!("no cam{camera} in the calibration")))
}

/// An IMU's noise from a Kalibr `imu.yaml` (its keys at the top or under
/// `imu0:`, the rate as `update_rate`) or a EuRoC IMU `sensor.yaml`
/// (`rate_hz`).
pub fn read_imu(path: &Path) -> Result<ImuNoise> {
    let v = crate::yaml::parse_yaml(path)?;
    let v = v.get("imu0").cloned().unwrap_or(v);
    let num = |key: &str| -> Result<f64> {
        v.get(key)
            .and_then(Value::as_f64)
            .filter(|x| x.is_finite() && *x > 0.0)
            .ok_or_else(|| {
                Error::invalid(path, format!("`{key}` missing or not a positive number"))
            })
    };
    let rate_hz = match (v.get("update_rate"), v.get("rate_hz")) {
        (Some(_), _) => num("update_rate")?,
        (None, Some(_)) => num("rate_hz")?,
        (None, None) => {
            return Err(Error::invalid(
                path,
                "no rate (`update_rate`, Kalibr; `rate_hz`, EuRoC)",
            ))
        }
    };
    Ok(ImuNoise {
        gyro_noise_density: num("gyroscope_noise_density")?,
        gyro_random_walk: num("gyroscope_random_walk")?,
        accel_noise_density: num("accelerometer_noise_density")?,
        accel_random_walk: num("accelerometer_random_walk")?,
        rate_hz,
    })
}

/// One camera to write into a camchain, with isfm's σ of its estimate.
#[derive(Clone, Debug)]
pub struct CamchainEntry {
    /// Camera index.
    pub camera: u8,
    /// Intrinsics and the estimated mounting.
    pub sensor: CameraSensor,
    /// The camera-IMU time offset, s.
    pub time_offset_s: f64,
    /// 1σ of the mounting's rotation (camera frame), rad, per axis.
    pub rotation_sigma_rad: [f64; 3],
    /// 1σ of the mounting's translation (body frame), m, per axis.
    pub translation_sigma_m: [f64; 3],
    /// 1σ of the time offset, s.
    pub time_offset_sigma_s: f64,
}

fn rows4(iso: &Isometry3<f64>, indent: &str) -> String {
    let m = iso.to_homogeneous();
    let mut s = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.12}", m[(r, c)])).collect();
        let _ = writeln!(s, "{indent}- [{}]", row.join(", "));
    }
    s
}

/// A Kalibr `camchain-imucam.yaml` of these cameras (what Kalibr,
/// OpenVINS and VINS-Fusion read), with isfm's σ under `isfm_*` keys and
/// `extra` (already YAML, for example gravity) at the end.
pub fn camchain_yaml(cameras: &[CamchainEntry], comment: &str, extra: &str) -> String {
    let mut s = format!(
        "# {comment}\n# Kalibr camchain-imucam format: T_cam_imu maps IMU to camera \
         coordinates; an image stamped t_cam was taken at IMU time t_cam + timeshift_cam_imu.\n"
    );
    for c in cameras {
        let k = &c.sensor.intrinsics;
        let (model, coeffs) = match k.distortion {
            Distortion::RadTan { k1, k2, p1, p2 } => ("radtan", vec![k1, k2, p1, p2]),
            Distortion::Equidistant { k1, k2, k3, k4 } => ("equidistant", vec![k1, k2, k3, k4]),
            Distortion::None => ("none", vec![]),
        };
        let coeffs: Vec<String> = coeffs.iter().map(|x| format!("{x:e}")).collect();
        let _ = writeln!(s, "cam{}:", c.camera);
        let _ = writeln!(s, "  camera_model: pinhole");
        let _ = writeln!(s, "  intrinsics: [{}, {}, {}, {}]", k.fx, k.fy, k.cx, k.cy);
        let _ = writeln!(s, "  distortion_model: {model}");
        let _ = writeln!(s, "  distortion_coeffs: [{}]", coeffs.join(", "));
        let _ = writeln!(s, "  resolution: [{}, {}]", k.width, k.height);
        let _ = writeln!(s, "  T_cam_imu:");
        s.push_str(&rows4(&c.sensor.body_from_camera.inverse(), "  "));
        let _ = writeln!(s, "  timeshift_cam_imu: {:.9}", c.time_offset_s);
        let (r, t) = (c.rotation_sigma_rad, c.translation_sigma_m);
        let _ = writeln!(
            s,
            "  isfm_rotation_sigma_deg: [{:.6}, {:.6}, {:.6}]",
            r[0].to_degrees(),
            r[1].to_degrees(),
            r[2].to_degrees()
        );
        let _ = writeln!(
            s,
            "  isfm_translation_sigma_m: [{:.6}, {:.6}, {:.6}]",
            t[0], t[1], t[2]
        );
        let _ = writeln!(s, "  isfm_timeshift_sigma_s: {:.9}", c.time_offset_sigma_s);
    }
    s.push_str(extra);
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::CameraIntrinsics;
    use nalgebra::{Translation3, UnitQuaternion};

    fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("written");
        p
    }

    fn mounting() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.05, -0.02, 0.01),
            UnitQuaternion::from_euler_angles(0.1, -1.4, 1.6),
        )
    }

    #[test]
    fn isfm_writes_a_camchain_it_reads_back() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let entry = CamchainEntry {
            camera: 1,
            sensor: CameraSensor {
                intrinsics: CameraIntrinsics::euroc_cam0(),
                body_from_camera: mounting(),
                rate_hz: 20.0,
            },
            time_offset_s: 0.0123,
            rotation_sigma_rad: [1e-3; 3],
            translation_sigma_m: [2e-3; 3],
            time_offset_sigma_s: 4e-4,
        };
        let text = camchain_yaml(
            std::slice::from_ref(&entry),
            "test",
            "isfm_gravity_world_m_s2: [0, 0, -9.81]\n",
        );
        let p = write(&dir, "calibration.yaml", &text);
        let back = read_camera(&p, 1, 20.0).expect("reads back");
        assert_eq!(back.sensor.intrinsics, entry.sensor.intrinsics);
        let d = back.sensor.body_from_camera.inverse() * mounting();
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
        assert_eq!(back.time_offset_s, Some(0.0123));
        assert!(read_camera(&p, 0, 20.0).is_err(), "no cam0");
    }

    #[test]
    fn openvins_and_kalibr_chains_and_imu_files_read() {
        let dir = tempfile::tempdir().expect("a temp dir");
        let m = mounting().to_homogeneous();
        let rows = |t: &nalgebra::Matrix4<f64>| -> String {
            (0..4)
                .map(|r| {
                    format!(
                        "    - [{}]\n",
                        (0..4)
                            .map(|c| t[(r, c)].to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
                .collect()
        };
        let cam = "    camera_model: pinhole\n    intrinsics: [458.654, 457.296, 367.215, 248.375]\n    \
                   distortion_model: radtan\n    distortion_coeffs: [-0.28, 0.07, 0.0002, 0.00002]\n    \
                   resolution: [752, 480]\n";
        let ov = write(
            &dir,
            "kalibr_imucam_chain.yaml",
            &format!("%YAML:1.0\ncam0:\n    T_imu_cam:\n{}{cam}", rows(&m)),
        );
        let kalibr = write(
            &dir,
            "camchain-imucam.yaml",
            &format!(
                "cam0:\n  T_cam_imu:\n{}{cam}  timeshift_cam_imu: -0.004\n",
                rows(&m.try_inverse().expect("rigid")).replace("    -", "  -")
            )
            .replace("\n    camera_model", "\n  camera_model")
            .replace("\n    intrinsics", "\n  intrinsics")
            .replace("\n    distortion", "\n  distortion")
            .replace("\n    resolution", "\n  resolution"),
        );
        for p in [&ov, &kalibr] {
            let c = read_camera(p, 0, 20.0).expect("reads");
            let d = c.sensor.body_from_camera.inverse() * mounting();
            assert!(
                d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9,
                "{p:?}"
            );
        }
        assert_eq!(
            read_camera(&kalibr, 0, 20.0).unwrap().time_offset_s,
            Some(-0.004)
        );
        let imu = write(
            &dir,
            "imu.yaml",
            "imu0:\n  accelerometer_noise_density: 0.002\n  accelerometer_random_walk: 0.003\n  \
             gyroscope_noise_density: 0.00017\n  gyroscope_random_walk: 0.00002\n  update_rate: 200.0\n",
        );
        let n = read_imu(&imu).expect("reads");
        assert_eq!((n.accel_noise_density, n.rate_hz), (0.002, 200.0));
        let e = read_camera(&imu, 0, 20.0).unwrap_err().to_string();
        assert!(e.contains("neither"), "{e}");
    }
}
