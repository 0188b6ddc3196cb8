//! The one place every mutating request passes through to be authorized.
//!
//! Today it admits everyone as an anonymous operator; the security issue replaces
//! [`authorize`]'s body with bearer-token roles. Handlers that need the caller read the
//! [`Caller`] extension this layer inserts.

use axum::extract::Request;
use axum::http::Method;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::problem::ApiError;

/// Who is calling, as far as the server knows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// A stable name for logs and ownership (never a secret).
    pub name: String,
}

impl Caller {
    /// The caller of an unauthenticated server.
    pub fn anonymous() -> Self {
        Self {
            name: "anonymous".to_string(),
        }
    }
}

/// Whether a method changes something (and so must be authorized).
pub fn is_mutating(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// Decides whether the request may proceed. Currently allows all.
fn authorize(_req: &Request) -> Result<Caller, ApiError> {
    Ok(Caller::anonymous())
}

/// Decides whether `caller` may send `command` (`set_reference`, `estop`, `torque`,
/// `subscribe`) on the stream of `session`. Currently allows all; the security issue
/// restricts it (observers may only subscribe).
pub fn authorize_command(_caller: &Caller, _session: &str, _command: &str) -> Result<(), ApiError> {
    Ok(())
}

/// The middleware: mutating requests are authorized; every request carries a [`Caller`].
pub async fn layer(mut req: Request, next: Next) -> Response {
    let caller = if is_mutating(req.method()) {
        match authorize(&req) {
            Ok(c) => c,
            Err(e) => return e.into_response(),
        }
    } else {
        Caller::anonymous()
    };
    req.extensions_mut().insert(caller);
    next.run(req).await
}
