//! The query endpoints: segment batches (JSON or binary) and pencil batches.
//! Wire formats: `proto/wire.md`.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::catalog::{Loaded, Unavailable};
use super::error::{ErrorBody, ServiceError, content_type_is, parse_json};
use crate::query::pencil::{self, PencilQuery};
use crate::query::{
    Answerer, Answers, Cancel, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Hybrid, LocalSegment,
    NoProofs, QueryOptions, Variant, check_tolerance,
};
use crate::reference::Reference;

use crate::wire::{
    CLASSES_HEADER, PencilOutcome, PencilsResponse, SegmentOptions, SegmentsResponse,
    classes_header, encode_answers,
};
pub use crate::wire::{PencilsRequest, SegmentsRequest};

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
) -> Result<Response, ServiceError> {
    let binary = content_type_is(&headers, "application/octet-stream");
    let request = if binary {
        SegmentsRequest::decode(&body, query)?
    } else {
        parse_json::<SegmentsRequest>(&body)?
    };
    let options = request.options;
    let tolerance = endpoint_tolerance(options.tolerance)?;
    check_mode(&options)?;
    let limit = state.config.limits.segments_per_request;
    if request.len() > limit {
        return Err(ServiceError::TooLarge(format!(
            "{} segments; at most {limit} per request",
            request.len()
        )));
    }
    let loaded = ready(&state, &name)?;
    let source = scene_source(&state, &name)?;
    let index = loaded.archive.index();
    let segments = request.to_local(index.origin, &index.local_bounds)?;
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
    if let Some(classes) = &answers.classes {
        state.metrics.count_classes(classes);
    }
    Ok(respond(answers, binary, options.interpolate))
}

/// A mode answers all or nothing, from the archive: not with `interpolate`
/// or `exact`.
fn check_mode(options: &SegmentOptions) -> Result<(), ServiceError> {
    match options.mode {
        Some(mode) if options.interpolate || options.exact => {
            Err(ServiceError::BadRequest(format!(
                "mode {} answers all or nothing from the archive; \
                 it does not combine with interpolate or exact",
                mode.name()
            )))
        }
        _ => Ok(()),
    }
}

/// Exact pencils are the reference's answers on their samples: a mode or
/// coarse rays, whose answers report what the archive did (`classes`,
/// `coarse`), would be silently dropped, so they are refused. (Samples are
/// what the reference answers; a variant, interpolated directions or
/// snapped lines change only the archive's answers, and are left as they
/// are, though a snapped pencil with interpolated directions is refused
/// either way.)
fn check_exact_pencils(request: &PencilsRequest) -> Result<(), ServiceError> {
    let archive_only = |q: &PencilQuery| {
        let coarse = q.method == Some(pencil::Method::Coarse);
        [(q.mode.is_some(), "mode"), (coarse, "method coarse")]
            .into_iter()
            .find_map(|(asked, what)| asked.then_some(what))
    };
    let asked = (request.pencils.iter().enumerate())
        .find_map(|(k, q)| archive_only(q).map(|what| (k, what)));
    match (request.exact, asked) {
        (true, Some((k, what))) => Err(ServiceError::BadRequest(format!(
            "pencils[{k}]: {what} says how the archive answers; \"exact\": true answers \
             every sample with the exact reference"
        ))),
        _ => Ok(()),
    }
}

/// The answers to every segment, unless cancelled.
fn answer_segments(
    loaded: &Loaded,
    source: &std::path::Path,
    segments: &[LocalSegment],
    options: SegmentOptions,
    tolerance: f64,
    cancel: &Cancel,
) -> Result<Answers, ServiceError> {
    if options.exact {
        let reference = loaded.reference(source).map_err(ServiceError::Reference)?;
        return Ok(reference.answer_batch_until(segments, cancel)?);
    }
    let index = loaded.archive.index();
    if let Some(mode) = options.mode {
        let reference = mode_reference(loaded, source)?;
        let hybrid = Hybrid::new(index, &reference, mode, tolerance)?;
        return Ok(hybrid.answer_batch_until(segments, cancel)?);
    }
    let query = QueryOptions {
        variant: options.variant.unwrap_or(Variant::Traced),
        endpoint_tolerance: tolerance,
    };
    let directions = DirectionMode::interpolating(options.interpolate);
    let answerer = index.answerer(query, directions);
    Ok(answerer.answer_batch_until(segments, cancel)?)
}

