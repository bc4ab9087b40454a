//! Opening an archive: validate, then read in place.
//!
//! **Always at open** (cheap, O(sections + array lengths)): file length,
//! magic, version, endianness, header and footer checksums, the section
//! table's checksum and every entry's kind, direction, alignment and range
//! (checked arithmetic, inside the file), exactly the sections each
//! direction's encoding needs, each frame record (finite, positive, matching
//! its direction-set member), and each encoding's structure (array lengths,
//! offsets, quadtree child links), so no query can index out of bounds or
//! loop, whatever the bytes.
//!
//! **Section checksums**: all at open with [`Verify::AtOpen`] (the default);
//! with [`Verify::Lazy`], a direction's sections are hashed the first time a
//! batch needs that direction ([`Archive::check_directions`]).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bytemuck::{Pod, pod_read_unaligned};
use glam::DVec3;
use rayon::prelude::*;

use super::ArchiveError;
use super::format::{
    self, ENDIAN_MARK, FOOTER_MAGIC, Footer, FrameRecord, Header, LAYER_CONSERVATIVE, LAYER_OPAQUE,
    LayerRecord, MAGIC, OLDEST_VERSION, SectionEntry, VERSION,
};
use crate::direction::DirectionSet;
use crate::encoding::{EncodingKind, FrameColumns, FrameShape, OwnedBytes, SectionKind, Sections};
use crate::frame::{Frame, MAX_RESOLUTION, MAX_SLICES};
use crate::query::coarse::{PyramidSource, Pyramids};
use crate::query::{Index, LocalSegment, Proofs, Stretches};
use crate::scene::{Bounds, Scene};
use crate::slice::SliceRule;

/// When section checksums are verified.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Verify {
    /// Every section at open.
    #[default]
    AtOpen,
    /// A direction's sections on its first use.
    Lazy,
}

/// Where an open archive's bytes live.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Residence {
    /// Memory-mapped from the file: opens at once, pages come in on use and
    /// the kernel may drop them again.
    #[default]
    Mapped,
    /// Read into memory of its own at open, on 2 MiB pages where the kernel
    /// gives them (transparent huge pages): fewer TLB misses per look-up,
    /// at the price of reading the whole file and keeping it resident.
    Preloaded,
}

/// An open archive: `Send + Sync`, share it behind an `Arc`.
pub struct Archive {
    path: PathBuf,
    header: Header,
    sections: Vec<SectionEntry>,
    /// Per direction, the indices of its sections in `sections`.
    by_direction: Vec<Vec<usize>>,
    /// Per direction, the lazy checksum verdict.
    checked: Vec<OnceLock<Result<(), String>>>,
    /// Its encodings share `bytes`.
    index: Index<FrameColumns>,
    /// Built from `index` on first use (0.3–0.6 s for the real scenes on 2 cores).
    pyramids: OnceLock<Pyramids>,
    bytes: OwnedBytes,
}

impl Residence {
    /// [`Preloaded`](Self::Preloaded) when `preload`, else [`Mapped`](Self::Mapped).
    pub fn preloading(preload: bool) -> Self {
        match preload {
            true => Self::Preloaded,
            false => Self::Mapped,
        }
    }
}

impl Archive {
    /// Open and validate a memory-mapped archive.
    pub fn open(path: &Path, verify: Verify) -> Result<Self, ArchiveError> {
        Self::open_in(path, verify, Residence::Mapped)
    }

    /// Open and validate an archive whose bytes live as `residence` says.
    pub fn open_in(
        path: &Path,
        verify: Verify,
        residence: Residence,
    ) -> Result<Self, ArchiveError> {
        let mut file = File::open(path).map_err(ArchiveError::io(path))?;
        let length = file.metadata().map_err(ArchiveError::io(path))?.len();
        let bytes = match residence {
            Residence::Mapped => OwnedBytes::map(&file),
            Residence::Preloaded => OwnedBytes::preload(&mut file, length as usize),
        }
        .map_err(ArchiveError::io(path))?;
        let layout = Layout::parse(path, &bytes)?;
        if verify == Verify::AtOpen {
            let bad = layout
                .sections
                .par_iter()
                .find_any(|s| !section_ok(&bytes, s));
            if let Some(s) = bad {
                return Err(ArchiveError::corrupt(path, checksum_message(s)));
            }
        }
        let index = layout.index(path, &bytes)?;
        let checked = (0..layout.by_direction.len())
            .map(|_| match verify {
                Verify::AtOpen => OnceLock::from(Ok(())),
                Verify::Lazy => OnceLock::new(),
            })
            .collect();
        Ok(Self {
            path: path.to_owned(),
            header: layout.header,
            sections: layout.sections,
            by_direction: layout.by_direction,
            checked,
            index,
            pyramids: OnceLock::new(),
            bytes,
        })
    }

