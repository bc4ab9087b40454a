//! The query endpoints: segment batches (JSON or binary) and pencil batches.
//! Wire formats: `proto/wire.md`.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::AppState;
use super::catalog::{Loaded, Unavailable};
use super::error::{ApiError, ErrorBody, ServiceError, content_type_is, parse_json};
use crate::query::pencil::{self, PencilAnswer, PencilQuery};
use crate::query::{
    Cancel, DEFAULT_ENDPOINT_TOLERANCE, LocalSegment, QueryError, QueryOptions, Segment, Variant,
    answer_each, check_tolerance, decode_segments,
};

/// Bytes per Embree-style ray record: origin xyz, tnear, direction xyz, tfar (f32 LE).
pub const RAY_BYTES: usize = 32;

/// A JSON segment batch.
#[derive(Debug, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SegmentsRequest {
    /// `[x0, y0, z0, x1, y1, z1]` per segment.
    #[serde(default)]
    pub segments: Vec<[f32; 6]>,
    /// Embree-style rays, answered like segments from origin + tnear·direction to origin + tfar·direction.
    #[serde(default)]
    pub rays: Vec<Ray>,
    #[serde(flatten)]
    pub options: SegmentOptions,
}

/// An Embree-style ray; an infinite `tfar` ends beyond the scene's bounds (and needs a non-zero direction).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Ray {
    pub origin: [f32; 3],
    pub direction: [f32; 3],
    #[serde(default)]
    pub tnear: f32,
    pub tfar: f32,
}

/// Options of a segment batch (JSON fields or binary query parameters).
#[derive(
    Clone, Copy, Debug, Default, Serialize, Deserialize, utoipa::ToSchema, utoipa::IntoParams,
)]
#[into_params(parameter_in = Query)]
pub struct SegmentOptions {
    /// Answer with visibilities over the interpolated directions.
    #[serde(default)]
    pub interpolate: bool,
    /// Answer with the exact reference instead.
    #[serde(default)]
    pub exact: bool,
    #[serde(default)]
    pub variant: Option<Variant>,
    /// Endpoint tolerance in voxel edges, a finite number ≥ 0 (default 3).
    #[serde(default)]
    pub tolerance: Option<f64>,
    /// Binary bodies: `segments` (24-byte records, the default) or `rays` (32-byte records).
    #[serde(default)]
    pub layout: Option<Layout>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    Segments,
    Rays,
}

/// A JSON pencil batch.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PencilsRequest {
    pub pencils: Vec<PencilQuery>,
    /// Answer with the exact reference (same samples) instead.
    #[serde(default)]
    pub exact: bool,
    /// Endpoint tolerance in voxel edges, a finite number ≥ 0 (default 3).
    #[serde(default)]
    pub tolerance: Option<f64>,
}

/// The answers of a pencil batch, in order.
#[derive(Serialize, utoipa::ToSchema)]
pub struct PencilsResponse {
    answers: Vec<PencilOutcome>,
}

#[derive(Serialize, utoipa::ToSchema)]
#[serde(untagged)]
enum PencilOutcome {
    Answer(PencilAnswer),
    Refused { error: String },
}

/// Answer a batch of segments or rays (JSON, or binary records; `proto/wire.md`).
#[utoipa::path(post, path = "/v1/scenes/{name}/segments", tag = "queries",
    params(("name" = String, Path, description = "Scene name"), SegmentOptions),
    request_body(content(
        (SegmentsRequest = "application/json"),
        (Vec<u8> = "application/octet-stream")
    )),
    responses(
        (status = 200, description = "`{\"occluded\": [bool]}` or `{\"visibility\": [f32]}`; binary: a bitmask or f32 visibilities"),
        (status = 400, description = "Bad input", body = ErrorBody),
        (status = 404, description = "Unknown scene", body = ErrorBody),
        (status = 413, description = "Too large", body = ErrorBody),
        (status = 503, description = "Busy, still building, or past the request timeout; see Retry-After", body = ErrorBody),
    ))]
