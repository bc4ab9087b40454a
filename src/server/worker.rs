//! The background worker: loads the catalog at start and runs build jobs off
//! the request path, a bounded number at a time.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use super::AppState;
use super::catalog::{Loaded, SceneEntry, SceneState, scene_files};
use super::config::GpuMode;
use super::jobs::{BuildRequest, Job, JobInfo, JobState};
use crate::archive::{self, Archive, ArchiveError, BuildParams, BuildReport, Verify};
use crate::frame::FrameSizing;
use crate::scene::Scene;
use crate::slice::gpu::GpuSlicer;
use crate::slice::{SliceRule, Slicer};

/// Register every scene file of the scenes and uploads folders; open their
/// archives in the background, building those missing or stale. Interrupted
/// jobs are re-queued when the configuration says so.
pub fn load_catalog(state: &Arc<AppState>) {
    let mut found = scene_files(&state.config.storage.scenes);
    found.extend(scene_files(&super::uploads_folder(&state.config)));
    {
        let mut scenes = state.scenes_write();
        for (name, source) in &found {
            scenes.entry(name.clone()).or_insert_with(|| SceneEntry {
                name: name.clone(),
                source: source.clone(),
                state: SceneState::Building,
                loaded: None,
                job: None,
            });
        }
    }
    *state.initial.write().unwrap_or_else(|e| e.into_inner()) =
        found.iter().map(|(n, _)| n.clone()).collect();
    let state = state.clone();
    tokio::task::spawn_blocking(move || {
        for (name, source) in found {
            open_or_build(&state, &name, &source);
        }
        requeue_interrupted(&state);
    });
}

/// Open a scene's archive if it is current; otherwise queue a build.
fn open_or_build(state: &Arc<AppState>, name: &str, source: &Path) {
    let path = state.archive_path(name);
    if !path.exists() {
        submit(state, name, BuildRequest::default());
        return;
    }
    match Archive::open(&path, Verify::AtOpen) {
        Ok(archive) => {
            let current = Scene::load(source).map(|s| archive.built_from(&s));
            if matches!(current, Ok(false)) {
                tracing::info!(
                    scene = name,
                    "scene file changed since its archive was built: rebuilding"
                );
                submit(state, name, BuildRequest::default());
                return;
            }
            tracing::info!(scene = name, bytes = archive.size_bytes(), "archive loaded");
            set_loaded(state, name, Loaded::new(archive, None));
        }
        Err(e) => {
            tracing::error!(scene = name, error = %e, "archive unusable; the scene is failed until rebuilt");
            set_state(state, name, SceneState::Failed(e.to_string()));
        }
    }
}

/// Re-queue the builds the last stop interrupted, for scenes still known
/// and not already being built.
fn requeue_interrupted(state: &Arc<AppState>) {
    if !state.config.workers.requeue_interrupted {
        return;
    }
    let interrupted =
        std::mem::take(&mut *state.interrupted.lock().unwrap_or_else(|e| e.into_inner()));
    let known: Vec<JobInfo> = interrupted
        .into_iter()
        .filter(|j| {
            state
                .scenes_read()
                .get(&j.scene)
                .is_some_and(|s| s.job.is_none())
        })
        .collect();
    for job in known {
        tracing::info!(job = job.id, scene = %job.scene, "re-queuing an interrupted build");
        submit(state, &job.scene, job.params.clone());
    }
}

/// Queue a build of scene `name`; the scene keeps serving its current archive meanwhile.
pub fn submit(state: &Arc<AppState>, name: &str, request: BuildRequest) -> JobInfo {
    let job = state.jobs.create(name, request);
    let info = job.info();
    let source = {
        let mut scenes = state.scenes_write();
        let Some(entry) = scenes.get_mut(name) else {
            return state.jobs.update(&job, |i| {
                i.state = JobState::Failed;
                i.error = Some(format!("no scene {name}"));
            });
        };
        entry.job = Some(info.id);
        if entry.loaded.is_none() {
            entry.state = SceneState::Building;
        }
        entry.source.clone()
    };
    let state = state.clone();
    tokio::spawn(async move {
        let Ok(_permit) = state.builds.clone().acquire_owned().await else {
            return;
        };
        if job.cancel_requested() {
            finish(&state, &job, Err(CANCELLED.to_string()));
            return;
        }
        let worker_state = state.clone();
        let worker_job = job.clone();
        let result =
            tokio::task::spawn_blocking(move || run_build(&worker_state, &worker_job, &source))
                .await;
        let result = result.unwrap_or_else(|e| Err(format!("the build panicked: {e}")));
        finish(&state, &job, result);
    });
    info
}

