//! Sessions and their state machine: idle → running ⇄ paused → finished | stopped | faulted.
//!
//! The table is a `std::sync::Mutex` held only to read or swap a session's fields, never
//! across an await or a controller design. A change is checked completely (validation,
//! state, controller design) before anything is written, so a refused request changes
//! nothing.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use pendulab_control::closed_loop::LoopCore;
use pendulab_control::design::LoopDesign;
use pendulab_protocol::access::Role;
use pendulab_protocol::session::{
    CreateSession, SessionCommands, SessionConfig, SessionFrame, SessionInfo, SessionStats,
};
use pendulab_protocol::{RunConfig, SessionState, Validate, ValidationErrors, SCHEMA_VERSION};

use crate::access::{may, Act, Principal};
use crate::devices::Devices;
use crate::error::LabError;
use crate::external::{ExternalError, ExternalPort, TorqueOutcome};
use crate::plant::PlantKind;
use crate::run::{Command, RunHandle, RunShared};
use crate::shard::{self as rt, Job, JobParts, Scheduler};
use crate::store::{now_ms, RunKind, Store, StoreMsg};
use crate::telemetry::SessionHub;

/// One session.
struct Session {
    id: String,
    created_ms: i64,
    plant: PlantKind,
    real_time_factor: f64,
    /// The configuration the next run uses.
    config: RunConfig,
    /// The current or last run since the last reset.
    run: Option<RunHandle>,
    /// Set while a start designs its controller (the table is unlocked then): other
    /// changes are refused until it is done.
    starting: bool,
    /// telemetry: the session's fan-out, outliving its runs; closed when it is deleted.
    hub: Arc<SessionHub>,
    /// external: the session's external-controller channel (observations out, torques in).
    external: Arc<ExternalPort>,
    /// Who may drive it besides admins (a token name).
    owner: String,
    /// Which transports besides HTTP may command it.
    commands: SessionCommands,
}

impl Session {
    fn state(&self) -> SessionState {
        self.run
            .as_ref()
            .map(RunHandle::state)
            .unwrap_or(SessionState::Idle)
    }

    fn info(&self) -> SessionInfo {
        SessionInfo {
            v: SCHEMA_VERSION,
            id: self.id.clone(),
            state: self.state(),
            reason: self.run.as_ref().and_then(|r| r.shared.reason()),
            plant: self.plant.as_str().to_string(),
            real_time_factor: self.real_time_factor,
            config: self.config.clone(),
            run_id: self.run.as_ref().map(|r| r.shared.run_id.clone()),
            created_at_ms: self.created_ms,
            owner: self.owner.clone(),
            commands: self.commands,
        }
    }

    fn conflict(&self, what: &str) -> LabError {
        let state = self.state();
        let detail = if self.starting {
            format!("cannot {what}: the session is starting")
        } else {
            format!("cannot {what} while the session is {}", state.as_str())
        };
        LabError::Conflict { state, detail }
    }
}

/// Totals of runs no longer held by a session (for `/metrics`).
#[derive(Default)]
pub struct Retired {
    /// Steps.
    pub steps: AtomicU64,
    /// Deadline misses.
    pub misses: AtomicU64,
    /// Telemetry drops.
    pub drops: AtomicU64,
}

/// Totals over all real-time runs, live and retired.
#[derive(Debug, Default, Clone, Copy)]
pub struct LoopTotals {
    /// Steps.
    pub steps: u64,
    /// Deadline misses.
    pub misses: u64,
    /// Telemetry drops.
    pub drops: u64,
}

/// How long a stop or delete waits for the loop to announce the end (the loop reads the
/// flag every period; this bounds a stalled host, not the normal case).
const END_WAIT: Duration = Duration::from_secs(2);

/// Which part of the configuration a `PUT` replaces.
#[allow(clippy::large_enum_variant)] // short-lived, moved once per request
pub enum Part {
    /// `params`.
    Params(pendulab_protocol::PendulumParams),
    /// `controller`.
    Controller(pendulab_protocol::ControllerSpec),
    /// `maneuver`.
    Maneuver(pendulab_protocol::Maneuver),
    /// `sensor`.
    Sensor(pendulab_protocol::SensorSpec),
    /// `loop`.
    Loop(pendulab_protocol::LoopSpec),
}

/// Every session of this server.
pub struct Sessions {
    table: Mutex<HashMap<String, Session>>,
    store: Arc<Store>,
    scheduler: Arc<Scheduler>,
    /// The rigs a device session claims and drives.
    devices: Arc<Devices>,
    max_sessions: usize,
    /// Sessions one owner (below admin) may hold at once.
    max_sessions_per_owner: usize,
    max_run_steps: u64,
    /// The stream-buffer budget every session's hub shares.
    stream_budget: Arc<crate::telemetry::StreamBudget>,
    retired: Retired,
    /// Bumped when a session is created or deleted (the zenoh link follows it).
    changes: tokio::sync::watch::Sender<u64>,
}

