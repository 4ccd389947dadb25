//! What the command-line and viewer tests share.

use std::path::{Path, PathBuf};

/// A test's own temporary folder (not created: the program under test may make it),
/// removed with what is in it when the test passes, kept for a look when it fails.
pub struct TempDir(PathBuf);

impl TempDir {
    /// `name`, with this process's id, under the system's temporary folder; emptied first.
    pub fn fresh(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        TempDir(d)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TempDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}
