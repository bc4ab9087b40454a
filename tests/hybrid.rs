//! Sure or unsure: certified answers equal the exact reference on every
//! workload and hard case; the engine classifies as the per-segment path
//! does; approximate answers are right for rays leaving or reaching
//! surfaces at every angle and length.

mod common;
use common::checkpoints::StopsAt;
use common::scenes::{answered_by_lines, real_models, sample, scene_of};

use glam::{DVec3, Vec3};
use qvis::direction::DirectionSet;
use qvis::encoding::{Codec, RunTiles};
use qvis::frame::FrameSizing;
use qvis::query::coarse::Pyramids;
use qvis::query::pencil::{self, Method, PencilAnswer, PencilError, PencilQuery};
use qvis::query::{
    Answerer, Cancelled, ClassCounts, DirectionMode, Hybrid, Index, LocalSegment, Mode, Never,
    NoProofs, Variant, per_segment,
};
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::slice::SliceRule;
use qvis::workload::{self, AreaLight, PencilEnds};

const MODES: [Mode; 2] = [Mode::Approximate, Mode::Certified];

/// The scene's proven index in run tiles: `r`² cells per cube face, voxels
/// of 1/`voxels` of the diagonal.
fn index_of(scene: &Scene, rule: SliceRule, r: u32, voxels: f64) -> Index<RunTiles> {
    let sizing = FrameSizing::VoxelSize(scene.local_bounds.diagonal() / voxels);
    let set = DirectionSet::new(r).unwrap();
    Index::build_proven(scene, set, sizing, rule).map_columns(RunTiles::build)
}

/// The workloads a renderer and the paper's test cast, `n` of each.
fn workloads(scene: &Scene, n: usize) -> Vec<(&'static str, Vec<LocalSegment>)> {
    let bounds = &scene.local_bounds;
    let light = AreaLight::above(bounds);
    vec![
        ("uniform", workload::uniform_in_box(bounds, n, 1)),
        ("long", workload::long_across(bounds, n, 2)),
        ("shadow", workload::shadow(&scene.triangles, &light, n, 3)),
        (
            "shadow, reversed",
            reversed(workload::shadow(&scene.triangles, &light, n, 4)),
        ),
        (
            "ambient occlusion",
            workload::ambient_occlusion(&scene.triangles, bounds, n, 5),
        ),
    ]
}

fn reversed(segments: Vec<LocalSegment>) -> Vec<LocalSegment> {
    segments
        .into_iter()
        .map(|s| LocalSegment { p0: s.p1, p1: s.p0 })
        .collect()
}

/// Answers of `mode` against the reference: the number that differ, and the classes.
fn differences(
    index: &Index<RunTiles>,
    reference: &Reference,
    mode: Mode,
    segments: &[LocalSegment],
) -> (usize, ClassCounts) {
    let hybrid = Hybrid::new(index, reference, mode, 3.0).unwrap();
    let got = hybrid.answer_batch(segments);
    let exact = reference.answer_batch(segments);
    let differ = got
        .occluded
        .iter()
        .zip(&exact.occluded)
        .filter(|(g, e)| g != e)
        .count();
    (
        differ,
        got.classes.expect("a hybrid batch counts its classes"),
    )
}

/// Certified answers equal the reference on every sample scene and
/// workload, with either slicing rule's guess columns.
#[test]
fn certified_answers_equal_the_reference_on_sample_scenes() {
    for name in [
        "5trees",
        "pinetree",
        "thin_walls",
        "closed_box",
        "ground_box",
    ] {
        let scene = sample(name);
        let reference = Reference::new(&scene);
        for rule in [SliceRule::Sampled, SliceRule::Conservative] {
            let index = index_of(&scene, rule, 6, 128.0);
            for (what, segments) in workloads(&scene, 50_000) {
                let (differ, classes) = differences(&index, &reference, Mode::Certified, &segments);
                println!("{name}, {rule:?}, {what}: {classes:?}");
                assert_eq!(
                    differ, 0,
                    "{name}, {rule:?}, {what}: certified answers differ"
                );
                assert_eq!(classes.total(), segments.len() as u64);
            }
        }
    }
}

