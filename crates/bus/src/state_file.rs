//! A file a service keeps its progress in across a kill (`--resume
//! FILE`): the estimator's checkpoint, the ingest's last stamp, the
//! validator's running sums.
//!
//! Each write goes to a file beside it and is renamed over it (a rename
//! is atomic within one file system), so that a kill at any instant
//! leaves the previous content whole, never half of the new one. A write
//! that fails is logged, once until one works again, and the service goes
//! on: losing the ability to resume is no reason to stop running.

use std::path::{Path, PathBuf};

/// A file replaced whole at each write.
#[derive(Clone, Debug)]
pub struct StateFile {
    path: PathBuf,
    failed: bool,
}

impl StateFile {
    /// The file at `path` (not touched until the first write).
    pub fn new(path: PathBuf) -> StateFile {
        StateFile {
            path,
            failed: false,
        }
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its content, `None` when there is no file yet.
    pub fn read(&self) -> std::io::Result<Option<Vec<u8>>> {
        match std::fs::read(&self.path) {
            Ok(bytes) => Ok(Some(bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Replaces the content with `bytes`; a failure is logged (once until
    /// a write works again) and returned.
    pub fn replace(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let tmp = self.tmp_path();
        let result = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, &self.path));
        match &result {
            Ok(()) => self.failed = false,
            Err(e) if !self.failed => {
                self.failed = true;
                tracing::warn!(file = %self.path.display(), error = %e,
                    "cannot write the resume file (logged until a write works again)");
            }
            Err(_) => {}
        }
        result
    }

    /// Beside the file, its whole name plus `.tmp`: never the file itself,
    /// whatever it is called (`with_extension` would give `x.tmp` for
    /// `x.tmp`).
    fn tmp_path(&self) -> PathBuf {
        let mut name = self.path.as_os_str().to_owned();
        name.push(".tmp");
        PathBuf::from(name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_is_replaced_whole_whatever_its_name() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["state.tmp", "state", "state.resume"] {
            let mut f = StateFile::new(dir.path().join(name));
            assert_eq!(f.read().unwrap(), None, "{name}");
            f.replace(b"first").unwrap();
            f.replace(b"second").unwrap();
            assert_eq!(f.read().unwrap().as_deref(), Some(&b"second"[..]), "{name}");
            assert!(!f.tmp_path().exists(), "{name}");
            assert_ne!(f.tmp_path(), f.path());
        }
    }

    #[test]
    fn a_failed_write_is_an_error_and_the_next_one_can_work() {
        let dir = tempfile::tempdir().unwrap();
        let mut f = StateFile::new(dir.path().join("gone/state"));
        assert!(f.replace(b"x").is_err());
        assert!(f.replace(b"x").is_err());
        std::fs::create_dir(dir.path().join("gone")).unwrap();
        f.replace(b"y").unwrap();
        assert_eq!(f.read().unwrap().as_deref(), Some(&b"y"[..]));
    }
}
