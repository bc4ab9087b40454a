//! The batch engine behind nearest-direction batches of [`Discrete`](super::Discrete).
//!
//! Answered one at a time in the caller's order, random segments jump between
//! directions whose columns lie megabytes apart, and each column costs a few
//! dependent cache misses. So a batch is cut into chunks, and each chunk is
//! answered in *coherent* order: segments are mapped once (cut part, nearest
//! direction, voxel coordinates: [`Index::map_nearest`]), grouped by their
//! direction with a counting sort on its member index, each group ordered by
//! the image tile of the segment's midpoint, then tile-row order, and only
//! then looked up ([`Index::occluded_mapped`]), so consecutive look-ups share
//! tiles and pages and walk each frame's arrays forwards. Answers land in the
//! caller's order. They are the per-segment path's bit for bit: the very
//! same functions run on the very same values, only in another order.

use rayon::prelude::*;

use super::{BLOCK, Checkpoint, Index, LocalSegment, Mapped, QueryOptions};
use crate::encoding::Columns;
use crate::frame::Frame;

/// Batches shorter than this take the per-segment path: a sort would share
/// almost nothing among so few segments.
pub(crate) const SMALL: usize = 256;

/// Most segments sorted together: their set-up (64 bytes each, 4 MiB) stays
/// in the cache between the sort and the look-ups.
const CHUNK: usize = 1 << 16;

/// Side of the image tiles that order a direction's segments: the run
/// tiles' largest side, so a tile of the order is at most one run tile.
const TILE: u64 = 8;

/// One segment of a chunk, mapped, with its place in the chunk and its image order.
struct Entry {
    mapped: Mapped,
    slot: u32,
    key: u32,
}

/// A thread's reusable buffers for answering chunks.
#[derive(Default)]
struct Scratch {
    entries: Vec<Entry>,
    /// Per direction: first, then (after the scatter) one past the last, place in `order`.
    ends: Vec<u32>,
    /// `key << 32 | entry`, grouped by direction, then sorted within each group.
    order: Vec<u64>,
}

/// Is each segment occluded (nearest direction, `options`)? In parallel on
/// the current rayon pool, in chunks that each pass `checkpoint` first.
pub(crate) fn occluded_until<C: Columns, K: Checkpoint>(
    index: &Index<C>,
    options: &QueryOptions,
    segments: &[LocalSegment],
    checkpoint: &K,
) -> Result<Vec<bool>, K::Stopped> {
    let mut occluded = vec![false; segments.len()];
    // As large as the cache allows, but no fewer chunks than threads.
    let chunk = segments
        .len()
        .div_ceil(rayon::current_num_threads())
        .clamp(BLOCK, CHUNK);
    occluded
        .par_chunks_mut(chunk)
        .zip(segments.par_chunks(chunk))
        .try_for_each_init(Scratch::default, |scratch, (out, chunk)| {
            checkpoint.check()?;
            scratch.answer(index, options, chunk, out);
            Ok(())
        })?;
    Ok(occluded)
}

impl Scratch {
    /// Answer `segments` into `out` (all false on entry), in coherent order.
    fn answer<C: Columns>(
        &mut self,
        index: &Index<C>,
        options: &QueryOptions,
        segments: &[LocalSegment],
        out: &mut [bool],
    ) {
        self.entries.clear();
        self.entries
            .extend(segments.iter().zip(0u32..).filter_map(|(segment, slot)| {
                let mapped = index.map_nearest(segment)?;
                let key = image_order(&index.frames[mapped.k], &mapped);
                Some(Entry { mapped, slot, key })
            }));
        self.ends.clear();
        self.ends.resize(index.frames.len(), 0);
        for entry in &self.entries {
            self.ends[entry.mapped.k] += 1;
        }
        let mut first = 0;
        for end in &mut self.ends {
            let count = *end;
            *end = first;
            first += count;
        }
        self.order.clear();
        self.order.resize(self.entries.len(), 0);
        for (n, entry) in self.entries.iter().enumerate() {
            let at = &mut self.ends[entry.mapped.k];
            self.order[*at as usize] = u64::from(entry.key) << 32 | n as u64;
            *at += 1;
        }
        let mut first = 0;
        for &end in &self.ends {
            let end = end as usize;
            self.order[first..end].sort_unstable();
            first = end;
        }
        for &at in &self.order {
            let entry = &self.entries[at as u32 as usize];
            out[entry.slot as usize] = index.occluded_mapped(&entry.mapped, options);
        }
    }
}

/// Where a mapped segment comes in its direction's order: the tile of its
/// midpoint's pixel (clamped to the frame) in row order over the tile grid,
/// then the pixel in row order within the tile — the order in which run
/// tiles lay out their tiles, offsets and runs.
fn image_order(frame: &Frame, mapped: &Mapped) -> u32 {
    let mid = (mapped.q0 + mapped.q1) * 0.5;
    // `as` saturates (NaN to 0): the order only needs to be some order.
    let clamp = |x: f64, n: u32| (x as u64).min(u64::from(n.saturating_sub(1)));
    let (i, j) = (clamp(mid.x, frame.nu), clamp(mid.y, frame.nv));
    let per_row = u64::from(frame.nu).div_ceil(TILE);
    let tile = (j / TILE) * per_row + i / TILE;
    let key = tile * TILE * TILE + (j % TILE) * TILE + i % TILE;
    u32::try_from(key).unwrap_or(u32::MAX)
}
