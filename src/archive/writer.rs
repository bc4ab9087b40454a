//! The streaming, crash-safe archive writer.
//!
//! Directions are sliced and encoded in parallel a batch at a time (two per
//! thread) and written in order, so at most one batch of encodings is in
//! memory. Bytes go to `.NAME.PID.tmp` beside the target (never matched as
//! an archive, which ends in `.qvis`); only a complete, fsynced file is
//! renamed over the target, and the directory is fsynced after the rename.
//! A failed or cancelled build removes its temporary file.

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bytemuck::Zeroable;
use rayon::prelude::*;

use super::format::{
    self, ALIGN, ENDIAN_MARK, FOOTER_MAGIC, Footer, FrameRecord, Header, LAYER_CONSERVATIVE,
    LAYER_OPAQUE, LayerRecord, MAGIC, SIZING_FIXED, SIZING_VOXEL, SectionEntry, VERSION,
};
use super::{ArchiveError, BuildParams};
use crate::direction::DirectionSet;
use crate::encoding::{FrameColumns, SectionKind};
use crate::frame::{Frame, FrameSizing};
use crate::query::STRETCH_SLABS;
use crate::scene::Scene;
use crate::slice::{SliceRule, Slicer, opaque};

/// Progress of a build, reported after each direction is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Directions written so far.
    pub directions_done: usize,
    /// Directions of the whole build.
    pub directions_total: usize,
}

/// What a build did.
#[derive(Clone, Debug)]
pub struct BuildReport {
    /// The archive written.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// Directions written (K).
    pub directions: usize,
    /// Wall time of the whole build.
    pub total: Duration,
    /// Wall time of the slicing passes, and CPU time of encoding summed over threads.
    pub slicing: Duration,
    /// CPU time of encoding summed over threads.
    pub encoding: Duration,
}

/// Build the archive of `scene` at `target` on the CPU. `progress` may stop
/// the build by returning `Break`; the target is then left as it was.
pub fn build(
    scene: &Scene,
    params: &BuildParams,
    target: &Path,
    progress: impl FnMut(Progress) -> ControlFlow<()>,
) -> Result<BuildReport, ArchiveError> {
    build_with(scene, params, &Slicer::Cpu, target, progress)
}

/// [`build`], slicing with `slicer`.
pub fn build_with(
    scene: &Scene,
    params: &BuildParams,
    slicer: &Slicer,
    target: &Path,
    mut progress: impl FnMut(Progress) -> ControlFlow<()>,
) -> Result<BuildReport, ArchiveError> {
    let start = Instant::now();
    let invalid = |what: String| ArchiveError::InvalidParams {
        path: target.to_owned(),
        what,
    };
    let directions =
        DirectionSet::new(params.direction_resolution).map_err(|e| invalid(e.to_string()))?;
    let sizing = params
        .sizing
        .unwrap_or_else(|| FrameSizing::default_for(scene));
    validate_sizing(sizing).map_err(invalid)?;
    // Its bounds would be empty (±∞), which no reader opens.
    if scene.triangles.is_empty() {
        return Err(invalid("the scene has no triangles".into()));
    }

    let temp = TempFile::create(target)?;
    let mut out = SectionWriter::new(&temp)?;
    out.write_all(bytemuck::bytes_of(&header(
        scene,
        params,
        &directions,
        sizing,
    )))?;
    let (mut slicing, mut encoding) = (Duration::ZERO, Duration::ZERO);
    let topology = params.proofs.then(|| opaque::Topology::new(scene));
    let batch = 2 * rayon::current_num_threads();
    for first in (0..directions.len()).step_by(batch) {
        let last = (first + batch).min(directions.len());
        let proofs = topology.as_ref();
        let encoded = encode_batch(
            scene,
            &directions,
            first..last,
            sizing,
            params,
            proofs,
            slicer,
        )
        .map_err(|source| ArchiveError::Slicing {
            path: target.to_owned(),
            source: Box::new(source),
        })?;
        for (k, e) in (first..).zip(&encoded) {
            out.direction(k as u32, e)?;
            slicing += e.slicing;
            encoding += e.encoding;
            let report = Progress {
                directions_done: k + 1,
                directions_total: directions.len(),
            };
            if progress(report).is_break() {
                return Err(ArchiveError::Cancelled {
                    path: target.to_owned(),
                });
            }
        }
    }
    let bytes = out.finish()?;
    temp.commit()?;
    Ok(BuildReport {
        path: target.to_owned(),
        bytes,
        directions: directions.len(),
        total: start.elapsed(),
        slicing,
        encoding,
    })
}

fn validate_sizing(sizing: FrameSizing) -> Result<(), String> {
    match sizing {
        FrameSizing::Fixed(params) => params.validate().map_err(|e| e.to_string()),
        FrameSizing::VoxelSize(size) if size.is_finite() && size > 0.0 => Ok(()),
        FrameSizing::VoxelSize(size) => Err(format!("voxel size {size} is not positive")),
    }
}

