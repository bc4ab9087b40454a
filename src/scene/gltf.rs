//! glTF 2.0 (`.gltf` + buffers, `.glb`) geometry loading.

use std::path::Path;

use glam::DVec3;

use super::{LoadStats, SceneError};

/// Read every triangle of every mesh instance reachable from the default scene, in world space.
pub fn read(path: &Path) -> Result<(Vec<[DVec3; 3]>, LoadStats), SceneError> {
    let _ = path;
    todo!("helper")
}
