//! `qvis serve` end to end over real HTTP on 127.0.0.1:0, through
//! [`qvis::client::Client`]: every endpoint, both encodings where there are
//! two, answers equal to the library's on the archive the server wrote, bad
//! input, limits, a rebuild under load, restarts, overload and the token.
//!
//! Each test runs its own server (`common::server`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier, mpsc};
use std::time::{Duration, Instant};

use glam::Vec3;
use qvis::archive::Archive;
use qvis::client::{Client, ClientError, Ray, SceneStatus, SegmentOptions};
use qvis::frame::DEFAULT_DIAGONAL_VOXELS;
use qvis::query::pencil::shape::Shape;
use qvis::query::pencil::{self, Method, PencilAnswer, PencilQuery};
use qvis::query::{
    Answerer, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Hybrid, Mode, QueryOptions, Segment,
    Variant,
};
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::server::{BuildRequest, Config, JobInfo, JobState};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

mod common;
use common::scenes::{answered_by_lines, sample_path};
use common::server::{Folders, TestServer, WAIT, path_text, status_of, wait_for};

// ---------------------------------------------------------------- queries

/// A coordinate on a 1/64 grid: exact in f32 and in JSON's decimal text.
fn grid(rng: &mut Pcg64, lo: f32, hi: f32) -> f32 {
    (rng.random_range(lo..hi) * 64.0).round() / 64.0
}

/// Segments with both ends in the box [lo, hi].
fn segments_in(seed: u64, n: usize, lo: Vec3, hi: Vec3) -> Vec<Segment> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let point = |rng: &mut Pcg64| {
        Vec3::new(
            grid(rng, lo.x, hi.x),
            grid(rng, lo.y, hi.y),
            grid(rng, lo.z, hi.z),
        )
    };
    (0..n)
        .map(|_| Segment::new(point(&mut rng), point(&mut rng)))
        .collect()
}

/// Segments around ground_box's 2 m box, some dipping under the ground.
fn ground_box_segments(seed: u64, n: usize) -> Vec<Segment> {
    segments_in(
        seed,
        n,
        Vec3::new(-6.0, -0.5, -6.0),
        Vec3::new(6.0, 3.0, 6.0),
    )
}

/// Rays from above ground_box's ground, finite and infinite.
fn ground_box_rays(seed: u64, n: usize) -> Vec<Ray> {
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let origin = [
                grid(&mut rng, -6.0, 6.0),
                grid(&mut rng, 0.25, 3.0),
                grid(&mut rng, -6.0, 6.0),
            ];
            let mut direction = [
                grid(&mut rng, -1.0, 1.0),
                grid(&mut rng, -1.0, 0.5),
                grid(&mut rng, -1.0, 1.0),
            ];
            // At least 1/2 along some axis: an infinite ray's far point then
            // clips to the bounds, and 200 units reach past the scene.
            if direction.iter().all(|c| c.abs() < 0.5) {
                direction[0] = 0.75;
            }
            let tfar = match k % 4 {
                0 => f32::INFINITY,
                _ => grid(&mut rng, 1.0, 12.0),
            };
            Ray {
                origin,
                direction,
                tnear: if k % 3 == 0 { 0.25 } else { 0.0 },
                tfar,
            }
        })
        .collect()
}

/// Infinite horizontal rays from a 6 m circle around ground_box's box,
/// between the ground and the box's top, aimed at points near it.
fn level_rays(seed: u64, n: usize) -> Vec<Ray> {
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let angle = rng.random_range(0.0..std::f32::consts::TAU);
            let y = grid(&mut rng, 0.25, 1.75);
            let origin = [6.0 * angle.cos(), y, 6.0 * angle.sin()];
            let target = [grid(&mut rng, -3.0, 3.0), y, grid(&mut rng, -3.0, 3.0)];
            let direction: [f32; 3] = std::array::from_fn(|a| (target[a] - origin[a]) / 6.0);
            Ray {
                origin,
                direction,
                tnear: 0.0,
                tfar: f32::INFINITY,
            }
        })
        .collect()
}

/// A ray's segment, computed as the server does (f32 arithmetic).
fn ray_segment(ray: &Ray) -> Segment {
    let (o, d) = (
        Vec3::from_array(ray.origin),
        Vec3::from_array(ray.direction),
    );
    Segment::new(o + d * ray.tnear, o + d * ray.tfar)
}

/// The library's answers on the server's archive, in world coordinates.
fn library_occluded(archive: &Archive, segments: &[Segment], options: &QueryOptions) -> Vec<bool> {
    let index = archive.index();
    segments
        .iter()
        .map(|s| index.occluded(&s.to_local(index.origin).unwrap(), options))
        .collect()
}

fn library_visibility(archive: &Archive, segments: &[Segment]) -> Vec<f32> {
    let index = archive.index();
    let options = QueryOptions::default();
    segments
        .iter()
        .map(|s| index.visibility(&s.to_local(index.origin).unwrap(), &options) as f32)
        .collect()
}

fn exact_occluded(scene: &Scene, segments: &[Segment]) -> Vec<bool> {
    let reference = Reference::new(scene);
    segments
        .iter()
        .map(|s| {
            let local = s.to_local(scene.origin).unwrap();
            reference.occluded(local.p0, local.p1)
        })
        .collect()
}

fn assert_close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-6, "{what}: query {k}: {x} vs {y}");
    }
}

// ---------------------------------------------------------------- tests