fn header(scene: &Scene, params: &BuildParams, set: &DirectionSet, sizing: FrameSizing) -> Header {
    let mut header = Header::zeroed();
    header.magic = MAGIC;
    header.version = VERSION;
    header.endian = ENDIAN_MARK;
    header.header_size = size_of::<Header>() as u32;
    header.encoding = params.encoding.code();
    header.slicing = params.slicing.code();
    header.direction_resolution = set.resolution();
    header.directions = set.len() as u32;
    header.triangle_count = scene.triangles.len() as u64;
    header.origin = scene.origin.to_array();
    header.bounds_min = scene.local_bounds.min.to_array();
    header.bounds_max = scene.local_bounds.max.to_array();
    if params.proofs {
        header.layers = proof_layers(params.slicing)
            .iter()
            .fold(0, |all, &l| all | l);
        header.cone = set.worst_angle();
        for (stored, &m) in header.stretch_slabs.iter_mut().zip(&STRETCH_SLABS) {
            *stored = m as u16;
        }
    }
    match sizing {
        FrameSizing::Fixed(p) => {
            header.sizing = SIZING_FIXED;
            header.fixed_resolution = p.resolution;
            header.fixed_slices = p.slices;
        }
        FrameSizing::VoxelSize(size) => {
            header.sizing = SIZING_VOXEL;
            header.voxel_size = size;
        }
    }
    if let Ok(hash) = blake3::Hash::from_hex(&scene.content_hash) {
        header.content_hash = *hash.as_bytes();
    }
    let version = env!("CARGO_PKG_VERSION").as_bytes();
    let n = version.len().min(header.tool_version.len());
    header.tool_version[..n].copy_from_slice(&version[..n]);
    header.checksum = format::checksum(format::checked_bytes(&header));
    header
}

/// The proof layers stored beside columns sliced by `rule`, in order.
fn proof_layers(rule: SliceRule) -> &'static [u32] {
    match rule {
        SliceRule::Conservative => &[LAYER_OPAQUE],
        SliceRule::Sampled => &[LAYER_CONSERVATIVE, LAYER_OPAQUE],
    }
}

/// Slice a batch of directions with `slicer`, then encode them in parallel;
/// with proofs, also their conservative occupancy (if the rule is another)
/// and their opaque slabs.
fn encode_batch(
    scene: &Scene,
    directions: &DirectionSet,
    range: std::ops::Range<usize>,
    sizing: FrameSizing,
    params: &BuildParams,
    topology: Option<&opaque::Topology>,
    slicer: &Slicer,
) -> Result<Vec<Encoded>, crate::slice::SliceError> {
    let start = Instant::now();
    let frames: Vec<Frame> = range
        .map(|k| Frame::sized(scene, directions.direction(k), sizing))
        .collect();
    let grids = slicer.slice_frames(scene, &frames, params.slicing)?;
    let conservative = match topology.is_some() && params.slicing != SliceRule::Conservative {
        true => Some(slicer.slice_frames(scene, &frames, SliceRule::Conservative)?),
        false => None,
    };
    // The batch's slicing time, shared evenly among its directions.
    let slicing = start.elapsed() / frames.len().max(1) as u32;
    let cone = directions.worst_angle();
    let mut conservative = conservative.map(Vec::into_iter);
    let work: Vec<_> = frames
        .into_iter()
        .zip(grids)
        .map(|(frame, grid)| (frame, grid, conservative.as_mut().and_then(Iterator::next)))
        .collect();
    Ok(work
        .into_par_iter()
        .map(|(frame, grid, conservative)| {
            let start = Instant::now();
            let encode = |grid: &_| FrameColumns::build(params.encoding, grid);
            let mut proofs = Vec::new();
            if let Some(grid) = conservative {
                proofs.push((LAYER_CONSERVATIVE, 0, encode(&grid)));
            }
            if let Some(topology) = topology {
                let layers = opaque::opaque_layers(scene, topology, &frame, cone, &STRETCH_SLABS);
                for (&m, stretches) in STRETCH_SLABS.iter().zip(&layers) {
                    proofs.push((LAYER_OPAQUE, m, encode(stretches)));
                }
            }
            Encoded {
                columns: encode(&grid),
                frame,
                proofs,
                slicing,
                encoding: start.elapsed(),
            }
        })
        .collect())
}

/// One direction, sliced and encoded.
struct Encoded {
    frame: Frame,
    columns: FrameColumns,
    /// The proof layers (layer, stretch slabs or 0), in the order the header lists them.
    proofs: Vec<(u32, u32, FrameColumns)>,
    slicing: Duration,
    encoding: Duration,
}

