//! Scenes: a triangle soup in world space, stored relative to its own centre.
//!
//! Loaders (glTF, OBJ) only gather raw world-space triangles and count
//! what they skip; [`Scene::from_world`] is the one place where degenerate and
//! non-finite triangles are dropped, bounds are computed and the content hash
//! is taken, so every format obeys the same rules.
//!
//! What a file may make the loader read and gather is the caller's
//! [`LoadLimits`]: which external files a glTF document may name, how many
//! triangles its instances may expand to, how many bytes may be read. An
//! upload gets [`ExternalFiles::Embedded`], a scene registered by path
//! [`ExternalFiles::SameFolder`], the CLI [`ExternalFiles::Any`].
//!
//! Triangles are kept in *local* coordinates: world minus [`Scene::origin`]
//! (the centre of the world bounds), computed in f64 and rounded to f32 once.
//! A scene far from the world origin therefore keeps the precision of one near
//! it, and translating a scene whose coordinates f32 holds exactly changes no
//! local coordinate at all.

mod files;
mod gltf;
mod obj;
pub mod samples;

use std::path::Path;

use glam::{DVec3, Vec3};

/// One triangle in local (scene-centred) coordinates.
pub type Triangle = [Vec3; 3];

/// What a scene file may make the loader read and gather. A scene file is
/// input like any other: it names the files it wants read and how many
/// triangles it expands to, and a server must not let an upload choose.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoadLimits {
    /// Which files a glTF document's buffers may name.
    pub external_files: ExternalFiles,
    /// Triangles once every mesh instance is placed, counted from the
    /// document's declared sizes before any triangle is gathered (a small
    /// file can instance one mesh a million times). Also the most values
    /// (objects and array elements) a glTF document's JSON may hold, since
    /// parsing one costs up to some 250 bytes, as gathering a triangle
    /// costs about 100: a limit on one memory scale serves both.
    pub max_triangles: usize,
    /// Bytes read from disk in all: the scene file and its external buffers.
    pub max_read_bytes: u64,
}

impl LoadLimits {
    /// Triangles of [`LoadLimits::default`]: some 10 GB once gathered, far
    /// beyond any scene the crate builds in reasonable time.
    pub const DEFAULT_MAX_TRIANGLES: usize = 100_000_000;
    /// Bytes of [`LoadLimits::default`].
    pub const DEFAULT_MAX_READ_BYTES: u64 = 4 << 30;

    /// Refuse `triangles` (saturated on overflow) beyond the limit.
    fn check_triangles(&self, triangles: u64) -> Result<(), SceneProblem> {
        if triangles > self.max_triangles as u64 {
            return Err(SceneProblem::TooManyTriangles {
                triangles,
                limit: self.max_triangles,
            });
        }
        Ok(())
    }
}

/// The safe policy: embedded buffers only, with generous size limits.
impl Default for LoadLimits {
    fn default() -> Self {
        Self {
            external_files: ExternalFiles::Embedded,
            max_triangles: Self::DEFAULT_MAX_TRIANGLES,
            max_read_bytes: Self::DEFAULT_MAX_READ_BYTES,
        }
    }
}

/// Which files a glTF document's buffers may name. Images are never read,
/// whatever the rule, nor are OBJ material libraries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExternalFiles {
    /// `data:` URIs and the GLB binary chunk only: for uploads, whose
    /// sender may not read the host's files.
    Embedded,
    /// Regular files inside the scene file's own folder, after resolving
    /// `..` and symlinks: for scenes registered by path, whose folder was
    /// chosen by the operator but whose contents may not be.
    SameFolder,
    /// Any path, relative to the scene file's folder: for the CLI, where the
    /// files are the user's own.
    Any,
}

/// A scene that could not be loaded: the file as given, and what went wrong.
///
/// The path is the caller's own; [`SceneError::public_message`] leaves it
/// out for answers to a remote client. No problem names any other host path:
/// buffer problems quote the uri as the file wrote it.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {problem}")]
pub struct SceneError {
    /// The file, as given.
    pub path: String,
    /// What is wrong with it.
    pub problem: SceneProblem,
}

impl SceneError {
    /// The message without the scene file's path.
    pub fn public_message(&self) -> String {
        self.problem.to_string()
    }
}

