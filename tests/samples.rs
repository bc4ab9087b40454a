//! The procedural sample scenes: stable bytes, sizes, valid glTF, known answers.

use std::path::PathBuf;

use glam::{DVec3, Vec3};
use qvis::scene::samples::{
    SAMPLE_NAMES, glb_from_triangles, known_segments, sample_glb, sample_triangles, write_all,
};
use qvis::scene::{LoadStats, Scene};

/// Expected triangle count and allowed relative deviation of each sample.
const COUNTS: &[(&str, usize, f64)] = &[
    ("pinetree", 7_800, 0.03),
    ("5trees", 26_000, 0.03),
    ("ground_box", 14, 0.0),
    ("thin_walls", 60, 0.0),
    ("closed_box", 12, 0.0),
];

fn triangles(name: &str) -> Vec<[Vec3; 3]> {
    sample_triangles(name).unwrap_or_else(|| panic!("{name} is a listed sample"))
}

fn world_f64(triangles: &[[Vec3; 3]]) -> Vec<[DVec3; 3]> {
    triangles.iter().map(|t| t.map(Vec3::as_dvec3)).collect()
}

fn committed(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(format!("{name}.glb"))
}

#[test]
fn committed_files_match_the_generator() {
    for name in SAMPLE_NAMES {
        let path = committed(name);
        let on_disk = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e}; regenerate with `cargo run --release -- samples`",
                path.display()
            )
        });
        assert!(
            sample_glb(name).unwrap() == on_disk,
            "{} differs from what the generator makes now; if the change is intended, \
             regenerate with `cargo run --release -- samples` and commit scenes/",
            path.display()
        );
    }
}

#[test]
fn generation_is_repeatable_and_write_all_writes_every_sample() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("samples");
    let written = write_all(&dir).unwrap();
    assert_eq!(written.len(), SAMPLE_NAMES.len());
    for (name, path) in SAMPLE_NAMES.iter().zip(&written) {
        assert_eq!(path, &dir.join(format!("{name}.glb")));
        assert!(
            std::fs::read(path).unwrap() == sample_glb(name).unwrap(),
            "{name}"
        );
    }
}

#[test]
fn every_name_is_listed_once_and_unknown_names_are_none() {
    for (i, name) in SAMPLE_NAMES.iter().enumerate() {
        assert!(!SAMPLE_NAMES[..i].contains(name), "{name} listed twice");
        assert!(
            COUNTS.iter().any(|(n, ..)| n == name),
            "{name} has no expected count"
        );
    }
    assert_eq!(COUNTS.len(), SAMPLE_NAMES.len());
    assert!(sample_triangles("no such sample").is_none());
    assert!(sample_glb("no such sample").is_none());
    assert!(known_segments("no such sample").is_empty());
}

#[test]
fn triangle_counts_are_as_stated() {
    for &(name, expected, tolerance) in COUNTS {
        let count = triangles(name).len();
        let deviation = (count as f64 - expected as f64).abs() / expected as f64;
        assert!(
            deviation <= tolerance,
            "{name}: {count} triangles, expected {expected} ± {:.0}%",
            tolerance * 100.0
        );
    }
}

#[test]
fn no_triangle_is_degenerate_or_dropped_by_the_scene() {
    for name in SAMPLE_NAMES {
        let world = triangles(name);
        let scene = Scene::from_world(*name, &world_f64(&world), LoadStats::default());
        assert_eq!(scene.stats.dropped_degenerate, 0, "{name}");
        assert_eq!(scene.stats.dropped_non_finite, 0, "{name}");
        assert_eq!(scene.triangles.len(), world.len(), "{name}");
    }
}

#[test]
fn trees_have_human_sizes() {
    let pine = Scene::from_world(
        "pinetree",
        &world_f64(&triangles("pinetree")),
        LoadStats::default(),
    );
    let size = pine.world_bounds().size();
    assert!((7.9..=8.1).contains(&size.y), "pine height {}", size.y);
    assert!((3.0..=7.0).contains(&size.x), "pine width {}", size.x);
    let five = Scene::from_world(
        "5trees",
        &world_f64(&triangles("5trees")),
        LoadStats::default(),
    );
    let bounds = five.world_bounds();
    assert_eq!(bounds.min, DVec3::new(-20.0, 0.0, -20.0));
    assert!(
        (9.0..=11.0).contains(&bounds.max.y),
        "tallest tree {}",
        bounds.max.y
    );
}

