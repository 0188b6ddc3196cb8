//! Hardware rigs as a lab resource: the REST documents of `/api/v1/devices`, and which
//! plant a session drives (`CreateSession.plant`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// `CreateSession.plant`: the plant kind's name (`"simulated"`, the default) or an object
/// naming a registered device (`{"kind":"device","device":"ID"}`). The string form is the
/// original wire form and stays accepted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum PlantSpec {
    /// A plant kind by name: `simulated`.
    Name(String),
    /// A plant kind with its arguments.
    Object(PlantObject),
}

/// The object form of [`PlantSpec`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlantObject {
    /// `simulated` or `device`.
    pub kind: String,
    /// The device's id (`kind: device` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
}

impl From<&str> for PlantSpec {
    fn from(s: &str) -> Self {
        PlantSpec::Name(s.to_string())
    }
}

/// `POST /api/v1/devices`: where a rig is and how its counts map to the model. Every
/// calibration field is optional: the device's `Hello` (counts per revolution, torque
/// limit), zero offsets and positive signs otherwise.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateDevice {
    /// `udp://HOST:PORT` or `serial:///dev/ttyACM0?baud=115200`.
    pub url: String,
    /// A name for people; the id is the server's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The angle at zero counts per joint [O, A] (rad).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_rad: Option<[f64; 2]>,
    /// Per joint [O, A]: +1 when counts grow with the model's angle, −1 otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sign: Option<[f64; 2]>,
    /// +1 when the device's positive torque turns θ1 positive, −1 otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_sign: Option<f64>,
    /// The host's torque limit (N·m); never above the device's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_limit_nm: Option<f64>,
    /// A measurement older than this ends a run (ms, 1..=1000; default 20).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_measurement_age_ms: Option<f64>,
    /// This many CRC errors within 100 ms end a run (1..=1000; default 10).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crc_burst: Option<u64>,
}

/// What the device said about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeviceHello {
    /// Firmware version (major << 16 | minor << 8 | patch).
    pub firmware_version: u32,
    /// The device's own id.
    pub device_id: u32,
    /// Encoder counts per revolution [O, A].
    pub counts_per_rev: [u32; 2],
    /// The device's torque limit (N·m).
    pub torque_limit_nm: f64,
    /// Its fastest measurement rate (Hz).
    pub max_rate_hz: u32,
}

/// The link's counters since it opened.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeviceLinkStats {
    /// Frames decoded.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Measurements received.
    pub measurements_rx: u64,
    /// Measurements missing by their sequence numbers.
    pub measurements_missed: u64,
    /// Periods a loop saw no new measurement (the device's clock drifts against the loop's)
    /// and held the previous one.
    pub measurements_held: u64,
    /// Torque commands sent.
    pub commands_tx: u64,
    /// Heartbeats sent.
    pub heartbeats_tx: u64,
    /// Frames dropped for a bad CRC.
    pub crc_errors: u64,
    /// Frames dropped for another decoding error.
    pub decode_errors: u64,
    /// Transport errors that did not end the link.
    pub io_errors: u64,
    /// Measurements per second over the last full second.
    pub measurement_rate_hz: f64,
    /// The latest heartbeat round trip (µs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heartbeat_rtt_us: Option<u64>,
}

/// A registered device as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeviceInfo {
    /// Schema version.
    pub v: u32,
    /// The device's id in this server.
    pub id: String,
    /// Its name, if given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Its transport URL.
    pub url: String,
    /// The link: `connecting`, `up`, `lost`, `down` or `closed`.
    pub link: String,
    /// Why the link is lost or down.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link_detail: Option<String>,
    /// The session it serves, if any (one at a time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session: Option<String>,
    /// The device's latest `Hello`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hello: Option<DeviceHello>,
    /// The device's latest fault (its code's name), until the next enable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// When that fault reached the host (ms since the Unix epoch, the clock of a run's
    /// `ended_at_ms`): a watchdog trip shows here at the time the device tripped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault_at_ms: Option<i64>,
    /// How long ago the latest frame arrived (ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_seen_ms: Option<f64>,
    /// The link's counters.
    pub stats: DeviceLinkStats,
    /// The calibration overrides and limits it was registered with.
    pub config: CreateDevice,
    /// Who holds the rig and who waits for it.
    pub lease: LeaseInfo,
}

/// `GET /api/v1/devices`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeviceList {
    /// Every registered device, oldest first.
    pub devices: Vec<DeviceInfo>,
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn the_plant_is_a_name_or_an_object() {
        let p: PlantSpec = serde_json::from_str(r#""simulated""#).unwrap();
        assert_eq!(p, PlantSpec::from("simulated"));
        let p: PlantSpec = serde_json::from_str(r#"{"kind":"device","device":"d1"}"#).unwrap();
        assert_eq!(
            p,
            PlantSpec::Object(PlantObject {
                kind: "device".into(),
                device: Some("d1".into())
            })
        );
        assert!(serde_json::from_str::<PlantSpec>(r#"{"kind":"device","dev":"d1"}"#).is_err());
        assert_eq!(
            serde_json::to_string(&p).unwrap(),
            r#"{"kind":"device","device":"d1"}"#
        );
    }
}

/// `POST /api/v1/devices/{id}/lease`: how long to hold the rig (the holder renews with the
/// same request).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseRequest {
    /// Minutes, 1..=240 [default: 15].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 1, max = 240))]
    pub minutes: Option<u32>,
}

/// A rig's booking as one caller sees it (`/api/v1/devices/{id}/lease`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseInfo {
    /// The device.
    pub device: String,
    /// Who holds it now, if anyone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub holder: Option<String>,
    /// When the holder's lease ends (ms since the Unix epoch); a run still going then is
    /// stopped with zero torque, reason "lease expired".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expires_at_ms: Option<i64>,
    /// Who waits, first first.
    pub queue: Vec<String>,
    /// The caller's place: 0 while holding it, 1 when next, none when neither.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<usize>,
    /// When the rig should come to the caller if everyone ahead uses their whole lease
    /// (ms since the Unix epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate_at_ms: Option<i64>,
}
