//! Build jobs: records kept on disk, progress shared with the worker.
//!
//! Every state change is written to `ARCHIVES/jobs/ID.json` (temporary file,
//! then rename), so after a restart a job that was queued or running is
//! found and reported as interrupted, never forgotten.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::encoding::EncodingKind;
use crate::slice::SliceRule;

/// Where a job stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Waiting for a build slot.
    Queued,
    /// Building.
    Running,
    /// Built and swapped in.
    Succeeded,
    /// Failed (see `error`).
    Failed,
    /// Cancelled by a request.
    Cancelled,
    /// The server stopped while the job was queued or running.
    Interrupted,
}

impl JobState {
    /// Every state, for metrics.
    pub const ALL: [Self; 6] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
        Self::Interrupted,
    ];

    /// Succeeded, failed, cancelled or interrupted: it will not run again by itself.
    pub fn is_finished(self) -> bool {
        !matches!(self, Self::Queued | Self::Running)
    }

    /// The name in JSON and in metrics labels.
    pub fn name(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
            Self::Interrupted => "interrupted",
        }
    }
}

/// Build parameters of a job, each defaulting to the server's configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BuildRequest {
    /// Cells per cube face r of the direction set (K = 3r²).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub directions: Option<u32>,
    /// Fixed pixels along every frame's longer side (with `slices`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resolution: Option<u32>,
    /// Fixed slices of every frame (with `resolution`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slices: Option<u32>,
    /// Voxel edge as a fraction of the scene's diagonal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub voxel_fraction: Option<f64>,
    /// How the columns are encoded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoding: Option<EncodingKind>,
    /// Which voxels a triangle occupies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slicing: Option<SliceRule>,
    /// Store the proof layers that segment queries in a `mode` need (the
    /// build takes 10–30× longer); default `build.proofs`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proofs: Option<bool>,
}

/// What the API reports of a job (and what is stored on disk).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobInfo {
    /// The job's id, unique over the server's life.
    pub id: u64,
    /// The scene it builds.
    pub scene: String,
    /// Where it stands.
    pub state: JobState,
    /// Directions done over directions in all, 0..1.
    pub progress: f64,
    /// Directions written so far.
    pub directions_done: usize,
    /// Directions of the whole build.
    pub directions_total: usize,
    /// The parameters asked for.
    pub params: BuildRequest,
    /// Which slicer ran (and on which adapter).
    pub slicer: String,
    /// Unix times in seconds.
    pub queued_at: f64,
    /// Unix time it started running.
    #[serde(default)]
    pub started_at: Option<f64>,
    /// Unix time it finished.
    #[serde(default)]
    pub finished_at: Option<f64>,
    /// Build seconds: total, slicing and encoding (CPU time summed over threads).
    #[serde(default)]
    pub seconds: Option<f64>,
    /// Seconds of slicing (wall time).
    #[serde(default)]
    pub slicing_seconds: Option<f64>,
    /// Seconds of encoding (CPU time summed over threads).
    #[serde(default)]
    pub encoding_seconds: Option<f64>,
    /// Why it failed, when it did.
    #[serde(default)]
    pub error: Option<String>,
    /// Set when a stop interrupted the job: the next start re-queues it.
    #[serde(default)]
    pub resume: bool,
    /// Runs of this build (and of the interrupted jobs it continues) that
    /// ended in a crash of the server rather than a clean stop.
    #[serde(default)]
    pub crashes: u32,
}

/// A job shared between the API and its worker.
pub struct Job {
    info: Mutex<JobInfo>,
    cancel: AtomicBool,
    done: AtomicUsize,
    total: AtomicUsize,
}

impl Job {
    pub fn id(&self) -> u64 {
        self.lock().id
    }

    /// The job as reported now, progress included.
    pub fn info(&self) -> JobInfo {
        let mut info = self.lock().clone();
        if info.state == JobState::Running {
            info.directions_done = self.done.load(Ordering::Relaxed);
            info.directions_total = self.total.load(Ordering::Relaxed);
            info.progress = info.directions_done as f64 / info.directions_total.max(1) as f64;
        }
        info
    }

