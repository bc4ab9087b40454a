//! Slicing: the occupancy bit of every voxel of a frame.
//!
//! The reference rule is conservative: a voxel is occupied when a triangle
//! meets its closed box, so thin and edge-on geometry is never lost.
//! [`cpu`] computes it per pixel column, every box grown by a rounding
//! allowance so a point computed on a boundary keeps every voxel around it
//! (see there); [`overlap`] is an independent separating-axis triangle–box
//! test that the tests hold it to. [`opaque`] is the other side: the voxels
//! that every line of a direction's cone crossing them provably hits, over
//! one slab or a stretch of several.

pub mod cpu;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod opaque;
pub mod overlap;

pub use opaque::{Topology, opaque_layers, opaque_slabs, opaque_stretches};

/// Where frames are sliced.
#[derive(Clone, Default)]
pub enum Slicer {
    /// The CPU slicer (rayon), both rules.
    #[default]
    Cpu,
    /// The wgpu slicer, conservative rule only (bit-exact with the CPU's).
    #[cfg(feature = "gpu")]
    Gpu(std::sync::Arc<gpu::GpuSlicer>),
}

impl Slicer {
    /// Slice a batch of frames under `rule`; the GPU refuses the sampled rule.
    pub fn slice_frames(
        &self,
        scene: &crate::scene::Scene,
        frames: &[crate::frame::Frame],
        rule: SliceRule,
    ) -> Result<Vec<Occupancy>, SliceError> {
        use rayon::prelude::*;
        match self {
            Self::Cpu => Ok(frames
                .par_iter()
                .map(|f| cpu::slice_with(scene, f, rule))
                .collect()),
            #[cfg(feature = "gpu")]
            Self::Gpu(_) if rule != SliceRule::Conservative => Err(SliceError::GpuRule(rule)),
            #[cfg(feature = "gpu")]
            Self::Gpu(gpu) => Ok(gpu.slice_frames(scene, frames)?),
        }
    }

    /// Which slicer this is, and on which adapter.
    pub fn describe(&self) -> String {
        match self {
            Self::Cpu => "cpu (rayon)".into(),
            #[cfg(feature = "gpu")]
            Self::Gpu(gpu) => {
                let info = gpu.adapter_info();
                format!(
                    "gpu ({}, {:?}, {:?})",
                    info.name, info.backend, info.device_type
                )
            }
        }
    }
}

/// Why frames could not be sliced.
#[derive(Debug, thiserror::Error)]
pub enum SliceError {
    /// The GPU slicer was asked for a rule it does not implement.
    #[error("the GPU slicer implements the conservative rule only, not {0:?}")]
    GpuRule(SliceRule),
    /// The GPU failed.
    #[cfg(feature = "gpu")]
    #[error(transparent)]
    Gpu(#[from] gpu::GpuError),
}

/// Which voxels a triangle occupies.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum SliceRule {
    /// Every voxel the triangle meets (the reference): thin and edge-on
    /// geometry never vanishes, so no shadow ray leaks, but a crown of
    /// needles thinner than a voxel becomes solid.
    Conservative,
    /// The paper's rasterization: a voxel is occupied when the triangle
    /// crosses its pixel's centre line within its slice. Thin geometry is
    /// kept in proportion to its coverage, so pencil averages are nearly
    /// unbiased, but single segments can pass through thin geometry. The
    /// default: on foliage it halves the segment error and cuts the pencil
    /// error tenfold (README, "Slicing rules").
    #[default]
    Sampled,
}

impl SliceRule {
    /// The rule's code in an archive header.
    pub fn code(self) -> u32 {
        match self {
            Self::Conservative => 0,
            Self::Sampled => 1,
        }
    }

    /// The rule with archive code `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Conservative, Self::Sampled]
            .into_iter()
            .find(|r| r.code() == code)
    }
}

/// The occupancy grid of one frame: each column's d bits packed in u64 words.
///
/// Column (i, j) starts at word `(j · nu + i) · words_per_column`; slice s is
/// bit `s % 64` of the column's word `s / 64`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Occupancy {
    nu: u32,
    nv: u32,
    slices: u32,
    words_per_column: usize,
    words: Vec<u64>,
}

impl Occupancy {
    /// An empty grid.
    pub fn new(nu: u32, nv: u32, slices: u32) -> Self {
        let words_per_column = slices.div_ceil(64) as usize;
        Self {
            nu,
            nv,
            slices,
            words_per_column,
            words: vec![0; nu as usize * nv as usize * words_per_column],
        }
    }

