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
//! Registrations persist in the run store's `devices` table (id, creation time, the
//! registration as sent) when the registry has a store ([`Devices::with_store`]). At the
//! next start every stored device is registered again under its id and its link
//! **reopened**: it asks for `Hello` in the background and reads `up` once the rig answers,
//! `connecting` while it does not. A transport that cannot be opened at all (a serial port
//! that is gone) leaves the device listed with link `down` and the open error as
//! `link_detail`; `POST …/connect` retries. A restored rig is never enabled: only a
//! session's start arms it. Sessions that named a device come back idle, holding it again
//! ([`Devices::restore_claim`]); leases do not persist (a restart ends every booking).
//!
//! At most `max_devices` are registered ([`DEFAULT_MAX_DEVICES`]): each link holds two
//! threads and a socket or a port, and `/metrics` labels device series by id, so the cap
//! bounds both.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use pendulab_protocol::access::Role;
use pendulab_protocol::device::{status, Hello};
use pendulab_protocol::rig::{
    CreateDevice, DeviceHello, DeviceInfo, DeviceLinkStats, LeaseInfo, LeaseRequest,
};
use pendulab_protocol::validate::Bound;
use pendulab_protocol::{SessionState, ValidationErrors, SCHEMA_VERSION};

use crate::access::Principal;
use crate::device::{
    Calibration, DeviceLink, DevicePlant, DevicePlantOptions, DeviceUrl, LinkOptions, LinkState,
};
use crate::error::LabError;
use crate::lease::{Grant, Lease, DEFAULT_MINUTES, MAX_MINUTES};
use crate::run::RunShared;
use crate::store::{now_ms, Store, StoreMsg, StoredDevice};

/// Devices one server registers at most, unless configured otherwise.
pub const DEFAULT_MAX_DEVICES: usize = 32;

/// How long a start or a connect waits for the link to come up.
pub const UP_WAIT: Duration = Duration::from_secs(2);
/// How long a start waits for the device's fresh `Hello` and its first enabled measurement.
const ARM_WAIT: Duration = Duration::from_secs(1);
/// HelloRequests sent within [`ARM_WAIT`] before a start gives up.
const HELLO_TRIES: u32 = 5;

/// One registered device.
struct Device {
    id: String,
    created_ms: i64,
    url: DeviceUrl,
    /// What it was registered with (echoed by the API).
    config: CreateDevice,
    /// The open link; replaced by `connect`. `None`: a restored device whose transport
    /// could not be opened (`link_error` says why).
    link: Option<Arc<DeviceLink>>,
    /// Why the transport could not be opened at the last attempt.
    link_error: Option<String>,
    /// The session it serves (claimed at the session's creation, or taken over at a start
    /// by the lease holder's session when the claimant's owner no longer holds the lease).
    session: Option<String>,
    /// The owner of that session.
    claim_owner: Option<String>,
    /// Who holds the rig, and who waits.
    lease: Lease,
    /// The run on it now or last, to refuse a reconnect under a running loop.
    run: Option<Arc<RunShared>>,
    /// Periods the loops on this device held a measurement (no new one had arrived).
    held: Arc<AtomicU64>,
}

impl Device {
    /// Stops (zero torque, reason "lease expired") the run on this rig if `name`'s session
    /// drives it.
    fn stop_run_of(&self, name: &str) {
        if self.claim_owner.as_deref() != Some(name) {
            return;
        }
        if let Some(run) = self.run.as_ref().filter(|r| !r.state().is_terminal()) {
            tracing::warn!(device = %self.id, holder = %name, "the lease ended under a running session: stopping it");
            run.request_lease_stop();
        }
    }

    fn running(&self) -> Option<SessionState> {
        self.run
            .as_ref()
            .map(|r| r.state())
            .filter(|s| !s.is_terminal())
    }

