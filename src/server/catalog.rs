//! The scenes a server knows: where each comes from, its state, and its
//! current archive.
//!
//! A ready scene's archive sits behind an `Arc`: a query batch clones it once
//! and reads it to the end, while a rebuild swaps in a new one — batches in
//! flight finish on the old archive, new batches see the new one.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use serde::{Deserialize, Serialize};

use crate::archive::Archive;
use crate::reference::Reference;
use crate::scene::{LoadLimits, Scene};

/// Where a scene stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SceneState {
    Building,
    Ready,
    Failed(String),
}

/// An open archive and, once asked for, the exact reference of its scene.
pub struct Loaded {
    pub archive: Archive,
    reference: OnceLock<Result<Arc<Reference>, String>>,
    pub build_seconds: Option<f64>,
    /// How the scene file may be read again for the reference.
    scene_limits: LoadLimits,
}

impl Loaded {
    pub fn new(archive: Archive, build_seconds: Option<f64>, scene_limits: LoadLimits) -> Self {
        Self {
            archive,
            reference: OnceLock::new(),
            build_seconds,
            scene_limits,
        }
    }

    /// The exact reference, built from `source` on first use (checked to be
    /// the scene the archive was built from).
    pub fn reference(&self, source: &Path) -> Result<Arc<Reference>, String> {
        self.reference
            .get_or_init(|| {
                let scene =
                    Scene::load_with(source, &self.scene_limits).map_err(|e| e.public_message())?;
                if !self.archive.built_from(&scene) {
                    return Err("the scene file changed since its archive was built".into());
                }
                Ok(Arc::new(Reference::new(&scene)))
            })
            .clone()
    }
}

/// One scene of the catalog.
pub struct SceneEntry {
    pub name: String,
    /// The scene file.
    pub source: PathBuf,
    pub state: SceneState,
    /// The archive queries read; kept while a rebuild runs.
    pub loaded: Option<Arc<Loaded>>,
    /// The job building it, if one is queued or running.
    pub job: Option<u64>,
}

/// Where a scene stands, as the API reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SceneStatus {
    Building,
    Ready,
    Failed,
}

/// What the API reports of a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SceneInfo {
    pub name: String,
    pub state: SceneStatus,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The job building it, while one is queued or running.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub archive: Option<ArchiveInfo>,
}

/// The served archive of a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ArchiveInfo {
    pub triangles: u64,
    /// World-space bounds.
    pub bounds: [[f64; 3]; 2],
    pub archive_bytes: usize,
    pub directions: u32,
    pub direction_resolution: u32,
    /// Pixels along the longer image side of the largest frame, and its slices.
    pub max_resolution: u32,
    pub max_slices: u32,
    pub encoding: String,
    pub slicing: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub build_seconds: Option<f64>,
}

impl SceneEntry {
    pub fn info(&self) -> SceneInfo {
        let (state, error) = match &self.state {
            SceneState::Building => (SceneStatus::Building, None),
            SceneState::Ready => (SceneStatus::Ready, None),
            SceneState::Failed(reason) => (SceneStatus::Failed, Some(reason.clone())),
        };
        SceneInfo {
            name: self.name.clone(),
            state,
            error,
            job: self.job,
            archive: self.loaded.as_ref().map(|l| archive_info(l)),
        }
    }
}

fn archive_info(loaded: &Loaded) -> ArchiveInfo {
    let archive = &loaded.archive;
    let h = archive.header();
    let origin = glam::DVec3::from_array(h.origin);
    let frames = &archive.index().frames;
    ArchiveInfo {
        triangles: h.triangle_count,
        bounds: [
            (glam::DVec3::from_array(h.bounds_min) + origin).to_array(),
            (glam::DVec3::from_array(h.bounds_max) + origin).to_array(),
        ],
        archive_bytes: archive.size_bytes(),
        directions: h.directions,
        direction_resolution: h.direction_resolution,
        max_resolution: frames.iter().map(|f| f.nu.max(f.nv)).max().unwrap_or(0),
        max_slices: frames.iter().map(|f| f.slices).max().unwrap_or(0),
        encoding: archive.encoding().name().into(),
        slicing: format!("{:?}", archive.slicing()).to_lowercase(),
        build_seconds: loaded.build_seconds,
    }
}

/// Scene files in `folder`: (name, path) by file stem, sorted; hidden files
/// (the server's own temporary files among them) are never scenes.
pub fn scene_files(folder: &Path) -> Vec<(String, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return Vec::new();
    };
    let mut files: Vec<(String, PathBuf)> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| !n.to_string_lossy().starts_with('.'))
        })
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "glb" | "gltf" | "obj"))
        })
        .filter_map(|p| Some((p.file_stem()?.to_str()?.to_owned(), p)))
        .collect();
    files.sort();
    files
}

/// A scene name is a plain file stem: letters, digits, `-`, `_`, `.`, not starting with `.`.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}