    /// The file it was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The header, as validated at open.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The section table, in file order.
    pub fn sections(&self) -> &[SectionEntry] {
        &self.sections
    }

    /// File length in bytes.
    pub fn size_bytes(&self) -> usize {
        self.bytes.len()
    }

    /// The slicing rule (validated at open).
    pub fn slicing(&self) -> SliceRule {
        SliceRule::from_code(self.header.slicing).unwrap_or_default()
    }

    /// The encoding of every frame's columns.
    pub fn encoding(&self) -> EncodingKind {
        EncodingKind::from_code(self.header.encoding).unwrap_or(EncodingKind::Runs)
    }

    /// The discretization, reading the mapped file in place.
    pub fn index(&self) -> &Index<FrameColumns> {
        &self.index
    }

    /// The coarse-ray pyramids of the index, built in memory on first use
    /// (in parallel on the current rayon pool).
    pub fn pyramids(&self) -> &Pyramids {
        self.pyramids.get_or_init(|| Pyramids::build(&self.index))
    }

    /// Bytes of direction `k`'s sections. Panics unless `k` is below the
    /// archive's direction count, like an index.
    pub fn direction_bytes(&self, k: usize) -> u64 {
        self.by_direction[k]
            .iter()
            .map(|&s| self.sections[s].length)
            .sum()
    }

    /// Verify the checksums of the given directions' sections (each once; a
    /// no-op for directions already checked or opened with [`Verify::AtOpen`]).
    /// Panics on a direction not below the archive's direction count.
    pub fn check_directions(
        &self,
        directions: impl IntoIterator<Item = usize>,
    ) -> Result<(), ArchiveError> {
        for k in directions {
            let verdict = self.checked[k].get_or_init(|| {
                let bad = self.by_direction[k]
                    .iter()
                    .map(|&s| &self.sections[s])
                    .find(|s| !section_ok(&self.bytes, s));
                bad.map_or(Ok(()), |s| Err(checksum_message(s)))
            });
            if let Err(what) = verdict {
                return Err(ArchiveError::corrupt(&self.path, what.clone()));
            }
        }
        Ok(())
    }

    /// Verify the directions a batch of segments will read (see [`Verify::Lazy`]).
    pub fn check_segments(
        &self,
        segments: &[LocalSegment],
        interpolate: bool,
    ) -> Result<(), ArchiveError> {
        if self.checked.iter().all(|c| matches!(c.get(), Some(Ok(())))) {
            return Ok(());
        }
        let mut needed = vec![false; self.index.directions.len()];
        for s in segments {
            for k in self.index.directions_read(s, interpolate) {
                needed[k] = true;
            }
        }
        self.check_directions(
            needed
                .iter()
                .enumerate()
                .filter(|(_, n)| **n)
                .map(|(k, _)| k),
        )
    }

    /// Was this archive built from `scene` (same kept triangles)?
    pub fn built_from(&self, scene: &Scene) -> bool {
        scene.content_hash == self.header.content_hash_hex()
    }

    /// Verify every section's checksum now.
    pub fn verify_all(&self) -> Result<(), ArchiveError> {
        self.check_directions(0..self.by_direction.len())
    }
}

fn section_ok(bytes: &[u8], s: &SectionEntry) -> bool {
    let range = s.offset as usize..(s.offset + s.length) as usize;
    format::checksum(&bytes[range]) == s.checksum
}

fn checksum_message(s: &SectionEntry) -> String {
    let kind = SectionKind::from_code(s.kind).map_or("?", SectionKind::name);
    format!(
        "checksum mismatch in the {kind} section of direction {} at offset {}",
        s.direction, s.offset
    )
}

/// The validated structure of the file, before any array is cast.
struct Layout {
    header: Header,
    sections: Vec<SectionEntry>,
    by_direction: Vec<Vec<usize>>,
    directions: DirectionSet,
    encoding: EncodingKind,
    /// The proof layers after each direction's columns, in order: (layer,
    /// stretch slabs or 0).
    layers: Vec<(u32, u32)>,
}

