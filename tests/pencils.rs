//! Pencil queries: closed forms, known occlusions, accuracy against the
//! exact reference, determinism.

use std::sync::atomic::{AtomicUsize, Ordering};

mod common;
use common::checkpoints::StopsAt;
use common::scenes::{real_models, sample, scene_of};

use glam::{DVec3, Vec3};
use qvis::direction::DirectionSet;
use qvis::encoding::{EncodingKind, FrameColumns};
use qvis::frame::FrameSizing;
use qvis::query::coarse::Pyramids;
use qvis::query::pencil::form_factor::{kernel, point_to_polygon};
use qvis::query::pencil::shape::Shape;
use qvis::query::pencil::{
    self, Method, PARALLEL_ROUND, Pencil, PencilAnswer, PencilError, PencilQuery, SegmentAnswer,
    Stop,
};
use qvis::query::{Cancel, Cancelled, DEFAULT_ENDPOINT_TOLERANCE, Index, LocalSegment};
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::slice::SliceRule;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

fn index_of(scene: &Scene, r: u32, cells: f64) -> Index<FrameColumns> {
    let sizing = FrameSizing::VoxelSize(scene.local_bounds.diagonal() / cells);
    let dense = Index::build_with(
        scene,
        DirectionSet::new(r).unwrap(),
        sizing,
        SliceRule::Sampled,
    );
    dense.map_columns(|g| FrameColumns::build(EncodingKind::Runs, g))
}

/// The rectangle [x0, x1] × [z0, z1] at height y + slope · x, as two triangles.
fn sheet([x0, x1]: [f32; 2], [z0, z1]: [f32; 2], y: f32, slope: f32) -> [[Vec3; 3]; 2] {
    let at = |x: f32, z: f32| Vec3::new(x, y + slope * x, z);
    let (a, b, c, d) = (at(x0, z0), at(x1, z0), at(x1, z1), at(x0, z1));
    [[a, b, c], [a, c, d]]
}

/// An index of a scene whose only triangle lies far from the pencils.
fn far_triangle_index() -> Index<FrameColumns> {
    let scene = scene_of(&[[
        Vec3::new(50.0, 50.0, 50.0),
        Vec3::new(51.0, 50.0, 50.0),
        Vec3::new(50.0, 51.0, 50.0),
    ]]);
    index_of(&scene, 4, 64.0)
}

fn quad(corner: [f64; 3], a: [f64; 3], b: [f64; 3]) -> Shape {
    Shape::Parallelogram {
        corner,
        edges: [a, b],
    }
}

fn query(from: Shape, to: Shape, samples: u32) -> PencilQuery {
    PencilQuery {
        from,
        to,
        samples: Some(samples),
        tolerance: None,
        max_samples: None,
        seed: 1,
        directions: Default::default(),
        variant: None,
        method: None,
        mode: None,
    }
}

fn answer(index: &Index<FrameColumns>, q: &PencilQuery) -> PencilAnswer {
    let p = q.validate(index.origin).unwrap();
    p.estimate(pencil::approximate(index, &p, DEFAULT_ENDPOINT_TOLERANCE))
}

/// `queries`, each asking for `method`.
fn with_method(queries: &[PencilQuery], method: Method) -> Vec<PencilQuery> {
    (queries.iter())
        .map(|q| PencilQuery {
            method: Some(method),
            ..q.clone()
        })
        .collect()
}

/// The answers to `queries` by coarse rays.
fn coarse_all(index: &Index<FrameColumns>, queries: &[PencilQuery]) -> Vec<PencilAnswer> {
    let pyramids = Pyramids::build(index);
    let coarse = with_method(queries, Method::Coarse);
    pencil::approximate_all(index, &pyramids, None, &coarse, DEFAULT_ENDPOINT_TOLERANCE)
        .into_iter()
        .map(Result::unwrap)
        .collect()
}

fn coarse(index: &Index<FrameColumns>, q: &PencilQuery) -> PencilAnswer {
    coarse_all(index, std::slice::from_ref(q)).remove(0)
}

/// [`coarse`] at another endpoint tolerance.
fn coarse_at(index: &Index<FrameColumns>, q: &PencilQuery, tolerance: f64) -> PencilAnswer {
    let pyramids = Pyramids::build(index);
    let q = PencilQuery {
        method: Some(Method::Coarse),
        ..q.clone()
    };
    let mut answers = pencil::approximate_all(index, &pyramids, None, &[q], tolerance);
    answers.remove(0).unwrap()
}

/// Pyramids that no caller may ask for: pencils that are not answered by
/// coarse rays never build them.
struct NoPyramids;

impl qvis::query::coarse::PyramidSource for NoPyramids {
    fn pyramids(&self) -> &Pyramids {
        unreachable!("only coarse rays read the pyramids")
    }
}

/// The answers to `queries` snapped onto the direction set.
fn snapped_all(
    index: &Index<FrameColumns>,
    queries: &[PencilQuery],
) -> Vec<Result<PencilAnswer, PencilError>> {
    let snapped = with_method(queries, Method::Snapped);
    pencil::approximate_all(
        index,
        &NoPyramids,
        None,
        &snapped,
        DEFAULT_ENDPOINT_TOLERANCE,
    )
}

fn snapped(index: &Index<FrameColumns>, q: &PencilQuery) -> PencilAnswer {
    snapped_all(index, std::slice::from_ref(q))
        .remove(0)
        .unwrap()
}

/// A wall in the plane z = 0 spanning x ∈ [x0, x1], y ∈ [-10, 10].
fn wall(x0: f32, x1: f32) -> Vec<[Vec3; 3]> {
    let (a, b, c, d) = (
        Vec3::new(x0, -10.0, 0.0),
        Vec3::new(x1, -10.0, 0.0),
        Vec3::new(x1, 10.0, 0.0),
        Vec3::new(x0, 10.0, 0.0),
    );
    vec![[a, b, c], [a, c, d]]
}

/// The light: the square [-1, 1]² at z = 5; the point at z = -5 below its centre.
fn light() -> Shape {
    quad([-1.0, -1.0, 5.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0])
}