/// The real scenes, where present: certified equals the reference on
/// random and surface-start segments at a coarse grid.
#[test]
fn certified_answers_equal_the_reference_on_real_scenes() {
    let models = ["fern-02/fern_02.glb", "medieval-fence/fence.glb"];
    for (model, path) in real_models(&models) {
        let scene = Scene::load(&path).unwrap();
        let reference = Reference::new(&scene);
        let index = index_of(&scene, SliceRule::Sampled, 4, 128.0);
        for (what, segments) in workloads(&scene, 20_000) {
            let (differ, classes) = differences(&index, &reference, Mode::Certified, &segments);
            println!("{model}, {what}: {classes:?}");
            assert_eq!(differ, 0, "{model}, {what}: certified answers differ");
        }
    }
}

/// The engine's batches (answers and class counts) equal the per-segment
/// path in both modes, on one thread and on two.
#[test]
fn the_engine_answers_and_classifies_as_the_per_segment_path() {
    let scene = sample("5trees");
    let reference = Reference::new(&scene);
    let index = index_of(&scene, SliceRule::Sampled, 6, 128.0);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        for mode in MODES {
            let hybrid = Hybrid::new(&index, &reference, mode, 3.0).unwrap();
            for (what, segments) in workloads(&scene, 30_000) {
                let got = pool.install(|| hybrid.answer_batch(&segments));
                let Ok(expected) = per_segment(&hybrid, &segments, &Never);
                assert_eq!(got.occluded, expected.occluded, "{mode:?}, {what}");
                let flags: Vec<_> = segments.iter().map(|s| hybrid.flags(s)).collect();
                assert_eq!(
                    got.classes,
                    Some(ClassCounts::of(&flags)),
                    "{mode:?}, {what}"
                );
            }
        }
    }
}

/// A unit quad at height `y`, two triangles wound upward, `scale` wide.
fn quad(y: f32, scale: f32) -> [[Vec3; 3]; 2] {
    let [a, b, c, d] = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
        .map(|[x, z]| Vec3::new(x * scale, y, z * scale));
    [[a, c, b], [a, d, c]]
}

/// Rays leaving a point at every elevation from 0.25° to 89.75° and
/// azimuth, `length` long.
fn fan(origin: DVec3, up: DVec3, length: f64) -> Vec<LocalSegment> {
    let (u, v) = qvis::direction::orthonormal_basis(up);
    let mut rays = Vec::new();
    for e in 0..360 {
        let elevation = (0.25 + 0.25 * f64::from(e)).to_radians();
        for a in 0..24 {
            let azimuth = f64::from(a) * std::f64::consts::TAU / 24.0 + 0.1;
            let d =
                up * elevation.sin() + (u * azimuth.cos() + v * azimuth.sin()) * elevation.cos();
            rays.push(LocalSegment {
                p0: origin,
                p1: origin + d * length,
            });
        }
    }
    rays
}

/// Both modes against the reference on `segments`: certified answers all
/// equal, approximate ones wrong on at most `approximate` of them. Returns
/// the certified walk's classes.
fn check_modes(
    scene: &Scene,
    segments: &[LocalSegment],
    what: &str,
    approximate: f64,
) -> ClassCounts {
    let reference = Reference::new(scene);
    let index = index_of(scene, SliceRule::Sampled, 6, 128.0);
    let mut counts = ClassCounts::default();
    for mode in MODES {
        let (differ, classes) = differences(&index, &reference, mode, segments);
        if mode == Mode::Certified {
            counts = classes;
        }
        let share = differ as f64 / segments.len() as f64;
        println!("{what}, {mode:?}: {:.4}% wrong, {classes:?}", 100.0 * share);
        let bound = if mode == Mode::Certified {
            0.0
        } else {
            approximate
        };
        assert!(
            share <= bound,
            "{what}, {mode:?}: {differ} wrong, {classes:?}"
        );
    }
    counts
}

/// Rays from three points of a plane at every angle, short (ambient
/// occlusion) and long.
fn plane_fans(scene: &Scene) -> Vec<LocalSegment> {
    let mut rays = Vec::new();
    for (x, z) in [(0.05, 0.02), (-0.61, 0.37), (0.83, -0.77)] {
        let p0 = DVec3::new(x, 0.0, z) - scene.origin;
        for length in [0.02, 0.1, 3.0] {
            rays.extend(fan(p0, DVec3::Y, length));
        }
    }
    rays
}