/// Checks a whole configuration and the run-length limit.
pub fn check_config(cfg: &RunConfig, max_run_steps: u64) -> Result<(), LabError> {
    cfg.validate()?;
    if rt::total_steps(cfg) > max_run_steps {
        let mut e = ValidationErrors::new();
        e.push(
            "maneuver.duration_s",
            format!(
                "must be at most {max_run_steps} periods of loop.ts (the server's max_run_steps)"
            ),
        );
        return Err(e.into());
    }
    Ok(())
}

/// The shortest wall-clock period a real-time session may ask for: a shard steps many
/// sessions, and one that asks for more than 10 kHz of wall time would only miss every
/// deadline and cost its neighbours theirs.
pub const MIN_WALL_PERIOD_S: f64 = 100e-6;

/// Checks the pacing factor, and the wall period `loop.ts / real_time_factor` it gives.
fn check_rtf(rtf: f64, ts: f64) -> Result<(), LabError> {
    let mut e = ValidationErrors::new();
    e.range(
        "real_time_factor",
        rtf,
        pendulab_protocol::validate::Bound::Incl(0.01),
        pendulab_protocol::validate::Bound::Incl(100.0),
    );
    if e.is_empty() && ts.is_finite() && ts / rtf < MIN_WALL_PERIOD_S {
        let rule = format!(
            "loop.ts / real_time_factor must be at least {} µs of wall time (is {:.3} µs)",
            MIN_WALL_PERIOD_S * 1e6,
            ts / rtf * 1e6
        );
        e.push("loop.ts", rule.clone());
        e.push("real_time_factor", rule);
    }
    e.into_result().map_err(LabError::from)
}

impl Sessions {
    /// An empty table, or the sessions an earlier process stored (all idle).
    pub fn new(
        store: Arc<Store>,
        scheduler: Arc<Scheduler>,
        devices: Arc<Devices>,
        max_sessions: usize,
        max_sessions_per_owner: usize,
        max_run_steps: u64,
        stream_budget: Arc<crate::telemetry::StreamBudget>,
    ) -> Self {
        let mut table = HashMap::new();
        match store.reader().and_then(|r| r.sessions()) {
            Ok(stored) => {
                let mut held_back = 0usize;
                // Oldest first; the limit holds at start too. Sessions beyond it stay in the
                // store, untouched, and come back under a larger --max-sessions.
                for s in stored {
                    if table.len() >= max_sessions {
                        held_back += 1;
                        continue;
                    }
                    let Some(plant) = PlantKind::parse(&s.plant) else {
                        continue;
                    };
                    // A rig session holds its device again, or stays in the store.
                    if let Some(device) = plant.device() {
                        if !devices.restore_claim(device, &s.id, &s.owner) {
                            tracing::warn!(session = %s.id, %device, "a stored device session's device is gone or taken; not restored (kept in the store)");
                            continue;
                        }
                    }
                    let hub = SessionHub::new(&s.id, stream_budget.clone());
                    let external = Arc::new(ExternalPort::new(&s.id));
                    external.set_zenoh_commands(s.commands.zenoh);
                    table.insert(
                        s.id.clone(),
                        Session {
                            hub,
                            external,
                            id: s.id,
                            created_ms: s.created_ms,
                            plant,
                            real_time_factor: s.real_time_factor,
                            config: s.config,
                            run: None,
                            starting: false,
                            owner: s.owner,
                            commands: s.commands,
                        },
                    );
                }
                if !table.is_empty() {
                    tracing::info!(sessions = table.len(), "sessions restored (idle)");
                }
                if held_back > 0 {
                    tracing::warn!(
                        held_back,
                        max_sessions,
                        "stored sessions beyond --max-sessions not restored (kept in the store)"
                    );
                }
            }
            Err(e) => tracing::error!(error = %e, "cannot restore sessions"),
        }
        Self {
            table: Mutex::new(table),
            store,
            scheduler,
            devices,
            max_sessions,
            max_sessions_per_owner,
            max_run_steps,
            stream_budget,
            retired: Retired::default(),
            changes: tokio::sync::watch::Sender::new(0),
        }
    }

    /// The stream-buffer budget (for `/metrics`).
    pub fn stream_budget(&self) -> &crate::telemetry::StreamBudget {
        &self.stream_budget
    }

