//! The binary segment endpoint on loopback beside the in-process rate, on
//! the same archive and the same 10⁶ segments (issue #13: ≥ 50% of it).
//!
//! A measurement, not a check, so ignored by default:
//!
//! ```text
//! cargo test --release --test http_bench -- --ignored --nocapture
//! QVIS_HTTP_SCENE=../shared/scenes-real/sponza/Sponza.gltf QVIS_HTTP_ARCHIVE=/tmp/sponza.qvis \
//!     cargo test --release --test http_bench -- --ignored --nocapture
//! ```
//!
//! Without `QVIS_HTTP_SCENE` the server builds `5trees` at 48 directions.
//! With it, the server serves the scene's own folder (which should hold
//! that one scene) and `QVIS_HTTP_ARCHIVE`, an archive of it built at the
//! defaults (`qvis build SCENE -o X.qvis`), linked into its archives folder.
//! `QVIS_HTTP_THREADS` (default 1) sets the query threads of both sides.

use std::path::{Path, PathBuf};
use std::time::Instant;

use qvis::archive::{Archive, Verify};
use qvis::bench::measure::{cpu_seconds, median};
use qvis::client::SegmentOptions;
use qvis::query::{Answerer, DirectionMode, LocalSegment, QueryOptions, Segment};
use qvis::workload;

mod common;
use common::server::{Folders, TestServer, WAIT, path_text};

const SEGMENTS: usize = 1_000_000;
const PASSES: usize = 5;

/// Median seconds and CPU seconds of `PASSES` runs of `work`, after one untimed run.
fn timed<T>(work: impl Fn() -> T) -> (T, f64, f64) {
    let out = work();
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..PASSES {
        let (start, cpu_start) = (Instant::now(), cpu_seconds().unwrap_or(0.0));
        drop(std::hint::black_box(work()));
        wall.push(start.elapsed().as_secs_f64());
        cpu.push(cpu_seconds().unwrap_or(0.0) - cpu_start);
    }
    (out, median(&mut wall), median(&mut cpu))
}

/// The served folders and the scene's name: the scene's own folder and a
/// link to its archive, or a copy of `5trees` that the server builds.
fn folders() -> (Folders, Option<PathBuf>, String) {
    let Ok(scene) = std::env::var("QVIS_HTTP_SCENE") else {
        return (Folders::with(&["5trees"]), None, "5trees".into());
    };
    let scene = Path::new(&scene)
        .canonicalize()
        .expect("QVIS_HTTP_SCENE exists");
    let archive =
        std::env::var("QVIS_HTTP_ARCHIVE").expect("QVIS_HTTP_ARCHIVE beside QVIS_HTTP_SCENE");
    let name = scene.file_stem().unwrap().to_string_lossy().into_owned();
    let folders = Folders::with(&[]);
    let link = folders.archives.join(format!("{name}.qvis"));
    std::os::unix::fs::symlink(Path::new(&archive).canonicalize().unwrap(), &link).unwrap();
    (folders, scene.parent().map(Path::to_owned), name)
}

#[test]
#[ignore = "a measurement: run with --ignored --nocapture"]
fn binary_endpoint_beside_in_process() {
    let threads: usize = std::env::var("QVIS_HTTP_THREADS").map_or(1, |t| t.parse().unwrap());
    let (folders, scene_folder, name) = folders();
    let mut env = vec![("QVIS__WORKERS__QUERY_THREADS", threads.to_string())];
    if let Some(folder) = &scene_folder {
        env.push(("QVIS__STORAGE__SCENES", path_text(folder)));
    }
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
    let server = TestServer::ready(&folders, &env);
    server
        .client
        .wait_scene(&name, WAIT)
        .expect("the scene is served");

    let archive = Archive::open(
        &folders.archives.join(format!("{name}.qvis")),
        Verify::AtOpen,
    )
    .expect("the served archive opens");
    let index = archive.index();
    // World f32 segments, as the wire carries them; the in-process side
    // answers the very same ones, moved into local coordinates.
    let world: Vec<Segment> = workload::uniform_in_box(&index.local_bounds, SEGMENTS, 1)
        .iter()
        .map(|s| {
            Segment::new(
                (s.p0 + index.origin).as_vec3(),
                (s.p1 + index.origin).as_vec3(),
            )
        })
        .collect();
    let local: Vec<LocalSegment> = world
        .iter()
        .map(|s| s.to_local(index.origin).unwrap())
        .collect();

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let answerer = index.answerer(QueryOptions::default(), DirectionMode::Nearest);
    let (in_process, seconds, cpu) =
        timed(|| pool.install(|| answerer.answer_batch(&local).occluded));
    let options = SegmentOptions::default();
    let (http, http_seconds, http_cpu) = timed(|| {
        server
            .client
            .segments_binary(&name, &world, &options)
            .expect("answers")
    });
    server.stop();

    assert_eq!(http, in_process, "the endpoint answers as the library does");
    let rate = |s: f64| SEGMENTS as f64 / s / 1e6;
    println!(
        "{name}, {SEGMENTS} segments, {threads} query thread(s), medians of {PASSES} passes:\n\
         in process: {:.2} M segments/s ({seconds:.3} s, {cpu:.3} s of CPU)\n\
         binary endpoint on loopback: {:.2} M segments/s ({http_seconds:.3} s, {http_cpu:.3} s \
         of CPU, client and server)\n\
         endpoint / in process: {:.0}% (target ≥ 50%)",
        rate(seconds),
        rate(http_seconds),
        100.0 * seconds / http_seconds
    );
}