/// Rays leaving a ground plane and ending on it, at every angle and
/// length: certified right, approximate right but for a few rays within a
/// voxel of the plane for most of their length (the stretch touched from
/// the plane goes to the reference until a clear run of pixels, and a
/// grazing ray's pixels flicker); under a lid that blocks some, approximate
/// errs also where the rays meet the lid.
#[test]
fn rays_leaving_a_plane_are_right_at_every_angle_and_length() {
    let plane = scene_of(&quad(0.0, 1.0));
    let rays = plane_fans(&plane);
    let classes = check_modes(&plane, &rays, "rays leaving a plane", 0.002);
    // What a ray touches from the plane on is cast exactly, through its
    // first clear pixel: all but the long rays that graze the plane for
    // most of their length are free but for their ends (of the long third,
    // the others too short for a middle, 14.6% were unsure before, 1.0%
    // now).
    let long = rays.len() / 3;
    assert!(classes.unsure as f64 <= 0.02 * long as f64, "{classes:?}");
    check_modes(&plane, &reversed(rays), "rays ending on a plane", 0.002);
    let mut triangles = quad(0.0, 1.0).to_vec();
    triangles.extend(quad(0.3, 0.4));
    let lidded = scene_of(&triangles);
    let rays = plane_fans(&lidded);
    check_modes(&lidded, &rays, "rays leaving a plane under a lid", 0.01);
}

/// Rays off a plane 14 voxel edges long, at 3°–30°: each crosses one or
/// two pixels, whose columns hold the plane's voxels into the middle, so
/// often no pixel is clear; the clear voxels above the plane's split them
/// (13.7% were unsure with pixels alone, 3.1% now: the lowest stay within
/// the plane's voxels all along their middle).
#[test]
fn short_rays_off_a_plane_are_split_by_their_clear_voxels() {
    let plane = scene_of(&quad(0.0, 1.0));
    let edge = plane.local_bounds.diagonal() / 128.0;
    let rays: Vec<LocalSegment> = plane_fans(&plane)
        .chunks(3 * 360 * 24)
        .flat_map(|fans| &fans[..360 * 24]) // the shortest fan of each point
        .map(|ray| {
            let d = (ray.p1 - ray.p0).normalize();
            LocalSegment {
                p0: ray.p0,
                p1: ray.p0 + d * 14.0 * edge,
            }
        })
        .filter(|ray| {
            let rise = (ray.p1 - ray.p0).normalize().y;
            (3f64.to_radians().sin()..30f64.to_radians().sin()).contains(&rise)
        })
        .collect();
    let classes = check_modes(&plane, &rays, "short rays off a plane", 0.002);
    assert!(
        classes.unsure as f64 <= 0.04 * rays.len() as f64,
        "{classes:?}"
    );
}

/// Rays that pass through a wall within their second end zone: the wall's
/// voxels reach back into the middle, and behind them only end zone is
/// clear, so the wall belongs to the second end's cast: free but for the
/// ends and occluded, none unsure (all were before clear stretches within
/// an end zone stopped counting).
#[test]
fn a_wall_within_an_end_zone_is_cast_with_it() {
    let wall = quad(0.0, 1.0).map(|t| t.map(|p| Vec3::new(p.y, p.x, p.z)));
    let mut triangles = wall.to_vec();
    triangles.extend(quad(-0.5, 0.05)); // gives the bounds their width
    let scene = scene_of(&triangles);
    let o = scene.origin;
    let edge = scene.local_bounds.diagonal() / 128.0;
    let length = 20.0 * edge;
    let rays: Vec<LocalSegment> = (0..4000)
        .map(|k| {
            let f = |m: u32| f64::from((k * m) % 997) / 997.0;
            let d = DVec3::new(1.0, 0.3 * f(7) - 0.15, 0.3 * f(13) - 0.15).normalize();
            let hit = DVec3::new(0.0, 1.4 * f(31) - 0.7, 1.4 * f(17) - 0.7);
            // The wall is crossed 86% of the way along, in the end zone
            // (the last 15%), its voxels reaching back into the middle.
            let p0 = hit - d * 0.86 * length;
            LocalSegment {
                p0: p0 - o,
                p1: p0 + d * length - o,
            }
        })
        .collect();
    let classes = check_modes(&scene, &rays, "rays through a wall in an end zone", 0.0);
    assert_eq!(classes.unsure, 0, "{classes:?}");
}

