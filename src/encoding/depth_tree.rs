//! The paper's depth tree (section 4): a column as an in-order balanced
//! binary tree with values pulled toward the root, one quadtree-compressed
//! depth image per tree node.
//!
//! **Tree.** Slices are numbered x = 1..d (slice s is x = s + 1), d = 2^m − 1.
//! Node x sits at level h(x) = trailing zeros of x; the root is 2^(m−1); the
//! children of x are x ∓ 2^(h(x)−1); the subtree of x spans
//! [x − 2^h(x) + 1, x + 2^h(x) − 1].
//!
//! **Pull.** Initially v(x) = x where voxel x is occupied, else 0. Starting at
//! the root and going down, an empty entry takes the smallest value of its
//! right subtree, which leaves that entry empty in turn. A value thus only
//! moves up, to an empty entry of a higher level, from a right subtree —
//! section 4.1's rule. Invariant after the pull, for every node x:
//!
//! > v(x) = min { p ∈ [x, hi(x)] : p occupied, p not held by an ancestor of x },
//! > or 0 when that set is empty,
//!
//! so every occupied voxel is held exactly once, by itself or an ancestor
//! (no duplicates), and v(x) is "the first occluder at or right of x" that
//! the classify of Figure 5 reads as C(tree).
//!
//! **Depth images.** For each node x, the n_u × n_v image of v(x) over all
//! pixels, compressed by a region quadtree ([`super::quadtree`]). Low levels
//! are mostly zero after the pull, which is what makes them compress.
//!
//! **Classify** is Figure 5 as a loop: at most m steps, each one quadtree
//! lookup (O(log n)).

use super::codec::{Codec, DataCorruption, FrameShape, SectionKind, Sections};
use super::quadtree::{QuadForest, QuadForestBuilder, levels_for};
use super::{Columns, clamp_query};
use crate::slice::Occupancy;

/// A frame's columns as a depth tree of quadtree depth images.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DepthTree {
    nu: u32,
    nv: u32,
    slices: u32,
    /// Image x − 1 is the depth image of tree node x.
    images: QuadForest,
}

impl Codec for DepthTree {
    const SECTIONS: &'static [SectionKind] = &QuadForest::SECTIONS;

    /// Pull every column and compress the depth images.
    fn build(grid: &Occupancy) -> Self {
        let (nu, nv, d) = (grid.nu(), grid.nv(), grid.slices());
        // Sparse pulled values, bucketed by tree node: (pixel, value).
        let mut by_node: Vec<Vec<(u32, u16)>> = vec![Vec::new(); d as usize];
        let mut values = vec![0u16; d as usize + 1];
        for j in 0..nv {
            for i in 0..nu {
                let column = grid.column(i, j);
                if column.iter().all(|&w| w == 0) {
                    continue;
                }
                pull(column, d, &mut values);
                let pixel = j * nu + i;
                for (x, &v) in values.iter().enumerate().skip(1).filter(|(_, v)| **v != 0) {
                    by_node[x - 1].push((pixel, v));
                }
            }
        }
        let mut builder = QuadForestBuilder::new(nu, nv);
        let mut image = vec![0u16; nu as usize * nv as usize];
        for entries in &by_node {
            entries.iter().for_each(|&(p, v)| image[p as usize] = v);
            builder.push(&image);
            entries.iter().for_each(|&(p, _)| image[p as usize] = 0);
        }
        Self {
            nu,
            nv,
            slices: d,
            images: builder.finish(),
        }
    }

    /// The quadtree depth, which the frame's size fixes.
    fn param(&self) -> u32 {
        self.images.levels()
    }

    fn write(&self) -> Vec<&[u8]> {
        self.images.write()
    }

    fn read(shape: FrameShape, sections: &Sections<'_>) -> Result<Self, DataCorruption> {
        Ok(Self {
            nu: shape.nu,
            nv: shape.nv,
            slices: shape.slices,
            images: QuadForest::read(shape.param, sections)?,
        })
    }

