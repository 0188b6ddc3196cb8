//! RFC 9457 problem responses, and the JSON body extractor that turns every malformed,
//! misspelt or oversized body into one.

use axum::extract::{FromRequest, FromRequestParts, Path, Request};
use axum::http::request::Parts;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
pub use pendulab_lab::body::BodyPrefix;
use pendulab_lab::LabError;
use pendulab_protocol::{FieldError, Problem, ValidationErrors};
use serde::de::DeserializeOwned;

/// Every way a request can fail, each with its status and problem type: what the lab
/// refused ([`ApiError::Lab`], mapped once, in [`lab_status`] and [`lab_kind`]), and what
/// only HTTP can get wrong.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The lab's own refusal: not found, a conflict, a broken rule naming its field, …
    #[error("{0}")]
    Lab(#[from] LabError),
    /// The request's body or query could not be read at all (the extractor's status).
    #[error("{detail}")]
    BadBody {
        /// The status: 400 for a query or a body that cannot be read.
        status: StatusCode,
        /// What was wrong.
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
    /// A caller over their request rate (429 with `Retry-After`).
    #[error("{detail}; retry after {retry_after_s} s")]
    RateLimited {
        /// Seconds until a request would pass.
        retry_after_s: u64,
        /// Who is over which rate.
        detail: String,
    },
    /// The caller may not do this (401/403), from the auth hook.
    #[error("{detail}")]
    Denied {
        /// 401 or 403.
        status: StatusCode,
        /// Why.
        detail: String,
    },
    /// The body's `Content-Type` is not the one the operation takes (415).
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// A WebSocket route was asked without a WebSocket upgrade (426).
    #[error("{0}")]
    UpgradeRequired(String),
    /// A path parameter that cannot be read (not UTF-8 once percent-decoded) (400).
    #[error("{0}")]
    BadPath(String),
    /// The path is served, but not with this method (405; the router adds `Allow`).
    #[error("{0}")]
    MethodNotAllowed(String),
}

/// The HTTP status of a lab refusal: the one place it is decided.
pub fn lab_status(e: &LabError) -> StatusCode {
    match e {
        LabError::Invalid(_) | LabError::Control(_) => StatusCode::UNPROCESSABLE_ENTITY,
        LabError::BadBody { syntax: true, .. } => StatusCode::BAD_REQUEST,
        LabError::BadBody { syntax: false, .. } => StatusCode::UNPROCESSABLE_ENTITY,
        LabError::NotFound { .. } => StatusCode::NOT_FOUND,
        LabError::Conflict { .. } | LabError::Ambiguous { .. } => StatusCode::CONFLICT,
        LabError::Limit(_) => StatusCode::TOO_MANY_REQUESTS,
        LabError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        LabError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
        LabError::Forbidden(_) => StatusCode::FORBIDDEN,
        LabError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// The problem type and title of a lab refusal.
pub fn lab_kind(e: &LabError) -> (&'static str, &'static str) {
    match e {
        LabError::Invalid(_) => ("validation", "Invalid configuration"),
        LabError::BadBody { .. } => ("bad-body", "Malformed request body"),
        LabError::NotFound { .. } => ("not-found", "Not found"),
        LabError::Conflict { .. } => ("conflict", "Invalid in the current state"),
        LabError::Ambiguous { .. } => ("ambiguous-id", "Ambiguous id"),
        LabError::Limit(_) => ("limit", "Limit reached"),
        LabError::Unauthorized(_) | LabError::Forbidden(_) => ("denied", "Not allowed"),
        LabError::Control(_) => ("control", "Controller design failed"),
        LabError::Unavailable(_) => ("unavailable", "Unavailable"),
        LabError::Internal(_) => ("internal", "Internal error"),
    }
}

impl ApiError {
    /// No such `what` with that id (404).
    pub fn not_found(what: &'static str, id: impl Into<String>) -> Self {
        ApiError::Lab(LabError::NotFound {
            what,
            id: id.into(),
        })
    }

    /// A fault on our side (500); the detail is logged, not sent.
    pub fn internal(detail: impl Into<String>) -> Self {
        ApiError::Lab(LabError::Internal(detail.into()))
    }

    /// The HTTP status of this error.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::Lab(e) => lab_status(e),
            ApiError::BadBody { status, .. } | ApiError::Denied { status, .. } => *status,
            ApiError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::RateLimited { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::UpgradeRequired(_) => StatusCode::UPGRADE_REQUIRED,
            ApiError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::BadPath(_) => StatusCode::BAD_REQUEST,
        }
    }

    /// The problem document.
    pub fn problem(&self) -> Problem {
        let (kind, title) = match self {
            ApiError::Lab(e) => lab_kind(e),
            ApiError::BadBody { .. } => ("bad-body", "Malformed request body"),
            ApiError::TooLarge { .. } => ("too-large", "Request body too large"),
            ApiError::RateLimited { .. } => ("rate-limited", "Too many requests"),
            ApiError::Denied { .. } => ("denied", "Not allowed"),
            ApiError::UnsupportedMediaType(_) => {
                ("unsupported-media-type", "Unsupported media type")
            }
            ApiError::UpgradeRequired(_) => ("upgrade-required", "WebSocket upgrade required"),
            ApiError::MethodNotAllowed(_) => ("method-not-allowed", "Method not allowed"),
            ApiError::BadPath(_) => ("bad-path", "Malformed path"),
        };
        let one_field = |field: &Option<String>, detail: &String| match field {
            Some(f) => vec![FieldError {
                field: f.clone(),
                message: detail.clone(),
            }],
            None => Vec::new(),
        };
        let errors = match self {
            ApiError::Lab(LabError::Invalid(v)) => v.errors.clone(),
            ApiError::Lab(LabError::BadBody { field, detail, .. })
            | ApiError::BadBody { field, detail, .. } => one_field(field, detail),
            _ => Vec::new(),
        };
        let detail = match self {
            ApiError::Lab(LabError::Internal(_)) => {
                "internal error; see the server log".to_string()
            }
            other => other.to_string(),
        };
        Problem {
            type_: format!("https://pendulab.invalid/problems/{kind}"),
            title: title.to_string(),
            status: self.status().as_u16(),
            detail,
            errors,
            state: match self {
                ApiError::Lab(LabError::Conflict { state, .. }) => Some(*state),
                _ => None,
            },
            candidates: match self {
                ApiError::Lab(LabError::Ambiguous { candidates, .. }) => candidates.clone(),
                _ => Vec::new(),
            },
        }
    }
}

/// A query string that does not parse, or breaks a rule (400).
pub fn bad_query(e: impl std::fmt::Display) -> ApiError {
    ApiError::BadBody {
        status: StatusCode::BAD_REQUEST,
        detail: e.to_string(),
        field: None,
    }
}

impl From<ValidationErrors> for ApiError {
    fn from(v: ValidationErrors) -> Self {
        ApiError::Lab(LabError::Invalid(v))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Lab(LabError::Internal(detail)) = &self {
            tracing::error!(%detail, "request failed");
        }
        let status = self.status();
        let body = serde_json::to_vec(&self.problem()).unwrap_or_default();
        let mut resp = (
            status,
            [(header::CONTENT_TYPE, "application/problem+json")],
            body,
        )
            .into_response();
        let h = resp.headers_mut();
        match &self {
            ApiError::RateLimited { retry_after_s, .. } => {
                h.insert(header::RETRY_AFTER, (*retry_after_s).into());
            }
            // Busy, not broken (the recorder catching up, a full queue): worth a retry.
            ApiError::Lab(LabError::Unavailable(_)) => {
                h.insert(header::RETRY_AFTER, 1.into());
            }
            ApiError::Lab(LabError::Unauthorized(_)) => {
                h.insert(
                    header::WWW_AUTHENTICATE,
                    header::HeaderValue::from_static("Bearer realm=\"pendulab\""),
                );
            }
            ApiError::Denied { status, .. } if *status == StatusCode::UNAUTHORIZED => {
                h.insert(
                    header::WWW_AUTHENTICATE,
                    header::HeaderValue::from_static("Bearer realm=\"pendulab\""),
                );
            }
            _ => {}
        }
        resp
    }
}

/// The request's body within the configured limit: an oversized body is 413 naming the
/// limit, any other read failure a problem with the extractor's status.
async fn body_bytes<S: Send + Sync>(
    req: Request,
    state: &S,
) -> Result<axum::body::Bytes, ApiError> {
    let limit = req
        .extensions()
        .get::<BodyLimit>()
        .map(|l| l.0)
        .unwrap_or(usize::MAX);
    axum::body::Bytes::from_request(req, state)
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
        })
}

