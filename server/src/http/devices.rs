//! The rigs' REST handlers (`/api/v1/devices`) and the REST e-stop of a session. Each only
//! translates to [`pendulab_lab::devices::Devices`] or [`pendulab_lab::session::Sessions`];
//! errors are the lab's, as problem documents naming the field.

use axum::extract::{Path, State};
use axum::http::{Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::Json;
use pendulab_protocol::rig::{CreateDevice, DeviceList};

use super::problem::{ApiError, ApiJson};
use super::{Api, AppState};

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
}

async fn create(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<CreateDevice>,
) -> ApiResult<Response> {
    let lab = st.lab.clone();
    // Opening a link binds a socket or opens a serial port: a blocking call.
    let info = tokio::task::spawn_blocking(move || lab.devices.add(req))
        .await
        .map_err(|e| ApiError::Internal(format!("device task: {e}")))??;
    Ok((StatusCode::CREATED, Json(info)).into_response())
}

async fn list(State(st): State<AppState>) -> ApiResult<Json<DeviceList>> {
    Ok(Json(DeviceList {
        devices: st.lab.devices.list()?,
    }))
}

async fn get_one(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.lab.devices.get(&id)?).into_response())
}

async fn remove(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<StatusCode> {
    st.lab.devices.delete(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

async fn connect(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.lab.devices.connect(&id).await?).into_response())
}

async fn estop(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.estop(&id).await?).into_response())
}

/// The OpenAPI operations of these routes, for [`super::openapi::OPERATIONS`].
pub const OPERATIONS: &[super::openapi::Operation] = {
    use super::openapi::op;
    &[
        op(
            "POST",
            "/api/v1/devices",
            "create_device",
            "Register a rig (transport URL, calibration overrides, limits) and open its link",
            Some("CreateDevice"),
            (201, Some("DeviceInfo")),
            &[400, 413, 422, 503],
        ),
        op(
            "GET",
            "/api/v1/devices",
            "list_devices",
            "List rigs",
            None,
            (200, Some("DeviceList")),
            &[],
        ),
        op(
            "GET",
            "/api/v1/devices/{id}",
            "get_device",
            "A rig: link state, rates, last-seen age, error counts, its Hello",
            None,
            (200, Some("DeviceInfo")),
            &[404],
        ),
        op(
            "DELETE",
            "/api/v1/devices/{id}",
            "delete_device",
            "Remove a rig (refused while a session uses it)",
            None,
            (204, None),
            &[404, 409],
        ),
        op(
            "POST",
            "/api/v1/devices/{id}/connect",
            "connect_device",
            "Reopen a rig's link and wait for its Hello",
            None,
            (200, Some("DeviceInfo")),
            &[404, 409, 503],
        ),
        op(
            "POST",
            "/api/v1/sessions/{id}/estop",
            "estop_session",
            "Emergency stop: zero torque at the next period (then Disable to a rig); ends as stopped, reason e-stop",
            None,
            (200, Some("SessionInfo")),
            &[404, 409, 503],
        ),
    ]
};

/// The device documents' schemas, and `CreateSession.plant`'s two forms.
pub(super) fn components(c: &mut serde_json::Map<String, serde_json::Value>) {
    use pendulab_protocol::rig::{DeviceHello, DeviceInfo, DeviceLinkStats};
    use serde_json::json;
    let create = CreateDevice {
        url: "udp://127.0.0.1:9000".into(),
        name: Some("rig 1".into()),
        offset_rad: Some([0.0, 0.0]),
        sign: Some([1.0, 1.0]),
        torque_sign: Some(1.0),
        torque_limit_nm: Some(2.0),
        max_measurement_age_ms: Some(20.0),
        crc_burst: Some(10),
    };
    let info = DeviceInfo {
        v: pendulab_protocol::SCHEMA_VERSION,
        id: "5d0e…".into(),
        name: create.name.clone(),
        url: create.url.clone(),
        link: "up".into(),
        link_detail: Some("why it is lost or down".into()),
        session: Some("3f1c…".into()),
        hello: Some(DeviceHello {
            firmware_version: 0x0001_0000,
            device_id: 1,
            counts_per_rev: [4096, 4096],
            torque_limit_nm: 5.0,
            max_rate_hz: 1000,
        }),
        fault: Some("watchdog".into()),
        last_seen_ms: Some(0.4),
        stats: DeviceLinkStats {
            measurement_rate_hz: 1000.0,
            heartbeat_rtt_us: Some(150),
            ..DeviceLinkStats::default()
        },
        config: create.clone(),
    };
    use super::openapi::component;
    let mut info_schema = component("A rig and its link", &info);
    info_schema["properties"]["link"] =
        json!({"type": "string", "enum": ["connecting", "up", "lost", "down", "closed"]});
    let list = DeviceList {
        devices: vec![info.clone()],
    };
    c.insert(
        "CreateDevice".into(),
        component("A rig to register; only url is required", &create),
    );
    c.insert("DeviceInfo".into(), info_schema);
    c.insert("DeviceList".into(), component("Rigs, oldest first", &list));
    if let Some(p) = c.get_mut("CreateSession") {
        p["properties"]["plant"] = json!({"oneOf": [
            {"type": "string", "enum": ["simulated"]},
            {"type": "object", "additionalProperties": false, "required": ["kind"], "properties": {
                "kind": {"type": "string", "enum": ["simulated", "device"]},
                "device": {"type": "string", "description": "a registered device's id"},
            }},
        ]});
    }
}
