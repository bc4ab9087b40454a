//! The web page at `/`: scenes, jobs with live progress, a visibility
//! preview and the latest bench plots. Plain HTML, CSS and a JavaScript
//! module in `page/`, embedded in the binary (nothing to build, nothing read
//! from disk); the page is a client of the public API like any other, and
//! sends the bearer token it is given to every request.

use std::sync::Arc;

use axum::Router;
use axum::extract::Path;
use axum::http::{HeaderName, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use super::AppState;
use super::error::ServiceError;

/// The page's files: name under `/page/`, content type, bytes.
const ASSETS: [(&str, &str, &str); 2] = [
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_str!("page/app.js"),
    ),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_str!("page/style.css"),
    ),
];

/// Scripts and styles only from this server, images also from the
/// renders' `data:` URLs.
const POLICY: &str = "default-src 'self'; img-src 'self' data:; object-src 'none'; \
                      base-uri 'none'; frame-ancestors 'none'";

/// `/` and `/page/{file}`.
pub fn router() -> Router<Arc<AppState>> {
    Router::new()
        .route(
            "/",
            get(|| async { page("text/html; charset=utf-8", INDEX) }),
        )
        .route("/page/{file}", get(asset))
}

const INDEX: &str = include_str!("page/index.html");

async fn asset(Path(file): Path<String>) -> Result<Response, ServiceError> {
    let (_, content_type, text) = ASSETS
        .iter()
        .find(|(name, ..)| *name == file)
        .ok_or(ServiceError::NoRoute)?;
    Ok(page(content_type, text))
}

/// An asset with its type, the page's security policy, and no caching (a
/// new binary's page is seen at once).
fn page(content_type: &'static str, text: &'static str) -> Response {
    let headers: [(HeaderName, &str); 4] = [
        (header::CONTENT_TYPE, content_type),
        (header::CONTENT_SECURITY_POLICY, POLICY),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::CACHE_CONTROL, "no-cache"),
    ];
    (headers, text).into_response()
}
