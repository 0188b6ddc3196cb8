//! Hardware rigs as a lab resource: a registry of devices (a transport URL, calibration
//! overrides and limits), each with its open [`DeviceLink`], serving one session at a
//! time.
//!
//! A session claims its device when it is created and releases it when it is deleted: a
//! second session naming the same device, or deleting a claimed device, is a conflict.
//! Starting a device session prepares the rig off the shard thread
//! ([`Devices::prepare`], on a blocking thread): the link must be up, the device is reset
//! (`HelloRequest`), the calibration built from its `Hello` and the overrides, the motor
//! enabled, and the first enabled measurement seen, all within bounded waits.
//!
//! Devices live in memory only (not in the SQLite store): a rig's address and calibration
//! belong to the server's configuration of the day, and a link cannot outlive the
//! process anyway. Sessions that named a device are therefore not restored.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use pendulab_protocol::device::{status, Hello};
use pendulab_protocol::rig::{CreateDevice, DeviceHello, DeviceInfo, DeviceLinkStats};
use pendulab_protocol::validate::Bound;
use pendulab_protocol::{SessionState, ValidationErrors, SCHEMA_VERSION};

use crate::device::{
    Calibration, DeviceLink, DevicePlant, DevicePlantOptions, DeviceUrl, LinkOptions, LinkState,
};
use crate::error::LabError;
use crate::run::RunShared;
use crate::store::now_ms;

/// How long a start or a connect waits for the link to come up.
pub const UP_WAIT: Duration = Duration::from_secs(2);
/// How long a start waits for the device's fresh `Hello` and its first enabled measurement.
const ARM_WAIT: Duration = Duration::from_secs(1);

/// One registered device.
struct Device {
    id: String,
    created_ms: i64,
    url: DeviceUrl,
    /// What it was registered with (echoed by the API).
    config: CreateDevice,
    /// The open link; replaced by `connect`.
    link: Arc<DeviceLink>,
    /// The session it serves (claimed at the session's creation).
    session: Option<String>,
    /// The run on it now or last, to refuse a reconnect under a running loop.
    run: Option<Arc<RunShared>>,
    /// Periods the loops on this device held a measurement (no new one had arrived).
    held: Arc<AtomicU64>,
}

impl Device {
    fn running(&self) -> Option<SessionState> {
        self.run
            .as_ref()
            .map(|r| r.state())
            .filter(|s| !s.is_terminal())
    }

    fn info(&self) -> DeviceInfo {
        let st = self.link.status();
        let (link, link_detail) = match &st.state {
            LinkState::Connecting => ("connecting", None),
            LinkState::Up => ("up", None),
            LinkState::Lost { why } => ("lost", Some(why.clone())),
            LinkState::Down { why } => ("down", Some(why.clone())),
            LinkState::Closed => ("closed", None),
        };
        let s = self.link.stats();
        DeviceInfo {
            v: SCHEMA_VERSION,
            id: self.id.clone(),
            name: self.config.name.clone(),
            url: self.url.to_string(),
            link: link.into(),
            link_detail,
            session: self.session.clone(),
            hello: st.hello.map(|h| DeviceHello {
                firmware_version: h.firmware_version,
                device_id: h.device_id,
                counts_per_rev: h.counts_per_rev,
                torque_limit_nm: f64::from(h.torque_limit_nm),
                max_rate_hz: u32::from(h.max_rate_hz),
            }),
            fault: st.fault.map(|f| f.code.to_string()),
            last_seen_ms: self.link.last_seen_age().map(|d| d.as_secs_f64() * 1e3),
            stats: DeviceLinkStats {
                frames_rx: s.frames_rx,
                frames_tx: s.frames_tx,
                measurements_rx: s.measurements_rx,
                measurements_missed: s.measurements_missed,
                measurements_held: self.held.load(Ordering::Relaxed),
                commands_tx: s.commands_tx,
                heartbeats_tx: s.heartbeats_tx,
                crc_errors: s.crc_errors,
                decode_errors: s.decode_errors,
                io_errors: s.io_errors,
                measurement_rate_hz: s.measurement_rate_hz,
                heartbeat_rtt_us: s.heartbeat_rtt_us,
            },
            config: self.config.clone(),
        }
    }

    /// The device's `Hello` with the registered overrides.
    fn calibration(&self, hello: &Hello) -> Result<Calibration, LabError> {
        let mut cal = Calibration::from_hello(hello);
        let c = &self.config;
        for i in 0..2 {
            if let Some(o) = c.offset_rad {
                cal.joints[i].offset_rad = o[i];
            }
            if let Some(s) = c.sign {
                cal.joints[i].sign = s[i];
            }
        }
        if let Some(s) = c.torque_sign {
            cal.torque_sign = s;
        }
        if let Some(l) = c.torque_limit_nm {
            cal = cal.with_torque_limit(l);
        }
        cal.validate().map_err(|e| {
            let crate::device::CalibrationError::Invalid { field, rule } = e;
            LabError::invalid(&format!("device.{field}"), rule)
        })?;
        Ok(cal)
    }

