//! An archive file at the byte level (`proto/archive.md`): record sizes, the
//! footer's fields, and resealing, which recomputes every checksum after an
//! edit so that damage reaches the structural checks behind them.
//!
//! Shared, with `#[path]`, by `tests/archive.rs` and the `archive_open` fuzz
//! target; it reads and writes plain bytes, so it never panics on any input.

use std::ops::Range;

use qvis::archive::{Header, SectionEntry};
use xxhash_rust::xxh3::xxh3_64;

pub const HEADER_BYTES: usize = size_of::<Header>();
pub const ENTRY_BYTES: usize = size_of::<SectionEntry>();
pub const FOOTER_BYTES: usize = 64;
/// Footer fields, from the footer's first byte.
pub const FOOTER_SECTION_COUNT: usize = 12;
pub const FOOTER_TABLE_OFFSET: usize = 16;
pub const FOOTER_TABLE_CHECKSUM: usize = 24;
/// Section entry fields, from the entry's first byte.
pub const ENTRY_OFFSET: usize = 8;
pub const ENTRY_LENGTH: usize = 16;
pub const ENTRY_CHECKSUM: usize = 24;

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(bytes: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"))
}

fn put_u64(bytes: &mut [u8], at: usize, value: u64) {
    bytes[at..at + 8].copy_from_slice(&value.to_le_bytes());
}

/// The section table's bytes, as the footer locates them, if inside the file.
pub fn table_range(bytes: &[u8]) -> Option<Range<usize>> {
    let footer = bytes
        .len()
        .checked_sub(FOOTER_BYTES)
        .filter(|&f| f >= HEADER_BYTES)?;
    let count = u32_at(bytes, footer + FOOTER_SECTION_COUNT) as usize;
    let start = usize::try_from(u64_at(bytes, footer + FOOTER_TABLE_OFFSET)).ok()?;
    let end = start.checked_add(count.checked_mul(ENTRY_BYTES)?)?;
    (end <= footer).then_some(start..end)
}

/// Recompute the checksums of every section inside the file, of the table,
/// the footer and the header; false (and nothing written) if the footer
/// does not locate a table inside the file.
pub fn reseal(bytes: &mut [u8]) -> bool {
    let Some(table) = table_range(bytes) else {
        return false;
    };
    for at in table.clone().step_by(ENTRY_BYTES) {
        let offset = u64_at(bytes, at + ENTRY_OFFSET);
        let length = u64_at(bytes, at + ENTRY_LENGTH);
        let section = offset
            .checked_add(length)
            .and_then(|end| bytes.get(usize::try_from(offset).ok()?..usize::try_from(end).ok()?));
        if let Some(section) = section {
            let sum = xxh3_64(section);
            put_u64(bytes, at + ENTRY_CHECKSUM, sum);
        }
    }
    let footer = bytes.len() - FOOTER_BYTES;
    let sum = xxh3_64(&bytes[table]);
    put_u64(bytes, footer + FOOTER_TABLE_CHECKSUM, sum);
    let sum = xxh3_64(&bytes[footer..bytes.len() - 8]);
    put_u64(bytes, bytes.len() - 8, sum);
    let sum = xxh3_64(&bytes[..HEADER_BYTES - 8]);
    put_u64(bytes, HEADER_BYTES - 8, sum);
    true
}