#[test]
fn glb_reads_back_through_the_gltf_crate_as_the_same_triangles() {
    for name in SAMPLE_NAMES {
        let expected = triangles(name);
        let glb = glb_from_triangles(&expected);
        assert_eq!(glb.len() % 4, 0, "{name}: glb length is not 4-aligned");
        let gltf = gltf::Gltf::from_slice(&glb).unwrap_or_else(|e| panic!("{name}: {e}"));
        let blob = gltf.blob.as_deref().expect("a BIN chunk");
        let scene = gltf.default_scene().expect("a default scene");
        let node = scene.nodes().next().expect("one node");
        let mesh = node.mesh().expect("a mesh on the node");
        let primitive = mesh.primitives().next().expect("one primitive");
        assert_eq!(primitive.mode(), gltf::mesh::Mode::Triangles);
        let bounds = primitive.bounding_box();
        let reader = primitive.reader(|_| Some(blob));
        let positions: Vec<Vec3> = reader.read_positions().unwrap().map(Vec3::from).collect();
        let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
        let read: Vec<[Vec3; 3]> = indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]].map(|i| positions[i as usize]))
            .collect();
        assert!(
            read == expected,
            "{name}: triangles differ after a glb round trip"
        );
        let min = positions.iter().copied().fold(Vec3::INFINITY, Vec3::min);
        let max = positions
            .iter()
            .copied()
            .fold(Vec3::NEG_INFINITY, Vec3::max);
        assert_eq!(
            (bounds.min, bounds.max),
            (min.to_array(), max.to_array()),
            "{name}"
        );
        assert_eq!(
            gltf.document.as_json().asset.generator.as_deref(),
            Some("qvis samples")
        );
    }
}

/// Does the segment `p → q` touch the triangle? Möller–Trumbore in f64 with
/// closed bounds, so a hit on an edge or vertex counts.
fn segment_hits(p: DVec3, q: DVec3, [a, b, c]: [DVec3; 3]) -> bool {
    let d = q - p;
    let (e1, e2) = (b - a, c - a);
    let h = d.cross(e2);
    let det = e1.dot(h);
    if det == 0.0 {
        return false;
    }
    let s = p - a;
    let u = s.dot(h) / det;
    let k = s.cross(e1);
    let v = d.dot(k) / det;
    let t = e2.dot(k) / det;
    u >= 0.0 && v >= 0.0 && u + v <= 1.0 && (0.0..=1.0).contains(&t)
}

#[test]
fn known_segments_have_the_stated_answers() {
    for name in SAMPLE_NAMES {
        let known = known_segments(name);
        assert!(known.len() >= 2, "{name}: too few known segments");
        assert!(known.iter().any(|k| k.blocked) && known.iter().any(|k| !k.blocked));
        let world = world_f64(&triangles(name));
        for k in known {
            let [p, q] = [k.from, k.to].map(|x| Vec3::from(x).as_dvec3());
            let hit = world.iter().any(|&tri| segment_hits(p, q, tri));
            assert_eq!(hit, k.blocked, "{name}: {k:?}");
        }
    }
}

#[test]
fn scene_load_reads_the_committed_files_as_generated() {
    for name in SAMPLE_NAMES {
        let path = committed(name);
        let loaded = Scene::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let generated =
            Scene::from_world(*name, &world_f64(&triangles(name)), LoadStats::default());
        assert_eq!(loaded.name, *name);
        assert_eq!(loaded.triangles.len(), generated.triangles.len(), "{name}");
        assert_eq!(loaded.content_hash, generated.content_hash, "{name}");
        assert_eq!(loaded.stats.mesh_instances, 1, "{name}");
        assert!(
            loaded.stats.warnings.is_empty(),
            "{name}: {:?}",
            loaded.stats.warnings
        );
    }
}
