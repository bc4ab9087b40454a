//! Shared, immutable arrays that encodings read in place: tantivy's
//! `OwnedBytes` pattern. An [`ArcSlice`] is a pointer and a length into
//! memory that an `Arc` keeps alive — a built encoding's `Vec`, or an
//! archive's memory map — so encodings own their arrays with no lifetime,
//! clone in O(1), and index them as plain slices (no indirection per access).
//!
//! This file holds the crate's only `unsafe` code (with [`prefetch`], the
//! one cache hint the query engine gives).
//!
//! Invariants:
//! 1. An [`ArcSlice`]'s `ptr..ptr + len` lies inside memory that its `owner`
//!    allocated, which is never written and never moves while the owner
//!    lives (a `Vec` moved into an `Arc` keeps its heap buffer; a map is
//!    never remapped), is aligned for `T`, and holds valid `T`s (`T: Pod`,
//!    every bit pattern is valid). Every constructor below establishes it
//!    from a safe slice of the owner.
//! 2. A mapped file is never written through this process: archives are
//!    written to a temporary file and renamed into place, so an open
//!    archive's inode is never modified by qvis. (Another process truncating
//!    the file under us would fault on access, as with every memory-mapped
//!    store; the reader validates lengths at open so a consistent file is
//!    never misread.)

use std::fmt;
use std::fs::File;
use std::io;
use std::ops::{Deref, Range};
use std::ptr::NonNull;
use std::sync::Arc;

use bytemuck::{Pod, PodCastError};
use memmap2::{Mmap, MmapMut};

/// An immutable array of `T` kept alive by a shared owner.
pub struct ArcSlice<T> {
    ptr: NonNull<T>,
    len: usize,
    owner: Arc<dyn Send + Sync>,
}

/// Bytes kept alive by a shared owner: a memory-mapped file, or a slice of one.
pub type OwnedBytes = ArcSlice<u8>;

// SAFETY: an `ArcSlice<T>` only gives out `&[T]` (like `Arc<[T]>`), and its
// owner is `Send + Sync`.
unsafe impl<T: Send + Sync> Send for ArcSlice<T> {}
// SAFETY: as above.
unsafe impl<T: Send + Sync> Sync for ArcSlice<T> {}

impl<T: Pod + Send + Sync> ArcSlice<T> {
    /// Share a vector's elements.
    pub fn from_vec(values: Vec<T>) -> Self {
        let owner = Arc::new(values);
        Self::within(owner.as_slice(), owner.clone())
    }
}

impl<T: Pod> ArcSlice<T> {
    /// `slice`, which must lie inside what `owner` keeps alive (invariant 1).
    fn within(slice: &[T], owner: Arc<dyn Send + Sync>) -> Self {
        Self {
            ptr: NonNull::from(slice).cast(),
            len: slice.len(),
            owner,
        }
    }

    /// The elements, read in place.
    pub fn as_slice(&self) -> &[T] {
        // SAFETY: invariant 1 — the owner, held by `self`, keeps `ptr..ptr +
        // len` alive, aligned, initialized and unwritten for the borrow.
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr(), self.len) }
    }

    /// Elements `range`, sharing the owner; `None` when out of bounds.
    pub fn slice(&self, range: Range<usize>) -> Option<Self> {
        let part = self.as_slice().get(range)?;
        Some(Self::within(part, self.owner.clone()))
    }

    /// The same memory as an array of `U`, in place: it must be aligned for
    /// `U` and a whole number of `U`s.
    pub fn cast<U: Pod>(&self) -> Result<ArcSlice<U>, PodCastError> {
        let values = bytemuck::try_cast_slice(self.as_slice())?;
        Ok(ArcSlice::within(values, self.owner.clone()))
    }
}

impl<T> ArcSlice<T> {
    /// Hint that element `index` will be read soon (nothing when it is out of bounds).
    #[inline]
    pub fn prefetch(&self, index: usize) {
        if index < self.len {
            // SAFETY: invariant 1 — `index < len`, so the pointer stays inside the owner's memory.
            prefetch(unsafe { &*self.ptr.as_ptr().add(index) });
        }
    }
}

/// Hint that `value` will be read soon: its cache line is fetched into
/// every cache level, and nothing else changes (a no-op off x86-64).
#[inline(always)]
pub fn prefetch<T>(value: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch has no architectural effect and never faults, and
    // SSE, which provides it, is part of every x86-64 target.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(std::ptr::from_ref(value).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = value;
}

impl OwnedBytes {
    /// Map a whole file read-only.
    pub fn map(file: &File) -> io::Result<Self> {
        // SAFETY: invariant 2 — qvis never modifies a mapped archive.
        let map = Arc::new(unsafe { Mmap::map(file)? });
        Ok(Self::within(&map, map.clone()))
    }

    /// Read a whole file of `length` bytes into memory of its own, on 2 MiB
    /// pages where the kernel gives them: a look-up's address translation
    /// then hits the TLB, where 4 KiB pages of a large archive mostly miss.
    pub fn preload(file: &mut File, length: usize) -> io::Result<Self> {
        use std::io::Read;
        let mut memory = MmapMut::map_anon(length)?;
        #[cfg(target_os = "linux")]
        // Only a hint: without transparent huge pages it changes nothing.
        let _ = memory.advise(memmap2::Advice::HugePage);
        file.read_exact(&mut memory)?;
        let memory = Arc::new(memory.make_read_only()?);
        Ok(Self::within(&memory, memory.clone()))
    }
}

impl<T: Pod> Deref for ArcSlice<T> {
    type Target = [T];

    #[inline]
    fn deref(&self) -> &[T] {
        self.as_slice()
    }
}

impl<T> Clone for ArcSlice<T> {
    fn clone(&self) -> Self {
        Self {
            ptr: self.ptr,
            len: self.len,
            owner: self.owner.clone(),
        }
    }
}

impl<T: Pod + PartialEq> PartialEq for ArcSlice<T> {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl<T: Pod + Eq> Eq for ArcSlice<T> {}

impl<T: Pod + fmt::Debug> fmt::Debug for ArcSlice<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.as_slice().fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_and_casts_share_the_owner() {
        let words = ArcSlice::from_vec(vec![1u64, 2, 3]);
        let bytes: OwnedBytes = words.cast().expect("u64s are bytes");
        let tail = bytes.slice(8..24).expect("inside");
        assert_eq!(
            tail.cast::<u32>().expect("aligned").as_slice(),
            [2, 0, 3, 0]
        );
        assert!(bytes.slice(20..28).is_none(), "out of bounds");
        assert!(bytes.slice(1..9).expect("inside").cast::<u64>().is_err());
        drop(bytes);
        assert_eq!(tail.len(), 16, "a slice outlives its parent handle");
        assert_eq!(words.clone(), words);
    }
}
