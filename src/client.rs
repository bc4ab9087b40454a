//! A blocking HTTP client of `qvis serve` (ureq), with one typed call per
//! endpoint.
//!
//! It exists so that tests, examples and scripts talk to the server exactly
//! as a remote caller would — real sockets, real status codes — without each
//! of them re-deriving the wire formats of `proto/wire.md`. Every call goes
//! through one request helper, which attaches the bearer token, reads the
//! whole answer and turns any 4xx/5xx into a [`ClientError::Api`] carrying
//! the JSON error body's code and message.
//!
//! The client blocks: do not call it from an async runtime's worker threads.

use std::time::{Duration, Instant};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use ureq::http::{self, Method, header};

use crate::query::pencil::{PencilAnswer, PencilQuery};
use crate::query::{ClassCounts, Segment};
pub use crate::server::{ArchiveInfo, SceneInfo, SceneStatus};
use crate::server::{BuildRequest, JobInfo};
use crate::wire::{
    CLASSES_HEADER, Layout, PencilsRequest, PencilsResponse, SegmentsRequest, SegmentsResponse,
    decode_bitmask, decode_f32s, encode_rays, encode_segments, parse_classes_header,
};
// The options of a batch are the wire's; whether visibilities or occlusion
// come back, and the binary layout, are chosen by the call (`visibility_*`
// vs `segments_*`, `rays_*`), which sets `interpolate` and `layout`.
pub use crate::wire::{Ray, SegmentOptions, WireError};

/// Largest answer body read (a million f32 visibilities is 4 MB).
const MAX_BODY_BYTES: u64 = 1 << 30;
/// How often the `wait_*` calls poll.
const POLL: Duration = Duration::from_millis(50);

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server answered with an error status and (normally) a JSON error body.
    #[error("HTTP {status} {code}: {message}")]
    Api {
        /// The HTTP status.
        status: u16,
        /// The error's stable code (`proto/wire.md`).
        code: String,
        /// What went wrong, for people.
        message: String,
        /// Seconds from a `Retry-After` header (busy, or a scene still building).
        retry_after: Option<u32>,
    },
    /// No answer: connection refused, reset, timed out.
    #[error("transport: {0}")]
    Transport(#[from] ureq::Error),
    /// An answer that does not have the documented shape.
    #[error("unexpected answer: {0}")]
    Decode(String),
    /// A `wait_*` call gave up.
    #[error("gave up after {0:?} waiting for {1}")]
    Timeout(Duration, String),
}

impl ClientError {
    /// The HTTP status of an API error, `None` for the other kinds.
    pub fn status(&self) -> Option<u16> {
        match self {
            Self::Api { status, .. } => Some(*status),
            _ => None,
        }
    }

    fn decode(what: impl std::fmt::Display) -> Self {
        Self::Decode(what.to_string())
    }
}

impl From<WireError> for ClientError {
    fn from(e: WireError) -> Self {
        Self::decode(e)
    }
}

/// The client's results: [`ClientError`] by default.
pub type Result<T, E = ClientError> = std::result::Result<T, E>;

#[derive(Serialize)]
struct RegisterBody<'a> {
    path: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    name: Option<&'a str>,
}

#[derive(Deserialize)]
struct JobReply {
    job: JobInfo,
}

#[derive(Deserialize)]
struct JobsReply {
    jobs: Vec<JobInfo>,
}

#[derive(Deserialize)]
struct ScenesReply {
    scenes: Vec<SceneInfo>,
}

#[derive(Deserialize)]
struct ErrorReply {
    error: ErrorDetail,
}

#[derive(Deserialize)]
struct ErrorDetail {
    code: String,
    message: String,
}

/// A request body and its content type.
struct Payload<'a> {
    content_type: &'a str,
    bytes: &'a [u8],
}

/// A successful answer: its status (200, 202, 204) and body.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Reply {
    /// 200, 202 or 204.
    pub status: u16,
    /// The body as sent.
    pub body: Vec<u8>,
    /// A binary segment answer's class counts, in a mode.
    pub classes: Option<ClassCounts>,
}