/// What went wrong loading a scene file.
#[derive(Debug, thiserror::Error)]
pub enum SceneProblem {
    /// The scene file itself could not be read.
    #[error("{0}")]
    Io(#[source] std::io::Error),
    /// Not a regular file (a folder, a device, ...).
    #[error("not a regular file")]
    NotAFile,
    /// The file is larger than the read limit.
    #[error("larger than the read limit of {limit} bytes")]
    TooLarge {
        /// [`LoadLimits::max_read_bytes`].
        limit: u64,
    },
    /// The glTF parser's complaint.
    #[error("not a readable glTF file: {0}")]
    Gltf(String),
    /// The OBJ parser's complaint.
    #[error("not a readable OBJ file: {0}")]
    Obj(String),
    /// An extension other than `.gltf`, `.glb` or `.obj`.
    #[error("unknown scene format (expected .gltf, .glb or .obj)")]
    UnknownFormat,
    /// A glTF buffer that may not or cannot be read.
    #[error("buffer {index}: uri {uri:?} {problem}")]
    Buffer {
        /// The buffer's index in the document.
        index: usize,
        /// The uri as written, shortened (a data URI holds the whole buffer).
        uri: String,
        /// Why it is refused.
        problem: BufferProblem,
    },
    /// The JSON could hold more values than the triangle limit: refused before parsing.
    #[error("the glTF JSON holds up to {values} values, more than the limit of {limit}")]
    JsonTooLarge {
        /// Values it may hold, counted from its commas and brackets.
        values: u64,
        /// [`LoadLimits::max_triangles`], which bounds them too.
        limit: usize,
    },
    /// The instances expand to too many triangles.
    #[error("{triangles} triangles once every instance is placed, more than the limit of {limit}")]
    TooManyTriangles {
        /// Triangles once every instance is placed.
        triangles: u64,
        /// [`LoadLimits::max_triangles`].
        limit: usize,
    },
    /// Nothing to slice.
    #[error("the scene has no triangles left after dropping {dropped} bad ones")]
    Empty {
        /// Degenerate and non-finite triangles dropped.
        dropped: usize,
    },
}

/// Why a glTF buffer was not loaded.
#[derive(Debug, thiserror::Error)]
pub enum BufferProblem {
    /// Uploads may only embed their buffers.
    #[error("is not an embedded data: buffer")]
    NotEmbedded,
    /// A registered scene's buffers stay in its folder.
    #[error("does not name a regular file inside the scene's folder")]
    NotInFolder,
    /// Not a regular file.
    #[error("does not name a regular file")]
    NotAFile,
    /// The file could not be read.
    #[error("cannot be read: {0}")]
    Unreadable(#[source] std::io::Error),
    /// The buffer would cross the read limit.
    #[error("declares {byte_length} bytes, more than the {left} left of the read limit")]
    OverLimit {
        /// Bytes it declares.
        byte_length: u64,
        /// Bytes left of the limit.
        left: u64,
    },
    /// The decoded data does not match the declared length.
    #[error("holds {decoded} bytes, which its byteLength {byte_length} does not match")]
    WrongLength {
        /// Bytes decoded.
        decoded: usize,
        /// Bytes declared.
        byte_length: usize,
    },
    /// The base64 or the media type of a data URI is wrong.
    #[error("is a bad data URI: {0}")]
    BadDataUri(String),
}

/// What a loader read and what it left out.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadStats {
    /// Triangles read from the file (kept + dropped).
    pub triangles_read: usize,
    /// Triangles dropped because their area is zero (repeated or collinear vertices).
    pub dropped_degenerate: usize,
    /// Triangles dropped because a vertex is NaN or infinite.
    pub dropped_non_finite: usize,
    /// Primitives skipped because they hold points or lines, not triangles.
    pub skipped_point_line_primitives: usize,
    /// Mesh instances (node × mesh) that contributed triangles.
    pub mesh_instances: usize,
    /// Non-fatal problems met while loading (unknown extensions, missing images, ...).
    pub warnings: Vec<String>,
}

impl LoadStats {
    /// Triangles kept in the scene.
    pub fn kept(&self) -> usize {
        self.triangles_read - self.dropped_degenerate - self.dropped_non_finite
    }
}

/// Axis-aligned bounds in f64.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Lower corner.
    pub min: DVec3,
    /// Upper corner.
    pub max: DVec3,
}

impl Bounds {
    /// The empty bounds, neutral for [`Bounds::grow`].
    pub const EMPTY: Self = Self {
        min: DVec3::splat(f64::INFINITY),
        max: DVec3::splat(f64::NEG_INFINITY),
    };

