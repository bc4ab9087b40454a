//! Issue 11's findings about uploads, builds and restarts, each reproduced
//! against a real server (`common::server`) and answered as the README's
//! reliability section says: a clear 4xx before any work, nothing read
//! outside the scene, nothing left behind, no crash loop.

use std::path::Path;
use std::time::{Duration, Instant};

use qvis::client::{ClientError, SceneStatus};
use qvis::server::{BuildRequest, JobState};

mod common;
use common::gltf::{Doc, TRIANGLES, U32, instancing_bomb};
use common::server::{Folders, TestServer, WAIT, status_of, wait_for};

/// A one-triangle GLB whose buffer is the file `uri` instead of its own bytes.
fn glb_reading(uri: &str) -> Vec<u8> {
    Doc::default()
        .prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None)
        .glb_with_buffer(&format!(r#"{{"byteLength":36,"uri":"{uri}"}}"#))
}

/// Hidden files (the server's temporary files) in `folder`.
fn hidden_files(folder: &Path) -> Vec<String> {
    std::fs::read_dir(folder)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.starts_with('.'))
                .collect()
        })
        .unwrap_or_default()
}

/// Finding 1: an upload naming a host file as its buffer was read; the
/// error told whether the path existed.
#[test]
fn finding1_an_upload_cannot_read_host_files_and_errors_reveal_nothing() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let mut messages = Vec::new();
    for uri in ["/etc/passwd", "../../../../etc/passwd", "/no/such/file"] {
        let (status, message) = status_of(client.upload_glb("x", &glb_reading(uri)));
        assert_eq!(status, 400, "{uri}: {message}");
        assert!(
            message.contains("not an embedded data: buffer"),
            "{message}"
        );
        let root = folders.root.path().to_string_lossy().into_owned();
        assert!(!message.contains(&root), "names a host path: {message}");
        messages.push(message.replace(uri, "URI"));
    }
    assert!(
        messages.windows(2).all(|w| w[0] == w[1]),
        "existing and missing files are refused alike: {messages:?}"
    );
    assert!(status_of(client.scene("x")).0 == 404, "nothing was added");
    assert!(hidden_files(&folders.archives.join("scenes")).is_empty());
    server.stop();
}

/// Finding 2: `/dev/zero` as a buffer was read without bound.
#[test]
fn finding2_an_upload_naming_dev_zero_is_refused_at_once() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let (status, message) = status_of(server.client.upload_glb("zero", &glb_reading("/dev/zero")));
    assert_eq!(status, 400, "{message}");
    server.client.health().expect("the server is alive");
    server.stop();
}

/// Finding 3: a 5 MB file instancing one mesh 100,000 times aborted the
/// process, and its check file, picked up as a scene, aborted every restart.
#[test]
fn finding3_an_instancing_bomb_is_refused_and_leaves_nothing() {
    let folders = Folders::with(&["ground_box"]);
    let bomb = instancing_bomb(100_000, 10_000);
    let server = TestServer::ready(&folders, &[]);
    let (status, message) = status_of(server.client.upload_glb("bomb", &bomb));
    assert_eq!(status, 400, "{message}");
    assert!(message.contains("triangles"), "{message}");
    server.stop();
    let uploads = std::fs::read_dir(folders.archives.join("scenes"))
        .unwrap()
        .count();
    assert_eq!(uploads, 0, "nothing kept of the refused upload");
    let server = TestServer::ready(&folders, &[]);
    assert_eq!(server.scene_names(), ["ground_box"]);
    server.stop();
}

/// Finding 4: parameters within the documented ranges asked for hundreds
/// of gigabytes; the job aborted the process and was re-queued at every start.
#[test]
fn finding4_builds_beyond_the_budget_are_refused_with_their_estimate() {
    let folders = Folders::with(&["pinetree"]);
    let server = TestServer::ready(&folders, &[]);
    let requests = [
        BuildRequest {
            voxel_fraction: Some(1e-300),
            ..BuildRequest::default()
        },
        BuildRequest {
            voxel_fraction: Some(0.0001),
            ..BuildRequest::default()
        },
        BuildRequest {
            resolution: Some(8192),
            slices: Some(65535),
            ..BuildRequest::default()
        },
    ];
    for request in &requests {
        let (status, message) = status_of(server.client.rebuild("pinetree", request));
        assert_eq!(status, 400, "{request:?}: {message}");
        assert!(message.contains("limits.build_"), "{message}");
        assert!(message.contains("peak memory"), "the estimate: {message}");
    }
    assert!(
        server.client.jobs().unwrap().len() == 1,
        "only the initial build ran"
    );
    server.stop();
}

