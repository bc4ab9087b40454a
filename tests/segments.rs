//! Segment queries: symmetry, surfaces, walls, precision under translation
//! and scaling, and bad input.

use std::sync::atomic::{AtomicUsize, Ordering};

use glam::{DVec3, Vec3};
use qvis::direction::DirectionSet;
use qvis::frame::FrameParams;
use qvis::query::{
    Answer, Answerer, BLOCK, Cancel, Cancelled, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Index,
    LocalSegment, QueryError, QueryOptions, Segment, Variant, check_tolerance,
};
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::slice::Occupancy;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

mod common;
use common::scenes::{local, scene_moved, scene_of};

const VARIANTS: [Variant; 2] = [Variant::Midpoint, Variant::Traced];

/// Axis-aligned box [lo, hi] as 12 triangles.
fn cuboid(lo: Vec3, hi: Vec3) -> Vec<[Vec3; 3]> {
    let mut out = Vec::new();
    for axis in 0..3 {
        for side in [lo[axis], hi[axis]] {
            let corner = |a: bool, b: bool| {
                let mut p = Vec3::ZERO;
                p[axis] = side;
                let (ka, kb) = ((axis + 1) % 3, (axis + 2) % 3);
                p[ka] = if a { hi[ka] } else { lo[ka] };
                p[kb] = if b { hi[kb] } else { lo[kb] };
                p
            };
            out.push([
                corner(false, false),
                corner(true, false),
                corner(true, true),
            ]);
            out.push([
                corner(false, false),
                corner(true, true),
                corner(false, true),
            ]);
        }
    }
    out
}

/// A 20 m ground plane at y = 0 and a 2 m box standing on it at the origin.
fn ground_box() -> Vec<[Vec3; 3]> {
    let g = 10.0;
    let ground = [
        [
            Vec3::new(-g, 0.0, -g),
            Vec3::new(g, 0.0, -g),
            Vec3::new(g, 0.0, g),
        ],
        [
            Vec3::new(-g, 0.0, -g),
            Vec3::new(g, 0.0, g),
            Vec3::new(-g, 0.0, g),
        ],
    ];
    let mut tris = ground.to_vec();
    tris.extend(cuboid(Vec3::new(-1.0, 0.0, -1.0), Vec3::new(1.0, 2.0, 1.0)));
    tris
}

fn index(scene: &Scene) -> Index<Occupancy> {
    let params = FrameParams {
        resolution: 128,
        slices: 127,
    };
    Index::build(scene, DirectionSet::new(8).unwrap(), params)
}

fn options(variant: Variant) -> QueryOptions {
    QueryOptions {
        variant,
        ..QueryOptions::default()
    }
}

/// Points on the ground away from the box, with upward directions of at
/// least `min_elevation` degrees, lengths 0.5–5 m.
fn rays_leaving_ground(n: usize, min_elevation: f64) -> Vec<(Vec3, Vec3)> {
    let mut rng = Pcg64::seed_from_u64(5);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let p0 = Vec3::new(
            rng.random_range(-9.0..9.0),
            0.0,
            rng.random_range(-9.0..9.0),
        );
        if p0.x.abs() < 7.0 && p0.z.abs() < 7.0 {
            continue; // keep well away from the box: only the ground is near
        }
        let elevation = rng.random_range(min_elevation..90.0f64).to_radians();
        let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
        let d = DVec3::new(
            azimuth.cos() * elevation.cos(),
            elevation.sin(),
            azimuth.sin() * elevation.cos(),
        );
        let p1 = p0 + (d * rng.random_range(0.5..5.0)).as_vec3();
        if p1.x.abs() < 10.0 && p1.z.abs() < 10.0 {
            out.push((p0, p1));
        }
    }
    out
}

#[test]
fn rays_leaving_the_ground_are_free() {
    let triangles = ground_box();
    let scene = scene_of(&triangles);
    let index = index(&scene);
    let reference = Reference::new(&scene);
    // The default frees rays at 30° and more; a larger tolerance, grazing ones.
    let cases = [
        (30.0, Variant::Midpoint, 3.0),
        (30.0, Variant::Traced, 3.0),
        (12.0, Variant::Traced, 8.0),
    ];
    for (min_elevation, variant, tolerance) in cases {
        let o = QueryOptions {
            variant,
            endpoint_tolerance: tolerance,
        };
        let rays = rays_leaving_ground(2_000, min_elevation);
        let blocked = rays
            .iter()
            .filter(|(p0, p1)| index.occluded(&local(&scene, *p0, *p1), &o))
            .count();
        let exact = rays.iter().filter(|(p0, p1)| {
            let s = local(&scene, *p0, *p1);
            reference.occluded(s.p0, s.p1)
        });
        assert_eq!(
            exact.count(),
            0,
            "the exact reference must not see the ground it starts on"
        );
        assert_eq!(
            blocked,
            0,
            "{variant:?}: {blocked} of {} rays leaving the ground at ≥ {min_elevation}° blocked",
            rays.len()
        );
    }
}

