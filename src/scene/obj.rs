//! Wavefront OBJ geometry loading.

use std::path::Path;

use glam::DVec3;

use super::{LoadStats, SceneError};

/// Read every face of the file as triangles, in world space.
pub fn read(path: &Path) -> Result<(Vec<[DVec3; 3]>, LoadStats), SceneError> {
    let _ = path;
    todo!("helper")
}