/// 409 `no_proofs` unless the scene's archive holds the proof layers that
/// answering in a mode needs.
pub(super) fn require_proofs(loaded: &Loaded) -> Result<(), ServiceError> {
    match loaded.archive.index().proofs {
        Some(_) => Ok(()),
        None => Err(ServiceError::NoProofs(NoProofs)),
    }
}

/// The scene's exact reference, for answering in a mode: the proofs are
/// checked first, so that without them no reference is built.
fn mode_reference(
    loaded: &Loaded,
    source: &std::path::Path,
) -> Result<Arc<Reference>, ServiceError> {
    require_proofs(loaded)?;
    loaded.reference(source).map_err(ServiceError::Reference)
}

/// The endpoint tolerance asked for, or the default; 400 when unusable.
fn endpoint_tolerance(given: Option<f64>) -> Result<f64, ServiceError> {
    Ok(check_tolerance(
        given.unwrap_or(DEFAULT_ENDPOINT_TOLERANCE),
    )?)
}

fn respond(answers: Answers, binary: bool, interpolate: bool) -> Response {
    match binary {
        true => {
            let classes = answers.classes.as_ref().map(classes_header);
            let mut response = (
                [(header::CONTENT_TYPE, "application/octet-stream")],
                encode_answers(answers, interpolate),
            )
                .into_response();
            if let Some(classes) = classes.and_then(|c| c.parse().ok()) {
                response.headers_mut().insert(CLASSES_HEADER, classes);
            }
            response
        }
        false => axum::Json(SegmentsResponse::new(answers, interpolate)).into_response(),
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
) -> Result<Response, ServiceError> {
    let request: PencilsRequest = parse_json(&body)?;
    let limit = state.config.limits.pencils_per_request;
    if request.pencils.len() > limit {
        return Err(ServiceError::TooLarge(format!(
            "{} pencils; at most {limit} per request",
            request.pencils.len()
        )));
    }
    check_exact_pencils(&request)?;
    let tolerance = endpoint_tolerance(request.tolerance)?;
    // Checked before any work: the time a batch takes grows with its samples.
    let samples: u64 = request
        .pencils
        .iter()
        .map(|q| u64::from(q.max_segments()))
        .sum();
    let limit = state.config.limits.pencil_samples;
    if samples > limit as u64 {
        return Err(ServiceError::TooLarge(format!(
            "{samples} pencil samples in all (samples, or max_samples with a tolerance, \
             rounded up to multiples of {}); at most {limit} per request",
            pencil::REPLICATES
        )));
    }
    let loaded = ready(&state, &name)?;
    let source = scene_source(&state, &name)?;
    let count = request.pencils.len() as u64;
    let answers = state
        .on_pool(move |cancel| -> Result<_, ServiceError> {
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
                // Only pencils in a mode need the reference (and the proofs).
                let reference = match request.pencils.iter().any(|q| q.mode.is_some()) {
                    true => Some(mode_reference(&loaded, &source)?),
                    false => None,
                };
                pencil::approximate_all_until(
                    index,
                    &loaded.archive,
                    reference.as_deref(),
                    &request.pencils,
                    tolerance,
                    cancel,
                )?
            })
        })
        .await??;
    state.metrics.pencils.inc_by(count);
    let answers: Vec<PencilOutcome> = answers.into_iter().map(PencilOutcome::from).collect();
    Ok(axum::Json(PencilsResponse { answers }).into_response())
}

/// The scene's current archive, or why there is none.
pub(super) fn ready(state: &AppState, name: &str) -> Result<Arc<Loaded>, ServiceError> {
    Ok(state.catalog.ready(name)?)
}

pub(super) fn scene_source(
    state: &AppState,
    name: &str,
) -> Result<std::path::PathBuf, ServiceError> {
    state
        .catalog
        .source(name)
        .ok_or_else(|| Unavailable::NoScene(name.to_owned()).into())
}