    fn info(&self) -> DeviceInfo {
        let Some(dev_link) = self.link.as_ref() else {
            return self.info_without_link();
        };
        let st = dev_link.status();
        let (link, link_detail) = match &st.state {
            LinkState::Connecting => ("connecting", None),
            LinkState::Up => ("up", None),
            LinkState::Lost { why } => ("lost", Some(why.clone())),
            LinkState::Down { why } => ("down", Some(why.clone())),
            LinkState::Closed => ("closed", None),
        };
        let s = dev_link.stats();
        DeviceInfo {
            v: SCHEMA_VERSION,
            id: self.id.clone(),
            name: self.config.name.clone(),
            url: self.url.to_string(),
            link: link.into(),
            link_detail,
            session: self.session.clone(),
            lease: self.lease.info(&self.id, "", now_ms()),
            hello: st.hello.map(|h| DeviceHello {
                firmware_version: h.firmware_version,
                device_id: h.device_id,
                counts_per_rev: h.counts_per_rev,
                torque_limit_nm: f64::from(h.torque_limit_nm),
                max_rate_hz: u32::from(h.max_rate_hz),
            }),
            fault: st.fault.map(|f| f.code.to_string()),
            fault_at_ms: st.fault_at.and_then(|t| {
                let d = t.duration_since(std::time::UNIX_EPOCH).ok()?;
                i64::try_from(d.as_millis()).ok()
            }),
            last_seen_ms: dev_link.last_seen_age().map(|d| d.as_secs_f64() * 1e3),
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

    /// A device without a link: `down`, with the open error.
    fn info_without_link(&self) -> DeviceInfo {
        DeviceInfo {
            v: SCHEMA_VERSION,
            id: self.id.clone(),
            name: self.config.name.clone(),
            url: self.url.to_string(),
            link: "down".into(),
            link_detail: self.link_error.clone(),
            session: self.session.clone(),
            lease: self.lease.info(&self.id, "", now_ms()),
            hello: None,
            fault: None,
            fault_at_ms: None,
            last_seen_ms: None,
            stats: DeviceLinkStats {
                frames_rx: 0,
                frames_tx: 0,
                measurements_rx: 0,
                measurements_missed: 0,
                measurements_held: self.held.load(Ordering::Relaxed),
                commands_tx: 0,
                heartbeats_tx: 0,
                crc_errors: 0,
                decode_errors: 0,
                io_errors: 0,
                measurement_rate_hz: 0.0,
                heartbeat_rtt_us: None,
            },
            config: self.config.clone(),
        }
    }

    /// The link, or 503 naming why there is none.
    fn link(&self) -> Result<Arc<DeviceLink>, LabError> {
        self.link.clone().ok_or_else(|| {
            LabError::Unavailable(format!(
                "device {}: no link ({}); POST /api/v1/devices/{}/connect to retry",
                self.id,
                self.link_error.as_deref().unwrap_or("not open"),
                self.id
            ))
        })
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
    /// Where registrations persist; `None`: in memory only (unit tests).
    store: Option<Arc<Store>>,
    /// Registrations at most.
    max_devices: usize,
}

impl Devices {
    /// An empty registry in memory only, whose links use `options`.
    pub fn new(options: LinkOptions) -> Self {
        Self {
            table: Mutex::new(HashMap::new()),
            options,
            store: None,
            max_devices: DEFAULT_MAX_DEVICES,
        }
    }

    /// A registry persisted in `store`, with the devices an earlier process stored
    /// registered again (links reopened; see the module's docs), at most `max_devices`.
    /// Blocking (opening transports): call it from a blocking thread.
    pub fn with_store(options: LinkOptions, store: Arc<Store>, max_devices: usize) -> Self {
        let devices = Self {
            table: Mutex::new(HashMap::new()),
            options,
            store: Some(store.clone()),
            max_devices: max_devices.max(1),
        };
        match store.reader().and_then(|r| r.devices()) {
            Ok(stored) => {
                let n = stored.len();
                for d in stored.into_iter().take(devices.max_devices) {
                    devices.restore(d);
                }
                if n > devices.max_devices {
                    tracing::warn!(
                        held_back = n - devices.max_devices,
                        max_devices = devices.max_devices,
                        "stored devices beyond --max-devices not restored (kept in the store)"
                    );
                }
                if n > 0 {
                    tracing::info!(
                        devices = n.min(devices.max_devices),
                        "devices restored (links reopened, disabled)"
                    );
                }
            }
            Err(e) => tracing::error!(error = %e, "cannot restore devices"),
        }
        devices
    }

    /// Registers a stored device again under its id, reopening its link.
    fn restore(&self, d: StoredDevice) {
        let url = match check(&d.config) {
            Ok(u) => u,
            Err(e) => {
                tracing::warn!(device = %d.id, error = %e, "a stored device is invalid; it is not restored");
                return;
            }
        };
        let (link, link_error) = match self.open(&url) {
            Ok(l) => (Some(l), None),
            Err(e) => {
                tracing::warn!(device = %d.id, error = %e, "a restored device's link cannot open; it stays down until POST …/connect");
                (None, Some(e.to_string()))
            }
        };
        let dev = Device {
            id: d.id.clone(),
            created_ms: d.created_ms,
            url,
            config: d.config,
            link,
            link_error,
            session: None,
            claim_owner: None,
            lease: Lease::new(),
            run: None,
            held: Arc::new(AtomicU64::new(0)),
        };
        if let Ok(mut t) = self.lock() {
            t.insert(d.id, dev);
        }
    }

    /// A restored session `session` of `owner` holds device `id` again (no lease is
    /// checked: leases do not survive a restart, and the next start checks it). False when
    /// there is no such device or another session holds it.
    pub fn restore_claim(&self, id: &str, session: &str, owner: &str) -> bool {
        let Ok(mut t) = self.lock() else {
            return false;
        };
        match t.get_mut(id) {
            Some(dev) if dev.session.is_none() => {
                dev.session = Some(session.to_string());
                dev.claim_owner = Some(owner.to_string());
                true
            }
            _ => false,
        }
    }

    /// How many devices are registered, and the most there may be.
    pub fn count(&self) -> (usize, usize) {
        (self.lock().map(|t| t.len()).unwrap_or(0), self.max_devices)
    }

    fn persist(&self, msg: StoreMsg) {
        if let Some(store) = &self.store {
            if let Err(e) = store.try_send(msg) {
                tracing::warn!(error = %e, "device registration not persisted");
            }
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
        let full = |n: usize| {
            LabError::Limit(format!(
                "at most {} devices may be registered (registered: {n})",
                self.max_devices
            ))
        };
        let n = self.lock()?.len();
        if n >= self.max_devices {
            return Err(full(n));
        }
        let link = self.open(&url)?;
        let id = uuid::Uuid::new_v4().to_string();
        let dev = Device {
            id: id.clone(),
            created_ms: now_ms(),
            url,
            config: req,
            link: Some(link),
            link_error: None,
            session: None,
            claim_owner: None,
            lease: Lease::new(),
            run: None,
            held: Arc::new(AtomicU64::new(0)),
        };
        let info = dev.info();
        let mut t = self.lock()?;
        if t.len() >= self.max_devices {
            // Another registration took the last place meanwhile.
            let n = t.len();
            drop(t);
            if let Some(link) = dev.link {
                if let Ok(link) = Arc::try_unwrap(link) {
                    link.close();
                }
            }
            return Err(full(n));
        }
        tracing::info!(device = %id, url = %dev.url, "device added");
        self.persist(StoreMsg::DeviceUpsert {
            id: id.clone(),
            created_ms: dev.created_ms,
            config: Box::new(dev.config.clone()),
        });
        t.insert(id, dev);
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
        self.persist(StoreMsg::DeviceDelete { id: id.to_string() });
        if let Some(link) = dev.link {
            close_later(link).await;
        }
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
            dev.url.clone()
        };
        let opened = self.open(&new);
        let (new, old) = {
            let mut t = self.lock()?;
            let dev = t.get_mut(id).ok_or_else(|| Self::not_found(id))?;
            match opened {
                Ok(link) => {
                    dev.link_error = None;
                    (link.clone(), dev.link.replace(link))
                }
                Err(e) => {
                    dev.link_error = Some(e.to_string());
                    return Err(e);
                }
            }
        };
        if let Some(old) = old {
            close_later(old).await;
        }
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

    /// Session `session` of `who` claims device `id` (at its creation, and again at each
    /// start): errors name `plant.device`. Below admin, `who` must hold the rig's lease. A
    /// claim held by another session passes to this one only when that session is not
    /// running and its owner no longer holds the lease (their lease ended).
    pub fn claim(&self, id: &str, session: &str, who: &Principal) -> Result<(), LabError> {
        let now = now_ms();
        let mut t = self.lock()?;
        let Some(dev) = t.get_mut(id) else {
            return Err(LabError::invalid(
                "plant.device",
                format!("no device {id} is registered (POST /api/v1/devices)"),
            ));
        };
        if who.role < Role::Admin && !dev.lease.holds(&who.name, now) {
            let detail = match dev.lease.holder(now) {
                Some(h) => format!(
                    "device {id} is leased to {h}; POST /api/v1/devices/{id}/lease to queue for it"
                ),
                None => format!(
                    "device {id} is not leased to {}; POST /api/v1/devices/{id}/lease first",
                    who.name
                ),
            };
            return Err(LabError::Conflict {
                state: dev.running().unwrap_or(SessionState::Idle),
                detail,
            });
        }
        if let Some(other) = dev.session.clone().filter(|o| o != session) {
            let claimant_holds = dev
                .claim_owner
                .as_deref()
                .is_some_and(|o| dev.lease.holds(o, now));
            if dev.running().is_some() || claimant_holds || who.role == Role::Admin {
                return Err(LabError::Conflict {
                    state: dev.running().unwrap_or(SessionState::Idle),
                    detail: format!(
                        "device {id} serves session {other}; a device serves one session at a time"
                    ),
                });
            }
            tracing::info!(device = %id, from = %other, to = %session, "the lease holder's session takes the device over");
        }
        dev.session = Some(session.to_string());
        dev.claim_owner = Some(who.name.clone());
        Ok(())
    }

    /// `POST /devices/{id}/lease` by `who`: holds (or renews) the rig, or queues for it.
    /// Returns whether it is held now, and the booking as `who` sees it.
    pub fn lease(
        &self,
        id: &str,
        who: &Principal,
        req: LeaseRequest,
    ) -> Result<(bool, LeaseInfo), LabError> {
        who.require(Role::Operator)?;
        let minutes = req.minutes.unwrap_or(DEFAULT_MINUTES);
        if !(1..=MAX_MINUTES).contains(&minutes) {
            return Err(LabError::invalid(
                "minutes",
                format!("must satisfy 1 <= minutes <= {MAX_MINUTES}"),
            ));
        }
        let now = now_ms();
        let mut t = self.lock()?;
        let dev = t.get_mut(id).ok_or_else(|| Self::not_found(id))?;
        let held = matches!(
            dev.lease.request(&who.name, minutes, now),
            Grant::Held { .. }
        );
        Ok((held, dev.lease.info(id, &who.name, now)))
    }

    /// `GET /devices/{id}/lease`, as `who` sees it.
    pub fn lease_info(&self, id: &str, who: &Principal) -> Result<LeaseInfo, LabError> {
        let t = self.lock()?;
        let dev = t.get(id).ok_or_else(|| Self::not_found(id))?;
        Ok(dev.lease.info(id, &who.name, now_ms()))
    }

    /// `DELETE /devices/{id}/lease`: `who` gives the rig back or leaves the queue; an admin
    /// ends whoever's lease it is. A run on the rig by the one who loses it is stopped with
    /// zero torque (reason "lease expired").
    pub fn release_lease(&self, id: &str, who: &Principal) -> Result<LeaseInfo, LabError> {
        let now = now_ms();
        let mut t = self.lock()?;
        let dev = t.get_mut(id).ok_or_else(|| Self::not_found(id))?;
        let holder = dev.lease.holder(now).map(str::to_string);
        let lost = if dev.lease.release(&who.name, now) {
            (holder.as_deref() == Some(who.name.as_str())).then(|| who.name.clone())
        } else if who.role == Role::Admin && holder.is_some() {
            dev.lease.revoke(now)
        } else {
            return Err(LabError::NotFound {
                what: "lease",
                id: format!("{id} (held or awaited by {})", who.name),
            });
        };
        if let Some(name) = lost {
            dev.stop_run_of(&name);
        }
        Ok(dev.lease.info(id, &who.name, now))
    }

    /// Ends every lease whose time is up at `now` and stops the runs they covered; returns
    /// how many ended. The lab's lease thread calls it several times a second.
    pub fn expire_leases(&self, now: i64) -> usize {
        let Ok(mut t) = self.lock() else {
            return 0;
        };
        let mut ended = 0;
        for dev in t.values_mut() {
            if let Some(name) = dev.lease.expire(now) {
                ended += 1;
                tracing::info!(device = %dev.id, holder = %name, "lease expired");
                dev.stop_run_of(&name);
            }
        }
        ended
    }

    /// A deleted session gives its device back.
    pub fn release(&self, id: &str, session: &str) {
        if let Ok(mut t) = self.lock() {
            if let Some(dev) = t.get_mut(id) {
                if dev.session.as_deref() == Some(session) {
                    dev.session = None;
                    dev.claim_owner = None;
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
            (dev.link()?, dev.plant_options(), dev.held.clone())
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
        // A lossy or noisy link loses a Hello as it loses any frame (30 % corrupted frames
        // lose one start in three): ask again, each try a fraction of the wait.
        let before = st.hellos;
        let mut got = None;
        for _ in 0..HELLO_TRIES {
            link.request_hello()
                .map_err(|e| unavailable(e.to_string()))?;
            got = link.wait_for(ARM_WAIT / HELLO_TRIES, |s| s.hellos > before);
            if got.is_some() {
                break;
            }
        }
        let Some(st) = got else {
            return Err(unavailable(format!(
                "no Hello after {HELLO_TRIES} HelloRequests over {} ms",
                ARM_WAIT.as_millis()
            )));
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
        let admin = Principal::anonymous();
        devices.claim(&info.id, "s1", &admin).unwrap();
        assert!(matches!(
            devices.claim(&info.id, "s2", &admin),
            Err(LabError::Conflict { .. })
        ));
        assert!(matches!(
            devices.delete(&info.id).await,
            Err(LabError::Conflict { .. })
        ));
        assert!(matches!(
            devices.claim("nope", "s2", &admin),
            Err(LabError::Invalid(_))
        ));
        devices.release(&info.id, "s1");
        devices.delete(&info.id).await.unwrap();
        assert!(matches!(
            devices.get(&info.id),
            Err(LabError::NotFound { .. })
        ));
    }

    fn operator(name: &str) -> Principal {
        Principal {
            token_id: Some(format!("t-{name}")),
            name: name.into(),
            role: Role::Operator,
        }
    }

    #[test]
    fn operators_drive_a_rig_only_while_they_hold_its_lease() {
        let devices = Devices::new(LinkOptions::default());
        let id = devices
            .add(CreateDevice {
                url: "udp://127.0.0.1:9".into(),
                ..CreateDevice::default()
            })
            .unwrap()
            .id;
        let (alice, bob) = (operator("alice"), operator("bob"));
        // No lease: no session.
        let e = devices.claim(&id, "s-a", &alice).unwrap_err();
        assert!(
            matches!(&e, LabError::Conflict { detail, .. } if detail.contains("lease")),
            "{e}"
        );
        let (held, info) = devices.lease(&id, &alice, LeaseRequest::default()).unwrap();
        assert!(held && info.position == Some(0) && info.holder.as_deref() == Some("alice"));
        devices.claim(&id, "s-a", &alice).unwrap();
        // bob queues, and may not claim the rig while alice holds it.
        let (held, info) = devices
            .lease(&id, &bob, LeaseRequest { minutes: Some(5) })
            .unwrap();
        assert!(!held && info.position == Some(1), "{info:?}");
        assert!(info.estimate_at_ms.unwrap() >= info.expires_at_ms.unwrap());
        assert!(matches!(
            devices.claim(&id, "s-b", &bob),
            Err(LabError::Conflict { detail, .. }) if detail.contains("leased to alice")
        ));
        // A bad length names the field; an observer may not lease.
        assert!(matches!(
            devices.lease(&id, &bob, LeaseRequest { minutes: Some(0) }),
            Err(LabError::Invalid(e)) if e.errors[0].field == "minutes"
        ));
        let mut eve = operator("eve");
        eve.role = Role::Observer;
        assert!(matches!(
            devices.lease(&id, &eve, LeaseRequest::default()),
            Err(LabError::Forbidden(_))
        ));
        // alice gives it back: bob holds it, and his session takes the idle claim over.
        let info = devices.release_lease(&id, &alice).unwrap();
        assert_eq!(info.holder.as_deref(), Some("bob"));
        devices.claim(&id, "s-b", &bob).unwrap();
        assert_eq!(devices.get(&id).unwrap().session.as_deref(), Some("s-b"));
        // Expiry: bob's five minutes end, and nobody holds the rig.
        assert_eq!(devices.expire_leases(now_ms() + 6 * 60_000), 1);
        assert_eq!(devices.get(&id).unwrap().lease.holder, None);
        assert!(matches!(
            devices.release_lease(&id, &alice),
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