#[test]
fn health_readiness_listing_and_metrics() {
    let folders = Folders::with(&["ground_box", "thin_walls"]);
    let server = TestServer::start(&folders, &[]);
    let client = &server.client;
    client.health().unwrap();
    client.wait_ready(WAIT).unwrap();
    assert!(client.ready().unwrap());

    let scenes = client.scenes().unwrap();
    let names: Vec<&str> = scenes.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["ground_box", "thin_walls"]);
    for scene in &scenes {
        assert_eq!(scene.state, SceneStatus::Ready, "{scene:?}");
        assert_eq!(scene.job, None);
        let archive = scene.archive.as_ref().expect("archive details");
        assert_eq!((archive.directions, archive.direction_resolution), (48, 4));
        assert!(archive.build_seconds.is_some(), "built by this server");
        assert_eq!(archive.encoding, "runs");
    }
    let ground = client.scene("ground_box").unwrap();
    let archive = ground.archive.unwrap();
    assert_eq!(archive.triangles, 14);
    assert_eq!(archive.bounds, [[-10.0, 0.0, -10.0], [10.0, 2.0, 10.0]]);
    let on_disk = folders.archive("ground_box");
    assert_eq!(archive.archive_bytes, on_disk.size_bytes());

    let (status, message) = status_of(client.scene("nowhere"));
    assert_eq!(status, 404, "{message}");

    let jobs = client.jobs().unwrap();
    assert_eq!(jobs.len(), 2, "one initial build per scene: {jobs:?}");
    for job in &jobs {
        assert_eq!(job.state, JobState::Succeeded);
        assert_eq!(client.job(job.id).unwrap(), *job);
    }
    assert_eq!(status_of(client.job(999)).0, 404);
    let (status, _) = status_of(client.post_raw("/v1/nowhere", "application/json", b"{}"));
    assert_eq!(status, 404);

    client
        .segments_binary(
            "ground_box",
            &ground_box_segments(1, 10),
            &Default::default(),
        )
        .unwrap();
    let metrics = client.metrics().unwrap();
    for name in [
        "qvis_requests_total",
        "qvis_request_seconds",
        "qvis_segments_total 10",
        "qvis_jobs{state=\"succeeded\"} 2",
    ] {
        assert!(metrics.contains(name), "{name} in\n{metrics}");
    }
    server.stop();
}

#[test]
fn segments_and_rays_equal_the_library_in_both_encodings() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let archive = folders.archive("ground_box");
    let segments = ground_box_segments(2, 3000);
    let name = "ground_box";

    let default = SegmentOptions::default();
    let expected = library_occluded(&archive, &segments, &QueryOptions::default());
    let blocked = expected.iter().filter(|&&b| b).count();
    assert!(
        blocked > 300 && blocked < 2700,
        "{blocked} of 3000 blocked: a mixed workload"
    );
    assert_eq!(
        client.segments_json(name, &segments, &default).unwrap(),
        expected
    );
    assert_eq!(
        client.segments_binary(name, &segments, &default).unwrap(),
        expected
    );

    let midpoint = SegmentOptions {
        variant: Some(Variant::Midpoint),
        tolerance: Some(1.5),
        ..default
    };
    let options = QueryOptions {
        variant: Variant::Midpoint,
        endpoint_tolerance: 1.5,
    };
    let expected_midpoint = library_occluded(&archive, &segments, &options);
    assert_ne!(expected_midpoint, expected, "the options change answers");
    assert_eq!(
        client.segments_json(name, &segments, &midpoint).unwrap(),
        expected_midpoint
    );
    assert_eq!(
        client.segments_binary(name, &segments, &midpoint).unwrap(),
        expected_midpoint
    );

    let visibility = library_visibility(&archive, &segments);
    assert!(
        visibility.iter().any(|&v| v > 0.0 && v < 1.0),
        "partial visibilities"
    );
    assert_close(
        &client.visibility_json(name, &segments, &default).unwrap(),
        &visibility,
        "JSON",
    );
    assert_eq!(
        client.visibility_binary(name, &segments, &default).unwrap(),
        visibility
    );

    let exact = SegmentOptions {
        exact: true,
        ..default
    };
    let expected_exact = exact_occluded(&folders.scene(name), &segments);
    assert_eq!(
        client.segments_json(name, &segments, &exact).unwrap(),
        expected_exact
    );
    assert_eq!(
        client.segments_binary(name, &segments, &exact).unwrap(),
        expected_exact
    );
    let agree = expected
        .iter()
        .zip(&expected_exact)
        .filter(|(a, b)| a == b)
        .count();
    assert!(
        agree > 2700,
        "qvis agrees with the reference on {agree} of 3000"
    );

    // Rays: finite ones equal the library's segments; infinite ones equal
    // the same rays ending well beyond the scene.
    let rays = ground_box_rays(3, 2000);
    let by_binary = client.rays_binary(name, &rays, &default).unwrap();
    assert_eq!(client.rays_json(name, &rays, &default).unwrap(), by_binary);
    let finite: Vec<usize> = (0..rays.len())
        .filter(|&k| rays[k].tfar.is_finite())
        .collect();
    let finite_segments: Vec<Segment> = finite.iter().map(|&k| ray_segment(&rays[k])).collect();
    let expected_finite = library_occluded(&archive, &finite_segments, &QueryOptions::default());
    let got_finite: Vec<bool> = finite.iter().map(|&k| by_binary[k]).collect();
    assert_eq!(got_finite, expected_finite);
    // Infinite rays equal the same rays ending far beyond the scene, for
    // rays that leave it through empty space (horizontal ones, between the
    // ground and the box's top: see
    // `infinite_rays_leaving_through_geometry_are_occluded` for the others).
    let level = level_rays(4, 500);
    let infinite = client.rays_binary(name, &level, &default).unwrap();
    let long: Vec<Ray> = level.iter().map(beyond_the_scene).collect();
    assert_eq!(infinite, client.rays_binary(name, &long, &default).unwrap());
    assert_eq!(infinite, client.rays_json(name, &level, &default).unwrap());
    assert!(infinite.iter().any(|&b| b) && infinite.iter().any(|&b| !b));
    let exact_infinite = client.rays_binary(name, &level, &exact).unwrap();
    let agree = infinite
        .iter()
        .zip(&exact_infinite)
        .filter(|(a, b)| a == b)
        .count();
    assert!(
        agree > 480,
        "{agree} of 500 infinite rays agree with the reference"
    );

    // An empty batch is answered with nothing.
    assert!(
        client
            .segments_binary(name, &[], &default)
            .unwrap()
            .is_empty()
    );
    assert!(
        client
            .segments_json(name, &[], &default)
            .unwrap()
            .is_empty()
    );
    server.stop();
}