    /// A grid from packed words, n_u · n_v · ⌈d/64⌉ of them; `None` if the count is wrong.
    pub fn from_words(nu: u32, nv: u32, slices: u32, words: Vec<u64>) -> Option<Self> {
        let mut grid = Self::new(nu, nv, slices);
        (words.len() == grid.words.len()).then(|| {
            grid.words = words;
            grid
        })
    }

    /// Mark voxel (i, j, s) occupied.
    pub fn set(&mut self, i: u32, j: u32, s: u32) {
        let start = self.column_start(i, j);
        set_range(&mut self.words[start..start + self.words_per_column], s, s);
    }

    /// Pixels along u.
    pub fn nu(&self) -> u32 {
        self.nu
    }

    /// Pixels along v.
    pub fn nv(&self) -> u32 {
        self.nv
    }

    /// Slices per column.
    pub fn slices(&self) -> u32 {
        self.slices
    }

    /// Words per column.
    pub fn words_per_column(&self) -> usize {
        self.words_per_column
    }

    /// The packed words of every column, column after column.
    pub fn words(&self) -> &[u64] {
        &self.words
    }

    /// The packed bits of column (i, j).
    pub fn column(&self, i: u32, j: u32) -> &[u64] {
        let start = self.column_start(i, j);
        &self.words[start..start + self.words_per_column]
    }

    /// Is voxel (i, j, s) occupied?
    pub fn get(&self, i: u32, j: u32, s: u32) -> bool {
        let column = self.column(i, j);
        column[(s / 64) as usize] >> (s % 64) & 1 == 1
    }

    /// Is any slice in `s1..=s2` of column (i, j) occupied? Callers pass
    /// `s1 <= s2 < slices` and a pixel inside the grid.
    #[inline]
    pub fn any_in(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        any_in_column(self.column(i, j), s1, s2)
    }

    /// Number of occupied voxels.
    pub fn count_occupied(&self) -> u64 {
        self.words.iter().map(|w| u64::from(w.count_ones())).sum()
    }

    /// Heap bytes of the grid: n_u · n_v · ⌈d/64⌉ · 8.
    pub fn size_bytes(&self) -> usize {
        self.words.len() * 8
    }

    fn column_start(&self, i: u32, j: u32) -> usize {
        debug_assert!(i < self.nu && j < self.nv);
        (j as usize * self.nu as usize + i as usize) * self.words_per_column
    }
}

/// Is any bit in `s1..=s2` of a packed column set?
#[inline]
pub fn any_in_column(column: &[u64], s1: u32, s2: u32) -> bool {
    let (w1, w2) = ((s1 / 64) as usize, (s2 / 64) as usize);
    let low = u64::MAX << (s1 % 64);
    let high = u64::MAX >> (63 - s2 % 64);
    if w1 == w2 {
        return column[w1] & low & high != 0;
    }
    column[w1] & low != 0 || column[w1 + 1..w2].iter().any(|&w| w != 0) || column[w2] & high != 0
}

/// Set bits `s1..=s2` of a packed column.
#[inline]
fn set_range(column: &mut [u64], s1: u32, s2: u32) {
    let (w1, w2) = ((s1 / 64) as usize, (s2 / 64) as usize);
    let low = u64::MAX << (s1 % 64);
    let high = u64::MAX >> (63 - s2 % 64);
    if w1 == w2 {
        column[w1] |= low & high;
        return;
    }
    column[w1] |= low;
    column[w1 + 1..w2].iter_mut().for_each(|w| *w = u64::MAX);
    column[w2] |= high;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_match_a_linear_scan() {
        for slices in [1u32, 63, 64, 65, 127, 200] {
            let mut grid = Occupancy::new(1, 1, slices);
            let words = grid.words_per_column;
            for (a, b) in [(0, 0), (3, 70), (slices - 1, slices - 1), (0, slices - 1)] {
                let (a, b) = (a.min(slices - 1), b.min(slices - 1));
                set_range(&mut grid.words[..words], a, b);
            }
            for s1 in 0..slices {
                for s2 in s1..slices {
                    let scan = (s1..=s2).any(|s| grid.get(0, 0, s));
                    assert_eq!(grid.any_in(0, 0, s1, s2), scan, "d={slices} [{s1}, {s2}]");
                }
            }
        }
    }
}
