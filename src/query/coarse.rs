//! Coarse rays (the paper's §6): a pyramid per direction over the image, so
//! that one look-up answers a whole bundle of the direction's parallel fine
//! rays.
//!
//! A *coarse ray* is a box of a frame: pixels `i0..=i1` × `j0..=j1`, slices
//! `s0..=s1` — the columns of a block of fine rays between two depths. The
//! pyramid answers it with a [`Verdict`]: **free** when no voxel of the box is
//! occupied (every fine ray through it is free), **blocked** when every
//! column of the box holds an occupied voxel within a short *window* of its
//! depths (every fine ray that stays in its column across the window is
//! blocked), else **mixed**. Those are the two certain cases of the fraction
//! of free fine rays (1 and 0); a mixed box is refined by whoever asked
//! ([`pencil::coarse`](super::pencil::coarse) splits its pencil).
//!
//! **Layout.** Depth is kept at *cells* of `cell` slices, at most 64 per
//! column (so a column is one `u64`). Level L holds one block per
//! 2^L × 2^L pixels, from [`FIRST_LEVEL`] up to the level of a single block:
//! the union of its columns' occupied cells, and for each window length of
//! [`WINDOW_CELLS`] the cells x whose window `x..x+w` is occupied in *every*
//! column. A parent is its children's union and intersection. Below the
//! first level, a box's columns are read from the encoding itself
//! ([`Columns::occupied_cells`]). Pixels outside the frame are free.
//!
//! **Exactness.** For a box whose pixels are whole blocks and whose slices
//! are whole cells, *free* is exactly "every fine column is free over those
//! slices" (tested against the columns); otherwise the covering blocks and
//! cells hold the box, so *free* and *blocked* stay true of the box and only
//! *mixed* grows. The pyramids are built in memory from any encoding,
//! the window masks stored only for blocks with some window filled
//! (12 bytes per block and 24 more for those; [`Pyramids::size_bytes`]).

use rayon::prelude::*;

use super::Index;
use crate::encoding::Columns;

/// The finest stored level: blocks of 4 × 4 pixels (finer boxes read the
/// columns, at most 3 × 3 of them).
pub const FIRST_LEVEL: u32 = 2;

/// Window lengths, in cells, of a block's "occupied in every column" masks.
pub const WINDOW_CELLS: [u32; 3] = [1, 2, 4];

/// Most cells per column.
const CELLS: u32 = 64;

/// Boxes at most this many pixels wide read the columns rather than a level.
const FINE: u32 = 3;

/// The same, for boxes next to a surface ([`Pyramid::verdict_near`]).
pub const NEAR_FINE: u32 = 8;

/// One block of a level, or one column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Block {
    /// Cells occupied in some column of the block.
    occupied: u64,
    /// Per window length: cells x with an occupied cell in `x..x+w` of every column.
    filled: [u64; WINDOW_CELLS.len()],
}

impl Block {
    /// The neutral element of [`merge`](Self::merge).
    const NONE: Block = Block {
        occupied: 0,
        filled: [u64::MAX; WINDOW_CELLS.len()],
    };

    /// One column of occupied `cells`.
    fn column(cells: u64) -> Block {
        Block {
            occupied: cells,
            filled: WINDOW_CELLS.map(|w| (0..w).fold(0, |acc, k| acc | cells >> k)),
        }
    }

    fn merge(self, other: Block) -> Block {
        Block {
            occupied: self.occupied | other.occupied,
            filled: std::array::from_fn(|w| self.filled[w] & other.filled[w]),
        }
    }
}

/// One level: blocks of 2^shift pixels on a side, row-major. Stored
/// sparsely: every block's union, and window masks only for the blocks
/// with some window filled (few but behind walls and floors).
#[derive(Clone, Debug)]
struct Level {
    shift: u32,
    blocks_u: u32,
    /// Per block (row-major), its [`Block::occupied`].
    occupied: Vec<u64>,
    /// Per block, its index in `filled`, or [`NO_WINDOWS`].
    windows: Vec<u32>,
    /// The [`Block::filled`] masks that are not all zero.
    filled: Vec<[u64; WINDOW_CELLS.len()]>,
}

