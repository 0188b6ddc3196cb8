//! Design studies as a service: accepted, queued, run on the lab's own worker pool,
//! stored point by point, summarized, exported.
//!
//! - **Where points run.** A `rayon` pool of [`StudyOptions::threads`] threads named
//!   `pendulab-study-N`, started at low priority (SCHED_BATCH, nice 19) unless asked
//!   otherwise: never the async runtime's workers, never the real-time shards. One driver
//!   thread (`pendulab-studies`) takes studies from the queue one at a time, hands the pool
//!   a chunk of points, stores what came back in one transaction, publishes progress, and
//!   takes the next chunk.
//! - **Bounds.** One study runs at a time; at most [`StudyOptions::max_queued`] wait behind
//!   it (more is [`LabError::Limit`]); a study expands to at most
//!   [`pendulab_protocol::study::MAX_POINTS`] points (validation, naming `axes`). Points are
//!   produced from their index ([`Expansion::point`]), never all at once; exports read the
//!   store a page at a time.
//! - **Cancellation** is checked before every point: a cancelled study keeps (and
//!   summarizes) the points that finished, and the ones after are not started.
//! - **Determinism.** A point is [`pendulab_control::study::evaluate_point`] of its
//!   expansion, whichever thread runs it; its metrics are stored as REAL columns and read
//!   back bit for bit.
//! - **Crash.** A study that was queued or running when the process ended reads
//!   `cancelled` ("server exited") after a restart, with the points it had stored.

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use pendulab_control::study::{evaluate_point, summarize_study, Expansion};
use pendulab_protocol::access::Role;
use pendulab_protocol::study::{
    PointMetrics, PointResult, StudyBrief, StudyInfo, StudyList, StudyProgress, StudyRequest,
    StudyState, StudySummary, METRIC_COLUMNS,
};
use pendulab_protocol::{Validate as _, SCHEMA_VERSION};
use rayon::prelude::*;
use rusqlite::{params, Connection, OptionalExtension as _};

use crate::access::{may, Act, Principal};
use crate::error::LabError;
use crate::store::{now_ms, open_conn};

/// How the studies service runs.
#[derive(Debug, Clone)]
pub struct StudyOptions {
    /// Worker threads of the pool (0: one per core).
    pub threads: usize,
    /// Start the workers under SCHED_BATCH at nice 19, so the scheduler favours every
    /// other thread (the shards when they cannot have SCHED_FIFO, the async runtime).
    pub low_priority: bool,
    /// Studies that may wait behind the running one.
    pub max_queued: usize,
}

impl Default for StudyOptions {
    fn default() -> Self {
        StudyOptions {
            threads: 0,
            low_priority: true,
            max_queued: 4,
        }
    }
}

/// Points a page of an export reads.
pub const EXPORT_PAGE: usize = 1000;

/// A results export's bytes, chunk by chunk; an `Err` ends it.
pub type ResultStream = tokio::sync::mpsc::Receiver<Result<Vec<u8>, String>>;

/// Results export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResultFormat {
    /// [`pendulab_protocol::study::csv_header`] and one row per point.
    Csv,
    /// A JSON array of [`PointResult`], in index order.
    Json,
}

/// One accepted study while it is queued or running.
struct Job {
    id: String,
    seq: i64,
    owner: String,
    created_ms: i64,
    request: StudyRequest,
    expansion: Expansion,
    /// Points stored so far.
    done: AtomicU64,
    /// Asked to stop: checked before every point.
    cancel: AtomicBool,
    /// State, with when it started running (Unix ms, and the monotonic instant for rates).
    state: Mutex<(StudyState, Option<i64>, Option<Instant>)>,
    /// Its progress, for waiters and the study's WebSocket.
    watch: tokio::sync::watch::Sender<StudyProgress>,
}

impl Job {
    fn progress(&self) -> StudyProgress {
        let (state, _, started) =
            self.state
                .lock()
                .map(|g| *g)
                .unwrap_or((StudyState::Failed, None, None));
        let done = self.done.load(Ordering::Relaxed);
        let total = self.expansion.len();
        let rate = match started {
            Some(t) if done > 0 => done as f64 / t.elapsed().as_secs_f64().max(1e-9),
            _ => 0.0,
        };
        StudyProgress {
            v: SCHEMA_VERSION,
            id: self.id.clone(),
            state,
            done,
            total,
            points_per_s: rate,
            eta_s: (state == StudyState::Running && rate > 0.0)
                .then(|| (total - done.min(total)) as f64 / rate),
        }
    }

    fn info(&self) -> StudyInfo {
        let started = self.state.lock().ok().and_then(|g| g.1);
        StudyInfo {
            v: SCHEMA_VERSION,
            id: self.id.clone(),
            owner: self.owner.clone(),
            created_at_ms: self.created_ms,
            started_at_ms: started,
            ended_at_ms: None,
            progress: self.progress(),
            request: self.request.clone(),
            summary: None,
            error: None,
        }
    }
}