impl Layout {
    fn parse(path: &Path, bytes: &[u8]) -> Result<Self, ArchiveError> {
        let corrupt = |what: String| ArchiveError::corrupt(path, what);
        // The bytes as mapped, not the length read before: the file may
        // have been cut in between.
        if bytes.len() < size_of::<Header>() + size_of::<Footer>() {
            let what = format!("{} bytes, shorter than a header and a footer", bytes.len());
            return Err(corrupt(what));
        }
        let header: Header = pod_read_unaligned(&bytes[..size_of::<Header>()]);
        if header.magic != MAGIC {
            return Err(corrupt("not a qvis archive (bad magic)".into()));
        }
        if !(OLDEST_VERSION..=VERSION).contains(&header.version) {
            return Err(ArchiveError::IncompatibleVersion {
                path: path.to_owned(),
                found: header.version,
                supported: VERSION,
            });
        }
        if header.endian != ENDIAN_MARK || header.header_size as usize != size_of::<Header>() {
            return Err(corrupt("unexpected endianness or header size".into()));
        }
        if format::checksum(format::checked_bytes(&header)) != header.checksum {
            return Err(corrupt("header checksum mismatch".into()));
        }
        let footer: Footer = pod_read_unaligned(&bytes[bytes.len() - size_of::<Footer>()..]);
        if footer.magic != FOOTER_MAGIC
            || format::checksum(format::checked_bytes(&footer)) != footer.checksum
        {
            return Err(corrupt(
                "missing or damaged footer (truncated file?)".into(),
            ));
        }
        if footer.file_length != bytes.len() as u64 {
            let what = format!(
                "{} bytes where the footer says {}",
                bytes.len(),
                footer.file_length
            );
            return Err(corrupt(what));
        }
        let sections = read_table(bytes, &footer).map_err(corrupt)?;
        let directions =
            DirectionSet::new(header.direction_resolution).map_err(|e| corrupt(e.to_string()))?;
        if directions.len() != header.directions as usize {
            return Err(corrupt(format!(
                "{} directions for resolution {}",
                header.directions, header.direction_resolution
            )));
        }
        let encoding = EncodingKind::from_code(header.encoding)
            .ok_or_else(|| corrupt(format!("unknown encoding {}", header.encoding)))?;
        check_geometry(&header).map_err(corrupt)?;
        let layers = stored_layers(&header).map_err(corrupt)?;
        let by_direction = group_sections(
            &sections,
            directions.len(),
            encoding,
            &layers,
            footer.table_offset,
        )
        .map_err(corrupt)?;
        Ok(Self {
            header,
            sections,
            by_direction,
            directions,
            encoding,
            layers,
        })
    }

    /// Frames and encodings sharing `bytes`, each validated.
    fn index(&self, path: &Path, bytes: &OwnedBytes) -> Result<Index<FrameColumns>, ArchiveError> {
        let corrupt =
            |k: usize, what: String| ArchiveError::corrupt(path, format!("direction {k}: {what}"));
        let mut frames = Vec::with_capacity(self.by_direction.len());
        let mut columns = Vec::with_capacity(self.by_direction.len());
        let mut layers: Vec<Vec<FrameColumns>> = vec![Vec::new(); self.layers.len()];
        for (k, ids) in self.by_direction.iter().enumerate() {
            // In range: checked by `group_sections`.
            let part = |n: usize| {
                let s = &self.sections[n];
                let range = s.offset as usize..(s.offset + s.length) as usize;
                bytes
                    .slice(range)
                    .ok_or_else(|| corrupt(k, format!("section {n} outside the file")))
            };
            // Each block: a record (the frame's, or a layer's), then the encoding's arrays.
            let mut blocks = ids.chunks_exact(1 + self.encoding.sections().len());
            let mut read_block = |param: &dyn Fn(&[u8]) -> Result<u32, String>,
                                  record: &FrameRecord| {
                let ids = blocks
                    .next()
                    .ok_or_else(|| corrupt(k, "sections missing".into()))?;
                let encoding_param = param(&part(ids[0])?).map_err(|e| corrupt(k, e))?;
                let parts = (self.encoding.sections().iter().zip(&ids[1..]))
                    .map(|(&kind, &n)| Ok((kind, part(n)?)))
                    .collect::<Result<Vec<_>, ArchiveError>>()?;
                let shape = FrameShape {
                    nu: record.nu,
                    nv: record.nv,
                    slices: record.slices,
                    param: encoding_param,
                };
                FrameColumns::read(self.encoding, shape, &Sections(&parts))
                    .map_err(|e| corrupt(k, e.to_string()))
            };
            let first = *ids
                .first()
                .ok_or_else(|| corrupt(k, "no sections".into()))?;
            let record: FrameRecord = read_record(&part(first)?).map_err(|e| corrupt(k, e))?;
            let frame =
                frame_of(&record, self.directions.direction(k)).map_err(|e| corrupt(k, e))?;
            columns.push(read_block(&|_| Ok(record.encoding_param), &record)?);
            for (&(layer, slabs), encoded) in self.layers.iter().zip(&mut layers) {
                let param = |bytes: &[u8]| {
                    let r: LayerRecord = read_record(bytes)?;
                    match (r.layer, r.slabs) == (layer, slabs) {
                        true => Ok(r.encoding_param),
                        false => Err(format!(
                            "layer {} of {} slabs where layer {layer} of {slabs} is expected",
                            r.layer, r.slabs
                        )),
                    }
                };
                encoded.push(read_block(&param, &record)?);
            }
            frames.push(frame);
        }
        let h = &self.header;
        let local_bounds = Bounds {
            min: DVec3::from_array(h.bounds_min),
            max: DVec3::from_array(h.bounds_max),
        };
        Ok(Index {
            origin: DVec3::from_array(h.origin),
            local_bounds,
            cut: crate::query::cut_area(&local_bounds),
            directions: self.directions.clone(),
            frames,
            columns,
            proofs: self.proofs(layers),
        })
    }

