//! The background worker: loads the catalog at start and runs build jobs off
//! the request path, a bounded number at a time.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use super::AppState;
use super::catalog::{InstallError, Loaded, scene_files};
use super::config::GpuMode;
use super::jobs::{BuildRequest, Job, JobInfo, JobState};
use super::registry;
use crate::archive::{
    self, Archive, ArchiveError, BuildEstimate, BuildParams, BuildReport, Residence, Verify,
};
use crate::frame::FrameSizing;
use crate::scene::{ExternalFiles, LoadLimits, Scene, SceneError};
#[cfg(feature = "gpu")]
use crate::slice::gpu::GpuSlicer;
use crate::slice::{SliceRule, Slicer};

/// Register every scene file of the scenes and uploads folders and every
/// scene registered by path; open their archives in the background,
/// building those missing or stale. Leftovers of builds and uploads that a
/// crash interrupted are removed first. Interrupted jobs are re-queued when
/// the configuration says so, unless they crashed the server too often.
pub fn load_catalog(state: &Arc<AppState>) {
    let archives = &state.config.storage.archives;
    let uploads = super::uploads_folder(&state.config);
    for folder in [
        archives,
        &uploads,
        &archives.join("jobs"),
        &archives.join("registered"),
    ] {
        sweep_leftovers(folder);
    }
    let mut found: Vec<(String, PathBuf)> = scene_files(&state.config.storage.scenes);
    found.extend(scene_files(&super::uploads_folder(&state.config)));
    found.extend(registry::load(state));
    state.catalog.register_initial(&found);
    let state = state.clone();
    tokio::task::spawn_blocking(move || {
        let mut interrupted =
            std::mem::take(&mut *state.interrupted.lock().unwrap_or_else(|e| e.into_inner()));
        for (name, source) in found {
            let resumed = interrupted
                .iter()
                .rposition(|j| j.scene == name)
                .map(|k| interrupted.remove(k));
            open_or_build(&state, &name, &source, resumed);
        }
        for job in interrupted {
            resume(&state, job);
        }
    });
}

/// Remove what a crash left behind in `folder`: temporary files of builds,
/// uploads and job records (all named with a leading `.`), and the check
/// files of uploads from before they were named so.
fn sweep_leftovers(folder: &Path) {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return;
    };
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let leftover = (name.starts_with('.') && path.is_file())
            || name.ends_with(".check.glb")
            || name.ends_with(".glb.tmp");
        if leftover {
            match std::fs::remove_file(&path) {
                Ok(()) => tracing::info!(
                    file = name,
                    "removed a leftover of an interrupted build or upload"
                ),
                Err(e) => {
                    tracing::warn!(file = name, error = %e, "could not remove a leftover file")
                }
            }
        }
    }
}

/// Open a scene's archive if it is current; otherwise build it, continuing
/// the scene's interrupted job `resumed` if there is one.
fn open_or_build(state: &Arc<AppState>, name: &str, source: &Path, resumed: Option<JobInfo>) {
    let path = state.archive_path(name);
    if !path.exists() {
        return rebuild_after_stop(state, name, resumed, true);
    }
    match Archive::open_in(&path, Verify::AtOpen, residence(state)) {
        Ok(archive) => {
            let current = load_scene(state, source).map(|s| archive.built_from(&s));
            if matches!(current, Ok(false)) {
                tracing::info!(
                    scene = name,
                    "scene file changed since its archive was built: rebuilding"
                );
                return rebuild_after_stop(state, name, resumed, true);
            }
            tracing::info!(scene = name, bytes = archive.size_bytes(), "archive loaded");
            state.catalog.open(name, |entry| {
                Loaded::new(archive, None, load_limits(state, &entry.source))
            });
        }
        Err(e) => {
            tracing::error!(scene = name, error = %e, "archive unusable; the scene is failed until rebuilt");
            state.catalog.fail(name, e.to_string());
        }
    }
    rebuild_after_stop(state, name, resumed, false);
}

/// Continue after a stop: re-queue the scene's interrupted job (when
/// `workers.requeue_interrupted`), or a default build when `needed` and
/// there is none to re-queue. The count of crashes (stops that were no clean
/// shutdown) carries over, and a scene whose builds crashed the server
/// `limits.build_attempts` times is failed instead, so a build that kills
/// the server cannot crash-loop it.
fn resume(state: &Arc<AppState>, job: JobInfo) {
    let name = job.scene.clone();
    if state.catalog.contains(&name) {
        rebuild_after_stop(state, &name, Some(job), false);
    }
}

