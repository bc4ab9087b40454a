//! Accuracy against the exact reference on the sample scenes.

mod common;
use common::scenes::sample;

use glam::DVec3;
use qvis::direction::DirectionSet;
use qvis::frame::FrameParams;
use qvis::query::{Index, QueryOptions, Variant};
use qvis::reference::Reference;
use qvis::slice::SliceRule;
use qvis::stats::{Confusion, StatsConfig, measure};
use qvis::workload;

/// The floor for 5trees at the default parameters (8 × 8 cells per cube face,
/// 128 pixels, 127 slices, endpoint tolerance 3) on 100,000 random segments.
///
/// Why these bounds: conservative slicing marks every voxel a triangle meets,
/// so at 0.31 m pixels a crown of 3 mm needles and leaves is a solid blob and
/// the 40 m ground a 0.3–0.4 m slab; every segment passing that close to
/// geometry is called occluded. Measured: traced 14.7% wrong (13.0% false
/// occluded), midpoint 18.0%. The bounds leave about a third of headroom for
/// changes of sampling, not for regressions of kind. False-free answers of the
/// traced variant come only from the endpoint trim (3 voxel edges at each
/// end), measured at 1.7%.
#[test]
fn five_trees_accuracy_floor() {
    let config = StatsConfig {
        slicing: SliceRule::Conservative,
        ..StatsConfig::default()
    };
    let report = measure(&sample("5trees"), &config).unwrap();
    let rate = |name: &str| report.confusion(name).unwrap();
    let (traced, midpoint) = (rate("traced"), rate("midpoint"));
    assert!(
        traced.rate() < 0.20,
        "traced misclassifies {:.2}%",
        100.0 * traced.rate()
    );
    assert!(
        midpoint.rate() < 0.25,
        "midpoint misclassifies {:.2}%",
        100.0 * midpoint.rate()
    );
    assert!(
        traced.false_free_rate() < 0.025,
        "traced false free {:.2}%",
        100.0 * traced.false_free_rate()
    );
}

/// Without an endpoint trim the traced variant visits every voxel the segment
/// passes through, and every triangle the segment meets occupies one of them:
/// it never calls an occluded segment free.
#[test]
fn traced_without_tolerance_is_conservative() {
    for name in ["5trees", "pinetree", "thin_walls"] {
        let scene = sample(name);
        let index = Index::build(
            &scene,
            DirectionSet::new(6).unwrap(),
            FrameParams::default(),
        );
        let reference = Reference::new(&scene);
        let segments = workload::uniform_in_box(&scene.local_bounds, 30_000, 4);
        let options = QueryOptions {
            variant: Variant::Traced,
            endpoint_tolerance: 0.0,
        };
        let approx: Vec<bool> = segments
            .iter()
            .map(|s| index.occluded(s, &options))
            .collect();
        let exact: Vec<bool> = segments
            .iter()
            .map(|s| reference.occluded(s.p0, s.p1))
            .collect();
        let c = Confusion::of(&approx, &exact);
        assert_eq!(
            c.false_free, 0,
            "{name}: {} occluded segments called free",
            c.false_free
        );
        assert!(
            c.false_occluded < c.segments,
            "{name}: not everything is occluded"
        );
    }
}

/// Does the segment meet the solid box [lo, hi] (slab test)?
fn meets_solid_box(p0: DVec3, p1: DVec3, lo: DVec3, hi: DVec3) -> bool {
    let d = p1 - p0;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for axis in 0..3 {
        if d[axis] == 0.0 {
            if p0[axis] < lo[axis] || p0[axis] > hi[axis] {
                return false;
            }
            continue;
        }
        let (a, b) = (
            (lo[axis] - p0[axis]) / d[axis],
            (hi[axis] - p0[axis]) / d[axis],
        );
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    t0 <= t1
}

/// A segment the traced variant calls occluded passes through an occupied
/// voxel, so it comes within one voxel diagonal of a triangle: on ground_box
/// it meets the ground or the box dilated by that diagonal.
#[test]
fn traced_false_occlusion_stays_within_a_voxel_of_geometry() {
    let scene = sample("ground_box");
    let index = Index::build(
        &scene,
        DirectionSet::new(6).unwrap(),
        FrameParams::default(),
    );
    let diagonal = index
        .frames
        .iter()
        .map(|f| f.voxel.length())
        .fold(0.0, f64::max);
    let local = |p: DVec3| p - scene.origin;
    let r = DVec3::splat(diagonal);
    let ground = (
        local(DVec3::new(-10.0, 0.0, -10.0)) - r,
        local(DVec3::new(10.0, 0.0, 10.0)) + r,
    );
    let cube = (
        local(DVec3::new(-1.0, 0.0, -1.0)) - r,
        local(DVec3::new(1.0, 2.0, 1.0)) + r,
    );
    let options = QueryOptions {
        variant: Variant::Traced,
        endpoint_tolerance: 0.0,
    };
    let segments = workload::uniform_in_box(&scene.local_bounds, 30_000, 8);
    let mut occluded = 0;
    for s in &segments {
        if index.occluded(s, &options) {
            occluded += 1;
            let near = [ground, cube]
                .iter()
                .any(|&(lo, hi)| meets_solid_box(s.p0, s.p1, lo, hi));
            assert!(
                near,
                "{s:?} is occluded yet more than a voxel diagonal ({diagonal}) from every triangle"
            );
        }
    }
    assert!(
        occluded > 1000,
        "the workload must exercise occlusion ({occluded})"
    );
}

/// Finer frames answer better.
#[test]
fn finer_frames_reduce_the_error() {
    let scene = sample("pinetree");
    let rate = |resolution, slices| {
        let config = StatsConfig {
            frame: FrameParams { resolution, slices },
            segments: 30_000,
            ..StatsConfig::default()
        };
        let report = measure(&scene, &config).unwrap();
        report.confusion("traced").unwrap().rate()
    };
    let (coarse, fine) = (rate(64, 63), rate(256, 255));
    assert!(
        fine < coarse * 0.8,
        "traced error at 256: {fine}, at 64: {coarse}"
    );
}

/// The sampled rule on 5trees at the default parameters: it keeps thin
/// geometry in proportion to its coverage instead of filling every voxel a
/// needle touches. Measured: traced 7.9% wrong (2.2% false occluded, 5.7%
/// false free), midpoint 10.9%; the bounds leave a third of headroom.
#[test]
fn five_trees_sampled_accuracy_floor() {
    let config = StatsConfig {
        slicing: SliceRule::Sampled,
        ..StatsConfig::default()
    };
    let report = measure(&sample("5trees"), &config).unwrap();
    let rate = |name: &str| report.confusion(name).unwrap();
    assert!(
        rate("traced").rate() < 0.11,
        "traced misclassifies {:.2}%",
        100.0 * rate("traced").rate()
    );
    assert!(
        rate("midpoint").rate() < 0.15,
        "midpoint misclassifies {:.2}%",
        100.0 * rate("midpoint").rate()
    );
}