/// Finding 4, the crash loop: a build that was running when the server
/// died is re-queued only until it has crashed `limits.build_attempts` times.
#[test]
fn finding4_a_build_that_keeps_crashing_the_server_is_failed_not_requeued() {
    let folders = Folders::with(&["ground_box"]);
    let jobs = folders.archives.join("jobs");
    std::fs::create_dir_all(&jobs).unwrap();
    let record = |crashes: u32| {
        serde_json::json!({
            "id": 7, "scene": "ground_box", "state": "running", "progress": 0.5,
            "directions_done": 24, "directions_total": 48, "params": {},
            "slicer": "cpu (rayon)", "queued_at": 1.0, "started_at": 2.0, "crashes": crashes,
        })
        .to_string()
    };
    // Two crashes so far: this start re-queues it (the third run).
    std::fs::write(jobs.join("00000007.json"), record(1)).unwrap();
    let server = TestServer::ready(&folders, &[("QVIS__LIMITS__BUILD_ATTEMPTS", "3")]);
    let scene = server.client.wait_scene("ground_box", WAIT).unwrap();
    assert_eq!(scene.state, SceneStatus::Ready, "{scene:?}");
    server.stop();
    // A third crash: failed with the reason, not built, and ready to serve.
    std::fs::remove_file(folders.archives.join("ground_box.qvis")).unwrap();
    for entry in std::fs::read_dir(&jobs).unwrap() {
        std::fs::remove_file(entry.unwrap().path()).unwrap();
    }
    std::fs::write(jobs.join("00000007.json"), record(2)).unwrap();
    let server = TestServer::ready(&folders, &[("QVIS__LIMITS__BUILD_ATTEMPTS", "3")]);
    let scene = server.client.scene("ground_box").unwrap();
    assert_eq!(scene.state, SceneStatus::Failed, "{scene:?}");
    assert!(scene.error.unwrap().contains("3 times"));
    assert!(server.client.jobs().unwrap().iter().all(|j| j.id == 7));
    // Submitting it again is the way out.
    let job = server
        .client
        .rebuild("ground_box", &BuildRequest::default())
        .unwrap();
    assert_eq!(
        server.client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    server.stop();
}

/// Finding 6: a 31 KB upload of 200,000 coincident triangles held the
/// build worker for a projected 2.6 hours.
#[test]
fn finding6_an_upload_whose_build_would_take_hours_is_refused() {
    // No scene of its own: at 507 directions it would build for a minute first.
    let folders = Folders::with(&[]);
    let corners: Vec<u32> = [0, 1, 2].repeat(200_000);
    let coincident = Doc::default()
        .prim(
            TRIANGLES,
            &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.3]],
            Some((U32, &corners)),
        )
        .glb();
    let server = TestServer::ready(&folders, &[("QVIS__BUILD__DIRECTIONS", "13")]);
    let (status, message) = status_of(server.client.upload_glb("pile", &coincident));
    assert_eq!(status, 400, "{message}");
    assert!(message.contains("limits.build_seconds"), "{message}");
    server.stop();
}

