//! `qvis serve`: the HTTP service (tokio + axum) over the library.
//!
//! Requests are parsed and answered on the async runtime; every query batch
//! runs on a dedicated rayon pool ([`AppState::on_pool`]), bounded by a count
//! of pending batches beyond which the server answers 503 with `Retry-After`.
//! Builds run on a background worker ([`worker`]) with bounded concurrency,
//! write archives atomically, and swap them in behind an `Arc`.

pub mod config;

mod catalog;
mod error;
mod jobs;
mod metrics;
pub mod openapi;
mod page;
mod plots;
mod queries;
mod registry;
mod render;
mod routes;
mod worker;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

pub use catalog::{ArchiveInfo, SceneInfo, SceneStatus};
pub use config::Config;
pub use jobs::{BuildRequest, JobInfo, JobState};
pub use queries::{PencilsRequest, SegmentsRequest};
pub use render::{RenderRequest, RenderResponse};

use crate::query::Cancel;
use catalog::Catalog;
use error::ServiceError;
use jobs::Jobs;
use metrics::Metrics;

/// Errors that stop the server from starting.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The configuration is not valid.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// A folder the server needs could not be made or read.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The query pool's threads could not start.
    #[error("could not start the query pool: {0}")]
    Pool(String),
}

/// Everything the handlers and the worker share.
pub struct AppState {
    /// The configuration the server started with.
    pub config: Config,
    catalog: Catalog,
    jobs: Jobs,
    pool: rayon::ThreadPool,
    pending: Arc<Semaphore>,
    /// Scene files being loaded by requests to check them (`limits.scene_checks`).
    checks: Arc<Semaphore>,
    builds: Arc<Semaphore>,
    metrics: Metrics,
    /// Jobs the last stop interrupted, re-queued once the catalog is loaded.
    interrupted: std::sync::Mutex<Vec<JobInfo>>,
    /// The GPU slicer, looked for on the first build that may use it.
    #[cfg(feature = "gpu")]
    gpu: std::sync::OnceLock<Result<Arc<crate::slice::gpu::GpuSlicer>, String>>,
}

impl AppState {
    fn new(config: Config) -> Result<Self, ServerError> {
        let io = |what: String| move |source| ServerError::Io { what, source };
        let jobs_folder = config.storage.archives.join("jobs");
        std::fs::create_dir_all(uploads_folder(&config)).map_err(io(format!(
            "creating {}",
            uploads_folder(&config).display()
        )))?;
        let (jobs, interrupted) =
            Jobs::open(&jobs_folder).map_err(io(format!("reading {}", jobs_folder.display())))?;
        for job in &interrupted {
            tracing::warn!(job = job.id, scene = %job.scene, "build interrupted by a restart");
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.workers.query_threads)
            .thread_name(|i| format!("qvis-query-{i}"))
            .build()
            .map_err(|e| ServerError::Pool(e.to_string()))?;
        Ok(Self {
            pending: Arc::new(Semaphore::new(config.limits.pending_batches)),
            checks: Arc::new(Semaphore::new(config.limits.scene_checks)),
            builds: Arc::new(Semaphore::new(config.workers.build_concurrency)),
            catalog: Catalog::default(),
            jobs,
            pool,
            metrics: Metrics::new(),
            interrupted: std::sync::Mutex::new(interrupted),
            #[cfg(feature = "gpu")]
            gpu: std::sync::OnceLock::new(),
            config,
        })
    }

