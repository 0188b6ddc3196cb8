//! Runs recorded elsewhere: `POST /api/v1/runs/import` takes a CSV file (`text/csv`,
//! pendulab's export or RealAIGym's trajectory layout) and answers 201 with the run it
//! became. The handler only checks the media type and the size and translates to the lab.

use axum::extract::{Query, Request, State};
use axum::http::{header, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::post;
use axum::{Extension, Json};
use pendulab_lab::LabError;
use serde::Deserialize;

use super::auth::Caller;
use super::problem::{bad_query, ApiError};
use super::routes::Api;
use super::state::AppState;
use super::tokens::principal;

/// The largest file an import takes (bytes): about 150 s of a 1 kHz pendulab export, held
/// in memory while it is parsed, so it is bounded apart from the JSON bodies' limit.
pub const IMPORT_MAX_BYTES: usize = 32 << 20;

/// The one media type an import takes. It is not one a page on another site may send
/// without a CORS preflight.
const CSV: &str = "text/csv";

/// Registers the import route on `api`.
pub(super) fn routes(api: Api) -> Api {
    api.add(Method::POST, "/api/v1/runs/import", post(import))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImportQuery {
    session: Option<String>,
}

async fn import(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
    q: Result<Query<ImportQuery>, axum::extract::rejection::QueryRejection>,
    req: Request,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(bad_query)?;
    let who = principal(&caller)?;
    let media = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|v| v.trim().to_ascii_lowercase());
    if media.as_deref() != Some(CSV) {
        return Err(ApiError::UnsupportedMediaType(format!(
            "Content-Type must be {CSV}, not {}",
            media.as_deref().unwrap_or("(none)")
        )));
    }
    let bytes = axum::body::to_bytes(req.into_body(), IMPORT_MAX_BYTES)
        .await
        .map_err(|_| ApiError::TooLarge {
            limit: IMPORT_MAX_BYTES,
        })?;
    let text = String::from_utf8(bytes.to_vec()).map_err(|e| {
        ApiError::Lab(LabError::invalid(
            "csv",
            format!(
                "the file is not UTF-8 text (byte {})",
                e.utf8_error().valid_up_to()
            ),
        ))
    })?;
    let run = st.lab.import_run(text, q.session, &who).await?;
    let location = format!("/api/v1/runs/{}", run.id);
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        Json(run),
    )
        .into_response())
}
