//! `qvis.Archive`: an archive memory-mapped in this process, answering
//! segment batches through the library's batch engine (the `Answerer` seam,
//! as `qvis query` does) and pencils as the HTTP API does.

use std::path::PathBuf;

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use qvis::archive::Verify;
use qvis::query::pencil::{self, PencilQuery};
use qvis::query::{DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, check_tolerance};
use qvis::wire::PencilOutcome;
use qvis::{Answerer, Answers};

use crate::batch::{self, Forms, Local};
use crate::{errors, json};

/// An archive (`.qvis`, from `qvis.build` or `qvis build`), memory-mapped.
///
/// `Archive(path, lazy=False)` opens and validates the file; every section's
/// checksum is verified at open, or with `lazy=True` on a direction's first
/// use. Raises `qvis.ArchiveError` when the file is missing, corrupt or of
/// another format version. Safe to share between threads; every query
/// releases the GIL while it runs.
#[pyclass(module = "qvis", frozen)]
pub struct Archive {
    archive: qvis::Archive,
}

#[pymethods]
impl Archive {
    #[new]
    #[pyo3(signature = (path, *, lazy = false))]
    fn new(py: Python<'_>, path: PathBuf, lazy: bool) -> PyResult<Self> {
        let verify = match lazy {
            true => Verify::Lazy,
            false => Verify::AtOpen,
        };
        let archive = py
            .detach(|| qvis::Archive::open(&path, verify))
            .map_err(errors::archive)?;
        Ok(Self { archive })
    }

    /// Whether each segment is occluded: a bool array of shape (N,).
    ///
    /// Give `segments` (N, 6: x0 y0 z0 x1 y1 z1), or `p0` and `p1` (N, 3),
    /// or rays `org`, `dir` (N, 3) with `tfar` (and `tnear`, default 0) of
    /// shape (N,) or scalars; an infinite `tfar` runs past the scene. World
    /// coordinates; float32 C-contiguous arrays are read without a copy.
    /// `variant` is "traced" or "midpoint", `tolerance` the voxel edges
    /// trimmed off each end, `threads` the worker threads (default: all
    /// cores). Raises `ValueError` for bad shapes and for non-finite or
    /// out-of-range coordinates.
    #[pyo3(signature = (segments = None, *, p0 = None, p1 = None, org = None, dir = None,
        tnear = None, tfar = None, variant = "traced", tolerance = DEFAULT_ENDPOINT_TOLERANCE,
        threads = None))]
    #[allow(clippy::too_many_arguments)]
    fn occluded<'py>(
        &self,
        py: Python<'py>,
        segments: Option<Bound<'py, PyAny>>,
        p0: Option<Bound<'py, PyAny>>,
        p1: Option<Bound<'py, PyAny>>,
        org: Option<Bound<'py, PyAny>>,
        dir: Option<Bound<'py, PyAny>>,
        tnear: Option<Bound<'py, PyAny>>,
        tfar: Option<Bound<'py, PyAny>>,
        variant: &str,
        tolerance: f64,
        threads: Option<usize>,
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
        let answers = self.answer(py, &forms, variant, tolerance, threads, false, |a| {
            a.occluded
        })?;
        Ok(PyArray1::from_vec(py, answers))
    }

    /// The visibility of each segment over the interpolated directions: a
    /// float32 array of shape (N,) in [0, 1], 1 free. Takes the arguments
    /// of `occluded`.
    #[pyo3(signature = (segments = None, *, p0 = None, p1 = None, org = None, dir = None,
        tnear = None, tfar = None, variant = "traced", tolerance = DEFAULT_ENDPOINT_TOLERANCE,
        threads = None))]
    #[allow(clippy::too_many_arguments)]
    fn visibility<'py>(
        &self,
        py: Python<'py>,
        segments: Option<Bound<'py, PyAny>>,
        p0: Option<Bound<'py, PyAny>>,
        p1: Option<Bound<'py, PyAny>>,
        org: Option<Bound<'py, PyAny>>,
        dir: Option<Bound<'py, PyAny>>,
        tnear: Option<Bound<'py, PyAny>>,
        tfar: Option<Bound<'py, PyAny>>,
        variant: &str,
        tolerance: f64,
        threads: Option<usize>,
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
        let answers = self.answer(
            py,
            &forms,
            variant,
            tolerance,
            threads,
            true,
            Answers::into_visibility,
        )?;
        Ok(PyArray1::from_vec(py, answers))
    }

    /// Answer pencil queries: a list of dicts as the HTTP API's `pencils`
    /// (`{"from": {...}, "to": {...}, "samples": 64}`, `"method": "coarse"`
    /// for coarse rays, `"snapped"` for one line per direction cell), a list of dicts back as its `answers` (visibility,
    /// std_error, ci95, ..., or `{"error": ...}` for a refused pencil; a
    /// pencil with a `"mode"` is refused: in process there is no scene for
    /// its exact parts). Raises `ValueError` for a query that is not one.
    #[pyo3(signature = (queries, *, tolerance = DEFAULT_ENDPOINT_TOLERANCE, threads = None))]
    fn pencils<'py>(
        &self,
        py: Python<'py>,
        queries: &Bound<'py, PyAny>,
        tolerance: f64,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let queries: Vec<PencilQuery> = json::from_python(queries)?;
        let tolerance = check_tolerance(tolerance).map_err(errors::value)?;
        let archive = &self.archive;
        let answers = py.detach(|| {
            archive.verify_all().map_err(errors::archive)?;
            let index = archive.index();
            let answer_all = || pencil::approximate_all(index, archive, None, &queries, tolerance);
            Ok::<_, PyErr>(match pool(threads)? {
                Some(pool) => pool.install(answer_all),
                None => answer_all(),
            })
        })?;
        let outcomes: Vec<PencilOutcome> = answers.into_iter().map(PencilOutcome::from).collect();
        json::to_python(py, &outcomes)
    }

    /// What the archive holds: its file and size, the scene's triangles,
    /// origin and world bounds, the direction set (K directions, r cells per
    /// cube face, the worst angle in degrees), the build's encoding, slicing
    /// and sizing, and per direction (`frames`) arrays of its direction
    /// (K, 3), pixel grid (K, 2: nu, nv), slices (K,) and bytes (K,).
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let archive = &self.archive;
        let (h, index) = (archive.header(), archive.index());
        let origin = glam::DVec3::from_array(h.origin);
        let world = |local: [f64; 3]| (glam::DVec3::from_array(local) + origin).to_array();
        let k = index.frames.len();
        let frames = PyDict::new(py);
        let directions: Vec<f64> = (0..k)
            .flat_map(|d| index.directions.direction(d).to_array())
            .collect();
        frames.set_item(
            "direction",
            PyArray1::from_vec(py, directions).reshape([k, 3])?,
        )?;
        let grids: Vec<u32> = index.frames.iter().flat_map(|f| [f.nu, f.nv]).collect();
        frames.set_item("resolution", PyArray1::from_vec(py, grids).reshape([k, 2])?)?;
        let slices: Vec<u32> = index.frames.iter().map(|f| f.slices).collect();
        frames.set_item("slices", PyArray1::from_vec(py, slices))?;
        let bytes: Vec<u64> = (0..k).map(|d| archive.direction_bytes(d)).collect();
        frames.set_item("bytes", PyArray1::from_vec(py, bytes))?;
        let sizing = PyDict::new(py);
        match h.fixed_resolution {
            0 => sizing.set_item("voxel", h.voxel_size)?,
            resolution => {
                sizing.set_item("resolution", resolution)?;
                sizing.set_item("slices", h.fixed_slices)?;
            }
        }
        let info = PyDict::new(py);
        info.set_item("path", archive.path().display().to_string())?;
        info.set_item("bytes", archive.size_bytes())?;
        info.set_item("triangles", h.triangle_count)?;
        info.set_item("origin", h.origin.to_vec())?;
        info.set_item("bounds", [world(h.bounds_min), world(h.bounds_max)])?;
        info.set_item("directions", h.directions)?;
        info.set_item("direction_resolution", h.direction_resolution)?;
        let worst = index.directions.worst_angle().to_degrees();
        info.set_item("worst_angle_degrees", worst)?;
        info.set_item("encoding", archive.encoding().name())?;
        info.set_item("slicing", json::to_python(py, &archive.slicing())?)?;
        info.set_item("sizing", sizing)?;
        info.set_item("frames", frames)?;
        Ok(info)
    }

    /// The archive's file.
    #[getter]
    fn path(&self) -> PathBuf {
        self.archive.path().to_owned()
    }

    fn __repr__(&self) -> String {
        format!(
            "qvis.Archive({:?}: {} directions, {} triangles)",
            self.archive.path(),
            self.archive.header().directions,
            self.archive.header().triangle_count
        )
    }
}