/// An icosphere of radius 1, subdivided `levels` times, wound outward.
fn sphere(levels: u32) -> Vec<[Vec3; 3]> {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let v = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .map(|p| Vec3::from_array(p).normalize());
    let faces = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let mut triangles: Vec<[Vec3; 3]> = faces.iter().map(|f| f.map(|i| v[i])).collect();
    for _ in 0..levels {
        triangles = triangles
            .iter()
            .flat_map(|&[a, b, c]| {
                let [ab, bc, ca] = [(a + b), (b + c), (c + a)].map(Vec3::normalize);
                [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]
            })
            .collect();
    }
    triangles
}

/// Rays leaving a sphere's triangles at every angle to their normal, short
/// and long, and rays ending on it: certified right, approximate as on the plane.
#[test]
fn rays_leaving_a_sphere_are_right_at_every_angle_and_length() {
    let triangles = sphere(3);
    let scene = scene_of(&triangles);
    let mut rays = Vec::new();
    for tri in triangles.iter().step_by(97) {
        let [a, b, c] = tri.map(|p| p.as_dvec3() - scene.origin);
        let p0 = (a * 0.2 + b * 0.3 + c * 0.5).as_vec3().as_dvec3();
        let normal = (b - a).cross(c - a).normalize();
        for length in [0.05, 4.0] {
            rays.extend(fan(p0, normal, length).into_iter().step_by(7));
        }
    }
    check_modes(&scene, &rays, "rays leaving a sphere", 0.002);
    check_modes(&scene, &reversed(rays), "rays ending on a sphere", 0.002);
}

/// Segments across a wall's shared diagonal: right in both modes. Along an
/// edge-on wall (in its plane, and a hair or a third of a voxel off it) and
/// grazing a wall's top edge, closer than a voxel can tell: certified right,
/// approximate a guess (printed).
#[test]
fn shared_edges_and_edge_on_walls_are_right() {
    // A wall in the plane x = 0 (two triangles sharing the diagonal y = z),
    // and an edge-on wall in the plane z = 0.5 seen along it.
    let wall = quad(0.0, 1.0).map(|t| t.map(|p| Vec3::new(p.y, p.x, p.z)));
    let edge_on = quad(0.0, 0.5).map(|t| t.map(|p| Vec3::new(p.x + 2.0, p.z, 0.5 + p.y)));
    let triangles: Vec<_> = wall.into_iter().chain(edge_on).collect();
    let scene = scene_of(&triangles);
    let o = scene.origin;
    let (mut across, mut unresolvable) = (Vec::new(), Vec::new());
    for k in 0..2000 {
        let s = f64::from(k) / 2000.0 * 1.8 - 0.9;
        let tilt = f64::from(k % 13) * 0.01;
        across.push(LocalSegment {
            p0: DVec3::new(-1.0, s, s + tilt) - o,
            p1: DVec3::new(1.0, s - tilt, s) - o,
        });
        for dz in [0.0, 1e-4, 0.01] {
            unresolvable.push(LocalSegment {
                p0: DVec3::new(1.2, s * 0.5, 0.5 + dz) - o,
                p1: DVec3::new(2.8, s * 0.4, 0.5 + dz) - o,
            });
        }
        unresolvable.push(LocalSegment {
            p0: DVec3::new(-1.0, 1.0 + tilt * 0.1, s) - o,
            p1: DVec3::new(1.0, 1.0 - tilt * 0.1, s) - o,
        });
    }
    check_modes(&scene, &across, "across a shared diagonal", 0.0);
    check_modes(&scene, &unresolvable, "edge-on and grazing an edge", 1.0);
}

