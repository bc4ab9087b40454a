//! Run lists: each column's occupied slices as sorted runs, in pixel tiles.
//!
//! The design for speed: a query reads one tile base, two pixel offsets
//! (usually one cache line) and then the pixel's runs, typically one more
//! cache line — two or three dependent loads, where the depth tree chases up
//! to m quadtree paths. Size stays small because conservative slicing of
//! surfaces yields few, short runs per column.
//!
//! Layout (all flat arrays, pointer-free):
//! * `runs`: `(first, last)` slice pairs as u16, each column's runs sorted
//!   and disjoint, columns in row-major pixel order;
//! * `offsets`: per pixel, the index of its first run relative to its tile's
//!   base, as u16; a pixel's runs end where the next pixel's begin;
//! * `bases`: per tile of `tile` consecutive pixels, the absolute index of its
//!   first run, as u32, plus one closing entry.
//!
//! `tile` is the largest power of two (at most 64) for which a tile's run
//! offsets fit in u16 whatever the occupancy: a column holds at most
//! ⌈d / 2⌉ runs, so `tile · ⌈d / 2⌉ ≤ 65,536`.

use std::borrow::Cow;

use super::{Columns, clamp_query};
use crate::slice::Occupancy;

/// A frame's columns as run lists.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunList<'a> {
    nu: u32,
    nv: u32,
    slices: u32,
    tile: u32,
    bases: Cow<'a, [u32]>,
    offsets: Cow<'a, [u16]>,
    runs: Cow<'a, [[u16; 2]]>,
}

/// Pixels per tile for `slices` slices.
pub fn tile_pixels(slices: u32) -> u32 {
    let max_runs = slices.div_ceil(2).max(1);
    let fit = 65_536 / max_runs;
    (1u32 << fit.max(1).ilog2()).min(64)
}

impl RunList<'static> {
    pub fn build(grid: &Occupancy) -> Self {
        let (nu, nv, d) = (grid.nu(), grid.nv(), grid.slices());
        let tile = tile_pixels(d);
        let pixels = nu as usize * nv as usize;
        let mut bases = Vec::with_capacity(pixels.div_ceil(tile as usize) + 1);
        let mut offsets = Vec::with_capacity(pixels);
        let mut runs = Vec::new();
        for p in 0..pixels {
            if p % tile as usize == 0 {
                bases.push(runs.len() as u32);
            }
            offsets.push((runs.len() - *bases.last().unwrap_or(&0) as usize) as u16);
            let (i, j) = ((p % nu as usize) as u32, (p / nu as usize) as u32);
            push_runs(grid.column(i, j), d, &mut runs);
        }
        bases.push(runs.len() as u32);
        Self {
            nu,
            nv,
            slices: d,
            tile,
            bases: Cow::Owned(bases),
            offsets: Cow::Owned(offsets),
            runs: Cow::Owned(runs),
        }
    }
}

impl<'a> RunList<'a> {
    /// Reassemble from stored parts (the caller validates them).
    pub fn from_parts(
        (nu, nv, slices, tile): (u32, u32, u32, u32),
        bases: Cow<'a, [u32]>,
        offsets: Cow<'a, [u16]>,
        runs: Cow<'a, [[u16; 2]]>,
    ) -> Self {
        Self {
            nu,
            nv,
            slices,
            tile,
            bases,
            offsets,
            runs,
        }
    }

    pub fn tile(&self) -> u32 {
        self.tile
    }

    pub fn bases(&self) -> &[u32] {
        &self.bases
    }

    pub fn offsets(&self) -> &[u16] {
        &self.offsets
    }

    pub fn runs(&self) -> &[[u16; 2]] {
        &self.runs
    }

    /// The runs of pixel p.
    #[inline]
    fn column(&self, p: usize) -> &[[u16; 2]] {
        let tile = self.tile as usize;
        let base = self.bases[p / tile] as usize;
        let start = base + self.offsets[p] as usize;
        let end = if (p + 1) % tile != 0 && p + 1 < self.offsets.len() {
            base + self.offsets[p + 1] as usize
        } else {
            self.bases[p / tile + 1] as usize
        };
        &self.runs[start..end]
    }
}

impl Columns for RunList<'_> {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        let Some((s1, s2)) = clamp_query(self.nu, self.nv, self.slices, i, j, s1, s2) else {
            return false;
        };
        let p = j as usize * self.nu as usize + i as usize;
        // The first run ending at or after s1 decides.
        self.column(p)
            .iter()
            .find(|r| u32::from(r[1]) >= s1)
            .is_some_and(|r| u32::from(r[0]) <= s2)
    }

    fn size_bytes(&self) -> usize {
        self.bases.len() * 4 + self.offsets.len() * 2 + self.runs.len() * 4
    }
}

/// Append the occupied runs of a packed column.
fn push_runs(column: &[u64], d: u32, runs: &mut Vec<[u16; 2]>) {
    let mut s = 0;
    while s < d {
        let Some(start) = next_bit(column, s, d, true) else {
            return;
        };
        let end = next_bit(column, start, d, false).unwrap_or(d);
        runs.push([start as u16, (end - 1) as u16]);
        s = end;
    }
}

/// First slice ≥ `from` (below `d`) whose bit equals `set`.
fn next_bit(column: &[u64], from: u32, d: u32, set: bool) -> Option<u32> {
    let mut w = (from / 64) as usize;
    let mut word = if set { column[w] } else { !column[w] } & (u64::MAX << (from % 64));
    loop {
        if word != 0 {
            let s = w as u32 * 64 + word.trailing_zeros();
            return (s < d).then_some(s);
        }
        w += 1;
        if w >= column.len() {
            return None;
        }
        word = if set { column[w] } else { !column[w] };
    }
}
