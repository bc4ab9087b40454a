//! The batch engine behind nearest-direction batches of [`Discrete`](super::Discrete).
//!
//! Answered one at a time in the caller's order, random segments jump between
//! directions whose columns lie megabytes apart, and each column costs a few
//! dependent cache misses. So a batch is answered in two passes:
//!
//! 1. **Map** (in parallel, per chunk of the batch): each segment is mapped
//!    once ([`LookUp::map`]: cut part, nearest direction, voxel ends;
//!    [`LookUp::map_lanes`], eight at a time, whose nearest directions are
//!    found in vector lanes), and the chunk's entries are grouped by
//!    direction with a counting sort.
//! 2. **Look up** (in parallel, per direction): a direction's segments from
//!    every chunk of the *whole* batch are looked up together
//!    ([`LookUp::look_up`]: an occlusion bit, or a walk's classification
//!    flags), so one frame's columns (a few hundred
//!    kilobytes) are read at a time and stay in the core's cache. The
//!    look-ups a few places ahead are prefetched in two stages
//!    ([`LookUp::prefetch`]): first the index entry of the column the
//!    look-up reads first ([`LookUp::pixel_read`]: a walk's first pixel,
//!    the midpoint's otherwise), then that column's data, so that several
//!    misses are in flight per core rather than one; and while one
//!    direction is looked up, the next one's arrays are streamed into the
//!    cache ([`Stream`]), which the walks read past their first column.
//!    Entries are read in sequence (a random read of each would miss the
//!    TLB). (Ordering a direction's segments by image position as well was
//!    measured slower: once a frame stays cached, the sort costs more than
//!    it saves.)
//!
//! Answers land in the caller's order. They are the per-segment path's bit
//! for bit: the very same functions run on the very same values, only in
//! another order.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use super::{BLOCK, Checkpoint, LocalSegment, Mapped};
use crate::direction::LANES;
use crate::encoding::{PrefetchStage, prefetch};

/// Batches shorter than this take the per-segment path: grouping would share
/// almost nothing among so few segments.
pub(crate) const SMALL: usize = 256;

/// Batches longer than this take the per-segment path too: an entry keeps
/// its segment's place in 32 bits.
pub(crate) const LARGEST: usize = u32::MAX as usize;

/// Most segments mapped in one chunk of the first pass: their entries
/// (64 bytes each, 4 MiB) stay in the cache and the TLB between mapping
/// and grouping.
const CHUNK: usize = 1 << 16;

/// A frame is streamed into the cache while the frame before it is looked
/// up when its arrays hold at most this many cache lines per look-up it
/// will answer; sparser, its look-ups' own prefetches fetch less.
const STREAMED_LINES: usize = 16;

/// Look-ups between a segment's first prefetch (its column's index entry)
/// and its second (the column's data); the first runs twice this far ahead.
const AHEAD: usize = 8;

/// One segment, mapped, with its place in the batch and the pixel it reads first.
#[derive(Clone, Copy)]
struct Entry {
    mapped: Mapped,
    slot: u32,
    /// [`LookUp::pixel_read`], `j << 16 | i`: where the look-up's
    /// prefetches aim.
    pixel: u32,
}

/// The first pass's result for one chunk of the batch.
struct Chunk {
    /// The chunk's segments that need a look-up, grouped by direction: those
    /// of direction k are `entries[starts[k]..starts[k + 1]]`, so the second
    /// pass reads them in sequence.
    entries: Vec<Entry>,
    starts: Vec<u32>,
}

