//! The batch engine answers as the per-segment path does, bit for bit: on
//! 10⁶ random segments per sample scene (and 10⁵ per real scene in
//! `../shared/scenes-real/`, where present), both variants, at every batch
//! size around the engine's thresholds, on one thread and on several.

use std::path::{Path, PathBuf};

mod common;
use common::scenes::real_models;

use glam::DVec3;
use qvis::direction::DirectionSet;
use qvis::encoding::{Codec, RunTiles};
use qvis::frame::FrameSizing;
use qvis::query::per_segment;
use qvis::query::{
    Answerer, Answers, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Index, LocalSegment, Never,
    QueryOptions, Variant,
};
use qvis::scene::Scene;
use qvis::slice::SliceRule;
use qvis::workload;

/// Each variant at the default endpoint tolerance, and the traced one
/// without any (no trim: the walk starts at the segment's own ends).
const OPTIONS: [(Variant, f64); 3] = [
    (Variant::Midpoint, DEFAULT_ENDPOINT_TOLERANCE),
    (Variant::Traced, DEFAULT_ENDPOINT_TOLERANCE),
    (Variant::Traced, 0.0),
];

/// The scene's index in run tiles (the archives' default encoding): `r`² cells
/// per cube face, voxels of 1/`voxels` of the diagonal.
fn index_of(scene: &Scene, r: u32, voxels: f64) -> Index<RunTiles> {
    let sizing = FrameSizing::VoxelSize(scene.local_bounds.diagonal() / voxels);
    let set = DirectionSet::new(r).unwrap();
    Index::build_with(scene, set, sizing, SliceRule::Conservative).map_columns(RunTiles::build)
}

/// `n` segments with both ends uniform in the scene's box grown by 10%, one
/// in eight of them made awkward: reaching a million times farther (the far
/// end cut), of zero length, a millionth of the box long, or parallel to an axis.
fn segments(scene: &Scene, n: usize, seed: u64) -> Vec<LocalSegment> {
    let mut segments = workload::uniform_in_box(&scene.local_bounds, n, seed);
    for (k, s) in segments.iter_mut().enumerate().filter(|(k, _)| k % 8 == 7) {
        let delta = s.p1 - s.p0;
        s.p1 = match (k / 8) % 4 {
            0 => s.p0 + delta * 1e6,
            1 => s.p0,
            2 => s.p0 + delta * 1e-6,
            _ => s.p0 + DVec3::new(delta.x, 0.0, 0.0),
        };
    }
    segments
}

/// The first segment whose answers differ, if any.
fn first_difference(expected: &Answers, got: &Answers) -> Option<String> {
    if expected.visibility != got.visibility {
        return Some("graded visibilities differ".into());
    }
    if expected.occluded.len() != got.occluded.len() {
        return Some(format!(
            "{} answers, expected {}",
            got.occluded.len(),
            expected.occluded.len()
        ));
    }
    let at = expected
        .occluded
        .iter()
        .zip(&got.occluded)
        .position(|(e, g)| e != g)?;
    Some(format!(
        "segment {at}: occluded {}, the per-segment path says {}",
        got.occluded[at], expected.occluded[at]
    ))
}

/// The engine's batch against the per-segment oracle, nearest direction,
/// with each of [`OPTIONS`]; returns the share of occluded answers for each.
fn check(index: &Index<RunTiles>, segments: &[LocalSegment], what: &str) -> Vec<f64> {
    OPTIONS
        .iter()
        .map(|&(variant, endpoint_tolerance)| {
            let options = QueryOptions {
                variant,
                endpoint_tolerance,
            };
            let answerer = index.answerer(options, DirectionMode::Nearest);
            let Ok(expected) = per_segment(&answerer, segments, &Never);
            let got = answerer.answer_batch(segments);
            if let Some(difference) = first_difference(&expected, &got) {
                panic!("{what}, {variant:?} at tolerance {endpoint_tolerance}: {difference}");
            }
            let occluded = got.occluded.iter().filter(|&&o| o).count();
            occluded as f64 / segments.len().max(1) as f64
        })
        .collect()
}

fn sample_scenes() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
    paths.sort();
    paths
}

/// 10⁶ random segments per sample scene: the engine's answers are the
/// per-segment path's, and some of them are occluded and some free.
#[test]
fn batches_equal_segments_on_sample_scenes() {
    let paths = sample_scenes();
    assert!(paths.len() >= 5, "sample scenes: {paths:?}");
    for path in paths {
        let scene = Scene::load(&path).unwrap();
        let index = index_of(&scene, 8, 256.0);
        let segments = segments(&scene, 1_000_000, 7);
        let shares = check(&index, &segments, &path.display().to_string());
        println!("{}: occluded shares {shares:?}", path.display());
        for share in shares {
            assert!(share > 0.0 && share < 1.0, "{}: {share}", path.display());
        }
    }
}

/// 10⁵ random segments per real scene, at a coarse grid (48 directions,
/// 1/128 of the diagonal) so that building stays short.
#[test]
fn batches_equal_segments_on_real_scenes() {
    let models = [
        "sponza/Sponza.gltf",
        "breakfast-room/BreakfastRoom.gltf",
        "fern-02/fern_02.glb",
        "painted-wooden-stool/painted_wooden_stool_1k.gltf",
        "medieval-fence/fence.glb",
        "stanford-bunny/stanford-bunny.obj",
    ];
    for (model, path) in real_models(&models) {
        let scene = Scene::load(&path).unwrap();
        let index = index_of(&scene, 4, 128.0);
        let shares = check(&index, &segments(&scene, 100_000, 11), model);
        println!("{model}: occluded shares {shares:?}");
    }
}

/// Batches of every size around the engine's thresholds (the per-segment
/// path below a few hundred, a chunk per thread, several chunks) answer
/// alike, on one thread and on two.
#[test]
fn every_batch_size_answers_alike() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/5trees.glb");
    let scene = Scene::load(&path).unwrap();
    let index = index_of(&scene, 8, 128.0);
    let all = segments(&scene, 200_000, 3);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        for n in [0, 1, 2, 255, 256, 257, 4095, 4097, 65_535, 65_537, 200_000] {
            let segments = &all[all.len() - n..];
            pool.install(|| check(&index, segments, &format!("{n} on {threads} threads")));
        }
    }
}