fn below() -> Shape {
    Shape::Point {
        position: [0.0, 0.0, -5.0],
        normal: Some([0.0, 0.0, 1.0]),
    }
}

#[test]
fn an_unoccluded_pencil_is_exactly_visible() {
    let index = far_triangle_index();
    let mut width = 1.0;
    for samples in [8, 64, 1000] {
        let a = answer(&index, &query(below(), light(), samples));
        assert_eq!(a.visibility, 1.0);
        // Every sample free: the binomial interval of that many, not a point.
        let n = f64::from(a.segments);
        assert_eq!(a.ci95, [0.025f64.powf(1.0 / n), 1.0], "{samples}");
        assert!(1.0 - a.ci95[0] < width, "narrower with more samples");
        width = 1.0 - a.ci95[0];
        assert_eq!(a.discretization, 0.0);
        assert_eq!(a.stop, Stop::Samples);
        let ff = a.form_factors.unwrap();
        assert!(
            (ff.weighted - ff.unoccluded).abs() < 1e-12,
            "nothing occludes: weighted = unoccluded"
        );
    }
    // A tolerance budget samples until that interval is narrow enough too
    // (±0.02: 2.5%^(1/n) ≥ 0.96 from n = 91, so rounds of 32, 64, 128),
    // where the replicates alone would have claimed it met at the first.
    let tolerant = PencilQuery {
        samples: None,
        tolerance: Some(0.02),
        ..query(below(), light(), 8)
    };
    let a = answer(&index, &tolerant);
    assert_eq!((a.segments, a.stop), (128, Stop::ToleranceMet), "{a:?}");
}

/// Coarse rays see the whole pencil free at once: no segment drawn, no
/// error, the closed-form factor.
#[test]
fn coarse_rays_decide_an_unoccluded_pencil_without_samples() {
    let index = far_triangle_index();
    let disk = Shape::Disk {
        centre: [0.0, 0.0, -5.0],
        normal: [0.0, 0.0, 1.0],
        radius: 0.5,
    };
    for from in [below(), disk] {
        for samples in [8, 64, 1000] {
            let q = query(from.clone(), light(), samples);
            let a = coarse(&index, &q);
            assert_eq!(a.visibility, 1.0, "{a:?}");
            assert_eq!((a.segments, a.ci95, a.discretization), (0, [1.0, 1.0], 0.0));
            let report = a.coarse.unwrap();
            assert_eq!(
                (report.confidence, report.sub_pencils),
                (1.0, 1),
                "{report:?}"
            );
            let ff = a.form_factors.unwrap();
            assert!((ff.weighted - ff.unoccluded).abs() < 1e-12, "{ff:?}");
            let sampled = answer(&index, &q).form_factors.unwrap();
            if matches!(from, Shape::Point { .. }) {
                assert_eq!(ff.unoccluded, sampled.unoccluded, "the closed form");
            }
        }
    }
}

#[test]
fn closed_form_matches_analytic_and_numerical_form_factors() {
    // Point on the axis of a coaxial disk: F = R² / (h² + R²).
    for (h, radius) in [(1.0, 1.0), (3.0, 0.5), (0.2, 2.0)] {
        let disk = Shape::Disk {
            centre: [0.0, 0.0, h],
            normal: [0.0, 0.0, -1.0],
            radius,
        };
        let region = disk.to_region(DVec3::ZERO).unwrap();
        let f = point_to_polygon(DVec3::ZERO, DVec3::Z, &region.outline());
        let analytic = radius * radius / (h * h + radius * radius);
        assert!(
            (f - analytic).abs() < 2e-4 * analytic,
            "h={h} R={radius}: {f} vs {analytic}"
        );
    }
    // A tilted, off-axis square against a midpoint-rule integration of the kernel.
    let (x, n) = (
        DVec3::new(0.3, -0.2, 0.0),
        DVec3::new(0.2, 0.1, 1.0).normalize(),
    );
    let (c, e1, e2) = (
        DVec3::new(-0.5, 0.0, 1.0),
        DVec3::new(1.0, 0.0, 0.3),
        DVec3::new(0.0, 1.2, 0.0),
    );
    let ny = e1.cross(e2).normalize();
    let steps = 800;
    let mut integral = 0.0;
    for a in 0..steps {
        for b in 0..steps {
            let y =
                c + e1 * ((a as f64 + 0.5) / steps as f64) + e2 * ((b as f64 + 0.5) / steps as f64);
            integral += kernel(x, n, y, -ny);
        }
    }
    integral *= e1.cross(e2).length() / (steps * steps) as f64;
    let closed = point_to_polygon(x, n, &[c, c + e1, c + e1 + e2, c + e2]);
    assert!(
        (closed - integral).abs() < 1e-4 * closed,
        "{closed} vs {integral}"
    );
}

