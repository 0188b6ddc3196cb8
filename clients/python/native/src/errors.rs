//! The module's exceptions: every one a `ValueError`, naming the field it is about.
//!
//! - `ConfigError`: a document (a configuration, a request, parameters) that does not
//!   parse or breaks a rule; `.errors` is the list of `(field, rule)` pairs, the same
//!   fields and rules a 422 problem+json lists.
//! - `InputError`: an array or a number of the wrong shape, dtype or value (NaN);
//!   `.field` names the argument.
//! - `DesignError`: a controller that cannot be designed (a Riccati equation without a
//!   stabilizing solution, a linearization that does not discretize).

use pendulab_control::ControlError;
use pendulab_protocol::ValidationErrors;
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyList;

create_exception!(
    _native,
    ConfigError,
    PyValueError,
    "A document that does not parse or breaks a rule; `.errors` lists (field, rule) pairs."
);
create_exception!(
    _native,
    InputError,
    PyValueError,
    "An argument of the wrong shape, dtype or value; `.field` names it."
);
create_exception!(
    _native,
    DesignError,
    PyValueError,
    "A controller or filter that cannot be designed from these numbers."
);

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    for (name, ty) in [
        ("ConfigError", py.get_type::<ConfigError>()),
        ("InputError", py.get_type::<InputError>()),
        ("DesignError", py.get_type::<DesignError>()),
    ] {
        // Named where users import them from.
        ty.setattr("__module__", "pendulab.core")?;
        m.add(name, ty)?;
    }
    Ok(())
}

/// A `ConfigError` listing `(field, rule)` pairs; its message joins them as `field: rule`.
pub(crate) fn config_error(errors: &[(String, String)]) -> PyErr {
    let text = errors
        .iter()
        .map(|(f, m)| format!("{f}: {m}"))
        .collect::<Vec<_>>()
        .join("; ");
    let err = ConfigError::new_err(text);
    Python::attach(|py| {
        let pairs: Vec<(String, String)> = errors.to_vec();
        if let Ok(list) = PyList::new(py, pairs) {
            let _ = err.value(py).setattr("errors", list);
        }
    });
    err
}

/// One broken rule of a document.
pub(crate) fn field_error(field: impl Into<String>, rule: impl Into<String>) -> PyErr {
    config_error(&[(field.into(), rule.into())])
}

/// The protocol's collected rule breaks.
pub(crate) fn validation(e: &ValidationErrors) -> PyErr {
    let pairs: Vec<(String, String)> = e
        .errors
        .iter()
        .map(|f| (f.field.clone(), f.message.clone()))
        .collect();
    config_error(&pairs)
}

/// An argument that is not what the call needs; the message starts with its name.
pub(crate) fn input_error(field: &str, rule: impl std::fmt::Display) -> PyErr {
    let err = InputError::new_err(format!("{field}: {rule}"));
    Python::attach(|py| {
        let _ = err.value(py).setattr("field", field);
    });
    err
}

/// A control error: a validation is a `ConfigError`, the rest a `DesignError`.
pub(crate) fn control(e: ControlError) -> PyErr {
    match e {
        ControlError::Invalid(v) => validation(&v),
        other => DesignError::new_err(other.to_string()),
    }
}