    fn plant_options(&self) -> DevicePlantOptions {
        let d = DevicePlantOptions::default();
        DevicePlantOptions {
            max_age: self
                .config
                .max_measurement_age_ms
                .map(|ms| Duration::from_secs_f64(ms / 1e3))
                .unwrap_or(d.max_age),
            crc_burst: self.config.crc_burst.unwrap_or(d.crc_burst),
        }
    }
}

impl crate::body::BodyPrefix for CreateDevice {
    const PREFIX: &'static str = "";
}

/// Checks a registration: every rule names its field.
fn check(req: &CreateDevice) -> Result<DeviceUrl, LabError> {
    let mut e = ValidationErrors::new();
    let url = match req.url.parse::<DeviceUrl>() {
        Ok(u) => Some(u),
        Err(err) => {
            e.push("url", err.to_string());
            None
        }
    };
    if let Some(o) = req.offset_rad {
        e.finite("offset_rad", &o);
    }
    let unit = |v: f64| v == 1.0 || v == -1.0;
    if let Some(s) = req.sign {
        for (i, v) in s.iter().enumerate() {
            if !unit(*v) {
                e.push(format!("sign[{i}]"), "must be 1 or -1");
            }
        }
    }
    if req.torque_sign.is_some_and(|v| !unit(v)) {
        e.push("torque_sign", "must be 1 or -1");
    }
    if let Some(l) = req.torque_limit_nm {
        e.range("torque_limit_nm", l, Bound::Excl(0.0), Bound::Incl(1000.0));
    }
    if let Some(a) = req.max_measurement_age_ms {
        e.range(
            "max_measurement_age_ms",
            a,
            Bound::Incl(1.0),
            Bound::Incl(1000.0),
        );
    }
    if req.crc_burst.is_some_and(|n| !(1..=1000).contains(&n)) {
        e.push("crc_burst", "must satisfy 1 <= value <= 1000");
    }
    if req.name.as_ref().is_some_and(|n| n.len() > 200) {
        e.push("name", "must be at most 200 bytes");
    }
    e.into_result()?;
    url.ok_or_else(|| LabError::invalid("url", "not a device URL"))
}

/// The devices of this server.
pub struct Devices {
    table: Mutex<HashMap<String, Device>>,
    options: LinkOptions,
}

impl Devices {
    /// An empty registry whose links use `options`.
    pub fn new(options: LinkOptions) -> Self {
        Self {
            table: Mutex::new(HashMap::new()),
            options,
        }
    }