#[test]
fn area_to_area_form_factor_of_parallel_squares() {
    // Two parallel coaxial unit squares one unit apart: F = 0.19982 (Howell's catalogue, C-11).
    let index = far_triangle_index();
    let from = quad([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
    let to = quad([0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]);
    let ff = answer(&index, &query(from, to, 65_536))
        .form_factors
        .unwrap();
    assert!(
        (ff.unoccluded - 0.19982).abs() < 4.0 * ff.unoccluded_std_error.max(2e-4),
        "{ff:?}"
    );
}

/// Coarse rays find the unoccluded form factor between areas as samples do
/// (the kernel at the same points, with its error), not by the sub-pencils'
/// centres, which were a third off for the squares one apart (0.2657) and
/// 397.9 with no error for squares 0.01 apart; the visible share of it is
/// at most all of it. Exact values: Howell's catalogue, C-11.
#[test]
fn coarse_area_form_factors_are_those_samples_find() {
    let index = far_triangle_index();
    for (gap, exact) in [(1.0, 0.199_825), (0.01, 0.980_417)] {
        let from = quad([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let to = quad([0.0, 0.0, gap], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]);
        let q = query(from, to, 4096);
        let by_samples = answer(&index, &q).form_factors.unwrap();
        let by_coarse = coarse(&index, &q).form_factors.unwrap();
        assert_eq!(by_coarse.unoccluded, by_samples.unoccluded, "gap {gap}");
        let se = by_coarse.unoccluded_std_error;
        assert_eq!(se, by_samples.unoccluded_std_error, "gap {gap}");
        assert!(by_coarse.weighted <= by_coarse.unoccluded, "{by_coarse:?}");
        // Near squares make the kernel nearly singular: a large error, reported.
        let off = (by_coarse.unoccluded - exact).abs();
        assert!(
            se > 0.0 && off < 4.0 * se.max(2e-4),
            "gap {gap}: {by_coarse:?}"
        );
    }
}

/// A disk too small for its corners to differ from its centre (radius
/// below an ulp of it) is answered as that point, not with NaN.
#[test]
fn a_disk_too_small_to_sample_is_its_centre() {
    let index = far_triangle_index();
    for (centre, radius) in [([0.0, 0.0, 5.0], 1e-20), ([3.0, 1000.0, 5.0], 1e-14)] {
        let disk = Shape::Disk {
            centre,
            normal: [0.0, 0.0, -1.0],
            radius,
        };
        // A point to a point: one segment, drawn.
        let a = coarse(&index, &query(below(), disk, 64));
        assert_eq!(
            (a.visibility, a.segments),
            (1.0, 1),
            "{centre:?}, {radius}: {a:?}"
        );
    }
}

/// A budget names samples, or a tolerance with at most max_samples: a
/// max_samples beside samples (or alone) would be ignored, so it is refused.
#[test]
fn max_samples_without_a_tolerance_is_refused() {
    for (samples, max_samples) in [(Some(64), Some(100)), (None, Some(100))] {
        let q = PencilQuery {
            samples,
            max_samples,
            ..query(below(), light(), 64)
        };
        let refused = q.validate(DVec3::ZERO);
        assert!(
            matches!(refused, Err(PencilError::Budget(_))),
            "{refused:?}"
        );
    }
}

#[test]
fn a_wall_blocks_all_and_a_wall_edge_half() {
    let full = scene_of(&wall(-10.0, 10.0));
    let a = answer(&index_of(&full, 8, 128.0), &query(below(), light(), 256));
    assert_eq!(a.visibility, 0.0, "{a:?}");
    // The wall's edge at x = 0 runs under the middle of the light: half the
    // pencil passes. The segments cross the wall's plane over a 1 m span,
    // about 23 pixels of 1/512 of the diagonal; the edge's voxels shift it by
    // a fraction of a pixel, a bias the discretization term does not see:
    // measured 0.4854 (interval ± 0.005). At 1/128 of the diagonal: 0.439.
    let half = scene_of(&wall(-10.0, 0.0));
    let a = answer(&index_of(&half, 8, 512.0), &query(below(), light(), 1024));
    assert!((a.visibility - 0.5).abs() < 0.03, "{a:?}");
}

/// The same walls by coarse rays: the wall decided blocked without a
/// sample, the edge answered by samples near it.
#[test]
fn coarse_rays_see_a_wall_and_a_wall_edge() {
    let full = scene_of(&wall(-10.0, 10.0));
    let a = coarse(&index_of(&full, 8, 128.0), &query(below(), light(), 256));
    assert_eq!(a.visibility, 0.0, "{a:?}");
    assert_eq!(a.segments, 0, "{a:?}");
    let half = scene_of(&wall(-10.0, 0.0));
    let a = coarse(&index_of(&half, 8, 512.0), &query(below(), light(), 1024));
    assert!((a.visibility - 0.5).abs() < 0.03, "{a:?}");
    let report = a.coarse.unwrap();
    assert!(report.confidence > 0.5 && a.segments < 1024, "{a:?}");
}

/// Snapped pencils: one line per direction cell that sees the light, each
/// one column look-up. Nothing between: every line free, the closed-form
/// factor; a wall: every line blocked; a wall's edge under the middle of
/// the light: the lines differ, and the pencil's samples answer it.
#[test]
fn snapped_pencils_see_free_space_a_wall_and_a_wall_edge() {
    // The light spans 8 × 8 at 10 from the point: about 0.5 sr, some 15
    // cells of 192 directions (4 of the free scene's 48).
    let light = quad([-4.0, -4.0, 5.0], [8.0, 0.0, 0.0], [0.0, 8.0, 0.0]);
    let disk = Shape::Disk {
        centre: [0.0, 0.0, -5.0],
        normal: [0.0, 0.0, 1.0],
        radius: 0.5,
    };
    let by_lines = |a: &PencilAnswer| {
        let report = a.coarse.unwrap();
        if report.confidence == 1.0 {
            assert_eq!(
                report.sub_pencils, a.segments,
                "one segment per line: {a:?}"
            );
        }
        (report.confidence, report.levels)
    };
    let free = far_triangle_index();
    for from in [below(), disk] {
        let q = query(from.clone(), light.clone(), 64);
        let a = snapped(&free, &q);
        assert_eq!(a.visibility, 1.0, "{a:?}");
        assert_eq!(by_lines(&a), (1.0, 0), "{a:?}");
        assert!((4..=64).contains(&a.segments), "one line per cell: {a:?}");
        let n = f64::from(a.segments);
        assert_eq!(a.ci95, [0.025f64.powf(1.0 / n), 1.0], "{a:?}");
        let ff = a.form_factors.unwrap();
        assert!((ff.weighted - ff.unoccluded).abs() < 1e-12, "{ff:?}");
        let sampled = answer(&free, &q).form_factors.unwrap();
        assert_eq!(ff.unoccluded, sampled.unoccluded, "the factor samples find");
    }
    let q = query(below(), light, 64);
    let full = index_of(&scene_of(&wall(-10.0, 10.0)), 8, 128.0);
    let a = snapped(&full, &q);
    assert_eq!((a.visibility, by_lines(&a)), (0.0, (1.0, 0)), "{a:?}");
    // From the light to the point: the same lines, the other way.
    let back = snapped(&full, &query(q.to.clone(), q.from.clone(), 64));
    assert_eq!(
        (back.visibility, back.segments),
        (0.0, a.segments),
        "{back:?}"
    );
    let back = snapped(&free, &query(q.to.clone(), q.from.clone(), 64));
    assert_eq!(
        (back.visibility, by_lines(&back)),
        (1.0, (1.0, 0)),
        "{back:?}"
    );
    let half = index_of(&scene_of(&wall(-10.0, 0.0)), 8, 128.0);
    let a = snapped(&half, &q);
    assert_eq!(by_lines(&a), (0.0, 1), "the lines differ: {a:?}");
    assert!(a.coarse.unwrap().sub_pencils >= 10, "{a:?}");
    let sampled = answer(&half, &q);
    assert_eq!(
        (a.visibility, a.segments),
        (sampled.visibility, sampled.segments),
        "answered by its samples: {a:?}"
    );
    assert!((a.visibility - 0.5).abs() < 0.1, "{a:?}");
}

/// A light seen through fewer than four cells: its lines' agreement would
/// say too little, so none is looked up and its samples answer it.
#[test]
fn snapped_pencils_seen_through_few_cells_are_sampled() {
    let index = far_triangle_index();
    let q = query(below(), light(), 64);
    let a = snapped(&index, &q);
    assert_eq!(a.coarse, None, "no lines looked up: {a:?}");
    let sampled = answer(&index, &q);
    assert_eq!(
        (a.visibility, a.segments),
        (sampled.visibility, sampled.segments)
    );
}

/// A pencil seen through more cells than its budget keeps that many lines.
#[test]
fn snapped_pencils_draw_at_most_the_budget() {
    let index = far_triangle_index();
    let wide = quad([-40.0, -40.0, 5.0], [80.0, 0.0, 0.0], [0.0, 80.0, 0.0]);
    let every = snapped(&index, &query(below(), wide.clone(), 1000)).segments;
    assert!(every > 16, "{every} cells");
    for samples in [8, 16, 64] {
        let a = snapped(&index, &query(below(), wide.clone(), samples));
        assert_eq!(a.visibility, 1.0, "{a:?}");
        assert!((4..=samples.min(every)).contains(&a.segments), "{a:?}");
    }
}

/// Snapped lines answer in their nearest direction: with interpolated
/// directions, or in certified mode (whose answers are the exact
/// reference's on the pencil's own samples), a pencil is refused;
/// approximate mode answers them.
#[test]
fn snapped_pencils_refuse_interpolation_and_certified_mode() {
    let q = PencilQuery {
        method: Some(Method::Snapped),
        ..query(below(), light(), 64)
    };
    let interpolated = PencilQuery {
        directions: qvis::query::DirectionMode::Interpolated,
        ..q.clone()
    };
    let moded = PencilQuery {
        mode: Some(qvis::query::Mode::Certified),
        ..q.clone()
    };
    assert!(matches!(
        interpolated.validate(DVec3::ZERO),
        Err(PencilError::Method(_))
    ));
    assert!(matches!(
        moded.validate(DVec3::ZERO),
        Err(PencilError::Mode(why)) if why.contains("snapped")
    ));
    let approximate = PencilQuery {
        mode: Some(qvis::query::Mode::Approximate),
        ..q.clone()
    };
    assert!(approximate.validate(DVec3::ZERO).is_ok());
    assert!(q.validate(DVec3::ZERO).is_ok());
}

#[test]
fn a_point_on_a_surface_facing_the_light_is_not_self_shadowed() {
    let scene = scene_of(&sheet([-10.0, 10.0], [-10.0, 10.0], 0.0, 0.0));
    let index = index_of(&scene, 8, 128.0);
    let light = quad([-2.0, 6.0, -2.0], [4.0, 0.0, 0.0], [0.0, 0.0, 4.0]);
    for position in [[0.0, 0.0, 0.0], [3.5, 0.0, -2.25], [-6.0, 0.0, 5.0]] {
        let point = Shape::Point {
            position,
            normal: Some([0.0, 1.0, 0.0]),
        };
        let q = query(point, light.clone(), 256);
        let a = answer(&index, &q);
        assert_eq!(a.visibility, 1.0, "{position:?}: {a:?}");
        // Coarse rays leave out the ground's own voxels next to the point.
        let a = coarse(&index, &q);
        assert_eq!(a.visibility, 1.0, "{position:?}: {a:?}");
        assert_eq!(a.coarse.unwrap().confidence, 1.0, "{position:?}: {a:?}");
        let disk = Shape::Disk {
            centre: position,
            normal: [0.0, 1.0, 0.0],
            radius: 0.3,
        };
        let a = coarse(&index, &query(disk, light.clone(), 256));
        assert_eq!(a.visibility, 1.0, "{position:?}: {a:?}");
        // Below a voxel's diagonal the tolerance no longer covers the
        // ground's own voxels; they are still left out (they made the
        // pencil certainly blocked at 0.5).
        for tolerance in [1.0, 0.5, 0.1, 0.0] {
            let a = coarse_at(&index, &q, tolerance);
            assert_eq!(a.visibility, 1.0, "{position:?} at {tolerance}: {a:?}");
        }
    }
}

/// A pencil from a point on a floor to a patch of a ceiling (level, or
/// tilted) a few voxels above: both ends' near zones overlap, and each end's
/// own voxels are left out. When only the first end's were, the ceiling's
/// blocked: visibility 0.72 (level, 2.3 voxels up, tolerance 0.5) and 0.10
/// (tilted, tolerance 0.25), both mostly decided by coarse rays.
#[test]
fn a_pencil_from_floor_to_ceiling_sees_through() {
    let point = Shape::Point {
        position: [0.0, 0.0, 0.0],
        normal: Some([0.0, 1.0, 0.0]),
    };
    for (height, slope) in [(0.5, 0.0), (1.0, 0.5)] {
        let square = |y, slope| sheet([-10.0, 10.0], [-10.0, 10.0], y, slope);
        let scene = scene_of(&[square(0.0, 0.0), square(height, slope)].concat());
        let index = index_of(&scene, 8, 128.0);
        let (y, k) = (f64::from(height), f64::from(slope));
        let patch = quad(
            [-0.3, y - 0.3 * k, -0.3],
            [0.0, 0.0, 0.6],
            [0.6, 0.6 * k, 0.0],
        );
        let q = query(point.clone(), patch, 256);
        for tolerance in [3.0, 1.0, 0.5, 0.25] {
            let a = coarse_at(&index, &q, tolerance);
            assert_eq!(a.visibility, 1.0, "{height}, {slope} at {tolerance}: {a:?}");
        }
    }
}

/// An axis-aligned box as twelve triangles.
fn block(min: Vec3, max: Vec3) -> Vec<[Vec3; 3]> {
    let corner = |k: usize| {
        let pick = |bit: usize, lo: f32, hi: f32| if k >> bit & 1 == 1 { hi } else { lo };
        Vec3::new(
            pick(0, min.x, max.x),
            pick(1, min.y, max.y),
            pick(2, min.z, max.z),
        )
    };
    let faces = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    (faces.iter())
        .flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]])
        .map(|t| t.map(corner))
        .collect()
}

