//! The command line itself: help, usage errors and error exit codes. (This
//! test also makes `cargo test --workspace` build the `isfm` binary that
//! the integration tests in `tests/` start.)

mod common;

use common::{isfm, run_into, simulate};

#[test]
fn help_lists_the_subcommands() {
    let out = isfm(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for sub in ["router", "imu-ingest", "logger", "replay", "export"] {
        assert!(text.contains(sub), "{sub} missing from --help:\n{text}");
    }
}

#[test]
fn usage_errors_exit_2_and_failures_exit_1_with_context() {
    assert_eq!(isfm(&["no-such-command"]).status.code(), Some(2));
    let out = isfm(&["export", "/nonexistent/rec.mcap", "--tum", "/tmp/x.tum"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/rec.mcap"), "{err}");
}

#[test]
fn a_run_with_ground_truth_writes_the_samples_its_nees_averages() {
    let dir = std::env::temp_dir().join(format!("isfm-cli-consistency-{}", std::process::id()));
    let data = dir.join("data");
    let out = dir.join("out");
    simulate(&data, "3", "3");
    let run = run_into(&data, &out);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    let csv = std::fs::read_to_string(out.join("consistency.csv")).expect("consistency.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    assert_eq!(header.len(), 15);
    assert_eq!(header[13], "nees_pos");
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().expect("a number")).collect())
        .collect();
    // 20 Hz over about 3 s.
    assert!((50..=62).contains(&rows.len()), "{} rows", rows.len());
    for r in &rows {
        assert_eq!(r.len(), 15);
        assert!(r[4..7]
            .iter()
            .chain(&r[10..13])
            .all(|s| *s > 0.0 && s.is_finite()));
        assert!(r[13] >= 0.0 && r[14] >= 0.0);
    }
    let mean = |c: usize| rows.iter().map(|r| r[c]).sum::<f64>() / rows.len() as f64;
    for (c, field) in [(13, "nees_pos"), (14, "nees_rot")] {
        let want = summary[field].as_f64().expect("a NEES in the summary");
        assert!(
            (mean(c) - want).abs() <= 1e-9 * want.max(1.0),
            "{field}: mean of the samples {} against {want}",
            mean(c)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn damaged_recordings_fail_replay_and_export_with_the_place_named() {
    let dir = std::env::temp_dir().join(format!("isfm-cli-damaged-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    // Seeded noise, with and without a valid MCAP start: nothing in either
    // can be replayed, and neither may crash a reader.
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let noise: Vec<u8> = (0..65536)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    let garbage = dir.join("garbage.mcap");
    std::fs::write(&garbage, &noise).expect("write");
    let started = dir.join("started.mcap");
    std::fs::write(&started, [&b"\x89MCAP0\r\n"[..], &noise].concat()).expect("write");
    for (file, says) in [(&garbage, "not an MCAP file"), (&started, "byte 8")] {
        let f = file.to_str().expect("utf-8 path");
        let tum = dir.join("out.tum");
        for args in [
            vec!["export", f, "--tum", tum.to_str().expect("utf-8 path")],
            vec![
                "replay",
                f,
                "--no-multicast-scouting",
                "--listen",
                "tcp/127.0.0.1:0",
            ],
        ] {
            let out = isfm(&args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
            assert!(err.contains(f) && err.contains(says), "{args:?}: {err}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn completions_name_every_subcommand_and_refuse_an_unknown_shell() {
    let out = isfm(&["completions", "bash"]);
    assert!(out.status.success());
    let script = String::from_utf8_lossy(&out.stdout);
    for sub in ["router", "estimator", "replay", "completions"] {
        assert!(script.contains(sub), "{sub} missing from the bash script");
    }
    assert_eq!(isfm(&["completions", "tcsh"]).status.code(), Some(2));
}

/// One `--json` convention: alone, the report as JSON on stdout and
/// nothing else there; with FILE, the JSON in FILE and the table on
/// stdout as without the flag. The same on `eval` and `montecarlo`.
#[test]
fn json_alone_is_stdout_json_and_json_file_keeps_the_table() {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let data = dir.path().join("data");
    let out = dir.path().join("out");
    simulate(&data, "3", "4");
    let run = run_into(&data, &out);
    assert!(run.status.success(), "{}", common::text(&run.stderr));
    let gt = out.join("groundtruth.tum");
    let est = out.join("trajectory.tum");
    let eval = [
        "eval",
        "--gt",
        gt.to_str().expect("utf-8 path"),
        "--est",
        est.to_str().expect("utf-8 path"),
    ];
    let file = dir.path().join("eval.json");
    let mc_file = dir.path().join("mc.json");
    let mc = [
        "montecarlo",
        "--trials",
        "1",
        "--duration",
        "3",
        "--first-seed",
        "4",
    ];
    for (args, key, table_word) in [(&eval[..], "ate", "pairs"), (&mc[..], "stats", "median")] {
        let target = if args[0] == "eval" { &file } else { &mc_file };
        let alone = isfm(&[args, &["--json"]].concat());
        assert!(alone.status.success(), "{}", common::text(&alone.stderr));
        let v: serde_json::Value =
            serde_json::from_slice(&alone.stdout).expect("stdout is JSON and only JSON");
        assert!(
            v.get(key).is_some(),
            "{} --json: no `{key}` in {v}",
            args[0]
        );

        let with_file = isfm(&[args, &["--json", target.to_str().expect("utf-8 path")]].concat());
        assert!(
            with_file.status.success(),
            "{}",
            common::text(&with_file.stderr)
        );
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(target).expect("the JSON file")).expect("JSON");
        assert!(v.get(key).is_some(), "{} --json FILE: no `{key}`", args[0]);
        let table = common::text(&with_file.stdout);
        assert!(
            table.contains(table_word),
            "{} --json FILE: no table:\n{table}",
            args[0]
        );
    }
}