/// A block none of whose windows is filled in every column.
const NO_WINDOWS: u32 = u32::MAX;

impl Level {
    /// A level of `blocks_u` blocks per row, row-major.
    fn new(shift: u32, blocks_u: u32, blocks: impl Iterator<Item = Block>) -> Self {
        let (mut occupied, mut windows, mut filled) = (Vec::new(), Vec::new(), Vec::new());
        for block in blocks {
            occupied.push(block.occupied);
            windows.push(match block.filled == [0; WINDOW_CELLS.len()] {
                true => NO_WINDOWS,
                false => {
                    filled.push(block.filled);
                    (filled.len() - 1) as u32
                }
            });
        }
        Self {
            shift,
            blocks_u,
            occupied,
            windows,
            filled,
        }
    }

    fn block(&self, bi: u32, bj: u32) -> Block {
        Block {
            occupied: self.occupied(bi, bj),
            filled: self.filled(bi, bj),
        }
    }

    /// Block (bi, bj)'s [`Block::occupied`], read alone: most verdicts
    /// need nothing else.
    fn occupied(&self, bi: u32, bj: u32) -> u64 {
        self.occupied[(bj * self.blocks_u + bi) as usize]
    }

    /// Block (bi, bj)'s [`Block::filled`].
    fn filled(&self, bi: u32, bj: u32) -> [u64; WINDOW_CELLS.len()] {
        match self.windows[(bj * self.blocks_u + bi) as usize] {
            NO_WINDOWS => [0; WINDOW_CELLS.len()],
            w => self.filled[w as usize],
        }
    }

    /// Whether no block holding pixels `i` × `j` has any of `cells` occupied.
    fn empty_over(&self, i: [u32; 2], j: [u32; 2], cells: u64) -> bool {
        let sh = self.shift;
        let row = (i[0] >> sh) as usize..(i[1] >> sh) as usize + 1;
        (j[0] >> sh..(j[1] >> sh) + 1).all(|bj| {
            let first = (bj * self.blocks_u) as usize;
            let blocks = &self.occupied[first + row.start..first + row.end];
            blocks.iter().fold(0, |any, &b| any | b) & cells == 0
        })
    }

    fn size_bytes(&self) -> usize {
        use std::mem::size_of_val;
        size_of_val(&self.occupied[..])
            + size_of_val(&self.windows[..])
            + size_of_val(&self.filled[..])
    }

    /// The next coarser level.
    fn parent(&self, blocks_v: u32) -> (Level, u32) {
        let (pu, pv) = (self.blocks_u.div_ceil(2), blocks_v.div_ceil(2));
        let child = |bi: u32, bj: u32| {
            if bi < self.blocks_u && bj < blocks_v {
                self.block(bi, bj)
            } else {
                Block::column(0)
            }
        };
        let blocks = (0..pv)
            .flat_map(|bj| (0..pu).map(move |bi| (bi, bj)))
            .map(|(bi, bj)| {
                let [a, b, c, d] = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .map(|(di, dj)| child(2 * bi + di, 2 * bj + dj));
                a.merge(b).merge(c).merge(d)
            });
        (Level::new(self.shift + 1, pu, blocks), pv)
    }
}

/// A box of a frame: pixels `i0..=i1` × `j0..=j1`, slices `s0..=s1`, in the
/// frame's voxel coordinates (possibly reaching outside the frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoarseRay {
    /// Lowest and highest pixel column.
    pub i: [i64; 2],
    /// Lowest and highest pixel row.
    pub j: [i64; 2],
    /// Lowest and highest slice.
    pub s: [i64; 2],
}

