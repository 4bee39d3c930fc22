//! Finding the Python that the reference-implementation tests run (the
//! `mcap` reader, the `rosbags` writer and deserialiser): one file, included
//! by `#[path]` in the test crates of `app/` and `tests/`, which share no
//! library.

use std::path::PathBuf;
use std::process::Command;

/// A Python that imports `module` (or `a, b`: both): `$ISFM_PYTHON`, the venv of
/// `.ci/install-deps` (`$ISFM_PYENV`, default `~/.cache/isfm/pyenv`), or
/// `python3`.
pub fn python_with(module: &str) -> Option<PathBuf> {
    let venv = std::env::var_os("ISFM_PYENV")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/isfm/pyenv")))
        .map(|d| d.join("bin/python"));
    std::env::var_os("ISFM_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .chain(venv)
        .chain([PathBuf::from("python3")])
        .find(|py| {
            Command::new(py)
                .args(["-c", &format!("import {module}")])
                .output()
                .is_ok_and(|o| o.status.success())
        })
}
