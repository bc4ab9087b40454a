//! The endpoints behind the web page's preview and plots: `POST
//! /v1/scenes/{name}/render` (three PNGs, timings, errors; its cost bounded
//! before work starts) and `GET /v1/plots` (the latest bench run's SVGs,
//! served by listed name only).

mod common;

use base64::Engine;
use common::server::{Folders, TestServer, path_text, status_of};
use qvis::server::RenderResponse;
use serde_json::{Value, json};

fn render(server: &TestServer, scene: &str, request: Value) -> RenderResponse {
    let reply = server
        .client
        .post_raw(
            &format!("/v1/scenes/{scene}/render"),
            "application/json",
            request.to_string().as_bytes(),
        )
        .expect("a render");
    serde_json::from_slice(&reply.body).expect("a render response")
}

fn refused(server: &TestServer, scene: &str, request: Value) -> (u16, String) {
    status_of(server.client.post_raw(
        &format!("/v1/scenes/{scene}/render"),
        "application/json",
        request.to_string().as_bytes(),
    ))
}

/// Width and height of a base64 PNG.
fn png_size(image: &str) -> (u32, u32) {
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(image)
        .expect("base64");
    let reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .expect("a PNG");
    (reader.info().width, reader.info().height)
}

#[test]
fn renders_answer_three_images_of_the_asked_size_without_the_token() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[("QVIS__SERVER__TOKEN", "secret")]);
    let ao = render(&server, "ground_box", json!({}));
    assert_eq!((ao.width, ao.height, ao.samples), (256, 192, 16));
    for image in [&ao.images.qvis, &ao.images.reference, &ao.images.difference] {
        assert_eq!(png_size(image), (256, 192));
    }
    assert!(ao.lit_pixels > 0 && ao.lit_pixels <= 256 * 192);
    assert_eq!(ao.segments, ao.lit_pixels * 16);
    assert!((0.0..=1.0).contains(&ao.mean_error), "{}", ao.mean_error);
    assert!(ao.false_free + ao.false_occluded <= 1.0);

    let shadow = render(
        &server,
        "ground_box",
        json!({"mode": "shadow", "width": 64, "height": 48, "samples": 8,
               "camera": {"eye": [12, 8, 12], "target": [0, 0, 0], "fov_degrees": 40},
               "light": {"corner": [-2, 6, -2], "edges": [[4, 0, 0], [0, 0, 4]]}}),
    );
    assert_eq!(png_size(&shadow.images.qvis), (64, 48));
    assert_eq!(shadow.camera.eye, [12.0, 8.0, 12.0]);
    assert_eq!(shadow.segments, shadow.lit_pixels * 8);
}

#[test]
fn renders_refuse_what_they_cannot_bound_or_use() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let bad = [
        json!({"width": 0}),
        json!({"height": 4096}),
        json!({"samples": 0}),
        json!({"samples": 5000}),
        json!({"camera": {"eye": [1, 1, 1], "target": [1, 1, 1]}}),
        json!({"camera": {"eye": [1, 1, 1], "target": [0, 0, 0], "fov_degrees": 0}}),
        json!({"camera": {"eye": [1e30, 1, 1], "target": [0, 0, 0]}}),
        json!({"radius": -1}),
        json!({"mode": "shadow", "light": {"corner": [0, 5, 0], "edges": [[1, 0, 0], [2, 0, 0]]}}),
        json!({"colour": "red"}),
    ];
    for request in bad {
        let (status, message) = refused(&server, "ground_box", request.clone());
        assert_eq!(status, 400, "{request}: {message}");
    }
    // 2048 × 2048 × 1 is over the 1,048,576 segments of one request.
    let (status, message) = refused(
        &server,
        "ground_box",
        json!({"width": 2048, "height": 2048, "samples": 1}),
    );
    assert_eq!(status, 413, "{message}");
    assert!(message.contains("1048576"), "{message}");
    assert_eq!(refused(&server, "nowhere", json!({})).0, 404);
}

#[test]
fn plots_come_from_the_newest_run_of_the_bench_folder_by_name_only() {
    let folders = Folders::with(&[]);
    let bench = folders.root.path().join("results");
    let env = [("QVIS__STORAGE__BENCH", path_text(&bench))];
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
    let server = TestServer::ready(&folders, &env);
    let base = server.client.base().to_owned();
    let get = |path: &str| ureq::get(&format!("{base}{path}")).call();
    let list = || -> Value {
        let text = get("/v1/plots")
            .unwrap()
            .body_mut()
            .read_to_string()
            .unwrap();
        serde_json::from_str(&text).unwrap()
    };
    assert_eq!(list(), json!({"plots": []}));

    std::fs::create_dir_all(bench.join("2026-03-01")).unwrap();
    std::fs::write(bench.join("2026-03-01/segments_x.svg"), "<svg/>").unwrap();
    std::fs::write(bench.join("secret.txt"), "no").unwrap();
    assert_eq!(
        list(),
        json!({"run": "2026-03-01", "plots": ["segments_x.svg"]})
    );
    let mut plot = get("/v1/plots/segments_x.svg").unwrap();
    let headers = plot.headers().clone();
    assert_eq!(plot.body_mut().read_to_string().unwrap(), "<svg/>");
    assert_eq!(headers["content-type"], "image/svg+xml");
    assert!(headers.contains_key("content-security-policy"));
    for path in ["secret.txt", "..%2Fsecret.txt", "nothing.svg"] {
        let error = get(&format!("/v1/plots/{path}")).unwrap_err();
        assert!(
            matches!(error, ureq::Error::StatusCode(404)),
            "{path}: {error}"
        );
    }
}

#[test]
fn the_page_and_its_assets_are_served_with_their_policy() {
    let folders = Folders::with(&[]);
    let server = TestServer::ready(&folders, &[]);
    let base = server.client.base().to_owned();
    for (path, kind) in [
        ("/", "text/html"),
        ("/page/app.js", "text/javascript"),
        ("/page/style.css", "text/css"),
    ] {
        let reply = ureq::get(&format!("{base}{path}")).call().unwrap();
        let headers = reply.headers();
        assert!(
            headers["content-type"].to_str().unwrap().starts_with(kind),
            "{path}"
        );
        assert!(headers.contains_key("content-security-policy"), "{path}");
    }
    let missing = ureq::get(&format!("{base}/page/secret.js")).call();
    assert!(matches!(missing, Err(ureq::Error::StatusCode(404))));
}

/// In an `answer_mode`, qvis answers as a segment batch in that mode does:
/// certified, its image is the reference's; without proof layers, 409.
#[test]
fn renders_answer_in_a_mode() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[("QVIS__BUILD__PROOFS", "true")]);
    let request = |mode: &str| json!({"mode": "shadow", "width": 48, "height": 32, "samples": 8, "answer_mode": mode});
    let certified = render(&server, "ground_box", request("certified"));
    assert_eq!(certified.mean_error, 0.0);
    assert_eq!((certified.false_occluded, certified.false_free), (0.0, 0.0));
    assert_eq!(certified.images.qvis, certified.images.reference);
    let classes = certified.classes.expect("classes in a mode");
    assert_eq!(classes.total() as usize, certified.segments);
    let approximate = render(&server, "ground_box", request("approximate"));
    assert!(approximate.classes.is_some() && approximate.mean_error <= 0.05);
    assert!(render(&server, "ground_box", json!({})).classes.is_none());
    server.stop();

    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let (status, message) = refused(&server, "ground_box", request("certified"));
    assert_eq!(status, 409, "{message}");
}
