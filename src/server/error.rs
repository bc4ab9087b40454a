//! API errors: a status code and `{"error": {"code", "message"}}`.
//!
//! Handlers fail with a [`ServiceError`], which says what went wrong; the
//! one exhaustive mapping from it to a status, a code and `Retry-After` is
//! [`ApiError::from`], so every route answers the same cause the same way.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

/// The JSON body of every error answer.
#[derive(serde::Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    error: ErrorDetail,
}

#[derive(serde::Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// A stable, machine-readable code (`bad_request`, `not_found`, `busy`, ...).
    code: String,
    message: String,
}

/// An error answer of the HTTP API.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    /// Seconds for a `Retry-After` header.
    pub retry_after: Option<u32>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            retry_after: None,
        }
    }
}

/// What went wrong with a request, before it becomes an HTTP answer.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed or names something invalid.
    #[error("{0}")]
    BadRequest(String),
    #[error(transparent)]
    Query(#[from] crate::query::QueryError),
    #[error(transparent)]
    Wire(#[from] crate::wire::WireError),
    #[error(transparent)]
    Build(#[from] super::worker::BuildError),
    #[error(transparent)]
    Unavailable(#[from] super::catalog::Unavailable),
    #[error("no job {0:?}")]
    NoJob(String),
    #[error("no such route")]
    NoRoute,
    #[error("no plot {0:?} in the latest bench run")]
    NoPlot(String),
    #[error("scene {0} exists; delete it or rebuild it")]
    SceneExists(String),
    #[error("the server holds limits.scenes ({0}) scenes; delete one first")]
    TooManyScenes(usize),
    /// A count or size over a per-request limit.
    #[error("{0}")]
    TooLarge(String),
    #[error("the request target is {length} bytes; at most {limit}")]
    UriTooLong { length: usize, limit: usize },
    #[error("a valid bearer token is required")]
    Unauthorized,
    #[error("too many query batches pending; retry shortly")]
    Busy,
    #[error("limits.scene_checks scene files are being checked already; retry shortly")]
    ChecksBusy,
    /// The scene was deleted while the request that created it checked its file.
    #[error("scene {0} was deleted while its file was checked")]
    Withdrawn(String),
    /// A body of a content type the endpoint does not take.
    #[error("{0}")]
    MediaType(String),
    /// A request addressed to a name that is not loopback, or sent from a
    /// web page of another origin, while no token guards the server.
    #[error("{0}")]
    Forbidden(String),
    #[error("the request ran past limits.request_timeout_seconds; query work stops with it")]
    TimedOut,
    #[error("building: {}", .0.join(", "))]
    NotReady(Vec<String>),
    /// The exact reference of a served scene cannot be built: its file is
    /// gone, unreadable or no longer the archive's scene.
    #[error("the exact reference is unavailable: {0}")]
    Reference(String),
    /// A mode was asked of an archive without proof layers.
    #[error(transparent)]
    NoProofs(#[from] crate::query::NoProofs),
    /// Our fault; the message is logged and kept short.
    #[error("{0}")]
    Internal(String),
}

impl From<ServiceError> for ApiError {
    fn from(error: ServiceError) -> Self {
        use super::catalog::Unavailable;
        use super::worker::BuildError;
        let (status, code, retry_after) = match &error {
            ServiceError::BadRequest(_) | ServiceError::Query(_) | ServiceError::Wire(_) => {
                (StatusCode::BAD_REQUEST, "bad_request", None)
            }
            ServiceError::Build(build) => match build {
                BuildError::Scene(_) => (StatusCode::BAD_REQUEST, "bad_scene", None),
                BuildError::Params(_) => (StatusCode::BAD_REQUEST, "bad_request", None),
                BuildError::OverMemory { .. } | BuildError::OverTime { .. } => {
                    (StatusCode::BAD_REQUEST, "over_budget", None)
                }
                BuildError::GpuRule
                | BuildError::NoGpu(_)
                | BuildError::Cancelled
                | BuildError::Install(_)
                | BuildError::Archive(_)
                | BuildError::Panicked(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal", None),
            },
            ServiceError::Unavailable(Unavailable::NoScene(_))
            | ServiceError::NoJob(_)
            | ServiceError::NoPlot(_)
            | ServiceError::NoRoute => (StatusCode::NOT_FOUND, "not_found", None),
            ServiceError::Unavailable(Unavailable::Failed { .. }) => {
                (StatusCode::CONFLICT, "scene_failed", None)
            }
            ServiceError::Unavailable(Unavailable::Building(_)) | ServiceError::NotReady(_) => {
                (StatusCode::SERVICE_UNAVAILABLE, "not_ready", Some(5))
            }
            ServiceError::SceneExists(_) | ServiceError::TooManyScenes(_) => {
                (StatusCode::CONFLICT, "conflict", None)
            }
            ServiceError::Reference(_) => (StatusCode::CONFLICT, "reference_unavailable", None),
            ServiceError::NoProofs(_) => (StatusCode::CONFLICT, "no_proofs", None),
            ServiceError::TooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", None),
            ServiceError::UriTooLong { .. } => (StatusCode::URI_TOO_LONG, "uri_too_long", None),
            ServiceError::Unauthorized => (StatusCode::UNAUTHORIZED, "unauthorized", None),
            ServiceError::Busy => (StatusCode::SERVICE_UNAVAILABLE, "busy", Some(1)),
            ServiceError::ChecksBusy => (StatusCode::SERVICE_UNAVAILABLE, "busy", Some(5)),
            ServiceError::Withdrawn(_) => (StatusCode::CONFLICT, "conflict", None),
            ServiceError::MediaType(_) => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                None,
            ),
            ServiceError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden", None),
            ServiceError::TimedOut => (StatusCode::SERVICE_UNAVAILABLE, "unavailable", Some(1)),
            ServiceError::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal", None),
        };
        if status.is_server_error() && retry_after.is_none() {
            tracing::error!(error = %error, "internal error");
        }
        Self {
            retry_after,
            ..Self::new(status, code, error.to_string())
        }
    }
}

impl IntoResponse for ServiceError {
    fn into_response(self) -> Response {
        ApiError::from(self).into_response()
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.into(),
                message: self.message,
            },
        };
        let mut response = (self.status, Json(body)).into_response();
        if let Some(seconds) = self.retry_after {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        response
    }
}

/// Query work stops early only when its request is gone (timed out, client
/// left), so this answer normally reaches nobody.
impl From<crate::query::Cancelled> for ServiceError {
    fn from(_: crate::query::Cancelled) -> Self {
        Self::TimedOut
    }
}

/// Parse a JSON body, or answer 400 saying why not.
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ServiceError> {
    serde_json::from_slice(body)
        .map_err(|e| ServiceError::BadRequest(format!("malformed JSON: {e}")))
}

/// Is the media type (of a request or a response) `essence`, whatever its
/// parameters (`; charset=...`)? Compared without regard to case (RFC 9110).
pub fn content_type_is(headers: &axum::http::HeaderMap, essence: &str) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| {
            let given = v.split(';').next().unwrap_or_default().trim();
            given.eq_ignore_ascii_case(essence)
        })
}

/// The code of an error status that no handler produced (body limits,
/// timeouts, unknown routes, panics), for the JSON error body.
pub fn code_for(status: StatusCode) -> &'static str {
    match status {
        StatusCode::BAD_REQUEST => "bad_request",
        StatusCode::UNAUTHORIZED => "unauthorized",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::REQUEST_TIMEOUT => "timeout",
        StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        StatusCode::UNPROCESSABLE_ENTITY => "unprocessable",
        StatusCode::SERVICE_UNAVAILABLE => "unavailable",
        s if s.is_server_error() => "internal",
        _ => "error",
    }
}
