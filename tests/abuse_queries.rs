//! Issue 11's findings on the query endpoints, each reproduced against a
//! real server: no request holds the query pool hostage, and bad numbers
//! are refused rather than answered.
//!
//! Each test runs its own server (`common::server`).

use glam::Vec3;
use qvis::client::{Client, ClientError, Ray, SegmentOptions};
use qvis::query::Segment;
use qvis::query::pencil::PencilQuery;
use qvis::query::pencil::shape::Shape;

mod common;
use common::server::{Folders, TestServer, status_of};

const JSON: &str = "application/json";
const BINARY: &str = "application/octet-stream";

/// A pencil from a point under the pine tree to a light above it.
fn pine_pencil(samples: Option<u32>) -> PencilQuery {
    PencilQuery {
        from: Shape::Point {
            position: [0.5, 0.5, 0.25],
            normal: Some([0.0, 1.0, 0.0]),
        },
        to: Shape::Parallelogram {
            corner: [-1.5, 12.0, -1.5],
            edges: [[3.0, 0.0, 0.0], [0.0, 0.0, 3.0]],
        },
        samples,
        tolerance: None,
        max_samples: None,
        seed: 0,
        directions: Default::default(),
        variant: None,
        method: None,
        mode: None,
    }
}

/// One segment through the scene, answered (the pool is free).
fn one_segment(client: &Client, name: &str) {
    let segment = [Segment::new(
        Vec3::new(0.0, 0.5, -5.0),
        Vec3::new(0.0, 0.5, 5.0),
    )];
    let answer = client.segments_binary(name, &segment, &Default::default());
    assert_eq!(answer.expect("one segment is answered").len(), 1);
}

/// Finding 5, first half: the request's total samples are capped before any
/// work starts. The finding's request (4,096 pencils × 524,288 samples) and
/// requests one rounding step over a small cap get 413 naming the total and
/// the cap; at the cap they are answered. One query thread: a refused
/// request that ran anyway would hold up the segment after it.
#[test]
fn pencil_samples_over_the_cap_get_413_before_work() {
    let folders = Folders::with(&["pinetree"]);
    let server = TestServer::ready(
        &folders,
        &[
            ("QVIS__LIMITS__PENCIL_SAMPLES", "1000"),
            ("QVIS__WORKERS__QUERY_THREADS", "1"),
        ],
    );
    let client = &server.client;
    let name = "pinetree";
    let huge = vec![pine_pencil(Some(524_288)); 4096];
    let (status, message) = status_of(client.pencils(name, &huge, false));
    assert_eq!(status, 413, "{message}");
    assert!(
        message.contains("2147483648") && message.contains("at most 1000"),
        "{message}"
    );
    one_segment(client, name);

    // Sample counts round up to multiples of 8: 500 draws 504.
    let over = [pine_pencil(Some(500)), pine_pencil(Some(504))];
    let (status, message) = status_of(client.pencils(name, &over, false));
    assert_eq!(status, 413, "{message}");
    assert!(message.contains("1008"), "{message}");
    // A tolerance budget counts its maximum.
    let budgeted = PencilQuery {
        samples: None,
        tolerance: Some(0.01),
        max_samples: Some(1001),
        ..pine_pencil(None)
    };
    let (status, message) = status_of(client.pencils(name, std::slice::from_ref(&budgeted), false));
    assert_eq!(status, 413, "{message}");
    // Pencils refused for their own budget draw nothing and count nothing.
    let refused = pine_pencil(Some(0));
    let at_cap = [pine_pencil(Some(496)), pine_pencil(Some(504)), refused];
    let answers = client.pencils(name, &at_cap, false).unwrap();
    assert_eq!(answers[0].as_ref().unwrap().segments, 496);
    assert_eq!(answers[1].as_ref().unwrap().segments, 504);
    assert!(answers[2].is_err());
    let within = PencilQuery {
        max_samples: Some(1000),
        ..budgeted
    };
    assert!(client.pencils(name, &[within], false).unwrap()[0].is_ok());
    server.stop();
}

/// Finding 5, second half: work that outlives the request timeout is
/// cancelled. Pencils far beyond a one-second timeout (the cap raised so
/// that they pass) get 503 with `Retry-After`, and a one-segment query right
/// after is answered — with one query thread, which the stuck batch would
/// hold for minutes, and the same one-second timeout, which that query
/// would run into if the batch still held the thread.
#[test]
fn timed_out_queries_free_the_pool() {
    let folders = Folders::with(&["pinetree"]);
    let server = TestServer::ready(
        &folders,
        &[
            ("QVIS__LIMITS__REQUEST_TIMEOUT_SECONDS", "1"),
            ("QVIS__LIMITS__PENCIL_SAMPLES", "1000000000000"),
            ("QVIS__WORKERS__QUERY_THREADS", "1"),
        ],
    );
    let client = &server.client;
    let slow = vec![pine_pencil(Some(524_288)); 64];
    for _ in 0..2 {
        match client.pencils("pinetree", &slow, false) {
            Err(ClientError::Api {
                status: 503,
                code,
                retry_after,
                ..
            }) => assert_eq!((code.as_str(), retry_after), ("unavailable", Some(1))),
            other => panic!("expected the timeout's 503, got {other:?}"),
        }
        one_segment(client, "pinetree");
    }
    server.stop();
}

