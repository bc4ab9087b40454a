//! The router, its middleware, and the scene, job and health endpoints.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, MatchedPath, Path, Query, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::timeout::TimeoutLayer;
use tracing::Instrument;

use super::catalog::SceneInfo;
use super::catalog::{Refused, Unavailable, valid_name};
use super::error::{ApiError, ErrorBody, ServiceError, code_for, content_type_is, parse_json};
use super::jobs::{BuildRequest, JobInfo, JobState};
use super::{AppState, page, plots, queries, registry, render, uploads_folder, worker};
use crate::query::Cancel;

pub fn router(state: Arc<AppState>) -> Router {
    let limits = &state.config.limits;
    let json = DefaultBodyLimit::max(limits.json_body_bytes);
    let queries = Router::new()
        .route(
            "/v1/scenes/{name}/segments",
            post(queries::segments).layer(DefaultBodyLimit::max(
                limits.binary_body_bytes.max(limits.json_body_bytes),
            )),
        )
        .route(
            "/v1/scenes/{name}/pencils",
            post(queries::pencils).layer(json),
        )
        .route("/v1/scenes/{name}/render", post(render::render).layer(json));
    let mutating = Router::new()
        .route(
            "/v1/scenes",
            post(create_scene).layer(DefaultBodyLimit::max(limits.upload_body_bytes)),
        )
        .route("/v1/scenes/{name}", axum::routing::delete(delete_scene))
        .route("/v1/scenes/{name}/jobs", post(rebuild).layer(json))
        .route("/v1/jobs/{id}", axum::routing::delete(cancel_job))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    let timeout = Duration::from_secs(limits.request_timeout_seconds);
    Router::new()
        .route("/healthz", get(|| async { "ok" }))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/scenes", get(list_scenes))
        .route("/v1/scenes/{name}", get(get_scene))
        .route("/v1/jobs", get(list_jobs))
        .route("/v1/jobs/{id}", get(get_job))
        .route("/v1/plots", get(plots::list))
        .route("/v1/plots/{file}", get(plots::get))
        .merge(page::router())
        .merge(queries)
        .merge(mutating)
        .fallback(|| async { ServiceError::NoRoute })
        .layer(CatchPanicLayer::new())
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            timeout,
        ))
        .layer(middleware::map_response(json_errors))
        .layer(middleware::from_fn(refuse_long_uris))
        .layer(middleware::from_fn_with_state(state.clone(), loopback_only))
        .layer(middleware::from_fn_with_state(state.clone(), observe))
        .with_state(state)
}

/// A span, a log line and metrics for every request.
async fn observe(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched".to_owned(), |p| p.as_str().to_owned());
    let method = request.method().clone();
    let bytes = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok()?.parse::<u64>().ok())
        .unwrap_or(0);
    let span = tracing::info_span!("request", %method, route = %route, bytes);
    let start = Instant::now();
    let response = next.run(request).instrument(span.clone()).await;
    let seconds = start.elapsed().as_secs_f64();
    let status = response.status();
    span.in_scope(|| {
        tracing::info!(
            status = status.as_u16(),
            latency_ms = seconds * 1e3,
            "answered"
        )
    });
    state
        .metrics
        .requests
        .with_label_values(&[&route, status.as_str()])
        .inc();
    state
        .metrics
        .latency
        .with_label_values(&[&route])
        .observe(seconds);
    response
}

/// Longest request target (path and query) answered; no endpoint needs more.
const MAX_URI_BYTES: usize = 8 * 1024;

/// Refuse long request targets with the API's JSON error (hyper itself
/// refuses targets over 64 KiB before the router sees them, without a body).
async fn refuse_long_uris(request: Request, next: Next) -> Response {
    let length = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if length > MAX_URI_BYTES {
        let limit = MAX_URI_BYTES;
        return ServiceError::UriTooLong { length, limit }.into_response();
    }
    next.run(request).await
}

