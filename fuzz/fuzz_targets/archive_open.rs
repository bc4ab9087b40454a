//! Any bytes as an archive file: `Archive::open` in both verify modes must
//! return a typed error or an archive whose queries and checks never panic.
//!
//! Random bytes rarely pass the checksums, so each input is also tried
//! resealed (every checksum recomputed, see `archive_bytes.rs`): mutations of
//! a valid seed archive then reach the structural checks behind them.

#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use glam::{DVec3, Vec3};
use libfuzzer_sys::fuzz_target;
use qvis::archive::{Archive, ArchiveError, Verify};
use qvis::query::{LocalSegment, QueryOptions, Segment, Variant};

#[path = "../archive_bytes.rs"]
mod archive_bytes;

/// One temporary file, rewritten for every input.
fn scratch() -> &'static PathBuf {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, path) = DIR.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("input.qvis");
        (dir, path)
    });
    path
}

/// Segments as a client sends them, in world space: across the archive's
/// bounds, along and off the axes, degenerate, and a few fixed ones.
fn probes(archive: &Archive) -> Vec<LocalSegment> {
    let index = archive.index();
    let b = &index.local_bounds;
    let (lo, hi, c) = (b.min, b.max, b.centre());
    let world = |p: DVec3| (p + index.origin).as_vec3();
    let across = [
        (lo, hi),
        (c.with_x(lo.x), c.with_x(hi.x)),
        (c.with_y(lo.y), c.with_y(hi.y)),
        (lo.with_y(hi.y), hi.with_y(lo.y)),
        (c, c),
    ];
    let fixed = [
        (Vec3::ZERO, Vec3::new(3.0, 2.0, 1.0)),
        (Vec3::new(-10.0, 1.0, 0.0), Vec3::new(10.0, 1.0, 0.0)),
        (Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 1e-3)),
    ];
    let across = across.map(|(p0, p1)| (world(p0), world(p1)));
    across
        .into_iter()
        .chain(fixed)
        .filter_map(|(p0, p1)| Segment::new(p0, p1).to_local(index.origin).ok())
        .collect()
}

fn exercise(archive: &Archive) {
    let segments = probes(archive);
    for variant in [Variant::Midpoint, Variant::Traced] {
        let options = QueryOptions {
            variant,
            ..QueryOptions::default()
        };
        for s in &segments {
            let _ = archive.index().occluded(s, &options);
            let _ = archive.index().visibility(s, &options);
        }
    }
    let _ = archive.check_segments(&segments, true);
    let _ = archive.verify_all();
}

/// Open the file at `path` in both modes; query and verify what opens.
fn open_both_ways(path: &Path) {
    for verify in [Verify::AtOpen, Verify::Lazy] {
        match Archive::open(path, verify) {
            Ok(archive) => exercise(&archive),
            Err(e) => assert!(
                matches!(
                    e,
                    ArchiveError::DataCorruption { .. } | ArchiveError::IncompatibleVersion { .. }
                ),
                "{verify:?}: untyped error {e:?}"
            ),
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let path = scratch();
    std::fs::write(path, data).expect("writable temp dir");
    open_both_ways(path);
    let mut resealed = data.to_vec();
    if archive_bytes::reseal(&mut resealed) && resealed != data {
        std::fs::write(path, &resealed).expect("writable temp dir");
        open_both_ways(path);
    }
});
