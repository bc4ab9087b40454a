//! Encodings of a frame's columns behind one interface.
//!
//! Every encoding answers the one question a segment query asks of a column:
//! is any voxel in slices `[s1, s2]` of pixel (i, j) occupied? Each is built
//! from the slicer's dense [`Occupancy`] grid and stored as flat,
//! pointer-free arrays of plain integers ([`ArcSlice`]s: a built vector, or
//! an archive's memory map read in place), and owns its archive layout
//! through [`Codec`]:
//!
//! * [`BitColumns`] — the dense grid itself, the baseline;
//! * [`DepthTree`] — the paper's depth tree of quadtree depth images;
//! * [`RunTiles`] — sorted occupied runs per column in square pixel tiles,
//!   uniform tiles stored once (ours).
//!
//! Out-of-range queries never panic: a pixel outside the frame or a range
//! with `s1 > s2` or `s1 ≥ d` is free, and `s2` is clamped to the last slice.

mod bits;
mod bytes;
mod codec;
pub mod depth_tree;
pub mod quadtree;
mod runs;

pub use bits::BitColumns;
pub use bytes::{ArcSlice, OwnedBytes, prefetch};
pub use codec::{Codec, DataCorruption, FrameShape, SectionKind, Sections};
pub use depth_tree::DepthTree;
pub use runs::RunTiles;

use arrayvec::ArrayVec;

use crate::slice::Occupancy;

/// The column question every encoding of a frame answers.
pub trait Columns: Send + Sync {
    /// Is any slice in `s1..=s2` of pixel (i, j) occupied?
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool;

    /// Is any of `cells` occupied: pixels (i, j) inside the frame, each with
    /// its slices `s1..=s2`? A walk's look-ups in one call, so that
    /// [`FrameColumns`] picks its encoding once per walk, not once per pixel.
    #[inline]
    fn any_occluded(&self, mut cells: impl Iterator<Item = (u32, u32, u32, u32)>) -> bool
    where
        Self: Sized,
    {
        cells.any(|(i, j, s1, s2)| self.occluded(i, j, s1, s2))
    }

    /// The occupied runs of pixel (i, j) within slices `s1..=s2`, clipped
    /// to them, in ascending order; `None` when there are more than
    /// [`RUNS_WITHIN`]. By default from [`occluded`](Self::occluded),
    /// one slice at a time.
    fn runs_within(&self, i: u32, j: u32, s1: u32, s2: u32) -> Option<RunsWithin> {
        let mut runs = RunsWithin::new();
        let mut run: Option<[u32; 2]> = None;
        for s in s1..=s2 {
            if !self.occluded(i, j, s, s) {
                continue;
            }
            match &mut run {
                Some([_, last]) if *last + 1 == s => *last = s,
                _ => {
                    if let Some(done) = run.replace([s, s]) {
                        runs.try_push(done).ok()?;
                    }
                }
            }
        }
        if let Some(done) = run {
            runs.try_push(done).ok()?;
        }
        Some(runs)
    }

    /// Hint that pixel (i, j) will be looked up soon, so that its memory is
    /// on its way by then. Ignored for pixels outside the frame; by default
    /// it does nothing.
    #[inline]
    fn prefetch(&self, i: u32, j: u32, stage: PrefetchStage) {
        let _ = (i, j, stage);
    }

    /// Call `f` with each of the arrays that look-ups read, as bytes, so
    /// that the batch engine can stream a whole frame into the cache
    /// before its look-ups; by default none (the frame is not streamed).
    fn arrays<'s>(&'s self, f: &mut dyn FnMut(&'s [u8])) {
        let _ = f;
    }

    /// Bytes of the encoding's arrays.
    fn size_bytes(&self) -> usize;

    /// Pixel (i, j) at a coarser depth: bit c set when any slice in
    /// `c·cell..(c+1)·cell` is occupied (`cell` slices per bit, at most 64
    /// bits). Builds the [coarse-ray pyramids](crate::query::coarse); by
    /// default from [`occluded`](Self::occluded) by halving the slice range,
    /// so a free column costs one look-up.
    fn occupied_cells(&self, i: u32, j: u32, cell: u32) -> u64 {
        fn mark<C: Columns + ?Sized>(c: &C, i: u32, j: u32, cell: u32, cells: [u32; 2]) -> u64 {
            let [a, b] = cells;
            if !c.occluded(i, j, a * cell, (b + 1) * cell - 1) {
                return 0;
            }
            if a == b {
                return 1 << a;
            }
            let m = (a + b) / 2;
            mark(c, i, j, cell, [a, m]) | mark(c, i, j, cell, [m + 1, b])
        }
        mark(self, i, j, cell.max(1), [0, 63])
    }
}