/// The same ray ending well beyond ground_box (a 28 m diagonal; the test
/// rays' directions are at least 1/2 long on some axis, so 100 m or more).
/// Segments in a mode: certified equals the exact reference and
/// approximate the library's, over JSON and binary, each with the class
/// counts; a mode does not combine with `interpolate`.
#[test]
fn modes_answer_as_the_library_with_class_counts() {
    let folders = Folders::with(&["ground_box"]);
    // 192 directions: enough cells under the light for snapped lines.
    let env = [
        ("QVIS__BUILD__PROOFS", "true"),
        ("QVIS__BUILD__DIRECTIONS", "8"),
    ];
    let server = TestServer::ready(&folders, &env);
    let client = &server.client;
    let name = "ground_box";
    let (scene, archive) = (folders.scene(name), folders.archive(name));
    let segments = ground_box_segments(7, 3000);
    let reference = Reference::new(&scene);
    let local: Vec<_> = segments
        .iter()
        .map(|s| s.to_local(scene.origin).unwrap())
        .collect();
    for mode in [Mode::Certified, Mode::Approximate] {
        let hybrid = Hybrid::new(
            archive.index(),
            &reference,
            mode,
            DEFAULT_ENDPOINT_TOLERANCE,
        );
        let expected = hybrid.unwrap().answer_batch(&local);
        let options = SegmentOptions {
            mode: Some(mode),
            ..SegmentOptions::default()
        };
        let (occluded, classes) = client
            .segments_classified(name, &segments, &options)
            .unwrap();
        assert_eq!(occluded, expected.occluded, "{mode:?}, JSON");
        assert_eq!(classes, expected.classes, "{mode:?}, JSON classes");
        let body = qvis::wire::encode_segments(&segments);
        let reply = client
            .post_raw(
                &format!("/v1/scenes/{name}/segments?{}", options.query_string()),
                "application/octet-stream",
                &body,
            )
            .unwrap();
        let bits = qvis::wire::decode_bitmask(&reply.body, segments.len()).unwrap();
        assert_eq!(bits, expected.occluded, "{mode:?}, binary");
        assert_eq!(reply.classes, expected.classes, "{mode:?}, binary classes");
    }
    assert_eq!(
        client
            .segments_json(
                name,
                &segments,
                &SegmentOptions {
                    mode: Some(Mode::Certified),
                    ..SegmentOptions::default()
                }
            )
            .unwrap(),
        exact_occluded(&scene, &segments)
    );
    let graded = SegmentOptions {
        mode: Some(Mode::Approximate),
        interpolate: true,
        ..SegmentOptions::default()
    };
    let (status, message) = status_of(client.visibility_json(name, &segments, &graded));
    assert_eq!(status, 400, "{message}");
    // Pencils in certified mode: the exact reference's answers on the same samples.
    let pencils = lit_pencils(&scene, 20, Mode::Certified);
    let visibilities = |pencils: &[PencilQuery], exact| -> Vec<f64> {
        let answers = client.pencils(name, pencils, exact).unwrap();
        answers.into_iter().map(|a| a.unwrap().visibility).collect()
    };
    let without_mode: Vec<PencilQuery> = (pencils.iter())
        .map(|q| PencilQuery {
            mode: None,
            ..q.clone()
        })
        .collect();
    assert_eq!(
        visibilities(&pencils, false),
        visibilities(&without_mode, true)
    );
    // Snapped lines and coarse rays: answered in approximate mode as the
    // library answers them, with their classes; refused, pencil by pencil,
    // in certified mode.
    for (method, name_of) in [(Method::Snapped, "snapped"), (Method::Coarse, "coarse")] {
        let by = |mode| -> Vec<PencilQuery> {
            (pencils.iter())
                .map(|q| PencilQuery {
                    method: Some(method),
                    mode: Some(mode),
                    ..q.clone()
                })
                .collect()
        };
        let asked = by(Mode::Approximate);
        let tolerance = DEFAULT_ENDPOINT_TOLERANCE;
        let library = pencil::approximate_all(
            archive.index(),
            &archive,
            Some(&reference),
            &asked,
            tolerance,
        );
        if method == Method::Snapped {
            let by_lines = answered_by_lines(library.iter().flatten());
            assert!(by_lines > 0, "some pencil is answered by its lines");
        }
        let answers = client.pencils(name, &asked, false).unwrap();
        for (answer, want) in answers.into_iter().zip(library) {
            let (answer, want) = (answer.unwrap(), want.unwrap());
            assert_same_answer(&answer, &want);
            assert_eq!((answer.classes, answer.coarse), (want.classes, want.coarse));
            let classes = answer.classes.expect("classes in a mode");
            assert_eq!(classes.total(), u64::from(answer.segments));
        }
        let refused = client.pencils(name, &by(Mode::Certified), false).unwrap();
        assert!(
            (refused.iter()).all(|a| a.as_ref().is_err_and(|why| why.contains(name_of))),
            "{method:?}: {refused:?}"
        );
    }
    // Exact pencils are the reference's: what says how the archive answers
    // is refused, not silently dropped.
    let with_method = |method| PencilQuery {
        method: Some(method),
        ..without_mode[1].clone()
    };
    for (k, asked) in [(1, with_method(Method::Coarse)), (0, pencils[0].clone())] {
        let mut batch = without_mode[..3].to_vec();
        batch[k] = asked;
        let (status, message) = status_of(client.pencils(name, &batch, true));
        assert_eq!(status, 400, "{message}");
        assert!(message.contains(&format!("pencils[{k}]")), "{message}");
    }
    // Samples are what the reference answers: nothing to drop.
    let mut batch = without_mode[..3].to_vec();
    batch[1] = with_method(Method::Samples);
    assert!(client.pencils(name, &batch, true).is_ok());
}

/// `n` pencils from lit points of `scene` to the light under its top, in `mode`.
fn lit_pencils(scene: &Scene, n: usize, mode: Mode) -> Vec<PencilQuery> {
    let ends = [qvis::workload::PencilEnds::Point];
    common::scenes::lit_pencils(scene, &ends, n, 3, Some(mode))
}

/// A pencil in a mode on an archive without proof layers: 409 `no_proofs`,
/// as for segments.
#[test]
fn pencils_in_a_mode_need_proofs() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let pencils = lit_pencils(&folders.scene("ground_box"), 2, Mode::Approximate);
    let (status, message) = status_of(server.client.pencils("ground_box", &pencils, false));
    assert_eq!(status, 409, "{message}");
    assert!(message.contains("proof"), "{message}");
}