/// A wall on the floor 7 voxels from a point, hiding a low light: the
/// pencil grazes the floor and crosses the wall about a voxel up, within
/// the tolerance of the floor's plane, where the floor's voxels are left
/// out. Only near the point: coarse rays are cut where that zone (two
/// tolerances, 6 voxel edges) ends. Uncut, the first box ran 25 voxels and
/// left the wall out too: visibility 1, with certainty. (Closer than the
/// zone's end, 3.5 voxels from the point, the wall is left out still.)
#[test]
fn a_low_light_behind_a_wall_on_the_floor_stays_hidden() {
    let mut triangles = sheet([-10.0, 60.0], [-10.0, 10.0], 0.0, 0.0).to_vec();
    triangles.extend(block(Vec3::new(4.0, 0.0, -3.0), Vec3::new(4.5, 2.0, 3.0)));
    let scene = scene_of(&triangles);
    let index = index_of(&scene, 8, 128.0);
    let point = Shape::Point {
        position: [0.0, 0.0, 0.0],
        normal: Some([0.0, 1.0, 0.0]),
    };
    let light = quad([50.0, 4.25, -1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]);
    let q = query(point, light, 256);
    let reference = Reference::new(&scene);
    let p = q.validate(scene.origin).unwrap();
    assert_eq!(p.estimate(pencil::exact(&reference)).visibility, 0.0);
    assert_eq!(answer(&index, &q).visibility, 0.0);
    let a = coarse(&index, &q);
    assert_eq!(a.visibility, 0.0, "{a:?}");
}