    /// Run `f` on the query pool, refusing with 503 when too many batches wait.
    /// `f` gets a [`Cancel`] that fires when this future is dropped (the
    /// request timed out, or its client left): work that checks it stops
    /// and frees the pool instead of finishing for nobody.
    async fn on_pool<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Cancel) -> T + Send + 'static,
    ) -> Result<T, ServiceError> {
        let (permit, cancel, _on_drop) = slot(&self.pending, ServiceError::Busy)?;
        let (tx, rx) = tokio::sync::oneshot::channel();
        self.pool.spawn(move || {
            let run = || f(&cancel);
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(run));
            drop(permit);
            let _ = tx.send(result);
        });
        match rx.await {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(_)) => Err(ServiceError::Internal(
                "the query panicked; it was logged".into(),
            )),
            Err(_) => Err(ServiceError::Internal(
                "the query pool dropped the batch".into(),
            )),
        }
    }

    /// Run a request's scene check (loading a file, estimating its build)
    /// on the blocking pool, at most `limits.scene_checks` at once: beyond,
    /// 503 with `Retry-After`. `f` gets a [`Cancel`] that fires when this
    /// future is dropped (the request timed out, or its client left): work
    /// that would install something checks it first, so a request answered
    /// 503 leaves nothing behind.
    async fn on_checks<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Cancel) -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let (permit, cancel, _on_drop) = slot(&self.checks, ServiceError::ChecksBusy)?;
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            f(&cancel)
        })
        .await
        .map_err(|e| ServiceError::Internal(format!("a request's work panicked: {e}")))?
    }

    fn archive_path(&self, name: &str) -> PathBuf {
        self.config.storage.archives.join(format!("{name}.qvis"))
    }
}

/// A free permit of `limit` (or `busy` when none is), and the [`Cancel`] of
/// the work that will hold it, fired when the returned guard is dropped.
fn slot(
    limit: &Arc<Semaphore>,
    busy: ServiceError,
) -> Result<(OwnedSemaphorePermit, Cancel, CancelOnDrop), ServiceError> {
    let permit = limit.clone().try_acquire_owned().map_err(|_| busy)?;
    let cancel = Cancel::new();
    let on_drop = CancelOnDrop(cancel.clone());
    Ok((permit, cancel, on_drop))
}

/// Cancels the work of [`AppState::on_pool`] or [`AppState::on_checks`] when its future is dropped
/// (after the work finished this changes nothing).
struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

/// Where uploaded scene files are kept.
fn uploads_folder(config: &Config) -> PathBuf {
    config.storage.archives.join("scenes")
}

/// A running server.
pub struct Server {
    /// The address it listens on (the real port when the configured one was 0).
    pub addr: SocketAddr,
    state: Arc<AppState>,
    listener: tokio::net::TcpListener,
}

impl Server {
    /// Bind the listener and start loading the catalog in the background.
    pub async fn start(config: Config) -> Result<Self, ServerError> {
        let listener = tokio::net::TcpListener::bind(&config.server.bind)
            .await
            .map_err(|source| ServerError::Io {
                what: format!("binding {}", config.server.bind),
                source,
            })?;
        let addr = listener.local_addr().map_err(|source| ServerError::Io {
            what: "reading the bound address".into(),
            source,
        })?;
        let state = Arc::new(AppState::new(config)?);
        worker::load_catalog(&state);
        tracing::info!(%addr, "listening");
        Ok(Self {
            addr,
            state,
            listener,
        })
    }

    /// Serve until `shutdown` completes, then finish requests in flight and
    /// stop running builds (their temporary files are removed; the jobs are
    /// recorded as interrupted and re-queued at the next start if configured).
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let app = routes::router(self.state.clone());
        axum::serve(self.listener, app)
            .with_graceful_shutdown(shutdown)
            .await?;
        worker::stop(&self.state).await;
        Ok(())
    }
}

/// Serve with `config` until SIGINT or SIGTERM.
pub async fn serve(config: Config) -> Result<(), ServerError> {
    let server = Server::start(config).await?;
    server
        .run_until(shutdown_signal())
        .await
        .map_err(|source| ServerError::Io {
            what: "serving".into(),
            source,
        })
}

async fn shutdown_signal() {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = terminate => {}
    }
    tracing::info!("shutting down: finishing requests in flight");
}
