//! Run tiles: each column's occupied slices as sorted runs, grouped in square
//! pixel tiles, where a tile whose columns are all alike stores them once.
//!
//! The design for speed: a query reads one tile entry, at most two adjacent
//! pixel offsets, and the pixel's runs — three dependent loads at most, where
//! the depth tree walks up to m quadtree paths. The design for size:
//! conservative slicing of surfaces yields few, short runs per column, and a
//! *uniform* tile (every column the same, as under a flat floor or in empty
//! space) costs one tile entry and one run list, which keeps the 2D
//! coherence that the paper's quadtrees exploit.
//!
//! Layout (flat, pointer-free arrays):
//! * `tiles`: per tile (row-major over the tile grid) `[run base, offset base]`
//!   as u32, the offset base's top bit marking a uniform tile; one closing
//!   entry holds the total run count;
//! * `offsets`: for each mixed tile, side² + 1 run offsets (u16, relative to
//!   the tile's run base) of its pixels in row-major order, the last closing
//!   the tile; pixels outside the frame own no runs;
//! * `runs`: `[first, last]` slice pairs (u16), sorted and disjoint per column.
//!
//! The tile side is the largest of 8, 4, 2, 1 for which a tile's run offsets
//! fit in u16 whatever the occupancy: a column holds at most ⌈d/2⌉ runs, so
//! side² · ⌈d/2⌉ ≤ 65,535.

use super::bytes::ArcSlice;
use super::codec::{Codec, DataCorruption, FrameShape, SectionKind, Sections};
use super::{Columns, PrefetchStage, RunsWithin, clamp_query};
use crate::slice::Occupancy;

/// Top bit of a tile's offset base: all its columns share one run list.
const UNIFORM: u32 = 1 << 31;

/// A frame's columns as run tiles.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunTiles {
    nu: u32,
    nv: u32,
    slices: u32,
    side: u32,
    /// log2 of `side` (a power of two), so that a look-up shifts where it would divide.
    shift: u32,
    /// Tiles per row of the tile grid.
    tiles_u: u32,
    tiles: ArcSlice<[u32; 2]>,
    offsets: ArcSlice<u16>,
    runs: ArcSlice<[u16; 2]>,
}

/// Tile side for `slices` slices.
pub fn tile_side(slices: u32) -> u32 {
    let max_runs = slices.div_ceil(2).max(1);
    [8u32, 4, 2, 1]
        .into_iter()
        .find(|side| side * side * max_runs <= 65_535)
        .unwrap_or(1)
}