/// Slice, encode and write the archive; open it.
fn run_build(state: &AppState, job: &Job, source: &Path) -> Result<(Archive, BuildReport), String> {
    state.jobs.update(job, |i| i.state = JobState::Running);
    let info = job.info();
    let scene = Scene::load(source).map_err(|e| e.to_string())?;
    let params = resolve(&state.config.build, &info.params, &scene)?;
    let slicer = slicer_for(state, params.slicing)?;
    state.jobs.update(job, |i| i.slicer = slicer.describe());
    let target = state.archive_path(&info.scene);
    let report = archive::build_with(&scene, &params, &slicer, &target, |p| {
        job.progress(p.directions_done, p.directions_total);
        if job.cancel_requested() {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .map_err(|e| match e {
        ArchiveError::Cancelled { .. } => CANCELLED.to_string(),
        e => e.to_string(),
    })?;
    let archive = Archive::open(&target, Verify::AtOpen).map_err(|e| e.to_string())?;
    Ok((archive, report))
}

const CANCELLED: &str = "cancelled";

/// The slicer the configuration's `workers.gpu` picks for a build under `rule`.
fn slicer_for(state: &AppState, rule: SliceRule) -> Result<Slicer, String> {
    let gpu = || {
        state
            .gpu
            .get_or_init(|| GpuSlicer::new().map(Arc::new).map_err(|e| e.to_string()))
            .clone()
    };
    match state.config.workers.gpu {
        GpuMode::Off => Ok(Slicer::Cpu),
        GpuMode::Auto if rule != SliceRule::Conservative => Ok(Slicer::Cpu),
        GpuMode::Auto => Ok(gpu().map_or(Slicer::Cpu, Slicer::Gpu)),
        GpuMode::Require if rule != SliceRule::Conservative => {
            Err("workers.gpu = require, but the GPU slicer implements the conservative rule only: build with slicing = conservative".into())
        }
        GpuMode::Require => gpu().map(Slicer::Gpu).map_err(|e| format!("workers.gpu = require: {e}")),
    }
}

/// Record a job's end and swap in its archive.
fn finish(state: &Arc<AppState>, job: &Arc<Job>, result: Result<(Archive, BuildReport), String>) {
    let name = job.info().scene;
    match result {
        Ok((archive, report)) => {
            let seconds = report.total.as_secs_f64();
            // Swap first, so a job never reads succeeded while the old archive still serves.
            set_loaded(state, &name, Loaded::new(archive, Some(seconds)));
            state.jobs.update(job, |i| {
                i.state = JobState::Succeeded;
                i.seconds = Some(seconds);
                i.slicing_seconds = Some(report.slicing.as_secs_f64());
                i.encoding_seconds = Some(report.encoding.as_secs_f64());
            });
            tracing::info!(scene = %name, job = job.id(), seconds, bytes = report.bytes, "archive built");
        }
        Err(reason) => {
            let state_now = if reason == CANCELLED {
                JobState::Cancelled
            } else {
                JobState::Failed
            };
            state.jobs.update(job, |i| {
                i.state = state_now;
                i.error = Some(reason.clone());
            });
            tracing::warn!(scene = %name, job = job.id(), reason, "build did not finish");
            let mut scenes = state.scenes_write();
            if let Some(entry) = scenes.get_mut(&name).filter(|e| e.job == Some(job.id())) {
                entry.job = None;
                if entry.loaded.is_none() {
                    entry.state =
                        SceneState::Failed(format!("build {}: {reason}", state_now.name()));
                }
            }
        }
    }
}

fn set_loaded(state: &AppState, name: &str, loaded: Loaded) {
    let mut scenes = state.scenes_write();
    if let Some(entry) = scenes.get_mut(name) {
        entry.loaded = Some(Arc::new(loaded));
        entry.state = SceneState::Ready;
        entry.job = None;
    }
}

fn set_state(state: &AppState, name: &str, scene_state: SceneState) {
    if let Some(entry) = state.scenes_write().get_mut(name) {
        entry.state = scene_state;
    }
}

/// Check a request's parameters before it is queued (a 400, not a failed job).
pub fn check_request(
    defaults: &super::config::BuildConfig,
    r: &BuildRequest,
) -> Result<(), String> {
    crate::direction::DirectionSet::new(r.directions.unwrap_or(defaults.directions))
        .map_err(|e| e.to_string())?;
    let fraction = r.voxel_fraction.unwrap_or(defaults.voxel_fraction);
    if !(fraction > 0.0 && fraction < 1.0) {
        return Err(format!("voxel_fraction {fraction} is not in (0, 1)"));
    }
    FrameSizing::from_flags(r.resolution, r.slices, None).map(|_| ())
}

/// Build parameters from a request, the configuration's defaults and the scene.
fn resolve(
    defaults: &super::config::BuildConfig,
    r: &BuildRequest,
    scene: &Scene,
) -> Result<BuildParams, String> {
    let fraction = r.voxel_fraction.unwrap_or(defaults.voxel_fraction);
    if !(fraction > 0.0 && fraction < 1.0) {
        return Err(format!("voxel_fraction {fraction} is not in (0, 1)"));
    }
    let voxel = (r.resolution.is_none() && r.slices.is_none())
        .then(|| scene.local_bounds.diagonal() * fraction);
    let sizing = FrameSizing::from_flags(r.resolution, r.slices, voxel)?;
    Ok(BuildParams {
        direction_resolution: r.directions.unwrap_or(defaults.directions),
        sizing,
        encoding: r.encoding.unwrap_or(defaults.encoding),
        slicing: r.slicing.unwrap_or(defaults.slicing),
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

/// A path inside the scenes folder, or `None` when it would leave it.
pub fn inside_scenes(state: &AppState, relative: &str) -> Option<PathBuf> {
    let root = std::fs::canonicalize(&state.config.storage.scenes).ok()?;
    let path = std::fs::canonicalize(root.join(relative)).ok()?;
    path.starts_with(&root).then_some(path)
}