/// A JSON body of `T`: syntax errors are 400, structural ones (unknown field, wrong type)
/// 422 naming the field under `T`'s prefix, an oversized body 413.
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned + BodyPrefix,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        // Only JSON: a page on another site can send text/plain or a form without a CORS
        // preflight; it can never send application/json that way.
        let media_type = media_type(&req);
        if media_type.as_deref() != Some(JSON) {
            return Err(ApiError::UnsupportedMediaType(format!(
                "Content-Type must be {JSON}, not {}",
                media_type.as_deref().unwrap_or("(none)")
            )));
        }
        let bytes = body_bytes(req, state).await?;
        parse_body::<T>(&bytes).map(ApiJson)
    }
}

/// An optional JSON body of `T`: an empty body is `None` (whatever its content type, so a
/// body-less POST works), anything else is checked as [`ApiJson`] checks it.
pub struct OptionalJson<T>(pub Option<T>);

impl<S, T> FromRequest<S> for OptionalJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned + BodyPrefix,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let media_type = media_type(&req);
        let bytes = body_bytes(req, state).await?;
        if bytes.iter().all(u8::is_ascii_whitespace) {
            return Ok(OptionalJson(None));
        }
        if media_type.as_deref() != Some(JSON) {
            return Err(ApiError::UnsupportedMediaType(format!(
                "Content-Type must be {JSON}, not {}",
                media_type.as_deref().unwrap_or("(none)")
            )));
        }
        parse_body::<T>(&bytes).map(|t| OptionalJson(Some(t)))
    }
}

