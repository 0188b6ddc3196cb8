//! The lab's own errors: what went wrong in the lab's terms. The HTTP adapter maps them to
//! problem documents and statuses, the zenoh adapter to a reply; the lab knows neither.

use pendulab_protocol::{SessionState, ValidationErrors};

/// Every way a request to the lab can fail.
#[derive(Debug, Clone, thiserror::Error)]
pub enum LabError {
    /// The configuration or command broke validation rules, each naming its field.
    #[error("{0}")]
    Invalid(ValidationErrors),
    /// The document is not the one expected: a syntax error (`syntax`), or a structural
    /// mismatch such as an unknown field or a wrong type (naming `field` when known).
    #[error("{detail}")]
    BadBody {
        /// A syntax error (not JSON at all) rather than a structural one.
        syntax: bool,
        /// The decoder's message, without its line and column.
        detail: String,
        /// The dotted field it concerns, when known.
        field: Option<String>,
    },
    /// No such session, run or other resource.
    #[error("{what} {id} not found")]
    NotFound {
        /// `session`, `run`, `preset`, …
        what: &'static str,
        /// The id asked for.
        id: String,
    },
    /// A shortened id names more than one resource.
    #[error("{what} id '{prefix}' is ambiguous: it starts {}{}", candidates.join(", "), if *more { ", …" } else { "" })]
    Ambiguous {
        /// `session`, `run`, …
        what: &'static str,
        /// The prefix given.
        prefix: String,
        /// The ids it starts, sorted (the first [`crate::ids::MAX_CANDIDATES`]).
        candidates: Vec<String>,
        /// Whether there are more than those.
        more: bool,
    },
    /// The session's state does not allow this.
    #[error("{detail}")]
    Conflict {
        /// The state the session is in.
        state: SessionState,
        /// What was refused and why.
        detail: String,
    },
    /// A resource limit (sessions, queue room) is reached.
    #[error("{0}")]
    Limit(String),
    /// The controller or analysis cannot be built for a valid configuration.
    #[error("{0}")]
    Control(String),
    /// The lab is shutting down, or a part of it (the store, a loop) cannot answer now.
    #[error("{0}")]
    Unavailable(String),
    /// The caller is not identified: no token, or a bad, expired or revoked one.
    #[error("{0}")]
    Unauthorized(String),
    /// The caller is identified but may not do this (role, or another's session).
    #[error("{0}")]
    Forbidden(String),
    /// A fault on the lab's side; the detail is for the log, not the client.
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<ValidationErrors> for LabError {
    fn from(v: ValidationErrors) -> Self {
        LabError::Invalid(v)
    }
}

/// A design that could not be made keeps what it knows: a broken rule stays a validation
/// error naming its field (a 422 that names `params.m2`, not a sentence), anything else
/// (Riccati, controllability) is the design's own failure.
impl From<pendulab_control::ControlError> for LabError {
    fn from(e: pendulab_control::ControlError) -> Self {
        match e {
            pendulab_control::ControlError::Invalid(v) => LabError::Invalid(v),
            other => LabError::Control(other.to_string()),
        }
    }
}

impl LabError {
    /// One validation error naming `field` and its rule.
    pub fn invalid(field: &str, message: impl Into<String>) -> Self {
        let mut e = ValidationErrors::new();
        e.push(field, message);
        LabError::Invalid(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_control::ControlError;

    #[test]
    fn a_design_error_keeps_the_field_it_names() {
        let mut v = ValidationErrors::new();
        v.push("params.m2", "must satisfy 0 < value <= 1000");
        let LabError::Invalid(kept) = LabError::from(ControlError::Invalid(v)) else {
            panic!("a broken rule must stay a validation error")
        };
        assert_eq!(kept.errors[0].field, "params.m2");
        let riccati = LabError::from(ControlError::Uncontrollable {
            theta1: 0.5,
            rank: 3,
        });
        assert!(
            matches!(&riccati, LabError::Control(m) if m.contains("rank 3")),
            "{riccati:?}"
        );
    }
}