/// While no token guards the server (so it listens on loopback only), answer
/// only requests addressed to a loopback name and, from a web page, only
/// pages of a loopback origin: a page elsewhere posting to localhost (a
/// cross-site request) or a name of its own rebound to 127.0.0.1 (DNS
/// rebinding) gets 403.
async fn loopback_only(
    State(state): State<Arc<AppState>>,
    request: Request,
    next: Next,
) -> Response {
    if state.config.server.token.is_empty() {
        let host = request
            .headers()
            .get(header::HOST)
            .map(|v| v.to_str().unwrap_or("?"))
            .or_else(|| request.uri().authority().map(|a| a.as_str()));
        let origin = request
            .headers()
            .get(header::ORIGIN)
            .map(|v| v.to_str().unwrap_or("?"));
        let origin_host = origin.map(|o| o.split_once("://").map_or(o, |(_, authority)| authority));
        for (what, authority) in [("Host", host), ("Origin", origin_host)] {
            if let Some(authority) = authority.filter(|a| !is_loopback_authority(a)) {
                return ServiceError::Forbidden(format!(
                    "{what} {authority:?} is not a loopback name: without server.token the server answers only requests to and from loopback"
                ))
                .into_response();
            }
        }
    }
    next.run(request).await
}

/// Is `authority` (`host[:port]`, `[v6]:port`) a loopback address or `localhost`?
fn is_loopback_authority(authority: &str) -> bool {
    let host = match authority.strip_prefix('[') {
        Some(bracketed) => bracketed.split(']').next().unwrap_or_default(),
        None => authority
            .rsplit_once(':')
            .map_or(authority, |(host, _)| host),
    };
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Error answers that no handler shaped (body limits, timeouts, panics,
/// unknown methods) get the same JSON body as the handlers' own; the
/// timeout's 503 also gets `Retry-After`.
async fn json_errors(response: Response) -> Response {
    let status = response.status();
    let is_json = content_type_is(response.headers(), "application/json");
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let retry_after = response.headers().get(header::RETRY_AFTER).cloned();
    let body = axum::body::to_bytes(response.into_body(), 64 * 1024)
        .await
        .unwrap_or_default();
    let text = String::from_utf8_lossy(&body);
    let message = if text.trim().is_empty() {
        status.canonical_reason().unwrap_or("error").to_owned()
    } else {
        text.trim().to_owned()
    };
    // The handlers shape their own 503s and 413s: an unshaped 503 is the
    // timeout's, an unshaped 413 a body limit's.
    let mut error = match status {
        StatusCode::SERVICE_UNAVAILABLE => ServiceError::TimedOut.into(),
        StatusCode::PAYLOAD_TOO_LARGE => ServiceError::TooLarge(message).into(),
        _ => ApiError::new(status, code_for(status), message),
    };
    if let Some(seconds) = retry_after.and_then(|v| v.to_str().ok()?.parse().ok()) {
        error.retry_after = Some(seconds);
    }
    error.into_response()
}

/// Mutating endpoints need `Authorization: Bearer TOKEN` when a token is
/// configured (the scheme is case-insensitive, RFC 7235).
async fn require_token(
    State(state): State<Arc<AppState>>,
    request: Request,
    next: Next,
) -> Response {
    let token = &state.config.server.token;
    let given = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, credentials)| credentials.trim());
    if !token.is_empty() && !given.is_some_and(|g| same_secret(g, token)) {
        return ServiceError::Unauthorized.into_response();
    }
    next.run(request).await
}

/// Compare secrets in time independent of where they differ.
fn same_secret(given: &str, token: &str) -> bool {
    given.len() == token.len()
        && given
            .bytes()
            .zip(token.bytes())
            .fold(0u8, |diff, (a, b)| diff | (a ^ b))
            == 0
}