/// The queue and the studies in it or running.
#[derive(Default)]
struct Queue {
    waiting: VecDeque<Arc<Job>>,
    active: HashMap<String, Arc<Job>>,
    closed: bool,
}

/// What the service's threads share.
struct Shared {
    conn: Mutex<Connection>,
    queue: Mutex<Queue>,
    wake: Condvar,
    pool: rayon::ThreadPool,
    threads: usize,
    max_queued: usize,
    events: tokio::sync::broadcast::Sender<StudyProgress>,
}

/// The studies service (see the module doc).
pub struct Studies {
    shared: Arc<Shared>,
    db: std::path::PathBuf,
    driver: Mutex<Option<JoinHandle<()>>>,
}

fn internal(e: impl std::fmt::Display) -> LabError {
    LabError::Internal(format!("study store: {e}"))
}

fn not_found(id: &str) -> LabError {
    LabError::NotFound {
        what: "study",
        id: id.into(),
    }
}

/// Lowers the calling thread to SCHED_BATCH at nice 19 (no privilege needed).
#[cfg(unix)]
fn lower_priority() -> Result<(), String> {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy,
        ThreadPriority, ThreadSchedulePolicy,
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Batch),
    )
    .map_err(|e| format!("{e:?}"))
}

#[cfg(not(unix))]
fn lower_priority() -> Result<(), String> {
    Err("lowering a thread's priority is only done on unix".into())
}

