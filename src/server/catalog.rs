//! The scenes a server knows: where each comes from, its state, and its
//! current archive. [`Catalog`] owns every change of them, each under its
//! one lock, so a check and the change it guards are one step.
//!
//! A ready scene's archive sits behind an `Arc`: a query batch clones it once
//! and reads it to the end, while a rebuild swaps in a new one — batches in
//! flight finish on the old archive, new batches see the new one. A build
//! swaps in only while it is still its scene's latest job.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock, RwLock, RwLockReadGuard, RwLockWriteGuard};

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

    /// Bytes of the exact reference, if built.
    pub fn reference_bytes(&self) -> Option<u64> {
        match self.reference.get()? {
            Ok(reference) => Some(reference.size_bytes() as u64),
            Err(_) => None,
        }
    }
}

/// Every scene, by name, and the scenes found at start.
#[derive(Default)]
pub struct Catalog {
    scenes: RwLock<BTreeMap<String, SceneEntry>>,
    /// Scenes found at start: `/readyz` waits until none of them is building.
    initial: RwLock<Vec<String>>,
}

/// Why a scene cannot answer queries now.
#[derive(Debug, thiserror::Error)]
pub enum Unavailable {
    #[error("no scene {0:?}")]
    NoScene(String),
    #[error("scene {name} failed: {reason}")]
    Failed { name: String, reason: String },
    #[error("scene {0} is building")]
    Building(String),
}

/// Why a new scene's name was not taken.
#[derive(Debug, PartialEq, Eq)]
pub enum Refused {
    /// A scene of that name exists.
    Exists,
    /// The server holds `limits.scenes` scenes.
    Full,
}

/// Why a finished build was not installed.
#[derive(Debug, thiserror::Error)]
pub enum InstallError {
    #[error("the scene was deleted or rebuilt while this build ran")]
    Stale,
    #[error("could not move the archive into place: {0}")]
    Rename(#[from] crate::archive::ArchiveError),
}

impl Catalog {
    fn read(&self) -> RwLockReadGuard<'_, BTreeMap<String, SceneEntry>> {
        self.scenes.read().unwrap_or_else(|e| e.into_inner())
    }

