//! System identification over HTTP: `POST /api/v1/runs/{id}/identify` starts a job (202 +
//! `Location`; `?wait=true` answers with the ended job, and a fit the run cannot support
//! as a 422 naming each parameter and why), `GET /api/v1/identify/{id}` reads it, `POST
//! /api/v1/identify/{id}/cancel` stops it. Each handler only translates to the lab.

use axum::extract::{Query, State};
use axum::http::{header, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Json;
use pendulab_lab::LabError;
use pendulab_protocol::identify::{IdentifyJob, IdentifyOptions, JobState};
use pendulab_protocol::ValidationErrors;
use serde::Deserialize;

use super::problem::{bad_query, ApiError, ApiJson, PathParam};
use super::routes::Api;
use super::state::AppState;

type ApiResult<T> = Result<T, ApiError>;

/// Registers the identification routes on `api`.
pub(super) fn routes(api: Api) -> Api {
    api.add(Method::POST, "/api/v1/runs/{id}/identify", post(start))
        .add(Method::GET, "/api/v1/identify/{id}", get(get_one))
        .add(Method::POST, "/api/v1/identify/{id}/cancel", post(cancel))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WaitQuery {
    wait: Option<bool>,
}

/// A failed fit as the 422 it is: one field error per parameter it could not identify.
fn refused(job: &IdentifyJob) -> ApiError {
    let mut e = ValidationErrors::new();
    for r in &job.refused {
        e.push(format!("identify.{}", r.field), r.message.clone());
    }
    if job.refused.is_empty() {
        e.push("identify", job.error.clone().unwrap_or_default());
    }
    ApiError::Lab(LabError::Invalid(e))
}

async fn start(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    q: Result<Query<WaitQuery>, axum::extract::rejection::QueryRejection>,
    ApiJson(opts): ApiJson<IdentifyOptions>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(bad_query)?;
    let wait = q.wait.unwrap_or(false);
    let job = st.lab.identify_run(&id, opts, wait).await?;
    if wait {
        return match job.state {
            JobState::Failed => Err(refused(&job)),
            _ => Ok(Json(job).into_response()),
        };
    }
    let location = format!("/api/v1/identify/{}", job.id);
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(job),
    )
        .into_response())
}

async fn get_one(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.identify.get(&id)?).into_response())
}

async fn cancel(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    let jobs = st.lab.identify.clone();
    let job = tokio::task::spawn_blocking(move || jobs.cancel(&id))
        .await
        .map_err(|e| ApiError::Lab(LabError::Internal(format!("cancel task: {e}"))))??;
    Ok(Json(job).into_response())
}
