//! What the real `isfm` binary says about input it cannot use: a
//! features file of the wrong shape stops the run and names the file and
//! the line; damaged IMU rows are skipped and reported by line; the logs
//! carry no colour codes when stderr is not a terminal; and `isfm eval`
//! takes a dataset's own EuRoC ground truth and gates on `--max-ate`.

mod common;

use common::{isfm, simulate, text};
use std::path::{Path, PathBuf};

/// A fresh simulated dataset under a directory of its own.
fn simulated(name: &str) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("isfm-bad-input-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    simulate(&data, "3", "5");
    (dir, data)
}

use common::run_into as run;

#[test]
fn a_features_file_of_the_wrong_shape_stops_the_run_and_says_where() {
    let (dir, data) = simulated("features");
    let features = data.join("mav0/cam0/features.csv");
    let original = std::fs::read_to_string(&features).expect("features.csv");
    // A user's own tracker output without the feature id column.
    let three: String = original
        .lines()
        .map(|l| {
            if l.starts_with('#') {
                "#timestamp [ns],u [px],v [px]".to_owned()
            } else {
                let f: Vec<&str> = l.split(',').collect();
                format!("{},{},{}", f[0], f[2], f[3])
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&features, three).expect("write");
    let out = run(&data, &dir.join("out"));
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&features.display().to_string()), "{err}");
    assert!(err.contains("line 2"), "{err}");
    assert!(
        !err.contains('\x1b'),
        "colour codes in redirected stderr: {err:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn damaged_imu_rows_are_skipped_and_reported_by_line() {
    let (dir, data) = simulated("imu");
    let imu = data.join("mav0/imu0/data.csv");
    let original = std::fs::read_to_string(&imu).expect("imu csv");
    let mut lines: Vec<String> = original.lines().map(str::to_owned).collect();
    // Line numbers are 1-based and the header is line 1.
    for (i, bad) in [(100, "nan"), (200, "word")] {
        let mut f: Vec<&str> = lines[i].split(',').collect();
        f[1] = bad;
        lines[i] = f.join(",");
    }
    std::fs::write(&imu, lines.join("\n")).expect("write");
    let out = run(&data, &dir.join("out"));
    let err = text(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains(&imu.display().to_string()), "{err}");
    assert!(err.contains("skipped 2 row(s)"), "{err}");
    assert!(
        err.contains("line 101") && err.contains("line 201"),
        "{err}"
    );
    assert!(
        !err.contains('\x1b'),
        "colour codes in redirected stderr: {err:?}"
    );
    // The two rows lost, the run is still a run.
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("out/summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    assert!(
        summary["camera_updates"].as_u64().unwrap_or(0) > 10,
        "{summary}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_takes_a_datasets_own_euroc_ground_truth() {
    let (dir, data) = simulated("eval");
    let out = dir.join("out");
    let r = run(&data, &out);
    assert!(r.status.success(), "{}", text(&r.stderr));
    let gt_csv = data.join("mav0/state_groundtruth_estimate0/data.csv");
    let est = out.join("trajectory.tum");
    let eval = |gt: &Path| {
        let o = isfm(&[
            "eval",
            "--gt",
            gt.to_str().expect("utf-8 path"),
            "--est",
            est.to_str().expect("utf-8 path"),
            "--json",
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("eval JSON");
        v
    };
    let from_csv = eval(&gt_csv);
    let from_tum = eval(&out.join("groundtruth.tum"));
    let rmse = |v: &serde_json::Value| {
        v["ate"]["translation_m"]["rmse"]
            .as_f64()
            .expect("ATE rmse")
    };
    // The same reference in two layouts gives the same ATE; the csv has
    // every sample, the TUM copy those at the estimate's stamps.
    assert!(rmse(&from_csv) > 0.0);
    assert!(
        (rmse(&from_csv) - rmse(&from_tum)).abs() < 1e-3,
        "{from_csv} against {from_tum}"
    );

    // --max-ate gates on the same RMSE: the report is still printed, and
    // the exit says whether the ATE passed.
    let gate = |max: f64| {
        isfm(&[
            "eval",
            "--gt",
            gt_csv.to_str().expect("utf-8 path"),
            "--est",
            est.to_str().expect("utf-8 path"),
            "--max-ate",
            &max.to_string(),
        ])
    };
    let pass = gate(rmse(&from_csv) * 2.0);
    assert!(pass.status.success(), "{}", text(&pass.stderr));
    let fail = gate(rmse(&from_csv) / 2.0);
    assert_eq!(fail.status.code(), Some(1), "{}", text(&fail.stderr));
    assert!(
        text(&fail.stdout).contains("APE trans"),
        "{}",
        text(&fail.stdout)
    );
    assert!(
        text(&fail.stderr).contains("is over --max-ate"),
        "{}",
        text(&fail.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