/// A client of one server.
#[derive(Clone, Debug)]
pub struct Client {
    base: String,
    token: Option<String>,
    agent: ureq::Agent,
}

impl Client {
    /// A client of the server at `base`, e.g. `http://127.0.0.1:8080`.
    ///
    /// Error statuses are answers here, not transport errors: the helper reads
    /// their JSON bodies. The global timeout outlasts the server's own (60 s
    /// by default) so that its 503 arrives rather than a client-side cut.
    pub fn new(base: impl Into<String>) -> Self {
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(120)))
            .build()
            .new_agent();
        Self {
            base: base.into().trim_end_matches('/').to_owned(),
            token: None,
            agent,
        }
    }

    /// The same client sending `Authorization: Bearer TOKEN` (for the mutating endpoints).
    pub fn with_token(mut self, token: impl Into<String>) -> Self {
        self.token = Some(token.into());
        self
    }

    /// The base URL requests go to.
    pub fn base(&self) -> &str {
        &self.base
    }

    /// `GET /healthz`: the process is up.
    pub fn health(&self) -> Result<()> {
        self.send(Method::GET, "/healthz", None).map(drop)
    }

    /// `GET /readyz`: false (503) until the scenes found at start are loaded or failed.
    pub fn ready(&self) -> Result<bool> {
        match self.send(Method::GET, "/readyz", None) {
            Ok(_) => Ok(true),
            Err(e) if e.status() == Some(503) => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// Poll `/readyz` until it says ready.
    pub fn wait_ready(&self, timeout: Duration) -> Result<()> {
        poll(timeout, "the server to be ready", || {
            Ok(self.ready()?.then_some(()))
        })
    }

    /// `GET /metrics`: Prometheus text.
    pub fn metrics(&self) -> Result<String> {
        let reply = self.send(Method::GET, "/metrics", None)?;
        String::from_utf8(reply.body).map_err(ClientError::decode)
    }

    /// `GET /v1/scenes`.
    pub fn scenes(&self) -> Result<Vec<SceneInfo>> {
        Ok(self.get::<ScenesReply>("/v1/scenes")?.scenes)
    }

    /// `GET /v1/scenes/{name}`.
    pub fn scene(&self, name: &str) -> Result<SceneInfo> {
        self.get(&scene_path(name, ""))
    }

    /// Poll a scene until it is no longer building (ready or failed).
    pub fn wait_scene(&self, name: &str, timeout: Duration) -> Result<SceneInfo> {
        poll(timeout, &format!("scene {name}"), || {
            let scene = self.scene(name)?;
            Ok((scene.state != SceneStatus::Building).then_some(scene))
        })
    }

    /// `POST /v1/scenes?name=N` with a `.glb` body: upload a scene and build it.
    pub fn upload_glb(&self, name: &str, glb: &[u8]) -> Result<JobInfo> {
        let payload = Payload {
            content_type: "model/gltf-binary",
            bytes: glb,
        };
        let path = format!("/v1/scenes?name={}", escape(name));
        Ok(self.post::<JobReply>(&path, payload)?.job)
    }

    /// `POST /v1/scenes` with `{"path", "name"?}`: serve a file of the server's scenes folder.
    pub fn register_path(&self, path: &str, name: Option<&str>) -> Result<JobInfo> {
        let body = json_bytes(&RegisterBody { path, name })?;
        Ok(self.post::<JobReply>("/v1/scenes", json(&body))?.job)
    }

    /// `DELETE /v1/scenes/{name}`: forget a scene, its archive and (if uploaded) its file.
    pub fn delete_scene(&self, name: &str) -> Result<()> {
        self.send(Method::DELETE, &scene_path(name, ""), None)
            .map(drop)
    }

    /// `POST /v1/scenes/{name}/jobs`: rebuild with other parameters; the old
    /// archive serves until the new one is swapped in.
    pub fn rebuild(&self, name: &str, request: &BuildRequest) -> Result<JobInfo> {
        let body = json_bytes(request)?;
        Ok(self
            .post::<JobReply>(&scene_path(name, "/jobs"), json(&body))?
            .job)
    }

    /// `GET /v1/jobs`.
    pub fn jobs(&self) -> Result<Vec<JobInfo>> {
        Ok(self.get::<JobsReply>("/v1/jobs")?.jobs)
    }

    /// `GET /v1/jobs/{id}`.
    pub fn job(&self, id: u64) -> Result<JobInfo> {
        self.get(&format!("/v1/jobs/{id}"))
    }

    /// Poll a job until it has finished, whichever way.
    pub fn wait_job(&self, id: u64, timeout: Duration) -> Result<JobInfo> {
        poll(timeout, &format!("job {id}"), || {
            let job = self.job(id)?;
            Ok(job.state.is_finished().then_some(job))
        })
    }

    /// `DELETE /v1/jobs/{id}`: cancel (at once if queued, at the next direction if running).
    pub fn cancel_job(&self, id: u64) -> Result<JobInfo> {
        decode(
            &self
                .send(Method::DELETE, &format!("/v1/jobs/{id}"), None)?
                .body,
        )
    }

    /// Occlusion of each segment, as JSON.
    pub fn segments_json(
        &self,
        name: &str,
        segments: &[Segment],
        options: &SegmentOptions,
    ) -> Result<Vec<bool>> {
        let request = SegmentsRequest {
            segments: segments.iter().map(Segment::to_array).collect(),
            ..json_request(options, false)
        };
        occluded_of(self.json_batch(name, &request)?)
    }

    /// Occlusion of each segment and, in a mode, the class counts, as JSON.
    pub fn segments_classified(
        &self,
        name: &str,
        segments: &[Segment],
        options: &SegmentOptions,
    ) -> Result<(Vec<bool>, Option<ClassCounts>)> {
        let request = SegmentsRequest {
            segments: segments.iter().map(Segment::to_array).collect(),
            ..json_request(options, false)
        };
        match self.json_batch(name, &request)? {
            SegmentsResponse::Occluded { occluded, classes } => Ok((occluded, classes)),
            SegmentsResponse::Visibility { .. } => {
                Err(ClientError::decode("no \"occluded\" field"))
            }
        }
    }

    /// Visibility in [0, 1] of each segment over the interpolated directions, as JSON.
    pub fn visibility_json(
        &self,
        name: &str,
        segments: &[Segment],
        options: &SegmentOptions,
    ) -> Result<Vec<f32>> {
        let request = SegmentsRequest {
            segments: segments.iter().map(Segment::to_array).collect(),
            ..json_request(options, true)
        };
        visibility_of(self.json_batch(name, &request)?)
    }

    /// Occlusion of each ray, as JSON.
    pub fn rays_json(
        &self,
        name: &str,
        rays: &[Ray],
        options: &SegmentOptions,
    ) -> Result<Vec<bool>> {
        let request = SegmentsRequest {
            rays: rays.to_vec(),
            ..json_request(options, false)
        };
        occluded_of(self.json_batch(name, &request)?)
    }

    /// Occlusion of each segment: 24-byte records in, a bitmask back.
    pub fn segments_binary(
        &self,
        name: &str,
        segments: &[Segment],
        options: &SegmentOptions,
    ) -> Result<Vec<bool>> {
        let options = binary_options(options, Layout::Segments, false);
        let bytes = self.binary_batch(name, &options, &encode_segments(segments))?;
        Ok(decode_bitmask(&bytes, segments.len())?)
    }

    /// Visibility of each segment: 24-byte records in, f32 LE back.
    pub fn visibility_binary(
        &self,
        name: &str,
        segments: &[Segment],
        options: &SegmentOptions,
    ) -> Result<Vec<f32>> {
        let options = binary_options(options, Layout::Segments, true);
        let bytes = self.binary_batch(name, &options, &encode_segments(segments))?;
        Ok(decode_f32s(&bytes, segments.len())?)
    }

    /// Occlusion of each ray: 32-byte records in, a bitmask back.
    pub fn rays_binary(
        &self,
        name: &str,
        rays: &[Ray],
        options: &SegmentOptions,
    ) -> Result<Vec<bool>> {
        let options = binary_options(options, Layout::Rays, false);
        let bytes = self.binary_batch(name, &options, &encode_rays(rays))?;
        Ok(decode_bitmask(&bytes, rays.len())?)
    }

    /// Send raw bytes to the segments endpoint as `application/octet-stream`
    /// with a raw query string (`interpolate=true&layout=rays`, or empty),
    /// for callers that hold encoded records already.
    pub fn segments_raw(&self, name: &str, query: &str, body: &[u8]) -> Result<Vec<u8>> {
        let path = scene_path(name, &format!("/segments?{query}"));
        Ok(self.post_raw(&path, "application/octet-stream", body)?.body)
    }

    /// POST any body to any path: the escape hatch for what the typed calls
    /// cannot say (malformed input, say). Error statuses are still errors.
    pub fn post_raw(&self, path: &str, content_type: &str, body: &[u8]) -> Result<Reply> {
        let payload = Payload {
            content_type,
            bytes: body,
        };
        self.send(Method::POST, path, Some(payload))
    }

    /// Pencils: one answer per query, or the server's reason for refusing that one.
    pub fn pencils(
        &self,
        name: &str,
        pencils: &[PencilQuery],
        exact: bool,
    ) -> Result<Vec<Result<PencilAnswer, String>>> {
        let request = PencilsRequest {
            pencils: pencils.to_vec(),
            exact,
            tolerance: None,
        };
        let body = json_bytes(&request)?;
        let reply: PencilsResponse = self.post(&scene_path(name, "/pencils"), json(&body))?;
        if reply.answers.len() != pencils.len() {
            return Err(ClientError::decode(format!(
                "{} answers to {} pencils",
                reply.answers.len(),
                pencils.len()
            )));
        }
        Ok(reply.answers.into_iter().map(|o| o.into_result()).collect())
    }

    /// A JSON segment batch, its answer checked to hold one entry per query.
    fn json_batch(&self, name: &str, request: &SegmentsRequest) -> Result<SegmentsResponse> {
        let body = json_bytes(request)?;
        let answer: SegmentsResponse = self.post(&scene_path(name, "/segments"), json(&body))?;
        match answer.len() == request.len() {
            true => Ok(answer),
            false => Err(ClientError::decode(format!(
                "{} answers to {} queries",
                answer.len(),
                request.len()
            ))),
        }
    }

    /// A binary segment batch of encoded records; the answer's raw bytes.
    fn binary_batch(
        &self,
        name: &str,
        options: &SegmentOptions,
        records: &[u8],
    ) -> Result<Vec<u8>> {
        self.segments_raw(name, &options.query_string(), records)
    }

    fn get<T: DeserializeOwned>(&self, path: &str) -> Result<T> {
        decode(&self.send(Method::GET, path, None)?.body)
    }

    fn post<T: DeserializeOwned>(&self, path: &str, payload: Payload<'_>) -> Result<T> {
        decode(&self.send(Method::POST, path, Some(payload))?.body)
    }

    /// The one request helper: token, body, whole answer, error statuses as
    /// [`ClientError::Api`].
    fn send(&self, method: Method, path: &str, payload: Option<Payload<'_>>) -> Result<Reply> {
        let mut request = http::Request::builder()
            .method(method)
            .uri(format!("{}{path}", self.base));
        if let Some(token) = &self.token {
            request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
        }
        let response = match payload {
            Some(p) => {
                let request = request.header(header::CONTENT_TYPE, p.content_type);
                self.agent
                    .run(request.body(p.bytes).map_err(ClientError::decode)?)
            }
            None => self
                .agent
                .run(request.body(()).map_err(ClientError::decode)?),
        }?;
        let status = response.status().as_u16();
        let retry_after = response
            .headers()
            .get(header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok()?.trim().parse().ok());
        let classes = response
            .headers()
            .get(CLASSES_HEADER)
            .and_then(|v| parse_classes_header(v.to_str().ok()?));
        let bytes = response
            .into_body()
            .with_config()
            .limit(MAX_BODY_BYTES)
            .read_to_vec()?;
        if status >= 400 {
            return Err(api_error(status, retry_after, &bytes));
        }
        Ok(Reply {
            status,
            body: bytes,
            classes,
        })
    }
}

/// An error answer from its JSON body (or, failing that, its text).
fn api_error(status: u16, retry_after: Option<u32>, body: &[u8]) -> ClientError {
    let (code, message) = match serde_json::from_slice::<ErrorReply>(body) {
        Ok(reply) => (reply.error.code, reply.error.message),
        Err(_) => (
            "unknown".to_owned(),
            String::from_utf8_lossy(body).trim().to_owned(),
        ),
    };
    ClientError::Api {
        status,
        code,
        message,
        retry_after,
    }
}

fn json(bytes: &[u8]) -> Payload<'_> {
    Payload {
        content_type: "application/json",
        bytes,
    }
}

