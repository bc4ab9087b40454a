//! `qvis.Client`: the methods of `qvis.Archive` over a `qvis serve`'s
//! binary segment endpoint (`proto/wire.md`) and its JSON pencil endpoint,
//! plus the scene and job endpoints; over the library's blocking client, the
//! GIL released for every request.

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use qvis::client::{ClientError, SegmentOptions};
use qvis::query::DEFAULT_ENDPOINT_TOLERANCE;
use qvis::query::pencil::PencilQuery;
use qvis::wire::{PencilOutcome, SegmentsRequest, decode_bitmask, decode_f32s};
use std::time::Duration;

use crate::batch::{self, Forms};
use crate::{errors, json};

/// Records per request by default: 6 MiB of segments, well inside the
/// server's default body and batch limits.
const BATCH: usize = 1 << 18;

/// A client of a `qvis serve` at `url` (e.g. "http://127.0.0.1:8080"),
/// sending `Authorization: Bearer TOKEN` when `token` is given (the
/// mutating endpoints of a server with a token need it).
///
/// Errors: a 400 (bad input) is a `ValueError`, a `wait` that gives up a
/// `TimeoutError`, any other failure a `qvis.ClientError` with `status`,
/// `code` and `retry_after`.
#[pyclass(module = "qvis", frozen)]
pub struct Client {
    client: qvis::client::Client,
}

#[pymethods]
impl Client {
    #[new]
    #[pyo3(signature = (url, token = None))]
    fn new(url: &str, token: Option<String>) -> Self {
        let client = qvis::client::Client::new(url);
        Self {
            client: match token {
                Some(token) => client.with_token(token),
                None => client,
            },
        }
    }

    /// The server's base URL.
    #[getter]
    fn url(&self) -> &str {
        self.client.base()
    }

    /// Whether the server is ready (`GET /readyz`: the scenes found at its
    /// start are loaded or failed).
    fn ready(&self, py: Python<'_>) -> PyResult<bool> {
        self.call(py, |c| c.ready())
    }

    /// Wait until the server is ready, at most `timeout` seconds.
    #[pyo3(signature = (timeout = 60.0))]
    fn wait_ready(&self, py: Python<'_>, timeout: f64) -> PyResult<()> {
        let timeout = seconds(timeout)?;
        self.call(py, |c| c.wait_ready(timeout))
    }

