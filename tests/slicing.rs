//! Conservative slicing: the SAT triangle–box test against brute force, and
//! the CPU slicer against the SAT test, point sampling, and a known shell.

use glam::{DVec3, Vec3};
use proptest::prelude::*;
use qvis::direction::DirectionSet;
use qvis::frame::FrameSizing;
use qvis::frame::{Frame, FrameParams};
use qvis::query::{Index, LocalSegment, QueryOptions, Variant};
use qvis::scene::Scene;
use qvis::slice::{Occupancy, SliceRule, cpu, overlap::triangle_meets_box};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

mod common;
use common::scenes::scene_of;

/// Points on a triangle on a barycentric grid of `n` steps per edge.
fn samples(tri: &[DVec3; 3], n: usize) -> impl Iterator<Item = DVec3> + '_ {
    (0..=n).flat_map(move |i| {
        (0..=n - i).map(move |j| {
            let (a, b) = (i as f64 / n as f64, j as f64 / n as f64);
            tri[0] + (tri[1] - tri[0]) * a + (tri[2] - tri[0]) * b
        })
    })
}

fn inside(p: DVec3, lo: DVec3, hi: DVec3) -> bool {
    p.cmpge(lo).all() && p.cmple(hi).all()
}

fn coord() -> impl Strategy<Value = f64> {
    -2.0f64..2.0
}

fn point() -> impl Strategy<Value = DVec3> {
    (coord(), coord(), coord()).prop_map(|(x, y, z)| DVec3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// SAT says no ⇒ no sample lies in the box; SAT says yes ⇒ a sample lies
    /// within the sampling spacing of the box.
    #[test]
    fn sat_agrees_with_point_sampling(a in point(), b in point(), c in point()) {
        let tri = [a, b, c];
        let (lo, hi) = (DVec3::splat(-0.5), DVec3::splat(0.5));
        let n = 400;
        let spacing = (b - a).length().max((c - a).length()) / n as f64;
        let pad = DVec3::splat(spacing * 1.01);
        let meets = triangle_meets_box(&tri, lo, hi);
        if meets {
            prop_assert!(samples(&tri, n).any(|p| inside(p, lo - pad, hi + pad)));
        } else {
            prop_assert!(!samples(&tri, n).any(|p| inside(p, lo, hi)));
        }
    }
}

#[test]
fn sat_exact_cases() {
    let (lo, hi) = (DVec3::ZERO, DVec3::ONE);
    let v = DVec3::new;
    // Lying in a face plane, inside the face.
    assert!(triangle_meets_box(
        &[v(0.2, 0.2, 1.0), v(0.8, 0.2, 1.0), v(0.5, 0.8, 1.0)],
        lo,
        hi
    ));
    // In the plane of a face but just outside it.
    assert!(!triangle_meets_box(
        &[
            v(0.2, 0.2, 1.0 + 1e-9),
            v(0.8, 0.2, 1.0 + 1e-9),
            v(0.5, 0.8, 1.0 + 1e-9)
        ],
        lo,
        hi
    ));
    // Edge-on (zero thickness along y), cutting through the box.
    assert!(triangle_meets_box(
        &[v(-1.0, 0.5, -1.0), v(2.0, 0.5, -1.0), v(0.5, 0.5, 3.0)],
        lo,
        hi
    ));
    // Touching the corner (1, 1, 1) with a vertex.
    assert!(triangle_meets_box(
        &[v(1.0, 1.0, 1.0), v(2.0, 1.0, 1.0), v(2.0, 2.0, 3.0)],
        lo,
        hi
    ));
    // In the plane x + y + z = 3.001, just beyond the corner (1, 1, 1).
    assert!(!triangle_meets_box(
        &[v(1.5, 1.5, 0.001), v(1.5, 0.001, 1.5), v(0.001, 1.5, 1.5)],
        lo,
        hi
    ));
    // A huge triangle whose plane cuts the box though no vertex or edge is near.
    assert!(triangle_meets_box(
        &[
            v(-100.0, -100.0, 0.5),
            v(100.0, -100.0, 0.5),
            v(0.0, 100.0, 0.5)
        ],
        lo,
        hi
    ));
}

/// Voxel-coordinate triangles of `scene` in `frame`.
fn voxel_triangles(scene: &Scene, frame: &Frame) -> Vec<[DVec3; 3]> {
    scene
        .triangles
        .iter()
        .map(|t| t.map(|p| frame.to_voxel(p.as_dvec3())))
        .collect()
}

/// A scene of `tris` and its frame along `w`, unless `w` is too short to
/// name a direction or every triangle is degenerate.
fn random_frame(
    tris: &[[Vec3; 3]],
    w: (f64, f64, f64),
    params: FrameParams,
) -> Option<(Scene, Frame)> {
    let w = DVec3::new(w.0, w.1, w.2);
    let scene = scene_of(tris);
    if w.length() <= 0.1 || scene.triangles.is_empty() {
        return None;
    }
    let frame = Frame::new(&scene, w.normalize(), params);
    Some((scene, frame))
}

fn tri_strategy() -> impl Strategy<Value = [Vec3; 3]> {
    let p = (-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0).prop_map(|(x, y, z)| Vec3::new(x, y, z));
    [p.clone(), p.clone(), p]
}

fn soup(max: usize) -> impl Strategy<Value = Vec<[Vec3; 3]>> {
    prop::collection::vec(tri_strategy(), 1..max)
}

fn direction() -> impl Strategy<Value = (f64, f64, f64)> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
}