#[test]
fn answers_are_deterministic_across_threads() {
    let scene = sample("5trees");
    let index = index_of(&scene, 6, 128.0);
    let queries = light_queries(&scene, 64, 64);
    let on_threads = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    };
    let sampled = |threads| {
        on_threads(threads).install(|| {
            pencil::answer_all(&queries, index.origin, |p| {
                pencil::approximate(&index, p, DEFAULT_ENDPOINT_TOLERANCE)
            })
        })
    };
    assert_eq!(sampled(1), sampled(2));
    assert_eq!(sampled(2), sampled(2));
    let coarse = |threads| on_threads(threads).install(|| coarse_all(&index, &queries));
    assert_eq!(coarse(1), coarse(2));
    // Pencils whose rounds are answered on every thread (`PARALLEL_ROUND`
    // samples or more): a fixed budget, and a tolerance one whose rounds
    // double past it.
    let mut large = light_queries(&scene, 2, 65_536);
    (large[1].samples, large[1].tolerance) = (None, Some(1e-4));
    large[1].max_samples = Some(131_072);
    let pyramids = Pyramids::build(&index);
    let large_sampled = |threads| {
        on_threads(threads)
            .install(|| pencil::approximate_all(&index, &pyramids, None, &large, 3.0))
    };
    let (one, two) = (large_sampled(1), large_sampled(2));
    assert_eq!(one, two);
    let segments: Vec<u32> = one.iter().map(|a| a.as_ref().unwrap().segments).collect();
    let parallel = |&n: &u32| n as usize >= 2 * PARALLEL_ROUND;
    assert!(segments.iter().all(parallel), "{segments:?} segments");
}

/// Points on the lowest tenth of the scene's box, lit by a square light
/// above it (half the box's width, 20% of its height above the top).
fn light_queries(scene: &Scene, n: usize, samples: u32) -> Vec<PencilQuery> {
    let b = scene.world_bounds();
    let size = b.size();
    let top = b.max.y + 0.2 * size.y;
    let c = b.centre();
    let light = quad(
        [c.x - size.x / 4.0, top, c.z - size.z / 4.0],
        [size.x / 2.0, 0.0, 0.0],
        [0.0, 0.0, size.z / 2.0],
    );
    let mut rng = Pcg64::seed_from_u64(17);
    (0..n)
        .map(|k| {
            let t = [
                rng.random::<f64>(),
                rng.random::<f64>() * 0.1,
                rng.random::<f64>(),
            ];
            let p = b.min + size * DVec3::from_array(t);
            let from = Shape::Point {
                position: p.to_array(),
                normal: None,
            };
            PencilQuery {
                seed: k as u32,
                ..query(from, light.clone(), samples)
            }
        })
        .collect()
}

/// Mean absolute error against the exact answer with 4,096 segments, the
/// coverage of both intervals, and the mean discretization term, for 1,000
/// point→light queries at S = 64.
fn accuracy(scene: &Scene, index: &Index<FrameColumns>, method: Method) -> (f64, f64, f64, f64) {
    let reference = Reference::new(scene);
    let queries = light_queries(scene, 1000, 64);
    let approx: Vec<Result<PencilAnswer, PencilError>> = match method {
        Method::Samples => pencil::answer_all(&queries, index.origin, |p| {
            pencil::approximate(index, p, DEFAULT_ENDPOINT_TOLERANCE)
        }),
        Method::Coarse => coarse_all(index, &queries).into_iter().map(Ok).collect(),
        Method::Snapped => snapped_all(index, &queries),
    };
    let truth_queries: Vec<_> = queries
        .iter()
        .map(|q| PencilQuery {
            samples: Some(4096),
            ..q.clone()
        })
        .collect();
    let truth = pencil::answer_all(&truth_queries, scene.origin, |_| pencil::exact(&reference));
    let (mut error, mut covered, mut widened, mut discretization) = (0.0, 0, 0, 0.0);
    for (a, t) in approx.iter().zip(&truth) {
        let (a, t) = (a.as_ref().unwrap(), t.as_ref().unwrap().visibility);
        error += (a.visibility - t).abs();
        discretization += a.discretization;
        covered += usize::from(a.ci95[0] <= t && t <= a.ci95[1]);
        widened +=
            usize::from(a.ci95_with_discretization[0] <= t && t <= a.ci95_with_discretization[1]);
    }
    let n = queries.len() as f64;
    (
        error / n,
        covered as f64 / n,
        widened as f64 / n,
        discretization / n,
    )
}

