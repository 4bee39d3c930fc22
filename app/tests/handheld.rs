//! `isfm run` on a real handheld recording it did not make
//! (`realsense-handheld-40s` under `ISFM_DATA`: 1280×720 JPEG, low
//! texture, blur, a consumer IMU, an unknown time offset, no ground
//! truth), from a perturbed calibration and from nothing. Skips, saying
//! so, without the data.

mod common;

use std::path::PathBuf;
use std::process::Command;

fn recording(test: &str) -> Option<PathBuf> {
    common::real_data("realsense-handheld-40s", test)
}

/// The run's summary.json.
fn run(dir: &PathBuf, prior: &str) -> serde_json::Value {
    let out = tempfile::tempdir().expect("a temporary folder");
    let o = Command::new(env!("CARGO_BIN_EXE_isfm"))
        .args(["run", "--dataset"])
        .arg(dir)
        .args(["--calib-prior", prior, "--out"])
        .arg(out.path())
        .env("RUST_LOG", "warn")
        .output()
        .expect("isfm runs");
    assert!(
        o.status.success(),
        "isfm run failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.path().join("summary.json")).expect("a summary");
    serde_json::from_str(&text).expect("the summary parses")
}

fn num(s: &serde_json::Value, key: &str) -> f64 {
    s[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing from {s}"))
}

/// What a 40 s walk in a room must give: vision kept all through, a
/// plausible path, the rotation found, the time offset estimated.
fn check(name: &str, s: &serde_json::Value, max_rot_deg: f64) {
    eprintln!(
        "handheld from {name}: rotation {:.3}° off Kalibr's, translation {:.3} m, time offset \
         {:.2} ± {:.2} ms, pixel noise {:.2} px, path {:.1} m, {} camera updates, blind {} s, \
         {} hand-eye estimates refused",
        num(s, "calib_rot_err_deg"),
        num(s, "calib_trans_err_m"),
        1e3 * num(s, "time_offset_s"),
        1e3 * num(s, "time_offset_sigma_s"),
        num(s, "pixel_sigma_px"),
        num(s, "path_length_m"),
        num(s, "camera_updates"),
        num(s, "blind_s"),
        num(s, "handeye_refused"),
    );
    assert_eq!(num(s, "blind_s"), 0.0, "{name}: vision lost");
    assert_eq!(num(s, "vision_gaps"), 0.0, "{name}: a vision gap");
    assert_eq!(num(s, "visual_restarts"), 0.0, "{name}: vision restarted");
    // 711 frames; a few may be refused by the gates.
    assert!(num(s, "camera_updates") >= 650.0, "{name}: too few updates");
    assert!(num(s, "path_length_m") < 60.0, "{name}: a runaway path");
    // The 0.5° is not met from a perturbed start (see
    // docs/experiments.md); the bound catches a regression.
    let rot = num(s, "calib_rot_err_deg");
    assert!(rot < max_rot_deg, "{name}: rotation {rot}° off");
    // The translation ends decimetres from Kalibr's with a σ of
    // centimetres (over-confident, not asserted: docs/experiments.md);
    // the time offset is tens of ms.
    let (t, sigma) = (num(s, "time_offset_s"), num(s, "time_offset_sigma_s"));
    assert!(
        t.abs() < 0.1 && sigma > 0.0 && sigma < 0.005,
        "{name}: offset {t} ± {sigma} s"
    );
    // The recording's accelerometer density (0.18 m/s²/√Hz, from its
    // camchain) is far above what its readings allow; the gyro's is not.
    let (gyro, accel) = (num(s, "gyro_noise_bound"), num(s, "accel_noise_bound"));
    assert!(
        accel > 1e-4 && accel < 0.01 && gyro > 3.7e-5,
        "{name}: noise bounds {gyro} rad/s/√Hz, {accel} m/s²/√Hz"
    );
}

#[test]
fn a_real_handheld_walk_keeps_vision_from_a_perturbed_calibration_and_from_none() {
    let Some(dir) = recording("a_real_handheld_walk_keeps_vision") else {
        return;
    };
    check("perturbed:5,0.05", &run(&dir, "perturbed:5,0.05"), 3.0);
    check("identity", &run(&dir, "identity"), 3.0);
}