    fn lock(&self) -> Result<MutexGuard<'_, HashMap<String, Device>>, LabError> {
        self.table
            .lock()
            .map_err(|_| LabError::Internal("device table poisoned".into()))
    }

    fn not_found(id: &str) -> LabError {
        LabError::NotFound {
            what: "device",
            id: id.into(),
        }
    }

    fn open(&self, url: &DeviceUrl) -> Result<Arc<DeviceLink>, LabError> {
        DeviceLink::open(url, self.options)
            .map(Arc::new)
            .map_err(|e| LabError::Unavailable(e.to_string()))
    }

    /// `POST /devices`: validates, opens the link (it comes up in the background) and
    /// registers the device.
    pub fn add(&self, req: CreateDevice) -> Result<DeviceInfo, LabError> {
        let url = check(&req)?;
        let link = self.open(&url)?;
        let id = uuid::Uuid::new_v4().to_string();
        let dev = Device {
            id: id.clone(),
            created_ms: now_ms(),
            url,
            config: req,
            link,
            session: None,
            run: None,
            held: Arc::new(AtomicU64::new(0)),
        };
        let info = dev.info();
        tracing::info!(device = %id, url = %dev.url, "device added");
        self.lock()?.insert(id, dev);
        Ok(info)
    }

    /// `GET /devices`, oldest first.
    pub fn list(&self) -> Result<Vec<DeviceInfo>, LabError> {
        let t = self.lock()?;
        let mut v: Vec<_> = t.values().collect();
        v.sort_by(|a, b| a.created_ms.cmp(&b.created_ms).then(a.id.cmp(&b.id)));
        Ok(v.into_iter().map(Device::info).collect())
    }

    /// `GET /devices/{id}`.
    pub fn get(&self, id: &str) -> Result<DeviceInfo, LabError> {
        self.lock()?
            .get(id)
            .map(Device::info)
            .ok_or_else(|| Self::not_found(id))
    }

    /// `DELETE /devices/{id}`: refused while a session uses it; the link is closed
    /// (`Disable` first) on a blocking thread.
    pub async fn delete(&self, id: &str) -> Result<(), LabError> {
        let dev = {
            let mut t = self.lock()?;
            let dev = t.get(id).ok_or_else(|| Self::not_found(id))?;
            if let Some(s) = &dev.session {
                return Err(LabError::Conflict {
                    state: dev.running().unwrap_or(SessionState::Idle),
                    detail: format!(
                        "device {id} is in use by session {s}; delete the session first"
                    ),
                });
            }
            t.remove(id).ok_or_else(|| Self::not_found(id))?
        };
        tracing::info!(device = %id, "device deleted");
        close_later(dev.link).await;
        Ok(())
    }

    /// `POST /devices/{id}/connect`: closes the link and opens a new one, then waits (at
    /// most [`UP_WAIT`]) for the device's `Hello`. Refused while a run drives it.
    pub async fn connect(&self, id: &str) -> Result<DeviceInfo, LabError> {
        let new = {
            let t = self.lock()?;
            let dev = t.get(id).ok_or_else(|| Self::not_found(id))?;
            if let Some(state) = dev.running() {
                return Err(LabError::Conflict {
                    state,
                    detail: format!("cannot reconnect device {id} while a run drives it"),
                });
            }
            self.open(&dev.url)?
        };
        let old = {
            let mut t = self.lock()?;
            let dev = t.get_mut(id).ok_or_else(|| Self::not_found(id))?;
            std::mem::replace(&mut dev.link, new.clone())
        };
        close_later(old).await;
        let up = tokio::task::spawn_blocking(move || {
            new.wait_for(UP_WAIT, |s| s.state == LinkState::Up)
                .is_some()
        })
        .await
        .map_err(|e| LabError::Internal(format!("connect task: {e}")))?;
        let info = self.get(id)?;
        if !up {
            return Err(LabError::Unavailable(format!(
                "device {id} did not answer within {} s (link {}); it keeps trying",
                UP_WAIT.as_secs(),
                info.link
            )));
        }
        Ok(info)
    }

    /// A new session `session` claims device `id`: errors name `plant.device`.
    pub fn claim(&self, id: &str, session: &str) -> Result<(), LabError> {
        let mut t = self.lock()?;
        let Some(dev) = t.get_mut(id) else {
            return Err(LabError::invalid(
                "plant.device",
                format!("no device {id} is registered (POST /api/v1/devices)"),
            ));
        };
        if let Some(other) = &dev.session {
            return Err(LabError::Conflict {
                state: dev.running().unwrap_or(SessionState::Idle),
                detail: format!(
                    "device {id} serves session {other}; a device serves one session at a time"
                ),
            });
        }
        dev.session = Some(session.to_string());
        Ok(())
    }

    /// A deleted session gives its device back.
    pub fn release(&self, id: &str, session: &str) {
        if let Ok(mut t) = self.lock() {
            if let Some(dev) = t.get_mut(id) {
                if dev.session.as_deref() == Some(session) {
                    dev.session = None;
                    dev.run = None;
                }
            }
        }
    }

    /// Records the run that now drives device `id`.
    pub fn attach_run(&self, id: &str, run: Arc<RunShared>) {
        if let Ok(mut t) = self.lock() {
            if let Some(dev) = t.get_mut(id) {
                dev.run = Some(run);
            }
        }
    }

    /// Readies device `id` for a run with period `ts` (s). Blocking (bounded waits): call
    /// it on a blocking thread, never on a shard. The link must be up (503 otherwise); the
    /// device is reset with a `HelloRequest`, calibrated from its new `Hello`, enabled,
    /// and its first enabled measurement awaited.
    pub fn prepare(&self, id: &str, ts: f64) -> Result<DevicePlant, LabError> {
        let (link, options, held) = {
            let t = self.lock()?;
            let dev = t.get(id).ok_or_else(|| {
                LabError::invalid("plant.device", format!("no device {id} is registered"))
            })?;
            (dev.link.clone(), dev.plant_options(), dev.held.clone())
        };
        let unavailable = |what: String| LabError::Unavailable(format!("device {id}: {what}"));
        let Some(st) = link.wait_for(UP_WAIT, |s| s.state == LinkState::Up) else {
            let st = link.status();
            return Err(unavailable(format!(
                "the link is not up ({:?}) after {} s; POST /api/v1/devices/{id}/connect to retry",
                st.state,
                UP_WAIT.as_secs()
            )));
        };
        // A fresh Hello: the device resets to disabled (the emulator also puts its
        // pendulum back at the maneuver's start).
        link.request_hello()
            .map_err(|e| unavailable(e.to_string()))?;
        let Some(st) = link.wait_for(ARM_WAIT, |s| s.hellos > st.hellos) else {
            return Err(unavailable("no Hello after a HelloRequest".into()));
        };
        let Some(hello) = st.hello else {
            return Err(unavailable("no Hello".into()));
        };
        if hello.max_rate_hz > 0 && ts < 1.0 / f64::from(hello.max_rate_hz) - 1e-12 {
            return Err(LabError::invalid(
                "loop.ts",
                format!(
                    "must be at least 1/{} s: the device measures at most {} Hz",
                    hello.max_rate_hz, hello.max_rate_hz
                ),
            ));
        }
        let cal = {
            let t = self.lock()?;
            let dev = t.get(id).ok_or_else(|| unavailable("deleted".into()))?;
            dev.calibration(&hello)?
        };
        let enabled_at = Instant::now();
        link.enable().map_err(|e| unavailable(e.to_string()))?;
        let deadline = enabled_at + ARM_WAIT;
        let first = loop {
            if let Some(m) = link.latest() {
                let st = m.measurement.status;
                if m.received > enabled_at && st & status::FAULT != 0 {
                    let _ = link.disable();
                    let fault = link.status().fault.map(|f| f.code.to_string());
                    return Err(unavailable(format!(
                        "in fault after enable ({})",
                        fault.unwrap_or_else(|| "no code".into())
                    )));
                }
                if m.received > enabled_at && st & status::ENABLED != 0 {
                    break m;
                }
            }
            if Instant::now() >= deadline {
                let _ = link.disable();
                return Err(unavailable(format!(
                    "no enabled measurement within {} ms of Enable",
                    ARM_WAIT.as_millis()
                )));
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        tracing::info!(device = %id, "device enabled for a run");
        Ok(DevicePlant::new(link, cal, options, first, held))
    }
}

/// Closes a link on a blocking thread (joining its threads takes a read timeout).
async fn close_later(link: Arc<DeviceLink>) {
    // Other holders (a plant being dropped) close it on their drop.
    if let Ok(link) = Arc::try_unwrap(link) {
        let _ = tokio::task::spawn_blocking(move || link.close()).await;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn registrations_are_checked_naming_the_field() {
        let bad = CreateDevice {
            url: "tcp://x".into(),
            sign: Some([1.0, 0.5]),
            crc_burst: Some(0),
            max_measurement_age_ms: Some(0.0),
            ..CreateDevice::default()
        };
        let LabError::Invalid(e) = check(&bad).unwrap_err() else {
            panic!("not a validation error")
        };
        let fields: Vec<_> = e.errors.iter().map(|f| f.field.as_str()).collect();
        assert_eq!(
            fields,
            ["url", "sign[1]", "max_measurement_age_ms", "crc_burst"]
        );
        let good = CreateDevice {
            url: "udp://127.0.0.1:9".into(),
            ..CreateDevice::default()
        };
        assert!(check(&good).is_ok());
    }

    #[tokio::test]
    async fn a_device_serves_one_session_and_is_not_deleted_under_it() {
        let devices = Devices::new(LinkOptions::default());
        let info = devices
            .add(CreateDevice {
                url: "udp://127.0.0.1:9".into(),
                ..CreateDevice::default()
            })
            .unwrap();
        assert_eq!(info.link, "connecting");
        devices.claim(&info.id, "s1").unwrap();
        assert!(matches!(
            devices.claim(&info.id, "s2"),
            Err(LabError::Conflict { .. })
        ));
        assert!(matches!(
            devices.delete(&info.id).await,
            Err(LabError::Conflict { .. })
        ));
        assert!(matches!(
            devices.claim("nope", "s2"),
            Err(LabError::Invalid(_))
        ));
        devices.release(&info.id, "s1");
        devices.delete(&info.id).await.unwrap();
        assert!(matches!(
            devices.get(&info.id),
            Err(LabError::NotFound { .. })
        ));
    }

    #[test]
    fn a_start_on_a_silent_device_fails_cleanly() {
        let devices = Devices::new(LinkOptions::default());
        let info = devices
            .add(CreateDevice {
                url: "udp://127.0.0.1:9".into(),
                ..CreateDevice::default()
            })
            .unwrap();
        let t0 = Instant::now();
        let e = devices.prepare(&info.id, 0.001).unwrap_err();
        assert!(matches!(e, LabError::Unavailable(_)), "{e}");
        assert!(e.to_string().contains("not up"), "{e}");
        assert!(t0.elapsed() < UP_WAIT + Duration::from_secs(1));
    }
}