pub async fn segments(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
    Query(query): Query<SegmentOptions>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Response, ApiError> {
    let binary = content_type_is(&headers, "application/octet-stream");
    let (world, options) = if binary {
        (
            decode_binary(&body, query.layout.unwrap_or(Layout::Segments))?,
            query,
        )
    } else {
        let request: SegmentsRequest = parse_json(&body)?;
        let mut world: Vec<Item> = request
            .segments
            .iter()
            .map(|s| Item::Segment(segment_of(*s)))
            .collect();
        world.extend(request.rays.iter().map(|r| Item::Ray(*r)));
        (world, request.options)
    };
    let tolerance = endpoint_tolerance(options.tolerance)?;
    let limit = state.config.limits.segments_per_request;
    if world.len() > limit {
        return Err(ApiError::too_large(format!(
            "{} segments; at most {limit} per request",
            world.len()
        )));
    }
    let loaded = ready(&state, &name)?;
    let source = scene_source(&state, &name)?;
    let segments = to_local(&world, &loaded)?;
    let count = segments.len() as u64;
    let worker_loaded = loaded.clone();
    let answers = state
        .on_pool(move |cancel| {
            answer_segments(
                &worker_loaded,
                &source,
                &segments,
                options,
                tolerance,
                cancel,
            )
        })
        .await??;
    state.metrics.segments.inc_by(count);
    Ok(respond(answers, binary, options.interpolate))
}

/// Visibilities in [0, 1] (0 = occluded) for every segment, unless cancelled.
fn answer_segments(
    loaded: &Loaded,
    source: &std::path::Path,
    segments: &[LocalSegment],
    options: SegmentOptions,
    tolerance: f64,
    cancel: &Cancel,
) -> Result<Vec<f32>, ApiError> {
    let index = loaded.archive.index();
    if options.exact {
        let reference = loaded.reference(source).map_err(ServiceError::Reference)?;
        let free = |s: &LocalSegment| f32::from(u8::from(!reference.occluded(s.p0, s.p1)));
        return Ok(answer_each(segments, cancel, free)?);
    }
    let query = QueryOptions {
        variant: options.variant.unwrap_or(Variant::Traced),
        endpoint_tolerance: tolerance,
    };
    Ok(index.visibilities_until(segments, &query, options.interpolate, cancel)?)
}

/// The endpoint tolerance asked for, or the default; 400 when unusable.
fn endpoint_tolerance(given: Option<f64>) -> Result<f64, ApiError> {
    check_tolerance(given.unwrap_or(DEFAULT_ENDPOINT_TOLERANCE))
        .map_err(|e| ApiError::bad_request(e.to_string()))
}

fn respond(visibility: Vec<f32>, binary: bool, interpolate: bool) -> Response {
    match (binary, interpolate) {
        (true, true) => {
            let bytes: Vec<u8> = visibility.iter().flat_map(|v| v.to_le_bytes()).collect();
            ([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response()
        }
        (true, false) => {
            let mut mask = vec![0u8; visibility.len().div_ceil(8)];
            for (n, _) in visibility.iter().enumerate().filter(|(_, v)| **v == 0.0) {
                mask[n / 8] |= 1 << (n % 8);
            }
            ([(header::CONTENT_TYPE, "application/octet-stream")], mask).into_response()
        }
        (false, true) => {
            axum::Json(serde_json::json!({ "visibility": visibility })).into_response()
        }
        (false, false) => {
            let occluded: Vec<bool> = visibility.iter().map(|&v| v == 0.0).collect();
            axum::Json(serde_json::json!({ "occluded": occluded })).into_response()
        }
    }
}

/// Answer a batch of pencil queries: visibility with its error, and form factors.
#[utoipa::path(post, path = "/v1/scenes/{name}/pencils", tag = "queries",
    params(("name" = String, Path, description = "Scene name")),
    request_body = PencilsRequest,
    responses(
        (status = 200, description = "`{\"answers\": [PencilAnswer | {\"error\": string}]}`", body = PencilsResponse),
        (status = 400, description = "Bad input", body = ErrorBody),
        (status = 404, description = "Unknown scene", body = ErrorBody),
        (status = 413, description = "Too many pencils, or samples in all (`limits.pencil_samples`)", body = ErrorBody),
        (status = 503, description = "Busy, still building, or past the request timeout; see Retry-After", body = ErrorBody),
    ))]
pub async fn pencils(
    State(state): State<Arc<AppState>>,
    Path(name): Path<String>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let request: PencilsRequest = parse_json(&body)?;
    let limit = state.config.limits.pencils_per_request;
    if request.pencils.len() > limit {
        return Err(ApiError::too_large(format!(
            "{} pencils; at most {limit} per request",
            request.pencils.len()
        )));
    }
    let tolerance = endpoint_tolerance(request.tolerance)?;
    // Checked before any work: the time a batch takes grows with its samples.
    let samples: u64 = request
        .pencils
        .iter()
        .map(|q| u64::from(q.max_segments()))
        .sum();
    let limit = state.config.limits.pencil_samples;
    if samples > limit as u64 {
        return Err(ApiError::too_large(format!(
            "{samples} pencil samples in all (samples, or max_samples with a tolerance, \
             rounded up to multiples of {}); at most {limit} per request",
            pencil::REPLICATES
        )));
    }
    let loaded = ready(&state, &name)?;
    let source = scene_source(&state, &name)?;
    let count = request.pencils.len() as u64;
    let answers = state
        .on_pool(move |cancel| -> Result<_, ApiError> {
            let index = loaded.archive.index();
            Ok(if request.exact {
                let reference = loaded.reference(&source).map_err(ServiceError::Reference)?;
                pencil::answer_all_until(
                    &request.pencils,
                    index.origin,
                    |_| pencil::exact(&reference),
                    cancel,
                )?
            } else {
                pencil::answer_all_until(
                    &request.pencils,
                    index.origin,
                    |p| pencil::approximate(index, p, tolerance),
                    cancel,
                )?
            })
        })
        .await??;
    state.metrics.pencils.inc_by(count);
    let answers: Vec<PencilOutcome> = answers
        .into_iter()
        .map(|a| match a {
            Ok(answer) => PencilOutcome::Answer(answer),
            Err(e) => PencilOutcome::Refused {
                error: e.to_string(),
            },
        })
        .collect();
    Ok(axum::Json(PencilsResponse { answers }).into_response())
}

/// The scene's current archive, or why there is none.
fn ready(state: &AppState, name: &str) -> Result<Arc<Loaded>, ApiError> {
    Ok(state.catalog.ready(name).map_err(ServiceError::from)?)
}

fn scene_source(state: &AppState, name: &str) -> Result<std::path::PathBuf, ApiError> {
    state
        .catalog
        .source(name)
        .ok_or_else(|| ServiceError::from(Unavailable::NoScene(name.to_owned())).into())
}

fn segment_of(s: [f32; 6]) -> Segment {
    Segment::new(Vec3::new(s[0], s[1], s[2]), Vec3::new(s[3], s[4], s[5]))
}

/// One query of a batch, before the scene's frame is known.
enum Item {
    Segment(Segment),
    Ray(Ray),
}

/// Validate and move to local coordinates. A ray ends at origin +
/// tfar·direction; an infinite `tfar` ends beyond the scene, farther than the
/// query's own cut (see `query`), so the cut and not an endpoint trim decides,
/// along its normalized direction (so it needs one: a zero direction is refused).
fn to_local(world: &[Item], loaded: &Loaded) -> Result<Vec<LocalSegment>, ApiError> {
    let index = loaded.archive.index();
    let reach = 2.0 * index.local_bounds.diagonal();
    world
        .iter()
        .enumerate()
        .map(|(n, item)| {
            let bad = |e: QueryError| ApiError::bad_request(format!("segment {n}: {e}"));
            match item {
                Item::Segment(s) => s.to_local(index.origin).map_err(bad),
                Item::Ray(r) => {
                    let (o, d) = (Vec3::from_array(r.origin), Vec3::from_array(r.direction));
                    if r.tfar != f32::INFINITY {
                        return Segment::new(o + d * r.tnear, o + d * r.tfar)
                            .to_local(index.origin)
                            .map_err(bad);
                    }
                    let start = Segment::new(o + d * r.tnear, d)
                        .to_local(index.origin)
                        .map_err(bad)?;
                    let direction = d.as_dvec3().normalize_or_zero();
                    if direction == glam::DVec3::ZERO {
                        return Err(ApiError::bad_request(format!(
                            "segment {n}: an infinite ray needs a direction; {d} has none"
                        )));
                    }
                    let far = start.p0 + direction * (start.p0.length() + reach);
                    Ok(LocalSegment {
                        p0: start.p0,
                        p1: far,
                    })
                }
            }
        })
        .collect()
}

/// Decode a binary body of segment or ray records.
fn decode_binary(body: &[u8], layout: Layout) -> Result<Vec<Item>, ApiError> {
    match layout {
        Layout::Segments => decode_segments(body)
            .map(|segments| segments.into_iter().map(Item::Segment).collect())
            .map_err(|e| ApiError::bad_request(e.to_string())),
        Layout::Rays => {
            if !body.len().is_multiple_of(RAY_BYTES) {
                return Err(ApiError::bad_request(format!(
                    "{} bytes of rays: not a whole number of {RAY_BYTES}-byte records",
                    body.len()
                )));
            }
            Ok(body
                .chunks_exact(RAY_BYTES)
                .map(|r| {
                    let f: Vec<f32> = r
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect();
                    let ray = Ray {
                        origin: [f[0], f[1], f[2]],
                        tnear: f[3],
                        direction: [f[4], f[5], f[6]],
                        tfar: f[7],
                    };
                    Item::Ray(ray)
                })
                .collect())
        }
    }
}