    fn lock(&self) -> Result<MutexGuard<'_, HashMap<String, Session>>, LabError> {
        self.table
            .lock()
            .map_err(|_| LabError::Internal("session table poisoned".into()))
    }

    fn with<R>(
        &self,
        id: &str,
        f: impl FnOnce(&mut Session) -> Result<R, LabError>,
    ) -> Result<R, LabError> {
        let mut t = self.lock()?;
        let s = t.get_mut(id).ok_or_else(|| LabError::NotFound {
            what: "session",
            id: id.into(),
        })?;
        f(s)
    }

    fn persist(&self, s: &Session) {
        let msg = StoreMsg::SessionUpsert {
            id: s.id.clone(),
            created_ms: s.created_ms,
            plant: s.plant.stored_name(),
            real_time_factor: s.real_time_factor,
            config: Box::new(s.config.clone()),
            owner: s.owner.clone(),
            commands: s.commands,
        };
        if let Err(e) = self.store.try_send(msg) {
            tracing::warn!(session = %s.id, error = %e, "session not persisted");
        }
    }

    /// Whether `who` may `act` on session `id` (not found when there is none): the one
    /// check every adapter makes before it reads, changes or commands a session.
    pub fn authorize(&self, who: &Principal, id: &str, act: Act) -> Result<(), LabError> {
        self.with(id, |s| may(who, &s.owner, act))
    }

    /// Whether zenoh puts may command session `id` (its owner turned them on).
    pub fn zenoh_commands(&self, id: &str) -> Result<bool, LabError> {
        self.with(id, |s| Ok(s.commands.zenoh))
    }

    /// `POST /sessions`, owned by `who` (an operator or above).
    pub fn create(&self, req: CreateSession, who: &Principal) -> Result<SessionInfo, LabError> {
        who.require(Role::Operator)?;
        let plant = PlantKind::from_spec(req.plant.as_ref())?;
        let base = crate::body::preset_config(req.preset.as_deref())?;
        let config = RunConfig {
            params: req.params.unwrap_or(base.params),
            controller: req.controller.unwrap_or(base.controller),
            maneuver: req.maneuver.unwrap_or(base.maneuver),
            sensor: req.sensor.unwrap_or(base.sensor),
            loop_: req.loop_.unwrap_or(base.loop_),
            // The creation body's `plant` names the rig; a simulated truth apart from the
            // design is set by a PATCH of the configuration.
            plant: base.plant,
            actuator: req.actuator.unwrap_or(base.actuator),
            disturbance: req.disturbance.unwrap_or(base.disturbance),
        };
        let rtf = req.real_time_factor.unwrap_or(1.0);
        let mut errs = ValidationErrors::new();
        config.validate_into("", &mut errs);
        if let Err(LabError::Invalid(e)) = check_rtf(rtf, config.loop_.ts) {
            errs.errors.extend(e.errors);
        }
        errs.into_result()?;
        check_config(&config, self.max_run_steps)?;
        plant.check(&config, rtf)?;
        let id = uuid::Uuid::new_v4().to_string();
        if let Some(device) = plant.device() {
            self.devices.claim(device, &id, who)?;
        }
        let commands = req.commands.unwrap_or_default();
        let external = Arc::new(ExternalPort::new(&id));
        external.set_zenoh_commands(commands.zenoh);
        let session = Session {
            hub: SessionHub::new(&id, self.stream_budget.clone()),
            external,
            id,
            created_ms: now_ms(),
            plant,
            real_time_factor: rtf,
            config,
            run: None,
            starting: false,
            owner: who.name.clone(),
            commands,
        };
        let mut t = self.lock()?;
        let held = t.values().filter(|s| s.owner == who.name).count();
        let refusal = if t.len() >= self.max_sessions {
            Some(format!("at most {} sessions may exist", self.max_sessions))
        } else if who.role < Role::Admin && held >= self.max_sessions_per_owner {
            Some(format!(
                "{} already holds {held} sessions; at most {} per owner",
                who.name, self.max_sessions_per_owner
            ))
        } else {
            None
        };
        if let Some(why) = refusal {
            if let Some(device) = session.plant.device() {
                self.devices.release(device, &session.id);
            }
            return Err(LabError::Limit(why));
        }
        let info = session.info();
        self.persist(&session);
        tracing::info!(session = %session.id, "session created");
        t.insert(session.id.clone(), session);
        self.changes.send_modify(|n| *n += 1);
        Ok(info)
    }

    /// Follows creations and deletions: the value changes after each (see [`Sessions::ids`]).
    pub fn changes(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changes.subscribe()
    }

    /// The ids of every session.
    pub fn ids(&self) -> Vec<String> {
        self.table
            .lock()
            .map(|t| t.keys().cloned().collect())
            .unwrap_or_default()
    }

    /// `GET /sessions`, oldest first.
    pub fn list(&self) -> Result<Vec<SessionInfo>, LabError> {
        let t = self.lock()?;
        let mut v: Vec<_> = t.values().map(|s| s.info()).collect();
        v.sort_by(|a, b| a.created_at_ms.cmp(&b.created_at_ms).then(a.id.cmp(&b.id)));
        Ok(v)
    }

    /// `GET /sessions/{id}`.
    pub fn get(&self, id: &str) -> Result<SessionInfo, LabError> {
        self.with(id, |s| Ok(s.info()))
    }

    /// The session's current configuration.
    pub fn config(&self, id: &str) -> Result<RunConfig, LabError> {
        self.with(id, |s| Ok(s.config.clone()))
    }

    /// `DELETE /sessions/{id}`: a running session is stopped (zero torque) first, and its
    /// loop's end awaited; its runs stay in the store.
    pub async fn delete(&self, id: &str) -> Result<(), LabError> {
        let run = self.with(id, |s| {
            if s.starting {
                return Err(s.conflict("delete"));
            }
            Ok(s.run.clone().filter(|r| !r.state().is_terminal()))
        })?;
        if let Some(run) = run {
            run.shared.request_stop(false);
            if run.ended(END_WAIT).await.is_none() {
                return Err(LabError::Unavailable(
                    "the session's loop did not stop in time; it will stop".into(),
                ));
            }
        }
        let removed = self.lock()?.remove(id);
        let Some(s) = removed else {
            return Err(LabError::NotFound {
                what: "session",
                id: id.into(),
            });
        };
        self.retire(&s);
        if let Some(device) = s.plant.device() {
            self.devices.release(device, id);
        }
        s.hub.close(); // telemetry: ends the hub's task and its subscribers' streams
        s.external.close(); // external: ends its fan-out task and observation streams
        if let Err(e) = self
            .store
            .try_send(StoreMsg::SessionDelete { id: id.to_string() })
        {
            tracing::warn!(session = %id, error = %e, "session deletion not persisted");
        }
        self.changes.send_modify(|n| *n += 1);
        tracing::info!(session = %id, "session deleted");
        Ok(())
    }

    fn retire(&self, s: &Session) {
        if let Some(run) = &s.run {
            let st = &run.shared.stats;
            self.retired
                .steps
                .fetch_add(st.steps.load(Ordering::Relaxed), Ordering::Relaxed);
            self.retired
                .misses
                .fetch_add(st.misses.load(Ordering::Relaxed), Ordering::Relaxed);
            self.retired
                .drops
                .fetch_add(st.drops.load(Ordering::Relaxed), Ordering::Relaxed);
        }
    }

    /// `PUT /sessions/{id}/{part}`: validated in place of the current part; refused unless
    /// idle, except a maneuver change that only moves the final θ1 of a running or paused
    /// session, which reaches the loop as a new target and is recorded once the loop has
    /// taken it.
    pub async fn put(&self, id: &str, part: Part) -> Result<SessionInfo, LabError> {
        let committed = self.put_now(id, part)?;
        self.finish(id, committed).await
    }

    /// `PATCH /sessions/{id}`: an RFC 7396 merge patch over the session's configuration
    /// and pacing ([`SessionConfig`]), validated whole; the same state rules as
    /// [`Sessions::put`] (while running only the final θ1 may change). Nothing changes on
    /// error.
    pub async fn patch(&self, id: &str, patch: &[u8]) -> Result<SessionInfo, LabError> {
        let committed = self.patch_now(id, patch)?;
        self.finish(id, committed).await
    }

    /// Completes a change: a new target goes to the running loop (the table's lock is not
    /// held across the wait).
    async fn finish(&self, id: &str, committed: Committed) -> Result<SessionInfo, LabError> {
        match committed {
            Committed::Done(info) => Ok(info),
            Committed::Target { commands, config } => self.set_target(id, commands, *config).await,
        }
    }

    fn put_now(&self, id: &str, part: Part) -> Result<Committed, LabError> {
        let mut t = self.lock()?;
        let s = t.get_mut(id).ok_or_else(|| LabError::NotFound {
            what: "session",
            id: id.into(),
        })?;
        let mut cfg = s.config.clone();
        let what = match &part {
            Part::Params(_) => "change params",
            Part::Controller(_) => "change the controller",
            Part::Maneuver(_) => "change the maneuver",
            Part::Sensor(_) => "change the sensor",
            Part::Loop(_) => "change the loop",
        };
        match part {
            Part::Params(p) => cfg.params = p,
            Part::Controller(c) => cfg.controller = c,
            Part::Maneuver(m) => cfg.maneuver = m,
            Part::Sensor(x) => cfg.sensor = x,
            Part::Loop(l) => cfg.loop_ = l,
        }
        check_config(&cfg, self.max_run_steps)?;
        let rtf = s.real_time_factor;
        check_rtf(rtf, cfg.loop_.ts)?;
        s.plant.check(&cfg, rtf)?;
        self.commit(s, cfg, rtf, what)
    }

    fn patch_now(&self, id: &str, patch: &[u8]) -> Result<Committed, LabError> {
        let mut t = self.lock()?;
        let s = t.get_mut(id).ok_or_else(|| LabError::NotFound {
            what: "session",
            id: id.into(),
        })?;
        let current = SessionConfig::new(s.config.clone(), s.real_time_factor, s.commands);
        let next: SessionConfig = crate::body::decode_patch(&current, patch)?;
        let cfg = next.run_config();
        let mut errs = ValidationErrors::new();
        cfg.validate_into("", &mut errs);
        if let Err(LabError::Invalid(e)) = check_rtf(next.real_time_factor, cfg.loop_.ts) {
            errs.errors.extend(e.errors);
        }
        errs.into_result()?;
        check_config(&cfg, self.max_run_steps)?;
        s.plant.check(&cfg, next.real_time_factor)?;
        // Command transports are a permission, not loop configuration: they may change in
        // any state, and are put back if the rest of the patch is refused.
        let before = s.commands;
        s.commands = next.commands;
        let out = self.commit(s, cfg, next.real_time_factor, "change the configuration");
        match &out {
            Err(_) => s.commands = before,
            Ok(Committed::Done(_)) if before != s.commands => self.persist(s),
            Ok(_) => {}
        }
        s.external.set_zenoh_commands(s.commands.zenoh);
        out
    }

    /// Writes a checked configuration and pacing, or hands a running loop its new target.
    fn commit(
        &self,
        s: &mut Session,
        cfg: RunConfig,
        rtf: f64,
        what: &str,
    ) -> Result<Committed, LabError> {
        let state = s.state();
        if s.starting || !(state == SessionState::Idle || state.is_terminal()) {
            if rtf != s.real_time_factor {
                let mut c = s.conflict(what);
                if let LabError::Conflict { detail, .. } = &mut c {
                    detail.push_str("; real_time_factor may change only while not running");
                }
                return Err(c);
            }
            if s.starting || cfg == s.config {
                return if cfg == s.config && !s.starting {
                    Ok(Committed::Done(s.info()))
                } else {
                    Err(s.conflict(what))
                };
            }
            // Safe while running: the same controller, a new final reference only.
            let mut only_target = s.config.clone();
            only_target.maneuver.final_state = cfg.maneuver.final_state;
            if only_target == cfg {
                let Some(run) = s.run.clone() else {
                    return Err(s.conflict(what));
                };
                return Ok(Committed::Target {
                    commands: run.commands,
                    config: Box::new(cfg),
                });
            }
            let mut c = s.conflict(what);
            if let LabError::Conflict { detail, .. } = &mut c {
                detail.push_str(
                    "; while running only the maneuver's final θ1 may change (a new reference \
                     for the same controller)",
                );
            }
            return Err(c);
        }
        s.config = cfg;
        s.real_time_factor = rtf;
        self.persist(s);
        Ok(Committed::Done(s.info()))
    }

    /// Applies a new final reference to a running loop, then records it in the session.
    async fn set_target(
        &self,
        id: &str,
        commands: std::sync::mpsc::SyncSender<Command>,
        cfg: RunConfig,
    ) -> Result<SessionInfo, LabError> {
        let (reply, rx) = tokio::sync::oneshot::channel();
        let theta1_final = cfg.maneuver.final_state[0];
        commands
            .try_send(Command::SetTarget {
                theta1_final,
                reply,
            })
            .map_err(|_| LabError::Unavailable("the session's loop is busy or has ended".into()))?;
        match tokio::time::timeout(Duration::from_secs(2), rx).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => return Err(LabError::Control(e)),
            Ok(Err(_)) => {
                let state = self.get(id)?.state;
                return Err(LabError::Conflict {
                    state,
                    detail: "the run ended before the new target reached it".into(),
                });
            }
            Err(_) => {
                return Err(LabError::Unavailable(
                    "the loop did not answer in time".into(),
                ))
            }
        }
        self.with(id, |s| {
            s.config.maneuver.final_state = cfg.maneuver.final_state;
            self.persist(s);
            Ok(s.info())
        })
    }

    /// `POST .../start`: idle → running. Designs the controller on a blocking thread.
    pub async fn start(&self, id: &str, who: &Principal) -> Result<SessionInfo, LabError> {
        let (cfg, plant, rtf) = self.with(id, |s| {
            if s.starting || s.state() != SessionState::Idle {
                return Err(s.conflict("start"));
            }
            // Admission: a new run's samples would only add to what the recorder owes.
            self.store
                .backlog()
                .admits()
                .map_err(LabError::Unavailable)?;
            // A rig drives only for whoever holds its lease now (checked again here: it
            // may have ended since the session was made).
            if let Some(device) = s.plant.device() {
                self.devices.claim(device, id, who)?;
            }
            s.starting = true;
            Ok((s.config.clone(), s.plant.clone(), s.real_time_factor))
        })?;
        let built = {
            let cfg = cfg.clone();
            let max = self.max_run_steps;
            let plant = plant.clone();
            let devices = self.devices.clone();
            // Off the shard and the async workers: a rig's link is awaited and enabled here.
            tokio::task::spawn_blocking(move || {
                check_config(&cfg, max)?;
                plant.check(&cfg, rtf)?;
                let design = LoopDesign::try_from(&cfg).map_err(LabError::from)?;
                Ok::<_, LabError>((design, plant.build(&cfg, &devices)?))
            })
            .await
            .map_err(|e| LabError::Internal(format!("controller design task: {e}")))
            .and_then(|r| r)
        };
        let mut t = self.lock()?;
        let Some(s) = t.get_mut(id) else {
            return Err(LabError::NotFound {
                what: "session",
                id: id.into(),
            });
        };
        s.starting = false;
        let (design, plant_box) = built?;
        let store = self
            .store
            .handle()
            .map_err(|e| LabError::Unavailable(e.to_string()))?;
        let run_id = uuid::Uuid::new_v4().to_string();
        let wall = rt::wall_period(&cfg, rtf);
        let shared = Arc::new(RunShared::new(run_id.clone(), wall));
        let (tx, rx) = rt::command_channel();
        self.store
            .try_send(StoreMsg::RunStart {
                id: run_id.clone(),
                session_id: Some(id.to_string()),
                kind: RunKind::RealTime,
                plant: plant.as_str().to_string(),
                started_ms: now_ms(),
                config: Box::new(cfg.clone()),
            })
            .map_err(|e| LabError::Unavailable(e.to_string()))?;
        let external = design.external();
        let parts = JobParts {
            shared: shared.clone(),
            commands: rx,
            core: LoopCore::from_design(design),
            plant: plant_box,
            real_time_factor: rtf,
            store,
            catch_up: plant.catches_up(),
        };
        let job = Job::new(parts, &cfg, self.scheduler.clock().now())
            .with_telemetry(s.hub.attach(shared.clone(), wall)); // telemetry
        let job = match external {
            Some(timing) => job.with_external(s.external.begin_run(&timing, rtf)),
            None => {
                s.external.end_run();
                job
            }
        };
        self.scheduler
            .spawn(job)
            .map_err(|e| LabError::Unavailable(e.to_string()))?;
        if let Some(device) = plant.device() {
            self.devices.attach_run(device, shared.clone());
        }
        s.run = Some(RunHandle {
            shared,
            commands: tx,
        });
        tracing::info!(session = %id, run = %run_id, "session started");
        Ok(s.info())
    }

    /// `POST .../pause` and `.../resume`: the run's state moves at once; the loop takes it
    /// up at its next period. Never refused for traffic: there is no queue to fill.
    pub fn pause_resume(&self, id: &str, pause: bool) -> Result<SessionInfo, LabError> {
        self.with(id, |s| {
            let what = if pause { "pause" } else { "resume" };
            let Some(run) = s.run.clone() else {
                return Err(s.conflict(what));
            };
            if pause && s.plant.device().is_some() {
                // A held loop sends no commands: the rig's watchdog would trip and the
                // pendulum fall. A rig stops (or e-stops) instead.
                return Err(LabError::Conflict {
                    state: s.state(),
                    detail: "a device session cannot pause: a rig without commands trips its \
                         watchdog and drops the pendulum; stop or e-stop it"
                        .into(),
                });
            }
            let (from, to) = if pause {
                (SessionState::Running, SessionState::Paused)
            } else {
                (SessionState::Paused, SessionState::Running)
            };
            run.shared
                .transition(from, to)
                .map_err(|_| s.conflict(what))?;
            Ok(s.info())
        })
    }

    /// `POST .../stop` and e-stop: running | paused → stopped, torque zero at the loop's
    /// next period; waits for the loop to announce the end.
    async fn halt(&self, id: &str, estop: bool) -> Result<SessionInfo, LabError> {
        let what = if estop { "e-stop" } else { "stop" };
        let run = self.with(id, |s| {
            let Some(run) = s.run.clone() else {
                return Err(s.conflict(what));
            };
            if s.starting || run.state().is_terminal() {
                return Err(s.conflict(what));
            }
            run.shared.request_stop(estop);
            Ok(run)
        })?;
        if run.ended(END_WAIT).await.is_none() {
            tracing::warn!(session = %id, "the loop has not announced its end in time");
        }
        self.get(id)
    }

    /// The longest loop freeze the test hook takes (ms).
    pub const MAX_FREEZE_MS: u64 = 10_000;

    /// test hooks (the server's `--test-hooks` only): freezes the running loop of session
    /// `id` for `ms` milliseconds from its next period: it neither measures nor commands,
    /// as a stalled host would. A rig's watchdog then zeroes torque and faults; the loop,
    /// back, ends the run with the device's fault. Errors name `ms` or say the state.
    pub fn freeze(&self, id: &str, ms: u64) -> Result<SessionInfo, LabError> {
        if !(1..=Self::MAX_FREEZE_MS).contains(&ms) {
            return Err(LabError::invalid(
                "ms",
                format!("must satisfy 1 <= ms <= {}", Self::MAX_FREEZE_MS),
            ));
        }
        self.with(id, |s| {
            let Some(run) = s.run.clone() else {
                return Err(s.conflict("freeze"));
            };
            if s.starting || run.state().is_terminal() {
                return Err(s.conflict("freeze"));
            }
            run.shared.request_freeze(Duration::from_millis(ms));
            Ok(s.info())
        })
    }

    /// `POST .../stop`.
    pub async fn stop(&self, id: &str) -> Result<SessionInfo, LabError> {
        self.halt(id, false).await
    }

    /// `POST .../reset`: a finished, stopped or faulted (or idle) session back to idle.
    pub fn reset(&self, id: &str) -> Result<SessionInfo, LabError> {
        let mut t = self.lock()?;
        let s = t.get_mut(id).ok_or_else(|| LabError::NotFound {
            what: "session",
            id: id.into(),
        })?;
        let state = s.state();
        if s.starting || !(state == SessionState::Idle || state.is_terminal()) {
            return Err(s.conflict("reset"));
        }
        self.retire(s);
        s.run = None;
        s.external.end_run();
        Ok(s.info())
    }

    /// `GET .../state`.
    pub fn frame(&self, id: &str) -> Result<SessionFrame, LabError> {
        let (state, run) = self.with(id, |s| Ok((s.state(), s.run.clone())))?;
        let latest = run.and_then(|r| r.shared.latest());
        Ok(SessionFrame {
            v: SCHEMA_VERSION,
            state,
            k: latest.map(|l| l.k),
            t: latest.map(|l| l.t),
            x: latest.map(|l| l.x),
            x_hat: latest.map(|l| l.x_hat),
            y: latest.map(|l| l.y),
            r: latest.map(|l| l.r),
            u: latest.map(|l| l.u),
        })
    }

    /// `GET .../stats` (zeros before the first run).
    pub fn stats(&self, id: &str) -> Result<SessionStats, LabError> {
        let (run, external) = self.with(id, |s| Ok((s.run.clone(), s.external.clone())))?;
        let mut stats = run
            .map(|r| r.shared.stats.snapshot())
            .unwrap_or(SessionStats {
                v: SCHEMA_VERSION,
                ..SessionStats::default()
            });
        stats.external = external.stats();
        Ok(stats)
    }

    /// Sessions per state, for `/metrics`.
    pub fn by_state(&self) -> Vec<(SessionState, usize)> {
        let Ok(t) = self.table.lock() else {
            return Vec::new();
        };
        SessionState::ALL
            .iter()
            .map(|st| (*st, t.values().filter(|s| s.state() == *st).count()))
            .collect()
    }

    /// Totals over live and retired runs, for `/metrics`.
    pub fn totals(&self) -> LoopTotals {
        let mut tot = LoopTotals {
            steps: self.retired.steps.load(Ordering::Relaxed),
            misses: self.retired.misses.load(Ordering::Relaxed),
            drops: self.retired.drops.load(Ordering::Relaxed),
        };
        if let Ok(t) = self.table.lock() {
            for run in t.values().filter_map(|s| s.run.as_ref().map(|r| &r.shared)) {
                tot.steps += run.stats.steps.load(Ordering::Relaxed);
                tot.misses += run.stats.misses.load(Ordering::Relaxed);
                tot.drops += run.stats.drops.load(Ordering::Relaxed);
            }
        }
        tot
    }
}

