//! The library's errors as Python exceptions: bad input is a `ValueError`
//! wherever it is found (here or by the server), a file that is not a
//! readable archive a `qvis.ArchiveError`, a scene file that does not load a
//! `qvis.SceneError`, any other failed HTTP call a `qvis.ClientError` that
//! carries the status and the error code.

use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt, PyTimeoutError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    qvis,
    ArchiveError,
    PyException,
    "A file that is not a readable qvis archive: missing or unreadable, corrupt (a checksum or an offset), or of another format version."
);
create_exception!(
    qvis,
    SceneError,
    PyException,
    "A scene file that does not load (missing, unreadable, or not a valid glTF or OBJ scene)."
);
create_exception!(
    qvis,
    ClientError,
    PyException,
    "A failed call to a qvis server. Attributes: `status` (the HTTP status, None without an answer), `code` (the error's stable code, e.g. \"not_found\"), `retry_after` (seconds, or None)."
);

/// An archive error: bad build parameters are the caller's input, a
/// cancelled build was stopped by a Ctrl-C, the rest is the file's.
pub fn archive(e: qvis::ArchiveError) -> PyErr {
    match e {
        qvis::ArchiveError::InvalidParams { .. } => PyValueError::new_err(e.to_string()),
        qvis::ArchiveError::Cancelled { .. } => PyKeyboardInterrupt::new_err(e.to_string()),
        _ => ArchiveError::new_err(e.to_string()),
    }
}

/// A scene that did not load.
pub fn scene(e: qvis::SceneError) -> PyErr {
    SceneError::new_err(e.to_string())
}

/// Bad input, said by any error's message.
pub fn value(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A client error: a 400 is bad input (a `ValueError`, as in process), a
/// `wait` that gave up a `TimeoutError`, anything else a `ClientError`.
pub fn client(py: Python<'_>, e: qvis::client::ClientError) -> PyErr {
    use qvis::client::ClientError as E;
    let (status, code, retry_after) = match &e {
        E::Api { status: 400, .. } => return PyValueError::new_err(e.to_string()),
        E::Timeout(..) => return PyTimeoutError::new_err(e.to_string()),
        E::Api {
            status,
            code,
            retry_after,
            ..
        } => (Some(*status), code.as_str(), *retry_after),
        E::Transport(_) => (None, "transport", None),
        E::Decode(_) => (None, "decode", None),
    };
    let err = ClientError::new_err(e.to_string());
    let value = err.value(py);
    // Setting attributes on a fresh exception instance cannot fail.
    let _ = value.setattr("status", status);
    let _ = value.setattr("code", code);
    let _ = value.setattr("retry_after", retry_after);
    err
}
