//! The command line itself: help, usage errors and error exit codes. (This
//! test also makes `cargo test --workspace` build the `isfm` binary that
//! the integration tests in `tests/` start.)

use std::process::Command;

fn isfm(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_isfm"))
        .args(args)
        .output()
        .expect("isfm runs")
}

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