/// Every voxel the triangles' closed boxes meet (SAT) is occupied, and every
/// occupied voxel's box grown by twice the slicer's tolerance ε is met: the
/// slicer is the closed-box rule up to ε, robustly, so no rounding tie decides
/// a bit here.
fn slicer_matches_sat(tris: &[[Vec3; 3]], w: (f64, f64, f64)) -> Result<(), TestCaseError> {
    let params = FrameParams {
        resolution: 9,
        slices: 7,
    };
    let Some((scene, frame)) = random_frame(tris, w, params) else {
        return Ok(());
    };
    let grid = cpu::slice(&scene, &frame);
    let vt = voxel_triangles(&scene, &frame);
    let eps: Vec<f64> = vt.iter().map(|t| cpu::tolerance(t, &frame)).collect();
    for j in 0..frame.nv {
        for i in 0..frame.nu {
            for s in 0..frame.slices {
                let lo = DVec3::new(f64::from(i), f64::from(j), f64::from(s));
                let hi = lo + 1.0;
                let meets = vt.iter().any(|t| triangle_meets_box(t, lo, hi));
                let near = vt
                    .iter()
                    .zip(&eps)
                    .any(|(t, &e)| triangle_meets_box(t, lo - 2.0 * e, hi + 2.0 * e));
                let bit = grid.get(i, j, s);
                prop_assert!(
                    !meets || bit,
                    "voxel ({}, {}, {}) is met but empty",
                    i,
                    j,
                    s
                );
                prop_assert!(
                    !bit || near,
                    "voxel ({}, {}, {}) is occupied but missed",
                    i,
                    j,
                    s
                );
            }
        }
    }
    Ok(())
}

/// The cells `k` of a grid of `n` whose closed interval `[k, k+1]` holds `x`,
/// after clamping `x` to `[0, n]` (the frame holds the scene, so a point
/// outside it is off by rounding only).
fn cells_holding(x: f64, n: u32) -> std::ops::RangeInclusive<u32> {
    let top = f64::from(n);
    let x = x.clamp(0.0, top);
    let lo = (x.ceil() - 1.0).max(0.0) as u32;
    let hi = x.floor().min(top - 1.0) as u32;
    lo..=hi
}