/// On 5trees (archive-like defaults: 507 directions, voxels of 1/256 of the
/// diagonal, sampled slicing), point→light accuracy at S = 64, by samples
/// and by coarse rays.
///
/// The bounds: the sampling error alone at S = 64 is about 0.5/√64 ≈ 0.06 at
/// worst and far less for mostly lit or shadowed points; the discretization
/// adds a bias near foliage that the sampling interval does not cover.
/// Measured: by samples MAE 0.014, coverage 97.9% (95% CI) and 99.1%
/// (widened by the discretization term, measured on every fourth sample;
/// 67.7% and 71.2% while a unanimous pencil's interval was a point); by
/// coarse rays MAE 0.0125, 99.9% and 99.9% (67.0% and 73.9% while a
/// unanimous leaf added no variance).
/// The floors leave room for seeds and platforms but catch a broken
/// interval (coverage would collapse towards the share of fully lit points)
/// or a broken estimator (MAE of 0.1 and more).
///
/// Coarse rays decide little of these pencils, so their discretization term,
/// from every fourth leaf segment, estimates what the samples' does: mean
/// 0.0334 both (0.0338 with every leaf segment compared). Within 25% catches
/// a term lost or counted four times.
#[test]
fn five_trees_point_to_light_accuracy() {
    let scene = sample("5trees");
    let index = index_of(&scene, 13, 256.0);
    let mut samples_discretization = None;
    for method in [Method::Samples, Method::Coarse, Method::Snapped] {
        let (mae, coverage, widened, discretization) = accuracy(&scene, &index, method);
        println!(
            "5trees by {method:?}: MAE {mae:.4}, coverage {:.1}% (CI), {:.1}% (widened), mean discretization term {discretization:.6}",
            100.0 * coverage,
            100.0 * widened
        );
        assert!(mae < 0.03, "{method:?}: mean absolute error {mae}");
        // Issue #15 asks ≥ 90% of the 95% interval.
        assert!(coverage > 0.9, "{method:?}: coverage {coverage}");
        assert!(widened > 0.65, "{method:?}: widened coverage {widened}");
        match method {
            Method::Samples => samples_discretization = Some(discretization),
            Method::Coarse => {
                let by_samples = samples_discretization.unwrap();
                assert!(
                    (discretization / by_samples - 1.0).abs() < 0.25,
                    "discretization term: coarse {discretization}, samples {by_samples}"
                );
            }
            Method::Snapped => {}
        }
    }
}

/// The same on the real models present in `../shared/scenes-real/`, at a
/// coarser grid (192 directions, 1/128 of the diagonal) to keep the test
/// short. Measured: fern MAE 0.038 (coverage 92% / 97%), stool 0.000, fence
/// 0.004 (96% / 96%); the bounds are twice the worst.
#[test]
fn real_scenes_point_to_light_accuracy() {
    let models = [
        "fern-02/fern_02.glb",
        "painted-wooden-stool/painted_wooden_stool_1k.gltf",
        "medieval-fence/fence.glb",
    ];
    for (model, path) in real_models(&models) {
        let scene = Scene::load(&path).unwrap();
        let index = index_of(&scene, 8, 128.0);
        let (mae, coverage, widened, _) = accuracy(&scene, &index, Method::Samples);
        println!(
            "{model}: MAE {mae:.4}, coverage {:.1}% (CI), {:.1}% (widened)",
            100.0 * coverage,
            100.0 * widened
        );
        assert!(mae < 0.08, "{model}: mean absolute error {mae}");
        assert!(widened > 0.6, "{model}: widened coverage {widened}");
    }
}

/// Every segment free, counting the calls and cancelling at the `at`-th.
fn free_until_cancelled<'a>(
    calls: &'a AtomicUsize,
    cancel: &'a Cancel,
    at: usize,
) -> impl Fn(&LocalSegment, bool) -> SegmentAnswer + 'a {
    move |_, _| {
        if calls.fetch_add(1, Ordering::Relaxed) + 1 == at {
            cancel.cancel();
        }
        SegmentAnswer::settled(1.0)
    }
}

/// A cancelled batch stops within one checkpoint interval on each thread,
/// even inside one pencil of the largest sample count; an uncancelled one
/// answers as `answer_all` does, and a batch cancelled before it starts
/// draws nothing.
#[test]
fn a_cancelled_pencil_batch_stops_within_a_checkpoint() {
    let big = query(below(), light(), pencil::MAX_SAMPLES);
    let (calls, cancel) = (AtomicUsize::new(0), Cancel::new());
    let run = |queries: &[PencilQuery], at| {
        pencil::answer_all_until(
            queries,
            DVec3::ZERO,
            |_| free_until_cancelled(&calls, &cancel, at),
            &cancel,
        )
    };
    assert_eq!(run(std::slice::from_ref(&big), 100), Err(Cancelled));
    let drawn = calls.load(Ordering::Relaxed);
    let in_flight = rayon::current_num_threads() * pencil::CHECK_EVERY as usize;
    assert!(
        (100..=100 + in_flight).contains(&drawn),
        "{drawn} segments drawn"
    );
    // The token stays cancelled: a batch handed it draws nothing.
    calls.store(0, Ordering::Relaxed);
    assert_eq!(run(&[big.clone(), big.clone()], 0), Err(Cancelled));
    assert_eq!(
        calls.load(Ordering::Relaxed),
        0,
        "cancelled before it began"
    );

    let small = [query(below(), light(), 64), big];
    let (calls, fresh) = (AtomicUsize::new(0), Cancel::new());
    let answered = pencil::answer_all_until(
        &small,
        DVec3::ZERO,
        |_| free_until_cancelled(&calls, &fresh, 0),
        &fresh,
    );
    let expected = pencil::answer_all(&small, DVec3::ZERO, |_| {
        free_until_cancelled(&calls, &fresh, 0)
    });
    assert_eq!(answered, Ok(expected));
}