fn json_bytes(value: &impl Serialize) -> Result<Vec<u8>> {
    serde_json::to_vec(value).map_err(ClientError::decode)
}

fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T> {
    serde_json::from_slice(bytes).map_err(ClientError::decode)
}

/// A JSON batch of no records yet: `options`, answered as visibilities when `interpolate`.
fn json_request(options: &SegmentOptions, interpolate: bool) -> SegmentsRequest {
    SegmentsRequest {
        options: SegmentOptions {
            interpolate,
            layout: None,
            ..*options
        },
        ..SegmentsRequest::default()
    }
}

fn binary_options(options: &SegmentOptions, layout: Layout, interpolate: bool) -> SegmentOptions {
    SegmentOptions {
        interpolate,
        layout: Some(layout),
        ..*options
    }
}

fn occluded_of(answer: SegmentsResponse) -> Result<Vec<bool>> {
    match answer {
        SegmentsResponse::Occluded { occluded, .. } => Ok(occluded),
        SegmentsResponse::Visibility { .. } => Err(ClientError::decode("no \"occluded\" field")),
    }
}

fn visibility_of(answer: SegmentsResponse) -> Result<Vec<f32>> {
    match answer {
        SegmentsResponse::Visibility { visibility } => Ok(visibility),
        SegmentsResponse::Occluded { .. } => Err(ClientError::decode("no \"visibility\" field")),
    }
}

/// `/v1/scenes/{name}{rest}`, the name escaped.
fn scene_path(name: &str, rest: &str) -> String {
    format!("/v1/scenes/{}{rest}", escape(name))
}

/// Percent-encode everything but RFC 3986's unreserved characters (scene
/// names are those already; anything else must not change the path).
fn escape(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                char::from(b).to_string()
            }
            b => format!("%{b:02X}"),
        })
        .collect()
}

/// Call `check` every [`POLL`] until it yields a value or `timeout` passes.
fn poll<T>(
    timeout: Duration,
    what: &str,
    mut check: impl FnMut() -> Result<Option<T>>,
) -> Result<T> {
    let start = Instant::now();
    loop {
        if let Some(value) = check()? {
            return Ok(value);
        }
        if start.elapsed() > timeout {
            return Err(ClientError::Timeout(timeout, what.to_owned()));
        }
        std::thread::sleep(POLL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_escaped() {
        assert_eq!(escape("a b/../c"), "a%20b%2F..%2Fc");
        assert_eq!(escape("tree_1.v2"), "tree_1.v2");
    }
}
