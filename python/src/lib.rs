//! `qvis._qvis`, the native part of the `qvis` Python package: numpy in,
//! numpy out, over the same library as the `qvis` binary.
//!
//! The package's `__init__.py` re-exports everything here and adds the
//! progress bar of `build`; the stubs are `qvis/_qvis.pyi`. Every call that
//! answers or builds releases the GIL for the work, and every library error
//! becomes a Python exception ([`errors`]): nothing here panics on input.

mod archive;
mod batch;
mod build;
mod client;
mod errors;
mod json;

use pyo3::prelude::*;

/// qvis: approximate visibility queries from a precomputed discretization of
/// the space of bounded rays; the native module (use `qvis`).
#[pymodule]
fn _qvis(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "DEFAULT_DIRECTION_RESOLUTION",
        qvis::archive::DEFAULT_DIRECTION_RESOLUTION,
    )?;
    m.add(
        "DEFAULT_ENDPOINT_TOLERANCE",
        qvis::query::DEFAULT_ENDPOINT_TOLERANCE,
    )?;
    m.add("ArchiveError", py.get_type::<errors::ArchiveError>())?;
    m.add("SceneError", py.get_type::<errors::SceneError>())?;
    m.add("ClientError", py.get_type::<errors::ClientError>())?;
    m.add_class::<archive::Archive>()?;
    m.add_class::<client::Client>()?;
    m.add_function(wrap_pyfunction!(build::build, m)?)?;
    Ok(())
}
