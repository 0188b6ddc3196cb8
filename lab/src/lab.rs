//! The [`Lab`] facade: what every adapter (HTTP, zenoh, a test) holds. It owns the run
//! store, the real-time scheduler and the sessions, and runs batch simulations and analyses
//! on blocking threads, never on the async workers or the shards.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pendulab_control::closed_loop::{simulate, LoopCore};
use pendulab_protocol::presets::{Preset, PresetList};
use pendulab_protocol::session::{
    AnalysisRequest, RunInfo, RunList, SimulateRequest, SimulateResponse,
};
use pendulab_protocol::{Analysis, RunConfig, RunSummary, Sample, SessionState, SCHEMA_VERSION};
use tokio::sync::Semaphore;

use crate::body::preset_config;
use crate::device::LinkOptions;
use crate::devices::Devices;
use crate::error::LabError;
use crate::ids::{self, IdKind};
use crate::plant::PlantKind;
use crate::session::{check_config, Sessions};
use crate::shard::Scheduler;
use crate::store::{now_ms, PrefixTable, Reader, RunKind, Store, StoreError, StoreMsg};
use crate::studies::Studies;
use crate::tokens::Tokens;

/// How often, and how many times, an identification asks whether its run is wholly in
/// the store.
const RECORDED_POLL: std::time::Duration = std::time::Duration::from_millis(50);
const RECORDED_TRIES: u32 = 100;

/// Samples per recorder batch of a batch run.
const BATCH_SAMPLES: usize = 2_000;
/// How long a batch run waits for the store to confirm it.
const CONFIRM_WAIT: Duration = Duration::from_secs(60);

/// What the lab needs to open.
#[derive(Debug, Clone)]
pub struct LabConfig {
    /// Where the run store lives (created if missing).
    pub data_dir: PathBuf,
    /// Sample batches the recorder's queue holds.
    pub recorder_queue_batches: usize,
    /// Real-time shard threads.
    pub shards: usize,
    /// How long before a deadline a shard stops sleeping and spins.
    pub spin_margin: Duration,
    /// What the shards ask the OS for: SCHED_FIFO, locked memory, pinning.
    pub rt: crate::rt::RtOptions,
    /// Sessions that may exist at once.
    pub max_sessions: usize,
    /// Sessions one owner below admin may hold at once.
    pub max_sessions_per_owner: usize,
    /// Longest run, in periods.
    pub max_run_steps: u64,
    /// Devices that may be registered at once.
    pub max_devices: usize,
    /// The design-study pool and queue.
    pub studies: crate::studies::StudyOptions,
    /// Ceiling of samples owed to the recorder, in bytes (see [`crate::store::Backlog`]).
    pub recorder_backlog_bytes: u64,
    /// Bytes one stream subscriber may have queued.
    pub stream_buffer_bytes: usize,
    /// Bytes all stream subscribers may have queued together.
    pub stream_budget_bytes: usize,
}

impl Default for LabConfig {
    /// The server's defaults, in `./pendulab-data`.
    fn default() -> Self {
        LabConfig {
            data_dir: PathBuf::from("./pendulab-data"),
            recorder_queue_batches: 16_384,
            shards: 1,
            spin_margin: Duration::from_micros(150),
            // In-process labs (tests, tools) ask for nothing; the server's config asks for
            // SCHED_FIFO and mlockall by default.
            rt: crate::rt::RtOptions::default(),
            max_sessions: 256,
            max_sessions_per_owner: 16,
            max_run_steps: 5_000_000,
            max_devices: crate::devices::DEFAULT_MAX_DEVICES,
            recorder_backlog_bytes: crate::store::DEFAULT_BACKLOG_BYTES,
            stream_buffer_bytes: 1 << 20,
            stream_budget_bytes: 64 << 20,
            studies: Default::default(),
        }
    }
}

