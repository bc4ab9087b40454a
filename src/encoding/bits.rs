//! Bit columns, the baseline: the dense grid itself, ⌈d/64⌉ u64 words per
//! pixel; a query is a masked test of one to a few words.

use std::borrow::Cow;

use super::{Columns, clamp_query};
use crate::slice::{Occupancy, any_in_column};

/// A frame's columns as packed bits, column (i, j) at word (j·n_u + i)·⌈d/64⌉.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BitColumns<'a> {
    nu: u32,
    nv: u32,
    slices: u32,
    words: Cow<'a, [u64]>,
}

impl BitColumns<'static> {
    pub fn build(grid: &Occupancy) -> Self {
        Self::from_parts(
            grid.nu(),
            grid.nv(),
            grid.slices(),
            Cow::Owned(grid.words().to_vec()),
        )
    }
}

impl<'a> BitColumns<'a> {
    /// Reassemble from stored parts; `words` must hold n_u · n_v · ⌈d/64⌉ words.
    pub fn from_parts(nu: u32, nv: u32, slices: u32, words: Cow<'a, [u64]>) -> Self {
        Self {
            nu,
            nv,
            slices,
            words,
        }
    }

    pub fn words(&self) -> &[u64] {
        &self.words
    }

    /// Check that stored parts hold exactly one column per pixel.
    pub fn validate(&self) -> Result<(), String> {
        let expected = self.nu as usize * self.nv as usize * self.slices.div_ceil(64) as usize;
        if self.words.len() != expected {
            return Err(format!(
                "{} words where {expected} are needed",
                self.words.len()
            ));
        }
        Ok(())
    }
}

impl Columns for BitColumns<'_> {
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