    /// The scenes the server knows: a list of dicts (name, state, error,
    /// job, archive), as `GET /v1/scenes`.
    fn scenes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let scenes = self.call(py, |c| c.scenes())?;
        json::to_python(py, &scenes)
    }

    /// One scene, as `GET /v1/scenes/{name}`.
    fn scene<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let scene = self.call(py, |c| c.scene(name))?;
        json::to_python(py, &scene)
    }

    /// Upload a `.glb` scene as `name` and build it: `glb` is its bytes or
    /// a path to the file. Returns the build job (a dict; see `wait`).
    fn upload<'py>(
        &self,
        py: Python<'py>,
        name: &str,
        glb: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let bytes = match glb.cast::<PyBytes>() {
            Ok(bytes) => bytes.as_bytes().to_vec(),
            Err(_) => std::fs::read(glb.extract::<std::path::PathBuf>()?)?,
        };
        let job = self.call(py, |c| c.upload_glb(name, &bytes))?;
        json::to_python(py, &job)
    }

    /// Serve a file of the server's scenes folder (`path` relative to it),
    /// as `name` (default: its stem). Returns the build job.
    #[pyo3(signature = (path, name = None))]
    fn register<'py>(
        &self,
        py: Python<'py>,
        path: &str,
        name: Option<&str>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let job = self.call(py, |c| c.register_path(path, name))?;
        json::to_python(py, &job)
    }

    /// Forget a scene, its archive and (if uploaded) its file.
    fn delete(&self, py: Python<'_>, name: &str) -> PyResult<()> {
        self.call(py, |c| c.delete_scene(name))
    }

    /// Rebuild a scene with other parameters (`directions`, `resolution`,
    /// `slices`, `voxel_fraction`, `encoding`, `slicing`; the server's
    /// defaults for the rest). Returns the job; the old archive serves
    /// until the new one is swapped in.
    #[pyo3(signature = (scene, **params))]
    fn submit_job<'py>(
        &self,
        py: Python<'py>,
        scene: &str,
        params: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let request = match params {
            Some(params) => json::from_python(params.as_any())?,
            None => Default::default(),
        };
        let job = self.call(py, |c| c.rebuild(scene, &request))?;
        json::to_python(py, &job)
    }

    /// Every job the server knows, as `GET /v1/jobs`.
    fn jobs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let jobs = self.call(py, |c| c.jobs())?;
        json::to_python(py, &jobs)
    }

    /// One job, by id or by its dict.
    fn job<'py>(&self, py: Python<'py>, job: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let id = job_id(job)?;
        let job = self.call(py, |c| c.job(id))?;
        json::to_python(py, &job)
    }

    /// Cancel a job (at once if queued, at its next direction if running).
    fn cancel_job<'py>(
        &self,
        py: Python<'py>,
        job: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let id = job_id(job)?;
        let job = self.call(py, |c| c.cancel_job(id))?;
        json::to_python(py, &job)
    }

    /// Wait until a job (an id, or the dict `upload`, `register` or
    /// `submit_job` returned) has finished, whichever way, at most
    /// `timeout` seconds; returns its final state (`job["state"]`:
    /// "succeeded", "failed", ...).
    #[pyo3(signature = (job, timeout = 600.0))]
    fn wait<'py>(
        &self,
        py: Python<'py>,
        job: &Bound<'py, PyAny>,
        timeout: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (id, timeout) = (job_id(job)?, seconds(timeout)?);
        let job = self.call(py, |c| c.wait_job(id, timeout))?;
        json::to_python(py, &job)
    }

    /// Wait until a scene is no longer building (ready or failed), at most
    /// `timeout` seconds; returns it.
    #[pyo3(signature = (name, timeout = 600.0))]
    fn wait_scene<'py>(
        &self,
        py: Python<'py>,
        name: &str,
        timeout: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let timeout = seconds(timeout)?;
        let scene = self.call(py, |c| c.wait_scene(name, timeout))?;
        json::to_python(py, &scene)
    }

    /// `Archive.occluded` for the scene `scene` of the server: the same
    /// forms and options, plus `exact` (the server's exact reference) and
    /// `batch` (records per request).
    #[pyo3(signature = (scene, segments = None, *, p0 = None, p1 = None, org = None, dir = None,
        tnear = None, tfar = None, variant = "traced", tolerance = DEFAULT_ENDPOINT_TOLERANCE,
        exact = false, batch = BATCH))]
    #[allow(clippy::too_many_arguments)]
    fn occluded<'py>(
        &self,
        py: Python<'py>,
        scene: &str,
        segments: Option<Bound<'py, PyAny>>,
        p0: Option<Bound<'py, PyAny>>,
        p1: Option<Bound<'py, PyAny>>,
        org: Option<Bound<'py, PyAny>>,
        dir: Option<Bound<'py, PyAny>>,
        tnear: Option<Bound<'py, PyAny>>,
        tfar: Option<Bound<'py, PyAny>>,
        variant: &str,
        tolerance: f64,
        exact: bool,
        batch: usize,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let forms = Forms {
            segments,
            p0,
            p1,
            org,
            dir,
            tnear,
            tfar,
        };
        let request = self.request(&forms, variant, tolerance, exact, false)?;
        let answers = self.answer(py, scene, &request, batch, decode_bitmask)?;
        Ok(PyArray1::from_vec(py, answers))
    }

    /// `Archive.visibility` for the scene `scene` of the server (see `occluded`).
    #[pyo3(signature = (scene, segments = None, *, p0 = None, p1 = None, org = None, dir = None,
        tnear = None, tfar = None, variant = "traced", tolerance = DEFAULT_ENDPOINT_TOLERANCE,
        exact = false, batch = BATCH))]
    #[allow(clippy::too_many_arguments)]
    fn visibility<'py>(
        &self,
        py: Python<'py>,
        scene: &str,
        segments: Option<Bound<'py, PyAny>>,
        p0: Option<Bound<'py, PyAny>>,
        p1: Option<Bound<'py, PyAny>>,
        org: Option<Bound<'py, PyAny>>,
        dir: Option<Bound<'py, PyAny>>,
        tnear: Option<Bound<'py, PyAny>>,
        tfar: Option<Bound<'py, PyAny>>,
        variant: &str,
        tolerance: f64,
        exact: bool,
        batch: usize,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let forms = Forms {
            segments,
            p0,
            p1,
            org,
            dir,
            tnear,
            tfar,
        };
        let request = self.request(&forms, variant, tolerance, exact, true)?;
        let answers = self.answer(py, scene, &request, batch, decode_f32s)?;
        Ok(PyArray1::from_vec(py, answers))
    }

    /// `Archive.pencils` for the scene `scene` of the server; with `exact`,
    /// answered by its exact reference on the same samples (a query in a
    /// mode or by coarse rays is then refused).
    #[pyo3(signature = (scene, queries, *, exact = false))]
    fn pencils<'py>(
        &self,
        py: Python<'py>,
        scene: &str,
        queries: &Bound<'py, PyAny>,
        exact: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let queries: Vec<PencilQuery> = json::from_python(queries)?;
        let answers = self.call(py, |c| c.pencils(scene, &queries, exact))?;
        let outcomes: Vec<PencilOutcome> = answers
            .into_iter()
            .map(|a| match a {
                Ok(answer) => PencilOutcome::Answer(answer),
                Err(error) => PencilOutcome::Refused { error },
            })
            .collect();
        json::to_python(py, &outcomes)
    }

    fn __repr__(&self) -> String {
        format!("qvis.Client({:?})", self.client.base())
    }
}