/// The lab: sessions, runs and the store, with no transport.
pub struct Lab {
    /// The sessions.
    pub sessions: Arc<Sessions>,
    /// The hardware rigs sessions may drive.
    pub devices: Arc<Devices>,
    /// The API tokens.
    pub tokens: Arc<Tokens>,
    /// Design studies: their queue, worker pool, stored points.
    pub studies: Arc<Studies>,
    /// Identification jobs on recorded runs.
    pub identify: Arc<crate::identify::IdentifyJobs>,
    store: Arc<Store>,
    scheduler: Arc<Scheduler>,
    /// What the OS granted the real-time loop at start.
    rt_status: pendulab_protocol::health::RtStatus,
    max_run_steps: u64,
    /// Batch runs in flight at most (one per core): the blocking pool is not a CPU limit.
    batch_permits: Arc<Semaphore>,
    /// Batch runs and their steps since start (for `/metrics`).
    batch_runs: std::sync::atomic::AtomicU64,
    batch_steps: std::sync::atomic::AtomicU64,
    /// Ends rig leases whose time is up; stopped by [`Lab::shutdown`] or drop.
    leases: LeaseWatch,
    /// Exports streaming at once at most: each holds a page and a channel of chunks.
    export_permits: Arc<Semaphore>,
}

/// Samples per page an export reads from the store.
pub const EXPORT_PAGE: usize = 4096;
/// Encoded pages an export may have in flight to a slow client.
pub const EXPORT_QUEUE: usize = 4;
/// Exports that stream at once; one more is refused with 503 (and `Retry-After`): a
/// queued request would hold its connection for as long as the running ones take.
pub const EXPORTS_AT_ONCE: usize = 2;
/// An export whose client takes no page for this long is abandoned, so a client that
/// stops reading cannot hold one of the [`EXPORTS_AT_ONCE`] slots forever. A page is at
/// most ~2 MB (MCAP), so only a client slower than ~70 kB/s is cut off.
pub const EXPORT_STALL: std::time::Duration = std::time::Duration::from_secs(30);

/// An export's bytes, chunk by chunk; an `Err` ends it (the client sees a cut stream).
pub type ExportStream = tokio::sync::mpsc::Receiver<Result<Vec<u8>, String>>;

/// How often leases are checked: a run outlives its lease by at most this.
pub const LEASE_CHECK: Duration = Duration::from_millis(200);

/// The thread that ends leases on time (and stops the runs they covered).
struct LeaseWatch {
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

impl LeaseWatch {
    fn start(devices: Arc<Devices>) -> Result<LeaseWatch, LabError> {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("pendulab-leases".into())
            .spawn(move || {
                while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                    devices.expire_leases(now_ms());
                    std::thread::park_timeout(LEASE_CHECK);
                }
            })
            .map_err(|e| LabError::Unavailable(format!("lease thread: {e}")))?;
        Ok(LeaseWatch {
            stop,
            thread: Mutex::new(Some(thread)),
        })
    }

    /// Tells the thread to end (without waiting for it: drop joins).
    fn signal(&self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Ok(t) = self.thread.lock() {
            if let Some(h) = t.as_ref() {
                h.thread().unpark();
            }
        }
    }
}

impl Drop for LeaseWatch {
    fn drop(&mut self) {
        self.signal();
        let handle = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(h) = handle {
            if h.join().is_err() {
                tracing::error!("the lease thread panicked");
            }
        }
    }
}

impl Lab {
    /// What the recorder owes, against its bounds.
    pub fn recorder_backlog(&self) -> &crate::store::Backlog {
        self.store.backlog()
    }

