//! Every calibration isfm writes, it reads back: `isfm run`'s
//! `calibration.yaml` (a Kalibr camchain with isfm's σ and gravity beside)
//! is a prior for the next run (`--calib-prior file:`), a camchain for
//! the tracker (`track --camchain`) and the validator's reference
//! (`--reference-calib`).

mod common;

use common::{isfm, simulate, text};
use std::path::Path;

/// `isfm track --camchain file` on the simulation `data` takes the file:
/// the simulation has no images, and the camchain is read first, so
/// failing on the image listing (and not on the file) means it was taken.
fn track_takes(data: &Path, file: &Path, out: &Path, what: &str) {
    let o = isfm(&[
        "track",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--camchain",
        file.to_str().expect("utf-8 path"),
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    let err = text(&o.stderr);
    assert!(
        err.contains("listing the images") && !err.contains("camchain"),
        "track --camchain on the {what} file: {err}"
    );
}

/// `isfm run` over `data` from `prior` into `out`; its summary. Fails the
/// test, with what the run said, if it fails.
fn run_from(data: &Path, prior: &str, out: &Path) -> serde_json::Value {
    let o = isfm(&[
        "run",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--calib-prior",
        prior,
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(
        o.status.success(),
        "run --calib-prior {prior}: {}",
        text(&o.stderr)
    );
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary.json"))
        .expect("summary JSON")
}

#[test]
fn a_runs_calibration_is_the_next_runs_prior() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let data = dir.path().join("data");
    simulate(&data, "6", "4");
    let a = run_from(&data, "perturbed:3,0.05", &dir.path().join("first"));
    let yaml = dir.path().join("first/calibration.yaml");

    // From isfm's own file, the run starts where the first one ended: its
    // summary's starting calibration error is the first run's final one.
    let b = run_from(
        &data,
        &format!("file:{}", yaml.display()),
        &dir.path().join("second"),
    );
    let num = |v: &serde_json::Value, k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("no {k} in the summary: {v}"))
    };
    // The summary's starting error is the prior's: 3° and 5 cm exactly.
    assert!(
        (num(&a, "calib_rot_err_start_deg") - 3.0).abs() < 1e-9
            && (num(&a, "calib_trans_err_start_m") - 0.05).abs() < 1e-9,
        "{a}"
    );
    // The first run moved the mounting away from its prior; the second
    // starts where it ended, to the writer's rounding.
    assert!(
        (num(&b, "calib_rot_err_start_deg") - num(&a, "calib_rot_err_deg")).abs() < 1e-6,
        "the second run started {}° off, the first ended {}°",
        num(&b, "calib_rot_err_start_deg"),
        num(&a, "calib_rot_err_deg")
    );
    assert!(
        (num(&b, "calib_trans_err_start_m") - num(&a, "calib_trans_err_m")).abs() < 1e-9,
        "{a}\n{b}"
    );

    // The same file as the tracker's camchain.
    track_takes(&data, &yaml, &dir.path().join("features.csv"), "isfm's own");

    // And as the validator's reference: it reads the files before it
    // checks its other flags, so a refusal of --period (and not of the
    // file) means the file was taken, without starting the service.
    let out = isfm(&[
        "validator",
        "--reference-calib",
        yaml.to_str().expect("utf-8 path"),
        "--period",
        "0",
    ]);
    let err = text(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--period must be positive"),
        "validator --reference-calib on isfm's own file: {err}"
    );

    // TUM-VI's layout: no sensor.yaml (the calibration is a camchain
    // beside the data) and motion capture (`mocap0`, the IMU's pose) as
    // the ground truth. The same simulation in that shape runs with
    // --camchain and is scored against the mocap poses.
    let mav0 = data.join("mav0");
    std::fs::remove_file(mav0.join("cam0/sensor.yaml")).expect("cam0/sensor.yaml");
    let gt = mav0.join("state_groundtruth_estimate0");
    let mut mocap = String::from("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n");
    for line in std::fs::read_to_string(gt.join("data.csv"))
        .expect("ground truth")
        .lines()
        .filter(|l| !l.starts_with('#'))
    {
        mocap += &line.split(',').take(8).collect::<Vec<_>>().join(",");
        mocap.push('\n');
    }
    std::fs::create_dir_all(mav0.join("mocap0")).expect("mocap0");
    std::fs::write(mav0.join("mocap0/data.csv"), mocap).expect("mocap0/data.csv");
    std::fs::remove_dir_all(&gt).expect("state_groundtruth_estimate0");
    let run_tumvi = |extra: &[&str]| {
        let out = dir.path().join("tumvi");
        let mut args = vec![
            "run",
            "--dataset",
            data.to_str().expect("utf-8 path"),
            "--out",
            out.to_str().expect("utf-8 path"),
        ];
        args.extend_from_slice(extra);
        (isfm(&args), out)
    };
    let (refused, _) = run_tumvi(&[]);
    assert!(
        !refused.status.success() && text(&refused.stderr).contains("sensor.yaml"),
        "no calibration, yet: {}",
        text(&refused.stderr)
    );
    let (ok, out) = run_tumvi(&["--camchain", yaml.to_str().expect("utf-8 path")]);
    assert!(ok.status.success(), "{}", text(&ok.stderr));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary.json"))
            .expect("summary JSON");
    let ate = num(&s, "ate_rmse_m");
    // Scored against mocap0: the same millimetres as against EuRoC's file.
    assert!(
        ate < 0.05 && num(&a, "ate_rmse_m") < 0.05,
        "ATE {ate} m: {s}"
    );
}

/// The simulation's true `T_BS` (body from camera, EuRoC's row-major 4×4)
/// from its `cam0/sensor.yaml`.
fn true_body_from_camera(data: &Path) -> [[f64; 4]; 4] {
    let yaml = std::fs::read_to_string(data.join("mav0/cam0/sensor.yaml")).expect("sensor.yaml");
    let start = yaml.find("data: [").expect("T_BS's data") + "data: [".len();
    let end = start + yaml[start..].find(']').expect("the data's end");
    let v: Vec<f64> = yaml[start..end]
        .split(',')
        .map(|x| x.trim().parse().expect("a number"))
        .collect();
    assert_eq!(v.len(), 16, "{yaml}");
    std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c]))
}