/// What a coarse ray's box holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// No voxel of the box is occupied.
    Free,
    /// Every column of the box is occupied within one allowed window.
    Blocked,
    /// Neither is known.
    Mixed,
}

/// One direction's pyramid.
#[derive(Clone, Debug)]
pub struct Pyramid {
    nu: u32,
    nv: u32,
    slices: u32,
    /// Slices per cell.
    cell: u32,
    /// Levels from [`FIRST_LEVEL`] up to a single block.
    levels: Vec<Level>,
}

impl Pyramid {
    /// The pyramid over a frame of `nu` × `nv` pixels and `slices` slices.
    pub fn build<C: Columns>(columns: &C, [nu, nv, slices]: [u32; 3]) -> Self {
        let cell = slices.div_ceil(CELLS).max(1);
        let side = 1u32 << FIRST_LEVEL;
        let (bu, bv) = (nu.div_ceil(side).max(1), nv.div_ceil(side).max(1));
        let pixel = |i: u32, j: u32| match i < nu && j < nv {
            true => Block::column(columns.occupied_cells(i, j, cell)),
            false => Block::column(0),
        };
        let blocks = (0..bv)
            .flat_map(|bj| (0..bu).map(move |bi| (bi, bj)))
            .map(|(bi, bj)| {
                let pixels = (0..side).flat_map(|dj| (0..side).map(move |di| (di, dj)));
                pixels.fold(Block::NONE, |acc, (di, dj)| {
                    acc.merge(pixel(bi * side + di, bj * side + dj))
                })
            });
        let mut levels = vec![Level::new(FIRST_LEVEL, bu, blocks)];
        let mut blocks_v = bv;
        while levels
            .last()
            .is_some_and(|l| l.blocks_u > 1 || blocks_v > 1)
        {
            let (next, v) = levels[levels.len() - 1].parent(blocks_v);
            levels.push(next);
            blocks_v = v;
        }
        Self {
            nu,
            nv,
            slices,
            cell,
            levels,
        }
    }

    /// Slices per depth cell.
    pub fn cell(&self) -> u32 {
        self.cell
    }

    /// Bytes of each level, finest first.
    pub fn level_bytes(&self) -> Vec<usize> {
        self.levels.iter().map(Level::size_bytes).collect()
    }

    /// The verdict on `ray`, reading `columns` (this pyramid's frame's)
    /// for boxes of at most 3 pixels; only windows of at most
    /// `window_slices` slices may prove it blocked.
    pub fn verdict<C: Columns>(&self, columns: &C, ray: &CoarseRay, window_slices: u32) -> Verdict {
        self.judge(
            columns,
            ray,
            window_slices,
            FINE,
            None::<fn(u32, u32) -> [i64; 2]>,
        )
    }

    /// [`verdict`](Self::verdict) for a box next to a surface: each column
    /// (i, j) counts as free when its slices in `counted(i, j)` are (the
    /// others belong to the surface); boxes of up to [`NEAR_FINE`] pixels
    /// read the columns, wider ones are judged by their blocks, which cannot
    /// leave the surface out: free or mixed, never blocked.
    pub fn verdict_near<C: Columns>(
        &self,
        columns: &C,
        ray: &CoarseRay,
        window_slices: u32,
        counted: impl Fn(u32, u32) -> [i64; 2],
    ) -> Verdict {
        // No plain verdict first: a box free over all its slices is free
        // over the counted ones, and [`judge`](Self::judge) finds that in
        // the blocks first; a plain blocked may be the surface's own voxels
        // (at small tolerances it was, with certainty).
        self.judge(columns, ray, window_slices, NEAR_FINE, Some(counted))
    }