/// Segments through a layer of dust — disconnected triangles a tenth of a
/// voxel wide, half a voxel apart, so every pixel there is touched and none
/// is proven — to a wall behind it: the certified walk goes on past the
/// dust and proves nearly all of them occluded by the wall (a walk that
/// stopped at the first touched pixel proved none), equal to the reference.
#[test]
fn a_certified_walk_proves_an_occluder_behind_touched_pixels() {
    let voxel = 2.0 * 2f32.sqrt() / 128.0; // about the diagonal's 1/128
    let mut triangles = quad(0.3, 1.0).to_vec();
    for a in -40..=40 {
        for b in -40..=40 {
            let (x, z) = (a as f32 * voxel / 2.0, b as f32 * voxel / 2.0);
            let p = Vec3::new(x, -0.3, z);
            let w = voxel / 10.0;
            triangles.push([p, p + Vec3::new(0.0, 0.0, w), p + Vec3::new(w, 0.0, 0.0)]);
        }
    }
    let scene = scene_of(&triangles);
    let o = scene.origin;
    let segments: Vec<LocalSegment> = (0..2000)
        .map(|k| {
            let f = |m: u32| f64::from((k * m) % 1000) / 1000.0 - 0.5;
            // Off the wall's diagonal and the dust's vertices, where the
            // reference's non-watertight triangle test can miss.
            let (x, z) = (0.6 * f(7) + 1.3e-3, 0.6 * f(13) - 2.9e-3);
            let tilt = DVec3::new(0.05 * f(17), 0.0, 0.05 * f(29));
            LocalSegment {
                p0: DVec3::new(x, -0.7, z) - o,
                p1: DVec3::new(x, 0.7, z) + tilt - o,
            }
        })
        .collect();
    let reference = Reference::new(&scene);
    let index = index_of(&scene, SliceRule::Sampled, 6, 128.0);
    let (differ, classes) = differences(&index, &reference, Mode::Certified, &segments);
    println!("through dust to a wall: {classes:?}");
    assert_eq!(differ, 0, "{classes:?}");
    let most = 0.95 * segments.len() as f64;
    assert!(classes.occluded as f64 >= most, "{classes:?}");
    // The dust is touched between clear pixels: stopped short of the
    // wall, the same segments are unsure.
    let stopped: Vec<LocalSegment> = (segments.iter())
        .map(|s| LocalSegment {
            p0: s.p0,
            p1: s.p0 + (s.p1 - s.p0) * 0.5,
        })
        .collect();
    let (differ, classes) = differences(&index, &reference, Mode::Certified, &stopped);
    println!("through dust, stopped short of the wall: {classes:?}");
    assert_eq!(differ, 0, "{classes:?}");
    assert!(classes.unsure as f64 >= most, "{classes:?}");
}

/// Segments straight down (and up) through a floor that lies on the
/// frame's box (odd r: the axes are directions, and the box is tight in
/// depth), so each walk leaves (enters) the box touched and the floor's hit
/// sits exactly where the clear part outside begins (ends): certified
/// answers equal the reference.
#[test]
fn rays_through_a_floor_on_the_frames_box_are_right() {
    let mut triangles = quad(0.0, 1.0).to_vec();
    let post = quad(1.0, 0.1).map(|t| t.map(|p| p + Vec3::new(0.85, 0.0, 0.85)));
    triangles.extend(post); // gives the bounds their height
    let scene = scene_of(&triangles);
    let o = scene.origin;
    let segments: Vec<LocalSegment> = (0..4000)
        .map(|k| {
            let f = |m: u32| f64::from((k * m) % 997) / 997.0;
            let (x, z, h) = (-0.7 + 1.2 * f(7), -0.7 + 1.2 * f(13), 0.05 + 0.9 * f(31));
            LocalSegment {
                p0: DVec3::new(x, h, z) - o,
                p1: DVec3::new(x, -0.5, z) - o,
            }
        })
        .collect();
    let reference = Reference::new(&scene);
    let index = index_of(&scene, SliceRule::Sampled, 5, 128.0);
    for (what, segments) in [("down", segments.clone()), ("up", reversed(segments))] {
        let (differ, classes) = differences(&index, &reference, Mode::Certified, &segments);
        println!("through a floor on the box, {what}: {classes:?}");
        assert_eq!(differ, 0, "{what}: {classes:?}");
    }
}

/// An index without proofs answers no mode, with a message saying to rebuild.
#[test]
fn an_index_without_proofs_refuses_modes() {
    let scene = sample("closed_box");
    let reference = Reference::new(&scene);
    let set = DirectionSet::new(3).unwrap();
    let sizing = FrameSizing::default_for(&scene);
    let index =
        Index::build_with(&scene, set, sizing, SliceRule::Sampled).map_columns(RunTiles::build);
    let refused = Hybrid::new(&index, &reference, Mode::Certified, 3.0).err();
    assert_eq!(refused, Some(NoProofs));
    assert!(NoProofs.to_string().contains("rebuild"));
}

