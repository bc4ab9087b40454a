//! The `build`, `inspect` and `query` commands, run as a user runs them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use glam::Vec3;
use qvis::archive::{Archive, Verify};
use qvis::query::{LocalSegment, QueryOptions, Segment};
use qvis::scene::samples::known_segments;
use qvis::wire::encode_segments;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// Run `qvis ARGS…`; the output, with stdout and stderr as text.
fn qvis(args: &[&str]) -> (Output, String, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_qvis"))
        .args(args)
        .output()
        .expect("qvis runs");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    (output, stdout, stderr)
}

/// Run `qvis ARGS…`, which must succeed; its stdout.
fn qvis_ok(args: &[&str]) -> String {
    let (output, stdout, stderr) = qvis(args);
    assert!(
        output.status.success(),
        "qvis {args:?}: {}\n{stdout}\n{stderr}",
        output.status
    );
    stdout
}

fn text(path: &Path) -> &str {
    path.to_str().expect("UTF-8 temp path")
}

/// `qvis build scenes/ground_box.glb -o DIR/g.qvis --directions 4` (48 directions, ~0.2 s).
fn built_archive() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("temp dir");
    let archive = dir.path().join("g.qvis");
    let scene = repo("scenes/ground_box.glb");
    let stdout = qvis_ok(&[
        "build",
        text(&scene),
        "-o",
        text(&archive),
        "--directions",
        "4",
    ]);
    assert!(stdout.contains("48 directions"), "{stdout}");
    (dir, archive)
}

/// The known segments of `ground_box`, in the wire format and in local coordinates.
fn known(archive: &Archive) -> (Vec<u8>, Vec<LocalSegment>) {
    let segments: Vec<Segment> = known_segments("ground_box")
        .iter()
        .map(|k| Segment::new(Vec3::from_array(k.from), Vec3::from_array(k.to)))
        .collect();
    assert!(!segments.is_empty(), "ground_box has known segments");
    let origin = archive.index().origin;
    let local = segments
        .iter()
        .map(|s| s.to_local(origin).expect("finite"))
        .collect();
    (encode_segments(&segments), local)
}

/// `qvis query ARCHIVE --segments FILE --out OUT [extra…]`; the bytes of OUT.
fn query_file(archive: &Path, wire: &[u8], extra: &[&str]) -> Vec<u8> {
    let segments = archive.with_file_name("segments.bin");
    let out = archive.with_file_name("answers.bin");
    std::fs::write(&segments, wire).expect("writable");
    let mut args = vec![
        "query",
        text(archive),
        "--segments",
        text(&segments),
        "--out",
        text(&out),
    ];
    args.extend(extra);
    qvis_ok(&args);
    std::fs::read(&out).expect("answers written")
}

#[test]
fn inspect_verifies_every_checksum() {
    let (_dir, archive) = built_archive();
    let stdout = qvis_ok(&["inspect", text(&archive)]);
    assert!(stdout.contains("checksums"), "{stdout}");
    assert!(stdout.contains("all"), "{stdout}");
    assert!(stdout.contains("sections verified"), "{stdout}");
}

#[test]
fn random_query_compares_with_the_exact_reference() {
    let (_dir, archive) = built_archive();
    let scene = repo("scenes/ground_box.glb");
    let stdout = qvis_ok(&[
        "query",
        text(&archive),
        "--random",
        "10000",
        "--exact",
        text(&scene),
    ]);
    assert!(stdout.contains("10000 segments"), "{stdout}");
    assert!(stdout.contains("exact (obvhs)"), "{stdout}");
    assert!(stdout.contains("misclassified"), "{stdout}");
}

#[test]
fn query_out_holds_one_byte_per_segment_equal_to_the_library() {
    let (_dir, path) = built_archive();
    let archive = Archive::open(&path, Verify::AtOpen).expect("opens");
    let (wire, segments) = known(&archive);
    let options = QueryOptions::default();
    let expected: Vec<u8> = segments
        .iter()
        .map(|s| u8::from(archive.index().occluded(s, &options)))
        .collect();
    assert!(
        expected.contains(&0) && expected.contains(&1),
        "{expected:?}"
    );
    assert_eq!(query_file(&path, &wire, &[]), expected, "1 = occluded");
    assert_eq!(query_file(&path, &wire, &["--lazy"]), expected, "--lazy");
}

#[test]
fn query_interpolate_writes_one_f32_visibility_per_segment() {
    let (_dir, path) = built_archive();
    let archive = Archive::open(&path, Verify::AtOpen).expect("opens");
    let (wire, segments) = known(&archive);
    let options = QueryOptions::default();
    let expected: Vec<u8> = segments
        .iter()
        .flat_map(|s| (archive.index().visibility(s, &options) as f32).to_le_bytes())
        .collect();
    let got = query_file(&path, &wire, &["--interpolate"]);
    assert_eq!(got.len(), 4 * segments.len());
    assert_eq!(got, expected);
}

#[test]
fn segments_file_of_a_partial_record_is_refused() {
    let (dir, archive) = built_archive();
    let segments = dir.path().join("bad.bin");
    std::fs::write(&segments, [0u8; 25]).expect("writable");
    let (output, _, stderr) = qvis(&["query", text(&archive), "--segments", text(&segments)]);
    assert!(!output.status.success());
    assert!(stderr.contains("24-byte records"), "{stderr}");
}

#[test]
fn help_of_each_archive_command_succeeds() {
    for command in ["build", "query", "inspect"] {
        let stdout = qvis_ok(&[command, "--help"]);
        assert!(stdout.contains("Usage"), "{command} --help: {stdout}");
    }
}

#[test]
fn exact_comparison_against_another_scene_is_refused() {
    let (_dir, archive) = built_archive();
    let other = repo("scenes/thin_walls.glb");
    let args = [
        "query",
        text(&archive),
        "--random",
        "100",
        "--exact",
        text(&other),
    ];
    let (output, _, stderr) = qvis(&args);
    assert!(!output.status.success());
    assert!(
        stderr.contains("not the scene this archive was built from"),
        "{stderr}"
    );
}
