//! A refused request as the CLI reports it: the server's RFC 9457 problem document (title,
//! detail, each field error, the session's state on a conflict) and the exit code its
//! status means.
//!
//! The body is read leniently (as JSON, member by member), so a problem from a newer server
//! with members this client does not know is still shown whole.

use std::fmt;

use serde_json::Value;

use crate::{EXIT_CONFLICT, EXIT_DENIED, EXIT_FAILED, EXIT_NOT_FOUND, EXIT_USAGE};

/// Most body bytes quoted when the server's answer is not a problem document.
const BODY_QUOTE_BYTES: usize = 2000;

/// The server answered a request with an error status.
#[derive(Debug, Clone)]
pub struct ServerError {
    /// The request, as `METHOD /path`.
    pub request: String,
    /// The HTTP status code.
    pub status: u16,
    /// The problem document, when the body was a JSON object.
    pub problem: Option<Value>,
    /// The body as text when it was not (a proxy's HTML page, plain text), shortened.
    pub body: String,
}

impl ServerError {
    /// Reads a refused request's status and body.
    pub fn new(request: String, status: u16, body: &[u8]) -> Self {
        let problem = serde_json::from_slice::<Value>(body)
            .ok()
            .filter(Value::is_object);
        let body = if problem.is_some() {
            String::new()
        } else {
            let text = String::from_utf8_lossy(body);
            let mut end = text.len().min(BODY_QUOTE_BYTES);
            while !text.is_char_boundary(end) {
                end -= 1;
            }
            text[..end].trim().to_string()
        };
        Self {
            request,
            status,
            problem,
            body,
        }
    }

    /// The exit code of this status (the table in `pendulab --help`).
    pub fn exit_code(&self) -> u8 {
        exit_code_of(self.status)
    }

    fn text(&self, name: &str) -> Option<&str> {
        self.problem
            .as_ref()?
            .get(name)?
            .as_str()
            .filter(|s| !s.is_empty())
    }
}

/// The exit code a refused request's status maps to: the input's fault (2), not found (3),
/// a state conflict (4), not allowed (5), anything else (1).
pub fn exit_code_of(status: u16) -> u8 {
    match status {
        400 | 413 | 415 | 422 => EXIT_USAGE,
        404 => EXIT_NOT_FOUND,
        409 => EXIT_CONFLICT,
        401 | 403 => EXIT_DENIED,
        _ => EXIT_FAILED,
    }
}

impl fmt::Display for ServerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.request, self.status)?;
        if let Some(title) = self.text("title") {
            write!(f, " {title}")?;
        }
        let errors: Vec<(&str, &str)> = self
            .problem
            .as_ref()
            .and_then(|p| p.get("errors"))
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .map(|e| {
                let text = |k| e.get(k).and_then(Value::as_str).unwrap_or("?");
                (text("field"), text("message"))
            })
            .collect();
        if let Some(detail) = self.text("detail") {
            // The server's detail is often the field errors again (joined with "; ", or
            // the one error's message): say them once, below.
            let joined: Vec<String> = errors.iter().map(|(f, m)| format!("{f}: {m}")).collect();
            let repeated =
                detail == joined.join("; ") || (errors.len() == 1 && detail == errors[0].1);
            if !repeated {
                write!(f, ": {detail}")?;
            }
        }
        if let Some(state) = self.text("state") {
            write!(f, " (session state: {state})")?;
        }
        for (field, message) in &errors {
            write!(f, "\n  {field}: {message}")?;
        }
        if !self.body.is_empty() {
            write!(f, "\n  {}", self.body)?;
        }
        match self.status {
            401 => write!(
                f,
                "\n  (give a token: --token, PENDULAB_TOKEN, or the server's \
                 <data dir>/admin.token via PENDULAB_DATA_DIR)"
            )?,
            403 => write!(f, "\n  (the token's role or owner does not allow this)")?,
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_validation_problem_names_each_field_and_exits_2() {
        let body = br#"{"type":"https://pendulab/problems/validation","title":"Invalid configuration",
            "status":422,"detail":"1 invalid field","errors":[{"field":"params.m2","message":"must satisfy 0 < value <= 1000"}]}"#;
        let e = ServerError::new("POST /api/v1/sessions".into(), 422, body);
        assert_eq!(e.exit_code(), 2);
        let once = ServerError::new(
            "PATCH /api/v1/sessions/s1".into(),
            422,
            br#"{"title":"Invalid configuration","status":422,"detail":"params.m2: must be > 0","errors":[{"field":"params.m2","message":"must be > 0"}]}"#,
        );
        assert_eq!(
            once.to_string(),
            "PATCH /api/v1/sessions/s1: 422 Invalid configuration\n  params.m2: must be > 0",
            "a detail that is the one field error is not said twice"
        );
        assert_eq!(
            e.to_string(),
            "POST /api/v1/sessions: 422 Invalid configuration: 1 invalid field\n  \
             params.m2: must satisfy 0 < value <= 1000"
        );
    }

    #[test]
    fn statuses_map_to_the_documented_codes() {
        for (status, code) in [
            (400, 2),
            (413, 2),
            (415, 2),
            (422, 2),
            (404, 3),
            (409, 4),
            (401, 5),
            (403, 5),
            (429, 1),
            (500, 1),
            (503, 1),
        ] {
            assert_eq!(exit_code_of(status), code, "{status}");
        }
    }

    #[test]
    fn a_conflict_shows_the_state_and_a_non_problem_body_is_quoted() {
        let e = ServerError::new(
            "POST /api/v1/sessions/s1/pause".into(),
            409,
            br#"{"title":"Invalid in the current state","status":409,"detail":"cannot pause: the session is idle","state":"idle"}"#,
        );
        assert!(e.to_string().ends_with("(session state: idle)"), "{e}");
        assert_eq!(e.exit_code(), 4);
        let e = ServerError::new("GET /x".into(), 502, "<html>bad gateway</html>".as_bytes());
        assert_eq!(e.to_string(), "GET /x: 502\n  <html>bad gateway</html>");
        let long = "é".repeat(BODY_QUOTE_BYTES);
        let e = ServerError::new("GET /x".into(), 500, long.as_bytes());
        assert!(e.body.len() <= BODY_QUOTE_BYTES, "cut on a char boundary");
        let e = ServerError::new(
            "GET /x".into(),
            401,
            br#"{"title":"Not allowed","status":401,"detail":"missing bearer token"}"#,
        );
        assert!(e.to_string().contains("--token"), "{e}");
        assert_eq!(e.exit_code(), 5);
    }
}