/// Ready when every scene found at start is loaded or failed.
#[utoipa::path(get, path = "/readyz", tag = "health", responses((status = 200, description = "ready"), (status = 503, description = "Scenes still building", body = ErrorBody)))]
async fn readyz(State(state): State<Arc<AppState>>) -> Response {
    let waiting = state.catalog.initial_building();
    if waiting.is_empty() {
        "ready".into_response()
    } else {
        ServiceError::NotReady(waiting).into_response()
    }
}

/// Prometheus metrics.
#[utoipa::path(get, path = "/metrics", tag = "health", responses((status = 200, description = "Prometheus text format")))]
async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    let jobs = state.jobs.all();
    for s in JobState::ALL {
        let n = jobs.iter().filter(|j| j.state == s).count();
        state
            .metrics
            .jobs
            .with_label_values(&[s.name()])
            .set(n as i64);
    }
    let mapped = state.catalog.mapped_bytes();
    state.metrics.archive_bytes.set(mapped as i64);
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
        .into_response()
}

/// Every scene and its state.
#[utoipa::path(get, path = "/v1/scenes", tag = "scenes", responses((status = 200, description = "`{\"scenes\": [SceneInfo]}`", body = ScenesResponse)))]
async fn list_scenes(State(state): State<Arc<AppState>>) -> Json<ScenesResponse> {
    Json(ScenesResponse {
        scenes: state.catalog.infos(),
    })
}

#[derive(serde::Serialize, utoipa::ToSchema)]
pub struct ScenesResponse {
    scenes: Vec<SceneInfo>,
}

#[derive(serde::Serialize, utoipa::ToSchema)]
pub struct JobsResponse {
    jobs: Vec<JobInfo>,
}

#[derive(serde::Serialize, utoipa::ToSchema)]
pub struct JobResponse {
    job: JobInfo,
}

/// One scene.
#[utoipa::path(get, path = "/v1/scenes/{name}", tag = "scenes", params(("name" = String, Path)), responses((status = 200, body = SceneInfo), (status = 404, body = ErrorBody)))]
async fn get_scene(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
) -> Result<Response, ServiceError> {
    let info = state
        .catalog
        .info(&name)
        .ok_or(Unavailable::NoScene(name))?;
    Ok(Json(info).into_response())
}

#[derive(Deserialize)]
struct CreateQuery {
    name: Option<String>,
}

/// A scene from the scenes folder, by path.
#[derive(Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
struct CreateFromPath {
    path: String,
    #[serde(default)]
    name: Option<String>,
}

/// Register a scene: a `.glb` body (`?name=`), or `{"path": ...}` inside the scenes folder.
#[utoipa::path(post, path = "/v1/scenes", tag = "scenes",
    params(("name" = Option<String>, Query, description = "Name of an uploaded scene")),
    request_body(content((CreateFromPath = "application/json"), (Vec<u8> = "model/gltf-binary"), (Vec<u8> = "application/octet-stream"))),
    responses((status = 202, description = "`{\"job\": JobInfo}`", body = JobResponse), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody), (status = 413, body = ErrorBody), (status = 415, body = ErrorBody), (status = 503, description = "`limits.scene_checks` checks running", body = ErrorBody)),
    security((), ("bearer" = [])))]