    pub fn cancel_requested(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// Record progress from the build's callback.
    pub fn progress(&self, done: usize, total: usize) {
        self.done.store(done, Ordering::Relaxed);
        self.total.store(total, Ordering::Relaxed);
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, JobInfo> {
        self.info.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Finished jobs remembered, in memory and in `jobs/`: creating another
/// forgets those that finished first beyond these, so that records cannot
/// pile up.
pub const KEPT_FINISHED: usize = 1000;

/// All jobs, and the folder their records live in.
pub struct Jobs {
    folder: PathBuf,
    next: AtomicU64,
    jobs: Mutex<BTreeMap<u64, Arc<Job>>>,
}

impl Jobs {
    /// Load the records in `folder`; those left queued or running are marked interrupted.
    pub fn open(folder: &Path) -> std::io::Result<(Self, Vec<JobInfo>)> {
        std::fs::create_dir_all(folder)?;
        let mut jobs = BTreeMap::new();
        let mut interrupted = Vec::new();
        for entry in std::fs::read_dir(folder)? {
            let path = entry?.path();
            if path.extension().is_none_or(|e| e != "json") {
                continue;
            }
            let Some(mut info) = std::fs::read(&path)
                .ok()
                .and_then(|b| serde_json::from_slice::<JobInfo>(&b).ok())
            else {
                tracing::warn!(path = %path.display(), "unreadable job record, ignored");
                continue;
            };
            if !info.state.is_finished() || info.resume {
                // A clean stop marks its running builds interrupted; a record
                // still running was ended by a crash (perhaps its own).
                if info.state == JobState::Running {
                    info.crashes += 1;
                }
                info.state = JobState::Interrupted;
                info.error = Some("the server stopped before the job finished".into());
                info.finished_at.get_or_insert_with(now);
                info.resume = false;
                interrupted.push(info.clone());
            }
            jobs.insert(info.id, Arc::new(job_of(info)));
        }
        let next = jobs.keys().next_back().map_or(1, |id| id + 1);
        let jobs = Self {
            folder: folder.to_owned(),
            next: AtomicU64::new(next),
            jobs: Mutex::new(jobs),
        };
        for info in &interrupted {
            jobs.persist(info);
        }
        Ok((jobs, interrupted))
    }

    /// A new queued job, following `crashes` crashed runs of the same build.
    pub fn create(&self, scene: &str, params: BuildRequest, crashes: u32) -> Arc<Job> {
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let info = JobInfo {
            id,
            scene: scene.to_owned(),
            state: JobState::Queued,
            progress: 0.0,
            directions_done: 0,
            directions_total: 0,
            params,
            slicer: "cpu".into(),
            queued_at: now(),
            started_at: None,
            finished_at: None,
            seconds: None,
            slicing_seconds: None,
            encoding_seconds: None,
            error: None,
            resume: false,
            crashes,
        };
        self.persist(&info);
        let job = Arc::new(job_of(info));
        self.lock().insert(id, job.clone());
        self.forget_oldest_finished();
        job
    }

    /// Forget the jobs that finished first, beyond [`KEPT_FINISHED`].
    fn forget_oldest_finished(&self) {
        let mut jobs = self.lock();
        let mut finished: Vec<(f64, u64)> = (jobs.iter())
            .map(|(&id, job)| (job.lock(), id))
            .filter(|(info, _)| info.state.is_finished())
            .map(|(info, id)| (info.finished_at.unwrap_or(0.0), id))
            .collect();
        finished.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for (_, id) in &finished[..finished.len().saturating_sub(KEPT_FINISHED)] {
            jobs.remove(id);
            let _ = std::fs::remove_file(self.record_path(*id));
        }
    }

    fn record_path(&self, id: u64) -> PathBuf {
        self.folder.join(format!("{id:08}.json"))
    }

    pub fn get(&self, id: u64) -> Option<Arc<Job>> {
        self.lock().get(&id).cloned()
    }

    pub fn all(&self) -> Vec<JobInfo> {
        self.lock().values().map(|j| j.info()).collect()
    }

    /// Change a job's record (under its lock) and write it to disk.
    pub fn update(&self, job: &Job, change: impl FnOnce(&mut JobInfo)) -> JobInfo {
        let info = {
            let mut info = job.lock();
            change(&mut info);
            if info.state == JobState::Running && info.started_at.is_none() {
                info.started_at = Some(now());
            }
            if info.state.is_finished() && info.finished_at.is_none() {
                info.finished_at = Some(now());
                info.directions_done = job.done.load(Ordering::Relaxed);
                info.directions_total = job.total.load(Ordering::Relaxed);
                info.progress = info.directions_done as f64 / info.directions_total.max(1) as f64;
            }
            info.clone()
        };
        // A forgotten job's record stays deleted.
        if self.lock().contains_key(&info.id) {
            self.persist(&info);
        }
        info
    }

    /// Ask a job to stop; a queued job is cancelled at once.
    pub fn cancel(&self, job: &Job) -> JobInfo {
        job.cancel.store(true, Ordering::Relaxed);
        if job.lock().state == JobState::Queued {
            return self.update(job, |i| i.state = JobState::Cancelled);
        }
        job.info()
    }

    /// Write a record atomically; a failure is logged, not fatal.
    fn persist(&self, info: &JobInfo) {
        let path = self.record_path(info.id);
        let temp = self.folder.join(format!(".{:08}.json.tmp", info.id));
        let written = serde_json::to_vec_pretty(info)
            .map_err(std::io::Error::other)
            .and_then(|bytes| std::fs::write(&temp, bytes))
            .and_then(|()| std::fs::rename(&temp, &path));
        if let Err(e) = written {
            tracing::error!(path = %path.display(), error = %e, "could not record job");
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<u64, Arc<Job>>> {
        self.jobs.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn job_of(info: JobInfo) -> Job {
    Job {
        done: AtomicUsize::new(info.directions_done),
        total: AtomicUsize::new(info.directions_total),
        info: Mutex::new(info),
        cancel: AtomicBool::new(false),
    }
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Past [`KEPT_FINISHED`] finished jobs, the oldest are forgotten, record
    /// and all; unfinished ones are kept whatever their age.
    #[test]
    fn only_the_newest_finished_jobs_are_kept() {
        let folder = tempfile::tempdir().unwrap();
        let (jobs, _) = Jobs::open(folder.path()).unwrap();
        let queued = jobs.create("s", BuildRequest::default(), 0);
        let finished_jobs: Vec<Arc<Job>> = (0..KEPT_FINISHED + 5)
            .map(|_| {
                let job = jobs.create("s", BuildRequest::default(), 0);
                jobs.update(&job, |i| i.state = JobState::Succeeded);
                job
            })
            .collect();
        let finished_ids: Vec<u64> = finished_jobs.iter().map(|j| j.info().id).collect();
        jobs.create("s", BuildRequest::default(), 0);
        let all = jobs.all();
        let finished = all.iter().filter(|j| j.state.is_finished()).count();
        assert_eq!(finished, KEPT_FINISHED);
        assert!(
            jobs.get(queued.info().id).is_some(),
            "an unfinished job stays"
        );
        assert!(
            jobs.get(finished_ids[0]).is_none(),
            "the oldest finished job is gone"
        );
        assert!(jobs.get(finished_ids[5]).is_some());
        let records = std::fs::read_dir(folder.path()).unwrap().count();
        assert_eq!(records, all.len());
        // A late change to a forgotten job (its build task ending) writes no record.
        jobs.update(&finished_jobs[0], |i| i.error = Some("late".into()));
        assert!(!jobs.record_path(finished_ids[0]).exists());
    }
}