impl Codec for RunTiles {
    const SECTIONS: &'static [SectionKind] = &[
        SectionKind::RunTiles,
        SectionKind::RunOffsets,
        SectionKind::Runs,
    ];

    fn build(grid: &Occupancy) -> Self {
        let (nu, nv, d) = (grid.nu(), grid.nv(), grid.slices());
        let side = tile_side(d);
        let (mut tiles, mut offsets, mut runs) = (Vec::new(), Vec::new(), Vec::new());
        for ty in 0..nv.div_ceil(side) {
            for tx in 0..nu.div_ceil(side) {
                let pixels: Vec<_> = tile_pixels(nu, nv, side, tx, ty).collect();
                let columns: Vec<_> = pixels
                    .iter()
                    .map(|p| p.map_or_else(Vec::new, |(i, j)| column_runs(grid.column(i, j), d)))
                    .collect();
                tiles.push(append_tile(&columns, &pixels, &mut offsets, &mut runs));
            }
        }
        tiles.push([runs.len() as u32, offsets.len() as u32]);
        Self::assemble(
            [nu, nv, d, side],
            ArcSlice::from_vec(tiles),
            ArcSlice::from_vec(offsets),
            ArcSlice::from_vec(runs),
        )
    }

    /// The tile side, which the slice count fixes.
    fn param(&self) -> u32 {
        self.side
    }

    fn write(&self) -> Vec<&[u8]> {
        use bytemuck::cast_slice;
        vec![
            cast_slice(&self.tiles),
            cast_slice(&self.offsets),
            cast_slice(&self.runs),
        ]
    }

    fn read(shape: FrameShape, sections: &Sections<'_>) -> Result<Self, DataCorruption> {
        check_side(shape.param, shape.slices)?;
        Ok(Self::assemble(
            [shape.nu, shape.nv, shape.slices, shape.param],
            sections.array(SectionKind::RunTiles)?,
            sections.array(SectionKind::RunOffsets)?,
            sections.array(SectionKind::Runs)?,
        ))
    }

    /// Check that stored parts cannot send a lookup out of bounds: one tile
    /// entry per tile plus the closing one, run bases rising to the run
    /// count, and each mixed tile's offsets inside the array, rising, and
    /// within the tile's runs; runs inside the frame's slices.
    fn validate(&self) -> Result<(), DataCorruption> {
        use SectionKind::{RunOffsets, RunTiles as Tiles, Runs};
        let bad = |section, what: String| Err(DataCorruption::new(section, what));
        check_side(self.side, self.slices)?;
        let count = (self.nu.div_ceil(self.side) * self.nv.div_ceil(self.side)) as usize;
        if self.tiles.len() != count + 1 {
            let what = format!("{} tile entries for {count} tiles", self.tiles.len());
            return bad(Tiles, what);
        }
        if self.tiles[count][0] as usize != self.runs.len() {
            return bad(
                Tiles,
                "the closing tile entry does not hold the run count".into(),
            );
        }
        let per_tile = (self.side * self.side) as usize + 1;
        for (t, pair) in self.tiles.windows(2).enumerate() {
            let ([base, offset_base], [next, _]) = (pair[0], pair[1]);
            if base > next {
                return bad(Tiles, format!("tile {t}: run base {base} after {next}"));
            }
            if offset_base & UNIFORM == 0 {
                let start = offset_base as usize;
                let Some(offsets) = self.offsets.get(start..start + per_tile) else {
                    return bad(RunOffsets, format!("tile {t}: offsets outside the array"));
                };
                let rising = offsets.windows(2).all(|o| o[0] <= o[1]);
                if !rising || base as usize + offsets[per_tile - 1] as usize > next as usize {
                    let what = format!("tile {t}: offsets out of order or past the tile's runs");
                    return bad(RunOffsets, what);
                }
            }
        }
        // Blocks of runs are checked without an early exit, which
        // vectorizes (an archive holds hundreds of millions of runs); the
        // offending run is looked for only in a block that holds one.
        let outside = |r: &[u16; 2]| (r[0] > r[1]) | (u32::from(r[1]) >= self.slices);
        let offending = self
            .runs
            .chunks(4096)
            .find(|block| block.iter().fold(false, |any, r| any | outside(r)))
            .and_then(|block| block.iter().find(|r| outside(r)));
        match offending {
            Some(r) => bad(Runs, format!("run {r:?} outside {} slices", self.slices)),
            None => Ok(()),
        }
    }
}

/// The tile side must be the one `slices` fixes: look-ups shift by it, and
/// their run offsets must fit in u16.
fn check_side(side: u32, slices: u32) -> Result<(), DataCorruption> {
    match side == tile_side(slices) {
        true => Ok(()),
        false => Err(DataCorruption::new(
            SectionKind::Frame,
            format!("tile side {side} for {slices} slices"),
        )),
    }
}

/// Append one tile's runs (once if uniform) and offsets; return its tile entry.
fn append_tile(
    columns: &[Vec<[u16; 2]>],
    pixels: &[Option<(u32, u32)>],
    offsets: &mut Vec<u16>,
    runs: &mut Vec<[u16; 2]>,
) -> [u32; 2] {
    let base = runs.len() as u32;
    let mut inside = columns
        .iter()
        .zip(pixels)
        .filter(|(_, p)| p.is_some())
        .map(|(c, _)| c);
    let first = inside.next().cloned().unwrap_or_default();
    if inside.all(|c| *c == first) {
        runs.extend_from_slice(&first);
        return [base, UNIFORM];
    }
    let offset_base = offsets.len() as u32;
    for column in columns {
        offsets.push((runs.len() as u32 - base) as u16);
        runs.extend_from_slice(column);
    }
    offsets.push((runs.len() as u32 - base) as u16);
    [base, offset_base]
}

