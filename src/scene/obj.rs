//! Wavefront OBJ geometry loading.
//!
//! Faces with more than three vertices are triangulated by `tobj`; points and
//! lines are dropped by it uncounted, so `skipped_point_line_primitives`
//! stays zero. OBJ has no transforms: file coordinates are world coordinates.
//! Materials are never parsed (only geometry matters); a material library the
//! file names but that is missing is a warning.

use std::cell::RefCell;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use glam::DVec3;

use super::{LoadStats, SceneError};

/// Read every face of the file as triangles, in world space.
pub fn read(path: &Path) -> Result<(Vec<[DVec3; 3]>, LoadStats), SceneError> {
    let (models, missing_libraries) = load_models(path)?;
    let mut stats = LoadStats::default();
    for library in missing_libraries {
        let message = format!(
            "material library {} not found (materials are not read anyway)",
            library.display()
        );
        tracing::warn!("{}: {message}", path.display());
        stats.warnings.push(message);
    }
    let mut world = Vec::new();
    for model in &models {
        let before = world.len();
        world.extend(triangles(&model.mesh));
        if world.len() > before {
            stats.mesh_instances += 1;
        }
    }
    Ok((world, stats))
}

/// The file's models, and the material libraries it names that do not exist.
fn load_models(path: &Path) -> Result<(Vec<tobj::Model>, Vec<PathBuf>), SceneError> {
    let file = File::open(path).map_err(|source| SceneError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let dir = path.parent().unwrap_or(Path::new(""));
    let missing = RefCell::new(Vec::new());
    // Only note whether each material library exists; none is parsed.
    let material_loader = |library: &Path| {
        let full = dir.join(library);
        if !full.is_file() {
            missing.borrow_mut().push(full);
        }
        Ok(Default::default())
    };
    let (models, _) = tobj::load_obj_buf(&mut BufReader::new(file), &options, material_loader)
        .map_err(|e| SceneError::Obj {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
    Ok((models, missing.into_inner()))
}

/// The mesh's triangles. `tobj` rejects indices past the positions; one that
/// got through would drop its triangle rather than panic.
fn triangles(mesh: &tobj::Mesh) -> impl Iterator<Item = [DVec3; 3]> + '_ {
    let vertex = |i: u32| {
        let at = i as usize * 3;
        mesh.positions
            .get(at..at + 3)
            .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
    };
    mesh.indices
        .chunks_exact(3)
        .filter_map(move |tri| Some([vertex(tri[0])?, vertex(tri[1])?, vertex(tri[2])?]))
}