    fn write(&self) -> RwLockWriteGuard<'_, BTreeMap<String, SceneEntry>> {
        self.scenes.write().unwrap_or_else(|e| e.into_inner())
    }

    /// Register the scenes found at start (building until opened or built).
    pub fn register_initial(&self, found: &[(String, PathBuf)]) {
        let mut scenes = self.write();
        for (name, source) in found {
            scenes
                .entry(name.clone())
                .or_insert_with(|| SceneEntry::building(name, source));
        }
        *self.initial.write().unwrap_or_else(|e| e.into_inner()) =
            found.iter().map(|(n, _)| n.clone()).collect();
    }

    /// Take `name` for a new scene from `source` while fewer than `most`
    /// scenes are known: the reservation's id.
    pub fn insert_new(&self, name: &str, source: &Path, most: usize) -> Result<u64, Refused> {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let mut scenes = self.write();
        if scenes.contains_key(name) {
            return Err(Refused::Exists);
        }
        if scenes.len() >= most {
            return Err(Refused::Full);
        }
        let id = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let entry = SceneEntry {
            reservation: Some(id),
            ..SceneEntry::building(name, source)
        };
        scenes.insert(name.to_owned(), entry);
        Ok(id)
    }

    /// Give back reservation `id` of [`Self::insert_new`] if `name` still
    /// holds it: a name deleted and taken again meanwhile is another's.
    pub fn withdraw_new(&self, name: &str, id: u64) {
        let mut scenes = self.write();
        if scenes.get(name).is_some_and(|e| e.reservation == Some(id)) {
            scenes.remove(name);
        }
    }

    /// Put a reserved scene's file in place with `install`, while `name`
    /// still holds reservation `id` and under the catalog's lock, so a
    /// deletion comes wholly before (`Ok(false)`: nothing installed) or
    /// wholly after.
    pub fn install_new<E>(
        &self,
        name: &str,
        id: u64,
        install: impl FnOnce() -> Result<(), E>,
    ) -> Result<bool, E> {
        let mut scenes = self.write();
        let Some(entry) = scenes.get_mut(name).filter(|e| e.reservation == Some(id)) else {
            return Ok(false);
        };
        install()?;
        entry.reservation = None;
        Ok(true)
    }

    /// Forget a scene; its entry as it was.
    pub fn remove(&self, name: &str) -> Option<SceneEntry> {
        self.write().remove(name)
    }

    pub fn contains(&self, name: &str) -> bool {
        self.read().contains_key(name)
    }

    /// The scene file of `name`; none yet while the request that reserved the
    /// name checks it, so nothing builds a scene before it is installed.
    pub fn source(&self, name: &str) -> Option<PathBuf> {
        let scenes = self.read();
        let entry = scenes.get(name).filter(|e| e.reservation.is_none())?;
        Some(entry.source.clone())
    }

    /// What the API reports of every scene, or of one.
    pub fn infos(&self) -> Vec<SceneInfo> {
        self.read().values().map(SceneEntry::info).collect()
    }

    pub fn info(&self, name: &str) -> Option<SceneInfo> {
        self.read().get(name).map(SceneEntry::info)
    }

    /// The archive queries of `name` read now, or why there is none.
    pub fn ready(&self, name: &str) -> Result<Arc<Loaded>, Unavailable> {
        let scenes = self.read();
        let entry = scenes
            .get(name)
            .ok_or_else(|| Unavailable::NoScene(name.to_owned()))?;
        match (&entry.loaded, &entry.state) {
            (Some(loaded), _) => Ok(loaded.clone()),
            (None, SceneState::Failed(reason)) => Err(Unavailable::Failed {
                name: name.to_owned(),
                reason: reason.clone(),
            }),
            (None, _) => Err(Unavailable::Building(name.to_owned())),
        }
    }

    /// Scenes found at start that are still building.
    pub fn initial_building(&self) -> Vec<String> {
        let initial = self.initial.read().unwrap_or_else(|e| e.into_inner());
        let scenes = self.read();
        initial
            .iter()
            .filter(|n| {
                scenes
                    .get(*n)
                    .is_some_and(|e| e.state == SceneState::Building)
            })
            .cloned()
            .collect()
    }

    /// Bytes of every archive served.
    pub fn mapped_bytes(&self) -> usize {
        self.read()
            .values()
            .filter_map(|e| e.loaded.as_ref())
            .map(|l| l.archive.size_bytes())
            .sum()
    }

    /// Job `job` now builds `name` (the scene's latest): its scene file and
    /// the job it supersedes, if one was queued or running; `None` when the
    /// scene is gone.
    pub fn begin_build(&self, name: &str, job: u64) -> Option<(PathBuf, Option<u64>)> {
        let mut scenes = self.write();
        let entry = scenes.get_mut(name).filter(|e| e.reservation.is_none())?;
        let superseded = entry.job.replace(job);
        if entry.loaded.is_none() {
            entry.state = SceneState::Building;
        }
        Some((entry.source.clone(), superseded))
    }

    /// Install job `job`'s archive, staged at `staged`, as scene `name`'s at
    /// `target`: only while the job is still the scene's latest (checked and
    /// swapped under one lock, so a delete cannot slip between); a stale
    /// build's file is removed.
    pub fn install(
        &self,
        name: &str,
        job: u64,
        staged: &Path,
        target: &Path,
        loaded: impl FnOnce(&SceneEntry) -> Loaded,
    ) -> Result<(), InstallError> {
        let mut scenes = self.write();
        let result = match scenes.get_mut(name).filter(|e| e.job == Some(job)) {
            None => Err(InstallError::Stale),
            Some(entry) => crate::archive::rename_durably(staged, target)
                .map(|()| {
                    entry.loaded = Some(Arc::new(loaded(entry)));
                    entry.state = SceneState::Ready;
                    entry.job = None;
                })
                .map_err(InstallError::from),
        };
        drop(scenes);
        if result.is_err() {
            let _ = std::fs::remove_file(staged);
        }
        result
    }

    /// Job `job` of `name` ended without an archive: a scene with none to
    /// serve is failed with `reason`, if the job was still its latest.
    pub fn build_ended(&self, name: &str, job: u64, reason: impl FnOnce() -> String) {
        let mut scenes = self.write();
        if let Some(entry) = scenes.get_mut(name).filter(|e| e.job == Some(job)) {
            entry.job = None;
            if entry.loaded.is_none() {
                entry.state = SceneState::Failed(reason());
            }
        }
    }

    /// Serve the archive found at start for `name`.
    pub fn open(&self, name: &str, loaded: impl FnOnce(&SceneEntry) -> Loaded) {
        if let Some(entry) = self.write().get_mut(name) {
            entry.loaded = Some(Arc::new(loaded(entry)));
            entry.state = SceneState::Ready;
        }
    }

    /// Fail `name` with `reason` unless it has an archive to serve.
    pub fn fail_unless_served(&self, name: &str, reason: String) {
        if let Some(entry) = self.write().get_mut(name).filter(|e| e.loaded.is_none()) {
            entry.state = SceneState::Failed(reason);
        }
    }

    /// Fail `name` with `reason` (its archive cannot be opened).
    pub fn fail(&self, name: &str, reason: String) {
        if let Some(entry) = self.write().get_mut(name) {
            entry.state = SceneState::Failed(reason);
        }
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
    /// The request that took the name and checks its file, until installed.
    pub reservation: Option<u64>,
}

