//! Python values ⇄ the library's serde types, through Python's `json`
//! module: pencils and build parameters are written as the HTTP API's JSON,
//! so a dict that the server takes is one that `Archive.pencils` takes.

use pyo3::prelude::*;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::errors;

/// `value` as `T`, by its JSON text; a value JSON cannot say is a `TypeError`
/// (from `json.dumps`), one `T` refuses a `ValueError` naming why.
pub fn from_python<T: DeserializeOwned>(value: &Bound<'_, PyAny>) -> PyResult<T> {
    let json = value.py().import("json")?;
    let text: String = json.call_method1("dumps", (value,))?.extract()?;
    serde_json::from_str(&text).map_err(errors::value)
}

/// `value` as plain Python lists, dicts, numbers and strings.
pub fn to_python<'py>(py: Python<'py>, value: &impl Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value).map_err(errors::value)?;
    py.import("json")?.call_method1("loads", (text,))
}

/// The enum value named `name` on the wire (`"runs"`, `"traced"`), or a
/// `ValueError` saying that `what` must be one of `choices`.
pub fn named<T: DeserializeOwned>(name: &str, what: &str, choices: &str) -> PyResult<T> {
    serde_json::from_value(serde_json::Value::from(name))
        .map_err(|_| errors::value(format!("{what} must be {choices}, not {name:?}")))
}