/// What the engine asks of each segment: [`Discrete`](super::Discrete)'s
/// occlusion bit, or [`Hybrid`](super::Hybrid)'s walk flags.
pub(crate) trait LookUp: Sync {
    /// Directions of the index asked (frames, one per member).
    fn directions(&self) -> usize;
    /// The segment mapped into its direction's frame, or `None` when it
    /// needs no look-up (its answer is then 0).
    fn map(&self, segment: &LocalSegment) -> Option<Mapped>;
    /// [`map`](Self::map) of each of `segments`, bit for bit, handed to
    /// `mapped` with its lane where it needs a look-up (not returned: an
    /// array of eight answers is copied twice on its way); overridden where
    /// mapping them together is faster.
    fn map_lanes(&self, segments: &[LocalSegment; LANES], mapped: &mut impl FnMut(usize, Mapped)) {
        map_each(self, segments, mapped);
    }
    /// The segment mapped as [`map`](Self::map) maps it, but into the
    /// frame of member `k` (the runner-up grid of pencils).
    fn map_in(&self, k: usize, segment: &LocalSegment) -> Option<Mapped>;
    /// The pixel whose column the look-up of `mapped` reads first, for
    /// prefetching ([`super::pixel_read`]).
    fn pixel_read(&self, mapped: &Mapped) -> u32;
    /// Hint that pixel (i, j) of direction `k` will be looked up soon.
    fn prefetch(&self, k: usize, i: u32, j: u32, stage: PrefetchStage);
    /// Call `f` with each array of direction `k` worth streaming into the
    /// cache before its look-ups
    /// ([`Columns::arrays`](crate::encoding::Columns::arrays)): those a
    /// walk reads past the column prefetched for it.
    fn streamed<'s>(&'s self, k: usize, f: &mut dyn FnMut(&'s [u8]));
    /// The answer of a mapped segment, as a word.
    fn look_up(&self, mapped: &Mapped) -> u64;
}

/// Each segment's [`LookUp::look_up`] (0 where it maps to nothing), in the
/// batch's order. In parallel on the current rayon pool; every chunk of the
/// first pass and every direction of the second passes `checkpoint` first.
pub(crate) fn look_up_until<L: LookUp, K: Checkpoint>(
    look: &L,
    segments: &[LocalSegment],
    checkpoint: &K,
) -> Result<Vec<u64>, K::Stopped> {
    // No fewer chunks than threads, none smaller than a block.
    let chunk = segments
        .len()
        .div_ceil(rayon::current_num_threads())
        .clamp(BLOCK, CHUNK);
    let chunks = segments
        .par_chunks(chunk)
        .enumerate()
        .map_init(Vec::new, |mapped, (c, part)| {
            checkpoint.check()?;
            Ok(Chunk::map(look, part, c * chunk, mapped))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let answers: Vec<AtomicU64> = segments.iter().map(|_| AtomicU64::new(0)).collect();
    (0..look.directions()).into_par_iter().try_for_each(|k| {
        checkpoint.check()?;
        look_up_direction(look, &chunks, k, &answers);
        Ok(())
    })?;
    Ok(answers.into_iter().map(AtomicU64::into_inner).collect())
}

/// [`LookUp::map`] of each of `segments`, handed to `mapped` with its
/// place among them where it needs a look-up.
fn map_each<L: LookUp + ?Sized>(
    look: &L,
    segments: &[LocalSegment],
    mapped: &mut impl FnMut(usize, Mapped),
) {
    for (place, segment) in segments.iter().enumerate() {
        if let Some(m) = look.map(segment) {
            mapped(place, m);
        }
    }
}

impl Chunk {
    /// Map the segments of `part`, which starts at `first` in the batch
    /// (`scratch`: a reusable buffer), and group them by direction.
    fn map<L: LookUp>(
        look: &L,
        part: &[LocalSegment],
        first: usize,
        scratch: &mut Vec<Entry>,
    ) -> Self {
        scratch.clear();
        let mut push = |slot: usize, mapped: Mapped| {
            let pixel = look.pixel_read(&mapped);
            let slot = slot as u32;
            scratch.push(Entry {
                mapped,
                slot,
                pixel,
            });
        };
        let (lanes, rest) = part.as_chunks::<LANES>();
        for (n, lane) in lanes.iter().enumerate() {
            let base = first + n * LANES;
            look.map_lanes(lane, &mut |l, mapped| push(base + l, mapped));
        }
        let base = first + lanes.len() * LANES;
        map_each(look, rest, &mut |l, mapped| push(base + l, mapped));
        let mut starts = vec![0u32; look.directions() + 1];
        for entry in scratch.iter() {
            starts[entry.mapped.k + 1] += 1;
        }
        for k in 1..starts.len() {
            starts[k] += starts[k - 1];
        }
        // The counting sort scatters 4-byte places, then gathers the
        // 64-byte entries in their order: scattering the entries themselves
        // needs a zero-filled copy to scatter into, written twice.
        let mut next = starts.clone();
        let mut order = vec![0u32; scratch.len()];
        for (place, entry) in scratch.iter().enumerate() {
            let at = &mut next[entry.mapped.k];
            order[*at as usize] = place as u32;
            *at += 1;
        }
        let entries = order.iter().map(|&place| scratch[place as usize]).collect();
        Self { entries, starts }
    }

    /// The entries of direction `k`.
    fn of(&self, k: usize) -> &[Entry] {
        &self.entries[self.starts[k] as usize..self.starts[k + 1] as usize]
    }
}

/// Answer every segment of direction `k`, from every chunk in turn, with
/// each look-up's column prefetched while the ones before it run.
fn look_up_direction<L: LookUp>(look: &L, chunks: &[Chunk], k: usize, answers: &[AtomicU64]) {
    let mut next = Stream::of_next(look, chunks, k);
    // A loop of its own without a stream: the empty step's test cost the
    // midpoint variant 7%.
    match next.lines {
        0 => look_up_entries(look, chunks, k, answers, || {}),
        _ => look_up_entries(look, chunks, k, answers, || next.step()),
    }
}

/// The loop of [`look_up_direction`], calling `step` before each look-up.
#[inline(always)]
fn look_up_entries<L: LookUp>(
    look: &L,
    chunks: &[Chunk],
    k: usize,
    answers: &[AtomicU64],
    mut step: impl FnMut(),
) {
    let entries = || chunks.iter().flat_map(|chunk| chunk.of(k));
    let prefetch = |entry: &Entry, stage| {
        look.prefetch(k, entry.pixel & 0xffff, entry.pixel >> 16, stage);
    };
    let (mut near, mut far) = (entries().skip(AHEAD), entries().skip(2 * AHEAD));
    for entry in entries() {
        step();
        if let Some(ahead) = far.next() {
            prefetch(ahead, PrefetchStage::Index);
        }
        if let Some(ahead) = near.next() {
            prefetch(ahead, PrefetchStage::Data);
        }
        let answer = look.look_up(&entry.mapped);
        if answer != 0 {
            answers[entry.slot as usize].store(answer, Ordering::Relaxed);
        }
    }
}

/// The next direction's arrays, streamed into the cache a few lines per
/// look-up of this one, so that its walks, which read columns past the one
/// prefetched for them, find them cached. (Directions are looked up in
/// index order, each thread's in contiguous runs.) Sponza, 10⁶ uniform
/// segments, traced: 0.89–0.93× the time.
struct Stream<'a> {
    arrays: Vec<&'a [u8]>,
    /// Cache lines prefetched per look-up.
    lines: usize,
    array: usize,
    offset: usize,
}

impl<'a> Stream<'a> {
    /// Bytes per cache line.
    const LINE: usize = 64;

    /// The stream of direction k + 1's arrays over direction k's look-ups,
    /// or an empty one where k + 1 has too few look-ups to pay for it.
    fn of_next<L: LookUp>(look: &'a L, chunks: &[Chunk], k: usize) -> Self {
        let mut stream = Self {
            arrays: Vec::new(),
            lines: 0,
            array: 0,
            offset: 0,
        };
        let count = |k: usize| chunks.iter().map(|c| c.of(k).len()).sum::<usize>();
        let (here, next) = (count(k), k + 1);
        if here == 0 || next >= look.directions() {
            return stream;
        }
        look.streamed(next, &mut |bytes| stream.arrays.push(bytes));
        let lines: usize = stream
            .arrays
            .iter()
            .map(|a| a.len().div_ceil(Self::LINE))
            .sum();
        if lines <= STREAMED_LINES * count(next) {
            stream.lines = lines.div_ceil(here);
        }
        stream
    }

    /// Prefetch the next few lines.
    #[inline]
    fn step(&mut self) {
        for _ in 0..self.lines {
            match self.next_line() {
                Some(byte) => prefetch(byte),
                None => break,
            }
        }
    }

    /// The first byte of the next line not yet streamed.
    fn next_line(&mut self) -> Option<&'a u8> {
        while let Some(array) = self.arrays.get(self.array) {
            if let Some(byte) = array.get(self.offset) {
                self.offset += Self::LINE;
                return Some(byte);
            }
            (self.array, self.offset) = (self.array + 1, 0);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every line of every array, each once, in order, then nothing; a
    /// step passes over `lines` of them.
    #[test]
    fn a_stream_visits_each_line_once() {
        let (a, b, c) = (vec![1u8; 100], Vec::new(), vec![2u8; 192]);
        let stream = || Stream {
            arrays: vec![&a, &b, &c],
            lines: 2,
            array: 0,
            offset: 0,
        };
        let mut whole = stream();
        let lines: Vec<*const u8> = std::iter::from_fn(|| whole.next_line())
            .map(std::ptr::from_ref)
            .collect();
        let want = [&a[0], &a[64], &c[0], &c[64], &c[128]].map(std::ptr::from_ref);
        assert_eq!(lines, want);
        let mut stepped = stream();
        stepped.step();
        assert_eq!(stepped.next_line().map(std::ptr::from_ref), Some(want[2]));
        stepped.step();
        assert!(
            stepped.next_line().is_none(),
            "the last step stops at the end"
        );
    }
}