    /// One image per slice, the padded side of the frame, and a sound node array.
    fn validate(&self) -> Result<(), DataCorruption> {
        if self.images.roots().len() != self.slices as usize {
            let what = format!(
                "{} depth images for {} slices",
                self.images.roots().len(),
                self.slices
            );
            return Err(DataCorruption::new(SectionKind::QuadRoots, what));
        }
        if self.images.levels() != levels_for(self.nu, self.nv) {
            let what = format!(
                "quadtree depth {} for a {} × {} image",
                self.images.levels(),
                self.nu,
                self.nv
            );
            return Err(DataCorruption::new(SectionKind::Frame, what));
        }
        self.images.validate()
    }
}

impl DepthTree {
    /// The quadtree depth images.
    pub fn images(&self) -> &QuadForest {
        &self.images
    }

    /// C(x) of pixel (i, j): the pulled value of tree node x.
    #[inline]
    fn value(&self, x: u32, i: u32, j: u32) -> u32 {
        u32::from(self.images.get(x as usize - 1, i, j))
    }

    /// Figure 5 for tree positions d1 ≤ d2 in 1..=d; returns (occluded, steps).
    pub fn classify(&self, i: u32, j: u32, d1: u32, d2: u32) -> (bool, u32) {
        let mut x = self.slices.div_ceil(2);
        let mut half = x / 2;
        let mut steps = 0;
        loop {
            steps += 1;
            let go = if d2 < x {
                Step::Left
            } else {
                let c = self.value(x, i, j);
                if c == 0 || d2 < c {
                    if d1 < x {
                        Step::Left
                    } else {
                        return (false, steps);
                    }
                } else if d1 > c {
                    Step::Right
                } else {
                    return (true, steps);
                }
            };
            if half == 0 {
                return (false, steps); // a leaf's children are empty
            }
            x = if go == Step::Left { x - half } else { x + half };
            half /= 2;
        }
    }
}

#[derive(PartialEq)]
enum Step {
    Left,
    Right,
}

impl Columns for DepthTree {
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        clamp_query(self.nu, self.nv, self.slices, i, j, s1, s2)
            .is_some_and(|(s1, s2)| self.classify(i, j, s1 + 1, s2 + 1).0)
    }

    fn size_bytes(&self) -> usize {
        self.images.size_bytes()
    }
}

/// The pull of one packed column into `values[1..=d]` (index 0 unused).
pub fn pull(column: &[u64], d: u32, values: &mut [u16]) {
    values.fill(0);
    let mut remaining = column.to_vec();
    pull_subtree(&mut remaining, d.div_ceil(2), values);
}

/// Top-down: node x takes the first remaining occupied position in
/// [x, hi(x)] (itself if still there), then its children do the same.
fn pull_subtree(remaining: &mut [u64], x: u32, values: &mut [u16]) {
    let half = 1u32 << x.trailing_zeros();
    let (lo, hi) = (x - half + 1, x + half - 1);
    if first_set(remaining, lo, hi).is_none() {
        return; // an empty subtree stays all zero
    }
    if let Some(p) = first_set(remaining, x, hi) {
        values[x as usize] = p as u16;
        let bit = p - 1;
        remaining[(bit / 64) as usize] &= !(1u64 << (bit % 64));
    }
    if half > 1 {
        pull_subtree(remaining, x - half / 2, values);
        pull_subtree(remaining, x + half / 2, values);
    }
}

/// First set tree position in [lo, hi] (positions are bit index + 1).
fn first_set(bits: &[u64], lo: u32, hi: u32) -> Option<u32> {
    let (a, b) = (lo - 1, hi - 1);
    for w in (a / 64)..=(b / 64) {
        let mut word = bits[w as usize];
        if w == a / 64 {
            word &= u64::MAX << (a % 64);
        }
        if w == b / 64 {
            word &= u64::MAX >> (63 - b % 64);
        }
        if word != 0 {
            return Some(w * 64 + word.trailing_zeros() + 1);
        }
    }
    None
}
