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
use super::catalog::{SceneEntry, SceneState, valid_name};
use super::error::{ApiError, ErrorBody, code_for, content_type_is, parse_json};
use super::jobs::{BuildRequest, JobInfo, JobState};
use super::{AppState, queries, uploads_folder, worker};
use crate::scene::Scene;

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
        );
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
        .merge(queries)
        .merge(mutating)
        .fallback(|| async { ApiError::not_found("no such route") })
        .layer(CatchPanicLayer::new())
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            timeout,
        ))
        .layer(middleware::map_response(json_errors))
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
    // The handlers shape their own 503s: an unshaped one is the timeout's.
    let mut error = match status {
        StatusCode::SERVICE_UNAVAILABLE => ApiError::timed_out(),
        _ => ApiError::new(status, code_for(status), message),
    };
    if let Some(seconds) = retry_after.and_then(|v| v.to_str().ok()?.parse().ok()) {
        error.retry_after = Some(seconds);
    }
    error.into_response()
}

/// Mutating endpoints need `Authorization: Bearer TOKEN` when a token is configured.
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
        .and_then(|v| v.strip_prefix("Bearer "));
    if !token.is_empty() && given != Some(token.as_str()) {
        return ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "a valid bearer token is required",
        )
        .into_response();
    }
    next.run(request).await
}

/// Ready when every scene found at start is loaded or failed.
#[utoipa::path(get, path = "/readyz", tag = "health", responses((status = 200, description = "ready"), (status = 503, description = "Scenes still building", body = ErrorBody)))]
async fn readyz(State(state): State<Arc<AppState>>) -> Response {
    let initial = state
        .initial
        .read()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    let scenes = state.scenes_read();
    let waiting: Vec<&str> = initial
        .iter()
        .filter(|n| {
            scenes
                .get(*n)
                .is_some_and(|e| e.state == SceneState::Building)
        })
        .map(String::as_str)
        .collect();
    if waiting.is_empty() {
        "ready".into_response()
    } else {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "not_ready",
            format!("building: {}", waiting.join(", ")),
        )
        .into_response()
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
    let mapped: usize = state
        .scenes_read()
        .values()
        .filter_map(|e| e.loaded.as_ref())
        .map(|l| l.archive.size_bytes())
        .sum();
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
    let scenes = state.scenes_read().values().map(SceneEntry::info).collect();
    Json(ScenesResponse { scenes })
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
) -> Result<Response, ApiError> {
    let scenes = state.scenes_read();
    let entry = scenes
        .get(&name)
        .ok_or_else(|| ApiError::not_found(format!("no scene {name:?}")))?;
    Ok(Json(entry.info()).into_response())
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
    request_body(content((CreateFromPath = "application/json"), (Vec<u8> = "model/gltf-binary"))),
    responses((status = 202, description = "`{\"job\": JobInfo}`", body = JobResponse), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody), (status = 413, body = ErrorBody)),
    security((), ("bearer" = [])))]
