//! The files of a run: `trajectory.tum`, `calibration.yaml`, `states.csv`,
//! `summary.json`, and with ground truth `groundtruth.tum` and
//! `consistency.csv`.

use super::run::{ConsistencySample, RunResult};
use anyhow::Context;
use isfm_dataset::calibration::{camchain_yaml, CamchainEntry};
use isfm_dataset::yaml::CameraSensor;
use isfm_proto::{CalibrationEstimate, StateEstimate, StatusFlags};
use std::fmt::Write as _;
use std::path::Path;

/// Writes every output of a run into `dir`.
pub fn write_all(dir: &Path, result: &RunResult) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    isfm_dataset::tum::write(&dir.join("trajectory.tum"), &result.trajectory)?;
    if !result.groundtruth.is_empty() {
        isfm_dataset::tum::write(&dir.join("groundtruth.tum"), &result.groundtruth)?;
    }
    write_calibration(&dir.join("calibration.yaml"), &result.last, &result.cameras)?;
    write_states(&dir.join("states.csv"), &result.states)?;
    if !result.consistency.is_empty() {
        let path = dir.join("consistency.csv");
        std::fs::write(&path, consistency_csv(&result.consistency))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let json = serde_json::to_string_pretty(&result.summary)?;
    std::fs::write(dir.join("summary.json"), json + "\n")
        .with_context(|| format!("writing {}", dir.join("summary.json").display()))?;
    Ok(())
}

/// The estimated calibration as a Kalibr `camchain-imucam.yaml` (what
/// Kalibr, OpenVINS and `isfm run --calib-prior file:` read): per camera
/// its intrinsics, `T_cam_imu` and `timeshift_cam_imu`, with isfm's 1σ of
/// each beside, then gravity in the filter's world.
pub fn calibration_yaml(est: &StateEstimate, cameras: &[(u8, CameraSensor)]) -> String {
    let cal = CalibrationEstimate::from_state(est, &[]);
    let entries: Vec<CamchainEntry> = cal
        .cameras
        .iter()
        .filter_map(|e| {
            let iso = e.body_from_camera.to_nalgebra()?;
            let (_, reference) = cameras.iter().find(|(c, _)| *c == e.camera)?;
            Some(CamchainEntry {
                camera: e.camera,
                sensor: CameraSensor {
                    body_from_camera: iso,
                    ..reference.clone()
                },
                time_offset_s: cal.time_offset_s,
                rotation_sigma_rad: e.rotation_sigma_rad,
                translation_sigma_m: e.translation_sigma_m,
                time_offset_sigma_s: cal.time_offset_sigma_s,
            })
        })
        .collect();
    let (g, gs) = (cal.gravity_world_m_s2, cal.gravity_sigma_m_s2);
    // Top-level keys, at column 0: a continued string literal would keep
    // its source indentation and make the file invalid YAML.
    let extra = format!(
        "# gravity in the filter's world (the IMU frame at the first sample)\n\
         isfm_gravity_world_m_s2: [{:.9}, {:.9}, {:.9}]\n\
         isfm_gravity_sigma_m_s2: [{:.6}, {:.6}, {:.6}]\n",
        g[0], g[1], g[2], gs[0], gs[1], gs[2]
    );
    camchain_yaml(&entries, "isfm estimated calibration", &extra)
}

fn write_calibration(
    path: &Path,
    est: &StateEstimate,
    cameras: &[(u8, CameraSensor)],
) -> anyhow::Result<()> {
    std::fs::write(path, calibration_yaml(est, cameras))
        .with_context(|| format!("writing {}", path.display()))
}

/// The pose error against ground truth and its σ over time, with the NEES
/// of each sample: what a consistency plot needs (the error should stay
/// within a few σ, and the NEES average 3).
pub fn consistency_csv(samples: &[ConsistencySample]) -> String {
    let mut s = String::from(
        "#t [s],ex [m],ey [m],ez [m],s_px [m],s_py [m],s_pz [m],erx [rad],ery [rad],erz [rad],s_rx [rad],s_ry [rad],s_rz [rad],nees_pos,nees_rot\n",
    );
    for c in samples {
        let _ = write!(s, "{}", isfm_dataset::tum::format_seconds(c.stamp_ns));
        for v in c
            .position_error_m
            .iter()
            .chain(&c.position_sigma_m)
            .chain(&c.rotation_error_rad)
            .chain(&c.rotation_sigma_rad)
            .chain([&c.nees_pos, &c.nees_rot])
        {
            let _ = write!(s, ",{v:e}");
        }
        s.push('\n');
    }
    s
}

/// Every non-point state and its σ over time.
fn write_states(path: &Path, states: &[StateEstimate]) -> anyhow::Result<()> {
    let mut s = String::new();
    let ncam = states.first().map_or(0, |e| e.cameras.len());
    s.push_str("#t [s],px,py,pz,qw,qx,qy,qz,vx,vy,vz,wx,wy,wz,gx,gy,gz,bgx,bgy,bgz,bax,bay,baz");
    for k in 0..ncam {
        let _ = write!(
            s,
            ",c{k}_px,c{k}_py,c{k}_pz,c{k}_qw,c{k}_qx,c{k}_qy,c{k}_qz"
        );
    }
    s.push_str(",s_rx,s_ry,s_rz,s_px,s_py,s_pz,s_vx,s_vy,s_vz,s_wx,s_wy,s_wz,s_gx,s_gy,s_gz,s_bgx,s_bgy,s_bgz,s_bax,s_bay,s_baz");
    for k in 0..ncam {
        let _ = write!(
            s,
            ",c{k}_s_rx,c{k}_s_ry,c{k}_s_rz,c{k}_s_px,c{k}_s_py,c{k}_s_pz"
        );
    }
    s.push_str(",points,flags\n");
    for e in states {
        let _ = write!(s, "{}", isfm_dataset::tum::format_seconds(e.stamp_ns));
        let p = &e.world_from_body;
        let mut vals: Vec<f64> = p.translation.to_vec();
        vals.extend([p.rotation.w, p.rotation.x, p.rotation.y, p.rotation.z]);
        for v in [
            e.velocity_world_m_s,
            e.angular_velocity_body_rad_s,
            e.gravity_world_m_s2,
            e.gyro_bias_rad_s,
            e.accel_bias_m_s2,
        ] {
            vals.extend(v);
        }
        for c in &e.cameras {
            let b = &c.body_from_camera;
            vals.extend(b.translation);
            vals.extend([b.rotation.w, b.rotation.x, b.rotation.y, b.rotation.z]);
        }
        let n = e.covariance.dim as usize;
        vals.extend((0..n).map(|i| e.covariance.sigma(i)));
        for v in vals {
            let _ = write!(s, ",{v:e}");
        }
        let names: Vec<&str> = StatusFlags::NAMES
            .iter()
            .filter(|(f, _)| e.flags.contains(*f))
            .map(|(_, n)| *n)
            .collect();
        let _ = writeln!(s, ",{},{}", e.num_points, names.join("|"));
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}
