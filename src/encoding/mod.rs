//! Encodings of a frame's columns behind one interface.
//!
//! Every encoding answers the one question a segment query asks of a column:
//! is any voxel in slices `[s1, s2]` of pixel (i, j) occupied? The dense
//! [`Occupancy`] grid of the slicer is the baseline encoding ("bit columns").

use crate::slice::Occupancy;

/// The column question every encoding of a frame answers.
pub trait Columns: Send + Sync {
    /// Is any slice in `s1..=s2` of pixel (i, j) occupied?
    /// Callers pass a pixel inside the frame and `s1 <= s2 < slices`.
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool;

    /// Bytes the encoding occupies.
    fn size_bytes(&self) -> usize;
}

impl Columns for Occupancy {
    #[inline]
    fn occluded(&self, i: u32, j: u32, s1: u32, s2: u32) -> bool {
        self.any_in(i, j, s1, s2)
    }

    fn size_bytes(&self) -> usize {
        Occupancy::size_bytes(self)
    }
}
