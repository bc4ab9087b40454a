//! Microbenchmarks of the query's inner steps (criterion):
//!
//! * `mapping` — a segment to (direction, pixel, slices): the nearest
//!   member of the direction set, then both ends in that frame's voxel
//!   coordinates; the fixed cost of every segment query;
//! * `column/<encoding>` — one column question (is any of slices s1..=s2 of
//!   pixel (i, j) occupied?) in each encoding of the same sliced frame;
//! * `batch/<variant>/<path>` — 64 Ki random segments answered by the
//!   batch engine (`engine`) and one by one (`per-segment`), nearest
//!   direction, on the run-tile index at the default sizing, one thread;
//! * `modes/<mode>/<workload>` — 64 Ki uniform segments and ambient-occlusion
//!   rays classified and answered in each mode (the walk, its proofs and
//!   the exact casts it needs) on a proven run-tile index (r = 8, default
//!   sizing), one thread;
//! * `pencil/S` — the pencil estimator's own cost (Sobol sampling, region
//!   mapping, replicate sums, interval) with a trivial segment oracle, so
//!   what is left in a real pencil is the segment queries;
//! * `pencils/<method>` — 256 point → light pencils at S = 64 from lit
//!   surface points to the light under the scene's top, answered by samples
//!   and by coarse rays on the run-tile index at the default sizing, one
//!   thread (the pyramids built once, outside the timing).
//!
//! Run with `cargo bench --bench micro`; the scene is the sample `5trees`,
//! built in memory.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use glam::DVec3;
use qvis::direction::{DirectionSet, LANES};
use qvis::encoding::{Codec, Columns, EncodingKind, FrameColumns, RunTiles};
use qvis::frame::{Frame, FrameSizing};
use qvis::query::coarse::Pyramids;
use qvis::query::pencil::shape::Shape;
use qvis::query::pencil::{self, Method, PencilQuery, SegmentAnswer};
use qvis::query::per_segment;
use qvis::query::{
    Answerer, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Hybrid, Index, LocalSegment, Mode, Never,
    QueryOptions, Variant,
};
use qvis::reference::Reference;
use qvis::scene::{LoadStats, Scene, samples};
use qvis::slice::{SliceRule, cpu};
use qvis::workload;

/// Queries per timed batch.
const BATCH: usize = 4096;

fn five_trees() -> Scene {
    let world: Vec<[DVec3; 3]> = samples::sample_triangles("5trees")
        .expect("5trees is a sample")
        .iter()
        .map(|t| t.map(|p| p.as_dvec3()))
        .collect();
    Scene::from_world("5trees", &world, LoadStats::default())
}

/// The pool the batch benchmarks run on: one thread.
fn one_thread() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a thread pool")
}

fn mapping(c: &mut Criterion) {
    let scene = five_trees();
    let set = DirectionSet::new(13).expect("valid resolution");
    let sizing = FrameSizing::default_for(&scene);
    let frames: Vec<Frame> = (0..set.len())
        .map(|k| Frame::sized(&scene, set.direction(k), sizing))
        .collect();
    let segments = workload::uniform_in_box(&scene.local_bounds, BATCH, 1);
    let digest = |s: &LocalSegment, k: usize| {
        let frame = &frames[k];
        let (q0, q1) = (frame.to_voxel(s.p0), frame.to_voxel(s.p1));
        let mid = (q0 + q1) * 0.5;
        k as u64 + mid.x as u64 + q0.z.min(q1.z) as u64
    };
    let mut group = c.benchmark_group("mapping");
    group.throughput(Throughput::Elements(BATCH as u64));
    group.bench_function("nearest+to_voxel", |b| {
        b.iter(|| {
            let mut acc = 0u64;
            for s in &segments {
                acc = acc.wrapping_add(digest(s, set.nearest(s.p1 - s.p0)));
            }
            black_box(acc)
        })
    });
    // The engine's way: the nearest directions of LANES segments at once.
    group.bench_function("nearest_lanes+to_voxel", |b| {
        b.iter(|| {
            let mut acc = 0u64;
            for lane in segments.chunks_exact(LANES) {
                let lines = std::array::from_fn(|l| lane[l].p1 - lane[l].p0);
                for (s, k) in lane.iter().zip(set.nearest_lanes(&lines)) {
                    acc = acc.wrapping_add(digest(s, k));
                }
            }
            black_box(acc)
        })
    });
    group.finish();
}

fn columns(c: &mut Criterion) {
    let scene = five_trees();
    let frame = Frame::sized(&scene, DVec3::Y, FrameSizing::default_for(&scene));
    let grid = cpu::slice_with(&scene, &frame, SliceRule::Sampled);
    let rays = qvis::workload::column_queries(&frame, BATCH, 1);
    let mut group = c.benchmark_group("column");
    group.throughput(Throughput::Elements(BATCH as u64));
    for kind in EncodingKind::ALL {
        let encoded = FrameColumns::build(kind, &grid);
        group.bench_with_input(
            BenchmarkId::from_parameter(kind.name()),
            &encoded,
            |b, e| {
                b.iter(|| {
                    rays.iter()
                        .filter(|&&(i, j, s1, s2)| e.occluded(i, j, s1, s2))
                        .count()
                })
            },
        );
    }
    group.finish();
}

