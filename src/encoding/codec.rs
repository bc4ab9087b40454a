//! How an encoding is stored: each encoding owns its section layout through
//! [`Codec`] (tantivy's codec style), so the archive writer and reader only
//! iterate over sections. The archive frames them (`proto/archive.md`): per
//! direction, one [`SectionKind::Frame`] record, whose `encoding_param` is
//! [`Codec::param`], then the codec's [`Codec::SECTIONS`] in order.

use bytemuck::Pod;

use super::Columns;
use super::bytes::{ArcSlice, OwnedBytes};
use crate::slice::Occupancy;

/// What a section holds; [`SectionKind::code`] is what the section table stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SectionKind {
    /// The archive's frame record of the direction.
    Frame,
    /// Bit columns: u64 words.
    BitWords,
    /// Depth tree: one u32 root per depth image.
    QuadRoots,
    /// Depth tree: u32 quadtree nodes.
    QuadNodes,
    /// Run tiles: `[u32; 2]` tile entries.
    RunTiles,
    /// Run tiles: u16 offsets.
    RunOffsets,
    /// Run tiles: `[u16; 2]` runs.
    Runs,
    /// The archive's record heading a proof layer of the direction.
    Layer,
}

impl SectionKind {
    /// Every kind, in the order of their codes (1, 2, …).
    pub const ALL: [Self; 8] = [
        Self::Frame,
        Self::BitWords,
        Self::QuadRoots,
        Self::QuadNodes,
        Self::RunTiles,
        Self::RunOffsets,
        Self::Runs,
        Self::Layer,
    ];

    /// The section's code in an archive's section table (from 1).
    pub fn code(self) -> u32 {
        Self::ALL.iter().position(|&k| k == self).unwrap_or(0) as u32 + 1
    }

    /// The section kind of an archive code, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get(code.checked_sub(1)? as usize).copied()
    }

    /// The section's name in reports and errors.
    pub fn name(self) -> &'static str {
        match self {
            Self::Frame => "frame",
            Self::BitWords => "bit-words",
            Self::QuadRoots => "quad-roots",
            Self::QuadNodes => "quad-nodes",
            Self::RunTiles => "run-tiles",
            Self::RunOffsets => "run-offsets",
            Self::Runs => "runs",
            Self::Layer => "layer",
        }
    }
}

/// Stored parts that would let a query fail: what is wrong, and in which
/// section (the frame record for a bad encoding parameter).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{} section: {what}", .section.name())]
pub struct DataCorruption {
    /// The section found corrupt.
    pub section: SectionKind,
    /// What was wrong with it.
    pub what: String,
}

impl DataCorruption {
    /// A corruption of `section`, described by `what`.
    pub fn new(section: SectionKind, what: impl Into<String>) -> Self {
        Self {
            section,
            what: what.into(),
        }
    }
}

/// What the frame record tells a codec: the grid's counts and the
/// encoding's parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameShape {
    /// Pixels along u.
    pub nu: u32,
    /// Pixels along v.
    pub nv: u32,
    /// Slices along w.
    pub slices: u32,
    /// [`Codec::param`] as written.
    pub param: u32,
}

/// A direction's stored array sections, each with its kind, as
/// [`Codec::read`] receives them.
pub struct Sections<'a>(pub &'a [(SectionKind, OwnedBytes)]);

impl Sections<'_> {
    /// The section of `kind` as an array of `T`, cast in place (archive
    /// sections are 64-byte aligned).
    pub fn array<T: Pod>(&self, kind: SectionKind) -> Result<ArcSlice<T>, DataCorruption> {
        let (_, bytes) = self
            .0
            .iter()
            .find(|(k, _)| *k == kind)
            .ok_or_else(|| DataCorruption::new(kind, "missing"))?;
        bytes.cast().map_err(|e| {
            let what = format!("array of {} bytes: {e:?}", bytes.len());
            DataCorruption::new(kind, what)
        })
    }
}

/// An encoding's own layout: built from a sliced frame, written as sections,
/// read back in place, validated before any query runs on it.
pub trait Codec: Columns + Sized {
    /// The sections the encoding writes after the frame record, in order.
    const SECTIONS: &'static [SectionKind];

    /// Encode a sliced frame.
    fn build(grid: &Occupancy) -> Self;

    /// The frame record's `encoding_param`: quadtree levels, tile side, or 0.
    fn param(&self) -> u32;

    /// The arrays' bytes, one per [`Self::SECTIONS`] entry, in that order.
    fn write(&self) -> Vec<&[u8]>;

    /// Reassemble from stored sections, unchecked until [`Self::validate`].
    fn read(shape: FrameShape, sections: &Sections<'_>) -> Result<Self, DataCorruption>;

    /// Check that the stored parts cannot make a look-up panic, loop or
    /// read out of bounds, whatever the bytes.
    fn validate(&self) -> Result<(), DataCorruption>;
}