    /// Grow to include `p`.
    pub fn grow(&mut self, p: DVec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// The centre, (min + max) / 2.
    pub fn centre(&self) -> DVec3 {
        (self.min + self.max) * 0.5
    }

    /// Extent along each axis.
    pub fn size(&self) -> DVec3 {
        self.max - self.min
    }

    /// Length of the diagonal.
    pub fn diagonal(&self) -> f64 {
        self.size().length()
    }

    /// The bounds scaled about their centre by `factor` (1.1 enlarges by 10%).
    pub fn scaled(&self, factor: f64) -> Self {
        let half = self.size() * (0.5 * factor);
        Self {
            min: self.centre() - half,
            max: self.centre() + half,
        }
    }

    /// The same bounds moved by `offset`.
    pub fn translated(&self, offset: DVec3) -> Self {
        Self {
            min: self.min + offset,
            max: self.max + offset,
        }
    }
}

/// A loaded scene: local triangles, their world placement, and load statistics.
#[derive(Clone, Debug)]
pub struct Scene {
    /// File stem or given name.
    pub name: String,
    /// World position of local coordinate zero: the centre of the world bounds.
    pub origin: DVec3,
    /// Triangles in local coordinates (world − origin).
    pub triangles: Vec<Triangle>,
    /// Bounds of the triangles in local coordinates.
    pub local_bounds: Bounds,
    /// What the loader read and dropped.
    pub stats: LoadStats,
    /// BLAKE3 of the kept world-space triangles (f64, little endian), in hex.
    pub content_hash: String,
}

impl Scene {
    /// Load a `.gltf`, `.glb` or `.obj` file of the user's own: external
    /// buffers may be anywhere, within the default size limits.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let limits = LoadLimits {
            external_files: ExternalFiles::Any,
            ..LoadLimits::default()
        };
        Self::load_with(path, &limits)
    }

    /// Load a `.gltf`, `.glb` or `.obj` file within `limits`.
    pub fn load_with(path: &Path, limits: &LoadLimits) -> Result<Self, SceneError> {
        let error = |problem| SceneError {
            path: path.display().to_string(),
            problem,
        };
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let (world, stats) = match ext.as_deref() {
            Some("gltf" | "glb") => gltf::read(path, limits),
            Some("obj") => obj::read(path, limits),
            _ => Err(SceneProblem::UnknownFormat),
        }
        .map_err(error)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let scene = Self::from_world(name, &world, stats);
        if scene.triangles.is_empty() {
            return Err(error(SceneProblem::Empty {
                dropped: scene.stats.dropped_degenerate + scene.stats.dropped_non_finite,
            }));
        }
        Ok(scene)
    }

    /// Build a scene from world-space triangles, dropping non-finite ones and
    /// those whose area is zero once rounded to local f32 coordinates.
    /// `stats.triangles_read` is set to `world.len()`.
    pub fn from_world(name: impl Into<String>, world: &[[DVec3; 3]], mut stats: LoadStats) -> Self {
        stats.triangles_read = world.len();
        let finite: Vec<&[DVec3; 3]> = world
            .iter()
            .filter(|tri| tri.iter().all(|p| p.is_finite()))
            .collect();
        stats.dropped_non_finite = world.len() - finite.len();
        stats.dropped_degenerate = 0;
        let mut bounds = Bounds::EMPTY;
        finite
            .iter()
            .flat_map(|tri| tri.iter())
            .for_each(|&p| bounds.grow(p));
        let origin = if finite.is_empty() {
            DVec3::ZERO
        } else {
            bounds.centre()
        };
        let mut hasher = blake3::Hasher::new();
        let mut triangles = Vec::with_capacity(finite.len());
        for tri in finite {
            let local = tri.map(|p| (p - origin).as_vec3());
            if is_degenerate(&local) {
                stats.dropped_degenerate += 1;
                continue;
            }
            for p in tri {
                hasher.update(bytemuck::cast_slice(&p.to_array()));
            }
            triangles.push(local);
        }
        let local_bounds = local_bounds(&triangles);
        Self {
            name: name.into(),
            origin,
            triangles,
            local_bounds,
            stats,
            content_hash: hasher.finalize().to_hex().to_string(),
        }
    }

    /// Bounds in world coordinates.
    pub fn world_bounds(&self) -> Bounds {
        self.local_bounds.translated(self.origin)
    }

    /// A world-space point in local coordinates.
    pub fn to_local(&self, world: DVec3) -> DVec3 {
        world - self.origin
    }
}

/// A triangle is degenerate when its f32 vertices span zero area (computed in
/// f64, where the cross product of f32 differences is exact enough to tell).
pub fn is_degenerate(tri: &Triangle) -> bool {
    let [a, b, c] = tri.map(|p| p.as_dvec3());
    (b - a).cross(c - a).length_squared() == 0.0
}

fn local_bounds(triangles: &[Triangle]) -> Bounds {
    let mut bounds = Bounds::EMPTY;
    for p in triangles.iter().flatten() {
        bounds.grow(p.as_dvec3());
    }
    bounds
}