impl Studies {
    /// Opens the study tables in the store's database `db` (the store made them), marks
    /// studies of an earlier process that never ended as cancelled, starts the pool and
    /// the driver.
    pub fn open(db: &Path, opts: &StudyOptions) -> Result<Studies, LabError> {
        let conn = open_conn(db).map_err(internal)?;
        let n = conn
            .execute(
                "UPDATE studies SET state = 'cancelled', error = 'server exited',
                     ended_ms = COALESCE(ended_ms, ?1)
                 WHERE state IN ('queued', 'running')",
                params![now_ms()],
            )
            .map_err(internal)?;
        if n > 0 {
            tracing::warn!(
                studies = n,
                "studies of an earlier process marked cancelled (server exited)"
            );
        }
        // Every CPU of the process, the shards' too (at the lowest priority a SCHED_FIFO
        // shard preempts a worker at once): pinning the shards must not halve a study.
        let cpus = crate::rt::process_cpus();
        let threads = if opts.threads == 0 {
            cpus.len().max(1)
        } else {
            opts.threads
        };
        let low = opts.low_priority;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("pendulab-study-{i}"))
            .start_handler(move |i| {
                if !cpus.is_empty() {
                    let _ = crate::rt::pin_current_thread(&cpus);
                }
                if low {
                    if let Err(e) = lower_priority() {
                        tracing::warn!(worker = i, error = %e, "study worker keeps normal priority");
                    }
                }
            })
            .build()
            .map_err(|e| LabError::Unavailable(format!("study pool: {e}")))?;
        let shared = Arc::new(Shared {
            conn: Mutex::new(conn),
            queue: Mutex::new(Queue::default()),
            wake: Condvar::new(),
            pool,
            threads,
            max_queued: opts.max_queued,
            events: tokio::sync::broadcast::channel(256).0,
        });
        let s = shared.clone();
        let driver = std::thread::Builder::new()
            .name("pendulab-studies".into())
            .spawn(move || drive(&s))
            .map_err(|e| LabError::Unavailable(format!("study driver: {e}")))?;
        Ok(Studies {
            shared,
            db: db.to_path_buf(),
            driver: Mutex::new(Some(driver)),
        })
    }

    /// Worker threads of the pool.
    pub fn threads(&self) -> usize {
        self.shared.threads
    }

    /// Every progress change of every study (state changes, each stored chunk).
    pub fn events(&self) -> tokio::sync::broadcast::Receiver<StudyProgress> {
        self.shared.events.subscribe()
    }

    /// A study's progress as it changes; `None` once it has ended (read it with
    /// [`Studies::get`]).
    pub fn watch(&self, id: &str) -> Option<tokio::sync::watch::Receiver<StudyProgress>> {
        let q = self.shared.queue.lock().ok()?;
        q.active.get(id).map(|j| j.watch.subscribe())
    }

    /// Accepts a study of `who` (an operator or above): validates it (every error names
    /// its field), records it as queued and wakes the driver. Blocking (one SQLite write).
    pub fn create(&self, req: StudyRequest, who: &Principal) -> Result<StudyInfo, LabError> {
        who.require(Role::Operator)?;
        req.validate()?;
        let expansion = Expansion::new(&req)?;
        let mut q = self
            .shared
            .queue
            .lock()
            .map_err(|_| internal("queue poisoned"))?;
        if q.closed {
            return Err(LabError::Unavailable("shutting down".into()));
        }
        if q.waiting.len() >= self.shared.max_queued {
            return Err(LabError::Limit(format!(
                "{} studies are waiting behind the running one; at most {} may",
                q.waiting.len(),
                self.shared.max_queued
            )));
        }
        let id = uuid::Uuid::new_v4().to_string();
        let created_ms = now_ms();
        let total = expansion.len();
        let seq = {
            let conn = self
                .shared
                .conn
                .lock()
                .map_err(|_| internal("connection poisoned"))?;
            conn.execute(
                "INSERT INTO studies (id, owner, state, created_ms, total, request)
                 VALUES (?1, ?2, 'queued', ?3, ?4, ?5)",
                params![
                    id,
                    who.name,
                    created_ms,
                    total as i64,
                    serde_json::to_string(&req).map_err(internal)?
                ],
            )
            .map_err(internal)?;
            conn.last_insert_rowid()
        };
        let first = StudyProgress {
            v: SCHEMA_VERSION,
            id: id.clone(),
            state: StudyState::Queued,
            done: 0,
            total,
            points_per_s: 0.0,
            eta_s: None,
        };
        let job = Arc::new(Job {
            id: id.clone(),
            seq,
            owner: who.name.clone(),
            created_ms,
            request: req,
            expansion,
            done: AtomicU64::new(0),
            cancel: AtomicBool::new(false),
            state: Mutex::new((StudyState::Queued, None, None)),
            watch: tokio::sync::watch::Sender::new(first.clone()),
        });
        q.waiting.push_back(job.clone());
        q.active.insert(id.clone(), job.clone());
        drop(q);
        self.shared.wake.notify_all();
        // Nobody may be listening.
        let _ = self.shared.events.send(first);
        tracing::info!(study = %id, points = total, owner = %who.name, "study accepted");
        Ok(job.info())
    }

    /// One study: its live progress while queued or running, else as stored (with its
    /// summary). Blocking.
    pub fn get(&self, id: &str) -> Result<StudyInfo, LabError> {
        if let Some(job) = self.active(id) {
            return Ok(job.info());
        }
        let conn = self.reader()?;
        read_info(&conn, id)?.ok_or_else(|| not_found(id))
    }

    /// A page of studies, newest first. Blocking.
    pub fn list(&self, limit: u64, offset: u64) -> Result<StudyList, LabError> {
        let conn = self.reader()?;
        let total: i64 = conn
            .query_row("SELECT COUNT(*) FROM studies", [], |r| r.get(0))
            .map_err(internal)?;
        let mut stmt = conn
            .prepare(
                "SELECT id, owner, created_ms, state, total, done, started_ms, ended_ms
                 FROM studies ORDER BY seq DESC LIMIT ?1 OFFSET ?2",
            )
            .map_err(internal)?;
        let rows = stmt
            .query_map(
                params![
                    i64::try_from(limit).unwrap_or(i64::MAX),
                    i64::try_from(offset).unwrap_or(i64::MAX)
                ],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, i64>(2)?,
                        r.get::<_, String>(3)?,
                        r.get::<_, i64>(4)?,
                        r.get::<_, i64>(5)?,
                        r.get::<_, Option<i64>>(6)?,
                        r.get::<_, Option<i64>>(7)?,
                    ))
                },
            )
            .map_err(internal)?;
        let mut studies = Vec::new();
        for row in rows {
            let (id, owner, created_at_ms, state, total, done, started, ended) =
                row.map_err(internal)?;
            let progress = match self.active(&id) {
                Some(job) => job.progress(),
                None => stored_progress(&id, &state, total, done, started, ended),
            };
            studies.push(StudyBrief {
                id,
                owner,
                created_at_ms,
                progress,
            });
        }
        Ok(StudyList {
            studies,
            total: total.max(0) as u64,
            limit,
            offset,
        })
    }

    /// Cancels a study (its owner or an admin): a queued one ends at once, a running one
    /// after the points in flight; its finished points are kept. Cancelling a study that
    /// has ended changes nothing. Blocking.
    pub fn cancel(&self, id: &str, who: &Principal) -> Result<StudyInfo, LabError> {
        if let Some(job) = self.active(id) {
            may(who, &job.owner, Act::Drive).map_err(|_| {
                LabError::Forbidden(format!(
                    "the study belongs to {}; {} may only read it",
                    job.owner, who.name
                ))
            })?;
            job.cancel.store(true, Ordering::Relaxed);
            let dequeued = {
                let mut q = self
                    .shared
                    .queue
                    .lock()
                    .map_err(|_| internal("queue poisoned"))?;
                let before = q.waiting.len();
                q.waiting.retain(|j| j.id != id);
                before != q.waiting.len()
            };
            if dequeued {
                finish(&self.shared, &job, StudyState::Cancelled, &[], None);
            }
            tracing::info!(study = %id, by = %who.name, "study cancelled");
            return self.get(id);
        }
        let info = self.get(id)?;
        may(who, &info.owner, Act::Drive).map_err(|_| {
            LabError::Forbidden(format!(
                "the study belongs to {}; {} may only read it",
                info.owner, who.name
            ))
        })?;
        Ok(info)
    }

    /// Waits (blocking) until the study has ended, and returns it.
    pub fn wait(&self, id: &str) -> Result<StudyInfo, LabError> {
        if let Some(mut rx) = self.watch(id) {
            while !rx.borrow_and_update().state.is_final() {
                if futures_block(&mut rx).is_err() {
                    break;
                }
            }
        }
        self.get(id)
    }

    /// Every stored point of a study, in index order (tests and small studies). Blocking.
    pub fn points(&self, id: &str) -> Result<Vec<PointResult>, LabError> {
        let conn = self.reader()?;
        let (seq, req) = study_key(&conn, id)?.ok_or_else(|| not_found(id))?;
        let exp = Expansion::new(&req).map_err(LabError::from)?;
        read_points(&conn, seq, &exp, 0, usize::MAX)
    }

    /// A study's stored points as `format`, streamed a page of [`EXPORT_PAGE`] at a time
    /// from a blocking thread (call it from async code: it spawns one).
    pub fn export(&self, id: &str, format: ResultFormat) -> Result<ResultStream, LabError> {
        let conn = self.reader()?;
        let (seq, req) = study_key(&conn, id)?.ok_or_else(|| not_found(id))?;
        let exp = Expansion::new(&req).map_err(LabError::from)?;
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let id = id.to_string();
        tokio::task::spawn_blocking(move || {
            let fail = |e: String| {
                tracing::warn!(study = %id, error = %e, "study export failed");
                let _ = tx.blocking_send(Err(e));
            };
            let head = match format {
                ResultFormat::Csv => pendulab_protocol::study::csv_header(&req).into_bytes(),
                ResultFormat::Json => b"[".to_vec(),
            };
            if tx.blocking_send(Ok(head)).is_err() {
                return;
            }
            let (mut from, mut first) = (0u64, true);
            loop {
                let page = match read_points(&conn, seq, &exp, from, EXPORT_PAGE) {
                    Ok(p) => p,
                    Err(e) => return fail(e.to_string()),
                };
                let Some(last) = page.last() else { break };
                from = last.index + 1;
                let mut buf = Vec::new();
                for p in &page {
                    match format {
                        ResultFormat::Csv => {
                            buf.extend(pendulab_protocol::study::csv_row(p).into_bytes())
                        }
                        ResultFormat::Json => {
                            if !first {
                                buf.push(b',');
                            }
                            first = false;
                            if let Err(e) = serde_json::to_writer(&mut buf, p) {
                                return fail(e.to_string());
                            }
                        }
                    }
                }
                if tx.blocking_send(Ok(buf)).is_err() {
                    return; // the client went away
                }
                if page.len() < EXPORT_PAGE {
                    break;
                }
            }
            if format == ResultFormat::Json {
                let _ = tx.blocking_send(Ok(b"]".to_vec()));
            }
        });
        Ok(rx)
    }

    /// Stops taking studies, cancels the running one (its finished points are stored) and
    /// the queued ones, and waits for the driver. Blocking.
    pub fn shutdown(&self) {
        let jobs: Vec<Arc<Job>> = match self.shared.queue.lock() {
            Ok(mut q) => {
                q.closed = true;
                q.active.values().cloned().collect()
            }
            Err(_) => Vec::new(),
        };
        for j in &jobs {
            j.cancel.store(true, Ordering::Relaxed);
        }
        self.shared.wake.notify_all();
        let handle = self.driver.lock().ok().and_then(|mut g| g.take());
        if let Some(h) = handle {
            if h.join().is_err() {
                tracing::error!("the study driver panicked");
            }
        }
    }

    fn active(&self, id: &str) -> Option<Arc<Job>> {
        self.shared.queue.lock().ok()?.active.get(id).cloned()
    }

    fn reader(&self) -> Result<Connection, LabError> {
        let conn = Connection::open_with_flags(
            &self.db,
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(internal)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(internal)?;
        Ok(conn)
    }
}

