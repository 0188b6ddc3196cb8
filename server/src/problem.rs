//! RFC 9457 problem responses, and the JSON body extractor that turns every malformed,
//! misspelt or oversized body into one.

use axum::extract::{FromRequest, Request};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use pendulab_protocol::{FieldError, Problem, SessionState, ValidationErrors};
use serde::de::DeserializeOwned;

/// Every way a request can fail, each with its status and problem type.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The body broke validation rules (422).
    #[error("{0}")]
    Validation(ValidationErrors),
    /// The body is not the document expected (422 with the field when known, or 400).
    #[error("{detail}")]
    BadBody {
        /// The status: 400 for syntax, 422 for a structural mismatch.
        status: StatusCode,
        /// The serde message.
        detail: String,
        /// The field it concerns, when known.
        field: Option<String>,
    },
    /// The body is larger than the limit (413).
    #[error("request body larger than {limit} bytes")]
    TooLarge {
        /// The limit.
        limit: usize,
    },
    /// No such session or run (404).
    #[error("{what} {id} not found")]
    NotFound {
        /// `session` or `run`.
        what: &'static str,
        /// The id asked for.
        id: String,
    },
    /// The session's state does not allow this (409).
    #[error("{detail}")]
    Conflict {
        /// The current state.
        state: SessionState,
        /// What was refused and why.
        detail: String,
    },
    /// A resource limit (429).
    #[error("{0}")]
    Limit(String),
    /// The caller may not do this (401/403), from the auth hook.
    #[error("{detail}")]
    Denied {
        /// 401 or 403.
        status: StatusCode,
        /// Why.
        detail: String,
    },
    /// The controller or analysis could not be built for a valid configuration (422).
    #[error("{0}")]
    Control(String),
    /// Something on our side (500); the detail is logged, not sent.
    #[error("internal error: {0}")]
    Internal(String),
    /// The server is shutting down or a queue is full (503).
    #[error("{0}")]
    Unavailable(String),
}

impl ApiError {
    /// The HTTP status of this error.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::Validation(_) | ApiError::Control(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::BadBody { status, .. } | ApiError::Denied { status, .. } => *status,
            ApiError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::Conflict { .. } => StatusCode::CONFLICT,
            ApiError::Limit(_) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        }
    }

    /// The problem document.
    pub fn problem(&self) -> Problem {
        let (kind, title) = match self {
            ApiError::Validation(_) => ("validation", "Invalid configuration"),
            ApiError::BadBody { .. } => ("bad-body", "Malformed request body"),
            ApiError::TooLarge { .. } => ("too-large", "Request body too large"),
            ApiError::NotFound { .. } => ("not-found", "Not found"),
            ApiError::Conflict { .. } => ("conflict", "Invalid in the current state"),
            ApiError::Limit(_) => ("limit", "Limit reached"),
            ApiError::Denied { .. } => ("denied", "Not allowed"),
            ApiError::Control(_) => ("control", "Controller design failed"),
            ApiError::Internal(_) => ("internal", "Internal error"),
            ApiError::Unavailable(_) => ("unavailable", "Unavailable"),
        };
        let errors = match self {
            ApiError::Validation(v) => v.errors.clone(),
            ApiError::BadBody {
                field: Some(f),
                detail,
                ..
            } => {
                vec![FieldError {
                    field: f.clone(),
                    message: detail.clone(),
                }]
            }
            _ => Vec::new(),
        };
        let detail = match self {
            ApiError::Internal(_) => "internal error; see the server log".to_string(),
            other => other.to_string(),
        };
        Problem {
            type_: format!("https://pendulab.invalid/problems/{kind}"),
            title: title.to_string(),
            status: self.status().as_u16(),
            detail,
            errors,
            state: match self {
                ApiError::Conflict { state, .. } => Some(*state),
                _ => None,
            },
        }
    }
}

impl From<ValidationErrors> for ApiError {
    fn from(v: ValidationErrors) -> Self {
        ApiError::Validation(v)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(detail) = &self {
            tracing::error!(%detail, "request failed");
        }
        let status = self.status();
        let body = serde_json::to_vec(&self.problem()).unwrap_or_default();
        (
            status,
            [(header::CONTENT_TYPE, "application/problem+json")],
            body,
        )
            .into_response()
    }
}

