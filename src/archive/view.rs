//! The archive's only `unsafe` code: mapping the file, and lending its bytes
//! for as long as the map lives.
//!
//! Invariants, relied on by [`super::reader::Archive`]:
//! 1. A [`Mapped`] file is never written through this process: archives are
//!    written to a temporary file and renamed into place, so an open archive's
//!    inode is never modified by qvis. (Another process truncating the file
//!    under us would fault on access, as with every memory-mapped store; the
//!    reader validates lengths at open so a consistent file is never misread.)
//! 2. The bytes lent by [`Mapped::lend`] are only stored in values that the
//!    same owner drops *before* the [`Mapped`] (field order in `Archive`), and
//!    the owner hands them out only through references bounded by its own
//!    lifetime. So no borrowed byte outlives the mapping.

use std::fs::File;
use std::io;

use memmap2::Mmap;

/// A read-only memory map of a whole file.
pub struct Mapped {
    map: Mmap,
}

impl Mapped {
    pub fn open(file: &File) -> io::Result<Self> {
        // SAFETY: invariant 1 above — qvis never modifies a mapped archive.
        let map = unsafe { Mmap::map(file)? };
        Ok(Self { map })
    }

    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    /// The mapped bytes with a lifetime detached from `self`.
    ///
    /// # Safety
    /// The caller must uphold invariant 2: every borrow made from the result
    /// is dropped before this `Mapped`, and none escapes its owner.
    pub unsafe fn lend(&self) -> &'static [u8] {
        // SAFETY: the map's pointer and length stay valid until the Mmap is
        // dropped (it is never remapped), and the caller promises to drop all
        // borrows first.
        unsafe { std::slice::from_raw_parts(self.map.as_ptr(), self.map.len()) }
    }
}