/// Segments converted and answered at a time. One buffer of their local
/// form (12 MiB) serves every piece of a call: a fresh batch-sized buffer
/// costs more in page faults than the conversion itself, and this one stays
/// under the allocator's threshold for handing memory back to the system.
const PIECE: usize = 1 << 18;

impl Archive {
    /// The answers to a call's batch, piece by piece: each converted under
    /// the GIL and answered with it released; `take` keeps what the call returns.
    #[allow(clippy::too_many_arguments)]
    fn answer<T: Send>(
        &self,
        py: Python<'_>,
        forms: &Forms<'_>,
        variant: &str,
        tolerance: f64,
        threads: Option<usize>,
        interpolate: bool,
        take: fn(Answers) -> Vec<T>,
    ) -> PyResult<Vec<T>> {
        let options = batch::options(variant, tolerance)?;
        let archive = &self.archive;
        let batch = Local::of(forms, archive)?;
        let pool = pool(threads)?;
        let answerer = archive
            .index()
            .answerer(options, DirectionMode::interpolating(interpolate));
        let n = batch.len();
        let (mut answers, mut buffer) = (Vec::with_capacity(n), Vec::new());
        for start in (0..n).step_by(PIECE) {
            let segments = batch.piece(start..n.min(start + PIECE), archive, &mut buffer)?;
            let piece = py.detach(|| {
                archive
                    .check_segments(segments, interpolate)
                    .map_err(errors::archive)?;
                Ok::<_, PyErr>(match &pool {
                    Some(pool) => pool.install(|| answerer.answer_batch(segments)),
                    None => answerer.answer_batch(segments),
                })
            })?;
            answers.extend(take(piece));
        }
        Ok(answers)
    }
}

/// A pool of `threads` threads (0: all cores), or `None` for the global
/// pool. More than four threads a core would only cost memory and switches
/// (and a huge count, one OS thread each, could exhaust the process), so
/// they are refused.
fn pool(threads: Option<usize>) -> PyResult<Option<rayon::ThreadPool>> {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    threads
        .map(|n| {
            if n > 4 * cores {
                let most = 4 * cores;
                return Err(errors::value(format!(
                    "threads: at most {most} (4 per core), got {n}"
                )));
            }
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(errors::value)
        })
        .transpose()
}
