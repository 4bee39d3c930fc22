//! EuRoC `sensor.yaml` files and Kalibr camchains.
//!
//! EuRoC writes OpenCV FileStorage YAML (`%YAML:1.0` first line, `T_BS` as
//! `{cols, rows, data}`); Kalibr writes plain YAML with `T_cam_imu` as a
//! nested list. Both give a [`CameraSensor`]. A transform that is not rigid,
//! non-positive focal lengths, an unknown model or a wrong number of
//! coefficients is refused with the reason, never silently fixed (a rotation
//! a little off orthonormal, as printed with few digits, is re-projected).

use crate::rows::read_text;
use crate::{Error, Result};
use isfm_proto::{CameraIntrinsics, Distortion};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_norway::Value;
use std::fmt::Write as _;
use std::path::Path;

/// A camera as a `sensor.yaml` describes it.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSensor {
    /// Intrinsics and lens model.
    pub intrinsics: CameraIntrinsics,
    /// EuRoC's `T_BS`: camera coordinates to body (IMU) coordinates.
    pub body_from_camera: Isometry3<f64>,
    /// Frame rate, Hz.
    pub rate_hz: f64,
}

pub use isfm_proto::ImuNoise;

/// A YAML file as a value (OpenCV's and Kalibr's files included).
pub(crate) fn parse_yaml(path: &Path) -> Result<Value> {
    let text = read_text(path)?;
    // OpenCV's `%YAML:1.0` directive is not valid YAML 1.2; drop directives.
    let body: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('%'))
        .map(|l| format!("{l}\n"))
        .collect();
    serde_norway::from_str(&body).map_err(|e| Error::invalid(path, format!("not YAML: {e}")))
}

fn field<'a>(v: &'a Value, key: &str, path: &Path) -> Result<&'a Value> {
    v.get(key)
        .ok_or_else(|| Error::invalid(path, format!("no `{key}` field")))
}

fn number(v: &Value, key: &str, path: &Path) -> Result<f64> {
    let x = field(v, key, path)?;
    x.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| Error::invalid(path, format!("`{key}` is not a finite number")))
}

pub(crate) fn numbers_of(v: &Value, key: &str, path: &Path) -> Result<Vec<f64>> {
    let seq = field(v, key, path)?
        .as_sequence()
        .ok_or_else(|| Error::invalid(path, format!("`{key}` is not a list")))?;
    flatten(seq).ok_or_else(|| Error::invalid(path, format!("`{key}` holds a non-number")))
}

fn flatten(seq: &[Value]) -> Option<Vec<f64>> {
    let mut out = Vec::new();
    for x in seq {
        match x {
            Value::Sequence(inner) => out.extend(flatten(inner)?),
            x => out.push(x.as_f64().filter(|x| x.is_finite())?),
        }
    }
    Some(out)
}

/// Builds a rigid transform from 16 row-major values, refusing anything
/// that is not one.
pub fn rigid_from_rows(m: &[f64], path: &Path, what: &str) -> Result<Isometry3<f64>> {
    if m.len() != 16 {
        return Err(Error::invalid(
            path,
            format!("{what} has {} values, a 4x4 matrix has 16", m.len()),
        ));
    }
    let m4 = Matrix4::from_row_slice(m);
    let last = m4.row(3);
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(Error::invalid(
            path,
            format!("{what}: last row is not 0 0 0 1"),
        ));
    }
    let r: Matrix3<f64> = m4.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    if ortho > 1e-3 || r.determinant() < 0.0 {
        return Err(Error::invalid(
            path,
            format!(
                "{what}: the rotation part is not a rotation (|RᵀR − I| = {ortho:.2e}, det = {:.3})",
                r.determinant()
            ),
        ));
    }
    let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
    let t = Vector3::new(m4[(0, 3)], m4[(1, 3)], m4[(2, 3)]);
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