fn rebuild_after_stop(
    state: &Arc<AppState>,
    name: &str,
    interrupted: Option<JobInfo>,
    needed: bool,
) {
    let crashes = interrupted.as_ref().map_or(0, |j| j.crashes);
    let requeue = state.config.workers.requeue_interrupted;
    let params = match interrupted {
        Some(job) if requeue => job.params,
        _ if needed => BuildRequest::default(),
        _ => return,
    };
    if crashes >= state.config.limits.build_attempts {
        let reason = format!(
            "the server stopped {crashes} times while building this scene; not re-queued (submit a build to retry)"
        );
        tracing::error!(scene = name, "{reason}");
        state.catalog.fail_unless_served(name, reason);
        return;
    }
    tracing::info!(scene = name, crashes, "building after a stop");
    submit_with(state, name, params, crashes);
}

/// Queue a build of scene `name`; the scene keeps serving its current archive meanwhile.
pub fn submit(state: &Arc<AppState>, name: &str, request: BuildRequest) -> JobInfo {
    submit_with(state, name, request, 0)
}

/// [`submit`] a build that follows `crashes` runs of it that ended in a crash.
fn submit_with(state: &Arc<AppState>, name: &str, request: BuildRequest, crashes: u32) -> JobInfo {
    let job = state.jobs.create(name, request, crashes);
    let info = job.info();
    let Some((source, superseded)) = state.catalog.begin_build(name, info.id) else {
        return state.jobs.update(&job, |i| {
            i.state = JobState::Failed;
            i.error = Some(format!("no scene {name}"));
        });
    };
    // Only the latest build of a scene is ever installed: stop the one it
    // replaces instead of letting it run to a discarded end.
    if let Some(older) = superseded.and_then(|id| state.jobs.get(id)) {
        state.jobs.cancel(&older);
    }
    let state = state.clone();
    tokio::spawn(async move {
        let Ok(_permit) = state.builds.clone().acquire_owned().await else {
            return;
        };
        if job.cancel_requested() {
            finish(&state, &job, Err(BuildError::Cancelled));
            return;
        }
        let worker_state = state.clone();
        let worker_job = job.clone();
        let result =
            tokio::task::spawn_blocking(move || run_build(&worker_state, &worker_job, &source))
                .await;
        let result = result.unwrap_or_else(|e| Err(BuildError::Panicked(e.to_string())));
        finish(&state, &job, result);
    });
    info
}

/// Why a build was refused or ended without an archive.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("not a usable scene: {}", .0.public_message())]
    Scene(#[from] SceneError),
    #[error("invalid build parameters: {0}")]
    Params(String),
    #[error(
        "the build would need about {} bytes of memory, over limits.build_memory = {limit} ({estimate})",
        .estimate.peak_memory_bytes
    )]
    OverMemory { estimate: BuildEstimate, limit: u64 },
    #[error(
        "the build would take about {:.0} s of CPU time, over limits.build_seconds = {limit} ({estimate})",
        .estimate.cpu_seconds
    )]
    OverTime { estimate: BuildEstimate, limit: f64 },
    #[error(
        "workers.gpu = require, but the GPU slicer implements the conservative rule only: build with slicing = conservative"
    )]
    GpuRule,
    #[error("workers.gpu = require: {0}")]
    NoGpu(String),
    #[error("cancelled")]
    Cancelled,
    #[error(transparent)]
    Install(#[from] InstallError),
    #[error(transparent)]
    Archive(ArchiveError),
    #[error("the build panicked: {0}")]
    Panicked(String),
}

impl From<ArchiveError> for BuildError {
    fn from(e: ArchiveError) -> Self {
        match e {
            ArchiveError::Cancelled { .. } => Self::Cancelled,
            e => Self::Archive(e),
        }
    }
}

impl BuildError {
    /// The job state a build that ended so is recorded with.
    fn job_state(&self) -> JobState {
        match self {
            Self::Cancelled | Self::Install(InstallError::Stale) => JobState::Cancelled,
            _ => JobState::Failed,
        }
    }
}

/// Slice, encode and write the archive to the job's own staging file; open
/// it. [`finish`] moves it into place if the job is still the scene's.
fn run_build(
    state: &AppState,
    job: &Job,
    source: &Path,
) -> Result<(Archive, BuildReport), BuildError> {
    state.jobs.update(job, |i| i.state = JobState::Running);
    let info = job.info();
    let scene = load_scene(state, source)?;
    let params = resolve(&state.config.build, &info.params, &scene)?;
    check_budget(&state.config.limits, &scene, &params)?;
    let slicer = slicer_for(state, params.slicing)?;
    state.jobs.update(job, |i| i.slicer = slicer.describe());
    let staged = staging_path(state, &info);
    let report = archive::build_with(&scene, &params, &slicer, &staged, |p| {
        job.progress(p.directions_done, p.directions_total);
        if job.cancel_requested() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })?;
    let archive =
        Archive::open_in(&staged, Verify::AtOpen, residence(state)).inspect_err(|_| {
            let _ = std::fs::remove_file(&staged);
        })?;
    Ok((archive, report))
}