/// A JSON body of `T`: syntax errors are 400, structural ones (unknown field, wrong type)
/// 422 naming the field under `T`'s prefix, an oversized body 413.
pub struct ApiJson<T>(pub T);

/// The dotted prefix under which a body's fields are named (`params` for `PUT .../params`).
pub trait BodyPrefix {
    /// The prefix, empty for top-level documents.
    const PREFIX: &'static str;
}

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned + BodyPrefix,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let limit = req
            .extensions()
            .get::<BodyLimit>()
            .map(|l| l.0)
            .unwrap_or(usize::MAX);
        let bytes = axum::body::Bytes::from_request(req, state)
            .await
            .map_err(|e| {
                if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::TooLarge { limit }
                } else {
                    ApiError::BadBody {
                        status: e.status(),
                        detail: e.body_text(),
                        field: None,
                    }
                }
            })?;
        parse_body::<T>(&bytes).map(ApiJson)
    }
}

/// The configured body limit, put into request extensions so rejections can name it.
#[derive(Debug, Clone, Copy)]
pub struct BodyLimit(pub usize);

/// Parses a JSON document, naming the field of a structural error.
pub fn parse_body<T: DeserializeOwned + BodyPrefix>(bytes: &[u8]) -> Result<T, ApiError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    match serde_path_to_error::deserialize::<_, T>(de) {
        Ok(v) => Ok(v),
        Err(err) => {
            let path = err.path().to_string();
            let inner = err.into_inner();
            let status = match inner.classify() {
                serde_json::error::Category::Data => StatusCode::UNPROCESSABLE_ENTITY,
                _ => StatusCode::BAD_REQUEST,
            };
            let message = strip_position(&inner.to_string());
            let field = (status == StatusCode::UNPROCESSABLE_ENTITY)
                .then(|| field_of(T::PREFIX, &path, &message));
            Err(ApiError::BadBody {
                status,
                detail: message,
                field,
            })
        }
    }
}

/// serde_json appends " at line L column C"; the field path says more.
fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(i) => msg[..i].to_string(),
        None => msg.to_string(),
    }
}

/// The dotted field of an error: the prefix, the path serde reached, and for an unknown
/// field its own name (serde reports it before entering it).
fn field_of(prefix: &str, path: &str, message: &str) -> String {
    let mut parts: Vec<String> = Vec::new();
    if !prefix.is_empty() {
        parts.push(prefix.to_string());
    }
    if !path.is_empty() && path != "." {
        parts.push(path.to_string());
    }
    if let Some(rest) = message.strip_prefix("unknown field `") {
        if let Some(name) = rest.split('`').next() {
            // serde_path_to_error already names the key in some versions; never twice.
            if !path.ends_with(name) {
                parts.push(name.to_string());
            }
        }
    }
    if parts.is_empty() {
        "body".to_string()
    } else {
        parts.join(".").replace(".[", "[")
    }
}

macro_rules! prefix {
    ($($t:ty => $p:literal),* $(,)?) => {
        $(impl BodyPrefix for $t { const PREFIX: &'static str = $p; })*
    };
}

prefix! {
    pendulab_protocol::PendulumParams => "params",
    pendulab_protocol::ControllerSpec => "controller",
    pendulab_protocol::Maneuver => "maneuver",
    pendulab_protocol::SensorSpec => "sensor",
    pendulab_protocol::LoopSpec => "loop",
    pendulab_protocol::RunConfig => "",
    pendulab_protocol::session::CreateSession => "",
    pendulab_protocol::session::SimulateRequest => "",
    pendulab_protocol::session::AnalysisRequest => "",
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::{PendulumParams, RunConfig};

    #[test]
    fn unknown_fields_are_named() {
        let err = parse_body::<PendulumParams>(
            br#"{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01,"mass":1}"#,
        )
        .err()
        .unwrap();
        let p = err.problem();
        assert_eq!(p.status, 422);
        assert_eq!(p.errors[0].field, "params.mass");
        let err = parse_body::<RunConfig>(br#"{"params":{"m1":"x"}}"#)
            .err()
            .unwrap();
        assert_eq!(err.problem().errors[0].field, "params.m1");
        let err = parse_body::<RunConfig>(br#"{"params":"#).err().unwrap();
        assert_eq!(err.status(), StatusCode::BAD_REQUEST);
    }
}