/// The first point of a barycentric sampling of `n` steps per edge that some
/// voxel whose closed box holds it leaves empty, as a message.
fn lost_sample(scene: &Scene, frame: &Frame, grid: &Occupancy, n: usize) -> Option<String> {
    for tri in voxel_triangles(scene, frame) {
        for p in samples(&tri, n) {
            for s in cells_holding(p.z, frame.slices) {
                for j in cells_holding(p.y, frame.nv) {
                    for i in cells_holding(p.x, frame.nu) {
                        if !grid.get(i, j, s) {
                            return Some(format!("sample {p} in empty voxel ({i}, {j}, {s})"));
                        }
                    }
                }
            }
        }
    }
    None
}

/// Every voxel whose closed box holds a point of a dense sampling of a
/// triangle is occupied, boundaries included.
fn slicer_keeps_samples(tris: &[[Vec3; 3]], w: (f64, f64, f64)) -> Result<(), TestCaseError> {
    let params = FrameParams {
        resolution: 32,
        slices: 31,
    };
    let Some((scene, frame)) = random_frame(tris, w, params) else {
        return Ok(());
    };
    let grid = cpu::slice(&scene, &frame);
    match lost_sample(&scene, &frame, &grid, 60) {
        Some(message) => Err(TestCaseError::fail(message)),
        None => Ok(()),
    }
}

/// A sampled voxel holds a point of the triangle, so the conservative rule
/// occupies it too.
fn sampled_within_conservative(
    tris: &[[Vec3; 3]],
    w: (f64, f64, f64),
) -> Result<(), TestCaseError> {
    let params = FrameParams {
        resolution: 24,
        slices: 15,
    };
    let Some((scene, frame)) = random_frame(tris, w, params) else {
        return Ok(());
    };
    let sampled = cpu::slice_with(&scene, &frame, SliceRule::Sampled);
    let conservative = cpu::slice(&scene, &frame);
    let extra = sampled
        .words()
        .iter()
        .zip(conservative.words())
        .filter(|(s, c)| *s & !*c != 0)
        .count();
    prop_assert_eq!(extra, 0);
    Ok(())
}

/// Cases per property in the nightly run: 20 times the regular ones.
const NIGHTLY_CASES: u32 = 20 * 64;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn slicer_equals_sat_per_voxel(tris in soup(6), w in direction()) {
        slicer_matches_sat(&tris, w)?;
    }

    #[test]
    fn slicer_keeps_every_sampled_point(tris in soup(4), w in direction()) {
        slicer_keeps_samples(&tris, w)?;
    }

    #[test]
    fn sampled_voxels_are_conservative_voxels(tris in soup(6), w in direction()) {
        sampled_within_conservative(&tris, w)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(NIGHTLY_CASES))]

    /// Nightly: the three slicing properties above with 20 times the cases
    /// (`cargo test --release --test slicing nightly -- --ignored`).
    #[test]
    #[ignore = "nightly: 20x the cases of the slicing properties"]
    fn nightly_slicing_properties(tris in soup(6), w in direction()) {
        slicer_matches_sat(&tris, w)?;
        slicer_keeps_samples(&tris, w)?;
        sampled_within_conservative(&tris, w)?;
    }
}

/// Issue 11, proptest's minimal case: the edge from (19.79, 0, 31) to
/// (0.21, 32, 0) passes 2⁻⁵⁰ left of the pixel corner (10, 16), but its
/// computed midpoint is exactly (10, 16, 15.5), which voxel (10, 16, 15)'s
/// closed box holds; the slicer left that voxel empty.
#[test]
fn sample_on_a_pixel_corner_is_kept() {
    let tris = [[
        Vec3::new(0.22867264, 0.60115325, 0.88296235),
        Vec3::new(-0.30404854, 0.0, 0.75490296),
        Vec3::new(-0.3469978, -0.35809958, 0.49804166),
    ]];
    let w = (0.1649867767462984, 0.8246768668176561, -0.8746776853970999);
    let params = FrameParams {
        resolution: 32,
        slices: 31,
    };
    let (scene, frame) = random_frame(&tris, w, params).unwrap();
    let grid = cpu::slice(&scene, &frame);
    assert!(grid.get(10, 16, 15));
    assert_eq!(lost_sample(&scene, &frame, &grid, 60), None);
}