/// A pencil draws at most `max_segments`, known before it starts: its count,
/// or a tolerance budget's maximum, rounded up to whole replicates; 0 for a
/// pencil refused for its budget.
#[test]
fn max_segments_bounds_the_segments_drawn() {
    // Half the light visible: the interval never shrinks to the tolerance.
    let half = |s: &LocalSegment, _| SegmentAnswer::settled(f64::from(u8::from(s.p1.x > 0.0)));
    let tight = PencilQuery {
        samples: None,
        tolerance: Some(1e-9),
        max_samples: Some(1001),
        ..query(below(), light(), 1)
    };
    for (q, bound) in [
        (query(below(), light(), 1), 8),
        (query(below(), light(), 500), 504),
        (
            query(below(), light(), pencil::MAX_SAMPLES),
            pencil::MAX_SAMPLES,
        ),
        (tight, 1008),
    ] {
        assert_eq!(q.max_segments(), bound, "{q:?}");
        let answer = q.validate(DVec3::ZERO).unwrap().estimate(half);
        assert_eq!(answer.segments, bound, "{q:?}");
    }
    let refused = query(below(), light(), pencil::MAX_SAMPLES + 1);
    assert_eq!(refused.max_segments(), 0);
}

/// Coarse rays draw no more segments than the budget's S where every
/// refined piece of the pencil runs near an edge.
#[test]
fn coarse_rays_draw_at_most_the_budget() {
    let half = scene_of(&wall(-10.0, 0.0));
    let index = index_of(&half, 8, 128.0);
    for samples in [8, 64, 500, 4096] {
        let a = coarse(&index, &query(below(), light(), samples));
        assert!(a.segments <= samples, "{samples}: {a:?}");
        assert!(a.segments > 0, "{samples}: the edge is sampled: {a:?}");
    }
    // A tolerance budget refines as its maximum does and says whether the
    // interval met the tolerance.
    for (tolerance, stop) in [(0.5, Stop::ToleranceMet), (1e-9, Stop::MaxSamples)] {
        let q = PencilQuery {
            samples: None,
            tolerance: Some(tolerance),
            max_samples: Some(256),
            ..query(below(), light(), 1)
        };
        let a = coarse(&index, &q);
        assert_eq!(a.stop, stop, "{a:?}");
        assert!(a.segments <= 256, "{a:?}");
    }
}

/// A cancelled batch answered by coarse rays stops too.
#[test]
fn a_cancelled_coarse_batch_stops() {
    let scene = scene_of(&wall(-10.0, 0.0));
    let index = index_of(&scene, 8, 128.0);
    let pyramids = Pyramids::build(&index);
    let q = PencilQuery {
        method: Some(Method::Coarse),
        ..query(below(), light(), pencil::MAX_SAMPLES)
    };
    let cancel = Cancel::new();
    cancel.cancel();
    let run = pencil::approximate_all_until(&index, &pyramids, None, &[q], 3.0, &cancel);
    assert_eq!(run, Err(Cancelled));
}

/// Sampled pencils answered in one call stop inside it when cancelled, not
/// only before it. (Pencils sampled in a mode are checked in
/// tests/hybrid.rs.)
#[test]
fn a_cancelled_call_of_sampled_pencils_stops_inside_it() {
    let scene = scene_of(&wall(-10.0, 0.0));
    let index = index_of(&scene, 8, 128.0);
    let pyramids = Pyramids::build(&index);
    let queries = vec![query(below(), light(), 4096); 64];
    let stops = StopsAt::new(3);
    let run = pencil::approximate_all_until(&index, &pyramids, None, &queries, 3.0, &stops);
    assert_eq!(run, Err(Cancelled));
    // A whole run checks about a thousand times (every `CHECK_EVERY` samples
    // of each pencil); stopping leaves at most a few checks in flight.
    let checks = stops.checks();
    assert!((3..20).contains(&checks), "{checks} checks");
}

/// A single pencil whose round is answered on every thread stops inside
/// the round when cancelled.
#[test]
fn a_cancelled_large_pencil_stops_inside_its_round() {
    let scene = scene_of(&wall(-10.0, 0.0));
    let index = index_of(&scene, 8, 128.0);
    let pyramids = Pyramids::build(&index);
    let queries = vec![query(below(), light(), 262_144)];
    let stops = StopsAt::new(3);
    let run = pencil::approximate_all_until(&index, &pyramids, None, &queries, 3.0, &stops);
    assert_eq!(run, Err(Cancelled));
    // A whole run checks 257 times (once before the pencil, then every
    // `CHECK_EVERY` samples of each replicate); stopping leaves at most a
    // few chunks in flight.
    let checks = stops.checks();
    assert!((3..20).contains(&checks), "{checks} checks");
}

