//! Region quadtrees over images of u16 values, many images in one flat array.
//!
//! An image of n_u × n_v pixels is padded with zeros to the next power-of-two
//! square S × S (S = 2^k ≥ max(n_u, n_v)); padding is zero, the value that
//! already dominates depth images, so it costs at most a few extra leaves.
//! A node is one `u32`: a leaf has the top bit set and its value in the low
//! 16 bits; an internal node holds the index of its first child, the four
//! children (quadrant `(y bit) << 1 | (x bit)`) stored consecutively. Nodes are
//! laid out breadth-first per image, so no pointer is stored and the array can
//! be read in place from a memory map. A lookup reads at most k + 1 nodes.

use super::bytes::ArcSlice;
use super::codec::{DataCorruption, SectionKind, Sections};

/// Top bit of a node: set on leaves.
const LEAF: u32 = 1 << 31;

/// Many quadtree images sharing one node array.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QuadForest {
    /// log2 of the padded side S.
    levels: u32,
    /// Root node index of each image.
    roots: ArcSlice<u32>,
    nodes: ArcSlice<u32>,
}

impl QuadForest {
    /// The forest's sections: roots, then nodes.
    pub const SECTIONS: [SectionKind; 2] = [SectionKind::QuadRoots, SectionKind::QuadNodes];

    /// The bytes of [`Self::SECTIONS`].
    pub fn write(&self) -> Vec<&[u8]> {
        vec![
            bytemuck::cast_slice(&self.roots),
            bytemuck::cast_slice(&self.nodes),
        ]
    }

    /// Reassemble from stored sections (checked by [`QuadForest::validate`] by the caller).
    pub fn read(levels: u32, sections: &Sections<'_>) -> Result<Self, DataCorruption> {
        Ok(Self {
            levels,
            roots: sections.array(SectionKind::QuadRoots)?,
            nodes: sections.array(SectionKind::QuadNodes)?,
        })
    }

    /// Levels of every image's tree.
    pub fn levels(&self) -> u32 {
        self.levels
    }

    /// Root node index of each image.
    pub fn roots(&self) -> &[u32] {
        &self.roots
    }

    /// The nodes of every image, shared.
    pub fn nodes(&self) -> &[u32] {
        &self.nodes
    }

    /// Bytes of the node and root arrays.
    pub fn size_bytes(&self) -> usize {
        (self.roots.len() + self.nodes.len()) * 4
    }

    /// Value of pixel (i, j) of image `image`; pixels are inside the padded square.
    #[inline]
    pub fn get(&self, image: usize, i: u32, j: u32) -> u16 {
        let mut index = self.roots[image] as usize;
        let mut level = self.levels;
        loop {
            let node = self.nodes[index];
            if node & LEAF != 0 {
                return node as u16;
            }
            level -= 1;
            let quadrant = ((j >> level) & 1) << 1 | ((i >> level) & 1);
            index = node as usize + quadrant as usize;
        }
    }

    /// Check that every child index stays inside the array and lies after its
    /// parent, and that no path is longer than `levels` steps, so that
    /// [`get`](Self::get) cannot loop, read out of bounds or shift too far.
    /// One pass in index order: parents precede their children.
    pub fn validate(&self) -> Result<(), DataCorruption> {
        let n = self.nodes.len();
        let unreached = u8::MAX;
        let mut depth = vec![unreached; n];
        for (image, &root) in self.roots.iter().enumerate() {
            let slot = depth.get_mut(root as usize).ok_or_else(|| {
                let what = format!("image {image}: root {root} outside the {n} nodes");
                DataCorruption::new(SectionKind::QuadRoots, what)
            })?;
            *slot = 0;
        }
        for index in 0..n {
            let (node, level) = (self.nodes[index], depth[index]);
            if level == unreached || node & LEAF != 0 {
                continue;
            }
            let first = node as usize;
            if u32::from(level) >= self.levels || first <= index || first + 4 > n {
                let what = format!("node {index} (depth {level}) has children at {first}");
                return Err(DataCorruption::new(SectionKind::QuadNodes, what));
            }
            for child in &mut depth[first..first + 4] {
                *child = if *child == unreached {
                    level + 1
                } else {
                    (*child).max(level + 1)
                };
            }
        }
        Ok(())
    }
}