/// Where job `info` writes its archive before it is moved into place: a
/// name of its own (concurrent builds of one scene never share a file),
/// hidden (never taken for an archive, swept at start).
fn staging_path(state: &AppState, info: &JobInfo) -> PathBuf {
    state
        .config
        .storage
        .archives
        .join(format!(".{}.job-{}.qvis", info.scene, info.id))
}

/// Refuse a build whose estimated memory or time exceeds the limits.
pub fn check_budget(
    limits: &super::config::Limits,
    scene: &Scene,
    params: &BuildParams,
) -> Result<BuildEstimate, BuildError> {
    let threads = rayon::current_num_threads();
    let estimate = archive::estimate(scene, params, threads)
        .ok_or_else(|| BuildError::Params("no direction set of that resolution".into()))?;
    if estimate.peak_memory_bytes > limits.build_memory {
        return Err(BuildError::OverMemory {
            estimate,
            limit: limits.build_memory,
        });
    }
    if estimate.cpu_seconds > limits.build_seconds {
        return Err(BuildError::OverTime {
            estimate,
            limit: limits.build_seconds,
        });
    }
    Ok(estimate)
}

/// The slicer the configuration's `workers.gpu` picks for a build under `rule`.
fn slicer_for(state: &AppState, rule: SliceRule) -> Result<Slicer, BuildError> {
    #[cfg(feature = "gpu")]
    let gpu = || {
        state
            .gpu
            .get_or_init(|| GpuSlicer::new().map(Arc::new).map_err(|e| e.to_string()))
            .clone()
            .map(Slicer::Gpu)
    };
    #[cfg(not(feature = "gpu"))]
    let gpu = || Err("qvis was built without its `gpu` feature".to_owned());
    match state.config.workers.gpu {
        GpuMode::Off => Ok(Slicer::Cpu),
        GpuMode::Auto if rule != SliceRule::Conservative => Ok(Slicer::Cpu),
        GpuMode::Auto => Ok(gpu().unwrap_or(Slicer::Cpu)),
        GpuMode::Require if rule != SliceRule::Conservative => Err(BuildError::GpuRule),
        GpuMode::Require => gpu().map_err(BuildError::NoGpu),
    }
}

/// Record a job's end; a built archive replaces the scene's only while the
/// job is still the scene's latest (a scene deleted or rebuilt meanwhile
/// makes it stale: its file is removed, nothing is swapped).
fn finish(
    state: &Arc<AppState>,
    job: &Arc<Job>,
    result: Result<(Archive, BuildReport), BuildError>,
) {
    let info = job.info();
    let name = info.scene.clone();
    let result = result.and_then(|(archive, report)| {
        let seconds = report.total.as_secs_f64();
        state.catalog.install(
            &name,
            info.id,
            &staging_path(state, &info),
            &state.archive_path(&name),
            |entry| Loaded::new(archive, Some(seconds), load_limits(state, &entry.source)),
        )?;
        Ok(report)
    });
    match result {
        Ok(report) => {
            let seconds = report.total.as_secs_f64();
            state.jobs.update(job, |i| {
                i.state = JobState::Succeeded;
                i.seconds = Some(seconds);
                i.slicing_seconds = Some(report.slicing.as_secs_f64());
                i.encoding_seconds = Some(report.encoding.as_secs_f64());
            });
            tracing::info!(scene = %name, job = job.id(), seconds, bytes = report.bytes, "archive built");
        }
        Err(error) => {
            let (state_now, reason) = (error.job_state(), error.to_string());
            state.jobs.update(job, |i| {
                i.state = state_now;
                i.error = Some(reason.clone());
            });
            tracing::warn!(scene = %name, job = job.id(), reason, "build did not finish");
            state.catalog.build_ended(&name, info.id, || {
                format!("build {}: {reason}", state_now.name())
            });
        }
    }
}

/// Check a request's parameters, cheaply, before anything is loaded (a 400,
/// not a failed job); [`check_build`] then checks its cost on the scene.
pub fn check_request(
    defaults: &super::config::BuildConfig,
    r: &BuildRequest,
) -> Result<(), BuildError> {
    let directions = r.directions.unwrap_or(defaults.directions);
    if directions == 0 || directions > crate::direction::MAX_RESOLUTION {
        return Err(BuildError::Params(format!(
            "directions {directions} is not between 1 and {}",
            crate::direction::MAX_RESOLUTION
        )));
    }
    voxel_fraction(defaults, r)?;
    FrameSizing::from_flags(r.resolution, r.slices, None)
        .map(|_| ())
        .map_err(BuildError::Params)
}