/// Finding 9: endpoint tolerances that are NaN, infinite or negative are a
/// 400 on JSON segments (where JSON cannot even say NaN or ∞), binary
/// segments (the query parameter) and pencils; 0 is answered.
#[test]
fn bad_tolerances_get_400() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let segments = "/v1/scenes/ground_box/segments";
    let pencils = "/v1/scenes/ground_box/pencils";
    let pencil = serde_json::to_string(&pine_pencil(Some(8))).unwrap();
    let record: Vec<u8> = [0.0f32, 0.5, -5.0, 0.0, 0.5, 5.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let json_segments =
        |t: &str| format!("{{\"segments\": [[0, 0.5, -5, 0, 0.5, 5]], \"tolerance\": {t}}}");
    let json_pencils = |t: &str| format!("{{\"pencils\": [{pencil}], \"tolerance\": {t}}}");
    for bad in ["NaN", "inf", "-inf", "-1", "-5", "1e999"] {
        let (status, message) =
            status_of(client.post_raw(&format!("{segments}?tolerance={bad}"), BINARY, &record));
        assert_eq!(status, 400, "binary, tolerance {bad}: {message}");
        assert!(message.contains("tolerance"), "{message}");
        for (path, body) in [(segments, json_segments(bad)), (pencils, json_pencils(bad))] {
            let (status, message) = status_of(client.post_raw(path, JSON, body.as_bytes()));
            assert_eq!(status, 400, "{path}, tolerance {bad}: {message}");
        }
    }
    for (path, body) in [
        (segments, json_segments("-1")),
        (pencils, json_pencils("-5")),
    ] {
        let message = status_of(client.post_raw(path, JSON, body.as_bytes())).1;
        assert!(
            message.contains("endpoint tolerance -"),
            "{path}: {message}"
        );
    }
    let zero = SegmentOptions {
        tolerance: Some(0.0),
        ..Default::default()
    };
    let segment = [Segment::new(
        Vec3::new(0.0, 0.5, -5.0),
        Vec3::new(0.0, 0.5, 5.0),
    )];
    assert_eq!(
        client
            .segments_binary("ground_box", &segment, &zero)
            .unwrap()
            .len(),
        1
    );
    assert_eq!(
        client
            .segments_json("ground_box", &segment, &zero)
            .unwrap()
            .len(),
        1
    );
    let answered = client.post_raw(pencils, JSON, json_pencils("0").as_bytes());
    assert!(answered.is_ok(), "{answered:?}");
    server.stop();
}

/// Finding 9: a disk of radius 10^300 (its area is infinite) is refused as
/// that pencil's error, like every other bad shape, at either end; no answer
/// holds a `null`, and the other pencils are answered.
#[test]
fn huge_disks_are_refused_without_nulls() {
    let folders = Folders::with(&["pinetree"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let disk = Shape::Disk {
        centre: [0.0, 12.0, 0.0],
        normal: [0.0, -1.0, 0.0],
        radius: 1e300,
    };
    let good = pine_pencil(Some(64));
    let to_disk = PencilQuery {
        to: disk.clone(),
        ..good.clone()
    };
    let from_disk = PencilQuery {
        from: disk,
        ..good.clone()
    };
    let queries = [to_disk, good, from_disk];
    let body = serde_json::to_vec(&serde_json::json!({ "pencils": queries })).unwrap();
    let reply = client
        .post_raw("/v1/scenes/pinetree/pencils", JSON, &body)
        .expect("the batch is answered");
    let text = String::from_utf8(reply.body).unwrap();
    assert!(!text.contains("null"), "{text}");
    for exact in [false, true] {
        let answers = client.pencils("pinetree", &queries, exact).unwrap();
        for k in [0, 2] {
            let error = answers[k].as_ref().expect_err("a huge disk is refused");
            assert!(error.contains("radius"), "{error}");
        }
        assert!(answers[1].is_ok(), "{:?}", answers[1]);
    }
    server.stop();
}

/// Finding 9: `proto/wire.md` says an infinite ray is answered along its
/// normalized direction, however short, and refused (400) only when the
/// direction is zero; a finite ray with a zero direction is a zero-length
/// segment, free. Both encodings.
#[test]
fn tiny_direction_infinite_rays_answer_as_wire_md_says() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let options = SegmentOptions::default();
    let down = |scale: f32| Ray {
        origin: [5.0, 1.0, 5.0],
        direction: [0.0, -scale, 0.0],
        tnear: 0.0,
        tfar: f32::INFINITY,
    };
    // Onto the ground: occluded, whatever the direction's length.
    let rays: Vec<Ray> = [1.0, 0.05, 1e-30, 1e-40].map(down).to_vec();
    for answer in [
        client.rays_binary("ground_box", &rays, &options),
        client.rays_json("ground_box", &rays, &options),
    ] {
        assert_eq!(answer.unwrap(), [true; 4]);
    }
    let zero = [down(1.0), down(0.0)];
    for answer in [
        client.rays_binary("ground_box", &zero, &options),
        client.rays_json("ground_box", &zero, &options),
    ] {
        let (status, message) = status_of(answer);
        assert_eq!(status, 400, "{message}");
        assert!(
            message.contains("segment 1") && message.contains("needs a direction"),
            "{message}"
        );
    }
    let finite = Ray {
        tfar: 10.0,
        ..down(0.0)
    };
    assert_eq!(
        client
            .rays_binary("ground_box", &[finite], &options)
            .unwrap(),
        [false]
    );
    server.stop();
}