async fn create_scene(
    State(state): State<Arc<AppState>>,
    Query(query): Query<CreateQuery>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Response, ApiError> {
    let is_json = content_type_is(&headers, "application/json");
    let (name, source) = if is_json {
        let request: CreateFromPath = parse_json(&body)?;
        let source = worker::inside_scenes(&state, &request.path).ok_or_else(|| {
            ApiError::bad_request(format!(
                "{:?} is not a file inside the scenes folder",
                request.path
            ))
        })?;
        let stem = source
            .file_stem()
            .and_then(|s| s.to_str())
            .map(str::to_owned);
        (request.name.or(stem).unwrap_or_default(), source)
    } else {
        let name = query
            .name
            .ok_or_else(|| ApiError::bad_request("give the scene's name as ?name="))?;
        let source = uploads_folder(&state.config).join(format!("{name}.glb"));
        (name, source)
    };
    if !valid_name(&name) {
        return Err(ApiError::bad_request(format!(
            "{name:?} is not a valid scene name (letters, digits, - _ .)"
        )));
    }
    if state.scenes_read().contains_key(&name) {
        return Err(ApiError::conflict(format!(
            "scene {name} exists; delete it or rebuild it"
        )));
    }
    if !is_json {
        store_upload(&source, body).await?;
    }
    state.scenes_write().insert(
        name.clone(),
        SceneEntry {
            name: name.clone(),
            source,
            state: SceneState::Building,
            loaded: None,
            job: None,
        },
    );
    let job = worker::submit(&state, &name, BuildRequest::default());
    Ok((StatusCode::ACCEPTED, Json(JobResponse { job })).into_response())
}

/// Check an uploaded glTF loads, then keep it (temporary file, then rename).
async fn store_upload(target: &std::path::Path, body: Bytes) -> Result<(), ApiError> {
    let target = target.to_owned();
    tokio::task::spawn_blocking(move || {
        let temp = target.with_extension("glb.tmp");
        std::fs::write(&temp, &body).map_err(|e| ApiError::internal(e.to_string()))?;
        let checked = temp.with_extension("check.glb");
        std::fs::rename(&temp, &checked).map_err(|e| ApiError::internal(e.to_string()))?;
        if let Err(e) = Scene::load(&checked) {
            let _ = std::fs::remove_file(&checked);
            return Err(ApiError::bad_request(format!(
                "not a usable .glb scene: {e}"
            )));
        }
        std::fs::rename(&checked, &target).map_err(|e| ApiError::internal(e.to_string()))
    })
    .await
    .map_err(|e| ApiError::internal(e.to_string()))?
}

/// Forget a scene and delete its archive.
#[utoipa::path(delete, path = "/v1/scenes/{name}", tag = "scenes", params(("name" = String, Path)), responses((status = 204), (status = 404, body = ErrorBody)), security((), ("bearer" = [])))]
async fn delete_scene(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
) -> Result<Response, ApiError> {
    let entry = state
        .scenes_write()
        .remove(&name)
        .ok_or_else(|| ApiError::not_found(format!("no scene {name:?}")))?;
    if let Some(job) = entry.job.and_then(|id| state.jobs.get(id)) {
        state.jobs.cancel(&job);
    }
    let _ = std::fs::remove_file(state.archive_path(&name));
    if entry.source.starts_with(uploads_folder(&state.config)) {
        let _ = std::fs::remove_file(&entry.source);
    }
    Ok(StatusCode::NO_CONTENT.into_response())
}

/// Rebuild a scene's archive with given parameters; the old one serves meanwhile.
#[utoipa::path(post, path = "/v1/scenes/{name}/jobs", tag = "jobs", params(("name" = String, Path)), request_body = BuildRequest,
    responses((status = 202, body = JobResponse), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)), security((), ("bearer" = [])))]
async fn rebuild(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let request: BuildRequest = if body.is_empty() {
        BuildRequest::default()
    } else {
        parse_json(&body)?
    };
    if !state.scenes_read().contains_key(&name) {
        return Err(ApiError::not_found(format!("no scene {name:?}")));
    }
    worker::check_request(&state.config.build, &request).map_err(ApiError::bad_request)?;
    let job = worker::submit(&state, &name, request);
    Ok((
        StatusCode::ACCEPTED,
        Json(serde_json::json!({ "job": job })),
    )
        .into_response())
}

/// Every build job.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", responses((status = 200, description = "`{\"jobs\": [JobInfo]}`", body = JobsResponse)))]
async fn list_jobs(State(state): State<Arc<AppState>>) -> Json<JobsResponse> {
    Json(JobsResponse {
        jobs: state.jobs.all(),
    })
}

fn job_of(state: &AppState, id: &str) -> Result<Arc<super::jobs::Job>, ApiError> {
    id.parse::<u64>()
        .ok()
        .and_then(|id| state.jobs.get(id))
        .ok_or_else(|| ApiError::not_found(format!("no job {id:?}")))
}

/// One job: state, progress, timings, slicer, error.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = u64, Path)), responses((status = 200, body = JobInfo), (status = 404, body = ErrorBody)))]
async fn get_job(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok(Json(job_of(&state, &id)?.info()).into_response())
}

/// Cancel a job (a running build stops at its next direction).
#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = u64, Path)), responses((status = 202, body = JobInfo), (status = 404, body = ErrorBody)), security((), ("bearer" = [])))]
async fn cancel_job(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let job = job_of(&state, &id)?;
    Ok((StatusCode::ACCEPTED, Json(state.jobs.cancel(&job))).into_response())
}
