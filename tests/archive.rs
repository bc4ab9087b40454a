//! Archives: answers equal the in-memory encodings', damaged files are refused
//! or caught by their checksums (never a panic), other versions are refused,
//! builds are crash safe, and bad parameters leave the target alone.

use std::collections::BTreeSet;
use std::ops::{ControlFlow, Range};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bytemuck::{Pod, pod_read_unaligned};
use qvis::archive::{self, Archive, ArchiveError, BuildParams, Header, SectionEntry, SectionKind};
use qvis::archive::{Residence, VERSION, Verify};
use qvis::direction::DirectionSet;
use qvis::encoding::{Columns, EncodingKind, FrameColumns};
use qvis::frame::{FrameParams, FrameSizing};
use qvis::query::{
    Answerer, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Hybrid, Index, LocalSegment, Mode,
    QueryOptions, Segment, Variant,
};
use qvis::scene::Scene;
use qvis::slice::{Occupancy, SliceRule};
use qvis::workload;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use xxhash_rust::xxh3::xxh3_64;

mod common;
use common::scenes::{sample, sample_path};

/// Small enough for 2 cores: K = 27 directions of 48 × ≤48 × 63 voxels.
const DIRECTION_RESOLUTION: u32 = 3;
const FRAME: FrameParams = FrameParams {
    resolution: 48,
    slices: 63,
};
const VERIFY: [Verify; 2] = [Verify::AtOpen, Verify::Lazy];
/// Paired with [`VERIFY`] in the answer tests: each residence is checked, with either verification.
const RESIDENCES: [Residence; 2] = [Residence::Mapped, Residence::Preloaded];
const VARIANTS: [Variant; 2] = [Variant::Midpoint, Variant::Traced];

/// The version field of the header.
const VERSION_FIELD: Range<usize> = 8..12;

#[path = "../fuzz/archive_bytes.rs"]
mod archive_bytes;
use archive_bytes::{
    ENTRY_BYTES, FOOTER_BYTES, FOOTER_SECTION_COUNT, FOOTER_TABLE_OFFSET, HEADER_BYTES, reseal,
    table_range,
};

/// Fixed frames, so the archive's grids are the in-memory index's.
fn params(encoding: EncodingKind) -> BuildParams {
    BuildParams {
        direction_resolution: DIRECTION_RESOLUTION,
        sizing: Some(FrameSizing::Fixed(FRAME)),
        encoding,
        ..BuildParams::default()
    }
}

/// Build the small archive of `scene` at `path`.
fn build_archive(scene: &Scene, params: &BuildParams, path: &Path) {
    archive::build(scene, params, path, |_| ControlFlow::Continue(()))
        .unwrap_or_else(|e| panic!("building {}: {e}", path.display()));
}

/// The same discretization in memory, with its proof layers, before encoding.
fn sliced(scene: &Scene, rule: SliceRule) -> Index<Occupancy> {
    let set = DirectionSet::new(DIRECTION_RESOLUTION).expect("valid resolution");
    Index::build_proven(scene, set, FrameSizing::Fixed(FRAME), rule)
}

fn open(path: &Path, verify: Verify) -> Archive {
    Archive::open(path, verify).unwrap_or_else(|e| panic!("opening {}: {e}", path.display()))
}

/// `n` world-space segments over the scene's bounds, as a client sends them.
fn world_segments(scene: &Scene, n: usize, seed: u64) -> Vec<Segment> {
    let world = |p: glam::DVec3| (p + scene.origin).as_vec3();
    workload::uniform_in_box(&scene.local_bounds, n, seed)
        .iter()
        .map(|s| Segment::new(world(s.p0), world(s.p1)))
        .collect()
}

/// World segments in an index's local coordinates, as a server maps them.
fn to_local<C>(index: &Index<C>, world: &[Segment]) -> Vec<LocalSegment> {
    let local = |s: &Segment| s.to_local(index.origin).expect("finite world points");
    world.iter().map(local).collect()
}

/// Every answer an index gives a batch: per variant, `occluded` and `visibility`.
#[derive(Debug, PartialEq)]
struct Answers(Vec<(Variant, Vec<bool>, Vec<f64>)>);

fn answers<C: Columns>(index: &Index<C>, world: &[Segment]) -> Answers {
    let segments = &to_local(index, world);
    let per_variant = VARIANTS.map(|variant| {
        let options = QueryOptions {
            variant,
            ..QueryOptions::default()
        };
        let occluded = index
            .answerer(options, DirectionMode::Nearest)
            .answer_batch(segments)
            .occluded;
        let visibility = segments
            .par_iter()
            .map(|s| index.visibility(s, &options))
            .collect();
        (variant, occluded, visibility)
    });
    Answers(per_variant.into())
}

/// The first answer on which `got` differs from `expected`, if any.
fn first_difference(expected: &Answers, got: &Answers) -> Option<String> {
    expected.0.iter().zip(&got.0).find_map(|(e, g)| {
        let variant = e.0;
        let occluded = (0..e.1.len()).find(|&i| e.1[i] != g.1[i]);
        let visibility = (0..e.2.len()).find(|&i| e.2[i].to_bits() != g.2[i].to_bits());
        occluded
            .map(|i| {
                format!(
                    "{variant:?} occluded of segment {i}: {} ≠ {}",
                    g.1[i], e.1[i]
                )
            })
            .or_else(|| {
                visibility
                    .map(|i| format!("{variant:?} visibility of {i}: {} ≠ {}", g.2[i], e.2[i]))
            })
    })
}

