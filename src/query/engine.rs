//! The batch engine behind nearest-direction batches of [`Discrete`](super::Discrete).
//!
//! Answered one at a time in the caller's order, random segments jump between
//! directions whose columns lie megabytes apart, and each column costs a few
//! dependent cache misses. So a batch is answered in two passes:
//!
//! 1. **Map** (in parallel, per chunk of the batch): each segment is mapped
//!    once ([`Index::map_nearest`]: cut part, nearest direction, voxel ends),
//!    and the chunk's segments are grouped by direction with a counting sort.
//! 2. **Look up** (in parallel, per direction): a direction's segments from
//!    every chunk of the *whole* batch are looked up together
//!    ([`Index::occluded_mapped`]), so one frame's columns (a few hundred
//!    kilobytes) are read at a time and stay in the core's cache. The
//!    look-ups a few places ahead are prefetched in two stages
//!    ([`Columns::prefetch`]): first the segment's mapping and its midpoint
//!    column's index entry, then that column's data, so that several misses
//!    are in flight per core rather than one. (Ordering a direction's
//!    segments by image position as well was measured slower: once a frame
//!    stays cached, the sort costs more than it saves.)
//!
//! Answers land in the caller's order. They are the per-segment path's bit
//! for bit: the very same functions run on the very same values, only in
//! another order.

use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;

use super::{BLOCK, Checkpoint, Index, LocalSegment, Mapped, QueryOptions};
use crate::encoding::{Columns, PrefetchStage};

/// Batches shorter than this take the per-segment path: grouping would share
/// almost nothing among so few segments.
pub(crate) const SMALL: usize = 256;

/// Most segments mapped in one chunk of the first pass (the chunk's entry
/// numbers fit in 16 bits of a record).
const CHUNK: usize = 1 << 16;

/// Look-ups between a segment's first prefetch (index entry, mapping) and
/// its second (column data); the first runs twice this far ahead.
const AHEAD: usize = 8;

/// One segment of a chunk, mapped, with its place in the batch.
struct Entry {
    mapped: Mapped,
    slot: u32,
}

/// The first pass's result for one chunk of the batch.
struct Chunk {
    /// The chunk's segments that need a look-up, in the batch's order.
    entries: Vec<Entry>,
    /// Per direction k, the records of its entries are `records[starts[k]..starts[k + 1]]`.
    starts: Vec<u32>,
    /// `prefetch pixel << 32 | entry`, grouped by direction.
    records: Vec<u64>,
}

/// Is each segment occluded (nearest direction, `options`)? In parallel on
/// the current rayon pool; every chunk of the first pass and every direction
/// of the second passes `checkpoint` first.
pub(crate) fn occluded_until<C: Columns, K: Checkpoint>(
    index: &Index<C>,
    options: &QueryOptions,
    segments: &[LocalSegment],
    checkpoint: &K,
) -> Result<Vec<bool>, K::Stopped> {
    // No fewer chunks than threads, each a whole number of blocks.
    let chunk = segments
        .len()
        .div_ceil(rayon::current_num_threads())
        .clamp(BLOCK, CHUNK);
    let chunks = segments
        .par_chunks(chunk)
        .enumerate()
        .map(|(c, part)| {
            checkpoint.check()?;
            Ok(Chunk::map(index, part, c * chunk))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let occluded: Vec<AtomicBool> = segments.iter().map(|_| AtomicBool::new(false)).collect();
    (0..index.frames.len())
        .into_par_iter()
        .try_for_each_init(Vec::new, |records, k| {
            checkpoint.check()?;
            look_up_direction(index, options, &chunks, k, records, &occluded);
            Ok(())
        })?;
    Ok(occluded.into_iter().map(AtomicBool::into_inner).collect())
}

impl Chunk {
    /// Map the segments of `part`, which starts at `first` in the batch, and
    /// group them by direction.
    fn map<C: Columns>(index: &Index<C>, part: &[LocalSegment], first: usize) -> Self {
        let mut entries = Vec::with_capacity(part.len());
        let mut pixels = Vec::with_capacity(part.len());
        for (n, segment) in part.iter().enumerate() {
            if let Some(mapped) = index.map_nearest(segment) {
                pixels.push(midpoint_pixel(&mapped));
                let slot = (first + n) as u32;
                entries.push(Entry { mapped, slot });
            }
        }
        let mut starts = vec![0u32; index.frames.len() + 1];
        for entry in &entries {
            starts[entry.mapped.k + 1] += 1;
        }
        for k in 1..starts.len() {
            starts[k] += starts[k - 1];
        }
        let mut next = starts.clone();
        let mut records = vec![0u64; entries.len()];
        for (n, (entry, pixel)) in entries.iter().zip(pixels).enumerate() {
            let at = &mut next[entry.mapped.k];
            records[*at as usize] = u64::from(pixel) << 32 | n as u64;
            *at += 1;
        }
        Self {
            entries,
            starts,
            records,
        }
    }

    /// The records of direction `k`.
    fn records_of(&self, k: usize) -> &[u64] {
        &self.records[self.starts[k] as usize..self.starts[k + 1] as usize]
    }
}

/// Answer every segment of direction `k`, from every chunk (`records` is
/// the thread's reusable buffer).
fn look_up_direction<C: Columns>(
    index: &Index<C>,
    options: &QueryOptions,
    chunks: &[Chunk],
    k: usize,
    records: &mut Vec<u64>,
    occluded: &[AtomicBool],
) {
    records.clear();
    for (c, chunk) in chunks.iter().enumerate() {
        // Entry n of chunk c as one 32-bit number: CHUNK is 2^16.
        let id = (c as u64) << 16;
        records.extend(chunk.records_of(k).iter().map(|&r| r | id));
    }
    if records.is_empty() {
        return;
    }
    let columns = &index.columns[k];
    let entry = |record: u64| {
        let id = record as u32;
        &chunks[(id >> 16) as usize].entries[(id & 0xffff) as usize]
    };
    let prefetch = |record: u64, stage| {
        let pixel = (record >> 32) as u32;
        columns.prefetch(pixel & 0xffff, pixel >> 16, stage);
    };
    for (n, &record) in records.iter().enumerate() {
        if let Some(&far) = records.get(n + 2 * AHEAD) {
            crate::encoding::prefetch(entry(far));
            prefetch(far, PrefetchStage::Index);
        }
        if let Some(&near) = records.get(n + AHEAD) {
            prefetch(near, PrefetchStage::Data);
        }
        let entry = entry(record);
        if index.occluded_mapped(&entry.mapped, options) {
            occluded[entry.slot as usize].store(true, Ordering::Relaxed);
        }
    }
}

/// The pixel under a mapped segment's midpoint, `j << 16 | i`, each
/// saturated to 16 bits: where its first look-up is likely to read. (A
/// saturated coordinate names a pixel outside the frame, or the wrong one:
/// either costs one useless prefetch, never a wrong answer.)
fn midpoint_pixel(mapped: &Mapped) -> u32 {
    let mid = (mapped.q0 + mapped.q1) * 0.5;
    // `as` saturates, and takes NaN to 0.
    let (i, j) = (mid.x as u16, mid.y as u16);
    u32::from(j) << 16 | u32::from(i)
}
