//! The on-disk records of an archive (see `proto/archive.md`), as `#[repr(C)]`
//! Pod structs whose sizes are asserted at compile time. Little endian only:
//! the writer and reader refuse other targets at compile time.

use bytemuck::{Pod, Zeroable};

#[cfg(not(target_endian = "little"))]
compile_error!("qvis archives are little endian; this target is not");

/// First bytes of every archive.
pub const MAGIC: [u8; 8] = *b"QVISARCH";
/// First bytes of the footer.
pub const FOOTER_MAGIC: [u8; 8] = *b"QVISEND\0";
/// The format version this build writes. Version 2 added proof layers
/// ([`Header::layers`]); version 1 files read as archives without them.
pub const VERSION: u32 = 2;
/// The oldest format version this build reads.
pub const OLDEST_VERSION: u32 = 1;
/// Written as a u32; reads back as this value only on a little-endian file.
pub const ENDIAN_MARK: u32 = 0x0102_0304;
/// Every section starts at a multiple of this, so arrays cast in place.
pub const ALIGN: u64 = 64;

/// How frames were sized, in [`Header::sizing`].
pub const SIZING_FIXED: u32 = 1;
pub const SIZING_VOXEL: u32 = 2;

/// [`Header::layers`]: conservative occupancy, stored when the slicing
/// rule is another (the columns are the conservative layer otherwise).
pub const LAYER_CONSERVATIVE: u32 = 1;
/// [`Header::layers`]: opaque stretches, one layer per length in
/// [`Header::stretch_slabs`].
pub const LAYER_OPAQUE: u32 = 2;

/// The file header, at offset 0.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Header {
    /// [`MAGIC`].
    pub magic: [u8; 8],
    /// [`VERSION`] of the writer.
    pub version: u32,
    /// [`ENDIAN_MARK`], so a byte-swapped file is refused.
    pub endian: u32,
    /// `size_of::<Header>()`, so a reader can tell a header from another version.
    pub header_size: u32,
    /// [`crate::encoding::EncodingKind::code`].
    pub encoding: u32,
    /// Cells per cube face r of the direction set.
    pub direction_resolution: u32,
    /// K = 3r², the number of directions.
    pub directions: u32,
    /// Triangles the scene kept.
    pub triangle_count: u64,
    /// World position of local zero.
    pub origin: [f64; 3],
    /// Local bounds of the scene's triangles.
    pub bounds_min: [f64; 3],
    /// The upper corner of those bounds.
    pub bounds_max: [f64; 3],
    /// [`SIZING_FIXED`] or [`SIZING_VOXEL`].
    pub sizing: u32,
    /// With [`SIZING_FIXED`]: pixels per side of every frame; else 0.
    pub fixed_resolution: u32,
    /// With [`SIZING_FIXED`]: slices of every frame; else 0.
    pub fixed_slices: u32,
    /// [`crate::slice::SliceRule::code`].
    pub slicing: u32,
    /// With [`SIZING_VOXEL`]: the voxel edge asked for, in local units; else 0.
    pub voxel_size: f64,
    /// BLAKE3 of the scene's kept world-space triangles.
    pub content_hash: [u8; 32],
    /// `CARGO_PKG_VERSION` of the writer, NUL padded.
    pub tool_version: [u8; 16],
    /// The proof layers each direction holds after its columns, a set of
    /// [`LAYER_CONSERVATIVE`] and [`LAYER_OPAQUE`] (0 in version 1).
    pub layers: u32,
    /// Zero.
    pub layers_padding: u32,
    /// With [`LAYER_OPAQUE`]: the cone (radians) its stretches are opaque to; else 0.
    pub cone: f64,
    /// With [`LAYER_OPAQUE`]: the slabs m of each opaque-stretch layer, in
    /// the order stored, rising; 0 past the last.
    pub stretch_slabs: [u16; 8],
    /// Zero; room for fields a later version adds.
    pub reserved: [u8; 32],
    /// xxh3-64 of every byte above.
    pub checksum: u64,
}

impl Header {
    /// The scene's content hash as the hex string [`crate::scene::Scene`] holds.
    pub fn content_hash_hex(&self) -> String {
        self.content_hash
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// One entry of the section table.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct SectionEntry {
    /// [`crate::encoding::SectionKind::code`].
    pub kind: u32,
    /// Index of the direction the section belongs to.
    pub direction: u32,
    /// Byte offset from the start of the file, a multiple of [`ALIGN`].
    pub offset: u64,
    /// Length in bytes.
    pub length: u64,
    /// xxh3-64 of the section's bytes.
    pub checksum: u64,
}

/// The footer, in the last bytes of the file.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Footer {
    pub magic: [u8; 8],
    pub version: u32,
    pub section_count: u32,
    pub table_offset: u64,
    /// xxh3-64 of the section table.
    pub table_checksum: u64,
    pub file_length: u64,
    pub reserved: [u8; 16],
    /// xxh3-64 of every byte above.
    pub checksum: u64,
}

/// A frame: basis, grid corner, voxel size and counts.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct FrameRecord {
    pub w: [f64; 3],
    pub u: [f64; 3],
    pub v: [f64; 3],
    pub min: [f64; 3],
    pub voxel: [f64; 3],
    pub nu: u32,
    pub nv: u32,
    pub slices: u32,
    /// [`crate::encoding::Codec::param`]: quadtree levels (depth tree) or
    /// tile side (runs); 0 for bits.
    pub encoding_param: u32,
}

/// Heads a proof layer's sections in a direction: which layer, and its
/// encoding's parameter for that frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct LayerRecord {
    /// [`LAYER_CONSERVATIVE`] or [`LAYER_OPAQUE`].
    pub layer: u32,
    /// [`crate::encoding::Codec::param`] of the layer's encoding.
    pub encoding_param: u32,
    /// With [`LAYER_OPAQUE`]: its stretches' slabs m; else 0.
    pub slabs: u32,
    /// Zero.
    pub padding: u32,
}

const _: () = assert!(size_of::<Header>() == 256);
const _: () = assert!(size_of::<LayerRecord>() == 16);
const _: () = assert!(size_of::<SectionEntry>() == 32);
const _: () = assert!(size_of::<Footer>() == 64);
const _: () = assert!(size_of::<FrameRecord>() == 136);

/// xxh3-64, the checksum of every section, table, header and footer.
pub fn checksum(bytes: &[u8]) -> u64 {
    xxhash_rust::xxh3::xxh3_64(bytes)
}

/// The bytes of a record up to (not including) its trailing checksum.
pub fn checked_bytes<T: Pod>(record: &T) -> &[u8] {
    let bytes = bytemuck::bytes_of(record);
    &bytes[..bytes.len() - 8]
}