/// Finding 7: a DELETE late in a build left the archive the build wrote.
#[test]
fn finding7_a_late_delete_cancels_the_build_and_leaves_no_archive() {
    let folders = Folders::with(&["5trees"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let slow = BuildRequest {
        directions: Some(10),
        ..BuildRequest::default()
    };
    let job = client.rebuild("5trees", &slow).unwrap();
    wait_for(|| client.job(job.id).unwrap().directions_done > 0);
    client.delete_scene("5trees").unwrap();
    let ended = client.wait_job(job.id, WAIT).unwrap();
    assert_eq!(ended.state, JobState::Cancelled, "{ended:?}");
    assert!(!folders.archives.join("5trees.qvis").exists());
    assert_eq!(hidden_files(&folders.archives), Vec::<String>::new());
    server.stop();
}

/// A stale build (its scene deleted and created again while it ran) never
/// swaps in its archive: the re-created scene's own build does.
#[test]
fn a_stale_build_never_replaces_the_archive_of_a_recreated_scene() {
    let folders = Folders::with(&["5trees"]);
    let server = TestServer::ready(&folders, &[]);
    let client = &server.client;
    let stale = client
        .rebuild(
            "5trees",
            &BuildRequest {
                directions: Some(10),
                ..BuildRequest::default()
            },
        )
        .unwrap();
    wait_for(|| client.job(stale.id).unwrap().directions_done > 0);
    client.delete_scene("5trees").unwrap();
    let fresh = client.register_path("5trees.glb", None).unwrap();
    assert_eq!(
        client.wait_job(fresh.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    assert_eq!(
        client.wait_job(stale.id, WAIT).unwrap().state,
        JobState::Cancelled
    );
    let served = client.scene("5trees").unwrap().archive.unwrap();
    assert_eq!(served.directions, 48, "the re-created scene's own build");
    assert_eq!(folders.archive("5trees").header().directions, 48);
    server.stop();
}

/// Finding 7: scenes registered by path were forgotten at restart, their
/// archives kept.
#[test]
fn finding7_scenes_registered_by_path_persist_across_restarts() {
    let folders = Folders::with(&["ground_box"]);
    std::fs::create_dir_all(folders.scenes.join("sub")).unwrap();
    std::fs::copy(
        folders.scenes.join("ground_box.glb"),
        folders.scenes.join("sub/box.glb"),
    )
    .unwrap();
    let server = TestServer::ready(&folders, &[]);
    let job = server
        .client
        .register_path("sub/box.glb", Some("box2"))
        .unwrap();
    assert_eq!(
        server.client.wait_job(job.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    server.stop();
    let server = TestServer::ready(&folders, &[]);
    let scene = server.client.scene("box2").unwrap();
    assert_eq!(scene.state, SceneStatus::Ready);
    assert_eq!(
        server.client.jobs().unwrap().len(),
        2,
        "loaded, not rebuilt"
    );
    server.client.delete_scene("box2").unwrap();
    server.stop();
    let server = TestServer::ready(&folders, &[]);
    assert_eq!(status_of(server.client.scene("box2")).0, 404);
    assert!(!folders.archives.join("box2.qvis").exists());
    server.stop();
}

/// Finding 8: temporary files of builds and uploads left by a crash were
/// never removed (and a left-over check file became a scene).
#[test]
fn finding8_leftovers_of_a_crash_are_swept_at_start() {
    let folders = Folders::with(&["ground_box"]);
    let uploads = folders.archives.join("scenes");
    std::fs::create_dir_all(&uploads).unwrap();
    std::fs::create_dir_all(folders.archives.join("jobs")).unwrap();
    let leftovers = [
        folders.archives.join(".ground_box.qvis.4242.tmp"),
        folders.archives.join(".ground_box.job-3.qvis"),
        uploads.join(".x.upload-4242-0.glb"),
        uploads.join("x.glb.check.glb"),
        folders.archives.join("jobs/.00000009.json.tmp"),
    ];
    for file in &leftovers {
        std::fs::write(file, b"left by a crash").unwrap();
    }
    let server = TestServer::ready(&folders, &[]);
    for file in &leftovers {
        assert!(!file.exists(), "{} was kept", file.display());
    }
    assert_eq!(server.scene_names(), ["ground_box"]);
    server.stop();
}

/// Finding 9, the smaller ones of builds and the token.
#[test]
fn finding9_paths_long_targets_bearer_case_and_the_latest_job() {
    let folders = Folders::with(&["5trees"]);
    let token = [("QVIS__SERVER__TOKEN", "s3cret")];
    let server = TestServer::ready(&folders, &token);
    let client = server.client.clone().with_token("s3cret");
    // `.` is the scenes folder, not a scene.
    let (status, message) = status_of(client.register_path(".", Some("dot")));
    assert_eq!(status, 400, "{message}");
    // A long request target gets the API's JSON error.
    let long = format!("/v1/scenes?name={}", "x".repeat(10_000));
    match client.post_raw(&long, "model/gltf-binary", &[]) {
        Err(ClientError::Api { status, code, .. }) => {
            assert_eq!((status, code.as_str()), (414, "uri_too_long"))
        }
        other => panic!("expected a JSON 414, got {other:?}"),
    }
    // The scheme is case-insensitive.
    let lower = raw_delete(&server, "/v1/jobs/999", "bearer s3cret");
    assert_eq!(lower, 404, "authorized, then no such job");
    assert_eq!(raw_delete(&server, "/v1/jobs/999", "bearer wrong"), 401);
    // A later job supersedes (cancels) the earlier, and while it runs the
    // scene names it.
    let slow = BuildRequest {
        directions: Some(10),
        ..BuildRequest::default()
    };
    let first = client.rebuild("5trees", &slow).unwrap();
    let second = client.rebuild("5trees", &slow).unwrap();
    let first = client.wait_job(first.id, WAIT).unwrap();
    assert_eq!(first.state, JobState::Cancelled, "{first:?}");
    let scene = client.scene("5trees").unwrap();
    let second_now = client.job(second.id).unwrap();
    if !second_now.state.is_finished() {
        assert_eq!(scene.job, Some(second.id), "{scene:?}");
    }
    assert_eq!(
        client.wait_job(second.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    server.stop();
}

/// Finding 9: validating `"directions": 256` blocked the async runtime for
/// 0.66 s; eight submissions held `/healthz` for 3.6 s. (Eight checks at
/// once need `limits.scene_checks` = 8: beyond it they are refused busy.)
#[test]
fn finding9_validating_builds_does_not_block_the_runtime() {
    let folders = Folders::with(&["pinetree"]);
    // 196,608 directions of the pine tree: about 20 minutes, over a minute's budget.
    let limits = [
        ("QVIS__LIMITS__BUILD_SECONDS", "60"),
        ("QVIS__LIMITS__SCENE_CHECKS", "8"),
    ];
    let server = TestServer::ready(&folders, &limits);
    let submits: Vec<_> = (0..8)
        .map(|_| {
            let client = server.client.clone();
            std::thread::spawn(move || {
                let request = BuildRequest {
                    directions: Some(256),
                    ..BuildRequest::default()
                };
                status_of(client.rebuild("pinetree", &request)).0
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    let start = Instant::now();
    server.client.health().unwrap();
    let latency = start.elapsed();
    for submit in submits {
        assert_eq!(submit.join().unwrap(), 400, "over the time budget");
    }
    // Generous for two busy cores: the runtime answered while eight
    // validations ran beside it (before: 3.6 s).
    assert!(
        latency < Duration::from_secs(2),
        "/healthz took {latency:?}"
    );
    server.stop();
}

/// A request with a raw `Authorization` header; its status.
fn raw_delete(server: &TestServer, path: &str, authorization: &str) -> u16 {
    let url = format!("{}{path}", server.client.base());
    match ureq::delete(&url)
        .header("authorization", authorization)
        .call()
    {
        Ok(reply) => reply.status().as_u16(),
        Err(ureq::Error::StatusCode(code)) => code,
        Err(e) => panic!("{e}"),
    }
}

/// Two builds of one scene at once wrote the same temporary file; now each
/// stages its own, and only the latest job's archive is served.
#[test]
fn concurrent_builds_of_one_scene_never_share_a_file() {
    let folders = Folders::with(&["5trees"]);
    let server = TestServer::ready(&folders, &[("QVIS__WORKERS__BUILD_CONCURRENCY", "2")]);
    let client = &server.client;
    let build = |directions| BuildRequest {
        directions: Some(directions),
        ..BuildRequest::default()
    };
    // With two build slots both start at once, each in its own staging
    // file; the newer supersedes (cancels) the older.
    let older = client.rebuild("5trees", &build(9)).unwrap();
    let newer = client.rebuild("5trees", &build(8)).unwrap();
    assert_eq!(
        client.wait_job(newer.id, WAIT).unwrap().state,
        JobState::Succeeded
    );
    let older = client.wait_job(older.id, WAIT).unwrap();
    assert_eq!(older.state, JobState::Cancelled, "superseded: {older:?}");
    assert_eq!(folders.archive("5trees").header().directions, 3 * 8 * 8);
    folders
        .archive("5trees")
        .verify_all()
        .expect("an intact archive");
    assert_eq!(hidden_files(&folders.archives), Vec::<String>::new());
    server.stop();
}

/// Two uploads of one name at once: one is taken, the other refused, and
/// neither leaves a temporary file.
#[test]
fn concurrent_uploads_of_one_name_take_it_once() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let walls = std::fs::read(common::scenes::sample_path("thin_walls")).unwrap();
    let uploads: Vec<_> = (0..4)
        .map(|_| {
            let (client, walls) = (server.client.clone(), walls.clone());
            std::thread::spawn(move || client.upload_glb("walls", &walls).map(|_| ()))
        })
        .collect();
    let results: Vec<_> = uploads.into_iter().map(|u| u.join().unwrap()).collect();
    assert_eq!(
        results.iter().filter(|r| r.is_ok()).count(),
        1,
        "{results:?}"
    );
    for refused in results.into_iter().filter(Result::is_err) {
        assert_eq!(status_of(refused).0, 409);
    }
    assert_eq!(
        server.client.wait_scene("walls", WAIT).unwrap().state,
        SceneStatus::Ready
    );
    assert_eq!(
        hidden_files(&folders.archives.join("scenes")),
        Vec::<String>::new()
    );
    server.stop();
}

/// The status of a raw HTTP/1.1 request to `server` with `headers` (lines
/// `Name: value`, a `Host` among them) and `body`.
fn raw_status(server: &TestServer, request_line: &str, headers: &[&str], body: &[u8]) -> u16 {
    use std::io::{Read, Write};
    let addr = server.client.base().trim_start_matches("http://");
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    let mut head = format!("{request_line}\r\n");
    for header in headers {
        head.push_str(&format!("{header}\r\n"));
    }
    head.push_str(&format!(
        "Content-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    ));
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(body).unwrap();
    let mut reply = String::new();
    let _ = stream.read_to_string(&mut reply);
    let status = reply.split_whitespace().nth(1).unwrap_or_default();
    status
        .parse()
        .unwrap_or_else(|_| panic!("no status in {reply:?}"))
}

/// Finding 10 (a review of the server): with no token, a web page of any
/// origin could upload scenes and start builds with "simple" cross-site
/// requests (text/plain bodies), and a name rebound to 127.0.0.1 reached
/// everything. Now uploads and build requests take only their own media
/// types, and a server without a token answers only requests to and from
/// loopback.
#[test]
fn finding10_cross_site_requests_and_foreign_hosts_are_refused() {
    let folders = Folders::with(&["ground_box"]);
    let server = TestServer::ready(&folders, &[]);
    let local = format!(
        "Host: {}",
        server.client.base().trim_start_matches("http://")
    );
    let glb = std::fs::read(common::scenes::sample_path("thin_walls")).unwrap();
    let post = |target: &str, headers: &[&str], body: &[u8]| {
        let mut all = vec![local.as_str()];
        all.extend_from_slice(headers);
        raw_status(&server, &format!("POST {target} HTTP/1.1"), &all, body)
    };
    let text = "Content-Type: text/plain";
    assert_eq!(post("/v1/scenes?name=csrf", &[text], &glb), 415);
    assert_eq!(
        post("/v1/scenes/ground_box/jobs", &[text], b"{\"proofs\": true}"),
        415
    );
    let evil = "Origin: http://evil.example";
    let json = "Content-Type: application/json";
    assert_eq!(
        post("/v1/scenes/ground_box/jobs", &[json, evil], b"{}"),
        403
    );
    let rebound = ["Host: attacker.example:8080"];
    assert_eq!(
        raw_status(&server, "GET /v1/scenes HTTP/1.1", &rebound, b""),
        403
    );
    let own = format!(
        "Origin: http://{}",
        server.client.base().trim_start_matches("http://")
    );
    assert_eq!(
        post("/v1/scenes/ground_box/jobs", &[json, &own], b"{}"),
        202
    );
    // Media types are compared without regard to case.
    let upper = "Content-Type: Model/GLTF-Binary";
    assert_eq!(post("/v1/scenes?name=walls", &[upper], &glb), 202);
    assert_eq!(server.scene_names(), ["ground_box", "walls"]);
    server.stop();

    // A token guards the server instead: any name may reach it.
    let server = TestServer::ready(&folders, &[("QVIS__SERVER__TOKEN", "s3cret")]);
    assert_eq!(
        raw_status(&server, "GET /v1/scenes HTTP/1.1", &rebound, b""),
        200
    );
    server.stop();
}