/// Pencils from lit surface points and disks of `scene` to the light under
/// its top, `n` of each, in `mode` (`None`: the columns alone).
fn lit_pencils(scene: &Scene, n: usize, mode: Option<Mode>) -> Vec<PencilQuery> {
    let ends = [PencilEnds::Point, PencilEnds::Area];
    common::scenes::lit_pencils(scene, &ends, n, 7, mode)
}

/// A sample scene with its proven index (sampled slicing), reference and pyramids.
fn pencil_setting(
    name: &str,
    r: u32,
    voxels: f64,
) -> (Scene, Index<RunTiles>, Reference, Pyramids) {
    let scene = sample(name);
    let index = index_of(&scene, SliceRule::Sampled, r, voxels);
    let reference = Reference::new(&scene);
    let pyramids = Pyramids::build(&index);
    (scene, index, reference, pyramids)
}

/// The exact reference's answers to `n` of [`lit_pencils`] from each end.
fn exact_lit_pencils(
    scene: &Scene,
    index: &Index<RunTiles>,
    reference: &Reference,
    n: usize,
) -> Vec<PencilAnswer> {
    let queries = lit_pencils(scene, n, None);
    let answers = pencil::answer_all(&queries, index.origin, |_| pencil::exact(reference));
    answers.into_iter().map(Result::unwrap).collect()
}

/// Mean |visibility − exact visibility| over pencils.
fn mean_error(answers: &[PencilAnswer], exact: &[PencilAnswer]) -> f64 {
    let sum: f64 = (answers.iter().zip(exact))
        .map(|(a, e)| (a.visibility - e.visibility).abs())
        .sum();
    sum / answers.len() as f64
}

/// 5trees' pencil setting (r = 6, 128 voxels), built once for the
/// tests that share it.
fn five_trees_setting() -> &'static (Scene, Index<RunTiles>, Reference, Pyramids) {
    static SETTING: std::sync::OnceLock<(Scene, Index<RunTiles>, Reference, Pyramids)> =
        std::sync::OnceLock::new();
    SETTING.get_or_init(|| pencil_setting("5trees", 6, 128.0))
}

/// 150 of 5trees' lit pencils answered by `method`, in `mode` or from the columns.
fn five_trees_lit_answers(method: Method, mode: Option<Mode>) -> Vec<PencilAnswer> {
    let (scene, index, reference, pyramids) = five_trees_setting();
    let mut queries = lit_pencils(scene, 150, mode);
    queries.iter_mut().for_each(|q| q.method = Some(method));
    let answers = pencil::approximate_all(index, pyramids, Some(reference), &queries, 3.0);
    answers.into_iter().map(Result::unwrap).collect()
}

/// Pencils sampled in a mode (answered one at a time, each sample in the
/// mode) stop inside a call when cancelled, not only before it.
#[test]
fn a_cancelled_call_of_pencils_in_a_mode_stops_inside_it() {
    let (scene, index, reference, pyramids) = five_trees_setting();
    let mut queries = lit_pencils(scene, 32, Some(Mode::Approximate));
    queries.iter_mut().for_each(|q| q.samples = Some(4096));
    let stops = StopsAt::new(3);
    let run =
        pencil::approximate_all_until(index, pyramids, Some(reference), &queries, 3.0, &stops);
    assert_eq!(run, Err(Cancelled));
    // A whole run checks hundreds of times (before every pencil, and every
    // 1,024 samples of each replicate: 9 a pencil here); stopping leaves
    // at most a few checks in flight.
    let checks = stops.checks();
    assert!((3..20).contains(&checks), "{checks} checks");
}

