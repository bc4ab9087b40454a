//! Wavefront OBJ geometry loading.
//!
//! Faces with more than three vertices are triangulated by `tobj`; points and
//! lines are dropped by it uncounted, so `skipped_point_line_primitives`
//! stays zero. OBJ has no transforms: file coordinates are world coordinates.
//! Material libraries (`mtllib`) are never opened, not even to see whether
//! they exist: only geometry matters, and a library may name any host path.

use std::path::Path;

use glam::DVec3;

use super::files::ReadBudget;
use super::{LoadLimits, LoadStats, SceneProblem};

/// Read every face of the file as triangles, in world space. The file is
/// read whole within `limits.max_read_bytes`; its triangles are counted
/// against `limits.max_triangles` before they are gathered.
pub fn read(
    path: &Path,
    limits: &LoadLimits,
) -> Result<(Vec<[DVec3; 3]>, LoadStats), SceneProblem> {
    let bytes = ReadBudget::new(limits).read_scene_file(path)?;
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let ignore_materials = |_: &Path| Ok(Default::default());
    let (models, _) = tobj::load_obj_buf(&mut bytes.as_slice(), &options, ignore_materials)
        .map_err(|e| SceneProblem::Obj(e.to_string()))?;
    let triangles = models
        .iter()
        .map(|model| model.mesh.indices.len() as u64 / 3)
        .fold(0, u64::saturating_add);
    limits.check_triangles(triangles)?;
    let mut stats = LoadStats::default();
    let mut world = Vec::new();
    for model in &models {
        let before = world.len();
        world.extend(model_triangles(&model.mesh));
        if world.len() > before {
            stats.mesh_instances += 1;
        }
    }
    Ok((world, stats))
}

/// The mesh's triangles. `tobj` rejects indices past the positions; one that
/// got through would drop its triangle rather than panic.
fn model_triangles(mesh: &tobj::Mesh) -> impl Iterator<Item = [DVec3; 3]> + '_ {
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