fn assert_same_answers(expected: &Answers, got: &Answers, what: &str) {
    if let Some(difference) = first_difference(expected, got) {
        panic!("{what}: {difference}");
    }
}

fn is_refusal(e: &ArchiveError) -> bool {
    matches!(
        e,
        ArchiveError::DataCorruption { .. } | ArchiveError::IncompatibleVersion { .. }
    )
}

/// The names in a folder, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("readable folder")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Edit the record at `at` in place (checksums are left stale: see [`reseal`]).
fn edit_record<T: Pod>(bytes: &mut [u8], at: usize, edit: impl FnOnce(&mut T)) {
    let range = at..at + size_of::<T>();
    let mut record: T = pod_read_unaligned(&bytes[range.clone()]);
    edit(&mut record);
    bytes[range].copy_from_slice(bytemuck::bytes_of(&record));
}

/// A valid small archive, its bytes and layout, and its reference answers.
struct Fixture {
    _dir: tempfile::TempDir,
    path: PathBuf,
    bytes: Vec<u8>,
    sections: Vec<SectionEntry>,
    table: Range<usize>,
    segments: Vec<Segment>,
    expected: Answers,
}

impl Fixture {
    fn new(scene: &Scene, encoding: EncodingKind) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("a.qvis");
        build_archive(scene, &params(encoding), &path);
        let bytes = std::fs::read(&path).expect("readable archive");
        let sections = open(&path, Verify::AtOpen).sections().to_vec();
        let segments = world_segments(scene, 2_000, 7);
        let reference =
            sliced(scene, SliceRule::default()).map_columns(|g| FrameColumns::build(encoding, g));
        Self {
            expected: answers(&reference, &segments),
            _dir: dir,
            path,
            table: table_range(&bytes).expect("the footer locates the table"),
            bytes,
            sections,
            segments,
        }
    }

    fn footer(&self) -> Range<usize> {
        self.bytes.len() - FOOTER_BYTES..self.bytes.len()
    }

    /// The zero padding before each section and before the table.
    fn padding(&self) -> Vec<Range<usize>> {
        let mut ranges: Vec<Range<usize>> = self.ranges().map(|(_, r)| r).collect();
        ranges.sort_by_key(|r| r.start);
        let starts = ranges.iter().map(|r| r.start).chain([self.table.start]);
        let ends = [HEADER_BYTES]
            .into_iter()
            .chain(ranges.iter().map(|r| r.end));
        ends.zip(starts)
            .map(|(a, b)| a..b)
            .filter(|r| !r.is_empty())
            .collect()
    }

    fn ranges(&self) -> impl Iterator<Item = (&SectionEntry, Range<usize>)> {
        self.sections
            .iter()
            .map(|s| (s, s.offset as usize..(s.offset + s.length) as usize))
    }

    /// Up to three non-empty sections of each kind: first, middle and last.
    fn sample_sections(&self) -> Vec<(&SectionEntry, Range<usize>)> {
        let mut picked = Vec::new();
        for kind in SectionKind::ALL {
            let of_kind: Vec<_> = self
                .ranges()
                .filter(|(s, r)| s.kind == kind.code() && !r.is_empty())
                .collect();
            let mut ids: Vec<usize> = [0, of_kind.len() / 2, of_kind.len().wrapping_sub(1)]
                .into_iter()
                .filter(|&i| i < of_kind.len())
                .collect();
            ids.dedup();
            picked.extend(ids.into_iter().map(|i| of_kind[i].clone()));
        }
        picked
    }

    fn with(&self, edit: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
        let mut bytes = self.bytes.clone();
        edit(&mut bytes);
        bytes
    }
}

/// What opening a damaged copy must do.
#[derive(Clone, Copy, Debug)]
enum Expect {
    /// Refused by `open` in both modes, with a typed error.
    Refused,
    /// Refused with `AtOpen`; with `Lazy`, refused or opened, and then the
    /// checks of this direction and `verify_all` report it.
    Detected { direction: usize },
    /// Opens in both modes, verifies, and answers as the intact archive.
    Harmless,
    /// Checksums recomputed after an edit: a typed refusal, or it opens,
    /// answers without panicking and verifies.
    Resealed,
}

struct Case {
    what: String,
    bytes: Vec<u8>,
    expect: Expect,
}