/// Certified pencils are the exact reference's on the same samples, to the
/// last bit (every sample's answer is), with no discretization term; in
/// approximate mode they are nearer to it than the columns alone (whose
/// trimmed ends free rays that leave a surface through its neighbours).
#[test]
fn pencils_in_a_mode_are_answered_as_their_samples_are() {
    let (scene, index, reference, pyramids) = five_trees_setting();
    let answer = |mode| {
        let queries = lit_pencils(scene, 150, mode);
        let answers = pencil::approximate_all(index, pyramids, Some(reference), &queries, 3.0);
        answers.into_iter().map(Result::unwrap).collect::<Vec<_>>()
    };
    let exact = exact_lit_pencils(scene, index, reference, 150);
    for (certified, exact) in answer(Some(Mode::Certified)).iter().zip(&exact) {
        assert_eq!(certified.visibility, exact.visibility);
        assert_eq!(
            (certified.std_error, certified.ci95),
            (exact.std_error, exact.ci95)
        );
        assert_eq!(certified.discretization, 0.0);
        let classes = certified.classes.expect("class counts in a mode");
        assert_eq!(classes.total(), u64::from(certified.segments));
    }
    let error = |answers: &[PencilAnswer]| mean_error(answers, &exact);
    let (approximate, columns) = (answer(Some(Mode::Approximate)), answer(None));
    assert!(columns.iter().all(|a| a.classes.is_none()));
    let unsure: u64 = approximate.iter().map(|a| a.classes.unwrap().unsure).sum();
    assert!(unsure > 0, "some samples are unsure");
    let (approximate_error, columns_error) = (error(&approximate), error(&columns));
    assert!(
        approximate_error < 0.015 && approximate_error < columns_error,
        "mean |error|: approximate {approximate_error}, columns alone {columns_error}"
    );
}

/// Snapped lines in approximate mode are each answered as a segment is in
/// that mode (proven, ends exact): where they agree they answer the pencil
/// and report their classes; the pencils they leave are sampled in the
/// mode. Their ends exact, they are nearer the exact reference than
/// snapped lines from the columns alone.
#[test]
fn snapped_pencils_in_approximate_mode_answer_by_lines_with_exact_ends() {
    let (scene, index, reference, _) = five_trees_setting();
    let answer = |mode| five_trees_lit_answers(Method::Snapped, mode);
    let exact = exact_lit_pencils(scene, index, reference, 150);
    let approximate = answer(Some(Mode::Approximate));
    let by_lines = answered_by_lines(&approximate);
    assert!(
        by_lines * 5 > approximate.len(),
        "{by_lines} of {} pencils answered by their lines",
        approximate.len()
    );
    for a in &approximate {
        let classes = a.classes.expect("class counts in a mode");
        assert_eq!(classes.total(), u64::from(a.segments), "{a:?}");
    }
    // Pencils whose lines differ are sampled in the mode (all 64 of
    // `lit_pencils`' samples), and say so.
    let sampled_after_lines: Vec<&PencilAnswer> = (approximate.iter())
        .filter(|a| a.coarse.is_some_and(|c| c.confidence == 0.0))
        .collect();
    assert!(!sampled_after_lines.is_empty());
    for a in sampled_after_lines {
        let report = a.coarse.unwrap();
        assert_eq!(report.levels, 1, "{a:?}");
        assert_eq!(a.segments, 64, "{a:?}");
    }
    let error = |answers: &[PencilAnswer]| mean_error(answers, &exact);
    let (approximate_error, columns_error) = (error(&approximate), error(&answer(None)));
    assert!(
        approximate_error < 0.02 && approximate_error < columns_error,
        "mean |error| of snapped pencils: approximate {approximate_error}, columns alone {columns_error}"
    );
}

/// Coarse pencils in approximate mode answer their leaves' segments in it
/// (proven, ends exact) and count their classes; the coarse rays decide
/// the same sub-pencils as from the columns alone. Their leaves' ends
/// exact, they are nearer the exact reference than coarse pencils from the
/// columns.
#[test]
fn coarse_pencils_in_approximate_mode_answer_their_leaves_in_it() {
    let (scene, index, reference, _) = five_trees_setting();
    let answer = |mode| five_trees_lit_answers(Method::Coarse, mode);
    let (approximate, columns) = (answer(Some(Mode::Approximate)), answer(None));
    for (a, c) in approximate.iter().zip(&columns) {
        let classes = a.classes.expect("class counts in a mode");
        assert_eq!(classes.total(), u64::from(a.segments), "{a:?}");
        assert_eq!((a.coarse, a.segments), (c.coarse, c.segments), "{a:?}");
        assert_eq!(c.classes, None);
    }
    let leaves: u64 = approximate.iter().map(|a| u64::from(a.segments)).sum();
    let guessed: u64 = approximate.iter().map(|a| a.classes.unwrap().unsure).sum();
    assert!(
        leaves > 1000 && guessed < leaves,
        "{guessed} of {leaves} guessed"
    );
    let exact = exact_lit_pencils(scene, index, reference, 150);
    let error = |answers: &[PencilAnswer]| mean_error(answers, &exact);
    let (approximate_error, columns_error) = (error(&approximate), error(&columns));
    // 0.0234 against 0.0274: the coarse rays' verdicts, from the guess
    // columns, keep most of the error.
    assert!(
        approximate_error < columns_error,
        "mean |error| of coarse pencils: approximate {approximate_error}, columns alone {columns_error}"
    );
}