    /// The proof layers read, as the index holds them.
    fn proofs(&self, layers: Vec<Vec<FrameColumns>>) -> Option<Proofs<FrameColumns>> {
        let mut conservative = None;
        let mut opaque = Vec::new();
        for (&(layer, slabs), frames) in self.layers.iter().zip(layers) {
            match layer {
                LAYER_CONSERVATIVE => conservative = Some(frames),
                _ => opaque.push(Stretches { slabs, frames }),
            }
        }
        (!opaque.is_empty()).then(|| Proofs {
            conservative,
            opaque,
            cone: self.header.cone,
        })
    }
}

/// The scene's placement must be finite and its bounds ordered: queries
/// subtract the origin from every point and clip against the bounds.
fn check_geometry(h: &Header) -> Result<(), String> {
    let [origin, lo, hi] = [h.origin, h.bounds_min, h.bounds_max].map(DVec3::from_array);
    if !(origin.is_finite() && lo.is_finite() && hi.is_finite()) || lo.cmpgt(hi).any() {
        return Err("non-finite origin or bounds, or bounds out of order".into());
    }
    if SliceRule::from_code(h.slicing).is_none() {
        return Err(format!("unknown slicing rule {}", h.slicing));
    }
    Ok(())
}

/// The proof layers a header names, in the order they are stored, each
/// with its stretch slabs (0 for the conservative layer): a conservative
/// layer only beside opaque stretches, and only for a rule that is not
/// conservative itself; stretch lengths rising; a cone that is a usable angle.
fn stored_layers(h: &Header) -> Result<Vec<(u32, u32)>, String> {
    let conservative_rule = h.slicing == SliceRule::Conservative.code();
    let conservative = match h.layers {
        0 => return Ok(Vec::new()),
        LAYER_OPAQUE => false,
        both if both == LAYER_CONSERVATIVE | LAYER_OPAQUE && !conservative_rule => true,
        other => return Err(format!("unknown proof layers {other:#x}")),
    };
    let slabs: Vec<u32> = h
        .stretch_slabs
        .iter()
        .take_while(|&&m| m > 0)
        .map(|&m| u32::from(m))
        .collect();
    let rising = slabs.windows(2).all(|w| w[0] < w[1]);
    let padded = h.stretch_slabs[slabs.len()..].iter().all(|&m| m == 0);
    if slabs.is_empty() || !rising || !padded {
        return Err(format!("opaque stretch lengths {:?}", h.stretch_slabs));
    }
    let cone_ok = h.cone.is_finite() && (0.0..std::f64::consts::FRAC_PI_2).contains(&h.cone);
    if !cone_ok {
        return Err(format!(
            "opaque-stretch cone {} is not an angle below 90°",
            h.cone
        ));
    }
    let first = conservative.then_some((LAYER_CONSERVATIVE, 0));
    Ok(first
        .into_iter()
        .chain(slabs.into_iter().map(|m| (LAYER_OPAQUE, m)))
        .collect())
}

