//! The OpenAPI document of the HTTP API, generated from the handlers and
//! types (utoipa). `proto/openapi.json` is this document; a test fails when
//! they differ (`QVIS_WRITE_OPENAPI=1 cargo test --release --test openapi`
//! rewrites it).

use utoipa::OpenApi;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};

use super::{plots, queries, render, routes};

#[derive(OpenApi)]
#[openapi(
    info(title = "qvis", description = "Fast approximate quantitative visibility queries over HTTP."),
    paths(
        routes::readyz,
        routes::metrics,
        routes::list_scenes,
        routes::get_scene,
        routes::create_scene,
        routes::delete_scene,
        routes::rebuild,
        routes::list_jobs,
        routes::get_job,
        routes::cancel_job,
        queries::segments,
        queries::pencils,
        render::render,
        plots::list,
        plots::get,
    ),
    modifiers(&BearerAuth)
)]
struct ApiDoc;

struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer)),
        );
    }
}

/// The document as pretty JSON.
pub fn document() -> String {
    ApiDoc::openapi()
        .to_pretty_json()
        .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}