impl Drop for Studies {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Blocks the calling (non-async) thread until the watch changes; `Err` when its sender
/// is gone (the study ended and was dropped).
fn futures_block(
    rx: &mut tokio::sync::watch::Receiver<StudyProgress>,
) -> Result<(), tokio::sync::watch::error::RecvError> {
    match tokio::runtime::Builder::new_current_thread().build() {
        Ok(rt) => rt.block_on(rx.changed()),
        // No runtime to wait on (out of threads): look again shortly.
        Err(_) => {
            std::thread::sleep(std::time::Duration::from_millis(10));
            Ok(())
        }
    }
}

fn stored_progress(
    id: &str,
    state: &str,
    total: i64,
    done: i64,
    started: Option<i64>,
    ended: Option<i64>,
) -> StudyProgress {
    let secs = match (started, ended) {
        (Some(a), Some(b)) if b > a => Some((b - a) as f64 / 1000.0),
        _ => None,
    };
    let done = done.max(0) as u64;
    StudyProgress {
        v: SCHEMA_VERSION,
        id: id.to_string(),
        state: StudyState::parse(state).unwrap_or(StudyState::Failed),
        done,
        total: total.max(0) as u64,
        points_per_s: secs.map_or(0.0, |s| done as f64 / s),
        eta_s: None,
    }
}

fn study_key(conn: &Connection, id: &str) -> Result<Option<(i64, StudyRequest)>, LabError> {
    let row = conn
        .query_row(
            "SELECT seq, request FROM studies WHERE id = ?1",
            params![id],
            |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)),
        )
        .optional()
        .map_err(internal)?;
    match row {
        Some((seq, req)) => Ok(Some((seq, serde_json::from_str(&req).map_err(internal)?))),
        None => Ok(None),
    }
}