pub(crate) fn camera_from_yaml_value(
    v: &Value,
    path: &Path,
    model_key: &str,
    coeff_key: &str,
) -> Result<CameraIntrinsics> {
    let camera_model = field(v, "camera_model", path)?.as_str().unwrap_or("");
    if camera_model != "pinhole" {
        return Err(Error::invalid(
            path,
            format!("camera_model {camera_model:?} is not supported (only pinhole)"),
        ));
    }
    let k = numbers_of(v, "intrinsics", path)?;
    if k.len() != 4 {
        return Err(Error::invalid(
            path,
            format!("intrinsics has {} values, fu fv cu cv expected", k.len()),
        ));
    }
    if k[0] <= 0.0 || k[1] <= 0.0 {
        return Err(Error::invalid(path, "focal lengths must be positive"));
    }
    let res = numbers_of(v, "resolution", path)?;
    if res.len() != 2 || res[0] < 1.0 || res[1] < 1.0 {
        return Err(Error::invalid(path, "resolution must be [width, height]"));
    }
    let model = field(v, model_key, path)?.as_str().unwrap_or("");
    let d = numbers_of(v, coeff_key, path)?;
    let need = |n: usize| -> Result<()> {
        if d.len() < n {
            Err(Error::invalid(
                path,
                format!(
                    "{model} distortion needs {n} coefficients, {} given",
                    d.len()
                ),
            ))
        } else {
            Ok(())
        }
    };
    let distortion = match model {
        "radial-tangential" | "radtan" | "plumb_bob" => {
            need(4)?;
            Distortion::RadTan {
                k1: d[0],
                k2: d[1],
                p1: d[2],
                p2: d[3],
            }
        }
        "equidistant" | "fisheye" => {
            need(4)?;
            Distortion::Equidistant {
                k1: d[0],
                k2: d[1],
                k3: d[2],
                k4: d[3],
            }
        }
        "none" => Distortion::None,
        other => {
            return Err(Error::invalid(
                path,
                format!(
                    "distortion model {other:?} is not supported \
                     (radial-tangential, equidistant or none)"
                ),
            ))
        }
    };
    Ok(CameraIntrinsics {
        width: res[0] as u32,
        height: res[1] as u32,
        fx: k[0],
        fy: k[1],
        cx: k[2],
        cy: k[3],
        distortion,
    })
}

/// Reads a camera's EuRoC `sensor.yaml`.
pub fn read_camera_sensor(path: &Path) -> Result<CameraSensor> {
    let v = parse_yaml(path)?;
    let t = field(&v, "T_BS", path)?;
    let data = numbers_of(t, "data", path)?;
    let body_from_camera = rigid_from_rows(&data, path, "T_BS")?;
    let rate_hz = number(&v, "rate_hz", path)?;
    Ok(CameraSensor {
        intrinsics: camera_from_yaml_value(
            &v,
            path,
            "distortion_model",
            "distortion_coefficients",
        )?,
        body_from_camera,
        rate_hz,
    })
}

/// Reads an IMU's EuRoC `sensor.yaml`.
pub fn read_imu_sensor(path: &Path) -> Result<ImuNoise> {
    let v = parse_yaml(path)?;
    let n = ImuNoise {
        gyro_noise_density: number(&v, "gyroscope_noise_density", path)?,
        gyro_random_walk: number(&v, "gyroscope_random_walk", path)?,
        accel_noise_density: number(&v, "accelerometer_noise_density", path)?,
        accel_random_walk: number(&v, "accelerometer_random_walk", path)?,
        rate_hz: number(&v, "rate_hz", path)?,
    };
    if [
        n.gyro_noise_density,
        n.gyro_random_walk,
        n.accel_noise_density,
        n.accel_random_walk,
    ]
    .iter()
    .any(|x| *x <= 0.0)
        || n.rate_hz <= 0.0
    {
        return Err(Error::invalid(
            path,
            "noise densities and rate must be positive",
        ));
    }
    Ok(n)
}

fn matrix_rows(iso: &Isometry3<f64>) -> String {
    let m = iso.to_homogeneous();
    let mut s = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.16}", m[(r, c)])).collect();
        let _ = write!(
            s,
            "{}{}",
            if r == 0 { "  data: [" } else { "         " },
            row.join(", ")
        );
        s.push_str(if r == 3 { "]\n" } else { ",\n" });
    }
    s
}

/// Writes a camera `sensor.yaml` in EuRoC's layout.
pub fn camera_sensor_yaml(sensor: &CameraSensor, comment: &str) -> String {
    let k = &sensor.intrinsics;
    let (model, coeffs) = match k.distortion {
        Distortion::RadTan { k1, k2, p1, p2 } => ("radial-tangential", vec![k1, k2, p1, p2]),
        Distortion::Equidistant { k1, k2, k3, k4 } => ("equidistant", vec![k1, k2, k3, k4]),
        Distortion::None => ("none", vec![]),
    };
    let coeffs: Vec<String> = coeffs.iter().map(|c| format!("{c:e}")).collect();
    format!(
        "%YAML:1.0\n\
         # General sensor definitions.\n\
         sensor_type: camera\n\
         comment: {comment}\n\n\
         # Sensor extrinsics wrt. the body-frame (p_B = T_BS p_S).\n\
         T_BS:\n  cols: 4\n  rows: 4\n{}\n\
         # Camera specific definitions.\n\
         rate_hz: {}\n\
         resolution: [{}, {}]\n\
         camera_model: pinhole\n\
         intrinsics: [{}, {}, {}, {}] #fu, fv, cu, cv\n\
         distortion_model: {model}\n\
         distortion_coefficients: [{}]\n",
        matrix_rows(&sensor.body_from_camera),
        sensor.rate_hz,
        k.width,
        k.height,
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        coeffs.join(", ")
    )
}