impl Encoded {
    fn record(&self) -> FrameRecord {
        let f = &self.frame;
        FrameRecord {
            w: f.w.to_array(),
            u: f.u.to_array(),
            v: f.v.to_array(),
            min: f.min.to_array(),
            voxel: f.voxel.to_array(),
            nu: f.nu,
            nv: f.nv,
            slices: f.slices,
            encoding_param: self.columns.param(),
        }
    }
}

/// Writes aligned, checksummed sections and keeps the section table.
struct SectionWriter {
    path: PathBuf,
    out: BufWriter<File>,
    position: u64,
    table: Vec<SectionEntry>,
}

impl SectionWriter {
    fn new(temp: &TempFile) -> Result<Self, ArchiveError> {
        let file = File::create(&temp.path).map_err(ArchiveError::io(&temp.path))?;
        Ok(Self {
            path: temp.path.clone(),
            out: BufWriter::with_capacity(1 << 20, file),
            position: 0,
            table: Vec::new(),
        })
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), ArchiveError> {
        self.out
            .write_all(bytes)
            .map_err(ArchiveError::io(&self.path))?;
        self.position += bytes.len() as u64;
        Ok(())
    }

    fn pad(&mut self) -> Result<(), ArchiveError> {
        let padding = self.position.next_multiple_of(ALIGN) - self.position;
        self.write_all(&[0u8; ALIGN as usize][..padding as usize])
    }

    fn section(
        &mut self,
        kind: SectionKind,
        direction: u32,
        bytes: &[u8],
    ) -> Result<(), ArchiveError> {
        self.pad()?;
        self.table.push(SectionEntry {
            kind: kind.code(),
            direction,
            offset: self.position,
            length: bytes.len() as u64,
            checksum: format::checksum(bytes),
        });
        self.write_all(bytes)
    }

    fn direction(&mut self, k: u32, encoded: &Encoded) -> Result<(), ArchiveError> {
        self.section(SectionKind::Frame, k, bytemuck::bytes_of(&encoded.record()))?;
        for (kind, bytes) in encoded.columns.sections() {
            self.section(kind, k, bytes)?;
        }
        for (layer, slabs, columns) in &encoded.proofs {
            let record = LayerRecord {
                layer: *layer,
                encoding_param: columns.param(),
                slabs: *slabs,
                padding: 0,
            };
            self.section(SectionKind::Layer, k, bytemuck::bytes_of(&record))?;
            for (kind, bytes) in columns.sections() {
                self.section(kind, k, bytes)?;
            }
        }
        Ok(())
    }

    /// Write the table and footer, flush and fsync; returns the file length.
    fn finish(mut self) -> Result<u64, ArchiveError> {
        self.pad()?;
        let table_offset = self.position;
        let table = std::mem::take(&mut self.table);
        let table_bytes: &[u8] = bytemuck::cast_slice(&table);
        self.write_all(table_bytes)?;
        let mut footer = Footer::zeroed();
        footer.magic = FOOTER_MAGIC;
        footer.version = VERSION;
        footer.section_count = table.len() as u32;
        footer.table_offset = table_offset;
        footer.table_checksum = format::checksum(table_bytes);
        footer.file_length = self.position + size_of::<Footer>() as u64;
        footer.checksum = format::checksum(format::checked_bytes(&footer));
        self.write_all(bytemuck::bytes_of(&footer))?;
        let file = self
            .out
            .into_inner()
            .map_err(|e| ArchiveError::io(&self.path)(e.into_error()))?;
        file.sync_all().map_err(ArchiveError::io(&self.path))?;
        Ok(footer.file_length)
    }
}

/// A temporary file beside the target, removed unless committed.
struct TempFile {
    path: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl TempFile {
    fn create(target: &Path) -> Result<Self, ArchiveError> {
        let name = target
            .file_name()
            .ok_or_else(|| ArchiveError::InvalidParams {
                path: target.to_owned(),
                what: "the target has no file name".into(),
            })?
            .to_string_lossy();
        let path = target.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
        Ok(Self {
            path,
            target: target.to_owned(),
            committed: false,
        })
    }

    /// Rename over the target, making the new archive durable.
    fn commit(mut self) -> Result<(), ArchiveError> {
        self.committed = true;
        rename_durably(&self.path, &self.target)
    }
}

/// Rename a complete, fsynced archive `from` over `to` and fsync the
/// directory, so that after a crash `to` is the old file or the new one.
pub fn rename_durably(from: &Path, to: &Path) -> Result<(), ArchiveError> {
    fs::rename(from, to).map_err(ArchiveError::io(to))?;
    let dir = match to.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    File::open(&dir)
        .and_then(|d| d.sync_all())
        .map_err(ArchiveError::io(&dir))
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_file(&self.path);
        }
    }
}
