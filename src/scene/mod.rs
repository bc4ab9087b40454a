//! Scenes: a triangle soup in world space, stored relative to its own centre.
//!
//! Loaders ([`gltf`], [`obj`]) only gather raw world-space triangles and count
//! what they skip; [`Scene::from_world`] is the one place where degenerate and
//! non-finite triangles are dropped, bounds are computed and the content hash
//! is taken, so every format obeys the same rules.
//!
//! Triangles are kept in *local* coordinates: world minus [`Scene::origin`]
//! (the centre of the world bounds), computed in f64 and rounded to f32 once.
//! A scene far from the world origin therefore keeps the precision of one near
//! it, and translating a scene whose coordinates f32 holds exactly changes no
//! local coordinate at all.

pub mod gltf;
pub mod obj;
pub mod samples;

use std::path::Path;

use glam::{DVec3, Vec3};

/// One triangle in local (scene-centred) coordinates.
pub type Triangle = [Vec3; 3];

/// Errors of scene loading.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable glTF file: {message}")]
    Gltf { path: String, message: String },
    #[error("{path}: not a readable OBJ file: {message}")]
    Obj { path: String, message: String },
    #[error("{path}: unknown scene format (expected .gltf, .glb or .obj)")]
    UnknownFormat { path: String },
    #[error("{path}: the scene has no triangles left after dropping {dropped} bad ones")]
    Empty { path: String, dropped: usize },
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
    pub min: DVec3,
    pub max: DVec3,
}

impl Bounds {
    /// The empty bounds, neutral for [`Bounds::grow`].
    pub const EMPTY: Self = Self {
        min: DVec3::splat(f64::INFINITY),
        max: DVec3::splat(f64::NEG_INFINITY),
    };

    pub fn grow(&mut self, p: DVec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    pub fn centre(&self) -> DVec3 {
        (self.min + self.max) * 0.5
    }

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
    /// Load a `.gltf`, `.glb` or `.obj` file.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let (world, stats) = match ext.as_deref() {
            Some("gltf" | "glb") => gltf::read(path)?,
            Some("obj") => obj::read(path)?,
            _ => {
                return Err(SceneError::UnknownFormat {
                    path: path.display().to_string(),
                });
            }
        };
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let scene = Self::from_world(name, &world, stats);
        if scene.triangles.is_empty() {
            return Err(SceneError::Empty {
                path: path.display().to_string(),
                dropped: scene.stats.dropped_degenerate + scene.stats.dropped_non_finite,
            });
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