/// Where a scene stands, as the API reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SceneStatus {
    /// Its archive is being built (or loaded).
    Building,
    /// Its archive is served.
    Ready,
    /// Its last build failed (see `error`).
    Failed,
}

/// What the API reports of a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SceneInfo {
    /// The scene's name (its file stem).
    pub name: String,
    /// Building, ready or failed.
    pub state: SceneStatus,
    /// Why it failed, when it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The job building it, while one is queued or running.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<u64>,
    /// The served archive, when ready.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub archive: Option<ArchiveInfo>,
}

/// The served archive of a scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ArchiveInfo {
    /// Triangles the scene kept.
    pub triangles: u64,
    /// World-space bounds.
    pub bounds: [[f64; 3]; 2],
    /// Size of the archive file.
    pub archive_bytes: usize,
    /// K, the directions.
    pub directions: u32,
    /// Cells per cube face r (K = 3r²).
    pub direction_resolution: u32,
    /// Pixels along the longer image side of the largest frame, and its slices.
    pub max_resolution: u32,
    /// Slices of the largest frame.
    pub max_slices: u32,
    /// The columns' encoding (`bits`, `depth-tree`, `runs`).
    pub encoding: String,
    /// The slicing rule (`conservative`, `sampled`).
    pub slicing: String,
    /// Seconds its build took, when this server built it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub build_seconds: Option<f64>,
    /// The archive holds proof layers: segment queries may ask for a `mode`.
    pub proofs: bool,
    /// Bytes of the exact reference (BVH and triangles) once a query built
    /// it (`exact`, a `mode`, a render).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_bytes: Option<u64>,
}

impl SceneEntry {
    fn building(name: &str, source: &Path) -> Self {
        Self {
            name: name.to_owned(),
            source: source.to_owned(),
            state: SceneState::Building,
            loaded: None,
            job: None,
            reservation: None,
        }
    }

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
        proofs: archive.index().proofs.is_some(),
        reference_bytes: loaded.reference_bytes(),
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
