//! Documents in and out: a dict (or a JSON string) read through the protocol's serde types
//! with the path of the member that does not fit, and serde values handed back as dicts.
//!
//! The crossing is JSON text (Python's `json` on one side, `serde_json` with
//! `float_roundtrip` on the other), so a float arrives as the same f64 it left as: a
//! configuration here is bit for bit the one the server would read.

use pendulab_protocol::merge_patch::merge_patch;
use pendulab_protocol::{presets, RunConfig, Validate};
use pyo3::prelude::*;
use pyo3::types::PyString;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::errors::{field_error, validation};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(preset, m)?)?;
    m.add_function(wrap_pyfunction!(config, m)?)?;
    Ok(())
}

/// The JSON text of a dict, list or string argument (a string is taken as JSON already).
pub(crate) fn json_text(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<String> {
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(s.to_str()?.to_owned());
    }
    let json = obj.py().import("json")?;
    // allow_nan=False: NaN is no JSON number, and the field that holds it is named below.
    let kw = pyo3::types::PyDict::new(obj.py());
    kw.set_item("allow_nan", false)?;
    match json.call_method("dumps", (obj,), Some(&kw)) {
        Ok(s) => Ok(s.extract::<String>()?),
        Err(e) => match non_finite(obj, what.to_string()) {
            Some(path) => Err(field_error(path, "must be a finite number")),
            None => Err(field_error(
                what,
                format!("must be a JSON document of numbers, strings, lists and dicts ({e})"),
            )),
        },
    }
}

/// The path of the first float in a dict/list tree that is NaN or infinite.
fn non_finite(obj: &Bound<'_, PyAny>, path: String) -> Option<String> {
    use pyo3::types::{PyDict, PyFloat, PyList, PyTuple};
    let join = |p: &str, k: &str| {
        if p.is_empty() {
            k.to_string()
        } else {
            format!("{p}.{k}")
        }
    };
    if let Ok(f) = obj.cast::<PyFloat>() {
        return (!f.value().is_finite()).then_some(path);
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        return d.iter().find_map(|(k, v)| {
            let key = k.str().map(|s| s.to_string()).unwrap_or_default();
            non_finite(&v, join(&path, &key))
        });
    }
    if let Ok(l) = obj.cast::<PyList>() {
        return l
            .iter()
            .enumerate()
            .find_map(|(i, v)| non_finite(&v, format!("{path}[{i}]")));
    }
    if let Ok(t) = obj.cast::<PyTuple>() {
        return t
            .iter()
            .enumerate()
            .find_map(|(i, v)| non_finite(&v, format!("{path}[{i}]")));
    }
    None
}

/// Reads `T` from a JSON value, naming the member that does not fit under `what`.
pub(crate) fn from_value<T: DeserializeOwned>(v: serde_json::Value, what: &str) -> PyResult<T> {
    let mut second = v.clone();
    serde_path_to_error::deserialize::<_, T>(v).or_else(|e| {
        let first = named(e, what);
        // `2.0` for an integer member: Python writes integral floats so; the server takes
        // them (JSON has one number type), and so does this.
        if integral_floats_as_integers(&mut second) {
            serde_path_to_error::deserialize::<_, T>(second).map_err(|_| first)
        } else {
            Err(first)
        }
    })
}

/// Rewrites every integral float an f64 holds exactly (|x| < 2⁵³) as an integer; whether
/// anything changed.
fn integral_floats_as_integers(v: &mut serde_json::Value) -> bool {
    use serde_json::Value;
    const EXACT: f64 = 9_007_199_254_740_992.0;
    match v {
        Value::Number(n) if n.is_f64() => match n.as_f64() {
            Some(x) if x.fract() == 0.0 && x.abs() < EXACT => {
                *v = Value::from(x as i64);
                true
            }
            _ => false,
        },
        Value::Array(items) => items
            .iter_mut()
            .fold(false, |changed, x| integral_floats_as_integers(x) | changed),
        Value::Object(members) => members
            .values_mut()
            .fold(false, |changed, x| integral_floats_as_integers(x) | changed),
        _ => false,
    }
}

/// A serde error as a `ConfigError` naming its member under `what`.
fn named(e: serde_path_to_error::Error<serde_json::Error>, what: &str) -> PyErr {
    let path = e.path().to_string();
    let field = match (what.is_empty(), path.as_str()) {
        (true, ".") => "document".to_string(),
        (true, p) => p.to_string(),
        (false, ".") => what.to_string(),
        (false, p) => format!("{what}.{p}"),
    };
    field_error(field, e.inner().to_string())
}

/// Reads `T` from a dict or a JSON string argument.
pub(crate) fn from_py<T: DeserializeOwned>(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<T> {
    let text = json_text(obj, what)?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| field_error(what, format!("must be JSON: {e}")))?;
    from_value(v, what)
}

/// A serde value as a Python object (through `json.loads`).
pub(crate) fn to_py<'py, T: Serialize>(py: Python<'py>, v: &T) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(format!("to JSON: {e}")))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// A run configuration from a full document, validated by the rules the server applies.
pub(crate) fn run_config(obj: &Bound<'_, PyAny>) -> PyResult<RunConfig> {
    let cfg: RunConfig = from_py(obj, "")?;
    cfg.validate().map_err(|e| validation(&e))?;
    Ok(cfg)
}

/// A preset's full run configuration as a dict (`table1`, `figure6`).
#[pyfunction]
fn preset<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    let cfg = presets::by_name(name).ok_or_else(|| {
        field_error(
            "preset",
            format!("must be one of {}", presets::NAMES.join(", ")),
        )
    })?;
    to_py(py, &cfg)
}

/// A full run configuration: `patch` (an RFC 7396 merge patch, as a session's create or
/// PATCH body) over the preset `preset`, validated; returned as a dict.
#[pyfunction]
#[pyo3(signature = (patch=None, preset="table1"))]
fn config<'py>(
    py: Python<'py>,
    patch: Option<&Bound<'py, PyAny>>,
    preset: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let base = presets::by_name(preset).ok_or_else(|| {
        field_error(
            "preset",
            format!("must be one of {}", presets::NAMES.join(", ")),
        )
    })?;
    let mut doc = serde_json::to_value(&base)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    if let Some(p) = patch {
        let text = json_text(p, "patch")?;
        let pv: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| field_error("patch", format!("must be JSON: {e}")))?;
        if !pv.is_object() {
            return Err(field_error("patch", "must be an object"));
        }
        // A controller of another kind replaces the preset's, as a session's create does.
        let kind = |v: &serde_json::Value| v.get("controller").and_then(|c| c.get("kind")).cloned();
        if let Some(k) = kind(&pv) {
            if Some(&k) != kind(&doc).as_ref() {
                doc["controller"] = serde_json::json!({});
            }
        }
        merge_patch(&mut doc, &pv);
    }
    let cfg: RunConfig = from_value(doc, "")?;
    cfg.validate().map_err(|e| validation(&e))?;
    to_py(py, &cfg)
}