/// The section table, in range and intact.
fn read_table(bytes: &[u8], footer: &Footer) -> Result<Vec<SectionEntry>, String> {
    let entry = size_of::<SectionEntry>() as u64;
    let table_end = (footer.section_count as u64)
        .checked_mul(entry)
        .and_then(|n| n.checked_add(footer.table_offset))
        .filter(|&end| end <= bytes.len() as u64 - size_of::<Footer>() as u64)
        .ok_or("the section table lies outside the file")?;
    let table = &bytes[footer.table_offset as usize..table_end as usize];
    if format::checksum(table) != footer.table_checksum {
        return Err("section table checksum mismatch".into());
    }
    Ok(table
        .chunks_exact(entry as usize)
        .map(pod_read_unaligned)
        .collect())
}

/// Sections per direction, in the order the encoding and the proof layers
/// need them; each entry
/// aligned and inside the data area.
fn group_sections(
    sections: &[SectionEntry],
    directions: usize,
    encoding: EncodingKind,
    layers: &[(u32, u32)],
    data_end: u64,
) -> Result<Vec<Vec<usize>>, String> {
    let block =
        |head: SectionKind| std::iter::once(head).chain(encoding.sections().iter().copied());
    let expected: Vec<u32> = block(SectionKind::Frame)
        .chain(layers.iter().flat_map(|_| block(SectionKind::Layer)))
        .map(SectionKind::code)
        .collect();
    let mut by_direction = vec![Vec::new(); directions];
    for (n, s) in sections.iter().enumerate() {
        let end = s
            .offset
            .checked_add(s.length)
            .ok_or("section length overflows")?;
        if s.offset % format::ALIGN != 0 || s.offset < size_of::<Header>() as u64 || end > data_end
        {
            return Err(format!("section {n} at {}..{end} is misplaced", s.offset));
        }
        let list = by_direction
            .get_mut(s.direction as usize)
            .ok_or(format!("section {n} names direction {}", s.direction))?;
        list.push(n);
    }
    let mut spans: Vec<(u64, u64)> = sections
        .iter()
        .map(|s| (s.offset, s.offset + s.length))
        .collect();
    spans.sort_unstable();
    if let Some(w) = spans.windows(2).find(|w| w[1].0 < w[0].1) {
        return Err(format!(
            "sections at {}..{} and {}..{} overlap",
            w[0].0, w[0].1, w[1].0, w[1].1
        ));
    }
    for (k, ids) in by_direction.iter().enumerate() {
        let kinds: Vec<u32> = ids.iter().map(|&n| sections[n].kind).collect();
        if kinds != expected {
            return Err(format!(
                "direction {k} has sections {kinds:?}, expected {expected:?}"
            ));
        }
    }
    Ok(by_direction)
}

fn read_record<T: Pod>(bytes: &[u8]) -> Result<T, String> {
    if bytes.len() != size_of::<T>() {
        return Err(format!(
            "a {}-byte record where {} are expected",
            bytes.len(),
            size_of::<T>()
        ));
    }
    Ok(pod_read_unaligned(bytes))
}

/// The frame of a record, checked for sane values and its direction.
fn frame_of(r: &FrameRecord, member: DVec3) -> Result<Frame, String> {
    let vectors = [r.w, r.u, r.v, r.min, r.voxel].map(DVec3::from_array);
    let [w, u, v, min, voxel] = vectors;
    if !vectors.iter().all(|x| x.is_finite()) || !voxel.cmpgt(DVec3::ZERO).all() {
        return Err("non-finite frame or non-positive voxel size".into());
    }
    if (w - member).length() > 1e-9 {
        return Err(format!("frame direction {w} is not the set's {member}"));
    }
    let counts_ok = (1..=MAX_RESOLUTION).contains(&r.nu)
        && (1..=MAX_RESOLUTION).contains(&r.nv)
        && (1..=MAX_SLICES).contains(&r.slices)
        && (r.slices + 1).is_power_of_two();
    if !counts_ok {
        return Err(format!("grid of {} × {} × {} voxels", r.nu, r.nv, r.slices));
    }
    Ok(Frame::from_parts(
        w,
        u,
        v,
        min,
        voxel,
        [r.nu, r.nv, r.slices],
    ))
}

/// The archive's pyramids, built on first use.
impl PyramidSource for Archive {
    fn pyramids(&self) -> &Pyramids {
        Archive::pyramids(self)
    }
}
