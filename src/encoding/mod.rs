//! Encodings of a frame's columns behind one interface.
//!
//! Every encoding answers the one question a segment query asks of a column:
//! is any voxel in slices `[s1, s2]` of pixel (i, j) occupied? Each is built
//! from the slicer's dense [`Occupancy`] grid and stored as flat,
//! pointer-free arrays of plain integers (`Cow` slices: owned after a build,
//! borrowed in place from a memory-mapped archive):
//!
//! * [`BitColumns`] — the dense grid itself, the baseline;
//! * [`DepthTree`] — the paper's depth tree of quadtree depth images;
//! * [`RunTiles`] — sorted occupied runs per column in square pixel tiles,
//!   uniform tiles stored once (ours).
//!
//! Out-of-range queries never panic: a pixel outside the frame or a range
//! with `s1 > s2` or `s1 ≥ d` is free, and `s2` is clamped to the last slice.

pub mod bits;
pub mod depth_tree;
pub mod quadtree;
pub mod runs;

pub use bits::BitColumns;
pub use depth_tree::DepthTree;
pub use runs::RunTiles;

use crate::slice::Occupancy;

/// The column question every encoding of a frame answers.
pub trait Columns: Send + Sync {
    /// Is any slice in `s1..=s2` of pixel (i, j) occupied?
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool;

    /// Bytes of the encoding's arrays.
    fn size_bytes(&self) -> usize;
}

impl Columns for Occupancy {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        clamp_query(self.nu(), self.nv(), self.slices(), i, j, s1, s2)
            .is_some_and(|(s1, s2)| self.any_in(i, j, s1, s2))
    }

    fn size_bytes(&self) -> usize {
        Occupancy::size_bytes(self)
    }
}

/// The documented handling of out-of-range queries: `None` when the answer
/// is "free" without looking, else the slice range clamped to the frame.
#[inline]
pub(crate) fn clamp_query(
    nu: u32,
    nv: u32,
    slices: u32,
    i: u32,
    j: u32,
    s1: u32,
    s2: u32,
) -> Option<(u32, u32)> {
    let valid = i < nu && j < nv && s1 <= s2 && s1 < slices;
    valid.then(|| (s1, s2.min(slices - 1)))
}

/// Which encoding to build.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum EncodingKind {
    /// Dense bit columns.
    Bits,
    /// The paper's depth tree with quadtree depth images.
    DepthTree,
    /// Sorted occupied runs per column in square pixel tiles.
    Runs,
}

impl EncodingKind {
    pub const ALL: [Self; 3] = [Self::Bits, Self::DepthTree, Self::Runs];

    /// The code stored in archives.
    pub fn code(self) -> u32 {
        match self {
            Self::Bits => 1,
            Self::DepthTree => 2,
            Self::Runs => 3,
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.code() == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Bits => "bits",
            Self::DepthTree => "depth-tree",
            Self::Runs => "runs",
        }
    }
}

/// A frame's columns in whichever encoding was chosen.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FrameColumns<'a> {
    Bits(BitColumns<'a>),
    DepthTree(DepthTree<'a>),
    Runs(RunTiles<'a>),
}

impl FrameColumns<'static> {
    /// Encode a sliced frame.
    pub fn build(kind: EncodingKind, grid: &Occupancy) -> Self {
        match kind {
            EncodingKind::Bits => Self::Bits(BitColumns::build(grid)),
            EncodingKind::DepthTree => Self::DepthTree(DepthTree::build(grid)),
            EncodingKind::Runs => Self::Runs(RunTiles::build(grid)),
        }
    }
}

impl FrameColumns<'_> {
    /// Check that stored parts are sound enough for every query to stay in bounds.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Self::Bits(c) => c.validate(),
            Self::DepthTree(c) => c.validate(),
            Self::Runs(c) => c.validate(),
        }
    }

    pub fn kind(&self) -> EncodingKind {
        match self {
            Self::Bits(_) => EncodingKind::Bits,
            Self::DepthTree(_) => EncodingKind::DepthTree,
            Self::Runs(_) => EncodingKind::Runs,
        }
    }
}

impl Columns for FrameColumns<'_> {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        match self {
            Self::Bits(c) => c.occluded(i, j, s1, s2),
            Self::DepthTree(c) => c.occluded(i, j, s1, s2),
            Self::Runs(c) => c.occluded(i, j, s1, s2),
        }
    }

    fn size_bytes(&self) -> usize {
        match self {
            Self::Bits(c) => c.size_bytes(),
            Self::DepthTree(c) => c.size_bytes(),
            Self::Runs(c) => c.size_bytes(),
        }
    }
}
