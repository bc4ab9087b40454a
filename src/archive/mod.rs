//! Archives: one memory-mapped, versioned, checksummed file per scene.
//!
//! The format is specified in `proto/archive.md`. [`build`] slices and
//! encodes a scene direction by direction and streams the sections into a
//! temporary file beside the target, then fsyncs and renames it over the
//! target, so a crash leaves the old archive or the new one, never a torn
//! file. [`Archive::open`] maps the file and validates every offset and
//! length before any slice is made; the encodings then read their arrays in
//! place. Each encoding's sections are its [`crate::encoding::Codec`]'s: the
//! writer and reader only frame and iterate over them. The file's bytes are
//! an [`crate::encoding::OwnedBytes`] handle that the encodings share.

mod estimate;
mod format;
mod reader;
mod writer;

pub use crate::encoding::SectionKind;
pub use estimate::{BuildEstimate, estimate};
pub use format::{ALIGN, Header, OLDEST_VERSION, SectionEntry, VERSION};
pub use reader::{Archive, Residence, Verify};
pub use writer::{BuildReport, Progress, build, build_with, rename_durably};

use std::path::{Path, PathBuf};

use crate::encoding::EncodingKind;
use crate::frame::FrameSizing;
use crate::slice::SliceRule;

/// Errors of archive building and reading; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    /// An I/O error on the file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid archive, or a checksum does not match.
    #[error("{path}: corrupt archive: {what}")]
    DataCorruption {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where.
        what: String,
    },
    /// A format version this build does not read.
    #[error(
        "{path}: archive format version {found}, this build reads versions {}–{supported}; rebuild it with `qvis build`",
        format::OLDEST_VERSION
    )]
    IncompatibleVersion {
        /// The file.
        path: PathBuf,
        /// The version the file holds.
        found: u32,
        /// The version this build reads ([`VERSION`]).
        supported: u32,
    },
    /// The build parameters cannot make an archive; the target is left alone.
    #[error("{path}: invalid build parameters: {what}")]
    InvalidParams {
        /// The target.
        path: PathBuf,
        /// Which parameter, and why.
        what: String,
    },
    /// The slicer failed (the GPU slicer, or a rule it does not implement).
    #[error("{path}: slicing failed: {source}")]
    Slicing {
        /// The target.
        path: PathBuf,
        /// Why.
        #[source]
        source: Box<crate::slice::SliceError>,
    },
    /// The progress callback stopped the build; the target is left alone.
    #[error("{path}: build cancelled")]
    Cancelled {
        /// The target.
        path: PathBuf,
    },
}

impl ArchiveError {
    fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| Self::Io {
            path: path.to_owned(),
            source,
        }
    }

    fn corrupt(path: &Path, what: impl Into<String>) -> Self {
        Self::DataCorruption {
            path: path.to_owned(),
            what: what.into(),
        }
    }
}

/// What to build. The defaults model only what the scene needs: voxels of
/// 1/256 of its diagonal, each direction's grid tight around the scene's
/// projection ([`FrameSizing::default_for`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BuildParams {
    /// Cells per cube face r of the direction set (K = 3r² directions).
    pub direction_resolution: u32,
    /// How frames are sized; `None` picks [`FrameSizing::default_for`] the scene.
    pub sizing: Option<FrameSizing>,
    /// How each frame's columns are encoded.
    pub encoding: EncodingKind,
    /// Which voxels a triangle occupies.
    pub slicing: SliceRule,
    /// Store the proof layers (conservative occupancy where the rule is
    /// another, opaque slabs) that classify segments and certify answers.
    pub proofs: bool,
}

/// The default direction-set resolution: 13 × 13 cells per face, K = 507.
pub const DEFAULT_DIRECTION_RESOLUTION: u32 = 13;

impl Default for BuildParams {
    fn default() -> Self {
        Self {
            direction_resolution: DEFAULT_DIRECTION_RESOLUTION,
            sizing: None,
            encoding: EncodingKind::Runs,
            slicing: SliceRule::default(),
            proofs: true,
        }
    }
}