fn beyond_the_scene(ray: &Ray) -> Ray {
    Ray {
        tfar: 200.0,
        ..*ray
    }
}

/// Server bug, reported: an infinite ray is clipped to the scene's bounds
/// grown by 1% and then trimmed by the endpoint tolerance (3 voxel edges) at
/// that clipped far end too, so geometry lying on the bounds falls inside the
/// trimmed tail: rays onto ground_box's ground (its bottom face) or out
/// through its box's top (its top face) are answered free. And a short
/// direction vector (|d| = 0.05) puts the far point o + 1e30·d under the
/// ±1e29 clipping threshold but beyond ±1e18, so the ray is refused with 400.
#[test]
fn infinite_rays_leaving_through_geometry_are_occluded() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let ray = |origin: [f32; 3], direction: [f32; 3], tnear: f32| Ray {
        origin,
        direction,
        tnear,
        tfar: 200.0,
    };
    let long = [
        ray([5.0, 1.0, 5.0], [0.0, -1.0, 0.0], 0.0),
        ray([5.0, 1.0, 5.0], [0.5, -1.0, 0.25], 0.0),
        ray([0.390625, 1.75, 0.375], [0.75, 0.328125, -0.15625], 0.25),
    ];
    let infinite = long.map(|r| Ray {
        tfar: f32::INFINITY,
        ..r
    });
    let options = SegmentOptions::default();
    let exact = SegmentOptions {
        exact: true,
        ..options
    };
    let answer = |rays: &[Ray], options| client.rays_binary("ground_box", rays, options).unwrap();
    assert_eq!(answer(&long, &options), [true; 3]);
    assert_eq!(answer(&infinite, &exact), [true; 3]);
    assert_eq!(
        answer(&infinite, &options),
        [true; 3],
        "the bug: [false; 3]"
    );
    let short = Ray {
        direction: [0.0, -0.05, 0.0],
        ..infinite[0]
    };
    assert_eq!(answer(&[short], &options), [true], "the bug: 400");
    server.stop();
}

/// Point-to-light pencils around the pine tree, and one the server refuses.
fn pine_pencils() -> Vec<PencilQuery> {
    let light = Shape::Parallelogram {
        corner: [-1.5, 12.0, -1.5],
        edges: [[3.0, 0.0, 0.0], [0.0, 0.0, 3.0]],
    };
    let mut pencils: Vec<PencilQuery> = (0..12)
        .map(|k| {
            let angle = f64::from(k) * 0.5;
            let radius = 0.5 + 0.25 * f64::from(k);
            PencilQuery {
                from: Shape::Point {
                    position: [radius * angle.cos(), 0.5, radius * angle.sin()],
                    normal: Some([0.0, 1.0, 0.0]),
                },
                to: light.clone(),
                samples: Some(128),
                tolerance: None,
                max_samples: None,
                seed: k,
                directions: Default::default(),
                variant: None,
                method: None,
                mode: None,
            }
        })
        .collect();
    pencils[3].tolerance = Some(0.05);
    pencils[3].samples = None;
    pencils[5].directions = DirectionMode::Interpolated;
    let mut refused = pencils[0].clone();
    refused.samples = Some(0);
    pencils.push(refused);
    pencils
}

fn assert_same_answer(got: &PencilAnswer, want: &PencilAnswer) {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(1.0);
    assert_eq!((got.segments, got.stop), (want.segments, want.stop));
    let pairs = [
        (got.visibility, want.visibility),
        (got.std_error, want.std_error),
        (got.discretization, want.discretization),
        (got.ci95[0], want.ci95[0]),
        (got.ci95[1], want.ci95[1]),
        (
            got.ci95_with_discretization[1],
            want.ci95_with_discretization[1],
        ),
    ];
    assert!(
        pairs.iter().all(|&(a, b)| close(a, b)),
        "{got:?} vs {want:?}"
    );
    let (g, w) = (got.form_factors.unwrap(), want.form_factors.unwrap());
    assert!(
        close(g.unoccluded, w.unoccluded) && close(g.weighted, w.weighted),
        "{g:?} vs {w:?}"
    );
    assert_eq!(got.coarse, want.coarse);
}

#[test]
fn pencils_equal_the_library() {
    let folders = Folders::with(&["pinetree"]);
    // 192 directions: enough cells under the light for snapped lines.
    let server = TestServer::ready(&folders, &[("QVIS__BUILD__DIRECTIONS", "8")]);
    let archive = folders.archive("pinetree");
    let index = archive.index();
    let pencils = pine_pencils();
    let reference = Reference::new(&folders.scene("pinetree"));
    let approximate = pencil::answer_all(&pencils, index.origin, |p| {
        pencil::approximate(index, p, DEFAULT_ENDPOINT_TOLERANCE)
    });
    let exact = pencil::answer_all(&pencils, index.origin, |_| pencil::exact(&reference));
    let by_method = |method| -> Vec<PencilQuery> {
        (pencils.iter())
            .map(|q| PencilQuery {
                method: Some(method),
                ..q.clone()
            })
            .collect()
    };
    let (coarse, snapped) = (
        by_method(pencil::Method::Coarse),
        by_method(pencil::Method::Snapped),
    );
    let from_library = |queries: &[PencilQuery]| {
        let tolerance = DEFAULT_ENDPOINT_TOLERANCE;
        pencil::approximate_all(index, &archive, None, queries, tolerance)
    };
    let (by_coarse_rays, by_lines) = (from_library(&coarse), from_library(&snapped));
    let lines_answered = answered_by_lines(by_lines.iter().flatten());
    assert!(lines_answered > 0, "some pencil is answered by its lines");
    for (queries, is_exact, expected) in [
        (&pencils, false, approximate),
        (&pencils, true, exact),
        (&coarse, false, by_coarse_rays),
        (&snapped, false, by_lines),
    ] {
        let got = server
            .client
            .pencils("pinetree", queries, is_exact)
            .unwrap();
        assert_eq!(got.len(), expected.len());
        for (g, e) in got.iter().zip(&expected) {
            match (g, e) {
                (Ok(g), Ok(e)) => assert_same_answer(g, e),
                (Err(g), Err(e)) => assert_eq!(*g, e.to_string()),
                (g, e) => panic!("{g:?} vs {e:?}"),
            }
        }
        let visible: Vec<f64> = got.iter().flatten().map(|a| a.visibility).collect();
        assert!(
            visible.iter().any(|&v| v < 0.9),
            "the tree shadows some: {visible:?}"
        );
    }
    let none = server.client.pencils("pinetree", &[], false).unwrap();
    assert!(none.is_empty());
    server.stop();
}