/// One batch of pencils of every kind the samplers share out (snapped or
/// sampled, from the columns in either variant or in a mode, or by coarse
/// rays) answers each as it is answered alone.
#[test]
fn a_mixed_batch_of_pencils_answers_each_as_alone() {
    let (scene, index, reference, pyramids) = five_trees_setting();
    let kinds = [
        (Method::Samples, None, None),
        (Method::Samples, Some(Mode::Approximate), None),
        (Method::Samples, Some(Mode::Certified), None),
        (Method::Snapped, None, None),
        (Method::Snapped, None, Some(Variant::Midpoint)),
        (Method::Snapped, Some(Mode::Approximate), None),
        (Method::Coarse, None, None),
        (Method::Coarse, Some(Mode::Approximate), None),
    ];
    let base = lit_pencils(scene, 16, None);
    let mixed: Vec<PencilQuery> = (base.iter().enumerate())
        .map(|(n, q)| {
            let (method, mode, variant) = kinds[n % kinds.len()];
            PencilQuery {
                method: Some(method),
                mode,
                variant,
                ..q.clone()
            }
        })
        .collect();
    let answer = |queries: &[PencilQuery]| {
        pencil::approximate_all(index, pyramids, Some(reference), queries, 3.0)
    };
    let together = answer(&mixed);
    let by_lines = answered_by_lines(together.iter().flatten());
    assert!(
        by_lines > 0,
        "some snapped pencil of the batch is answered by its lines"
    );
    for (q, got) in mixed.iter().zip(together) {
        let alone = answer(std::slice::from_ref(q)).remove(0).unwrap();
        let got = got.unwrap();
        let what = |a: &PencilAnswer| (a.visibility, a.segments, a.ci95, a.coarse, a.classes);
        assert_eq!(what(&got), what(&alone), "{q:?}");
    }
}

/// A mode answers samples of traced nearest-direction segments (and
/// approximate mode coarse rays' leaves): combined with anything else,
/// without the reference or without proofs, a pencil is refused with a
/// reason (the others in its batch are answered).
#[test]
fn pencils_in_a_mode_refuse_what_a_mode_cannot_answer() {
    let (scene, index, reference, pyramids) = pencil_setting("pinetree", 3, 64.0);
    let base = lit_pencils(&scene, 1, Some(Mode::Approximate)).remove(0);
    let queries = [
        base.clone(),
        PencilQuery {
            directions: DirectionMode::Interpolated,
            ..base.clone()
        },
        PencilQuery {
            method: Some(Method::Coarse),
            mode: Some(Mode::Certified),
            ..base.clone()
        },
        PencilQuery {
            variant: Some(Variant::Midpoint),
            ..base.clone()
        },
        PencilQuery {
            method: Some(Method::Coarse),
            ..base.clone()
        },
    ];
    let answers = pencil::approximate_all(&index, &pyramids, Some(&reference), &queries, 3.0);
    for accepted in [&answers[0], &answers[4]] {
        assert!(accepted.is_ok(), "{accepted:?}");
    }
    for (answer, what) in answers[1..4]
        .iter()
        .zip(["interpolated", "coarse", "midpoint"])
    {
        assert!(
            matches!(answer, Err(PencilError::Mode(why)) if why.contains(what)),
            "{what}: {answer:?}"
        );
    }
    let without_reference = pencil::approximate_all(&index, &pyramids, None, &queries[..1], 3.0);
    assert!(
        matches!(&without_reference[0], Err(PencilError::Mode(why)) if why.contains("reference"))
    );
    let mut unproven = index.map_columns(Clone::clone);
    unproven.proofs = None;
    let answers =
        pencil::approximate_all(&unproven, &pyramids, Some(&reference), &queries[..1], 3.0);
    assert!(matches!(&answers[0], Err(PencilError::Mode(why)) if why.contains("rebuild")));
}