#[test]
fn a_segment_through_a_wall_is_occluded() {
    let scene = scene_of(&ground_box());
    let index = index(&scene);
    for variant in VARIANTS {
        let through = local(&scene, Vec3::new(5.0, 1.0, 0.3), Vec3::new(-5.0, 1.2, -0.2));
        assert!(index.occluded(&through, &options(variant)), "{variant:?}");
        let above = local(&scene, Vec3::new(5.0, 3.0, 0.0), Vec3::new(-5.0, 3.0, 0.0));
        assert!(!index.occluded(&above, &options(variant)), "{variant:?}");
        assert_eq!(index.visibility(&through, &options(variant)), 0.0);
        assert_eq!(index.visibility(&above, &options(variant)), 1.0);
    }
}

fn random_segments(n: usize, seed: u64) -> Vec<(Vec3, Vec3)> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut p = || {
        Vec3::new(
            rng.random_range(-11.0..11.0),
            rng.random_range(-1.0..3.0),
            rng.random_range(-11.0..11.0),
        )
    };
    (0..n).map(|_| (p(), p())).collect()
}

#[test]
fn answers_are_symmetric_in_the_ends() {
    let scene = scene_of(&ground_box());
    let index = index(&scene);
    for variant in VARIANTS {
        for (p0, p1) in random_segments(20_000, 9) {
            let (a, b) = (local(&scene, p0, p1), local(&scene, p1, p0));
            let o = options(variant);
            assert_eq!(
                index.occluded(&a, &o),
                index.occluded(&b, &o),
                "{variant:?} {p0} {p1}"
            );
            assert_eq!(
                index.visibility(&a, &o),
                index.visibility(&b, &o),
                "{variant:?} {p0} {p1}"
            );
        }
    }
}

/// Segment ends on a 1/4 grid: exact in f32 at an offset of 10^6 and after scaling by 2^-10.
fn grid_segments(n: usize) -> Vec<(Vec3, Vec3)> {
    let mut rng = Pcg64::seed_from_u64(13);
    let mut p = || {
        Vec3::new(
            rng.random_range(-44..44) as f32,
            rng.random_range(-4..12) as f32,
            rng.random_range(-44..44) as f32,
        ) * 0.25
    };
    (0..n).map(|_| (p(), p())).collect()
}

fn answers(
    triangles: &[[Vec3; 3]],
    segments: &[(Vec3, Vec3)],
    offset: f32,
    scale: f32,
) -> Vec<(bool, bool, f64)> {
    let scene = scene_moved(triangles, offset, scale);
    let index = index(&scene);
    let reference = Reference::new(&scene);
    segments
        .iter()
        .map(|&(p0, p1)| {
            let move_point = |p: Vec3| p * scale + Vec3::splat(offset);
            let s = local(&scene, move_point(p0), move_point(p1));
            (
                index.occluded(&s, &options(Variant::Midpoint)),
                index.occluded(&s, &options(Variant::Traced)),
                index.visibility(&s, &options(Variant::Traced))
                    + reference.occluded(s.p0, s.p1) as u8 as f64 * 10.0,
            )
        })
        .collect()
}

#[test]
fn translation_and_scaling_change_no_answer() {
    let triangles = ground_box();
    let segments = grid_segments(5_000);
    let base = answers(&triangles, &segments, 0.0, 1.0);
    assert!(
        base.iter().any(|a| a.0) && base.iter().any(|a| !a.0),
        "the workload must mix answers"
    );
    for (offset, scale) in [
        (1e6, 1.0),
        (-1e6, 1.0),
        (0.0, (-10f32).exp2()),
        (0.0, 1024.0),
    ] {
        let moved = answers(&triangles, &segments, offset, scale);
        let differ = moved.iter().zip(&base).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ, 0,
            "{differ} answers change after translating by {offset} and scaling by {scale}"
        );
    }
}