#[test]
fn bad_input_is_refused_with_json_errors() {
    let folders = Folders::with(&["ground_box"]);
    std::fs::write(folders.root.path().join("outside.glb"), b"not inside").unwrap();
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let refused = |path: &str, content_type: &str, body: &[u8]| {
        status_of(client.post_raw(path, content_type, body))
    };
    let segments = "/v1/scenes/ground_box/segments";
    let json = "application/json";
    let binary = "application/octet-stream";

    for (path, body) in [
        (segments, &b"{\"segments\": [[0, 0, 0, 1, 1]]}"[..]),
        (segments, b"{\"segments\": "),
        (segments, b"{\"segmints\": []}"),
        ("/v1/scenes/ground_box/pencils", b"{\"pencils\": [{}]}"),
        ("/v1/scenes/ground_box/jobs", b"{\"directions\": \"many\"}"),
        ("/v1/scenes/ground_box/jobs", b"{\"colour\": 1}"),
        ("/v1/scenes", b"{\"name\": \"x\"}"),
    ] {
        let (status, message) = refused(path, json, body);
        assert_eq!(
            status,
            400,
            "{path} {:?}: {message}",
            String::from_utf8_lossy(body)
        );
        assert!(message.contains("JSON"), "{message}");
    }

    let (status, message) = refused(segments, binary, &[0; 25]);
    assert_eq!(status, 400);
    assert!(message.contains("24-byte records"), "{message}");
    let (status, message) = refused(&format!("{segments}?layout=rays"), binary, &[0; 40]);
    assert_eq!(status, 400);
    assert!(message.contains("32-byte records"), "{message}");
    let (status, _) = refused(&format!("{segments}?layout=sideways"), binary, &[0; 24]);
    assert_eq!(status, 400, "an unknown layout");

    // Non-finite coordinates: NaN and ∞ in binary, ∞ (a number beyond f32) in JSON.
    let good = Segment::new(Vec3::ZERO, Vec3::ONE);
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let segments = [good, Segment::new(Vec3::new(bad, 0.0, 0.0), Vec3::ONE)];
        let (status, message) =
            status_of(client.segments_binary("ground_box", &segments, &Default::default()));
        assert_eq!(status, 400);
        assert!(
            message.contains("segment 1") && message.contains("finite"),
            "{message}"
        );
    }
    let (status, message) = refused(segments, json, b"{\"segments\": [[1e39, 0, 0, 1, 1, 1]]}");
    assert_eq!(status, 400);
    assert!(message.contains("not finite"), "{message}");
    let (status, _) = refused(segments, json, b"{\"segments\": [[1e30, 0, 0, 1, 1, 1]]}");
    assert_eq!(status, 400, "beyond the largest coordinate");
    let nan_ray = Ray {
        origin: [f32::NAN, 1.0, 0.0],
        direction: [1.0, 0.0, 0.0],
        tnear: 0.0,
        tfar: 1.0,
    };
    assert_eq!(
        status_of(client.rays_binary("ground_box", &[nan_ray], &Default::default())).0,
        400
    );

    // Unknown scenes, jobs and routes.
    let one = [good];
    let no_scene = [
        status_of(client.segments_json("nowhere", &one, &Default::default())),
        status_of(client.segments_binary("nowhere", &one, &Default::default())),
        status_of(client.pencils("nowhere", &pine_pencils(), false)),
        status_of(client.scene("nowhere")),
        status_of(client.delete_scene("nowhere")),
        status_of(client.rebuild("nowhere", &BuildRequest::default())),
        status_of(client.cancel_job(4242)),
    ];
    for (status, message) in no_scene {
        assert_eq!(status, 404, "{message}");
    }

    // Scene files outside the scenes folder, by relative or absolute path.
    let outside = folders.root.path().join("outside.glb");
    for path in [
        "../outside.glb",
        &path_text(&outside),
        "missing.glb",
        "../archives",
    ] {
        let (status, message) = status_of(client.register_path(path, Some("escape")));
        assert_eq!(status, 400, "{path}: {message}");
    }
    let (status, message) = status_of(client.upload_glb("garbage", b"not a glb"));
    assert_eq!(status, 400);
    assert!(message.contains("not a readable glTF file"), "{message}");
    let (status, _) = status_of(client.upload_glb(
        ".hidden",
        &std::fs::read(sample_path("thin_walls")).unwrap(),
    ));
    assert_eq!(status, 400, "an invalid name");
    assert_eq!(client.scenes().unwrap().len(), 1, "nothing was added");
    server.stop();
}

#[test]
fn limits_answer_413() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(
        &folders,
        &[
            ("QVIS__LIMITS__BINARY_BODY_BYTES", "4800"),
            ("QVIS__LIMITS__JSON_BODY_BYTES", "2400"),
            ("QVIS__LIMITS__SEGMENTS_PER_REQUEST", "50"),
            ("QVIS__LIMITS__PENCILS_PER_REQUEST", "2"),
        ],
    );
    let client = &server.client;
    let name = "ground_box";
    let options = SegmentOptions::default();
    let is_413 = |result: Result<Vec<bool>, ClientError>| {
        let (status, message) = status_of(result);
        assert_eq!(status, 413, "{message}");
        message
    };
    // Bodies beyond the route's limit.
    is_413(client.segments_binary(name, &ground_box_segments(4, 201), &options));
    let big_json = format!("{{\"segments\": [], \"pad\": \"{}\"}}", " ".repeat(5000));
    let (status, _) = status_of(client.post_raw(
        &format!("/v1/scenes/{name}/segments"),
        "application/json",
        big_json.as_bytes(),
    ));
    assert_eq!(status, 413);
    let mut many = pine_pencils();
    many.truncate(2);
    many[0].to = Shape::Polygon {
        vertices: vec![[0.0, 10.0, 0.0]; 300],
    };
    assert_eq!(status_of(client.pencils(name, &many, false)).0, 413);
    // Too many items in a body that fits.
    let message = is_413(client.segments_binary(name, &ground_box_segments(5, 51), &options));
    assert!(message.contains("at most 50"), "{message}");
    is_413(client.segments_json(name, &ground_box_segments(5, 51), &options));
    let message = status_of(client.pencils(name, &pine_pencils()[..3], false)).1;
    assert!(message.contains("at most 2"), "{message}");
    // Within the limits, answered.
    assert_eq!(
        client
            .segments_binary(name, &ground_box_segments(5, 50), &options)
            .unwrap()
            .len(),
        50
    );
    server.stop();
}