fn read_info(conn: &Connection, id: &str) -> Result<Option<StudyInfo>, LabError> {
    type Row = (
        String,
        i64,
        String,
        i64,
        i64,
        Option<i64>,
        Option<i64>,
        String,
        Option<String>,
        Option<String>,
    );
    let row: Option<Row> = conn
        .query_row(
            "SELECT owner, created_ms, state, total, done, started_ms, ended_ms, request,
                    summary, error
             FROM studies WHERE id = ?1",
            params![id],
            |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                    r.get(7)?,
                    r.get(8)?,
                    r.get(9)?,
                ))
            },
        )
        .optional()
        .map_err(internal)?;
    let Some((owner, created, state, total, done, started, ended, request, summary, error)) = row
    else {
        return Ok(None);
    };
    Ok(Some(StudyInfo {
        v: SCHEMA_VERSION,
        id: id.to_string(),
        owner,
        created_at_ms: created,
        started_at_ms: started,
        ended_at_ms: ended,
        progress: stored_progress(id, &state, total, done, started, ended),
        request: serde_json::from_str(&request).map_err(internal)?,
        summary: summary
            .map(|s| serde_json::from_str::<StudySummary>(&s))
            .transpose()
            .map_err(internal)?,
        error,
    }))
}

/// Up to `limit` stored points of study `seq` from index `from` on, in index order; their
/// coordinates come from the expansion (the store keeps index, seed and metrics).
fn read_points(
    conn: &Connection,
    seq: i64,
    exp: &Expansion,
    from: u64,
    limit: usize,
) -> Result<Vec<PointResult>, LabError> {
    let mut stmt = conn
        .prepare_cached(&format!(
            "SELECT idx, seed, {}, error FROM study_points
             WHERE study = ?1 AND idx >= ?2 ORDER BY idx LIMIT ?3",
            METRIC_COLUMNS.join(", ")
        ))
        .map_err(internal)?;
    let rows = stmt
        .query_map(
            params![
                seq,
                i64::try_from(from).unwrap_or(i64::MAX),
                i64::try_from(limit).unwrap_or(i64::MAX)
            ],
            |r| {
                let mut m = [None; 11];
                for (i, v) in m.iter_mut().enumerate() {
                    *v = r.get::<_, Option<f64>>(2 + i)?;
                }
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    m,
                    r.get::<_, Option<String>>(2 + METRIC_COLUMNS.len())?,
                ))
            },
        )
        .map_err(internal)?;
    let mut out = Vec::new();
    for row in rows {
        let (idx, seed, m, error) = row.map_err(internal)?;
        let index = idx.max(0) as u64;
        // A point without an error has its metrics (evaluate_point gives one or the other).
        let metrics = error.is_none().then(|| PointMetrics::from_row(&m));
        out.push(PointResult {
            index,
            coords: exp.point(index).coords,
            seed: seed as u64,
            metrics,
            error,
        });
    }
    Ok(out)
}

/// Stores a chunk of points and the study's count in one transaction.
fn store_points(shared: &Shared, job: &Job, points: &[PointResult]) -> Result<(), LabError> {
    let mut conn = shared
        .conn
        .lock()
        .map_err(|_| internal("connection poisoned"))?;
    let tx = conn.transaction().map_err(internal)?;
    {
        let cols = METRIC_COLUMNS.join(", ");
        let marks: Vec<String> = (4..4 + METRIC_COLUMNS.len())
            .map(|i| format!("?{i}"))
            .collect();
        let mut stmt = tx
            .prepare_cached(&format!(
                "INSERT OR REPLACE INTO study_points (study, idx, seed, {cols}, error)
                 VALUES (?1, ?2, ?3, {}, ?{})",
                marks.join(", "),
                4 + METRIC_COLUMNS.len()
            ))
            .map_err(internal)?;
        for p in points {
            let row = p.metrics.as_ref().map(PointMetrics::to_row);
            let m = row.unwrap_or([None; 11]);
            let mut values: Vec<Box<dyn rusqlite::ToSql>> = vec![
                Box::new(job.seq),
                Box::new(p.index as i64),
                Box::new(p.seed as i64),
            ];
            values.extend(m.iter().map(|v| Box::new(*v) as Box<dyn rusqlite::ToSql>));
            values.push(Box::new(p.error.clone()));
            stmt.execute(rusqlite::params_from_iter(values.iter()))
                .map_err(internal)?;
        }
    }
    tx.execute(
        "UPDATE studies SET done = ?2 WHERE seq = ?1",
        params![
            job.seq,
            (job.done.load(Ordering::Relaxed) + points.len() as u64) as i64
        ],
    )
    .map_err(internal)?;
    tx.commit().map_err(internal)
}