/// Writes an IMU `sensor.yaml` in EuRoC's layout (`T_BS` identity: the
/// body frame is the IMU).
pub fn imu_sensor_yaml(noise: &ImuNoise, comment: &str) -> String {
    format!(
        "%YAML:1.0\n\
         sensor_type: imu\n\
         comment: {comment}\n\n\
         # Sensor extrinsics wrt. the body-frame.\n\
         T_BS:\n  cols: 4\n  rows: 4\n{}\
         rate_hz: {}\n\n\
         # inertial sensor noise model parameters (static)\n\
         gyroscope_noise_density: {:e}     # [ rad / s / sqrt(Hz) ]   ( gyro \"white noise\" )\n\
         gyroscope_random_walk: {:e}       # [ rad / s^2 / sqrt(Hz) ] ( gyro bias diffusion )\n\
         accelerometer_noise_density: {:e}  # [ m / s^2 / sqrt(Hz) ]   ( accel \"white noise\" )\n\
         accelerometer_random_walk: {:e}    # [ m / s^3 / sqrt(Hz) ]   ( accel bias diffusion )\n",
        matrix_rows(&Isometry3::identity()),
        noise.rate_hz,
        noise.gyro_noise_density,
        noise.gyro_random_walk,
        noise.accel_noise_density,
        noise.accel_random_walk,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_yaml_round_trips() {
        let sensor = CameraSensor {
            intrinsics: CameraIntrinsics::euroc_cam0(),
            body_from_camera: Isometry3::from_parts(
                Translation3::new(-0.02, -0.06, 0.01),
                UnitQuaternion::from_euler_angles(0.1, -0.2, 1.5),
            ),
            rate_hz: 20.0,
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sensor.yaml");
        std::fs::write(&p, camera_sensor_yaml(&sensor, "test")).unwrap();
        let back = read_camera_sensor(&p).unwrap();
        assert_eq!(back.intrinsics, sensor.intrinsics);
        assert!(
            (back.body_from_camera.translation.vector - sensor.body_from_camera.translation.vector)
                .norm()
                < 1e-12
        );
        assert!(
            back.body_from_camera
                .rotation
                .angle_to(&sensor.body_from_camera.rotation)
                < 1e-9,
            "{}",
            back.body_from_camera
                .rotation
                .angle_to(&sensor.body_from_camera.rotation)
        );
        assert_eq!(back.rate_hz, 20.0);
    }

    #[test]
    fn a_non_rigid_t_bs_is_refused() {
        let mut m = Isometry3::<f64>::identity().to_homogeneous();
        m[(0, 0)] = 1.5;
        let rows: Vec<f64> = (0..16).map(|i| m[(i / 4, i % 4)]).collect();
        let err = rigid_from_rows(&rows, Path::new("x.yaml"), "T_BS").unwrap_err();
        assert!(err.to_string().contains("not a rotation"), "{err}");
    }

    #[test]
    fn an_unknown_distortion_model_is_named_in_the_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sensor.yaml");
        let good = camera_sensor_yaml(
            &CameraSensor {
                intrinsics: CameraIntrinsics::euroc_cam0(),
                body_from_camera: Isometry3::identity(),
                rate_hz: 20.0,
            },
            "x",
        );
        std::fs::write(&p, good.replace("radial-tangential", "omni")).unwrap();
        let err = read_camera_sensor(&p).unwrap_err().to_string();
        assert!(err.contains("\"omni\" is not supported"), "{err}");
    }

    #[test]
    fn kalibr_camchain_is_inverted_to_body_from_camera() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camchain.yaml");
        std::fs::write(
            &p,
            "cam0:\n  T_cam_imu:\n  - [0.0, 1.0, 0.0, 0.1]\n  - [-1.0, 0.0, 0.0, 0.2]\n  - [0.0, 0.0, 1.0, 0.3]\n  - [0.0, 0.0, 0.0, 1.0]\n  camera_model: pinhole\n  distortion_coeffs: [0.1, 0.01, 0.001, 0.0001]\n  distortion_model: equidistant\n  intrinsics: [400.0, 400.0, 320.0, 240.0]\n  resolution: [640, 480]\n",
        )
        .unwrap();
        let cams = crate::calibration::read_cameras(&p, 30.0).unwrap();
        assert_eq!(cams.len(), 1);
        let c = &cams[0].sensor;
        assert!(matches!(
            c.intrinsics.distortion,
            Distortion::Equidistant { .. }
        ));
        let camera_from_body = c.body_from_camera.inverse();
        assert!((camera_from_body.translation.vector - Vector3::new(0.1, 0.2, 0.3)).norm() < 1e-12);
    }
}