/// A few occupied runs `[first, last]` of slices of one column, in
/// ascending order: what [`Columns::runs_within`] finds. At most
/// [`RUNS_WITHIN`]: a walk asks a pixel it touched for its clear voxels,
/// and a column of more runs than this is taken as touched throughout.
pub type RunsWithin = ArrayVec<[u32; 2], RUNS_WITHIN>;

/// The most runs a [`RunsWithin`] holds.
pub const RUNS_WITHIN: usize = 4;

/// [`Columns::occupied_cells`] of a column given as sorted runs of occupied
/// slices `[first, last]`.
pub(crate) fn cells_of_runs(runs: impl IntoIterator<Item = [u32; 2]>, cell: u32) -> u64 {
    let cell = cell.max(1);
    runs.into_iter()
        .filter(|&[first, _]| first / cell < 64)
        .fold(0, |cells, [first, last]| {
            let (a, b) = (first / cell, (last / cell).min(63));
            cells | (u64::MAX >> (63 - b + a)) << a
        })
}

/// How far along a column's chain of dependent loads a [`Columns::prefetch`]
/// reaches: a look-up's index entry must arrive before its address of the
/// data is known, so an engine asks for the index first and the data later.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PrefetchStage {
    /// The column's entry in the encoding's index arrays.
    Index,
    /// The column's data, read through its (by now cached) index entry.
    Data,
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "kebab-case")]
pub enum EncodingKind {
    /// Dense bit columns.
    Bits,
    /// The paper's depth tree with quadtree depth images.
    DepthTree,
    /// Sorted occupied runs per column in square pixel tiles.
    Runs,
}

/// `$body` with `$codec` naming the [`Codec`] of encoding `$kind`.
macro_rules! with_codec {
    ($kind:expr, $codec:ident => $body:expr) => {
        match $kind {
            EncodingKind::Bits => {
                type $codec = BitColumns;
                $body
            }
            EncodingKind::DepthTree => {
                type $codec = DepthTree;
                $body
            }
            EncodingKind::Runs => {
                type $codec = RunTiles;
                $body
            }
        }
    };
}

/// `$body` with `$c` bound to the encoding inside `$columns`.
macro_rules! with_columns {
    ($columns:expr, $c:ident => $body:expr) => {
        match $columns {
            FrameColumns::Bits($c) => $body,
            FrameColumns::DepthTree($c) => $body,
            FrameColumns::Runs($c) => $body,
        }
    };
}

impl EncodingKind {
    /// Every encoding, in code order.
    pub const ALL: [Self; 3] = [Self::Bits, Self::DepthTree, Self::Runs];

    /// The code stored in archives.
    pub fn code(self) -> u32 {
        match self {
            Self::Bits => 1,
            Self::DepthTree => 2,
            Self::Runs => 3,
        }
    }

    /// The encoding with archive code `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.code() == code)
    }

    /// The name on the wire and in the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Self::Bits => "bits",
            Self::DepthTree => "depth-tree",
            Self::Runs => "runs",
        }
    }

    /// The sections its [`Codec`] writes after each frame record, in order.
    pub fn sections(self) -> &'static [SectionKind] {
        with_codec!(self, C => C::SECTIONS)
    }
}

/// A frame's columns in whichever encoding was chosen.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FrameColumns {
    /// The dense grid.
    Bits(BitColumns),
    /// The paper's depth tree.
    DepthTree(DepthTree),
    /// Run tiles.
    Runs(RunTiles),
}

impl From<BitColumns> for FrameColumns {
    fn from(c: BitColumns) -> Self {
        Self::Bits(c)
    }
}

impl From<DepthTree> for FrameColumns {
    fn from(c: DepthTree) -> Self {
        Self::DepthTree(c)
    }
}

impl From<RunTiles> for FrameColumns {
    fn from(c: RunTiles) -> Self {
        Self::Runs(c)
    }
}

impl FrameColumns {
    /// Encode a sliced frame.
    pub fn build(kind: EncodingKind, grid: &Occupancy) -> Self {
        with_codec!(kind, C => C::build(grid).into())
    }

    /// Read an encoding back from its stored sections and validate it.
    pub fn read(
        kind: EncodingKind,
        shape: FrameShape,
        sections: &Sections<'_>,
    ) -> Result<Self, DataCorruption> {
        with_codec!(kind, C => {
            let columns = C::read(shape, sections)?;
            columns.validate()?;
            Ok(columns.into())
        })
    }

    /// Check that stored parts are sound enough for every query to stay in bounds.
    pub fn validate(&self) -> Result<(), DataCorruption> {
        with_columns!(self, c => c.validate())
    }