    /// Opens the store (restoring stored sessions, idle) and starts the shards. Blocking:
    /// call it from a blocking thread.
    pub fn open(cfg: &LabConfig) -> Result<Lab, LabError> {
        let store = Arc::new(
            Store::open_with(
                &cfg.data_dir,
                cfg.recorder_queue_batches,
                crate::store::Backlog::with_ceiling(cfg.recorder_backlog_bytes),
            )
            .map_err(|e| LabError::Unavailable(format!("run store: {e}")))?,
        );
        let mlock = cfg.rt.lock_memory.then(crate::rt::lock_memory);
        let scheduler = Arc::new(
            Scheduler::start(
                cfg.shards,
                cfg.spin_margin,
                &cfg.rt,
                Arc::new(crate::clock::MonotonicClock),
            )
            .map_err(|e| LabError::Unavailable(e.to_string()))?,
        );
        let rt_status = crate::rt::summarize(&cfg.rt, scheduler.granted(), mlock);
        let devices = Arc::new(Devices::with_store(
            LinkOptions::default(),
            store.clone(),
            cfg.max_devices,
        ));
        let sessions = Arc::new(Sessions::new(
            store.clone(),
            scheduler.clone(),
            devices.clone(),
            cfg.max_sessions,
            cfg.max_sessions_per_owner,
            cfg.max_run_steps,
            crate::telemetry::StreamBudget::new(cfg.stream_buffer_bytes, cfg.stream_budget_bytes),
        ));
        let tokens = Arc::new(Tokens::open(store.path())?);
        let studies = Arc::new(Studies::open(store.path(), &cfg.studies)?);
        let leases = LeaseWatch::start(devices.clone())?;
        Ok(Lab {
            leases,
            export_permits: Arc::new(Semaphore::new(EXPORTS_AT_ONCE)),
            sessions,
            devices,
            tokens,
            studies,
            identify: Default::default(),
            store,
            scheduler,
            rt_status,
            max_run_steps: cfg.max_run_steps,
            // One per core of the process, not per shard and not per CPU left to the
            // rest: fewer shards than cores, pinned or not, is a real-time choice (issue
            // 12) that should not halve batch throughput.
            batch_permits: Arc::new(Semaphore::new(
                crate::rt::process_cpus().len().max(1).max(cfg.shards),
            )),
            batch_runs: Default::default(),
            batch_steps: Default::default(),
        })
    }

    /// The run store's database file.
    pub fn db_path(&self) -> PathBuf {
        self.store.path().to_path_buf()
    }

    /// What the OS granted the real-time loop at start (SCHED_FIFO, mlockall, pinning).
    pub fn rt_status(&self) -> &pendulab_protocol::health::RtStatus {
        &self.rt_status
    }

    /// Jobs per shard.
    pub fn shard_loads(&self) -> Vec<usize> {
        self.scheduler.loads()
    }

    /// Batch runs and their steps since start.
    pub fn batch_totals(&self) -> (u64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        (
            self.batch_runs.load(Relaxed),
            self.batch_steps.load(Relaxed),
        )
    }

    /// Stops every running session with zero torque (runs finalized as stopped), lets the
    /// recorder commit, closes the store, then ends every telemetry hub.
    pub async fn shutdown(&self) {
        self.leases.signal();
        let (scheduler, store) = (self.scheduler.clone(), self.store.clone());
        let studies = self.studies.clone();
        let identify = self.identify.clone();
        if let Err(e) = tokio::task::spawn_blocking(move || {
            identify.shutdown();
            studies.shutdown();
            scheduler.shutdown();
            store.close();
        })
        .await
        {
            tracing::error!(error = %e, "shutting the loops and the store down failed");
        }
        self.sessions.close_telemetry().await;
    }

    /// The linear analysis of a session's configuration.
    pub async fn session_analysis(&self, id: &str) -> Result<Analysis, LabError> {
        let cfg = self.sessions.config(id)?;
        check_config(&cfg, u64::MAX)?;
        analyze(cfg, None).await
    }

    /// The linear analysis of a configuration, at its own or a given θ1.
    pub async fn analysis(&self, req: AnalysisRequest) -> Result<Analysis, LabError> {
        check_config(&req.config, u64::MAX)?;
        if let Some(t) = req.theta1 {
            let mut e = pendulab_protocol::ValidationErrors::new();
            e.angle("theta1", t);
            e.into_result()?;
        }
        analyze(req.config, req.theta1).await
    }

