//! Deterministic procedural sample scenes (written to `scenes/`).

use std::path::{Path, PathBuf};

/// Write every sample scene into `dir` as `<name>.glb`, returning the paths written.
pub fn write_all(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let _ = dir;
    todo!("helper")
}