/// The 12 triangles of the cube [-1, 1]³.
fn cube() -> Vec<[Vec3; 3]> {
    let mut out = Vec::new();
    for axis in 0..3 {
        for side in [-1.0f32, 1.0] {
            let corner = |a: f32, b: f32| {
                let mut p = Vec3::ZERO;
                p[axis] = side;
                p[(axis + 1) % 3] = a;
                p[(axis + 2) % 3] = b;
                p
            };
            out.push([corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0)]);
            out.push([corner(-1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)]);
        }
    }
    out
}

#[test]
fn closed_box_occupies_exactly_its_shell() {
    let scene = scene_of(&cube());
    for w in [DVec3::X, DVec3::Y, DVec3::Z] {
        let frame = Frame::new(
            &scene,
            w,
            FrameParams {
                resolution: 16,
                slices: 15,
            },
        );
        let grid = cpu::slice(&scene, &frame);
        assert_eq!((frame.nu, frame.nv), (16, 16));
        let (nu, nv, d) = (frame.nu, frame.nv, frame.slices);
        for j in 0..nv {
            for i in 0..nu {
                for s in 0..d {
                    let shell =
                        i == 0 || j == 0 || s == 0 || i == nu - 1 || j == nv - 1 || s == d - 1;
                    assert_eq!(grid.get(i, j, s), shell, "w={w} voxel ({i}, {j}, {s})");
                }
            }
        }
    }
}

#[test]
fn edge_on_and_thin_geometry_never_vanishes() {
    // A 1 mm wide needle seen along its length, and a wall seen exactly edge-on.
    let needle = [
        Vec3::new(0.0, 0.0, -1.0),
        Vec3::new(0.001, 0.0, -1.0),
        Vec3::new(0.0, 0.0, 1.0),
    ];
    let wall = [
        Vec3::new(0.5, -1.0, -1.0),
        Vec3::new(0.5, 1.0, -1.0),
        Vec3::new(0.5, 1.0, 1.0),
    ];
    let scene = scene_of(&[needle, wall]);
    for w in [
        DVec3::Z,
        DVec3::Y,
        DVec3::X,
        DVec3::new(1.0, 0.0, 1.0).normalize(),
    ] {
        let frame = Frame::new(
            &scene,
            w,
            FrameParams {
                resolution: 64,
                slices: 63,
            },
        );
        let grid = cpu::slice(&scene, &frame);
        assert_eq!(lost_sample(&scene, &frame, &grid, 200), None, "w={w}");
    }
}

/// Rays from the centre of a closed cube to beyond its walls stay blocked
/// under the sampled rule but for a few: the two triangles of a face cover
/// every pixel centre (their shared edge included), yet a segment that clips
/// only a corner of a column can miss the one voxel the wall holds there.
/// Measured: 23 of 20,000 (0.12%); the conservative rule leaks none (see
/// `tests/accuracy.rs`).
#[test]
fn sampled_slicing_leaves_no_hole_in_a_closed_surface() {
    let scene = scene_of(&cube());
    let index = Index::build_with(
        &scene,
        DirectionSet::new(5).unwrap(),
        FrameSizing::Fixed(FrameParams {
            resolution: 48,
            slices: 63,
        }),
        SliceRule::Sampled,
    );
    let options = QueryOptions {
        variant: Variant::Traced,
        endpoint_tolerance: 0.0,
    };
    let mut rng = Pcg64::seed_from_u64(3);
    let mut leaks = 0;
    for _ in 0..20_000 {
        let d = DVec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if d.length() < 0.1 {
            continue;
        }
        let seg = LocalSegment {
            p0: DVec3::ZERO,
            p1: d.normalize() * 3.0,
        };
        leaks += usize::from(!index.occluded(&seg, &options));
    }
    assert!(leaks <= 60, "{leaks} of 20,000 rays left the closed cube");
}