    /// The verdict, reading the columns of boxes up to `fine` pixels wide;
    /// with `counted`, only those slices of each column count, and a box
    /// judged by its blocks (which cannot leave slices out) is never blocked.
    fn judge<C: Columns>(
        &self,
        columns: &C,
        ray: &CoarseRay,
        window_slices: u32,
        fine: u32,
        counted: Option<impl Fn(u32, u32) -> [i64; 2]>,
    ) -> Verdict {
        let clamp = |[lo, hi]: [i64; 2], n: u32| {
            let top = i64::from(n) - 1;
            (hi >= 0 && lo <= top).then(|| {
                let inside = lo >= 0 && hi <= top;
                ([lo.max(0) as u32, hi.min(top) as u32], inside)
            })
        };
        let (Some((i, i_in)), Some((j, j_in)), Some((s, _))) = (
            clamp(ray.i, self.nu),
            clamp(ray.j, self.nv),
            clamp(ray.s, self.slices),
        ) else {
            return Verdict::Free;
        };
        let (cells, windows) = self.depth_masks(s, window_slices);
        // A box reaching out of the frame has free columns there.
        let may_block = i_in && j_in && windows.iter().any(|&w| w != 0);
        let (mut free, mut blocked) = (true, may_block);
        let blocks = |filled: &[u64; WINDOW_CELLS.len()]| {
            (0..windows.len()).any(|w| filled[w] & windows[w] != 0)
        };
        let extent = (i[1] - i[0]).max(j[1] - j[0]) + 1;
        if extent <= fine {
            // The finest blocks hold the box's columns: where they are empty
            // over its cells, so is every column, and one read of each block
            // spares a read of each column (most boxes are free).
            if self.levels[0].empty_over(i, j, cells) {
                return Verdict::Free;
            }
            let cell = self.cell;
            'columns: for pj in j[0]..j[1] + 1 {
                for pi in i[0]..i[1] + 1 {
                    let [lo, hi] = counted.as_ref().map_or([0, i64::MAX], |c| c(pi, pj));
                    if blocked {
                        // Only cells wholly counted may block.
                        let occupied =
                            columns.occupied_cells(pi, pj, cell) & cells_within(lo, hi, cell);
                        blocked = blocks(&Block::column(occupied).filled);
                    }
                    let (lo, hi) = (lo.max(i64::from(s[0])), hi.min(i64::from(s[1])));
                    free &= lo > hi || !columns.occluded(pi, pj, lo as u32, hi as u32);
                    if !(free || blocked) {
                        break 'columns;
                    }
                }
            }
        } else {
            let level = self.level_for(extent);
            let sh = level.shift;
            // Blocks with windows are few, so free is settled first, row by
            // row, and the windows are read only where the box is not free.
            free = level.empty_over(i, j, cells);
            blocked &= !free && counted.is_none();
            'blocks: for bj in j[0] >> sh..(j[1] >> sh) + 1 {
                for bi in i[0] >> sh..(i[1] >> sh) + 1 {
                    if !blocked {
                        break 'blocks;
                    }
                    blocked = blocks(&level.filled(bi, bj));
                }
            }
        }
        match (free, blocked) {
            (true, _) => Verdict::Free,
            (false, true) => Verdict::Blocked,
            (false, false) => Verdict::Mixed,
        }
    }

    /// The finest level at which a box `extent` pixels wide spans at most
    /// 5 blocks per axis (a cover at most half again as wide as the box,
    /// so that little beside the box can make it mixed).
    fn level_for(&self, extent: u32) -> &Level {
        let wanted = extent.div_ceil(4).next_power_of_two().trailing_zeros();
        let k = wanted.saturating_sub(FIRST_LEVEL) as usize;
        &self.levels[k.min(self.levels.len() - 1)]
    }

    /// For slices `s0..=s1`: the cells that hold any of them, and per
    /// window length the window starts whose slices lie within them (none
    /// for windows longer than `window_slices`).
    fn depth_masks(&self, [s0, s1]: [u32; 2], window_slices: u32) -> (u64, [u64; 3]) {
        let range = |a: u32, b: u32| match a <= b {
            true => (u64::MAX >> (63 - (b - a))) << a,
            false => 0,
        };
        let c = self.cell;
        let cells = range(s0 / c, (s1 / c).min(CELLS - 1));
        let first = s0.div_ceil(c);
        let ends = ((s1 + 1) / c).min(CELLS); // cells wholly inside end before this one
        let mut windows = [0; WINDOW_CELLS.len()];
        for (mask, w) in windows.iter_mut().zip(WINDOW_CELLS) {
            if w * c <= window_slices && first + w <= ends {
                *mask = range(first, ends - w);
            }
        }
        (cells, windows)
    }
}