/// The pixels of tile (tx, ty) in row-major order, `None` outside the frame.
fn tile_pixels(
    nu: u32,
    nv: u32,
    side: u32,
    tx: u32,
    ty: u32,
) -> impl Iterator<Item = Option<(u32, u32)>> {
    (0..side * side).map(move |k| {
        let (i, j) = (tx * side + k % side, ty * side + k / side);
        (i < nu && j < nv).then_some((i, j))
    })
}

impl RunTiles {
    /// The encoding of `[nu, nv, slices, side]` pixels, slices and tile side
    /// (a [`tile_side`], so a power of two) from its arrays.
    fn assemble(
        [nu, nv, slices, side]: [u32; 4],
        tiles: ArcSlice<[u32; 2]>,
        offsets: ArcSlice<u16>,
        runs: ArcSlice<[u16; 2]>,
    ) -> Self {
        Self {
            nu,
            nv,
            slices,
            side,
            shift: side.trailing_zeros(),
            tiles_u: nu.div_ceil(side),
            tiles,
            offsets,
            runs,
        }
    }

    /// Pixels per side of a tile.
    pub fn side(&self) -> u32 {
        self.side
    }

    /// Per tile `[run base, offset base]`, the top bit of the offset base marking a uniform tile, then a closing entry.
    pub fn tiles(&self) -> &[[u32; 2]] {
        &self.tiles
    }

    /// For each mixed tile, side² + 1 run offsets relative to its run base.
    pub fn offsets(&self) -> &[u16] {
        &self.offsets
    }

    /// Occupied `[first, last]` slice runs, sorted and disjoint per column.
    pub fn runs(&self) -> &[[u16; 2]] {
        &self.runs
    }

    /// The runs of pixel (i, j), which lies inside the frame.
    #[inline]
    fn column(&self, i: u32, j: u32) -> &[[u16; 2]] {
        let t = self.tile_of(i, j);
        let [base, offset_base] = self.tiles[t];
        let base = base as usize;
        if offset_base & UNIFORM != 0 {
            return &self.runs[base..self.tiles[t + 1][0] as usize];
        }
        let k = self.offset_of(offset_base, i, j);
        &self.runs[base + self.offsets[k] as usize..base + self.offsets[k + 1] as usize]
    }

    /// The tile holding pixel (i, j).
    #[inline]
    fn tile_of(&self, i: u32, j: u32) -> usize {
        ((j >> self.shift) * self.tiles_u + (i >> self.shift)) as usize
    }

    /// Where pixel (i, j)'s run offset lies, in a mixed tile whose offsets start at `offset_base`.
    #[inline]
    fn offset_of(&self, offset_base: u32, i: u32, j: u32) -> usize {
        let mask = (1 << self.shift) - 1;
        offset_base as usize + (((j & mask) << self.shift) + (i & mask)) as usize
    }
}

