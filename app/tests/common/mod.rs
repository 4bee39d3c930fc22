//! What the command-line tests share: the real `isfm` binary, and a
//! simulated dataset made with it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `isfm` with `args`; the log level is the default (`info`: the
/// warnings these tests read), and colour is left to the binary.
pub fn isfm(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_isfm"))
        .args(args)
        .env_remove("RUST_LOG")
        .env_remove("NO_COLOR")
        .output()
        .expect("isfm runs")
}

/// Standard error as text.
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `isfm sim --scenario generic` of `duration` s with `seed` into `out`.
pub fn simulate(out: &Path, duration: &str, seed: &str) {
    let sim = isfm(&[
        "sim",
        "--scenario",
        "generic",
        "--duration",
        duration,
        "--seed",
        seed,
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(sim.status.success(), "{}", text(&sim.stderr));
}

#[path = "../../../tests/support/python.rs"]
mod python;
// Not every test binary that includes this module looks for a Python.
#[allow(unused_imports)]
pub use python::python_with;

/// The real data set `name` under `$ISFM_DATA` (default `shared/data`
/// beside the repository), or `None`, saying that `test` is skipped.
pub fn real_data(name: &str, test: &str) -> Option<PathBuf> {
    let root = std::env::var_os("ISFM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"));
    let dir = root.join(name);
    if dir.join("mav0").is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED {test}: no {name} at {} (set ISFM_DATA)",
            dir.display()
        );
        None
    }
}

/// `isfm run` over `data` into `out`.
pub fn run_into(data: &Path, out: &Path) -> std::process::Output {
    isfm(&[
        "run",
        "--dataset",
        data.to_str().expect("utf-8 path"),
        "--out",
        out.to_str().expect("utf-8 path"),
    ])
}