/// Where an index's pyramids come from: built already, or built on first
/// use ([`Archive`](crate::archive::Archive)'s), so that answering pencils
/// by samples alone never builds them (tens of megabytes, tenths of a
/// second per scene).
pub trait PyramidSource: Sync {
    /// The pyramids, built now if they are not yet.
    fn pyramids(&self) -> &Pyramids;
}

impl PyramidSource for Pyramids {
    fn pyramids(&self) -> &Pyramids {
        self
    }
}

/// One [`Pyramid`] per direction of an index.
#[derive(Clone, Debug)]
pub struct Pyramids {
    /// Member k's pyramid, over `frames[k]`.
    pub frames: Vec<Pyramid>,
}

impl Pyramids {
    /// Build every direction's pyramid (in parallel on the current rayon pool).
    pub fn build<C: Columns>(index: &Index<C>) -> Self {
        let frames = index
            .frames
            .par_iter()
            .zip(&index.columns)
            .map(|(f, c)| Pyramid::build(c, [f.nu, f.nv, f.slices]))
            .collect();
        Self { frames }
    }

    /// Bytes of all levels of all directions, by level, finest first.
    pub fn level_bytes(&self) -> Vec<usize> {
        let mut total = Vec::new();
        for pyramid in &self.frames {
            for (k, bytes) in pyramid.level_bytes().into_iter().enumerate() {
                if k == total.len() {
                    total.push(0);
                }
                total[k] += bytes;
            }
        }
        total
    }

    /// Bytes of all levels of all directions.
    pub fn size_bytes(&self) -> usize {
        self.level_bytes().iter().sum()
    }
}

