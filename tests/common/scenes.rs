//! Scenes made from triangles in the tests, and segments in their frame.
#![allow(dead_code)] // each test binary uses a different part

use std::path::{Path, PathBuf};

use glam::{DVec3, Vec3};
use qvis::query::pencil::{PencilAnswer, PencilQuery};
use qvis::query::{LocalSegment, Mode, Segment};
use qvis::scene::{LoadStats, Scene};
use qvis::workload::{self, AreaLight, PencilEnds};

/// A scene of world-space triangles.
pub fn scene_of(triangles: &[[Vec3; 3]]) -> Scene {
    scene_moved(triangles, 0.0, 1.0)
}

/// A scene of the triangles scaled by `scale`, then moved by `offset` on every axis.
pub fn scene_moved(triangles: &[[Vec3; 3]], offset: f32, scale: f32) -> Scene {
    let world: Vec<[DVec3; 3]> = triangles
        .iter()
        .map(|t| t.map(|p| (p * scale + Vec3::splat(offset)).as_dvec3()))
        .collect();
    Scene::from_world("test", &world, LoadStats::default())
}

/// The segment p0 → p1 (world space) in the scene's local coordinates.
pub fn local(scene: &Scene, p0: Vec3, p1: Vec3) -> LocalSegment {
    Segment::new(p0, p1).to_local(scene.origin).unwrap()
}

/// The path of sample scene `name` (`scenes/NAME.glb`).
pub fn sample_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("scenes/{name}.glb"))
}

/// Sample scene `name`, loaded.
pub fn sample(name: &str) -> Scene {
    let path = sample_path(name);
    Scene::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The real third-party models (`../shared/scenes-real/`, never copied
/// here) of `models`, by their paths under that folder. A missing model is
/// skipped with a message on a developer's machine, and fails the test in
/// CI (`CI=true`), where `shared/` is always laid beside the clone.
pub fn real_models<'a>(models: &[&'a str]) -> Vec<(&'a str, PathBuf)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes-real");
    let in_ci = std::env::var("CI").is_ok_and(|v| v == "true");
    let mut found = Vec::new();
    for &model in models {
        let path = root.join(model);
        if path.exists() {
            found.push((model, path));
        } else if in_ci {
            panic!("{} not found (CI has ../shared)", path.display());
        } else {
            println!("skipping: {} not found", path.display());
        }
    }
    found
}

/// How many of `answers` snapped lines answered (their coarse report's
/// confidence is 1; a pencil sampled after its lines says 0).
pub fn answered_by_lines<'a>(answers: impl IntoIterator<Item = &'a PencilAnswer>) -> usize {
    (answers.into_iter())
        .filter(|a| a.coarse.is_some_and(|c| c.confidence == 1.0))
        .count()
}

/// `n` pencils of each kind of `ends`, 64 samples each (`seed`), from lit
/// surface points of `scene` to the light under its top, in `mode` (`None`:
/// the columns alone).
pub fn lit_pencils(
    scene: &Scene,
    ends: &[PencilEnds],
    n: usize,
    seed: u64,
    mode: Option<Mode>,
) -> Vec<PencilQuery> {
    let light = AreaLight::overhead(&scene.local_bounds);
    (ends.iter())
        .flat_map(|&ends| workload::pencils(scene, &light, ends, n, 64, seed))
        .map(|q| PencilQuery { mode, ..q })
        .collect()
}
