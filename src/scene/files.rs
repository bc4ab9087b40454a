//! Every file a scene load touches: the scene file itself and the external
//! buffers of a glTF document, read under one byte budget and, for buffers,
//! confined as [`ExternalFiles`] says.
//!
//! Only regular files are read: the check comes before opening (opening a
//! FIFO blocks) and again on the open handle. Reads stop at the budget, so a
//! file that grows, or lies about its size, costs no more than the limit.
//!
//! Confinement to the scene's folder is checked on canonical paths, which
//! resolves `..` and symlinks; a symlink swapped between that check and the
//! open needs write access to the folder, which a remote client lacks.

use std::fs::{self, File};
use std::io::{self, Read};
use std::path::{Component, Path, PathBuf};

use super::{BufferProblem, ExternalFiles, LoadLimits, SceneProblem};

/// Bytes a scene load may still read from disk.
pub(super) struct ReadBudget {
    left: u64,
}

impl ReadBudget {
    pub(super) fn new(limits: &LoadLimits) -> Self {
        Self {
            left: limits.max_read_bytes,
        }
    }

    /// The whole scene file, which must fit in the budget.
    pub(super) fn read_scene_file(&mut self, path: &Path) -> Result<Vec<u8>, SceneProblem> {
        let limit = self.left;
        let (file, length) = open_regular(path).map_err(|e| match e {
            OpenError::NotAFile => SceneProblem::NotAFile,
            OpenError::Io(e) => SceneProblem::Io(e),
        })?;
        if length > limit {
            return Err(SceneProblem::TooLarge { limit });
        }
        // One byte past the limit tells a file that grew since `length`.
        let bytes = self
            .read(file, length, limit.saturating_add(1))
            .map_err(SceneProblem::Io)?;
        if bytes.len() as u64 > limit {
            return Err(SceneProblem::TooLarge { limit });
        }
        Ok(bytes)
    }

    /// At most `cap` bytes of `file` (whose size was `length` when opened).
    fn read(&mut self, file: File, length: u64, cap: u64) -> io::Result<Vec<u8>> {
        let expected = usize::try_from(length.min(cap)).unwrap_or(0);
        let mut bytes = Vec::with_capacity(expected);
        file.take(cap).read_to_end(&mut bytes)?;
        self.left = self.left.saturating_sub(bytes.len() as u64);
        Ok(bytes)
    }
}

/// Where a glTF document's external buffers may come from.
pub(super) struct BufferFiles {
    rule: ExternalFiles,
    /// The scene file's folder as given (relative uris resolve against it).
    folder: PathBuf,
}

impl BufferFiles {
    pub(super) fn new(scene_file: &Path, rule: ExternalFiles) -> Self {
        let folder = match scene_file.parent() {
            Some(parent) if !parent.as_os_str().is_empty() => parent.to_owned(),
            _ => PathBuf::from("."),
        };
        Self { rule, folder }
    }

    /// The first `byte_length` bytes of the file that `uri` (not a data URI) names.
    ///
    /// Under [`ExternalFiles::SameFolder`] every refusal is the same
    /// [`BufferProblem::NotInFolder`], so that no answer tells whether some
    /// path exists; only [`ExternalFiles::Any`] (the user's own files) says
    /// why a file could not be read.
    pub(super) fn read(
        &self,
        uri: &str,
        byte_length: u64,
        budget: &mut ReadBudget,
    ) -> Result<Vec<u8>, BufferProblem> {
        if self.rule == ExternalFiles::Embedded {
            return Err(BufferProblem::NotEmbedded);
        }
        // Before the path is looked at, so that this answer tells nothing about it.
        if byte_length > budget.left {
            return Err(BufferProblem::OverLimit {
                byte_length,
                left: budget.left,
            });
        }
        let file = match self.rule {
            ExternalFiles::SameFolder => self.inside(uri).ok_or(BufferProblem::NotInFolder)?,
            ExternalFiles::Embedded | ExternalFiles::Any => self.folder.join(percent_decode(uri)),
        };
        let confined = self.rule == ExternalFiles::SameFolder;
        let refusal = |open: OpenError| match open {
            _ if confined => BufferProblem::NotInFolder,
            OpenError::NotAFile => BufferProblem::NotAFile,
            OpenError::Io(e) => BufferProblem::Unreadable(e),
        };
        let (handle, length) = open_regular(&file).map_err(refusal)?;
        budget
            .read(handle, length, byte_length)
            .map_err(|e| refusal(OpenError::Io(e)))
    }

    /// The canonical path `uri` names if it lies inside the scene's folder.
    /// Absolute uris and `..` are refused before the file system is asked.
    fn inside(&self, uri: &str) -> Option<PathBuf> {
        let relative = percent_decode(uri);
        let plain = relative
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
        if !plain {
            return None;
        }
        let folder = self.folder.canonicalize().ok()?;
        let file = folder.join(relative).canonicalize().ok()?;
        file.starts_with(&folder).then_some(file)
    }
}

enum OpenError {
    NotAFile,
    Io(io::Error),
}

/// Open `path` if it is a regular file (after following symlinks), with its length.
fn open_regular(path: &Path) -> Result<(File, u64), OpenError> {
    // Checked before opening, since opening a FIFO waits for a writer.
    if !fs::metadata(path).map_err(OpenError::Io)?.is_file() {
        return Err(OpenError::NotAFile);
    }
    let file = File::open(path).map_err(OpenError::Io)?;
    let metadata = file.metadata().map_err(OpenError::Io)?;
    if !metadata.is_file() {
        return Err(OpenError::NotAFile);
    }
    Ok((file, metadata.len()))
}

/// glTF URIs are percent-encoded (`my%20model.bin` for `my model.bin`).
fn percent_decode(uri: &str) -> PathBuf {
    let mut decoded = Vec::with_capacity(uri.len());
    let mut rest = uri.as_bytes();
    while let Some((&byte, tail)) = rest.split_first() {
        if byte == b'%'
            && let Some(value) = tail.get(..2).and_then(hex_byte)
        {
            decoded.push(value);
            rest = &tail[2..];
        } else {
            decoded.push(byte);
            rest = tail;
        }
    }
    PathBuf::from(String::from_utf8(decoded).unwrap_or_else(|_| uri.to_owned()))
}

/// The byte that two hex digits spell.
fn hex_byte(digits: &[u8]) -> Option<u8> {
    // `from_str_radix` alone would also take a sign (`%+f`).
    if !digits.iter().all(u8::is_ascii_hexdigit) {
        return None;
    }
    u8::from_str_radix(std::str::from_utf8(digits).ok()?, 16).ok()
}