impl Sessions {
    /// The RMS over the last second of each component of the design model's one-step
    /// prediction error ([`crate::residual`]), of every session whose current or last
    /// run has one, by session id.
    pub fn residuals(&self) -> Vec<(String, [f64; 4])> {
        let mut v: Vec<(String, [f64; 4])> = match self.table.lock() {
            Ok(t) => t
                .values()
                .filter_map(|s| {
                    let rms = s.run.as_ref()?.shared.residual.rms()?;
                    Some((s.id.clone(), rms))
                })
                .collect(),
            Err(_) => Vec::new(),
        };
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

// telemetry: the hub of each session and the commands the stream accepts.
impl Sessions {
    /// The telemetry hub of a session.
    pub fn hub(&self, id: &str) -> Option<Arc<SessionHub>> {
        self.table.lock().ok()?.get(id).map(|s| s.hub.clone())
    }

    /// Emergency stop: zero torque at the loop's next period, the run ends as stopped with
    /// reason "e-stop"; waits (bounded) for the loop to announce it.
    pub async fn estop(&self, id: &str) -> Result<SessionInfo, LabError> {
        self.halt(id, true).await
    }

    /// A new final reference θ1 (rad): reaches a running loop like a `PUT .../maneuver`
    /// that changes only the final θ1 (the `SetTarget` command); an idle session keeps it
    /// for its next run.
    pub async fn set_reference(&self, id: &str, theta1: f64) -> Result<SessionInfo, LabError> {
        let mut m = self.config(id)?.maneuver;
        m.final_state[0] = theta1;
        self.put(id, Part::Maneuver(m)).await
    }

    /// An external controller's torque `u` (N·m) for step `k` of the session's run (the
    /// WebSocket `{"type":"torque"}` message, zenoh `cmd/torque`). Never waits for the
    /// loop. `Ok` says what became of it (only [`TorqueOutcome::Accepted`] is applied;
    /// late, stale and duplicate torques are counted in the stats and ignored). Errors:
    /// 404 for an unknown session, 409 when the session is not running an external
    /// controller, 422 for a non-finite torque.
    pub fn external_torque(&self, id: &str, k: u64, u: f64) -> Result<TorqueOutcome, LabError> {
        self.external_port(id)?
            .torque(k, u)
            .map_err(|e| self.external_error(id, e))
    }

    /// external: the session's external-controller port, for a transport that sends many
    /// torques (saves the table lookup per message): [`ExternalPort::torque`],
    /// [`ExternalPort::subscribe`].
    pub fn external_port(&self, id: &str) -> Result<Arc<ExternalPort>, LabError> {
        self.with(id, |s| Ok(s.external.clone()))
    }

    /// external: every observation of the session's external runs from now on, as frames
    /// a stream client encodes (`ObservationFrame::to_json`: `{"v":1,"type":"observation",…}`);
    /// a queue of `queue` frames (a full queue loses observations, counted). The stream
    /// ends (`recv` → `None`) when the session is deleted.
    pub fn observations(
        &self,
        id: &str,
        queue: usize,
    ) -> Result<tokio::sync::mpsc::Receiver<crate::external::ObservationFrame>, LabError> {
        Ok(self.external_port(id)?.subscribe(queue))
    }

    /// external: each session's current or last external run's stats, for `/metrics`.
    pub fn external_stats(&self) -> Vec<(String, pendulab_protocol::external::ExternalStats)> {
        let ports: Vec<_> = self
            .table
            .lock()
            .map(|t| {
                t.values()
                    .map(|s| (s.id.clone(), s.external.clone()))
                    .collect()
            })
            .unwrap_or_default();
        let mut v: Vec<_> = ports
            .into_iter()
            .filter_map(|(id, p)| p.stats().map(|st| (id, st)))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// An [`ExternalError`] as the API's problem.
    pub fn external_error(&self, id: &str, e: ExternalError) -> LabError {
        match e {
            ExternalError::NotFound(id) => LabError::NotFound {
                what: "session",
                id,
            },
            ExternalError::NotExternal(_) => {
                let (kind, state) = self
                    .with(id, |s| Ok((s.config.controller.kind(), s.state())))
                    .unwrap_or(("unknown", SessionState::Idle));
                LabError::Conflict {
                    state,
                    detail: format!("{e} (controller: {kind}, state: {})", state.as_str()),
                }
            }
            ExternalError::NonFinite => {
                let mut v = ValidationErrors::new();
                v.push("u", "must be a finite number");
                v.into()
            }
        }
    }

    /// Closes every hub and waits (bounded) for their tasks: at server shutdown, after
    /// the loops have stopped.
    pub async fn close_telemetry(&self) {
        let hubs: Vec<_> = self
            .table
            .lock()
            .map(|t| t.values().map(|s| s.hub.clone()).collect())
            .unwrap_or_default();
        for h in hubs {
            h.shutdown().await;
        }
    }
}

/// What a change did under the table's lock, or still has to do with the loop.
#[allow(clippy::large_enum_variant)] // short-lived, moved once per request
enum Committed {
    /// Changed (or unchanged) in the session.
    Done(SessionInfo),
    /// A new target for the running loop; [`Sessions::finish`] completes it.
    Target {
        /// The loop's command channel.
        commands: std::sync::mpsc::SyncSender<Command>,
        /// The configuration with the new final reference.
        config: Box<RunConfig>,
    },
}

#[cfg(test)]
mod tests;
