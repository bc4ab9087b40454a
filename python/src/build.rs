//! `qvis.build`'s native half: load a scene and build its archive with the
//! GIL released, calling back with the progress (`qvis.build` turns the
//! calls into a progress bar) and stopping cleanly on Ctrl-C.

use std::ops::ControlFlow;
use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use qvis::archive::{BuildParams, DEFAULT_DIRECTION_RESOLUTION, Progress};
use qvis::{EncodingKind, FrameSizing, Scene, SliceRule};

use crate::{errors, json};

/// Build the archive of the scene file `scene` (.glb, .gltf, .obj) at `out`
/// (replaced atomically), as `qvis build` does; `progress(done, total)` is
/// called after each direction. Returns the build report as a dict.
#[pyfunction]
#[pyo3(signature = (scene, out, *, directions = DEFAULT_DIRECTION_RESOLUTION, resolution = None,
    slices = None, voxel = None, slicing = "sampled", encoding = "runs", progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn build<'py>(
    py: Python<'py>,
    scene: PathBuf,
    out: PathBuf,
    directions: u32,
    resolution: Option<u32>,
    slices: Option<u32>,
    voxel: Option<f64>,
    slicing: &str,
    encoding: &str,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let params = BuildParams {
        direction_resolution: directions,
        sizing: FrameSizing::from_flags(resolution, slices, voxel).map_err(errors::value)?,
        encoding: json::named::<EncodingKind>(
            encoding,
            "encoding",
            "\"runs\", \"bits\" or \"depth-tree\"",
        )?,
        slicing: json::named::<SliceRule>(slicing, "slicing", "\"sampled\" or \"conservative\"")?,
        proofs: true,
    };
    // The first error the progress callback raised (or a Ctrl-C), which stopped the build.
    let mut stopped: Option<PyErr> = None;
    let built = py.detach(|| {
        let scene = Scene::load(&scene).map_err(errors::scene)?;
        let report = qvis::build(&scene, &params, &out, |p| {
            report_progress(&progress, p, &mut stopped)
        });
        Ok::<_, PyErr>((scene, report))
    });
    let (scene, report) = built?;
    let report = match (report, stopped) {
        (_, Some(e)) => return Err(e),
        (report, None) => report.map_err(errors::archive)?,
    };
    let dict = PyDict::new(py);
    dict.set_item("path", report.path.display().to_string())?;
    dict.set_item("bytes", report.bytes)?;
    dict.set_item("directions", report.directions)?;
    dict.set_item("triangles", scene.triangles.len())?;
    dict.set_item("seconds", report.total.as_secs_f64())?;
    dict.set_item("slicing_seconds", report.slicing.as_secs_f64())?;
    dict.set_item("encoding_seconds", report.encoding.as_secs_f64())?;
    Ok(dict)
}

/// Call back with the progress, under the GIL; stop on an exception or a
/// pending signal (Ctrl-C), keeping it for the caller.
fn report_progress(
    callback: &Option<Py<PyAny>>,
    p: Progress,
    stopped: &mut Option<PyErr>,
) -> ControlFlow<()> {
    let result = Python::attach(|py| {
        py.check_signals()?;
        match callback {
            Some(callback) => callback
                .call1(py, (p.directions_done, p.directions_total))
                .map(drop),
            None => Ok(()),
        }
    });
    match result {
        Ok(()) => ControlFlow::Continue(()),
        Err(e) => {
            *stopped = Some(e);
            ControlFlow::Break(())
        }
    }
}