/// Form factors never come back NaN or infinite (JSON would say `null`):
/// shapes so small and close that the kernel overflows are refused, like
/// disks larger than any coordinate; ordinary ones are answered.
#[test]
fn form_factors_are_finite_or_the_pencil_is_refused() {
    let free = |_: &Pencil| |_: &LocalSegment, _| SegmentAnswer::settled(1.0);
    let squares = |s: f64| {
        query(
            quad([0.0, 0.0, 0.0], [s, 0.0, 0.0], [0.0, s, 0.0]),
            quad([0.0, 0.0, s], [0.0, s, 0.0], [s, 0.0, 0.0]),
            64,
        )
    };
    let disk = |radius: f64| Shape::Disk {
        centre: [0.0, 0.0, 1.0],
        normal: [0.0, 0.0, -1.0],
        radius,
    };
    // Points 10^-160 apart: r⁴ in the kernel underflows to 0.
    let facing = |z: f64| Shape::Point {
        position: [0.0, 0.0, z],
        normal: Some([0.0, 0.0, if z > 0.0 { -1.0 } else { 1.0 }]),
    };
    let queries = [
        squares(1.0),
        query(facing(0.0), facing(1e-160), 64),
        squares(1e-100),
        query(below(), disk(1e17), 64),
        query(below(), disk(1e300), 64),
        query(disk(1e300), light(), 64),
    ];
    let answers = pencil::answer_all(&queries, DVec3::ZERO, free);
    for (q, a) in queries.iter().zip(&answers) {
        match a {
            Ok(a) => {
                let f = a.form_factors.unwrap();
                let all = [
                    f.unoccluded,
                    f.unoccluded_std_error,
                    f.weighted,
                    f.weighted_std_error,
                ];
                assert!(all.iter().all(|v| v.is_finite()), "{q:?}: {f:?}");
            }
            Err(PencilError::NotFinite | PencilError::Shape(_)) => {}
            Err(e) => panic!("{q:?}: {e}"),
        }
    }
    assert!(answers[0].is_ok() && answers[3].is_ok(), "{answers:?}");
    assert_eq!(answers[1], Err(PencilError::NotFinite));
    assert!(matches!(&answers[4], Err(PencilError::Shape(e)) if e.contains("radius")));
    assert!(matches!(&answers[5], Err(PencilError::Shape(e)) if e.contains("radius")));
}

/// Sampled pencils answered in one call (in direction order) equal the
/// same pencils answered one at a time in the callers' order, to the last
/// bit: fixed and tolerance budgets, both variants, interpolated
/// directions, a refused query in between, and more samples in all than
/// one batch of the engine.
#[test]
fn pencils_in_one_call_equal_pencils_answered_alone() {
    let scene = sample("5trees");
    let index = index_of(&scene, 6, 128.0);
    let pyramids = Pyramids::build(&index);
    let mut queries = light_queries(&scene, 700, 512);
    for (k, q) in queries.iter_mut().enumerate() {
        match k % 5 {
            1 => q.variant = Some(qvis::query::Variant::Midpoint),
            2 => (q.samples, q.tolerance) = (None, Some(0.02)),
            3 => q.directions = qvis::query::DirectionMode::Interpolated,
            4 => q.samples = Some(8 + k as u32 % 64),
            _ => {}
        }
    }
    queries[7].samples = Some(0);
    let together = pencil::approximate_all(
        &index,
        &pyramids,
        None,
        &queries,
        DEFAULT_ENDPOINT_TOLERANCE,
    );
    let alone = pencil::answer_all(&queries, index.origin, |p| {
        pencil::approximate(&index, p, DEFAULT_ENDPOINT_TOLERANCE)
    });
    assert!(matches!(together[7], Err(PencilError::Budget(_))));
    let tolerated = together
        .iter()
        .flatten()
        .filter(|a| a.stop == Stop::ToleranceMet);
    assert!(
        tolerated.count() > 10,
        "some tolerance budgets settle early"
    );
    assert_eq!(together, alone);
}

/// Pencils answered by coarse rays in one batch (which orders them by
/// direction) come back in the callers' order, each the answer it gets
/// alone: points all over the floor, a few to a light below them (the
/// other way along the axis), a refused query in between.
#[test]
fn coarse_pencils_in_a_batch_equal_pencils_answered_alone() {
    let scene = sample("5trees");
    let index = index_of(&scene, 6, 128.0);
    let pyramids = Pyramids::build(&index);
    let mut queries = with_method(&light_queries(&scene, 300, 32), Method::Coarse);
    for q in queries.iter_mut().step_by(7) {
        q.to = below();
    }
    queries[5].samples = Some(0);
    let coarse = |queries: &[PencilQuery]| {
        pencil::approximate_all(&index, &pyramids, None, queries, DEFAULT_ENDPOINT_TOLERANCE)
    };
    let batched = coarse(&queries);
    let alone: Vec<_> = (queries.iter())
        .map(|q| coarse(std::slice::from_ref(q)).remove(0))
        .collect();
    assert!(matches!(batched[5], Err(PencilError::Budget(_))));
    let directions: std::collections::BTreeSet<usize> = (queries.iter())
        .flat_map(|q| q.validate(index.origin))
        .map(|p| index.directions.nearest(p.to.centre() - p.from.centre()))
        .collect();
    assert!(directions.len() > 10, "{} directions", directions.len());
    assert_eq!(batched, alone);
}

/// Counts how often its pyramids are asked for.
struct CountingPyramids {
    pyramids: Pyramids,
    asked: AtomicUsize,
}

impl qvis::query::coarse::PyramidSource for CountingPyramids {
    fn pyramids(&self) -> &Pyramids {
        self.asked.fetch_add(1, Ordering::Relaxed);
        &self.pyramids
    }
}

/// Pencils answered by samples alone never ask for the pyramids (an
/// archive builds them on first use: tens of megabytes); a batch with
/// coarse pencils asks once, however many there are.
#[test]
fn pyramids_are_asked_for_only_by_coarse_pencils() {
    let scene = scene_of(&wall(-10.0, 0.0));
    let index = index_of(&scene, 8, 128.0);
    let source = CountingPyramids {
        pyramids: Pyramids::build(&index),
        asked: AtomicUsize::new(0),
    };
    let sampled = vec![query(below(), light(), 64); 8];
    let answers = pencil::approximate_all(&index, &source, None, &sampled, 3.0);
    assert!(answers.iter().all(Result::is_ok));
    assert_eq!(source.asked.load(Ordering::Relaxed), 0);
    let coarse: Vec<PencilQuery> = (sampled.iter().cloned())
        .map(|q| PencilQuery {
            method: Some(Method::Coarse),
            ..q
        })
        .chain(sampled.iter().cloned())
        .collect();
    let answers = pencil::approximate_all(&index, &source, None, &coarse, 3.0);
    assert!(
        answers
            .iter()
            .all(|a| a.as_ref().is_ok_and(|a| a.visibility.is_finite()))
    );
    assert_eq!(source.asked.load(Ordering::Relaxed), 1);
}