    /// One batch run, as fast as possible, recorded like any other run.
    pub async fn simulate(&self, req: SimulateRequest) -> Result<SimulateResponse, LabError> {
        let (cfg, session_id) = match (req.session, req.preset, req.config) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
                return Err(LabError::invalid(
                    "session",
                    "give either session or a preset and config, not both",
                ))
            }
            (Some(id), None, None) => (self.sessions.config(&id)?, Some(id)),
            (None, _, Some(cfg)) => {
                // Named as it sits in the request: `config.params.m1`.
                let mut e = pendulab_protocol::ValidationErrors::new();
                pendulab_protocol::Validate::validate_into(&cfg, "config", &mut e);
                e.into_result()?;
                (cfg, None)
            }
            (None, preset, None) => (preset_config(preset.as_deref())?, None),
        };
        check_config(&cfg, self.max_run_steps)?;
        let _permit = self
            .batch_permits
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| LabError::Unavailable("shutting down".into()))?;
        let store = self.store.clone();
        let (run_id, summary, ack) = tokio::task::spawn_blocking(move || {
            let _wide = crate::rt::widen_current_thread();
            batch(&store, cfg, session_id)
        })
        .await
        .map_err(|e| LabError::Internal(format!("batch task: {e}")))??;
        match tokio::time::timeout(CONFIRM_WAIT, ack).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => return Err(LabError::Internal(format!("recording the run: {e}"))),
            Ok(Err(_)) | Err(_) => {
                return Err(LabError::Internal(
                    "the run store did not confirm the run".into(),
                ))
            }
        }
        use std::sync::atomic::Ordering::Relaxed;
        self.batch_runs.fetch_add(1, Relaxed);
        self.batch_steps.fetch_add(summary.steps, Relaxed);
        Ok(SimulateResponse {
            v: SCHEMA_VERSION,
            run_id,
            summary,
        })
    }

    /// A page of recorded runs, newest first, of one session or all.
    pub async fn runs(
        &self,
        session: Option<String>,
        limit: u64,
        offset: u64,
    ) -> Result<RunList, LabError> {
        self.read(move |r| r.list_runs(session.as_deref(), limit, offset))
            .await
    }

    /// The full id that `text` shortens, when it is a prefix of exactly one `kind`'s id
    /// ([`crate::ids`]); `None` when it is not a prefix or names nothing, so the exact
    /// lookup answers as it would; a conflict naming the candidates when it names several.
    pub async fn resolve_id(&self, kind: IdKind, text: &str) -> Result<Option<String>, LabError> {
        if !ids::is_prefix(text) {
            return Ok(None);
        }
        let limit = ids::MAX_CANDIDATES + 1;
        let candidates = match kind {
            IdKind::Session => self.sessions.ids(),
            IdKind::Device => self.devices.list()?.into_iter().map(|d| d.id).collect(),
            IdKind::Run | IdKind::Study => {
                let table = match kind {
                    IdKind::Run => PrefixTable::Runs,
                    _ => PrefixTable::Studies,
                };
                let prefix = text.to_string();
                self.read(move |r| r.ids_with_prefix(table, &prefix, limit))
                    .await?
            }
        };
        ids::pick(kind, text, candidates)
    }

    /// One recorded run.
    pub async fn run(&self, id: &str) -> Result<RunInfo, LabError> {
        let key = id.to_string();
        self.read(move |r| r.run(&key))
            .await?
            .ok_or_else(|| LabError::NotFound {
                what: "run",
                id: id.into(),
            })
    }

    /// Starts identifying a recorded run against its design model (`params`); `wait`:
    /// returns once the fit has ended. A run still recording is a conflict; options out of
    /// range or a run shorter than a fit needs are refused before any job starts.
    pub async fn identify_run(
        &self,
        id: &str,
        options: pendulab_protocol::identify::IdentifyOptions,
        wait: bool,
    ) -> Result<pendulab_protocol::identify::IdentifyJob, LabError> {
        if let Err(e) = options.validate() {
            let (field, rule) = e.split_once(": ").unwrap_or(("options", e.as_str()));
            return Err(LabError::invalid(field, rule));
        }
        let run = self.run(id).await?;
        if matches!(run.state, SessionState::Running | SessionState::Paused) {
            return Err(LabError::Conflict {
                state: run.state,
                detail: format!(
                    "run {} is still recording: identify it once it has ended",
                    run.id
                ),
            });
        }
        // The recorder writes a run's last samples after the run has ended: wait (bounded)
        // until all that the run made is in the store, so a fit never sees half a run.
        let mut tries = 0;
        let (run, samples) = loop {
            let (run, samples) = self.run_samples(&run.id).await?;
            let made = run.summary.as_ref().map(|s| s.steps);
            let whole =
                run.ended_at_ms.is_some() && made.is_some_and(|n| samples.len() as u64 >= n);
            if whole {
                break (run, samples);
            }
            tries += 1;
            if tries > RECORDED_TRIES {
                return Err(LabError::Conflict {
                    state: run.state,
                    detail: format!(
                        "run {} is still being written to the store: identify it in a moment",
                        run.id
                    ),
                });
            }
            tokio::time::sleep(RECORDED_POLL).await;
        };
        let span = match (samples.first(), samples.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        };
        let need = pendulab_control::identify::MIN_USABLE_S + 2.0 * options.half_window_s;
        if span < need {
            // A run the envelope ended early says so: its length is not the maneuver's.
            let ended = match &run.reason {
                Some(why) => format!(" (it ended after {} steps: {why})", samples.len()),
                None => String::new(),
            };
            return Err(LabError::invalid(
                "run",
                format!(
                    "too short to identify: {span:.3} s recorded, at least {need:.3} s needed{ended}"
                ),
            ));
        }
        let cols = crate::identify::columns_of(&samples);
        let key = run.id.clone();
        let torque2 = self.read(move |r| r.torque2(&key)).await?;
        let jobs = self.identify.clone();
        let prior = run.config.params;
        let run_id = run.id.clone();
        tokio::task::spawn_blocking(move || {
            let job = jobs.start(&run_id, prior, cols, torque2, options)?;
            if wait {
                jobs.wait(&job.id)
            } else {
                Ok(job)
            }
        })
        .await
        .map_err(|e| LabError::Internal(format!("identify task: {e}")))?
    }

    /// Imports a trajectory recorded elsewhere (pendulab's CSV export or RealAIGym's layout,
    /// [`pendulab_protocol::trajectory`]) as a finished run, filed under `session` (which
    /// `who` must be allowed to drive; its design model becomes the run's) or under none
    /// (Table 1's). A malformed file is refused naming its line and column, and nothing is
    /// stored; a stored run is wholly there (one transaction).
    pub async fn import_run(
        &self,
        text: String,
        session: Option<String>,
        who: &crate::access::Principal,
    ) -> Result<RunInfo, LabError> {
        let config = match &session {
            Some(id) => {
                self.sessions
                    .authorize(who, id, crate::access::Act::Drive)?;
                self.sessions.config(id)?
            }
            None => RunConfig::default(),
        };
        let id = uuid::Uuid::new_v4().to_string();
        let store = self.store.clone();
        let run_id = id.clone();
        let ack = tokio::task::spawn_blocking(move || {
            let rec = pendulab_protocol::trajectory::parse_csv(&text)
                .map_err(|e| LabError::invalid("csv", e.to_string()))?;
            let run = crate::import::run_of(&rec, run_id, session, config, crate::store::now_ms());
            let (ack, rx) = tokio::sync::oneshot::channel();
            store
                .send_blocking(StoreMsg::Import {
                    run: Box::new(run),
                    ack,
                })
                .map_err(|e| LabError::Unavailable(e.to_string()))?;
            Ok::<_, LabError>(rx)
        })
        .await
        .map_err(|e| LabError::Internal(format!("import task: {e}")))??;
        match tokio::time::timeout(CONFIRM_WAIT, ack).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => return Err(LabError::Internal(format!("storing the import: {e}"))),
            Ok(Err(_)) | Err(_) => {
                return Err(LabError::Internal(
                    "the run store did not confirm the import".into(),
                ))
            }
        }
        self.run(&id).await
    }

    /// A recorded run and all its samples.
    pub async fn run_samples(&self, id: &str) -> Result<(RunInfo, Vec<Sample>), LabError> {
        let key = id.to_string();
        self.read(move |r| {
            let Some(run) = r.run(&key)? else {
                return Ok(None);
            };
            Ok(Some((run, r.samples(&key)?)))
        })
        .await?
        .ok_or_else(|| LabError::NotFound {
            what: "run",
            id: id.into(),
        })
    }

    /// A recorded run and its samples encoded as `format`, streamed: one page of
    /// [`EXPORT_PAGE`] samples is read, encoded and queued at a time ([`EXPORT_QUEUE`] in
    /// flight), so memory does not grow with the run; a client that goes away ends it.
    pub async fn export(
        &self,
        id: &str,
        format: crate::export::Format,
    ) -> Result<(RunInfo, ExportStream), LabError> {
        let run = self.run(id).await?;
        let permit = self
            .export_permits
            .clone()
            .try_acquire_owned()
            .map_err(|_| {
                LabError::Unavailable(format!(
                    "{EXPORTS_AT_ONCE} exports are streaming already; retry when one ends"
                ))
            })?;
        let (tx, rx) = tokio::sync::mpsc::channel(EXPORT_QUEUE);
        let (store, info) = (self.store.clone(), run.clone());
        let rt = tokio::runtime::Handle::current();
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            // False once the client went away or took nothing for EXPORT_STALL.
            let send = |chunk| match rt.block_on(tx.send_timeout(chunk, EXPORT_STALL)) {
                Ok(()) => true,
                Err(tokio::sync::mpsc::error::SendTimeoutError::Timeout(_)) => {
                    tracing::warn!(run = %info.id, "export abandoned: the client stopped reading");
                    false
                }
                Err(tokio::sync::mpsc::error::SendTimeoutError::Closed(_)) => false,
            };
            let fail = |e: String| {
                tracing::warn!(run = %info.id, error = %e, "export failed");
                // The client may be gone already.
                let _ = send(Err(e));
            };
            let reader = match store.reader() {
                Ok(r) => r,
                Err(e) => return fail(e.to_string()),
            };
            let torque2 = match reader.torque2(&info.id) {
                Ok(t) => t,
                Err(e) => return fail(e.to_string()),
            };
            let mut enc = crate::export::Encoder::new(&info, format).with_torque2(torque2);
            match enc.begin() {
                Ok(b) => {
                    if !send(Ok(b)) {
                        return;
                    }
                }
                Err(e) => return fail(e.to_string()),
            }
            let mut from = 0u64;
            loop {
                let page = match reader.samples_from(&info.id, from, EXPORT_PAGE) {
                    Ok(p) => p,
                    Err(e) => return fail(e.to_string()),
                };
                let Some(last) = page.last() else { break };
                from = last.k + 1;
                match enc.page(&page) {
                    Ok(b) => {
                        if !send(Ok(b)) {
                            return;
                        }
                    }
                    Err(e) => return fail(e.to_string()),
                }
                if page.len() < EXPORT_PAGE {
                    break;
                }
            }
            match enc.end() {
                Ok(b) => {
                    let _ = send(Ok(b));
                }
                Err(e) => fail(e.to_string()),
            }
        });
        Ok((run, rx))
    }

    /// Accepts a design study (202 in HTTP terms): validated, stored, queued.
    pub async fn create_study(
        &self,
        req: pendulab_protocol::study::StudyRequest,
        who: &crate::access::Principal,
    ) -> Result<pendulab_protocol::study::StudyInfo, LabError> {
        let (studies, who) = (self.studies.clone(), who.clone());
        blocking(move || studies.create(req, &who)).await
    }

    /// One study: progress, and its summary once ended.
    pub async fn study(&self, id: &str) -> Result<pendulab_protocol::study::StudyInfo, LabError> {
        let (studies, id) = (self.studies.clone(), id.to_string());
        blocking(move || studies.get(&id)).await
    }

    /// A page of studies, newest first.
    pub async fn study_list(
        &self,
        limit: u64,
        offset: u64,
    ) -> Result<pendulab_protocol::study::StudyList, LabError> {
        let studies = self.studies.clone();
        blocking(move || studies.list(limit, offset)).await
    }

    /// Cancels a study (its owner or an admin); its finished points stay.
    pub async fn cancel_study(
        &self,
        id: &str,
        who: &crate::access::Principal,
    ) -> Result<pendulab_protocol::study::StudyInfo, LabError> {
        let (studies, id, who) = (self.studies.clone(), id.to_string(), who.clone());
        blocking(move || studies.cancel(&id, &who)).await
    }

    /// A study's stored points as CSV or JSON, streamed a page at a time.
    pub async fn study_results(
        &self,
        id: &str,
        format: crate::studies::ResultFormat,
    ) -> Result<crate::studies::ResultStream, LabError> {
        let (studies, id) = (self.studies.clone(), id.to_string());
        let rt = tokio::runtime::Handle::current();
        blocking(move || {
            let _enter = rt.enter();
            studies.export(&id, format)
        })
        .await
    }

    async fn read<T: Send + 'static>(
        &self,
        f: impl FnOnce(Reader) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, LabError> {
        let store = self.store.clone();
        tokio::task::spawn_blocking(move || store.reader().and_then(f))
            .await
            .map_err(|e| LabError::Internal(format!("read task: {e}")))?
            .map_err(|e| LabError::Internal(e.to_string()))
    }
}