fn publish(shared: &Shared, job: &Job) {
    let p = job.progress();
    job.watch.send_replace(p.clone());
    let _ = shared.events.send(p);
}

/// Ends a study: state, end time, summary of the points it has, in the store; then tells
/// its watchers and drops it from the active set.
fn finish(
    shared: &Shared,
    job: &Job,
    state: StudyState,
    results: &[PointResult],
    error: Option<String>,
) {
    let summary = (state != StudyState::Failed).then(|| summarize_study(&job.request, results));
    let summary_json = summary.as_ref().and_then(|s| serde_json::to_string(s).ok());
    let ended = now_ms();
    let written = shared
        .conn
        .lock()
        .map_err(|_| internal("poisoned"))
        .and_then(|c| {
            c.execute(
                "UPDATE studies SET state = ?2, ended_ms = ?3, summary = ?4, error = ?5,
                 done = ?6 WHERE seq = ?1",
                params![
                    job.seq,
                    state.as_str(),
                    ended,
                    summary_json,
                    error,
                    job.done.load(Ordering::Relaxed) as i64
                ],
            )
            .map_err(internal)
        });
    if let Err(e) = written {
        tracing::error!(study = %job.id, error = %e, "recording the study's end failed");
    }
    if let Ok(mut g) = job.state.lock() {
        g.0 = state;
    }
    if let Ok(mut q) = shared.queue.lock() {
        q.active.remove(&job.id);
    }
    publish(shared, job);
    tracing::info!(study = %job.id, state = state.as_str(), points = job.done.load(Ordering::Relaxed), "study ended");
}

/// The driver: one study at a time, in the order they came.
fn drive(shared: &Shared) {
    loop {
        let job = {
            let Ok(mut q) = shared.queue.lock() else {
                return;
            };
            loop {
                if q.closed {
                    // Whatever still waits ends cancelled (its owner can resubmit).
                    let left: Vec<Arc<Job>> = q.waiting.drain(..).collect();
                    drop(q);
                    for j in left {
                        finish(shared, &j, StudyState::Cancelled, &[], None);
                    }
                    return;
                }
                if let Some(j) = q.waiting.pop_front() {
                    break j;
                }
                q = match shared.wake.wait(q) {
                    Ok(q) => q,
                    Err(_) => return,
                };
            }
        };
        run_job(shared, &job);
    }
}