/// log2 of the padded side of an n_u × n_v image.
pub fn levels_for(nu: u32, nv: u32) -> u32 {
    nu.max(nv).max(1).next_power_of_two().trailing_zeros()
}

/// Builds a [`QuadForest`] image by image.
pub struct QuadForestBuilder {
    nu: u32,
    nv: u32,
    levels: u32,
    roots: Vec<u32>,
    nodes: Vec<u32>,
    /// Per level, the uniform value of each block, or `MIXED`.
    pyramid: Vec<Vec<u32>>,
}

/// Marks a block whose pixels are not all equal.
const MIXED: u32 = u32::MAX;

impl QuadForestBuilder {
    /// An empty builder for an `nu` × `nv` image.
    pub fn new(nu: u32, nv: u32) -> Self {
        let levels = levels_for(nu, nv);
        Self {
            nu,
            nv,
            levels,
            roots: Vec::new(),
            nodes: Vec::new(),
            pyramid: Vec::new(),
        }
    }

    /// Add one image given as n_u × n_v values, row after row.
    pub fn push(&mut self, image: &[u16]) {
        debug_assert_eq!(image.len(), self.nu as usize * self.nv as usize);
        self.build_pyramid(image);
        self.roots.push(self.nodes.len() as u32);
        self.emit_breadth_first();
    }

    /// The forest of every image pushed.
    pub fn finish(self) -> QuadForest {
        QuadForest {
            levels: self.levels,
            roots: ArcSlice::from_vec(self.roots),
            nodes: ArcSlice::from_vec(self.nodes),
        }
    }

    /// Level 0 holds the padded pixels; level l + 1 merges 2 × 2 blocks of level l.
    fn build_pyramid(&mut self, image: &[u16]) {
        let side = 1usize << self.levels;
        let mut base = vec![0u32; side * side];
        for (j, row) in image.chunks_exact(self.nu as usize).enumerate() {
            for (i, &value) in row.iter().enumerate() {
                base[j * side + i] = u32::from(value);
            }
        }
        self.pyramid.clear();
        self.pyramid.push(base);
        for level in 0..self.levels as usize {
            let below = &self.pyramid[level];
            let side_below = side >> level;
            let side_here = side_below / 2;
            let mut here = vec![MIXED; side_here * side_here];
            for (k, block) in here.iter_mut().enumerate() {
                let (x, y) = (2 * (k % side_here), 2 * (k / side_here));
                let a = below[y * side_below + x];
                let same = [(1, 0), (0, 1), (1, 1)]
                    .iter()
                    .all(|&(dx, dy)| below[(y + dy) * side_below + x + dx] == a);
                if same {
                    *block = a;
                }
            }
            self.pyramid.push(here);
        }
    }

    /// Write the nodes of the current pyramid breadth-first from the root.
    fn emit_breadth_first(&mut self) {
        let mut frontier = vec![(self.levels as usize, 0usize, 0usize)];
        while !frontier.is_empty() {
            let first_child = self.nodes.len() + frontier.len();
            let mut next = Vec::new();
            for (level, x, y) in frontier {
                let side = 1usize << (self.levels as usize - level);
                let value = self.pyramid[level][y * side + x];
                if value != MIXED {
                    self.nodes.push(LEAF | value);
                    continue;
                }
                self.nodes.push((first_child + next.len()) as u32);
                for quadrant in 0..4 {
                    next.push((level - 1, 2 * x + (quadrant & 1), 2 * y + (quadrant >> 1)));
                }
            }
            frontier = next;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_images_are_one_leaf() {
        let mut b = QuadForestBuilder::new(5, 3);
        b.push(&[0; 15]);
        b.push(&[7; 15]);
        let f = b.finish();
        assert_eq!(f.roots(), &[0, 1], "the zero image is one leaf");
        assert_eq!(f.get(0, 4, 2), 0);
        assert_eq!(f.get(1, 4, 2), 7);
        assert_eq!(f.get(1, 6, 2), 0, "padding is zero");
        f.validate().unwrap();
    }
}
