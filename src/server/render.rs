//! The render endpoint: a preview of a scene's visibility as the archive
//! answers it, beside the exact reference's and their difference
//! ([`crate::render`]). The web page shows it; any client may ask.
//!
//! Its cost is bounded before work starts like a segment batch's: the image
//! side and the samples per pixel are capped, and pixels × samples may not
//! exceed `limits.segments_per_request` (each pass answers that many
//! segments, the primary rays are fewer). It runs on the query pool under
//! the request timeout, and stops at the next row or block when cancelled.

use std::sync::Arc;
use std::time::Instant;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use base64::Engine;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::AppState;
use super::catalog::Loaded;
use super::error::{ErrorBody, ServiceError, parse_json};
use super::queries::{ready, require_proofs, scene_source};
use crate::query::{
    Answerer, Cancel, ClassCounts, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Hybrid,
    MAX_COORDINATE, Mode, QueryOptions, within_max_coordinate,
};
use crate::render::{Camera, Lighting, Probes, difference, encode_png, primary_hits_until, shade};
use crate::scene::Bounds;

/// Longest image side.
pub const MAX_SIDE: u32 = 2048;
/// Most segments per pixel.
pub const MAX_SAMPLES: u32 = 1024;
/// The difference image's gain: |Δ| × 4.
const DIFFERENCE_GAIN: f64 = 4.0;

/// What to render: the light, the image, the camera (world coordinates).
#[derive(Clone, Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RenderRequest {
    /// Ambient occlusion (default) or a quad light's soft shadow.
    #[serde(default)]
    pub mode: RenderMode,
    /// Image width in pixels (default 256, at most 2048).
    #[serde(default = "default_width")]
    pub width: u32,
    /// Image height in pixels (default 192, at most 2048).
    #[serde(default = "default_height")]
    pub height: u32,
    /// Segments per pixel (default 16, at most 1024).
    #[serde(default = "default_samples")]
    pub samples: u32,
    /// The camera; default: from above the scene's bounds, looking at their centre.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraView>,
    /// Length of the ambient-occlusion rays; default a tenth of the scene's diagonal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// The quad light of `shadow`; default a square over the scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light: Option<QuadLight>,
    /// The mode qvis answers in (`approximate` or `certified`: proven where
    /// the archive proves it, ends exact; needs its proof layers); default:
    /// from the columns alone, ends trimmed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub answer_mode: Option<Mode>,
}

fn default_width() -> u32 {
    256
}

fn default_height() -> u32 {
    192
}

fn default_samples() -> u32 {
    16
}

/// What lights the scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RenderMode {
    /// The share of short hemisphere rays that escape.
    #[default]
    AmbientOcclusion,
    /// The share of a quad light each point sees.
    Shadow,
}

/// A pinhole camera, y up.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraView {
    /// Where it stands.
    pub eye: [f64; 3],
    /// The point at the image's centre.
    pub target: [f64; 3],
    /// Vertical field of view in degrees, in [1, 170] (default 50).
    #[serde(default = "default_fov")]
    pub fov_degrees: f64,
}

fn default_fov() -> f64 {
    50.0
}

/// A parallelogram light, `corner` + s · `edges[0]` + t · `edges[1]`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QuadLight {
    /// One corner.
    pub corner: [f64; 3],
    /// The two edges from it.
    pub edges: [[f64; 3]; 2],
}

/// Three PNG images (base64) of the same view, with what each pass cost and
/// how far qvis's answers are from the exact ones.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RenderResponse {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Segments per lit pixel.
    pub samples: u32,
    /// The camera used (the default one when none was given).
    pub camera: CameraView,
    /// Pixels that receive light and were probed.
    pub lit_pixels: usize,
    /// Segments each pass answered.
    pub segments: usize,
    /// Wall seconds of each stage.
    pub seconds: RenderSeconds,
    /// Mean absolute difference of visibility per lit pixel, qvis against exact.
    pub mean_error: f64,
    /// Share of segments qvis calls occluded that are free.
    pub false_occluded: f64,
    /// Share of segments qvis calls free that are occluded.
    pub false_free: f64,
    /// In an `answer_mode`: the classes of qvis's segments.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub classes: Option<ClassCounts>,
    /// The images, PNG in base64.
    pub images: RenderImages,
}

/// Wall seconds of the stages of a render.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RenderSeconds {
    /// Primary hits (exact closest-hit rays), and making the probes.
    pub primary: f64,
    /// The segments answered by the archive.
    pub qvis: f64,
    /// The same segments answered by the exact reference.
    pub reference: f64,
}