#[test]
fn degenerate_and_non_finite_triangles_are_dropped() {
    let mut triangles = ground_box();
    let p = Vec3::new(1.0, 2.0, 3.0);
    triangles.push([p, p, Vec3::ONE]);
    triangles.push([Vec3::ZERO, Vec3::X, Vec3::X * 2.0]);
    triangles.push([Vec3::ZERO, Vec3::new(f32::NAN, 0.0, 0.0), Vec3::Y]);
    triangles.push([Vec3::ZERO, Vec3::new(0.0, f32::INFINITY, 0.0), Vec3::Y]);
    let scene = scene_of(&triangles);
    assert_eq!(scene.stats.triangles_read, 18);
    assert_eq!(scene.stats.dropped_degenerate, 2);
    assert_eq!(scene.stats.dropped_non_finite, 2);
    assert_eq!(scene.triangles.len(), 14);
    assert_eq!(scene.world_bounds().max, DVec3::new(10.0, 2.0, 10.0));
}

#[test]
fn bad_segments_are_errors_and_trivial_ones_free() {
    let scene = scene_of(&ground_box());
    let nan = Vec3::new(f32::NAN, 0.0, 0.0);
    assert!(matches!(
        Segment::new(nan, Vec3::ONE).to_local(scene.origin),
        Err(QueryError::NonFinite(_))
    ));
    assert!(matches!(
        Segment::new(Vec3::ONE, Vec3::splat(f32::INFINITY)).to_local(scene.origin),
        Err(QueryError::NonFinite(_))
    ));
    assert!(matches!(
        Segment::new(Vec3::ONE, Vec3::splat(3e38)).to_local(scene.origin),
        Err(QueryError::OutOfRange(_))
    ));
    let index = index(&scene);
    for variant in VARIANTS {
        let o = options(variant);
        let inside_box = Vec3::new(0.0, 1.0, 0.0);
        assert!(
            !index.occluded(&local(&scene, inside_box, inside_box), &o),
            "zero length"
        );
        let far = local(
            &scene,
            Vec3::new(100.0, 50.0, 0.0),
            Vec3::new(100.0, -50.0, 0.0),
        );
        assert!(!index.occluded(&far, &o), "outside the bounds");
        let huge = local(&scene, Vec3::splat(-1e17), Vec3::splat(1e17));
        assert!(index.occluded(&huge, &o), "a huge segment through the box");
    }
}

/// Measurement, not a test: the share of rays leaving the ground that each
/// endpoint tolerance lets the surface block, by elevation. Run with
/// `cargo test --release --test segments tolerance_sweep -- --ignored --nocapture`.
#[test]
#[ignore]
fn tolerance_sweep() {
    let scene = scene_of(&ground_box());
    let index = index(&scene);
    let bands = [
        (5.0, 10.0),
        (10.0, 20.0),
        (20.0, 30.0),
        (30.0, 45.0),
        (45.0, 90.0),
    ];
    println!("variant   tolerance  blocked % by elevation band {bands:?}");
    for variant in VARIANTS {
        for tolerance in [0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0] {
            let o = QueryOptions {
                variant,
                endpoint_tolerance: tolerance,
            };
            let row: Vec<String> = bands
                .iter()
                .map(|&(lo, hi)| {
                    let rays: Vec<_> = rays_leaving_ground(2_000, lo)
                        .into_iter()
                        .filter(|(p0, p1)| {
                            ((p1.y - p0.y) / (*p1 - *p0).length()).asin().to_degrees() < hi as f32
                        })
                        .collect();
                    let blocked = rays
                        .iter()
                        .filter(|(p0, p1)| index.occluded(&local(&scene, *p0, *p1), &o))
                        .count();
                    format!("{:6.2}", 100.0 * blocked as f64 / rays.len() as f64)
                })
                .collect();
            println!("{variant:?}  {tolerance:4.1}  {}", row.join(" "));
        }
    }
}

/// An answerer that counts its answers and cancels the batch at the first.
struct CancelsAtFirst<'a, A> {
    inner: A,
    calls: &'a AtomicUsize,
    cancel: &'a Cancel,
}

impl<A: Answerer> Answerer for CancelsAtFirst<'_, A> {
    fn answer(&self, segment: &LocalSegment) -> Answer {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.cancel.cancel();
        self.inner.answer(segment)
    }
}