/// The depth cells (`cell` slices each, at most 64) whose slices all lie
/// in [lo, hi].
fn cells_within(lo: i64, hi: i64, cell: u32) -> u64 {
    let cell = i64::from(cell);
    let first = (lo.max(0) + cell - 1) / cell; // the first cell starting at or after lo
    let end = (hi.saturating_add(1) / cell).min(64); // cells ending at or before hi
    match first < end {
        true => (u64::MAX >> (64 - (end - first))) << first,
        false => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::{Codec, RunTiles};
    use crate::slice::Occupancy;
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64;

    #[test]
    fn cells_within_keeps_the_cells_wholly_inside() {
        assert_eq!(cells_within(0, i64::MAX, 4), u64::MAX);
        assert_eq!(cells_within(0, 7, 4), 0b11);
        assert_eq!(cells_within(1, 7, 4), 0b10, "cell 0 is cut");
        assert_eq!(cells_within(4, 10, 4), 0b10, "cell 2 is cut");
        assert_eq!(cells_within(5, 6, 4), 0);
        assert_eq!(cells_within(-9, -1, 4), 0);
        assert_eq!(cells_within(-9, 3, 4), 0b1);
    }

    /// Walls, a floor and scattered voxels over 37 × 29 pixels, 127 slices.
    fn grid(seed: u64) -> Occupancy {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut grid = Occupancy::new(37, 29, 127);
        for i in 0..37 {
            for j in 0..29 {
                grid.set(i, j, 100 + (i / 4)); // a tilted floor
                if i < 20 {
                    grid.set(i, j, 30); // a wall over part of the image
                }
                if rng.random_bool(0.05) {
                    grid.set(i, j, rng.random_range(0..127));
                }
            }
        }
        grid
    }

    fn brute(grid: &Occupancy, ray: &CoarseRay) -> (bool, bool) {
        brute_counted(grid, ray, |_, _| [i64::MIN, i64::MAX])
    }

    /// Whether no column of the box has an occupied voxel among its
    /// slices in `counted(i, j)`, and whether every column has one.
    fn brute_counted(
        grid: &Occupancy,
        ray: &CoarseRay,
        counted: impl Fn(u32, u32) -> [i64; 2],
    ) -> (bool, bool) {
        let (mut free, mut all_columns) = (true, true);
        for i in ray.i[0]..=ray.i[1] {
            for j in ray.j[0]..=ray.j[1] {
                let inside = (0..37).contains(&i) && (0..29).contains(&j);
                let [lo, hi] = match inside {
                    true => counted(i as u32, j as u32),
                    false => [1, 0],
                };
                let (lo, hi) = (lo.max(ray.s[0]).max(0), hi.min(ray.s[1]).min(126));
                let hit = lo <= hi && grid.occluded(i as u32, j as u32, lo as u32, hi as u32);
                free &= !hit;
                all_columns &= hit;
            }
        }
        (free, all_columns)
    }

    /// A box of [`grid`]'s frame, or reaching out of it: pixels from
    /// `first_pixel` on, up to `width` wide, slices from `first_slice` on,
    /// up to 60 deep.
    fn random_box(rng: &mut Pcg64, first_pixel: i64, width: i64, first_slice: i64) -> CoarseRay {
        let mut pair = |lo: i64, hi: i64, width: i64| {
            let a = rng.random_range(lo..hi);
            [a, a + rng.random_range(0..width)]
        };
        CoarseRay {
            i: pair(first_pixel, 40, width),
            j: pair(first_pixel, 32, width),
            s: pair(first_slice, 130, 60),
        }
    }

    #[test]
    fn occupied_cells_agree_between_encodings_and_the_default() {
        struct Plain<'a>(&'a Occupancy);
        impl Columns for Plain<'_> {
            fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
                self.0.occluded(i, j, s1, s2)
            }
            fn size_bytes(&self) -> usize {
                0
            }
        }
        let grid = grid(1);
        let runs = RunTiles::build(&grid);
        for cell in [1, 2, 3] {
            for (i, j) in (0..37).flat_map(|i| (0..29).map(move |j| (i, j))) {
                let plain = Plain(&grid).occupied_cells(i, j, cell);
                assert_eq!(
                    plain,
                    runs.occupied_cells(i, j, cell),
                    "({i}, {j}) cell {cell}"
                );
                let want = (0..64u32.min(127u32.div_ceil(cell)))
                    .filter(|&c| {
                        let s2 = ((c + 1) * cell - 1).min(126);
                        grid.occluded(i, j, c * cell, s2)
                    })
                    .fold(0u64, |m, c| m | 1 << c);
                assert_eq!(plain, want, "({i}, {j}) cell {cell}");
            }
        }
    }

    /// Boxes of whole blocks and whole cells: free exactly when every fine
    /// column is free; blocked only when every column is occupied.
    #[test]
    fn aligned_boxes_are_free_exactly_when_every_column_is() {
        let grid = grid(2);
        let runs = RunTiles::build(&grid);
        let pyramid = Pyramid::build(&runs, [37, 29, 127]);
        assert_eq!(pyramid.cell(), 2);
        let mut rng = Pcg64::seed_from_u64(3);
        let (mut free_seen, mut blocked_seen) = (0, 0);
        for _ in 0..20_000 {
            let shift = rng.random_range(FIRST_LEVEL..6);
            let side = 1i64 << shift;
            let (bi, bj) = (
                rng.random_range(0..40 / side),
                rng.random_range(0..32 / side),
            );
            let (c0, c1) = {
                let a = rng.random_range(0..64);
                (a, rng.random_range(a..64))
            };
            let ray = CoarseRay {
                i: [bi * side, bi * side + side - 1],
                j: [bj * side, bj * side + side - 1],
                s: [2 * c0, 2 * c1 + 1],
            };
            let verdict = pyramid.verdict(&runs, &ray, 8);
            let (free, all_columns) = brute(&grid, &ray);
            assert_eq!(verdict == Verdict::Free, free, "{ray:?}");
            if verdict == Verdict::Blocked {
                assert!(all_columns, "{ray:?}");
                blocked_seen += 1;
            }
            free_seen += usize::from(free);
        }
        assert!(
            free_seen > 1000 && blocked_seen > 1000,
            "{free_seen} {blocked_seen}"
        );
    }

    /// Any box, fine or coarse, inside or reaching out of the frame:
    /// free and blocked are never wrong (mixed may be too cautious).
    #[test]
    fn verdicts_hold_for_any_box() {
        let grid = grid(4);
        let runs = RunTiles::build(&grid);
        let pyramid = Pyramid::build(&runs, [37, 29, 127]);
        let mut rng = Pcg64::seed_from_u64(5);
        let mut seen = [0; 3];
        for _ in 0..50_000 {
            let ray = random_box(&mut rng, -5, 20, -10);
            let verdict = pyramid.verdict(&runs, &ray, 6);
            let (free, all_columns) = brute(&grid, &ray);
            match verdict {
                Verdict::Free => assert!(free, "{ray:?}"),
                Verdict::Blocked => assert!(all_columns && !free, "{ray:?}"),
                Verdict::Mixed => {} // the covering blocks may hold more than the box
            }
            seen[verdict as usize] += 1;
        }
        assert!(seen.iter().all(|&n| n > 1000), "{seen:?}");
    }

    /// Next to a surface (here the tilted floor, left out of each column):
    /// free means every counted slice of the box is empty, blocked that
    /// every column holds a counted occupied voxel; and leaving the floor
    /// out frees boxes that reach into it.
    #[test]
    fn near_verdicts_hold_for_the_counted_slices() {
        let grid = grid(7);
        let runs = RunTiles::build(&grid);
        let pyramid = Pyramid::build(&runs, [37, 29, 127]);
        let counted = |i: u32, _j: u32| [0, i64::from(100 + i / 4) - 2];
        let mut rng = Pcg64::seed_from_u64(8);
        let (mut seen, mut freed) = ([0; 3], 0);
        for _ in 0..50_000 {
            let ray = random_box(&mut rng, -3, 12, -5);
            let verdict = pyramid.verdict_near(&runs, &ray, 6, counted);
            let (free, all_columns) = brute_counted(&grid, &ray, counted);
            match verdict {
                Verdict::Free => assert!(free, "{ray:?}"),
                Verdict::Blocked => assert!(all_columns && !free, "{ray:?}"),
                Verdict::Mixed => {}
            }
            freed += usize::from(verdict == Verdict::Free && !brute(&grid, &ray).0);
            seen[verdict as usize] += 1;
        }
        assert!(
            seen.iter().all(|&n| n > 500) && freed > 500,
            "{seen:?} {freed}"
        );
    }

    #[test]
    fn a_parent_is_its_childrens_union_and_intersection() {
        let grid = grid(6);
        let pyramid = Pyramid::build(&RunTiles::build(&grid), [37, 29, 127]);
        let top = pyramid.levels.last().unwrap();
        assert_eq!((top.blocks_u, top.occupied.len()), (1, 1));
        let union = (0..37)
            .flat_map(|i| (0..29).map(move |j| (i, j)))
            .fold(0, |m, (i, j)| m | grid_cells(&grid, i, j));
        assert_eq!(top.block(0, 0).occupied, union);
        // The top block overhangs the frame, so no window is filled everywhere.
        assert_eq!(top.block(0, 0).filled, [0; 3]);
    }

    fn grid_cells(grid: &Occupancy, i: u32, j: u32) -> u64 {
        grid.occupied_cells(i, j, 2)
    }
}