async fn create_scene(
    State(state): State<Arc<AppState>>,
    Query(query): Query<CreateQuery>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Response, ServiceError> {
    let from_path = if content_type_is(&headers, "application/json") {
        Some(parse_json::<CreateFromPath>(&body)?)
    } else if UPLOAD_TYPES.iter().any(|t| content_type_is(&headers, t)) {
        None
    } else {
        return Err(ServiceError::MediaType(format!(
            "send a .glb as {} (with ?name=), or {{\"path\": ...}} as application/json",
            UPLOAD_TYPES.join(" or ")
        )));
    };
    let (name, source) = match &from_path {
        Some(request) => {
            let source =
                worker::scene_file_inside_scenes(&state, std::path::Path::new(&request.path))
                    .ok_or_else(|| {
                        ServiceError::BadRequest(format!(
                            "{:?} is not a scene file (.glb, .gltf, .obj) inside the scenes folder",
                            request.path
                        ))
                    })?;
            let stem = source
                .file_stem()
                .and_then(|s| s.to_str())
                .map(str::to_owned);
            (request.name.clone().or(stem).unwrap_or_default(), source)
        }
        None => {
            let name = query.name.ok_or_else(|| {
                ServiceError::BadRequest("give the scene's name as ?name=".into())
            })?;
            let source = uploads_folder(&state.config).join(format!("{name}.glb"));
            (name, source)
        }
    };
    if !valid_name(&name) {
        return Err(ServiceError::BadRequest(format!(
            "{name:?} is not a valid scene name (letters, digits, - _ .)"
        )));
    }
    let reservation = Reservation::take(&state, &name, &source)?;
    let upload = from_path.is_none().then_some(body);
    let job = state
        .on_checks(move |cancel| admit(reservation, upload, cancel))
        .await?;
    Ok((StatusCode::ACCEPTED, Json(JobResponse { job })).into_response())
}

/// Media types of a scene upload's body.
const UPLOAD_TYPES: [&str; 2] = ["model/gltf-binary", "application/octet-stream"];

/// A scene name taken in the catalog (as a building scene) while its file
/// is checked, so two requests cannot both create it; given back on drop
/// unless installed.
struct Reservation {
    state: Arc<AppState>,
    name: String,
    source: std::path::PathBuf,
    id: u64,
    installed: bool,
}

impl Reservation {
    fn take(
        state: &Arc<AppState>,
        name: &str,
        source: &std::path::Path,
    ) -> Result<Self, ServiceError> {
        let id = state
            .catalog
            .insert_new(name, source, state.config.limits.scenes)
            .map_err(|refused| match refused {
                Refused::Exists => ServiceError::SceneExists(name.to_owned()),
                Refused::Full => ServiceError::TooManyScenes(state.config.limits.scenes),
            })?;
        Ok(Self {
            state: state.clone(),
            name: name.to_owned(),
            source: source.to_owned(),
            id,
            installed: false,
        })
    }

    /// Put the scene in place with `install` unless the request was
    /// abandoned (`cancel`) or the scene deleted meanwhile.
    fn install(
        &mut self,
        cancel: &Cancel,
        install: impl FnOnce() -> Result<(), ServiceError>,
    ) -> Result<(), ServiceError> {
        let installed = self.state.catalog.install_new(&self.name, self.id, || {
            match cancel.is_cancelled() {
                true => Err(ServiceError::TimedOut),
                false => install(),
            }
        })?;
        if !installed {
            return Err(ServiceError::Withdrawn(self.name.clone()));
        }
        self.installed = true;
        Ok(())
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        if !self.installed {
            self.state.catalog.withdraw_new(&self.name, self.id);
        }
    }
}

/// Check that a new scene loads within the server's limits and that its
/// default build fits the budget, install it and queue its build. An
/// upload is written to a hidden file of its own first and renamed into
/// place only when it passes; a registration is recorded only then.
fn admit(
    mut reservation: Reservation,
    upload: Option<Bytes>,
    cancel: &Cancel,
) -> Result<JobInfo, ServiceError> {
    let state = reservation.state.clone();
    let (name, source) = (reservation.name.clone(), reservation.source.clone());
    match upload {
        None => {
            check_new_scene(&state, &source)?;
            reservation.install(cancel, || {
                registry::remember(&state, &name, &source).map_err(|e| {
                    tracing::error!(scene = name, error = %e, "could not record a registered scene");
                    ServiceError::Internal("could not record the scene".into())
                })
            })?;
        }
        Some(body) => {
            let stored = |e: std::io::Error| {
                tracing::error!(error = %e, "could not store an upload");
                ServiceError::Internal("could not store the upload".into())
            };
            let temp = unique_upload_path(&source);
            std::fs::write(&temp, &body).map_err(stored)?;
            let result = check_new_scene(&state, &temp).and_then(|()| {
                reservation.install(cancel, || std::fs::rename(&temp, &source).map_err(stored))
            });
            if result.is_err() {
                let _ = std::fs::remove_file(&temp);
            }
            result?;
        }
    }
    Ok(worker::submit(&state, &name, BuildRequest::default()))
}

fn check_new_scene(state: &AppState, file: &std::path::Path) -> Result<(), ServiceError> {
    let scene = worker::load_scene(state, file).map_err(worker::BuildError::from)?;
    worker::check_build(state, &scene, &BuildRequest::default())?;
    Ok(())
}

/// A hidden temporary name beside `target`, unique within this process
/// (swept at start if a crash leaves it).
fn unique_upload_path(target: &std::path::Path) -> std::path::PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let stem = target
        .file_stem()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    target.with_file_name(format!(".{stem}.upload-{}-{n}.glb", std::process::id()))
}