/// The images of a render, PNG in base64.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RenderImages {
    /// Shaded with qvis's answers.
    pub qvis: String,
    /// Shaded with the exact reference's answers.
    pub reference: String,
    /// |qvis − reference| × 4: red where qvis is darker, cyan where brighter.
    pub difference: String,
}

/// Render a preview of a scene's visibility: qvis, the exact reference, their difference.
#[utoipa::path(post, path = "/v1/scenes/{name}/render", tag = "queries",
    params(("name" = String, Path, description = "Scene name")),
    request_body = RenderRequest,
    responses(
        (status = 200, description = "Three PNGs, timings and errors", body = RenderResponse),
        (status = 400, description = "Bad input", body = ErrorBody),
        (status = 404, description = "Unknown scene", body = ErrorBody),
        (status = 409, description = "The scene failed, its exact reference is unavailable, or an `answer_mode` asks for proof layers its archive lacks", body = ErrorBody),
        (status = 413, description = "Pixels × samples over `limits.segments_per_request`", body = ErrorBody),
        (status = 503, description = "Busy, still building, or past the request timeout; see Retry-After", body = ErrorBody),
    ))]
pub async fn render(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
    body: Bytes,
) -> Result<Json<RenderResponse>, ServiceError> {
    let request: RenderRequest = parse_json(&body)?;
    check_size(&request, state.config.limits.segments_per_request)?;
    let loaded = ready(&state, &name)?;
    if request.answer_mode.is_some() {
        require_proofs(&loaded)?;
    }
    let source = scene_source(&state, &name)?;
    let view = View::of(
        &request,
        &loaded.archive.index().local_bounds,
        loaded.archive.index().origin,
    )?;
    let response = state
        .on_pool(move |cancel| draw(&loaded, &source, &request, &view, cancel))
        .await??;
    Ok(Json(response))
}

/// The image size and samples within the caps, before anything else.
fn check_size(request: &RenderRequest, segment_limit: usize) -> Result<(), ServiceError> {
    let side = |what: &str, n: u32| match n {
        1..=MAX_SIDE => Ok(()),
        _ => Err(ServiceError::BadRequest(format!(
            "{what} {n}: from 1 to {MAX_SIDE} pixels"
        ))),
    };
    side("width", request.width)?;
    side("height", request.height)?;
    if !(1..=MAX_SAMPLES).contains(&request.samples) {
        return Err(ServiceError::BadRequest(format!(
            "samples {}: from 1 to {MAX_SAMPLES}",
            request.samples
        )));
    }
    let segments =
        u64::from(request.width) * u64::from(request.height) * u64::from(request.samples);
    if segments > segment_limit as u64 {
        return Err(ServiceError::TooLarge(format!(
            "{} × {} pixels × {} samples = {segments} segments; at most {segment_limit} per request",
            request.width, request.height, request.samples
        )));
    }
    Ok(())
}

/// The camera and lighting of a request, checked and in local coordinates.
struct View {
    /// The camera as the response reports it (world coordinates).
    camera: CameraView,
    local_camera: Camera,
    lighting: Lighting,
    /// How far probes start above their surface.
    lift: f64,
}

impl View {
    fn of(request: &RenderRequest, bounds: &Bounds, origin: DVec3) -> Result<Self, ServiceError> {
        let diagonal = bounds.diagonal();
        let camera = request
            .camera
            .unwrap_or_else(|| default_camera(bounds, origin));
        let (eye, target) = (
            point("camera.eye", camera.eye)?,
            point("camera.target", camera.target)?,
        );
        if !(1.0..=170.0).contains(&camera.fov_degrees) {
            return Err(bad("camera.fov_degrees: from 1 to 170"));
        }
        let aspect = f64::from(request.width) / f64::from(request.height);
        let local_camera =
            Camera::looking_at(eye - origin, target - origin, camera.fov_degrees, aspect)
                .ok_or_else(|| bad("the camera's eye and target are the same point"))?;
        let lighting = match request.mode {
            RenderMode::AmbientOcclusion => {
                let radius = request.radius.unwrap_or(diagonal / 10.0);
                if !(radius > 0.0 && within_max_coordinate(radius)) {
                    return Err(bad("radius: a positive length"));
                }
                Lighting::AmbientOcclusion { radius }
            }
            RenderMode::Shadow => {
                let light = request
                    .light
                    .unwrap_or_else(|| default_light(bounds, origin));
                let corner = point("light.corner", light.corner)? - origin;
                let edges = [
                    point("light.edges[0]", light.edges[0])?,
                    point("light.edges[1]", light.edges[1])?,
                ];
                if edges[0].cross(edges[1]).length() == 0.0 {
                    return Err(bad(
                        "light.edges: two edges of a parallelogram of non-zero area (not parallel, not vanishingly short)",
                    ));
                }
                Lighting::QuadLight { corner, edges }
            }
        };
        Ok(Self {
            camera,
            local_camera,
            lighting,
            lift: diagonal * 1e-4,
        })
    }
}