/// Run every case on a copy beside the fixture; panic listing all failures.
fn run_cases(fixture: &Fixture, cases: &[Case]) {
    let path = fixture.path.with_file_name("damaged.qvis");
    let failures: Vec<String> = cases
        .iter()
        .filter_map(|case| {
            std::fs::write(&path, &case.bytes).expect("writable temp dir");
            let verdict = catch_unwind(AssertUnwindSafe(|| judge(fixture, case, &path)));
            let verdict = verdict.unwrap_or_else(|panic| {
                let message = panic
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| panic.downcast_ref::<&str>().copied())
                    .unwrap_or("?");
                Err(format!("PANICKED: {message}"))
            });
            verdict
                .err()
                .map(|e| format!("{} ({:?}): {e}", case.what, case.expect))
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} damaged archives mishandled:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

fn judge(fixture: &Fixture, case: &Case, path: &Path) -> Result<(), String> {
    for verify in VERIFY {
        let archive = match (Archive::open(path, verify), case.expect) {
            (Err(e), Expect::Harmless) => return Err(format!("{verify:?} refused it: {e}")),
            (Err(e), _) if is_refusal(&e) => continue,
            (Err(e), _) => return Err(format!("{verify:?}: untyped error {e:?}")),
            (Ok(_), Expect::Refused) => return Err(format!("{verify:?} opened it")),
            (Ok(_), Expect::Detected { .. }) if verify == Verify::AtOpen => {
                return Err("AtOpen opened it".into());
            }
            (Ok(archive), _) => archive,
        };
        // Unverified bytes must still answer in bounds.
        let got = answers(archive.index(), &fixture.segments);
        match case.expect {
            Expect::Detected { direction } => {
                let probe = [segment_along(&archive, direction)];
                expect_corruption(archive.check_segments(&probe, false), "check_segments")?;
                expect_corruption(archive.verify_all(), "verify_all")?;
            }
            Expect::Harmless | Expect::Resealed => {
                archive
                    .verify_all()
                    .map_err(|e| format!("{verify:?}: {e}"))?;
            }
            Expect::Refused => unreachable!("refused above"),
        }
        if let (Expect::Harmless, Some(d)) =
            (case.expect, first_difference(&fixture.expected, &got))
        {
            return Err(format!("{verify:?}: {d}"));
        }
    }
    Ok(())
}

fn expect_corruption(result: Result<(), ArchiveError>, what: &str) -> Result<(), String> {
    match result {
        Err(ArchiveError::DataCorruption { .. }) => Ok(()),
        other => Err(format!("Lazy {what} gave {other:?}, not DataCorruption")),
    }
}

/// A segment through the scene's centre whose nearest set member is `k`.
fn segment_along(archive: &Archive, k: usize) -> LocalSegment {
    let index = archive.index();
    let bounds = &index.local_bounds;
    let half = index.directions.direction(k) * bounds.diagonal() * 0.25;
    LocalSegment {
        p0: bounds.centre() - half,
        p1: bounds.centre() + half,
    }
}

fn truncation_cases(fixture: &Fixture, rng: &mut Pcg64) -> Vec<Case> {
    let len = fixture.bytes.len();
    let mut cuts: BTreeSet<usize> = fixture
        .ranges()
        .flat_map(|(_, r)| [r.start, r.end])
        .collect();
    cuts.extend([
        0,
        1,
        HEADER_BYTES - 1,
        HEADER_BYTES,
        HEADER_BYTES + FOOTER_BYTES - 1,
    ]);
    cuts.extend([
        fixture.table.start,
        fixture.table.end,
        fixture.table.end + 1,
        len - 1,
    ]);
    cuts.extend((0..50).map(|_| rng.random_range(0..len)));
    cuts.into_iter()
        .filter(|&cut| cut < len)
        .map(|cut| Case {
            what: format!("truncated to {cut} of {len} bytes"),
            bytes: fixture.bytes[..cut].to_vec(),
            expect: Expect::Refused,
        })
        .collect()
}

/// Flip one random bit of byte `at`.
fn flip(fixture: &Fixture, at: usize, rng: &mut Pcg64, what: &str, expect: Expect) -> Case {
    let bit = rng.random_range(0..8);
    Case {
        what: format!("{what}: bit {bit} of byte {at} flipped"),
        bytes: fixture.with(|b| b[at] ^= 1 << bit),
        expect,
    }
}

fn flip_cases(fixture: &Fixture, rng: &mut Pcg64) -> Vec<Case> {
    let mut cases = Vec::new();
    for (s, range) in fixture.sample_sections() {
        let kind = SectionKind::from_code(s.kind).map_or("?", SectionKind::name);
        let what = format!("{kind} section of direction {}", s.direction);
        let expect = Expect::Detected {
            direction: s.direction as usize,
        };
        for _ in 0..3 {
            let at = rng.random_range(range.clone());
            cases.push(flip(fixture, at, rng, &what, expect));
        }
    }
    let footer = fixture.footer();
    // Header magic, version, endianness mark, checksum; footer magic,
    // section count, table offset, file length (at 32), checksum.
    let fixed = [0, VERSION_FIELD.start, 12, HEADER_BYTES - 1, footer.start];
    let footer_fields = [
        FOOTER_SECTION_COUNT,
        FOOTER_TABLE_OFFSET,
        32,
        FOOTER_BYTES - 1,
    ];
    let fixed = fixed
        .into_iter()
        .chain(footer_fields.map(|f| footer.start + f));
    let records = [0..HEADER_BYTES, fixture.table.clone(), footer.clone()];
    let random = records.into_iter().flat_map(|r| [r.clone(), r.clone(), r]);
    let random: Vec<usize> = random.map(|r| rng.random_range(r)).collect();
    for at in fixed.chain(random) {
        cases.push(flip(fixture, at, rng, "record", Expect::Refused));
    }
    for gap in fixture.padding().into_iter().take(8) {
        let at = rng.random_range(gap);
        cases.push(flip(fixture, at, rng, "padding", Expect::Harmless));
    }
    cases
}

/// A copy with `edit` applied and every checksum recomputed.
fn resealed(fixture: &Fixture, what: String, edit: impl FnOnce(&mut Vec<u8>)) -> Case {
    let bytes = fixture.with(|b| {
        edit(b);
        assert!(reseal(b), "the footer still locates the table");
    });
    Case {
        what,
        bytes,
        expect: Expect::Resealed,
    }
}

type SetEntry = fn(&mut SectionEntry, u64);
type HeaderField = fn(&mut Header) -> &mut u32;

/// Section words, table entries, footer fields and header counts edited, resealed.
fn resealed_cases(fixture: &Fixture, rng: &mut Pcg64) -> Vec<Case> {
    let mut cases = Vec::new();
    let words = fixture.sample_sections().into_iter();
    for (s, range) in words.filter(|(_, r)| r.len() >= 4) {
        let kind = SectionKind::from_code(s.kind).map_or("?", SectionKind::name);
        for value in [0, 1, u32::MAX, rng.random(), rng.random()] {
            let at = range.start + 4 * rng.random_range(0..range.len() / 4);
            let what = format!("{kind} of direction {}: u32 at {at} = {value}", s.direction);
            cases.push(resealed(fixture, what, |b| {
                b[at..at + 4].copy_from_slice(&value.to_le_bytes())
            }));
        }
    }
    let entry_fields: [(&str, SetEntry); 4] = [
        ("kind", |e, v| e.kind = v as u32),
        ("direction", |e, v| e.direction = v as u32),
        ("offset", |e, v| e.offset = v),
        ("length", |e, v| e.length = v),
    ];
    for at in fixture.table.clone().step_by(9 * ENTRY_BYTES) {
        for (name, set) in entry_fields {
            for value in [0, 64, u64::from(rng.random::<u16>()), u64::MAX] {
                let what = format!("table entry at {at}: {name} = {value}");
                cases.push(resealed(fixture, what, |b| {
                    edit_record(b, at, |e| set(e, value))
                }));
            }
        }
    }
    let footer = fixture.footer().start;
    let count = fixture.sections.len() as u32;
    for n in [0, 1, count - 1] {
        let at = footer + FOOTER_SECTION_COUNT;
        cases.push(resealed(
            fixture,
            format!("footer section count {n}"),
            |b| b[at..at + 4].copy_from_slice(&n.to_le_bytes()),
        ));
    }
    for back in [ENTRY_BYTES, 64] {
        let (at, offset) = (footer + FOOTER_TABLE_OFFSET, fixture.table.start - back);
        cases.push(resealed(
            fixture,
            format!("footer table offset {offset}"),
            |b| b[at..at + 8].copy_from_slice(&(offset as u64).to_le_bytes()),
        ));
    }
    let header_fields: [(&str, HeaderField); 7] = [
        ("encoding", |h| &mut h.encoding),
        ("direction_resolution", |h| &mut h.direction_resolution),
        ("directions", |h| &mut h.directions),
        ("sizing", |h| &mut h.sizing),
        ("fixed_resolution", |h| &mut h.fixed_resolution),
        ("fixed_slices", |h| &mut h.fixed_slices),
        ("slicing", |h| &mut h.slicing),
    ];
    for (name, field) in header_fields {
        for value in [0u32, 1, 2, 3, 4, 256, 257, u32::MAX] {
            cases.push(resealed(fixture, format!("header {name} = {value}"), |b| {
                edit_record(b, 0, |h| *field(h) = value)
            }));
        }
    }
    cases
}

/// The header's origin, bounds_min and bounds_max (each `None`: kept) set
/// to extreme values, resealed.
fn header_geometry_cases(fixture: &Fixture) -> Vec<Case> {
    let (inf, nan) = (f64::INFINITY, f64::NAN);
    let one_field = [nan, inf, -inf, 1e300, -1e300, 5e-324]
        .into_iter()
        .flat_map(|v| {
            [
                [Some(v), None, None],
                [None, Some(v), None],
                [None, None, Some(v)],
            ]
        });
    let unbounded = [inf, -inf, nan].map(|o| [Some(o), Some(-inf), Some(inf)]);
    one_field
        .chain(unbounded)
        .map(|geometry| {
            let what = format!("header origin, bounds_min, bounds_max = {geometry:?}");
            resealed(fixture, what, |b| {
                edit_record(b, 0, |h: &mut Header| {
                    let fields = [&mut h.origin, &mut h.bounds_min, &mut h.bounds_max];
                    for (field, value) in fields.into_iter().zip(geometry) {
                        *field = value.map_or(*field, |v| [v; 3]);
                    }
                })
            })
        })
        .collect()
}

#[test]
fn archive_answers_equal_in_memory_encodings() {
    let scene = sample("pinetree");
    let segments = world_segments(&scene, 100_000, 1);
    let dir = tempfile::tempdir().expect("temp dir");
    for rule in [SliceRule::Conservative, SliceRule::Sampled] {
        let grids = sliced(&scene, rule);
        for encoding in EncodingKind::ALL {
            let what = format!("{encoding:?}, {rule:?}");
            let reference = grids.map_columns(|g| FrameColumns::build(encoding, g));
            let expected = answers(&reference, &segments);
            let path = dir
                .path()
                .join(format!("{}-{}.qvis", encoding.name(), rule.code()));
            let params = BuildParams {
                slicing: rule,
                ..params(encoding)
            };
            build_archive(&scene, &params, &path);
            for (verify, residence) in VERIFY.into_iter().zip(RESIDENCES) {
                let archive = Archive::open_in(&path, verify, residence)
                    .unwrap_or_else(|e| panic!("opening {}: {e}", path.display()));
                archive
                    .check_segments(&to_local(archive.index(), &segments), true)
                    .expect("an intact archive verifies");
                assert_eq!((archive.encoding(), archive.slicing()), (encoding, rule));
                assert!(archive.index().frames == reference.frames, "{what}: frames");
                assert!(
                    archive.index().columns == reference.columns,
                    "{what}: columns"
                );
                assert!(archive.index().proofs.is_some(), "{what}: proofs stored");
                assert!(archive.index().proofs == reference.proofs, "{what}: proofs");
                let got = answers(archive.index(), &segments);
                let what = format!("{what}, {verify:?}, {residence:?}");
                assert_same_answers(&expected, &got, &what);
            }
        }
    }
}

#[test]
fn truncated_archives_are_refused() {
    let scene = sample("ground_box");
    let mut rng = Pcg64::seed_from_u64(2);
    for encoding in EncodingKind::ALL {
        let fixture = Fixture::new(&scene, encoding);
        run_cases(&fixture, &truncation_cases(&fixture, &mut rng));
    }
}

#[test]
fn flipped_bits_are_refused_or_caught_by_checksums_and_padding_is_harmless() {
    let scene = sample("ground_box");
    let mut rng = Pcg64::seed_from_u64(3);
    for encoding in EncodingKind::ALL {
        let fixture = Fixture::new(&scene, encoding);
        let cases = flip_cases(&fixture, &mut rng);
        let flipped: BTreeSet<u32> = fixture
            .sample_sections()
            .iter()
            .map(|(s, _)| s.kind)
            .collect();
        let present: BTreeSet<u32> = fixture.sections.iter().map(|s| s.kind).collect();
        assert_eq!(
            flipped, present,
            "{encoding:?}: sections of every kind flipped"
        );
        assert!(
            cases.iter().any(|c| matches!(c.expect, Expect::Harmless)),
            "padding flipped"
        );
        run_cases(&fixture, &cases);
    }
}

#[test]
fn structurally_damaged_archives_with_valid_checksums_never_panic() {
    let scene = sample("ground_box");
    let mut rng = Pcg64::seed_from_u64(4);
    for encoding in EncodingKind::ALL {
        let fixture = Fixture::new(&scene, encoding);
        run_cases(&fixture, &resealed_cases(&fixture, &mut rng));
    }
}

/// Fails today: the reader accepts a header whose origin and bounds are not
/// finite; a world-space query then has a NaN direction, for which
/// `DirectionSet::nearest` returns `usize::MAX`, and `Index::occluded_in`
/// indexes out of bounds (origin ±∞ with bounds -∞..∞).
#[test]
fn header_with_non_finite_geometry_is_refused_or_harmless() {
    let fixture = Fixture::new(&sample("ground_box"), EncodingKind::Runs);
    run_cases(&fixture, &header_geometry_cases(&fixture));
}

#[test]
fn other_versions_are_incompatible_and_bad_magic_is_corrupt() {
    let fixture = Fixture::new(&sample("thin_walls"), EncodingKind::Runs);
    let path = fixture.path.with_file_name("edited.qvis");
    // The header checksum is xxh3-64 of its first 248 bytes.
    let resealed_header = |edit: &dyn Fn(&mut Header)| {
        fixture.with(|b| {
            edit_record(b, 0, edit);
            let sum = xxh3_64(&b[..HEADER_BYTES - 8]);
            b[HEADER_BYTES - 8..HEADER_BYTES].copy_from_slice(&sum.to_le_bytes());
        })
    };
    for found in [0, VERSION + 1, u32::MAX] {
        let bytes = resealed_header(&|h| h.version = found);
        assert_eq!(bytes[VERSION_FIELD], found.to_le_bytes());
        std::fs::write(&path, bytes).expect("writable");
        for verify in VERIFY {
            match Archive::open(&path, verify) {
                Err(ArchiveError::IncompatibleVersion {
                    found: f,
                    supported,
                    ..
                }) => assert_eq!((f, supported), (found, VERSION)),
                other => panic!("version {found}, {verify:?}: {:?}", other.err()),
            }
        }
    }
    std::fs::write(&path, resealed_header(&|h| h.magic = *b"NOTQVIS!")).expect("writable");
    for verify in VERIFY {
        let result = Archive::open(&path, verify);
        assert!(
            matches!(result, Err(ArchiveError::DataCorruption { .. })),
            "bad magic, {verify:?}: {:?}",
            result.err()
        );
    }
}

/// A version-1 archive (no proof layers; built before them) opens and
/// answers as before, without proofs; an archive built without proofs
/// holds none and is smaller.
#[test]
fn version_1_archives_open_without_proofs() {
    let scene = sample("thin_walls");
    let dir = tempfile::tempdir().expect("temp dir");
    let (lean, proven) = (dir.path().join("lean.qvis"), dir.path().join("proven.qvis"));
    let lean_params = BuildParams {
        proofs: false,
        ..params(EncodingKind::Runs)
    };
    build_archive(&scene, &lean_params, &lean);
    build_archive(&scene, &params(EncodingKind::Runs), &proven);
    let size = |p: &Path| std::fs::metadata(p).expect("built").len();
    assert!(size(&lean) < size(&proven));
    let mut bytes = std::fs::read(&lean).expect("readable");
    edit_record(&mut bytes, 0, |h: &mut Header| h.version = 1);
    let sum = xxh3_64(&bytes[..HEADER_BYTES - 8]);
    bytes[HEADER_BYTES - 8..HEADER_BYTES].copy_from_slice(&sum.to_le_bytes());
    let old = dir.path().join("old.qvis");
    std::fs::write(&old, bytes).expect("writable");
    let segments = world_segments(&scene, 20_000, 5);
    for verify in VERIFY {
        let (old, lean) = (open(&old, verify), open(&lean, verify));
        assert_eq!(old.header().version, 1);
        assert!(old.index().proofs.is_none() && lean.index().proofs.is_none());
        assert_same_answers(
            &answers(lean.index(), &segments),
            &answers(old.index(), &segments),
            "version 1",
        );
    }
}

#[test]
fn cancelled_build_keeps_the_old_archive_and_leaves_no_temporary_file() {
    let old = sample("thin_walls");
    let fixture = Fixture::new(&old, EncodingKind::Runs);
    let mut seen = Vec::new();
    let result = archive::build(
        &sample("ground_box"),
        &params(EncodingKind::Runs),
        &fixture.path,
        |p| {
            seen.push(p.directions_done);
            if p.directions_done == 3 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    );
    assert!(
        matches!(result, Err(ArchiveError::Cancelled { .. })),
        "{result:?}"
    );
    assert_eq!(seen, [1, 2, 3], "cancelled after the third direction");
    assert_eq!(
        std::fs::read(&fixture.path).expect("still there"),
        fixture.bytes
    );
    for verify in VERIFY {
        let got = answers(open(&fixture.path, verify).index(), &fixture.segments);
        assert_same_answers(&fixture.expected, &got, &format!("old archive, {verify:?}"));
    }
    assert_eq!(listing(fixture.path.parent().unwrap()), ["a.qvis"]);
}

#[test]
fn killed_build_leaves_an_archive_that_opens_and_no_stray_qvis_file() {
    let fixture = Fixture::new(&sample("ground_box"), EncodingKind::Runs);
    let dir = fixture.path.parent().unwrap().to_owned();
    let target = dir.join("t.qvis");
    std::fs::copy(&fixture.path, &target).expect("copy");
    let scene_path = sample_path("5trees");
    let mut child = Command::new(env!("CARGO_BIN_EXE_qvis"))
        .arg("build")
        .arg(&scene_path)
        .arg("-o")
        .arg(&target)
        .args(["--directions", "16"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("qvis runs");
    // Kill it ~300 ms into writing its temporary file (or when it is done).
    let start = Instant::now();
    let writing = || listing(&dir).iter().any(|n| n.ends_with(".tmp"));
    let mut wrote = false;
    while child.try_wait().expect("waitable").is_none() && start.elapsed().as_secs() < 30 {
        wrote = writing();
        if wrote {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(300));
    let _ = child.kill();
    let status = child.wait().expect("waitable");
    assert!(
        wrote || status.success(),
        "the build never started writing: {status}"
    );
    let archive = open(&target, Verify::AtOpen);
    archive.verify_all().expect("intact");
    let old =
        archive.header().content_hash == open(&fixture.path, Verify::AtOpen).header().content_hash;
    eprintln!(
        "build {status}; the target is the {} archive",
        if old { "old" } else { "new" }
    );
    if old {
        assert_same_answers(
            &fixture.expected,
            &answers(archive.index(), &fixture.segments),
            "old",
        );
    }
    for name in listing(&dir) {
        let ours = ["a.qvis", "t.qvis"].contains(&name.as_str());
        assert!(
            ours || !name.ends_with(".qvis"),
            "stray archive-like file {name}"
        );
    }
}

#[test]
fn invalid_parameters_are_refused_and_leave_the_target_untouched() {
    let scene = sample("ground_box");
    let fixture = Fixture::new(&scene, EncodingKind::Runs);
    let fixed = |resolution, slices| Some(FrameSizing::Fixed(FrameParams { resolution, slices }));
    let cases = [
        (
            "direction resolution 0",
            0,
            params(EncodingKind::Runs).sizing,
        ),
        (
            "direction resolution 257",
            257,
            params(EncodingKind::Runs).sizing,
        ),
        ("100 slices", DIRECTION_RESOLUTION, fixed(32, 100)),
        ("0 slices", DIRECTION_RESOLUTION, fixed(32, 0)),
        ("resolution 0", DIRECTION_RESOLUTION, fixed(0, 31)),
        (
            "voxel size 0",
            DIRECTION_RESOLUTION,
            Some(FrameSizing::VoxelSize(0.0)),
        ),
        (
            "voxel size NaN",
            DIRECTION_RESOLUTION,
            Some(FrameSizing::VoxelSize(f64::NAN)),
        ),
        (
            "voxel size -1",
            DIRECTION_RESOLUTION,
            Some(FrameSizing::VoxelSize(-1.0)),
        ),
        (
            "voxel size ∞",
            DIRECTION_RESOLUTION,
            Some(FrameSizing::VoxelSize(f64::INFINITY)),
        ),
    ];
    for (what, direction_resolution, sizing) in cases {
        let params = BuildParams {
            direction_resolution,
            sizing,
            ..params(EncodingKind::Runs)
        };
        let result = archive::build(
            &scene,
            &params,
            &fixture.path,
            |_| ControlFlow::Continue(()),
        );
        assert!(
            matches!(result, Err(ArchiveError::InvalidParams { .. })),
            "{what}: {result:?}"
        );
        assert_eq!(
            std::fs::read(&fixture.path).expect("still there"),
            fixture.bytes,
            "{what}"
        );
        assert_eq!(
            listing(fixture.path.parent().unwrap()),
            ["a.qvis"],
            "{what}"
        );
    }
}

/// Lazy verification checks the directions a query reads: those of the
/// segment's cut part (and trimmed part, in a mode; the interpolated ones,
/// interpolating), not of its raw `p1 - p0`, which
/// rounding in the cut can move to another cell when the ends lie 10¹³ away.
/// Every direction but `k0` is damaged (words all ones: still well formed);
/// a segment whose raw direction is `k0` must then either be refused by
/// `check_segments` or get the clean archive's answer.
#[test]
fn lazy_verification_checks_the_directions_a_query_reads() {
    let dir = tempfile::tempdir().unwrap();
    let clean_path = dir.path().join("clean.qvis");
    build_archive(
        &sample("ground_box"),
        &params(EncodingKind::Bits),
        &clean_path,
    );
    let clean = open(&clean_path, Verify::AtOpen);
    let reference = qvis::reference::Reference::new(&sample("ground_box"));
    let (set, bounds) = (&clean.index().directions, clean.index().local_bounds);
    let options = QueryOptions::default();
    let mut rng = Pcg64::seed_from_u64(7);
    let mut moved = 0;
    for k0 in 0..set.len() {
        let mut bytes = std::fs::read(&clean_path).unwrap();
        for s in clean.sections() {
            if s.direction as usize != k0 && s.kind == SectionKind::BitWords.code() {
                bytes[s.offset as usize..(s.offset + s.length) as usize].fill(0xff);
            }
        }
        let damaged_path = dir.path().join(format!("damaged{k0}.qvis"));
        std::fs::write(&damaged_path, &bytes).unwrap();
        let damaged = open(&damaged_path, Verify::Lazy);
        let approximate = |index| {
            Hybrid::new(
                index,
                &reference,
                Mode::Approximate,
                DEFAULT_ENDPOINT_TOLERANCE,
            )
            .unwrap()
        };
        let (damaged_mode, clean_mode) = (approximate(damaged.index()), approximate(clean.index()));
        for _ in 0..20_000 {
            let unit =
                |rng: &mut Pcg64| glam::DVec3::from_array(std::array::from_fn(|_| rng.random()));
            let p = bounds.min + (bounds.max - bounds.min) * unit(&mut rng);
            let d = (unit(&mut rng) - 0.5).normalize();
            if set.nearest(d) != k0 {
                continue;
            }
            let far = |rng: &mut Pcg64| 10f64.powf(rng.random_range(13.0..16.0));
            let segment = LocalSegment {
                p0: p - d * far(&mut rng),
                p1: p + d * far(&mut rng),
            };
            let read = clean
                .index()
                .directions_read(&segment, false)
                .collect::<Vec<_>>();
            moved += usize::from(read.iter().any(|&k| k != k0));
            // Alone and in a mode.
            let answers = |archive: &Archive, mode: &Hybrid<_>| {
                let alone = archive.index().occluded(&segment, &options);
                (alone, mode.answer(&segment))
            };
            if damaged.check_segments(&[segment], false).is_ok() {
                assert_eq!(
                    answers(&damaged, &damaged_mode),
                    answers(&clean, &clean_mode),
                    "{segment:?} answered from unverified bytes (reads {read:?})"
                );
            }
            if damaged.check_segments(&[segment], true).is_ok() {
                assert_eq!(
                    damaged.index().visibility(&segment, &options),
                    clean.index().visibility(&segment, &options),
                    "{segment:?} interpolated from unverified bytes"
                );
            }
        }
    }
    assert!(
        moved > 0,
        "no segment whose cut part moved to another direction"
    );
}

/// A scene without triangles has empty bounds (±∞), which no reader opens:
/// the writer refuses it rather than write an archive nobody can read.
#[test]
fn a_scene_without_triangles_is_refused_by_the_writer() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.qvis");
    let scene = Scene::from_world("empty", &[], qvis::scene::LoadStats::default());
    let built = archive::build(&scene, &params(EncodingKind::Runs), &path, |_| {
        ControlFlow::Continue(())
    });
    assert!(
        matches!(built, Err(ArchiveError::InvalidParams { .. })),
        "{built:?}"
    );
    assert!(!path.exists());
}

/// Archives whose section bytes are mutated and their checksums resealed
/// (so they pass verification) never make a query panic on any path: single
/// segments, the batch engine, both modes, sampled and coarse pencils, lazy
/// checks; mapped and preloaded. (A review's stable stand-in for the fuzz
/// target, which reaches only single segments.)
#[test]
fn resealed_mutations_never_panic_on_any_query_path() {
    use qvis::query::pencil::{PencilQuery, approximate_all};
    let dir = tempfile::tempdir().unwrap();
    let scene = sample("thin_walls");
    let reference = qvis::reference::Reference::new(&scene);
    let mut rng = Pcg64::seed_from_u64(1);
    let (mut opened, mut failures) = (0, Vec::new());
    for encoding in [
        EncodingKind::Runs,
        EncodingKind::DepthTree,
        EncodingKind::Bits,
    ] {
        let seed_path = dir.path().join(format!("{encoding:?}.qvis"));
        let params = BuildParams {
            direction_resolution: 1,
            sizing: Some(FrameSizing::Fixed(FrameParams {
                resolution: 16,
                slices: 15,
            })),
            encoding,
            ..BuildParams::default()
        };
        build_archive(&scene, &params, &seed_path);
        let seed = std::fs::read(&seed_path).unwrap();
        let clean = open(&seed_path, Verify::AtOpen);
        let (bounds, origin) = (clean.index().local_bounds, clean.index().origin);
        let size = bounds.max - bounds.min;
        let mut point = || {
            let unit = glam::DVec3::from_array(std::array::from_fn(|_| rng.random()));
            bounds.min + size * (unit * 1.2 - 0.1)
        };
        let segments: Vec<LocalSegment> = (0..300)
            .map(|_| LocalSegment {
                p0: point(),
                p1: point(),
            })
            .collect();
        let (lo, hi, c) = (
            bounds.min + origin,
            bounds.max + origin,
            (bounds.min + bounds.max) * 0.5 + origin,
        );
        let pencil =
            |json: serde_json::Value| -> PencilQuery { serde_json::from_value(json).unwrap() };
        let light = serde_json::json!({"type": "parallelogram", "corner": [lo.x, hi.y, lo.z],
            "edges": [[hi.x - lo.x, 0, 0], [0, 0, hi.z - lo.z]]});
        let from =
            serde_json::json!({"type": "point", "position": [c.x, lo.y, c.z], "normal": [0, 1, 0]});
        let pencils = ["coarse", "samples"].map(|method| {
            pencil(serde_json::json!({"from": from, "to": light, "samples": 64, "method": method}))
        });
        let certified = pencil(
            serde_json::json!({"from": from, "to": light, "samples": 64, "mode": "certified"}),
        );
        let sections = clean.sections().to_vec();
        for round in 0..300 {
            let mut bytes = seed.clone();
            let s = &sections[rng.random_range(0..sections.len())];
            if s.length == 0 {
                continue;
            }
            for _ in 0..rng.random_range(1..4) {
                let at = (s.offset + rng.random_range(0..s.length)) as usize;
                match rng.random_range(0..3) {
                    0 => bytes[at] ^= 1 << rng.random_range(0..8),
                    1 if at.is_multiple_of(4) && at + 4 <= bytes.len() => {
                        let words = [0, 1, 2, 7, 8, 15, 16, 255, 0xffff, 1 << 31, u32::MAX];
                        let word: u32 = words[rng.random_range(0..words.len())];
                        bytes[at..at + 4].copy_from_slice(&word.to_le_bytes());
                    }
                    _ => bytes[at] = rng.random(),
                }
            }
            if !reseal(&mut bytes) {
                continue;
            }
            let path = dir.path().join("mutated.qvis");
            std::fs::write(&path, &bytes).unwrap();
            for (verify, residence) in [
                (Verify::AtOpen, Residence::Mapped),
                (Verify::Lazy, Residence::Preloaded),
            ] {
                let Ok(archive) = Archive::open_in(&path, verify, residence) else {
                    continue;
                };
                opened += 1;
                let queried = catch_unwind(AssertUnwindSafe(|| {
                    let index = archive.index();
                    let _ = archive.check_segments(&segments, true);
                    for variant in [Variant::Midpoint, Variant::Traced] {
                        let options = QueryOptions {
                            variant,
                            ..QueryOptions::default()
                        };
                        for s in &segments[..20] {
                            index.occluded(s, &options);
                            index.visibility(s, &options);
                        }
                        index
                            .answerer(options, DirectionMode::Nearest)
                            .answer_batch(&segments);
                    }
                    for mode in [Mode::Approximate, Mode::Certified] {
                        if let Ok(hybrid) =
                            Hybrid::new(index, &reference, mode, DEFAULT_ENDPOINT_TOLERANCE)
                        {
                            hybrid.answer_batch(&segments);
                        }
                    }
                    for queries in [&pencils[..], std::slice::from_ref(&certified)] {
                        let tolerance = DEFAULT_ENDPOINT_TOLERANCE;
                        let _ =
                            approximate_all(index, &archive, Some(&reference), queries, tolerance);
                    }
                }));
                if queried.is_err() {
                    failures.push(format!("{encoding:?}, round {round}, {verify:?}"));
                }
            }
        }
    }
    assert!(failures.is_empty(), "queries panicked: {failures:?}");
    assert!(opened > 300, "only {opened} mutated archives opened");
}