/// A cancelled segment batch stops within a block per thread; an uncancelled
/// one answers as an uncancellable one does; one cancelled before it starts
/// answers nothing.
#[test]
fn a_cancelled_segment_batch_stops_within_a_block() {
    let scene = scene_of(&ground_box());
    let index = index(&scene);
    let segments: Vec<LocalSegment> = random_segments(4 * BLOCK, 21)
        .into_iter()
        .map(|(p0, p1)| local(&scene, p0, p1))
        .collect();
    let o = options(Variant::Traced);
    let fresh = Cancel::new();
    for directions in [DirectionMode::Nearest, DirectionMode::Interpolated] {
        let answerer = index.answerer(o, directions);
        assert_eq!(
            answerer.answer_batch_until(&segments, &fresh),
            Ok(answerer.answer_batch(&segments))
        );
    }
    let threads = 2;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let many: Vec<LocalSegment> = segments.iter().cycle().take(64 * BLOCK).copied().collect();
    let (calls, cancel) = (AtomicUsize::new(0), Cancel::new());
    let counting = CancelsAtFirst {
        inner: index.answerer(o, DirectionMode::Nearest),
        calls: &calls,
        cancel: &cancel,
    };
    let answered = pool.install(|| counting.answer_batch_until(&many, &cancel));
    assert_eq!(answered, Err(Cancelled));
    let drawn = calls.load(Ordering::Relaxed);
    assert!(drawn <= threads * BLOCK, "{drawn} segments answered");
    let before = index
        .answerer(o, DirectionMode::Nearest)
        .answer_batch_until(&segments, &cancel);
    assert_eq!(before, Err(Cancelled));
}

/// A batch answers each segment as the per-segment path does, bit for bit,
/// for the discrete index in both direction modes and for the reference:
/// nearest, `occluded` is the index's own answer; interpolated, the
/// visibility is kept and a segment counts occluded when less than half of
/// the weight sees it free.
#[test]
fn batches_answer_as_their_segments_do() {
    let scene = scene_of(&ground_box());
    let (index, reference) = (index(&scene), Reference::new(&scene));
    let segments: Vec<LocalSegment> = random_segments(3 * BLOCK + 17, 5)
        .into_iter()
        .map(|(p0, p1)| local(&scene, p0, p1))
        .collect();
    for variant in VARIANTS {
        let o = options(variant);
        let nearest = index
            .answerer(o, DirectionMode::Nearest)
            .answer_batch(&segments);
        let expected: Vec<bool> = segments.iter().map(|s| index.occluded(s, &o)).collect();
        assert_eq!(nearest.occluded, expected, "{variant:?}");
        assert_eq!(nearest.visibility, None, "{variant:?}: all or nothing");
        let interpolated = index
            .answerer(o, DirectionMode::Interpolated)
            .answer_batch(&segments);
        let visibility: Vec<f64> = segments.iter().map(|s| index.visibility(s, &o)).collect();
        let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let graded: Vec<f32> = visibility.iter().map(|&v| v as f32).collect();
        assert_eq!(
            interpolated.visibility.as_deref().map(bits),
            Some(bits(&graded)),
            "{variant:?}"
        );
        let majority: Vec<bool> = visibility.iter().map(|&v| v < 0.5).collect();
        assert_eq!(interpolated.occluded, majority, "{variant:?}");
    }
    let exact = reference.answer_batch(&segments);
    let expected: Vec<bool> = segments
        .iter()
        .map(|s| reference.occluded(s.p0, s.p1))
        .collect();
    assert_eq!(exact.occluded, expected);
    assert!(expected.iter().any(|&o| o) && expected.iter().any(|&o| !o));
    let free: Vec<f32> = expected
        .iter()
        .map(|&o| if o { 0.0 } else { 1.0 })
        .collect();
    assert_eq!(exact.into_visibility(), free);
}

/// `occluded_in` answers on the same cut part of a segment as `occluded`:
/// in the nearest frame the two agree however far the segment reaches.
#[test]
fn answers_in_one_frame_apply_the_far_end_cut() {
    let scene = scene_of(&ground_box());
    let index = index(&scene);
    let through = local(
        &scene,
        Vec3::new(0.1, 0.5, -1e12),
        Vec3::new(-0.1, 0.5, 1e12),
    );
    let beside = local(
        &scene,
        Vec3::new(0.1, 9.0, -1e12),
        Vec3::new(-0.1, 9.0, 1e12),
    );
    for variant in VARIANTS {
        let o = options(variant);
        for (seg, blocked) in [(through, true), (beside, false)] {
            let k = index.directions.nearest(seg.p1 - seg.p0);
            assert_eq!(index.occluded(&seg, &o), blocked, "{variant:?}");
            assert_eq!(index.occluded_in(k, &seg, &o), blocked, "{variant:?}");
        }
    }
}

/// Endpoint tolerances are finite and ≥ 0: a negative one would extend
/// segments past their ends, an infinite one answer every segment free.
#[test]
fn tolerances_that_are_not_finite_or_negative_are_errors() {
    for good in [0.0, DEFAULT_ENDPOINT_TOLERANCE, 1e6] {
        assert_eq!(check_tolerance(good), Ok(good));
    }
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0, -1e-300] {
        assert!(
            matches!(check_tolerance(bad), Err(QueryError::Tolerance(_))),
            "{bad}"
        );
    }
}
