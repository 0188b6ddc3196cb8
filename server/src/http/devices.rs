//! The rigs' REST handlers (`/api/v1/devices`, their leases) and the REST e-stop of a
//! session. Each only
//! translates to [`pendulab_lab::devices::Devices`] or [`pendulab_lab::session::Sessions`];
//! errors are the lab's, as problem documents naming the field.

use axum::extract::State;
use axum::http::{Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::Extension;
use axum::Json;
use pendulab_protocol::rig::{CreateDevice, DeviceList, LeaseInfo, LeaseRequest};

use super::auth::Caller;
use super::problem::{ApiError, ApiJson, OptionalJson, PathParam};
use super::routes::Api;
use super::state::AppState;
use super::tokens::principal;

type ApiResult<T> = Result<T, ApiError>;

/// Registers the device routes and the session e-stop on `api`.
pub(super) fn routes(api: Api) -> Api {
    let d = "/api/v1/devices/{id}";
    api.add(Method::POST, "/api/v1/devices", post(create))
        .add(Method::GET, "/api/v1/devices", get(list))
        .add(Method::GET, d, get(get_one))
        .add(Method::DELETE, d, delete(remove))
        .add(Method::POST, "/api/v1/devices/{id}/connect", post(connect))
        .add(Method::POST, "/api/v1/sessions/{id}/estop", post(estop))
        .add(Method::POST, "/api/v1/devices/{id}/lease", post(lease))
        .add(Method::GET, "/api/v1/devices/{id}/lease", get(lease_info))
        .add(
            Method::DELETE,
            "/api/v1/devices/{id}/lease",
            delete(release),
        )
}

/// The lease request: an empty body asks for the default length.
async fn lease(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<Caller>,
    OptionalJson(req): OptionalJson<LeaseRequest>,
) -> ApiResult<Response> {
    let who = principal(&caller)?;
    let (held, info) = st.lab.devices.lease(&id, &who, req.unwrap_or_default())?;
    // 200: the caller holds the rig; 202: they are queued (their place and estimate inside).
    let status = if held {
        StatusCode::OK
    } else {
        StatusCode::ACCEPTED
    };
    Ok((status, Json(info)).into_response())
}

async fn lease_info(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<Caller>,
) -> ApiResult<Json<LeaseInfo>> {
    let who = principal(&caller)?;
    Ok(Json(st.lab.devices.lease_info(&id, &who)?))
}

async fn release(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<Caller>,
) -> ApiResult<Json<LeaseInfo>> {
    let who = principal(&caller)?;
    Ok(Json(st.lab.devices.release_lease(&id, &who)?))
}

async fn create(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<CreateDevice>,
) -> ApiResult<Response> {
    let lab = st.lab.clone();
    // Opening a link binds a socket or opens a serial port: a blocking call.
    let info = tokio::task::spawn_blocking(move || lab.devices.add(req))
        .await
        .map_err(|e| ApiError::internal(format!("device task: {e}")))??;
    Ok((StatusCode::CREATED, Json(info)).into_response())
}

async fn list(State(st): State<AppState>) -> ApiResult<Json<DeviceList>> {
    Ok(Json(DeviceList {
        devices: st.lab.devices.list()?,
    }))
}

async fn get_one(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.devices.get(&id)?).into_response())
}

async fn remove(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<StatusCode> {
    st.lab.devices.delete(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

async fn connect(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.devices.connect(&id).await?).into_response())
}

async fn estop(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.estop(&id).await?).into_response())
}