impl Client {
    /// `work` on the client with the GIL released, its error as Python's.
    fn call<T: Send>(
        &self,
        py: Python<'_>,
        work: impl FnOnce(&qvis::client::Client) -> Result<T, ClientError> + Send,
    ) -> PyResult<T> {
        let client = &self.client;
        py.detach(|| work(client))
            .map_err(|e| errors::client(py, e))
    }

    /// A call's batch with its options, checked as `Archive` checks them.
    fn request(
        &self,
        forms: &Forms<'_>,
        variant: &str,
        tolerance: f64,
        exact: bool,
        interpolate: bool,
    ) -> PyResult<SegmentsRequest> {
        let options = batch::options(variant, tolerance)?;
        Ok(SegmentsRequest {
            options: SegmentOptions {
                interpolate,
                exact,
                variant: Some(options.variant),
                tolerance: Some(options.endpoint_tolerance),
                layout: None,
                mode: None,
            },
            ..forms.request()?
        })
    }

    /// The answers to `request`, in binary requests of at most `batch`
    /// records, each decoded by `decode`.
    fn answer<T: Send>(
        &self,
        py: Python<'_>,
        scene: &str,
        request: &SegmentsRequest,
        batch: usize,
        decode: fn(&[u8], usize) -> Result<Vec<T>, qvis::wire::WireError>,
    ) -> PyResult<Vec<T>> {
        if batch == 0 {
            return Err(errors::value("batch must be at least 1 record"));
        }
        let (layout, body) = batch::body(request);
        let query = SegmentOptions {
            layout: Some(layout),
            ..request.options
        }
        .query_string();
        let record = layout.record_bytes();
        self.call(py, |c| {
            let mut answers = Vec::with_capacity(body.len() / record);
            for chunk in body.chunks(batch * record) {
                let reply = c.segments_raw(scene, &query, chunk)?;
                answers.extend(decode(&reply, chunk.len() / record)?);
            }
            Ok(answers)
        })
    }
}

/// A job's id: an int, or a job dict's `"id"`.
fn job_id(job: &Bound<'_, PyAny>) -> PyResult<u64> {
    match job.cast::<PyDict>() {
        Ok(dict) => match dict.get_item("id")? {
            Some(id) => id.extract(),
            None => Err(errors::value("a job dict needs its \"id\"")),
        },
        Err(_) => job.extract(),
    }
}

/// A timeout in seconds as a duration; `ValueError` unless finite and ≥ 0.
fn seconds(timeout: f64) -> PyResult<Duration> {
    Duration::try_from_secs_f64(timeout).map_err(errors::value)
}