fn voxel_fraction(
    defaults: &super::config::BuildConfig,
    r: &BuildRequest,
) -> Result<f64, BuildError> {
    let fraction = r.voxel_fraction.unwrap_or(defaults.voxel_fraction);
    if fraction > 0.0 && fraction < 1.0 {
        Ok(fraction)
    } else {
        Err(BuildError::Params(format!(
            "voxel_fraction {fraction} is not in (0, 1)"
        )))
    }
}

/// Check that building `scene` as `r` asks fits the budget (CPU-heavy: run
/// it off the async runtime).
pub fn check_build(
    state: &AppState,
    scene: &Scene,
    r: &BuildRequest,
) -> Result<BuildEstimate, BuildError> {
    check_request(&state.config.build, r)?;
    let params = resolve(&state.config.build, r, scene)?;
    check_budget(&state.config.limits, scene, &params)
}

/// Build parameters from a request, the configuration's defaults and the scene.
fn resolve(
    defaults: &super::config::BuildConfig,
    r: &BuildRequest,
    scene: &Scene,
) -> Result<BuildParams, BuildError> {
    let fraction = voxel_fraction(defaults, r)?;
    let voxel = (r.resolution.is_none() && r.slices.is_none())
        .then(|| scene.local_bounds.diagonal() * fraction);
    let sizing =
        FrameSizing::from_flags(r.resolution, r.slices, voxel).map_err(BuildError::Params)?;
    Ok(BuildParams {
        direction_resolution: r.directions.unwrap_or(defaults.directions),
        sizing,
        encoding: r.encoding.unwrap_or(defaults.encoding),
        slicing: r.slicing.unwrap_or(defaults.slicing),
        proofs: r.proofs.unwrap_or(defaults.proofs),
    })
}

/// At shutdown: cancel running builds and wait (briefly) for them to stop;
/// their records say interrupted, so the next start re-queues them.
pub async fn stop(state: &Arc<AppState>) {
    let running: Vec<Arc<Job>> = state
        .jobs
        .all()
        .iter()
        .filter(|j| !j.state.is_finished())
        .filter_map(|j| state.jobs.get(j.id))
        .collect();
    for job in &running {
        state.jobs.cancel(job);
    }
    let all_permits = state.config.workers.build_concurrency as u32;
    let wait = state.builds.acquire_many(all_permits);
    if tokio::time::timeout(Duration::from_secs(30), wait)
        .await
        .is_err()
    {
        tracing::warn!("builds still running at shutdown");
    }
    for job in &running {
        state.jobs.update(job, |i| {
            i.state = JobState::Interrupted;
            i.resume = true;
            i.error = Some("the server stopped before the job finished".into());
        });
    }
}

/// A scene file (a regular `.glb`, `.gltf` or `.obj` file) inside the scenes
/// folder, or `None` when `relative` names anything else or would leave it.
pub fn scene_file_inside_scenes(state: &AppState, relative: &Path) -> Option<PathBuf> {
    let root = std::fs::canonicalize(&state.config.storage.scenes).ok()?;
    let path = std::fs::canonicalize(root.join(relative)).ok()?;
    let is_scene = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "glb" | "gltf" | "obj"));
    (path.starts_with(&root) && is_scene && path.is_file()).then_some(path)
}

/// Load a scene file the way the server may (see [`load_limits`]).
pub fn load_scene(state: &AppState, source: &Path) -> Result<Scene, SceneError> {
    Scene::load_with(source, &load_limits(state, source))
}

/// What loading `source` may read: an upload (a file of the uploads folder,
/// or a hidden upload being checked there) nothing but itself, any other
/// scene nothing outside its own folder; neither more than
/// `limits.triangles` triangles.
pub fn load_limits(state: &AppState, source: &Path) -> LoadLimits {
    let uploaded = source.parent() == Some(super::uploads_folder(&state.config).as_path());
    LoadLimits {
        external_files: if uploaded {
            ExternalFiles::Embedded
        } else {
            ExternalFiles::SameFolder
        },
        max_triangles: state.config.limits.triangles,
        ..LoadLimits::default()
    }
}

/// Where the server keeps open archives (`storage.preload`).
fn residence(state: &AppState) -> Residence {
    Residence::preloading(state.config.storage.preload)
}