/// The inverse of a rigid transform: `[Rᵀ, -Rᵀt]`.
fn inverse(t: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = t[c][r];
        }
        out[r][3] = -(0..3).map(|k| t[k][r] * t[k][3]).sum::<f64>();
    }
    out[3][3] = 1.0;
    out
}

/// A 4×4 as YAML rows, each line starting with `indent`.
fn rows(t: &[[f64; 4]; 4], indent: &str) -> String {
    t.iter()
        .map(|r| {
            let r: Vec<String> = r.iter().map(|x| format!("{x:.15}")).collect();
            format!("{indent}- [{}]\n", r.join(", "))
        })
        .collect()
}

/// The simulated camera as the peers write it: Kalibr's
/// `camchain-imucam.yaml` (`T_cam_imu`, IMU to camera) and OpenVINS's
/// `kalibr_imucam_chain.yaml` (`T_imu_cam`, camera to IMU, with its
/// `%YAML:1.0` line and comments): each is a prior that starts the filter
/// on the true mounting, and a camchain the tracker takes. The same
/// matrix under the other convention's key starts it far off, so the key
/// is read, not guessed.
#[test]
fn kalibr_and_openvins_chains_are_priors_and_camchains() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let data = dir.path().join("data");
    simulate(&data, "4", "5");
    let t_bs = true_body_from_camera(&data);
    let camera = "  camera_model: pinhole\n  intrinsics: [458.654, 457.296, 367.215, 248.375]\n  \
                  distortion_model: radtan\n  \
                  distortion_coeffs: [-2.8340811e-1, 7.395907e-2, 1.9359e-4, 1.76187114e-5]\n  \
                  resolution: [752, 480]\n  timeshift_cam_imu: 0.0\n";
    let write = |name: &str, body: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, body).expect("write a calibration");
        p
    };
    let kalibr = write(
        "camchain-imucam.yaml",
        format!(
            "cam0:\n  T_cam_imu:\n{}{camera}  cam_overlaps: []\n  rostopic: /cam0/image_raw\n",
            rows(&inverse(&t_bs), "  ")
        ),
    );
    let openvins = write(
        "kalibr_imucam_chain.yaml",
        format!(
            "%YAML:1.0\n\ncam0:\n  T_imu_cam: # rotation from camera to IMU R_CtoI, position of camera in IMU p_CinI\n{}  cam_overlaps: [1]\n{camera}",
            rows(&t_bs, "    ")
        ),
    );
    // OpenVINS's matrix under Kalibr's key: the inverse of the truth.
    let swapped = write(
        "swapped.yaml",
        format!("cam0:\n  T_cam_imu:\n{}{camera}", rows(&t_bs, "  ")),
    );
    let start = |file: &Path, name: &str| -> (f64, f64) {
        let s = run_from(
            &data,
            &format!("file:{}", file.display()),
            &dir.path().join(name),
        );
        let num = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("no {k}: {s}"));
        (
            num("calib_rot_err_start_deg"),
            num("calib_trans_err_start_m"),
        )
    };
    for (file, name) in [(&kalibr, "kalibr"), (&openvins, "openvins")] {
        let (rot, trans) = start(file, name);
        // To the 15 decimals written and the rotation's projection.
        assert!(
            rot < 1e-5 && trans < 1e-9,
            "{name}: the run started {rot}° and {trans} m off the truth it was given"
        );
        track_takes(&data, file, &dir.path().join(format!("{name}.csv")), name);
    }
    let (rot, trans) = start(&swapped, "swapped");
    assert!(
        rot > 1.0 || trans > 0.05,
        "a mounting given the wrong way round started {rot}° / {trans} m off"
    );
}