/// Runs one study's points on the pool, a chunk at a time.
fn run_job(shared: &Shared, job: &Job) {
    let started = now_ms();
    if let Ok(mut g) = job.state.lock() {
        *g = (StudyState::Running, Some(started), Some(Instant::now()));
    }
    if let Ok(c) = shared.conn.lock() {
        if let Err(e) = c.execute(
            "UPDATE studies SET state = 'running', started_ms = ?2 WHERE seq = ?1",
            params![job.seq, started],
        ) {
            tracing::error!(study = %job.id, error = %e, "recording the study's start failed");
        }
    }
    publish(shared, job);
    let total = job.expansion.len();
    let bisect = job.request.bisect;
    // A few points per worker per chunk: progress and cancellation stay prompt, and the
    // pool's idle tail per chunk stays small.
    let chunk = (shared.threads as u64 * 8).max(8);
    let mut results: Vec<PointResult> = Vec::new();
    let mut next = 0u64;
    while next < total && !job.cancel.load(Ordering::Relaxed) {
        let end = (next + chunk).min(total);
        let out: Vec<Option<PointResult>> = shared.pool.install(|| {
            (next..end)
                .into_par_iter()
                .map(|i| {
                    if job.cancel.load(Ordering::Relaxed) {
                        return None;
                    }
                    Some(evaluate_point(&job.expansion.point(i), bisect.as_ref()))
                })
                .collect()
        });
        let got: Vec<PointResult> = out.into_iter().flatten().collect();
        if let Err(e) = store_points(shared, job, &got) {
            finish(
                shared,
                job,
                StudyState::Failed,
                &results,
                Some(e.to_string()),
            );
            return;
        }
        job.done.fetch_add(got.len() as u64, Ordering::Relaxed);
        results.extend(got);
        publish(shared, job);
        next = end;
    }
    let state = if job.done.load(Ordering::Relaxed) == total {
        StudyState::Done
    } else {
        StudyState::Cancelled
    };
    finish(shared, job, state, &results, None);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::store::Store;
    use pendulab_protocol::study::{Axis, AxisParam};

    struct Dir(std::path::PathBuf);
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn dir(name: &str) -> Dir {
        let d =
            std::env::temp_dir().join(format!("pendulab-studies-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        Dir(d)
    }

    fn operator(name: &str) -> Principal {
        Principal {
            token_id: Some(format!("id-{name}")),
            name: name.into(),
            role: Role::Operator,
        }
    }

    /// Table 1 LQG shortened to `secs`, over the seeds, m2 and l1 given.
    fn request(secs: f64, m2: &[f64], seeds: u32) -> StudyRequest {
        let mut base = pendulab_protocol::presets::table1();
        base.maneuver.duration_s = secs;
        StudyRequest {
            base: Some(base),
            axes: vec![
                Axis {
                    param: Some(AxisParam::M2),
                    values: Some(m2.to_vec()),
                    ..Axis::default()
                },
                Axis {
                    param: Some(AxisParam::L1),
                    from: Some(0.25),
                    to: Some(0.3),
                    count: Some(2),
                    ..Axis::default()
                },
            ],
            seeds_per_point: seeds,
            ..StudyRequest::default()
        }
    }

    fn open(d: &Dir, threads: usize) -> (Store, Studies) {
        let store = Store::open(&d.0, 16).unwrap();
        let studies = Studies::open(
            store.path(),
            &StudyOptions {
                threads,
                ..StudyOptions::default()
            },
        )
        .unwrap();
        (store, studies)
    }

    #[test]
    fn a_study_runs_every_point_and_each_equals_controls_own_run_bit_for_bit() {
        let d = dir("bits");
        let (store, studies) = open(&d, 2);
        let req = request(3.0, &[0.3, 0.5], 2);
        let info = studies.create(req.clone(), &operator("alice")).unwrap();
        assert_eq!(info.progress.total, 8, "2 m2 × 2 l1 × 2 seeds");
        let done = studies.wait(&info.id).unwrap();
        assert_eq!(done.progress.state, StudyState::Done);
        assert_eq!(done.progress.done, 8);
        let stored = studies.points(&info.id).unwrap();
        // The same points, evaluated one after another by control alone.
        let (expected, summary) = pendulab_control::study::run_study(&req).unwrap();
        assert_eq!(
            stored, expected,
            "stored points equal control's, bit for bit"
        );
        assert_eq!(done.summary.as_ref(), Some(&summary));
        // And a point is control's closed-loop run itself.
        let p = Expansion::new(&req).unwrap().point(5);
        let run =
            pendulab_control::closed_loop::simulate(p.config.as_ref().unwrap(), |_| {}).unwrap();
        let m = stored[5].metrics.as_ref().unwrap();
        assert_eq!(m.max_abs_u_nm.to_bits(), run.max_abs_u.to_bits());
        assert_eq!(m.rms_u_nm.to_bits(), run.rms_u.to_bits());
        studies.shutdown();
        store.close();
    }

    #[test]
    fn results_survive_a_reopen_and_export_as_csv_and_json() {
        let d = dir("reopen");
        let req = request(2.0, &[0.3], 1);
        let id = {
            let (store, studies) = open(&d, 1);
            let id = studies.create(req.clone(), &operator("alice")).unwrap().id;
            studies.wait(&id).unwrap();
            drop(studies);
            store.close();
            id
        };
        let (store, studies) = open(&d, 1);
        let info = studies.get(&id).unwrap();
        assert_eq!(
            (info.progress.state, info.progress.done),
            (StudyState::Done, 2)
        );
        let points = studies.points(&id).unwrap();
        assert_eq!(points.len(), 2);
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let read = |fmt| {
            let mut rx = rt.block_on(async { studies.export(&id, fmt) }).unwrap();
            let mut out = Vec::new();
            while let Some(c) = rx.blocking_recv() {
                out.extend(c.unwrap());
            }
            String::from_utf8(out).unwrap()
        };
        let csv = read(ResultFormat::Csv);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3, "{csv}");
        assert!(
            lines[0].starts_with("index,m2,l1,seed,max_abs_u_nm,"),
            "{}",
            lines[0]
        );
        let json: Vec<PointResult> = serde_json::from_str(&read(ResultFormat::Json)).unwrap();
        assert_eq!(json.len(), 2);
        assert_eq!(json[1].index, 1);
        assert_eq!(studies.list(10, 0).unwrap().total, 1);
        studies.shutdown();
        store.close();
    }

    #[test]
    fn a_cancelled_study_keeps_its_finished_points_and_others_may_not_cancel() {
        let d = dir("cancel");
        let (store, studies) = open(&d, 1);
        // 200 points of 10 s each (~0.7 s of work on one thread): cancelled after 8.
        let req = request(10.0, &[0.3, 0.4, 0.5, 0.6, 0.7], 20);
        let alice = operator("alice");
        let info = studies.create(req, &alice).unwrap();
        let queued = studies.create(request(1.0, &[0.3], 1), &alice).unwrap();
        assert!(matches!(
            studies.cancel(&info.id, &operator("bob")),
            Err(LabError::Forbidden(_))
        ));
        let mut observer = operator("eve");
        observer.role = Role::Observer;
        assert!(matches!(
            studies.create(request(1.0, &[0.3], 1), &observer),
            Err(LabError::Forbidden(_))
        ));
        // Wait for some points, then cancel.
        let mut rx = studies.watch(&info.id).unwrap();
        while rx.borrow_and_update().done < 8 {
            futures_block(&mut rx).unwrap();
        }
        studies.cancel(&info.id, &alice).unwrap();
        let end = studies.wait(&info.id).unwrap();
        assert_eq!(end.progress.state, StudyState::Cancelled);
        let kept = studies.points(&info.id).unwrap();
        assert!(kept.len() >= 8 && kept.len() < 200, "{}", kept.len());
        assert_eq!(kept.len() as u64, end.progress.done);
        assert_eq!(
            end.summary.as_ref().map(|s| s.points),
            Some(kept.len() as u64)
        );
        // The queued one ran after it.
        let q = studies.wait(&queued.id).unwrap();
        assert_eq!(q.progress.state, StudyState::Done);
        studies.shutdown();
        store.close();
    }

    #[test]
    fn the_queue_is_bounded_and_bad_requests_name_the_field() {
        let d = dir("bounds");
        let store = Store::open(&d.0, 16).unwrap();
        let studies = Studies::open(
            store.path(),
            &StudyOptions {
                threads: 1,
                max_queued: 1,
                ..StudyOptions::default()
            },
        )
        .unwrap();
        let alice = operator("alice");
        let mut req = request(1.0, &[0.3], 1);
        req.seeds_per_point = 0;
        let Err(LabError::Invalid(e)) = studies.create(req, &alice) else {
            panic!("seeds_per_point = 0 is refused")
        };
        assert_eq!(e.errors[0].field, "seeds_per_point");
        let mut big = request(1.0, &[0.3], 1);
        big.axes[1].count = Some(200_000);
        let Err(LabError::Invalid(e)) = studies.create(big, &alice) else {
            panic!("too many points")
        };
        assert_eq!(e.errors[0].field, "axes");
        // One running, one waiting: the third is over the limit.
        let a = studies
            .create(request(3.0, &[0.3, 0.5], 4), &alice)
            .unwrap();
        let mut rx = studies.watch(&a.id).unwrap();
        while rx.borrow_and_update().state == StudyState::Queued {
            futures_block(&mut rx).unwrap();
        }
        studies.create(request(1.0, &[0.3], 1), &alice).unwrap();
        assert!(matches!(
            studies.create(request(1.0, &[0.3], 1), &alice),
            Err(LabError::Limit(_))
        ));
        studies.shutdown();
        // Shutdown cancelled both; they stay readable.
        assert_eq!(
            studies.get(&a.id).unwrap().progress.state,
            StudyState::Cancelled
        );
        store.close();
    }

    #[test]
    fn a_store_of_the_previous_version_keeps_its_rows_and_gains_the_study_tables() {
        let d = dir("migrate");
        std::fs::create_dir_all(&d.0).unwrap();
        {
            // The tables of the previous version, and one run.
            let conn = Connection::open(d.0.join(crate::store::DB_FILE)).unwrap();
            conn.execute_batch(
                "CREATE TABLE sessions (id TEXT PRIMARY KEY, created_ms INTEGER NOT NULL,
                     plant TEXT NOT NULL, real_time_factor REAL NOT NULL, config TEXT NOT NULL);
                 CREATE TABLE runs (seq INTEGER PRIMARY KEY, id TEXT NOT NULL UNIQUE,
                     session_id TEXT, kind TEXT NOT NULL, plant TEXT NOT NULL,
                     state TEXT NOT NULL, reason TEXT, started_ms INTEGER NOT NULL,
                     ended_ms INTEGER, samples INTEGER, config TEXT NOT NULL, summary TEXT);",
            )
            .unwrap();
            conn.execute(
                "INSERT INTO runs (id, kind, plant, state, started_ms, ended_ms, samples, config)
                 VALUES ('old-run', 'batch', 'simulated', 'finished', 1, 2, 0, ?1)",
                params![serde_json::to_string(&pendulab_protocol::RunConfig::default()).unwrap()],
            )
            .unwrap();
        }
        let (store, studies) = open(&d, 1);
        let run = store.reader().unwrap().run("old-run").unwrap();
        assert_eq!(run.map(|r| r.id), Some("old-run".to_string()));
        let id = studies
            .create(request(1.0, &[0.3], 1), &operator("a"))
            .unwrap()
            .id;
        assert_eq!(studies.wait(&id).unwrap().progress.done, 2);
        studies.shutdown();
        store.close();
    }
}