/// Forget a scene: cancel its build (a late one removes what it wrote) and
/// delete its archive, its upload and its registration.
#[utoipa::path(delete, path = "/v1/scenes/{name}", tag = "scenes", params(("name" = String, Path)), responses((status = 204), (status = 404, body = ErrorBody)), security((), ("bearer" = [])))]
async fn delete_scene(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
) -> Result<Response, ServiceError> {
    let entry = state
        .catalog
        .remove(&name)
        .ok_or_else(|| Unavailable::NoScene(name.clone()))?;
    if let Some(job) = entry.job.and_then(|id| state.jobs.get(id)) {
        state.jobs.cancel(&job);
    }
    let _ = std::fs::remove_file(state.archive_path(&name));
    if entry.source.starts_with(uploads_folder(&state.config)) {
        let _ = std::fs::remove_file(&entry.source);
    }
    registry::forget(&state, &name);
    Ok(StatusCode::NO_CONTENT.into_response())
}

/// Rebuild a scene's archive with given parameters; the old one serves meanwhile.
#[utoipa::path(post, path = "/v1/scenes/{name}/jobs", tag = "jobs", params(("name" = String, Path)), request_body = BuildRequest,
    responses((status = 202, body = JobResponse), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 415, body = ErrorBody), (status = 503, description = "`limits.scene_checks` checks running", body = ErrorBody)), security((), ("bearer" = [])))]