fn batch(c: &mut Criterion) {
    let scene = five_trees();
    let set = DirectionSet::new(13).expect("valid resolution");
    let index = Index::build_with(
        &scene,
        set,
        FrameSizing::default_for(&scene),
        SliceRule::Conservative,
    )
    .map_columns(RunTiles::build);
    let segments = workload::uniform_in_box(&scene.local_bounds, 1 << 16, 1);
    let pool = one_thread();
    let mut group = c.benchmark_group("batch");
    group.throughput(Throughput::Elements(segments.len() as u64));
    for variant in [Variant::Midpoint, Variant::Traced] {
        let options = QueryOptions {
            variant,
            ..QueryOptions::default()
        };
        let answerer = index.answerer(options, DirectionMode::Nearest);
        group.bench_function(format!("{}/engine", variant.name()), |b| {
            b.iter(|| pool.install(|| answerer.answer_batch(&segments)))
        });
        group.bench_function(format!("{}/per-segment", variant.name()), |b| {
            b.iter(|| pool.install(|| per_segment(&answerer, &segments, &Never)))
        });
    }
    group.finish();
}

fn modes(c: &mut Criterion) {
    let scene = five_trees();
    let set = DirectionSet::new(8).expect("valid resolution");
    let sizing = FrameSizing::default_for(&scene);
    let index =
        Index::build_proven(&scene, set, sizing, SliceRule::Sampled).map_columns(RunTiles::build);
    let reference = Reference::new(&scene);
    let n = 1 << 16;
    let workloads = [
        (
            "uniform",
            workload::uniform_in_box(&scene.local_bounds, n, 1),
        ),
        (
            "ambient-occlusion",
            workload::ambient_occlusion(&scene.triangles, &scene.local_bounds, n, 2),
        ),
    ];
    let pool = one_thread();
    let mut group = c.benchmark_group("modes");
    group.throughput(Throughput::Elements(n as u64));
    for mode in [Mode::Approximate, Mode::Certified] {
        let hybrid = Hybrid::new(&index, &reference, mode, DEFAULT_ENDPOINT_TOLERANCE)
            .expect("a proven index");
        for (what, segments) in &workloads {
            group.bench_function(format!("{}/{what}", mode.name()), |b| {
                b.iter(|| pool.install(|| hybrid.answer_batch(segments)))
            });
        }
    }
    group.finish();
}

fn pencils(c: &mut Criterion) {
    let scene = five_trees();
    let index = Index::build_with(
        &scene,
        DirectionSet::new(13).expect("valid resolution"),
        FrameSizing::default_for(&scene),
        SliceRule::Sampled,
    )
    .map_columns(RunTiles::build);
    let pyramids = Pyramids::build(&index);
    let light = workload::AreaLight::overhead(&scene.local_bounds);
    let queries = workload::pencils(&scene, &light, workload::PencilEnds::Point, 256, 64, 1);
    let pool = one_thread();
    let mut group = c.benchmark_group("pencils");
    group.throughput(Throughput::Elements(queries.len() as u64));
    for method in [Method::Samples, Method::Coarse] {
        let asked: Vec<PencilQuery> = queries
            .iter()
            .map(|q| PencilQuery {
                method: Some(method),
                ..q.clone()
            })
            .collect();
        let name = format!("{method:?}").to_lowercase();
        group.bench_function(name, |b| {
            b.iter(|| {
                pool.install(|| {
                    pencil::approximate_all(
                        &index,
                        &pyramids,
                        None,
                        &asked,
                        DEFAULT_ENDPOINT_TOLERANCE,
                    )
                })
            })
        });
    }
    group.finish();
}

fn pencil(c: &mut Criterion) {
    let mut group = c.benchmark_group("pencil");
    for samples in [16u32, 64, 256] {
        let query = PencilQuery {
            from: Shape::Point {
                position: [0.0, 0.0, 0.0],
                normal: Some([0.0, 1.0, 0.0]),
            },
            to: Shape::Parallelogram {
                corner: [-4.0, 10.0, -4.0],
                edges: [[8.0, 0.0, 0.0], [0.0, 0.0, 8.0]],
            },
            samples: Some(samples),
            tolerance: None,
            max_samples: None,
            seed: 7,
            directions: Default::default(),
            variant: None,
            method: None,
            mode: None,
        };
        let pencil = query.validate(DVec3::ZERO).expect("a valid pencil");
        group.throughput(Throughput::Elements(u64::from(samples)));
        group.bench_with_input(BenchmarkId::from_parameter(samples), &pencil, |b, p| {
            b.iter(|| p.estimate(|_, _| SegmentAnswer::settled(1.0)))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    targets = mapping, columns, batch, modes, pencil, pencils
}
criterion_main!(benches);
