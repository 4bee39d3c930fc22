//! Every calibration isfm writes, it reads back: `isfm run`'s
//! `calibration.yaml` (a Kalibr camchain with isfm's σ and gravity beside)
//! is a prior for the next run (`--calib-prior file:`), a camchain for
//! the tracker (`track --camchain`) and the validator's reference
//! (`--reference-calib`).

mod common;

use common::{isfm, simulate, text};

#[test]
fn a_runs_calibration_is_the_next_runs_prior() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let data = dir.path().join("data");
    simulate(&data, "6", "4");
    let first = dir.path().join("first");
    let out = isfm(&[
        "run",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--calib-prior",
        "perturbed:3,0.05",
        "--out",
        first.to_str().expect("utf-8 path"),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let yaml = first.join("calibration.yaml");
    let written = std::fs::read_to_string(&yaml).expect("calibration.yaml");

    // From isfm's own file, the run starts where the first one ended: its
    // summary's starting calibration error is the first run's final one.
    let second = dir.path().join("second");
    let prior = format!("file:{}", yaml.display());
    let out = isfm(&[
        "run",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--calib-prior",
        &prior,
        "--out",
        second.to_str().expect("utf-8 path"),
    ]);
    assert!(
        out.status.success(),
        "run --calib-prior {prior}: {}\n{written}",
        text(&out.stderr)
    );
    let summary = |d: &std::path::Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("summary.json")).expect("summary.json"))
            .expect("summary JSON")
    };
    let (a, b) = (summary(&first), summary(&second));
    let num = |v: &serde_json::Value, k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("no {k} in the summary: {v}"))
    };
    // The first run moved the mounting away from its 3° prior; the second
    // starts where it ended (to the writer's rounding and the summary's
    // last-frame sampling).
    assert!(num(&a, "calib_rot_err_start_deg") > 2.5, "{a}");
    assert!(
        (num(&b, "calib_rot_err_start_deg") - num(&a, "calib_rot_err_deg")).abs() < 0.01,
        "the second run started {}° off, the first ended {}°",
        num(&b, "calib_rot_err_start_deg"),
        num(&a, "calib_rot_err_deg")
    );
    assert!(
        (num(&b, "calib_trans_err_start_m") - num(&a, "calib_trans_err_m")).abs() < 1e-3,
        "{a}\n{b}"
    );

    // The same file as the tracker's camchain.
    let features = dir.path().join("features.csv");
    let out = isfm(&[
        "track",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--camchain",
        yaml.to_str().expect("utf-8 path"),
        "--out",
        features.to_str().expect("utf-8 path"),
    ]);
    // The simulated dataset has no images: the camchain is read first, so
    // failing on the image listing means it was taken.
    let err = text(&out.stderr);
    assert!(
        err.contains("listing the images") && !err.contains("camchain"),
        "track --camchain on isfm's own file: {err}"
    );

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
    let s = summary(&out);
    let ate = num(&s, "ate_rmse_m");
    // Scored against mocap0: the same millimetres as against EuRoC's file.
    assert!(
        ate < 0.05 && num(&a, "ate_rmse_m") < 0.05,
        "ATE {ate} m: {s}"
    );
}