async fn rebuild(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Response, ServiceError> {
    let request: BuildRequest = if body.is_empty() {
        BuildRequest::default()
    } else if content_type_is(&headers, "application/json") {
        parse_json(&body)?
    } else {
        return Err(ServiceError::MediaType(
            "send the build's parameters as application/json".into(),
        ));
    };
    let source = state
        .catalog
        .source(&name)
        .ok_or_else(|| Unavailable::NoScene(name.clone()))?;
    worker::check_request(&state.config.build, &request)?;
    state
        .on_checks({
            let (state, request) = (state.clone(), request.clone());
            move |_| {
                let scene =
                    worker::load_scene(&state, &source).map_err(worker::BuildError::from)?;
                worker::check_build(&state, &scene, &request)?;
                Ok(())
            }
        })
        .await?;
    let job = worker::submit(&state, &name, request);
    Ok((StatusCode::ACCEPTED, Json(JobResponse { job })).into_response())
}

/// Every build job.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", responses((status = 200, description = "`{\"jobs\": [JobInfo]}`", body = JobsResponse)))]
async fn list_jobs(State(state): State<Arc<AppState>>) -> Json<JobsResponse> {
    Json(JobsResponse {
        jobs: state.jobs.all(),
    })
}

fn job_of(state: &AppState, id: &str) -> Result<Arc<super::jobs::Job>, ServiceError> {
    id.parse::<u64>()
        .ok()
        .and_then(|id| state.jobs.get(id))
        .ok_or_else(|| ServiceError::NoJob(id.to_owned()))
}

/// One job: state, progress, timings, slicer, error.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = u64, Path)), responses((status = 200, body = JobInfo), (status = 404, body = ErrorBody)))]
async fn get_job(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    Ok(Json(job_of(&state, &id)?.info()).into_response())
}

/// Cancel a job (a running build stops at its next direction).
#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = u64, Path)), responses((status = 202, body = JobInfo), (status = 404, body = ErrorBody)), security((), ("bearer" = [])))]
async fn cancel_job(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ServiceError> {
    let job = job_of(&state, &id)?;
    Ok((StatusCode::ACCEPTED, Json(state.jobs.cancel(&job))).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::Config;

    /// A server's state over empty folders in `root`.
    fn state_in(root: &std::path::Path) -> Arc<AppState> {
        state_with(root, &[])
    }

    /// [`state_in`] with configuration `overrides`.
    fn state_with(root: &std::path::Path, overrides: &[(&str, &str)]) -> Arc<AppState> {
        let folder = |name: &str| {
            let path = root.join(name);
            std::fs::create_dir_all(&path).unwrap();
            path.to_string_lossy().into_owned()
        };
        let env = [
            ("QVIS__STORAGE__SCENES", folder("scenes")),
            ("QVIS__STORAGE__ARCHIVES", folder("archives")),
            ("QVIS__BUILD__DIRECTIONS", "4".to_owned()),
        ];
        let env = (env.into_iter().map(|(k, v)| (k.to_owned(), v))).chain(
            overrides
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string())),
        );
        let config = Config::load(None, env).unwrap();
        Arc::new(AppState::new(config).unwrap())
    }

    fn ground_box() -> Bytes {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/ground_box.glb");
        std::fs::read(path).unwrap().into()
    }

    /// Everything in the uploads folder, hidden files too.
    fn uploads(state: &AppState) -> Vec<std::path::PathBuf> {
        let entries = std::fs::read_dir(uploads_folder(&state.config)).unwrap();
        entries.map(|e| e.unwrap().path()).collect()
    }

    fn upload_path(state: &AppState, name: &str) -> std::path::PathBuf {
        uploads_folder(&state.config).join(format!("{name}.glb"))
    }

    /// A request that timed out (its future dropped) while its upload was
    /// checked installs nothing: no file, no scene, the name free again.
    #[test]
    fn an_abandoned_upload_installs_nothing() {
        let root = tempfile::tempdir().unwrap();
        let state = state_in(root.path());
        let reservation = Reservation::take(&state, "late", &upload_path(&state, "late")).unwrap();
        let cancel = Cancel::new();
        cancel.cancel();
        let result = admit(reservation, Some(ground_box()), &cancel);
        assert!(matches!(result, Err(ServiceError::TimedOut)), "{result:?}");
        assert_eq!(uploads(&state), Vec::<std::path::PathBuf>::new());
        assert!(!state.catalog.contains("late"));
    }

    /// A scene deleted while its upload was checked stays deleted: the
    /// upload is refused, leaves no file, and does not withdraw the name
    /// from a request that took it again meanwhile.
    #[test]
    fn a_scene_deleted_during_its_check_stays_deleted() {
        let root = tempfile::tempdir().unwrap();
        let state = state_in(root.path());
        let source = upload_path(&state, "race");
        let first = Reservation::take(&state, "race", &source).unwrap();
        state.catalog.remove("race");
        let second = Reservation::take(&state, "race", &source).unwrap();
        let result = admit(first, Some(ground_box()), &Cancel::new());
        assert!(
            matches!(result, Err(ServiceError::Withdrawn(_))),
            "{result:?}"
        );
        assert_eq!(uploads(&state), Vec::<std::path::PathBuf>::new());
        assert!(state.catalog.contains("race"), "the second request's name");
        drop(second);
        assert!(!state.catalog.contains("race"));
    }

    /// Past `limits.scene_checks` checks at once, a request is answered 503.
    #[tokio::test]
    async fn checks_beyond_the_limit_are_refused_busy() {
        let root = tempfile::tempdir().unwrap();
        let state = state_in(root.path());
        let held = state.checks.clone().try_acquire_many_owned(1).unwrap();
        let refused = state.on_checks(|_| Ok(())).await;
        assert!(
            matches!(refused, Err(ServiceError::ChecksBusy)),
            "{refused:?}"
        );
        drop(held);
        state.on_checks(|_| Ok(())).await.unwrap();
    }

    /// Dropping a check's future (a timeout, a client gone) fires the
    /// `Cancel` the running check sees.
    #[tokio::test]
    async fn a_dropped_check_sees_its_cancel() {
        let root = tempfile::tempdir().unwrap();
        let state = state_in(root.path());
        let (go, wait) = std::sync::mpsc::channel::<()>();
        let (seen, saw) = std::sync::mpsc::channel();
        let check = state.on_checks(move |cancel| {
            wait.recv().unwrap();
            seen.send(cancel.is_cancelled()).unwrap();
            Ok(())
        });
        let dropped = tokio::time::timeout(std::time::Duration::from_millis(50), check).await;
        assert!(dropped.is_err(), "the check waits, so the timeout drops it");
        go.send(()).unwrap();
        let cancelled = tokio::task::spawn_blocking(move || saw.recv().unwrap());
        assert!(cancelled.await.unwrap());
    }

    /// An upload that passes is in place, its name kept, its build queued.
    #[tokio::test]
    async fn an_upload_that_passes_is_installed_and_built() {
        let root = tempfile::tempdir().unwrap();
        let state = state_in(root.path());
        let source = upload_path(&state, "fine");
        let reservation = Reservation::take(&state, "fine", &source).unwrap();
        let job = state
            .on_checks(move |cancel| admit(reservation, Some(ground_box()), cancel))
            .await
            .unwrap();
        assert_eq!(job.scene, "fine");
        assert_eq!(uploads(&state), vec![source]);
        assert!(state.catalog.contains("fine"));
    }

    /// A name reserved for a check has no source to build until installed:
    /// a rebuild (or a re-queued job) cannot start a build a failed check
    /// would leave behind.
    #[test]
    fn a_reserved_scene_cannot_be_built_before_it_is_installed() {
        let root = tempfile::tempdir().unwrap();
        let state = state_in(root.path());
        let _reserved = Reservation::take(&state, "r", &upload_path(&state, "r")).unwrap();
        assert_eq!(state.catalog.source("r"), None);
        assert_eq!(state.catalog.begin_build("r", 1), None);
    }

    /// Past `limits.scenes` scenes, a new name is refused; a deleted scene
    /// frees its place.
    #[test]
    fn scenes_beyond_the_limit_are_refused() {
        let root = tempfile::tempdir().unwrap();
        let state = state_with(root.path(), &[("QVIS__LIMITS__SCENES", "1")]);
        let first = Reservation::take(&state, "a", &upload_path(&state, "a")).unwrap();
        let refused = Reservation::take(&state, "b", &upload_path(&state, "b"));
        assert!(
            matches!(refused, Err(ServiceError::TooManyScenes(1))),
            "{:?}",
            refused.err()
        );
        drop(first);
        Reservation::take(&state, "b", &upload_path(&state, "b")).unwrap();
    }

    #[test]
    fn loopback_authorities() {
        for loopback in [
            "localhost",
            "LOCALHOST:80",
            "127.0.0.1",
            "127.1.2.3:8080",
            "[::1]:8080",
        ] {
            assert!(is_loopback_authority(loopback), "{loopback}");
        }
        for foreign in [
            "example.com",
            "localhost.example:80",
            "10.0.0.1:8080",
            "[::2]:1",
            "null",
            "",
        ] {
            assert!(!is_loopback_authority(foreign), "{foreign}");
        }
    }
}