/// The one parameter of a path (`{id}`, `{name}`): percent-decoded, and a problem (400)
/// when that is not UTF-8, where axum's own extractor answers in plain text.
pub struct PathParam(pub String);

impl<S: Send + Sync> FromRequestParts<S> for PathParam {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match Path::<String>::from_request_parts(parts, state).await {
            Ok(Path(p)) => Ok(PathParam(p)),
            Err(e) => Err(ApiError::BadPath(e.body_text())),
        }
    }
}

/// The raw body of an RFC 7396 merge patch: `Content-Type: application/merge-patch+json`
/// (415 otherwise), at most the body limit (413). The lab parses and merges it.
pub struct MergePatch(pub axum::body::Bytes);

/// The media type of an RFC 7396 merge patch.
pub const MERGE_PATCH: &str = "application/merge-patch+json";

impl<S: Send + Sync> FromRequest<S> for MergePatch {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let media_type = media_type(&req);
        if media_type.as_deref() != Some(MERGE_PATCH) {
            return Err(ApiError::UnsupportedMediaType(format!(
                "Content-Type must be {MERGE_PATCH} (RFC 7396), not {}",
                media_type.as_deref().unwrap_or("(none)")
            )));
        }
        body_bytes(req, state).await.map(MergePatch)
    }
}

/// The media type of JSON bodies.
pub const JSON: &str = "application/json";

/// The request's media type, lower-cased, without parameters.
fn media_type(req: &Request) -> Option<String> {
    req.headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|v| v.trim().to_ascii_lowercase())
}

/// The configured body limit, put into request extensions so rejections can name it.
#[derive(Debug, Clone, Copy)]
pub struct BodyLimit(pub usize);

/// Parses a JSON document with the lab's one decoder (fields named the same on every
/// transport), as an API error.
pub fn parse_body<T: DeserializeOwned + BodyPrefix>(bytes: &[u8]) -> Result<T, ApiError> {
    pendulab_lab::body::decode(bytes).map_err(ApiError::from)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::RunConfig;
    use pendulab_protocol::SessionState;

    #[test]
    fn lab_errors_become_problems_naming_the_field() {
        let err = parse_body::<RunConfig>(br#"{"params":{"m1":"x"}}"#).expect_err("refused");
        let p = err.problem();
        assert_eq!(p.status, 422);
        assert_eq!(p.errors[0].field, "params.m1");
        let err = parse_body::<RunConfig>(br#"{"params":"#).expect_err("refused");
        assert_eq!(err.status(), StatusCode::BAD_REQUEST);
        let conflict = ApiError::from(LabError::Conflict {
            state: SessionState::Running,
            detail: "no".into(),
        });
        assert_eq!(conflict.problem().state, Some(SessionState::Running));
        assert_eq!(conflict.status(), StatusCode::CONFLICT);
    }
}