    /// Which encoding these columns are.
    pub fn kind(&self) -> EncodingKind {
        match self {
            Self::Bits(_) => EncodingKind::Bits,
            Self::DepthTree(_) => EncodingKind::DepthTree,
            Self::Runs(_) => EncodingKind::Runs,
        }
    }

    /// The frame record's `encoding_param` ([`Codec::param`]).
    pub fn param(&self) -> u32 {
        with_columns!(self, c => c.param())
    }

    /// The encoding's sections, in the order [`EncodingKind::sections`] lists them.
    pub fn sections(&self) -> Vec<(SectionKind, &[u8])> {
        fn paired<C: Codec>(c: &C) -> Vec<(SectionKind, &[u8])> {
            C::SECTIONS.iter().copied().zip(c.write()).collect()
        }
        with_columns!(self, c => paired(c))
    }
}

impl Columns for FrameColumns {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        with_columns!(self, c => c.occluded(i, j, s1, s2))
    }

    #[inline]
    fn any_occluded(&self, cells: impl Iterator<Item = (u32, u32, u32, u32)>) -> bool {
        with_columns!(self, c => c.any_occluded(cells))
    }

    #[inline]
    fn prefetch(&self, i: u32, j: u32, stage: PrefetchStage) {
        with_columns!(self, c => c.prefetch(i, j, stage))
    }

    fn size_bytes(&self) -> usize {
        with_columns!(self, c => c.size_bytes())
    }

    fn arrays<'s>(&'s self, f: &mut dyn FnMut(&'s [u8])) {
        with_columns!(self, c => c.arrays(f))
    }

    #[inline]
    fn runs_within(&self, i: u32, j: u32, s1: u32, s2: u32) -> Option<RunsWithin> {
        with_columns!(self, c => c.runs_within(i, j, s1, s2))
    }

    fn occupied_cells(&self, i: u32, j: u32, cell: u32) -> u64 {
        with_columns!(self, c => c.occupied_cells(i, j, cell))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Occupancy {
        let mut grid = Occupancy::new(5, 3, 127);
        grid.set(1, 2, 40);
        grid.set(4, 0, 126);
        grid
    }

    /// Stored copies of `columns`' sections, 8-byte aligned like an archive's.
    fn stored(columns: &FrameColumns) -> Vec<(SectionKind, OwnedBytes)> {
        let copy = |bytes: &[u8]| {
            let mut words = vec![0u64; bytes.len().div_ceil(8)];
            bytemuck::cast_slice_mut(&mut words)[..bytes.len()].copy_from_slice(bytes);
            let all: OwnedBytes = ArcSlice::from_vec(words).cast().expect("u64s are bytes");
            all.slice(0..bytes.len()).expect("inside")
        };
        columns
            .sections()
            .into_iter()
            .map(|(kind, bytes)| (kind, copy(bytes)))
            .collect()
    }

    fn shape_of(columns: &FrameColumns) -> FrameShape {
        let g = grid();
        FrameShape {
            nu: g.nu(),
            nv: g.nv(),
            slices: g.slices(),
            param: columns.param(),
        }
    }

    #[test]
    fn every_codec_writes_the_sections_it_declares() {
        for kind in EncodingKind::ALL {
            let columns = FrameColumns::build(kind, &grid());
            let written: Vec<SectionKind> = columns.sections().iter().map(|s| s.0).collect();
            assert_eq!(written, kind.sections(), "{kind:?}");
        }
    }

    #[test]
    fn codecs_read_back_what_they_write() {
        for kind in EncodingKind::ALL {
            let columns = FrameColumns::build(kind, &grid());
            let sections = stored(&columns);
            let read = FrameColumns::read(kind, shape_of(&columns), &Sections(&sections));
            assert_eq!(read.as_ref(), Ok(&columns), "{kind:?}");
        }
    }

    #[test]
    fn a_section_of_partial_elements_is_corruption_of_that_section() {
        for kind in EncodingKind::ALL {
            let columns = FrameColumns::build(kind, &grid());
            for n in 0..kind.sections().len() {
                let mut sections = stored(&columns);
                let (section, bytes) = sections[n].clone();
                let Some(cut) = bytes.len().checked_sub(1) else {
                    continue; // an empty array cannot be cut
                };
                sections[n].1 = bytes.slice(0..cut).expect("inside");
                let read = FrameColumns::read(kind, shape_of(&columns), &Sections(&sections));
                let error = read.expect_err("a cut section is refused");
                assert_eq!(error.section, section, "{kind:?}: {error}");
            }
        }
    }
}