impl Columns for RunTiles {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        let Some((s1, s2)) = clamp_query(self.nu, self.nv, self.slices, i, j, s1, s2) else {
            return false;
        };
        // The first run ending at or after s1 decides.
        self.column(i, j)
            .iter()
            .find(|r| u32::from(r[1]) >= s1)
            .is_some_and(|r| u32::from(r[0]) <= s2)
    }

    fn runs_within(&self, i: u32, j: u32, s1: u32, s2: u32) -> Option<RunsWithin> {
        let mut within = RunsWithin::new();
        let Some((s1, s2)) = clamp_query(self.nu, self.nv, self.slices, i, j, s1, s2) else {
            return Some(within);
        };
        let runs = self.column(i, j).iter().map(|r| r.map(u32::from));
        for [first, last] in runs.skip_while(|r| r[1] < s1) {
            if first > s2 {
                break;
            }
            within.try_push([first.max(s1), last.min(s2)]).ok()?;
        }
        Some(within)
    }

    fn occupied_cells(&self, i: u32, j: u32, cell: u32) -> u64 {
        if i >= self.nu || j >= self.nv {
            return 0;
        }
        let runs = self.column(i, j).iter();
        super::cells_of_runs(runs.map(|r| r.map(u32::from)), cell)
    }

    fn arrays<'s>(&'s self, f: &mut dyn FnMut(&'s [u8])) {
        f(bytemuck::cast_slice(&self.tiles));
        f(bytemuck::cast_slice(&self.offsets));
        f(bytemuck::cast_slice(&self.runs));
    }

    /// Index: the pixel's run offset (its tile entry is small and cached);
    /// data: the pixel's first run.
    #[inline]
    fn prefetch(&self, i: u32, j: u32, stage: PrefetchStage) {
        if i >= self.nu || j >= self.nv {
            return;
        }
        let [base, offset_base] = self.tiles[self.tile_of(i, j)];
        let base = base as usize;
        if offset_base & UNIFORM != 0 {
            return self.runs.prefetch(base);
        }
        let k = self.offset_of(offset_base, i, j);
        match stage {
            PrefetchStage::Index => self.offsets.prefetch(k),
            PrefetchStage::Data => self.runs.prefetch(base + self.offsets[k] as usize),
        }
    }

    fn size_bytes(&self) -> usize {
        self.tiles.len() * 8 + self.offsets.len() * 2 + self.runs.len() * 4
    }
}

/// The occupied runs of a packed column.
fn column_runs(column: &[u64], d: u32) -> Vec<[u16; 2]> {
    let mut runs = Vec::new();
    let mut s = 0;
    while let Some(start) = next_bit(column, s, d, true) {
        let end = next_bit(column, start, d, false).unwrap_or(d);
        runs.push([start as u16, (end - 1) as u16]);
        s = end;
    }
    runs
}

/// First slice ≥ `from` (below `d`) whose bit equals `set`.
fn next_bit(column: &[u64], from: u32, d: u32, set: bool) -> Option<u32> {
    if from >= d {
        return None;
    }
    let pick = |w: u64| if set { w } else { !w };
    let mut w = (from / 64) as usize;
    let mut word = pick(column[w]) & (u64::MAX << (from % 64));
    loop {
        if word != 0 {
            let s = w as u32 * 64 + word.trailing_zeros();
            return (s < d).then_some(s);
        }
        w += 1;
        if w >= column.len() {
            return None;
        }
        word = pick(column[w]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One uniform 1 × 1 tile holding `runs`, over 127 slices.
    fn one_column(runs: Vec<[u16; 2]>) -> RunTiles {
        let slices = 127;
        let tiles = vec![[0, UNIFORM], [runs.len() as u32, 0]];
        RunTiles::assemble(
            [1, 1, slices, tile_side(slices)],
            ArcSlice::from_vec(tiles),
            ArcSlice::from_vec(Vec::new()),
            ArcSlice::from_vec(runs),
        )
    }

    #[test]
    fn validation_finds_a_run_outside_the_slices_in_any_block() {
        assert_eq!(one_column(vec![[0, 126]; 10_000]).validate(), Ok(()));
        for (at, bad) in [
            (0, [5, 3]),
            (4_095, [0, 127]),
            (4_096, [9, 2]),
            (9_999, [200, 300]),
        ] {
            let mut runs = vec![[0, 126]; 10_000];
            runs[at] = bad;
            let error = one_column(runs).validate().unwrap_err().to_string();
            assert!(error.contains(&format!("{bad:?}")), "run {at}: {error}");
        }
    }
}