fn bad(message: &str) -> ServiceError {
    ServiceError::BadRequest(message.to_owned())
}

/// A finite point within the coordinates queries accept.
fn point(what: &str, p: [f64; 3]) -> Result<DVec3, ServiceError> {
    if p.iter().all(|&c| within_max_coordinate(c)) {
        Ok(DVec3::from_array(p))
    } else {
        Err(ServiceError::BadRequest(format!(
            "{what}: finite coordinates within ±{MAX_COORDINATE:e}"
        )))
    }
}

/// Looking at the bounds' centre from 35° around and 30° up, far enough to see them whole.
fn default_camera(bounds: &Bounds, origin: DVec3) -> CameraView {
    let (azimuth, elevation) = (35f64.to_radians(), 30f64.to_radians());
    let centre = bounds.centre() + origin;
    let from = DVec3::new(
        elevation.cos() * azimuth.sin(),
        elevation.sin(),
        elevation.cos() * azimuth.cos(),
    );
    CameraView {
        eye: (centre + from * bounds.diagonal() * 1.1).to_array(),
        target: centre.to_array(),
        fov_degrees: default_fov(),
    }
}

/// A downward-facing square of a fifth of the diagonal, over the scene and
/// off to one side, so that shadows fall across it.
fn default_light(bounds: &Bounds, origin: DVec3) -> QuadLight {
    let (centre, diagonal) = (bounds.centre() + origin, bounds.diagonal());
    let side = diagonal / 5.0;
    let corner = DVec3::new(
        centre.x - diagonal / 4.0 - side / 2.0,
        bounds.max.y + origin.y + diagonal / 3.0,
        centre.z - side / 2.0,
    );
    QuadLight {
        corner: corner.to_array(),
        edges: [[side, 0.0, 0.0], [0.0, 0.0, side]],
    }
}

/// The render itself, on the query pool.
fn draw(
    loaded: &Loaded,
    source: &std::path::Path,
    request: &RenderRequest,
    view: &View,
    cancel: &Cancel,
) -> Result<RenderResponse, ServiceError> {
    let size = (request.width, request.height);
    let reference = loaded.reference(source).map_err(ServiceError::Reference)?;
    let start = Instant::now();
    let hits = primary_hits_until(&reference, &view.local_camera, size, cancel)?;
    let probes = Probes::new(&hits, &view.lighting, request.samples, view.lift);
    let primary = start.elapsed().as_secs_f64();

    let start = Instant::now();
    let index = loaded.archive.index();
    let approximate = match request.answer_mode {
        Some(mode) => Hybrid::new(index, &reference, mode, DEFAULT_ENDPOINT_TOLERANCE)?
            .answer_batch_until(&probes.segments, cancel)?,
        None => index
            .answerer(QueryOptions::default(), DirectionMode::Nearest)
            .answer_batch_until(&probes.segments, cancel)?,
    };
    let qvis = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let exact = reference.answer_batch_until(&probes.segments, cancel)?;
    let reference_seconds = start.elapsed().as_secs_f64();

    let comparison = probes.compare(&approximate, &exact);
    let (qvis_v, exact_v) = (probes.visibility(&approximate), probes.visibility(&exact));
    let png = |pixels: &[[f64; 3]]| -> Result<String, ServiceError> {
        let bytes = encode_png(request.width, request.height, pixels)
            .map_err(|e| ServiceError::Internal(format!("encoding a PNG: {e}")))?;
        Ok(base64::engine::general_purpose::STANDARD.encode(bytes))
    };
    let images = RenderImages {
        qvis: png(&shade(&hits, &probes, &qvis_v))?,
        reference: png(&shade(&hits, &probes, &exact_v))?,
        difference: png(&difference(&qvis_v, &exact_v, DIFFERENCE_GAIN))?,
    };
    Ok(RenderResponse {
        width: request.width,
        height: request.height,
        samples: request.samples,
        camera: view.camera,
        lit_pixels: probes.lit(),
        segments: probes.segments.len(),
        seconds: RenderSeconds {
            primary,
            qvis,
            reference: reference_seconds,
        },
        mean_error: comparison.mean_error,
        false_occluded: comparison.false_occluded,
        false_free: comparison.false_free,
        classes: approximate.classes,
        images,
    })
}