/// Every preset (`GET /api/v1/presets`).
pub fn presets() -> PresetList {
    PresetList {
        presets: pendulab_protocol::presets::all(),
    }
}

/// One preset by name, or not found.
pub fn preset(name: &str) -> Result<Preset, LabError> {
    pendulab_protocol::presets::preset(name).ok_or_else(|| LabError::NotFound {
        what: "preset",
        id: name.into(),
    })
}

/// Runs `f` on a blocking thread (SQLite calls), never on an async worker.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, LabError> + Send + 'static,
) -> Result<T, LabError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| LabError::Internal(format!("blocking task: {e}")))?
}

async fn analyze(cfg: RunConfig, theta1: Option<f64>) -> Result<Analysis, LabError> {
    tokio::task::spawn_blocking(move || pendulab_control::analysis::analyze(&cfg, theta1))
        .await
        .map_err(|e| LabError::Internal(format!("analysis task: {e}")))?
        .map_err(LabError::from)
}

type BatchResult = (
    String,
    RunSummary,
    tokio::sync::oneshot::Receiver<Result<(), String>>,
);

/// Hands a batch run's samples to the recorder, first waiting (this is a worker thread)
/// while the recorder owes more than a new run may start with: a batch run produces
/// samples far faster than 1 kHz and must not fill memory ahead of the writer.
fn send_batch(
    tx: &crate::store::StoreSender,
    run_id: &str,
    samples: Vec<Sample>,
) -> Result<(), StoreError> {
    let since = std::time::Instant::now();
    while tx.backlog().admits().is_err() && since.elapsed() < CONFIRM_WAIT {
        std::thread::sleep(Duration::from_millis(2));
    }
    let msg = tx.samples(run_id, samples);
    tx.send_blocking(msg)
}