#[test]
fn scenes_are_uploaded_registered_rebuilt_cancelled_and_deleted() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let thin_walls = std::fs::read(sample_path("thin_walls")).unwrap();

    // Upload: built, served, and its answers those of the archive written.
    let job = client.upload_glb("walls", &thin_walls).unwrap();
    assert_eq!((job.scene.as_str(), job.state), ("walls", JobState::Queued));
    assert_eq!(
        client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    assert_eq!(
        client.wait_scene("walls", WAIT).unwrap().state,
        SceneStatus::Ready
    );
    let segments = segments_in(6, 500, Vec3::new(-4.0, 0.0, -2.0), Vec3::new(4.0, 3.0, 2.0));
    let expected = library_occluded(
        &folders.archive("walls"),
        &segments,
        &QueryOptions::default(),
    );
    assert_eq!(
        client
            .segments_binary("walls", &segments, &Default::default())
            .unwrap(),
        expected
    );
    let uploaded = folders.archives.join("scenes/walls.glb");
    assert!(uploaded.exists(), "the upload is kept for restarts");
    let (status, _) = status_of(client.upload_glb("walls", &thin_walls));
    assert_eq!(status, 409, "the name is taken");

    // Register a file of the scenes folder under another name.
    let job = client
        .register_path("ground_box.glb", Some("ground2"))
        .unwrap();
    assert_eq!(
        client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    let ground2 = client.wait_scene("ground2", WAIT).unwrap();
    assert_eq!(ground2.archive.unwrap().triangles, 14);
    assert_eq!(
        status_of(client.register_path("ground_box.glb", None)).0,
        409
    );

    // Rebuild with other parameters: the new archive is served.
    let request = BuildRequest {
        directions: Some(3),
        ..Default::default()
    };
    let job = client.rebuild("ground2", &request).unwrap();
    assert_eq!(job.params, request);
    let done = client.wait_job(job.id, WAIT).unwrap();
    assert_eq!(done.state, JobState::Succeeded, "{done:?}");
    assert_eq!((done.directions_done, done.directions_total), (27, 27));
    assert!(done.seconds.is_some() && done.started_at.is_some());
    wait_for_archive(client, "ground2", 27);

    // A rebuild cancelled at once: the old archive keeps serving.
    let slow = BuildRequest {
        directions: Some(40),
        ..Default::default()
    };
    let job = client.rebuild("ground2", &slow).unwrap();
    let cancelled = client.cancel_job(job.id).unwrap();
    assert!(matches!(
        cancelled.state,
        JobState::Cancelled | JobState::Queued | JobState::Running
    ));
    assert_eq!(
        client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Cancelled
    );
    let scene = client.wait_scene("ground2", WAIT).unwrap();
    assert_eq!(scene.state, SceneStatus::Ready);
    assert_eq!(scene.archive.unwrap().directions, 27);
    let all = client.jobs().unwrap();
    assert!(
        all.iter()
            .any(|j| j.id == job.id && j.state == JobState::Cancelled)
    );

    // Delete: gone from the listing, its archive and its upload removed.
    client.delete_scene("walls").unwrap();
    assert_eq!(status_of(client.scene("walls")).0, 404);
    assert!(!uploaded.exists());
    assert!(!folders.archives.join("walls.qvis").exists());
    assert_eq!(
        status_of(client.segments_binary("walls", &segments, &Default::default())).0,
        404
    );
    client.delete_scene("ground2").unwrap();
    assert_eq!(server.scene_names(), ["ground_box"]);
    server.stop();
}

#[test]
fn a_corrupt_archive_at_start_fails_only_its_scene() {
    let folders = Folders::with(&["ground_box", "thin_walls"]);
    std::fs::write(folders.archives.join("thin_walls.qvis"), vec![0xA5; 4096]).unwrap();
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let walls = client.scene("thin_walls").unwrap();
    assert_eq!(walls.state, SceneStatus::Failed);
    assert!(
        walls.error.as_deref().unwrap_or("").contains("corrupt"),
        "{walls:?}"
    );
    assert!(walls.archive.is_none());
    let one = [Segment::new(
        Vec3::new(-3.0, 1.0, 0.0),
        Vec3::new(3.0, 1.0, 0.0),
    )];
    let (status, message) =
        status_of(client.segments_binary("thin_walls", &one, &Default::default()));
    assert_eq!(status, 409, "{message}");
    assert_eq!(
        client.scene("ground_box").unwrap().state,
        SceneStatus::Ready
    );
    let segments = ground_box_segments(7, 200);
    let expected = library_occluded(
        &folders.archive("ground_box"),
        &segments,
        &QueryOptions::default(),
    );
    assert_eq!(
        client
            .segments_binary("ground_box", &segments, &Default::default())
            .unwrap(),
        expected
    );
    assert_eq!(client.jobs().unwrap().len(), 1, "only ground_box was built");

    // A rebuild repairs it.
    let job = client
        .rebuild("thin_walls", &BuildRequest::default())
        .unwrap();
    assert_eq!(
        client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    wait_for_archive(client, "thin_walls", 48);
    assert_eq!(
        client.scene("thin_walls").unwrap().state,
        SceneStatus::Ready
    );
    assert_eq!(
        client
            .segments_binary("thin_walls", &one, &Default::default())
            .unwrap(),
        [true]
    );
    server.stop();
}

#[test]
fn a_rebuild_under_a_stream_of_queries_answers_old_or_new() {
    let folders = Folders::with(&["thin_walls"]);
    let server = TestServer::ready(&folders, &[]);
    let name = "thin_walls";
    let segments = segments_in(
        8,
        3000,
        Vec3::new(-4.5, -0.2, -2.5),
        Vec3::new(4.5, 3.2, 2.5),
    );
    let old = library_occluded(&folders.archive(name), &segments, &QueryOptions::default());

    let stop = Arc::new(AtomicBool::new(false));
    let (answers_tx, answers_rx) = mpsc::channel::<Vec<bool>>();
    let stream = {
        let (client, segments, stop) = (server.client.clone(), segments.clone(), stop.clone());
        std::thread::spawn(move || {
            let options = SegmentOptions::default();
            let mut k = 0;
            while !stop.load(Ordering::Relaxed) {
                let answer = match k % 2 {
                    0 => client.segments_binary(name, &segments, &options),
                    _ => client.segments_json(name, &segments, &options),
                };
                answers_tx
                    .send(answer.expect("no query fails during a rebuild"))
                    .unwrap();
                k += 1;
            }
        })
    };
    let first = answers_rx.recv().unwrap();
    let job = server
        .client
        .rebuild(
            name,
            &BuildRequest {
                directions: Some(5),
                ..Default::default()
            },
        )
        .unwrap();
    assert_eq!(
        server.client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    wait_for_archive(&server.client, name, 75);
    // Batches answered during the build; then a few more: the one in flight
    // at the swap may still read the old archive, those after it the new one.
    let during: Vec<Vec<bool>> = answers_rx.try_iter().collect();
    let mut after = Vec::new();
    while after.len() < 3 {
        after.push(answers_rx.recv().unwrap());
    }
    stop.store(true, Ordering::Relaxed);
    stream.join().expect("the stream saw no error");

    let new = library_occluded(&folders.archive(name), &segments, &QueryOptions::default());
    assert_ne!(
        old, new,
        "75 directions answer some segments differently from 48"
    );
    assert_eq!(first, old);
    let all: Vec<&Vec<bool>> = [&first].into_iter().chain(&during).chain(&after).collect();
    for (k, answer) in all.iter().enumerate() {
        assert!(
            **answer == old || **answer == new,
            "batch {k} mixes the archives"
        );
    }
    let saw_old = all.iter().filter(|a| ***a == old).count();
    assert!(
        saw_old >= 1 && all.len() >= 4,
        "{saw_old} old of {}",
        all.len()
    );
    assert_eq!(
        after.last().unwrap(),
        &new,
        "after {} batches during the build",
        during.len()
    );
    let archive = server.client.scene(name).unwrap().archive.unwrap();
    assert_eq!(archive.directions, 75);
    server.stop();
}

/// The second start also reads its archives into memory (`storage.preload`)
/// instead of mapping them: the answers stay the same.
#[test]
fn a_restart_loads_archives_without_rebuilding() {
    let folders = Folders::with(&["ground_box", "thin_walls"]);
    let first = TestServer::ready(&folders, &[]);
    let jobs = first.client.jobs().unwrap();
    assert_eq!(jobs.len(), 2);
    let segments = ground_box_segments(9, 500);
    let before = first
        .client
        .segments_binary("ground_box", &segments, &Default::default())
        .unwrap();
    first.stop();

    let start = Instant::now();
    let second = TestServer::ready(&folders, &[("QVIS__STORAGE__PRELOAD", "true")]);
    let ready_after = start.elapsed();
    assert!(
        ready_after < Duration::from_secs(10),
        "ready after {ready_after:?}"
    );
    assert_eq!(
        second.client.jobs().unwrap(),
        jobs,
        "no new job, the old ones kept"
    );
    for scene in second.client.scenes().unwrap() {
        assert_eq!(scene.state, SceneStatus::Ready);
        let archive = scene.archive.unwrap();
        assert_eq!(
            archive.build_seconds, None,
            "{}: loaded, not built",
            scene.name
        );
    }
    let after = second
        .client
        .segments_binary("ground_box", &segments, &Default::default())
        .unwrap();
    assert_eq!(after, before);
    second.stop();
}

#[test]
fn a_build_interrupted_by_a_stop_is_reported_and_requeued() {
    let folders = Folders::with(&["5trees"]);
    let first = TestServer::ready(&folders, &[]);
    let long = BuildRequest {
        directions: Some(24),
        ..Default::default()
    };
    let job = first.client.rebuild("5trees", &long).unwrap();
    wait_for(|| {
        let info = first.client.job(job.id).unwrap();
        assert!(
            !info.state.is_finished(),
            "the long build ended early: {info:?}"
        );
        info.state == JobState::Running && info.directions_done > 0
    });
    first.stop();
    let record = folders.archives.join(format!("jobs/{:08}.json", job.id));
    let stored: JobInfo = serde_json::from_slice(&std::fs::read(&record).unwrap()).unwrap();
    assert_eq!((stored.state, stored.resume), (JobState::Interrupted, true));
    let temporary = std::fs::read_dir(&folders.archives)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_file() && !e.file_name().to_string_lossy().ends_with(".qvis"))
        .count();
    assert_eq!(
        temporary, 0,
        "the interrupted build's temporary file is removed"
    );

    let second = TestServer::ready(&folders, &[]);
    let client = &second.client;
    let interrupted = client.job(job.id).unwrap();
    assert_eq!(interrupted.state, JobState::Interrupted);
    assert!(interrupted.error.unwrap().contains("stopped"));
    let scene = client.scene("5trees").unwrap();
    assert_eq!(
        scene.archive.unwrap().directions,
        48,
        "the old archive serves"
    );
    let mut requeued = None;
    wait_for(|| {
        requeued = client.jobs().unwrap().into_iter().find(|j| j.id > job.id);
        requeued.is_some()
    });
    let requeued = requeued.unwrap();
    assert_eq!(
        (requeued.scene.as_str(), &requeued.params),
        ("5trees", &long)
    );
    assert!(!requeued.state.is_finished(), "{requeued:?}");
    client.cancel_job(requeued.id).unwrap();
    assert_eq!(
        client.wait_job(requeued.id, WAIT).unwrap().state,
        JobState::Cancelled
    );
    second.stop();
}

/// Wait until a scene serves an archive of `directions` directions. A job
/// reads succeeded a moment before its archive is swapped in (the server
/// records the job first), so tests wait for the swap itself.
fn wait_for_archive(client: &Client, name: &str, directions: u32) {
    wait_for(|| {
        let scene = client.scene(name).unwrap();
        scene.archive.is_some_and(|a| a.directions == directions)
    });
}

#[test]
fn overload_answers_503_with_retry_after() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(
        &folders,
        &[
            ("QVIS__LIMITS__PENDING_BATCHES", "1"),
            ("QVIS__WORKERS__QUERY_THREADS", "1"),
        ],
    );
    let segments = Arc::new(ground_box_segments(10, 40_000));
    let threads = 6;
    let barrier = Arc::new(Barrier::new(threads));
    let burst: Vec<_> = (0..threads)
        .map(|_| {
            let (client, segments, barrier) =
                (server.client.clone(), segments.clone(), barrier.clone());
            std::thread::spawn(move || {
                barrier.wait();
                (0..2)
                    .map(|_| client.visibility_binary("ground_box", &segments, &Default::default()))
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let (mut answered, mut busy) = (0, 0);
    for thread in burst {
        for result in thread.join().unwrap() {
            match result {
                Ok(v) => {
                    assert_eq!(v.len(), segments.len());
                    answered += 1;
                }
                Err(ClientError::Api {
                    status: 503,
                    code,
                    retry_after,
                    ..
                }) => {
                    assert_eq!((code.as_str(), retry_after), ("busy", Some(1)));
                    busy += 1;
                }
                Err(e) => panic!("neither an answer nor busy: {e}"),
            }
        }
    }
    eprintln!("overload: {answered} answered, {busy} busy");
    assert!(
        answered >= 1 && busy >= 1,
        "{answered} answered, {busy} busy"
    );
    let later = server
        .client
        .segments_binary("ground_box", &segments, &Default::default());
    assert_eq!(later.unwrap().len(), segments.len());
    server.stop();
}

#[test]
fn the_token_guards_mutations_only() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[("QVIS__SERVER__TOKEN", "s3cret")]);
    let anonymous = &server.client;
    let wrong = server.client.clone().with_token("guess");
    let holder = server.client.clone().with_token("s3cret");
    let request = BuildRequest::default();
    for client in [anonymous, &wrong] {
        let (status, message) = status_of(client.rebuild("ground_box", &request));
        assert_eq!(status, 401, "{message}");
        assert_eq!(status_of(client.delete_scene("ground_box")).0, 401);
        assert_eq!(
            status_of(client.register_path("ground_box.glb", Some("g"))).0,
            401
        );
        assert_eq!(status_of(client.cancel_job(1)).0, 401);
    }
    // Reads and queries need no token.
    assert_eq!(anonymous.scenes().unwrap().len(), 1);
    anonymous
        .segments_binary(
            "ground_box",
            &ground_box_segments(11, 10),
            &Default::default(),
        )
        .unwrap();
    let reply = holder
        .post_raw(
            "/v1/scenes/ground_box/jobs",
            "application/json",
            b"{\"directions\": 3}",
        )
        .unwrap();
    assert_eq!(reply.status, 202);
    let job: serde_json::Value = serde_json::from_slice(&reply.body).unwrap();
    let id = job["job"]["id"].as_u64().unwrap();
    assert_eq!(
        holder.wait_job(id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    server.stop();
}

/// With `workers.gpu = require` and conservative slicing, builds slice on the
/// GPU (lavapipe in CI), the job says so, and the archive equals a CPU build
/// of the same parameters byte for byte. With the sampled rule, which the GPU
/// slicer lacks, `require` fails the build with a message that says why.
#[test]
fn gpu_builds_equal_cpu_builds() {
    let gpu = qvis::slice::gpu::GpuSlicer::open_or_skip(Default::default());
    if gpu.unwrap_or_else(|e| panic!("GPU slicer: {e}")).is_none() {
        return;
    }
    let folders = Folders::with(&["ground_box"]);
    let env = [
        ("QVIS__WORKERS__GPU", "require"),
        ("QVIS__BUILD__SLICING", "conservative"),
    ];
    let server = TestServer::ready(&folders, &env);
    let jobs = server.client.jobs().expect("jobs");
    assert!(
        !jobs.is_empty()
            && jobs
                .iter()
                .all(|j| j.state == JobState::Succeeded && j.slicer.starts_with("gpu")),
        "{jobs:?}"
    );
    let scene = folders.scene("ground_box");
    let params = qvis::archive::BuildParams {
        direction_resolution: 4,
        sizing: Some(qvis::frame::FrameSizing::VoxelSize(
            scene.local_bounds.diagonal() * 0.00390625,
        )),
        encoding: qvis::encoding::EncodingKind::Runs,
        slicing: qvis::slice::SliceRule::Conservative,
        proofs: false,
    };
    let cpu = folders.root.path().join("cpu.qvis");
    qvis::archive::build(&scene, &params, &cpu, |_| {
        std::ops::ControlFlow::Continue(())
    })
    .expect("a CPU build");
    let gpu = folders.archives.join("ground_box.qvis");
    assert!(
        std::fs::read(&cpu).unwrap() == std::fs::read(&gpu).unwrap(),
        "GPU and CPU archives differ"
    );
    server.stop();

    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[("QVIS__WORKERS__GPU", "require")]);
    let scene = server.client.scene("ground_box").expect("the scene");
    assert_eq!(scene.state, SceneStatus::Failed, "{scene:?}");
    let jobs = server.client.jobs().expect("jobs");
    assert!(
        jobs[0]
            .error
            .as_deref()
            .is_some_and(|e| e.contains("conservative")),
        "{jobs:?}"
    );
}

/// The server builds at the library's default voxel size:
/// `config/default.toml`'s `build.voxel_fraction` is 1/[`DEFAULT_DIAGONAL_VOXELS`].
#[test]
fn the_default_voxel_fraction_is_the_librarys() {
    let config = Config::load(None, []).unwrap();
    assert_eq!(
        config.build.voxel_fraction,
        1.0 / f64::from(DEFAULT_DIAGONAL_VOXELS)
    );
}
