//! Bit columns, the baseline: the dense grid itself, ⌈d/64⌉ u64 words per
//! pixel; a query is a masked test of one to a few words.

use super::bytes::ArcSlice;
use super::codec::{Codec, DataCorruption, FrameShape, SectionKind, Sections};
use super::{Columns, clamp_query};
use crate::slice::{Occupancy, any_in_column};

/// A frame's columns as packed bits, column (i, j) at word (j·n_u + i)·⌈d/64⌉.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BitColumns {
    nu: u32,
    nv: u32,
    slices: u32,
    words: ArcSlice<u64>,
}

impl BitColumns {
    /// The packed words: [`Occupancy`](crate::slice::Occupancy)'s layout.
    pub fn words(&self) -> &[u64] {
        &self.words
    }
}

impl Codec for BitColumns {
    const SECTIONS: &'static [SectionKind] = &[SectionKind::BitWords];

    fn build(grid: &Occupancy) -> Self {
        Self {
            nu: grid.nu(),
            nv: grid.nv(),
            slices: grid.slices(),
            words: ArcSlice::from_vec(grid.words().to_vec()),
        }
    }

    fn param(&self) -> u32 {
        0
    }

    fn write(&self) -> Vec<&[u8]> {
        vec![bytemuck::cast_slice(&self.words)]
    }

    fn read(shape: FrameShape, sections: &Sections<'_>) -> Result<Self, DataCorruption> {
        Ok(Self {
            nu: shape.nu,
            nv: shape.nv,
            slices: shape.slices,
            words: sections.array(SectionKind::BitWords)?,
        })
    }

    /// Exactly one column per pixel.
    fn validate(&self) -> Result<(), DataCorruption> {
        let expected = self.nu as usize * self.nv as usize * self.slices.div_ceil(64) as usize;
        if self.words.len() != expected {
            let what = format!("{} words where {expected} are needed", self.words.len());
            return Err(DataCorruption::new(SectionKind::BitWords, what));
        }
        Ok(())
    }
}

impl Columns for BitColumns {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        let Some((s1, s2)) = clamp_query(self.nu, self.nv, self.slices, i, j, s1, s2) else {
            return false;
        };
        let per = self.slices.div_ceil(64) as usize;
        let start = (j as usize * self.nu as usize + i as usize) * per;
        any_in_column(&self.words[start..start + per], s1, s2)
    }

    fn size_bytes(&self) -> usize {
        self.words.len() * 8
    }
}