/// One batch run on a worker thread: design check, record start, simulate with samples
/// streamed to the recorder (waiting for room: nothing is dropped), record the end.
fn batch(
    store: &Store,
    cfg: RunConfig,
    session_id: Option<String>,
) -> Result<BatchResult, LabError> {
    LoopCore::new(&cfg).map_err(LabError::from)?;
    let tx = store
        .handle()
        .map_err(|e| LabError::Unavailable(e.to_string()))?;
    let run_id = uuid::Uuid::new_v4().to_string();
    let closed = |_| LabError::Unavailable("the run store is closed".into());
    tx.send_blocking(StoreMsg::RunStart {
        id: run_id.clone(),
        session_id,
        kind: RunKind::Batch,
        plant: PlantKind::Simulated.as_str().into(),
        started_ms: now_ms(),
        config: Box::new(cfg.clone()),
    })
    .map_err(closed)?;
    let lost = Mutex::new(false);
    let mut buf = Vec::with_capacity(BATCH_SAMPLES);
    let result = simulate(&cfg, |s| {
        buf.push(*s);
        if buf.len() >= BATCH_SAMPLES {
            let samples = std::mem::replace(&mut buf, Vec::with_capacity(BATCH_SAMPLES));
            if send_batch(&tx, &run_id, samples).is_err() {
                if let Ok(mut l) = lost.lock() {
                    *l = true;
                }
            }
        }
    });
    if !buf.is_empty() {
        send_batch(&tx, &run_id, buf).map_err(closed)?;
    }
    if lost.lock().map(|l| *l).unwrap_or(true) {
        return Err(LabError::Unavailable(
            "the run store closed during the run".into(),
        ));
    }
    let summary = result.map_err(LabError::from)?;
    let state = if summary.diverged {
        SessionState::Faulted
    } else {
        SessionState::Finished
    };
    let reason = summary.divergence.clone();
    let (ack_tx, ack_rx) = tokio::sync::oneshot::channel();
    tx.send_blocking(StoreMsg::RunEnd {
        id: run_id.clone(),
        state,
        reason,
        ended_ms: now_ms(),
        summary: Box::new(summary.clone()),
        ack: Some(ack_tx),
    })
    .map_err(closed)?;
    Ok((run_id, summary, ack_rx))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::access::Principal;
    use pendulab_protocol::session::CreateSession;

    /// A recorder that owes more than a new run may start with refuses the start with a
    /// reason and changes nothing; once it has caught up the same start goes through.
    #[tokio::test(flavor = "multi_thread")]
    async fn a_recorder_behind_refuses_new_starts_until_it_catches_up() {
        let dir = std::env::temp_dir().join(format!("pendulab-admission-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = LabConfig {
            data_dir: dir.clone(),
            spin_margin: Duration::ZERO,
            ..LabConfig::default()
        };
        let lab = tokio::task::spawn_blocking(move || Lab::open(&cfg))
            .await
            .unwrap()
            .unwrap();
        let who = Principal::anonymous();
        let s = lab.sessions.create(CreateSession::default(), &who).unwrap();
        let owed = lab.recorder_backlog();
        let admit = owed.admit as usize;
        owed.add(admit);
        match lab.sessions.start(&s.id, &who).await {
            Err(LabError::Unavailable(why)) => {
                assert!(why.contains("the recorder is"), "{why}")
            }
            other => panic!("{other:?}"),
        }
        let info = lab.sessions.get(&s.id).unwrap();
        assert_eq!(
            info.state,
            SessionState::Idle,
            "a refused start changes nothing"
        );
        owed.sub(admit);
        let started = lab.sessions.start(&s.id, &who).await.unwrap();
        assert_eq!(started.state, SessionState::Running);
        lab.sessions.stop(&s.id).await.unwrap();
        lab.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    }
}
