//! The run store: one SQLite file (WAL) in the data directory, one writer thread.
//!
//! Every write goes through the writer's bounded queue ([`Store::try_send`] from code that
//! must not block, [`Store::send_blocking`] from worker threads), and the writer commits
//! what it finds queued in one transaction, so a 1 kHz run costs a few commits a second.
//! Reads open their own connection (WAL lets them run beside the writer) on a blocking
//! thread. A run's end is committed with `synchronous = FULL`: a run that reads finished
//! survives a crash and a power cut; a crash loses at most the samples still queued.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use pendulab_protocol::rig::CreateDevice;
use pendulab_protocol::session::{RunInfo, RunList, SessionCommands, ANONYMOUS};
use pendulab_protocol::{RunConfig, RunSummary, Sample, SessionState, SCHEMA_VERSION};
use rusqlite::{params, Connection, OptionalExtension};

/// The database file's name inside the data directory.
pub const DB_FILE: &str = "pendulab.sqlite";

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite said no.
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The data directory could not be made.
    #[error("data directory {path}: {source}")]
    Dir {
        /// The directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A stored document did not parse.
    #[error("stored document: {0}")]
    Json(#[from] serde_json::Error),
    /// The writer thread is gone (shutdown).
    #[error("the run store is closed")]
    Closed,
    /// The writer's queue is full.
    #[error("the run store is busy")]
    Busy,
    /// A stored sample batch did not decode.
    #[error("stored samples: {0}")]
    Batch(#[from] crate::batch::BatchError),
    /// Another server holds the data directory.
    #[error("data directory {path} is in use by another pendulab-server ({holder}); stop it or choose another --data-dir")]
    InUse {
        /// The directory.
        path: PathBuf,
        /// Who holds it, as its lock file says (`pid N`).
        holder: String,
    },
}

/// What a run records as its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunKind {
    /// As fast as possible, on a worker thread.
    Batch,
    /// Paced by the real-time loop.
    RealTime,
    /// Recorded elsewhere and imported from a file.
    Imported,
}

impl RunKind {
    /// The kind's name in the store and on the wire (`RunInfo::kind`).
    pub fn as_str(self) -> &'static str {
        match self {
            RunKind::Batch => "batch",
            RunKind::RealTime => "real_time",
            RunKind::Imported => "imported",
        }
    }
}

/// A reply from the writer once a message is committed.
pub type Ack = tokio::sync::oneshot::Sender<Result<(), String>>;

/// A run recorded elsewhere, complete: the writer stores it in one transaction, so it is
/// either wholly there or not at all.
#[derive(Debug, Clone)]
pub struct ImportedRun {
    /// Run id.
    pub id: String,
    /// The session it is filed under, if any (its design model is the run's `config`).
    pub session_id: Option<String>,
    /// What it was recorded on (the file's layout, e.g. `imported:realaigym`).
    pub plant: String,
    /// When it was imported (ms): the run's start and end.
    pub imported_ms: i64,
    /// The design model it is identified against.
    pub config: RunConfig,
    /// Its summary.
    pub summary: RunSummary,
    /// Every row, in step order (k = 0, 1, …).
    pub samples: Vec<Sample>,
    /// The torque at A of every row (N·m), when the file recorded one: the [`Sample`] has
    /// only the torque at O, and a rig's elbow motor is not always idle.
    pub torque2: Option<Vec<f64>>,
}

/// Samples per stored batch of an imported run (about what a loop's recorder writes).
const IMPORT_BATCH: usize = 1000;

/// One message to the writer thread.
pub enum StoreMsg {
    /// A session was created or reconfigured.
    SessionUpsert {
        /// Session id.
        id: String,
        /// Creation time (ms).
        created_ms: i64,
        /// Plant kind.
        plant: String,
        /// Pacing factor.
        real_time_factor: f64,
        /// The session's configuration.
        config: Box<RunConfig>,
        /// Who owns it (a token name).
        owner: String,
        /// Its command transports.
        commands: SessionCommands,
    },
    /// A session was deleted (its runs stay).
    SessionDelete {
        /// Session id.
        id: String,
    },
    /// A device was registered.
    DeviceUpsert {
        /// Device id (the server's).
        id: String,
        /// Registration time (ms).
        created_ms: i64,
        /// The registration as sent.
        config: Box<CreateDevice>,
    },
    /// A device was deleted.
    DeviceDelete {
        /// Device id.
        id: String,
    },
    /// A run began.
    RunStart {
        /// Run id.
        id: String,
        /// Its session.
        session_id: Option<String>,
        /// Batch or real time.
        kind: RunKind,
        /// Plant kind.
        plant: String,
        /// Start (ms).
        started_ms: i64,
        /// The configuration it runs with.
        config: Box<RunConfig>,
    },
    /// Samples of a run, in step order.
    Samples {
        /// Run id.
        run_id: String,
        /// The batch.
        samples: Vec<Sample>,
    },
    /// A run ended (after its last samples).
    RunEnd {
        /// Run id.
        id: String,
        /// Finished, stopped or faulted.
        state: SessionState,
        /// Why it stopped or faulted.
        reason: Option<String>,
        /// End (ms).
        ended_ms: i64,
        /// Its summary.
        summary: Box<RunSummary>,
        /// Told once committed durably.
        ack: Option<Ack>,
    },
    /// A whole run recorded elsewhere (committed durably).
    Import {
        /// The run.
        run: Box<ImportedRun>,
        /// Told once committed.
        ack: Ack,
    },
}

/// What the recorder owes: samples handed to it (in jobs' own backlogs and the writer's
/// queue) and not yet committed, against two bounds. Below `admit` new runs may start;
/// at `max` running runs stop ([`crate::run::EndReason::RecorderOverloaded`]) instead of
/// growing memory further. Samples are never dropped: what is owed is still written.
#[derive(Debug)]
pub struct Backlog {
    samples: AtomicU64,
    /// Most samples owed at which a new run may still start.
    pub admit: u64,
    /// Samples owed at which running runs stop.
    pub max: u64,
}

impl Backlog {
    /// Bounds for a ceiling of `bytes` of owed samples; new runs start below a quarter.
    pub fn with_ceiling(bytes: u64) -> Backlog {
        let max = (bytes / std::mem::size_of::<Sample>() as u64).max(1);
        Backlog {
            samples: AtomicU64::new(0),
            admit: (max / 4).max(1),
            max,
        }
    }

    /// Samples owed right now.
    pub fn samples(&self) -> u64 {
        self.samples.load(Ordering::Relaxed)
    }

    /// Whether a new run may start: `Err` says why not.
    pub fn admits(&self) -> Result<(), String> {
        let owed = self.samples();
        if owed < self.admit {
            Ok(())
        } else {
            Err(format!(
                "the recorder is {owed} samples behind (new runs start below {}); \
                 retry when it has caught up",
                self.admit
            ))
        }
    }

    /// Whether running runs must stop.
    pub fn overloaded(&self) -> bool {
        self.samples() >= self.max
    }

    pub(crate) fn add(&self, n: usize) {
        self.samples.fetch_add(n as u64, Ordering::Relaxed);
    }

    pub(crate) fn sub(&self, n: usize) {
        // Never below zero, whatever the order of the updates.
        let _ = self
            .samples
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |v| {
                Some(v.saturating_sub(n as u64))
            });
    }
}

/// Default ceiling of samples owed to the recorder (see [`Backlog`]).
pub const DEFAULT_BACKLOG_BYTES: u64 = 256 << 20;

/// The store handle shared by the API, the loops and the batch workers.
pub struct Store {
    /// The writer's queue; `None` once closed.
    tx: Mutex<Option<SyncSender<StoreMsg>>>,
    /// The writer thread, joined on close.
    writer: Mutex<Option<JoinHandle<()>>>,
    /// The database file.
    path: PathBuf,
    /// What the recorder owes.
    backlog: Arc<Backlog>,
    /// The data directory's exclusive lock, held for the store's life (released by the OS
    /// when the process ends, however it ends).
    _lock: std::fs::File,
}

/// The data directory's lock file: it holds the owner's pid, for the message a second
/// server prints.
const LOCK_FILE: &str = "pendulab.lock";

/// Takes the data directory for this process alone: a second server on the same directory
/// would mark this one's live runs as crashed and serve rows this one deletes.
fn lock_dir(data_dir: &Path) -> Result<std::fs::File, StoreError> {
    use std::io::{Read as _, Seek as _, Write as _};
    let path = data_dir.join(LOCK_FILE);
    let dir_err = |source| StoreError::Dir {
        path: path.clone(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(dir_err)?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = f.read_to_string(&mut holder);
            let holder = holder.trim();
            return Err(StoreError::InUse {
                path: data_dir.to_path_buf(),
                holder: if holder.is_empty() {
                    "unknown pid".into()
                } else {
                    holder.chars().take(64).collect()
                },
            });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(dir_err(e)),
    }
    f.set_len(0).map_err(dir_err)?;
    f.rewind().map_err(dir_err)?;
    write!(f, "pid {}", std::process::id()).map_err(dir_err)?;
    f.flush().map_err(dir_err)?;
    Ok(f)
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// The tables. Every statement is `IF NOT EXISTS` and runs at each open: that is how a
/// store made by an earlier version gains a table a later one added (`devices`), with its
/// data untouched; [`migrate`] adds the columns later versions need.
pub(crate) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    created_ms INTEGER NOT NULL,
    plant TEXT NOT NULL,
    real_time_factor REAL NOT NULL,
    config TEXT NOT NULL,
    owner TEXT,
    commands TEXT
);
CREATE TABLE IF NOT EXISTS tokens (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    role TEXT NOT NULL,
    hash BLOB NOT NULL UNIQUE,
    created_ms INTEGER NOT NULL,
    expires_ms INTEGER,
    revoked_ms INTEGER
);
CREATE TABLE IF NOT EXISTS runs (
    seq INTEGER PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,
    session_id TEXT,
    kind TEXT NOT NULL,
    plant TEXT NOT NULL,
    state TEXT NOT NULL,
    reason TEXT,
    started_ms INTEGER NOT NULL,
    ended_ms INTEGER,
    samples INTEGER,
    config TEXT NOT NULL,
    summary TEXT
);
CREATE TABLE IF NOT EXISTS devices (
    id TEXT PRIMARY KEY,
    created_ms INTEGER NOT NULL,
    config TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS runs_by_session ON runs(session_id, seq);
CREATE TABLE IF NOT EXISTS samples (
    run INTEGER NOT NULL,
    k INTEGER NOT NULL,
    t REAL NOT NULL,
    x0 REAL, x1 REAL, x2 REAL, x3 REAL,
    xh0 REAL, xh1 REAL, xh2 REAL, xh3 REAL,
    y0 REAL, y1 REAL,
    r0 REAL, r1 REAL, r2 REAL, r3 REAL,
    u REAL,
    PRIMARY KEY (run, k)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS studies (
    seq INTEGER PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,
    owner TEXT NOT NULL,
    state TEXT NOT NULL,
    created_ms INTEGER NOT NULL,
    started_ms INTEGER,
    ended_ms INTEGER,
    total INTEGER NOT NULL,
    done INTEGER NOT NULL DEFAULT 0,
    request TEXT NOT NULL,
    summary TEXT,
    error TEXT
);
CREATE TABLE IF NOT EXISTS run_torque2 (
    run INTEGER PRIMARY KEY,
    data BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS sample_batches (
    run INTEGER NOT NULL,
    k0 INTEGER NOT NULL,
    k_end INTEGER NOT NULL,
    n INTEGER NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (run, k0)
);
";

/// A run's sample count (in `runs` context): its batch rows' counts, plus the one-row-per-
/// sample table that stores written before the batch format hold (read, never written).
const SAMPLE_COUNT: &str =
    "((SELECT COALESCE(SUM(n), 0) FROM sample_batches WHERE sample_batches.run = runs.seq)
    + (SELECT COUNT(*) FROM samples WHERE samples.run = runs.seq))";

/// The table of a study's points: `study` (its `studies.seq`), `idx`, `seed`, one REAL
/// column per [`pendulab_protocol::study::METRIC_COLUMNS`] entry (exact f64s: a stored
/// point reads back bit for bit), `error`. Made from the one column table, so it cannot
/// disagree with the CSV.
pub(crate) fn study_points_schema() -> String {
    let cols: Vec<String> = pendulab_protocol::study::METRIC_COLUMNS
        .iter()
        .map(|c| format!("{c} REAL"))
        .collect();
    format!(
        "CREATE TABLE IF NOT EXISTS study_points (
            study INTEGER NOT NULL,
            idx INTEGER NOT NULL,
            seed INTEGER NOT NULL,
            {},
            error TEXT,
            PRIMARY KEY (study, idx)
        ) WITHOUT ROWID;",
        cols.join(", ")
    )
}

/// Brings a store made by an earlier version up to this one, keeping every row: the
/// tables it lacks are created ([`SCHEMA`], the study tables), and the sessions' owner and
/// command transports columns added (their rows read as owned by `anonymous`, zenoh
/// commands off).
fn migrate(conn: &Connection) -> Result<(), StoreError> {
    conn.execute_batch(&study_points_schema())?;
    let mut stmt = conn.prepare("SELECT name FROM pragma_table_info('sessions')")?;
    let cols: Vec<String> = stmt
        .query_map([], |r| r.get::<_, String>(0))?
        .collect::<Result<_, _>>()?;
    for col in ["owner", "commands"] {
        if !cols.iter().any(|c| c == col) {
            conn.execute_batch(&format!("ALTER TABLE sessions ADD COLUMN {col} TEXT"))?;
        }
    }
    Ok(())
}

/// A connection with the store's settings (WAL, a busy timeout).
pub(crate) fn open_conn(path: &Path) -> Result<Connection, StoreError> {
    let conn = Connection::open(path)?;
    conn.busy_timeout(Duration::from_secs(5))?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    Ok(conn)
}

impl Store {
    /// Opens (creating) the database in `data_dir`, marks runs of a crashed process as
    /// stopped, and starts the writer thread, with the default backlog ceiling.
    pub fn open(data_dir: &Path, queue: usize) -> Result<Store, StoreError> {
        Store::open_with(
            data_dir,
            queue,
            Backlog::with_ceiling(DEFAULT_BACKLOG_BYTES),
        )
    }

    /// [`Store::open`] with the bounds of what the recorder may owe.
    pub fn open_with(data_dir: &Path, queue: usize, backlog: Backlog) -> Result<Store, StoreError> {
        std::fs::create_dir_all(data_dir).map_err(|source| StoreError::Dir {
            path: data_dir.to_path_buf(),
            source,
        })?;
        let lock = lock_dir(data_dir)?;
        let path = data_dir.join(DB_FILE);
        let conn = open_conn(&path)?;
        conn.execute_batch(SCHEMA)?;
        migrate(&conn)?;
        let recovered = conn.execute(
            &format!(
                "UPDATE runs SET state = 'stopped', reason = 'server exited',
                     ended_ms = COALESCE(ended_ms, ?1), samples = {SAMPLE_COUNT}
                 WHERE state IN ('running', 'paused')"
            ),
            params![now_ms()],
        )?;
        if recovered > 0 {
            tracing::warn!(
                recovered,
                "runs of an earlier process marked stopped (server exited)"
            );
        }
        let (tx, rx) = mpsc::sync_channel(queue);
        let backlog = Arc::new(backlog);
        let owed = backlog.clone();
        let writer = std::thread::Builder::new()
            .name("pendulab-store".into())
            .spawn(move || writer_loop(conn, rx, &owed))
            .map_err(|source| StoreError::Dir {
                path: data_dir.to_path_buf(),
                source,
            })?;
        Ok(Store {
            tx: Mutex::new(Some(tx)),
            writer: Mutex::new(Some(writer)),
            path,
            backlog,
            _lock: lock,
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the recorder owes.
    pub fn backlog(&self) -> &Backlog {
        &self.backlog
    }

    fn sender(&self) -> Result<SyncSender<StoreMsg>, StoreError> {
        let guard = self.tx.lock().map_err(|_| StoreError::Closed)?;
        guard.clone().ok_or(StoreError::Closed)
    }

    /// A sender for a loop or worker to keep (no lock per message).
    pub fn handle(&self) -> Result<StoreSender, StoreError> {
        Ok(StoreSender(self.sender()?, self.backlog.clone()))
    }

    /// Queues a message without blocking; `Busy` when the queue is full.
    pub fn try_send(&self, msg: StoreMsg) -> Result<(), StoreError> {
        self.handle()?.try_send(msg).map_err(|(e, _)| e)
    }

    /// Queues a message, waiting for room (worker threads only, never async code).
    pub fn send_blocking(&self, msg: StoreMsg) -> Result<(), StoreError> {
        self.handle()?.send_blocking(msg)
    }

    /// Closes the queue and waits for the writer to commit everything and close the file.
    pub fn close(&self) {
        if let Ok(mut g) = self.tx.lock() {
            g.take();
        }
        let handle = self.writer.lock().ok().and_then(|mut g| g.take());
        if let Some(h) = handle {
            if h.join().is_err() {
                tracing::error!("the store writer thread panicked");
            }
        }
    }

    /// A connection for reads (run it on a blocking thread).
    pub fn reader(&self) -> Result<Reader, StoreError> {
        let conn = Connection::open_with_flags(
            &self.path,
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )?;
        conn.busy_timeout(Duration::from_secs(5))?;
        Ok(Reader { conn })
    }
}

/// A cloneable sender to the writer.
#[derive(Clone)]
pub struct StoreSender(SyncSender<StoreMsg>, Arc<Backlog>);

impl StoreSender {
    /// A batch of a run's samples for the writer, counted as owed from now until the
    /// writer has committed it.
    pub fn samples(&self, run_id: &str, samples: Vec<Sample>) -> StoreMsg {
        self.1.add(samples.len());
        StoreMsg::Samples {
            run_id: run_id.to_string(),
            samples,
        }
    }

    /// What the recorder owes.
    pub fn backlog(&self) -> &Backlog {
        &self.1
    }

    /// Queues without blocking; on a full queue the message comes back for a later try.
    #[allow(clippy::result_large_err)] // handing the message back by value: no allocation in the loop
    pub fn try_send(&self, msg: StoreMsg) -> Result<(), (StoreError, Option<StoreMsg>)> {
        match self.0.try_send(msg) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(m)) => Err((StoreError::Busy, Some(m))),
            Err(TrySendError::Disconnected(_)) => Err((StoreError::Closed, None)),
        }
    }

    /// Queues, waiting for room.
    pub fn send_blocking(&self, msg: StoreMsg) -> Result<(), StoreError> {
        self.0.send(msg).map_err(|_| StoreError::Closed)
    }
}

fn writer_loop(mut conn: Connection, rx: Receiver<StoreMsg>, owed: &Backlog) {
    let mut seqs: HashMap<String, i64> = HashMap::new();
    // One blob buffer for every batch the writer encodes.
    let mut blob = Vec::new();
    loop {
        let Ok(first) = rx.recv() else { break };
        let mut batch = vec![first];
        let mut disconnected = false;
        while batch.len() < 256 {
            match rx.try_recv() {
                Ok(m) => batch.push(m),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    disconnected = true;
                    break;
                }
            }
        }
        let durable = batch
            .iter()
            .any(|m| matches!(m, StoreMsg::RunEnd { .. } | StoreMsg::Import { .. }));
        let result = commit(&mut conn, &mut seqs, &mut blob, &mut batch, durable);
        let reply = result.as_ref().map(|_| ()).map_err(|e| e.to_string());
        if let Err(e) = &result {
            tracing::error!(error = %e, "store write failed");
        }
        for m in batch {
            match m {
                StoreMsg::RunEnd { ack: Some(ack), .. } | StoreMsg::Import { ack, .. } => {
                    // The requester may have gone away (timeout); nothing to tell then.
                    let _ = ack.send(reply.clone());
                }
                StoreMsg::Samples { samples, .. } => owed.sub(samples.len()),
                _ => {}
            }
        }
        if disconnected {
            break;
        }
    }
    if let Err((_, e)) = conn.close() {
        tracing::error!(error = %e, "closing the database failed");
    } else {
        tracing::info!("run store closed");
    }
}

fn commit(
    conn: &mut Connection,
    seqs: &mut HashMap<String, i64>,
    blob: &mut Vec<u8>,
    batch: &mut [StoreMsg],
    durable: bool,
) -> Result<(), StoreError> {
    if durable {
        conn.pragma_update(None, "synchronous", "FULL")?;
    }
    let tx = conn.transaction()?;
    for msg in batch.iter() {
        match msg {
            StoreMsg::SessionUpsert {
                id,
                created_ms,
                plant,
                real_time_factor,
                config,
                owner,
                commands,
            } => {
                tx.prepare_cached(
                    "INSERT INTO sessions (id, created_ms, plant, real_time_factor, config,
                                           owner, commands)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)
                     ON CONFLICT(id) DO UPDATE SET plant = ?3, real_time_factor = ?4,
                                                   config = ?5, owner = ?6, commands = ?7",
                )?
                .execute(params![
                    id,
                    created_ms,
                    plant,
                    real_time_factor,
                    serde_json::to_string(config)?,
                    owner,
                    serde_json::to_string(commands)?
                ])?;
            }
            StoreMsg::SessionDelete { id } => {
                tx.execute("DELETE FROM sessions WHERE id = ?1", params![id])?;
            }
            StoreMsg::DeviceUpsert {
                id,
                created_ms,
                config,
            } => {
                tx.prepare_cached(
                    "INSERT INTO devices (id, created_ms, config) VALUES (?1, ?2, ?3)
                     ON CONFLICT(id) DO UPDATE SET config = ?3",
                )?
                .execute(params![
                    id,
                    created_ms,
                    serde_json::to_string(config)?
                ])?;
            }
            StoreMsg::DeviceDelete { id } => {
                tx.execute("DELETE FROM devices WHERE id = ?1", params![id])?;
            }
            StoreMsg::RunStart {
                id,
                session_id,
                kind,
                plant,
                started_ms,
                config,
            } => {
                tx.prepare_cached(
                    "INSERT INTO runs (id, session_id, kind, plant, state, started_ms, config)
                     VALUES (?1, ?2, ?3, ?4, 'running', ?5, ?6)",
                )?
                .execute(params![
                    id,
                    session_id,
                    kind.as_str(),
                    plant,
                    started_ms,
                    serde_json::to_string(config)?
                ])?;
                seqs.insert(id.clone(), tx.last_insert_rowid());
            }
            StoreMsg::Samples { run_id, samples } => {
                let Some(&seq) = seqs.get(run_id) else {
                    tracing::error!(%run_id, "samples for an unknown run dropped");
                    continue;
                };
                let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
                    continue;
                };
                crate::batch::encode_into(samples, blob);
                tx.prepare_cached(
                    "INSERT OR REPLACE INTO sample_batches (run, k0, k_end, n, data)
                     VALUES (?1, ?2, ?3, ?4, ?5)",
                )?
                .execute(params![
                    seq,
                    first.k as i64,
                    last.k as i64,
                    samples.len() as i64,
                    &blob[..]
                ])?;
            }
            StoreMsg::RunEnd {
                id,
                state,
                reason,
                ended_ms,
                summary,
                ..
            } => {
                let seq = seqs.remove(id);
                tx.prepare_cached(&format!(
                    "UPDATE runs SET state = ?2, reason = ?3, ended_ms = ?4, summary = ?5,
                         samples = {SAMPLE_COUNT}
                     WHERE id = ?1"
                ))?
                .execute(params![
                    id,
                    state.as_str(),
                    reason,
                    ended_ms,
                    serde_json::to_string(summary)?
                ])?;
                if seq.is_none() {
                    tracing::warn!(%id, "end of a run the writer never saw start");
                }
            }
            StoreMsg::Import { run, .. } => insert_import(&tx, blob, run)?,
        }
    }
    tx.commit()?;
    if durable {
        conn.pragma_update(None, "synchronous", "NORMAL")?;
    }
    Ok(())
}

/// One imported run: its row, its samples in batches, its torque at A.
fn insert_import(
    tx: &rusqlite::Transaction<'_>,
    blob: &mut Vec<u8>,
    run: &ImportedRun,
) -> Result<(), StoreError> {
    tx.prepare_cached(
        "INSERT INTO runs (id, session_id, kind, plant, state, started_ms, ended_ms, samples,
                           config, summary)
         VALUES (?1, ?2, ?3, ?4, 'finished', ?5, ?5, ?6, ?7, ?8)",
    )?
    .execute(params![
        run.id,
        run.session_id,
        RunKind::Imported.as_str(),
        run.plant,
        run.imported_ms,
        run.samples.len() as i64,
        serde_json::to_string(&run.config)?,
        serde_json::to_string(&run.summary)?
    ])?;
    let seq = tx.last_insert_rowid();
    for chunk in run.samples.chunks(IMPORT_BATCH) {
        let (Some(first), Some(last)) = (chunk.first(), chunk.last()) else {
            continue;
        };
        crate::batch::encode_into(chunk, blob);
        tx.prepare_cached(
            "INSERT INTO sample_batches (run, k0, k_end, n, data) VALUES (?1, ?2, ?3, ?4, ?5)",
        )?
        .execute(params![
            seq,
            first.k as i64,
            last.k as i64,
            chunk.len() as i64,
            &blob[..]
        ])?;
    }
    if let Some(u2) = &run.torque2 {
        let bytes: Vec<u8> = u2.iter().flat_map(|v| v.to_le_bytes()).collect();
        tx.prepare_cached("INSERT INTO run_torque2 (run, data) VALUES (?1, ?2)")?
            .execute(params![seq, bytes])?;
    }
    Ok(())
}

/// A session as stored, for restoring sessions after a restart.
#[derive(Debug, Clone)]
pub struct StoredSession {
    /// Session id.
    pub id: String,
    /// Creation time (ms).
    pub created_ms: i64,
    /// Plant kind.
    pub plant: String,
    /// Pacing factor.
    pub real_time_factor: f64,
    /// Its configuration.
    pub config: RunConfig,
    /// Who owns it (`anonymous` for sessions stored before auth).
    pub owner: String,
    /// Its command transports.
    pub commands: SessionCommands,
}

/// A device as stored, for registering it again after a restart.
#[derive(Debug, Clone)]
pub struct StoredDevice {
    /// Device id.
    pub id: String,
    /// Registration time (ms).
    pub created_ms: i64,
    /// The registration as sent.
    pub config: CreateDevice,
}

/// One `samples` row (`k, t, x0..x3, xh0..xh3, y0, y1, r0..r3, u`) as a sample.
fn sample_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<Sample> {
    let f = |i: usize| r.get::<_, f64>(i);
    Ok(Sample {
        k: r.get::<_, i64>(0)?.max(0) as u64,
        t: f(1)?,
        x: [f(2)?, f(3)?, f(4)?, f(5)?],
        x_hat: [f(6)?, f(7)?, f(8)?, f(9)?],
        y: [f(10)?, f(11)?],
        r: [f(12)?, f(13)?, f(14)?, f(15)?],
        u: f(16)?,
    })
}

/// Samples a read reserves room for up front (more grow the vector as they come).
const EXPORT_RESERVE: usize = 1 << 16;

/// A read-only connection.
pub struct Reader {
    conn: Connection,
}

/// The stored tables whose ids [`Reader::ids_with_prefix`] looks up.
#[derive(Debug, Clone, Copy)]
pub enum PrefixTable {
    /// Recorded runs.
    Runs,
    /// Design studies.
    Studies,
}

/// The columns [`run_from_row`] reads (a live run's count is counted: `samples` is set at
/// its end).
fn run_columns() -> String {
    format!(
        "id, session_id, kind, plant, state, reason, started_ms, ended_ms,
         COALESCE(samples, {SAMPLE_COUNT}), config, summary"
    )
}

fn run_from_row(row: &rusqlite::Row<'_>) -> rusqlite::Result<(RunInfo, String, Option<String>)> {
    let state: String = row.get(4)?;
    let info = RunInfo {
        v: SCHEMA_VERSION,
        id: row.get(0)?,
        session_id: row.get(1)?,
        kind: row.get(2)?,
        plant: row.get(3)?,
        state: SessionState::parse(&state).unwrap_or(SessionState::Stopped),
        reason: row.get(5)?,
        started_at_ms: row.get(6)?,
        ended_at_ms: row.get(7)?,
        samples: row.get::<_, i64>(8)?.max(0) as u64,
        config: RunConfig::default(),
        summary: None,
    };
    Ok((info, row.get(9)?, row.get(10)?))
}

fn finish_run(
    (mut info, config, summary): (RunInfo, String, Option<String>),
) -> Result<RunInfo, StoreError> {
    info.config = serde_json::from_str(&config)?;
    info.summary = summary.map(|s| serde_json::from_str(&s)).transpose()?;
    Ok(info)
}

impl Reader {
    /// The ids of `table` (`runs` or `studies`) that start with `prefix`, at most `limit`
    /// (through the id's unique index: GLOB is case-sensitive, and a prefix of hex and
    /// hyphens holds no wildcard).
    pub fn ids_with_prefix(
        &self,
        table: PrefixTable,
        prefix: &str,
        limit: usize,
    ) -> Result<Vec<String>, StoreError> {
        let sql = match table {
            PrefixTable::Runs => "SELECT id FROM runs WHERE id GLOB ?1 || '*' LIMIT ?2",
            PrefixTable::Studies => "SELECT id FROM studies WHERE id GLOB ?1 || '*' LIMIT ?2",
        };
        let mut stmt = self.conn.prepare_cached(sql)?;
        let rows = stmt.query_map(params![prefix, limit as i64], |r| r.get(0))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Runs, newest first, optionally of one session.
    pub fn list_runs(
        &self,
        session: Option<&str>,
        limit: u64,
        offset: u64,
    ) -> Result<RunList, StoreError> {
        let total: i64 = self.conn.query_row(
            "SELECT COUNT(*) FROM runs WHERE (?1 IS NULL OR session_id = ?1)",
            params![session],
            |r| r.get(0),
        )?;
        let mut stmt = self.conn.prepare(&format!(
            "SELECT {} FROM runs WHERE (?1 IS NULL OR session_id = ?1)
             ORDER BY seq DESC LIMIT ?2 OFFSET ?3",
            run_columns()
        ))?;
        let rows = stmt.query_map(params![session, limit as i64, offset as i64], run_from_row)?;
        let mut runs = Vec::new();
        for row in rows {
            runs.push(finish_run(row?)?);
        }
        Ok(RunList {
            runs,
            total: total.max(0) as u64,
            limit,
            offset,
        })
    }

    /// One run.
    pub fn run(&self, id: &str) -> Result<Option<RunInfo>, StoreError> {
        let row = self
            .conn
            .query_row(
                &format!("SELECT {} FROM runs WHERE id = ?1", run_columns()),
                params![id],
                run_from_row,
            )
            .optional()?;
        row.map(finish_run).transpose()
    }

    /// Up to `limit` samples of a run from step `from_k` on, in step order (one short read
    /// transaction per page, so a slow export never holds the WAL back for long).
    pub fn samples_from(
        &self,
        id: &str,
        from_k: u64,
        limit: usize,
    ) -> Result<Vec<Sample>, StoreError> {
        let seq: Option<i64> = self
            .conn
            .prepare_cached("SELECT seq FROM runs WHERE id = ?1")?
            .query_row(params![id], |r| r.get(0))
            .optional()?;
        let Some(seq) = seq else {
            return Ok(Vec::new());
        };
        let from = i64::try_from(from_k).unwrap_or(i64::MAX);
        let mut out = Vec::with_capacity(limit.min(EXPORT_RESERVE));
        // The batch holding `from_k` starts at or before it; the ones after follow in order.
        let start: i64 = self
            .conn
            .prepare_cached(
                "SELECT COALESCE(MAX(k0), 0) FROM sample_batches WHERE run = ?1 AND k0 <= ?2",
            )?
            .query_row(params![seq, from], |r| r.get(0))?;
        let mut stmt = self.conn.prepare_cached(
            "SELECT data FROM sample_batches WHERE run = ?1 AND k0 >= ?2 ORDER BY k0",
        )?;
        let mut rows = stmt.query(params![seq, start])?;
        while out.len() < limit {
            let Some(row) = rows.next()? else { break };
            let blob = row.get_ref(0)?.as_blob().map_err(|e| {
                rusqlite::Error::FromSqlConversionFailure(0, rusqlite::types::Type::Blob, e.into())
            })?;
            crate::batch::decode_into(blob, from_k, limit, &mut out)?;
        }
        drop(rows);
        if out.is_empty() {
            // A run recorded before the batch format: one row per sample.
            let mut stmt = self.conn.prepare_cached(
                "SELECT k, t, x0, x1, x2, x3, xh0, xh1, xh2, xh3, y0, y1, r0, r1, r2, r3, u
                 FROM samples WHERE run = ?1 AND k >= ?2 ORDER BY k LIMIT ?3",
            )?;
            let lim = i64::try_from(limit).unwrap_or(i64::MAX);
            let rows = stmt.query_map(params![seq, from, lim], sample_from_row)?;
            for r in rows {
                out.push(r?);
            }
        }
        Ok(out)
    }

    /// Every sample of a run, in step order.
    pub fn samples(&self, id: &str) -> Result<Vec<Sample>, StoreError> {
        self.samples_from(id, 0, usize::MAX)
    }

    /// The torque at A of every sample of a run (N·m, in step order), for a run that
    /// recorded one (an import whose file had it); `None` otherwise.
    pub fn torque2(&self, id: &str) -> Result<Option<Vec<f64>>, StoreError> {
        let blob: Option<Vec<u8>> = self
            .conn
            .prepare_cached(
                "SELECT t.data FROM run_torque2 t JOIN runs r ON r.seq = t.run WHERE r.id = ?1",
            )?
            .query_row(params![id], |r| r.get(0))
            .optional()?;
        Ok(blob.map(|b| {
            b.chunks_exact(8)
                .map(|c| {
                    let mut a = [0u8; 8];
                    a.copy_from_slice(c);
                    f64::from_le_bytes(a)
                })
                .collect()
        }))
    }

    /// Devices stored by an earlier process, oldest first. A row that does not parse is
    /// skipped with a warning (it stays in the store).
    pub fn devices(&self) -> Result<Vec<StoredDevice>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT id, created_ms, config FROM devices ORDER BY created_ms, id")?;
        let rows = stmt.query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, String>(2)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, created_ms, config) = row?;
            match serde_json::from_str(&config) {
                Ok(config) => out.push(StoredDevice {
                    id,
                    created_ms,
                    config,
                }),
                Err(e) => {
                    tracing::warn!(device = %id, error = %e, "a stored device is unreadable; skipped")
                }
            }
        }
        Ok(out)
    }

    /// Sessions stored by an earlier process.
    pub fn sessions(&self) -> Result<Vec<StoredSession>, StoreError> {
        let mut stmt = self.conn.prepare(
            "SELECT id, created_ms, plant, real_time_factor, config, owner, commands
             FROM sessions ORDER BY created_ms",
        )?;
        let rows = stmt.query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get(1)?,
                r.get(2)?,
                r.get(3)?,
                r.get::<_, String>(4)?,
                r.get::<_, Option<String>>(5)?,
                r.get::<_, Option<String>>(6)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, created_ms, plant, real_time_factor, config, owner, commands) = row?;
            out.push(StoredSession {
                id,
                created_ms,
                plant,
                real_time_factor,
                config: serde_json::from_str(&config)?,
                owner: owner.unwrap_or_else(|| ANONYMOUS.to_string()),
                commands: match commands {
                    Some(c) => serde_json::from_str(&c)?,
                    None => SessionCommands::default(),
                },
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    /// A store from before the `devices` table keeps its data and gains the table.
    #[test]
    fn an_older_store_gains_the_devices_table_and_keeps_its_sessions() {
        let dir = std::env::temp_dir().join(format!("pendulab-migrate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, 4).unwrap();
        store
            .send_blocking(StoreMsg::SessionUpsert {
                id: "s1".into(),
                created_ms: 1,
                plant: "simulated".into(),
                real_time_factor: 1.0,
                config: Box::default(),
                owner: "alice".into(),
                commands: SessionCommands::default(),
            })
            .unwrap();
        store.close();
        drop(store);
        // What an earlier version made: no devices table.
        let conn = open_conn(&dir.join(DB_FILE)).unwrap();
        conn.execute_batch("DROP TABLE devices").unwrap();
        drop(conn);
        let store = Store::open(&dir, 4).unwrap();
        let r = store.reader().unwrap();
        assert_eq!(r.sessions().unwrap()[0].owner, "alice");
        assert!(r.devices().unwrap().is_empty());
        let config = CreateDevice {
            url: "udp://127.0.0.1:9".into(),
            name: Some("bench rig".into()),
            ..CreateDevice::default()
        };
        for (id, ms) in [("d2", 20), ("d1", 10), ("gone", 30)] {
            store
                .send_blocking(StoreMsg::DeviceUpsert {
                    id: id.into(),
                    created_ms: ms,
                    config: Box::new(config.clone()),
                })
                .unwrap();
        }
        store
            .send_blocking(StoreMsg::DeviceDelete { id: "gone".into() })
            .unwrap();
        store.close();
        drop((r, store));
        let store = Store::open(&dir, 4).unwrap();
        let devices = store.reader().unwrap().devices().unwrap();
        let ids: Vec<_> = devices.iter().map(|d| d.id.as_str()).collect();
        assert_eq!(ids, ["d1", "d2"], "oldest first, the deleted one gone");
        assert_eq!(devices[0].config, config);
        store.close();
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn one_store_per_data_directory() {
        let dir = std::env::temp_dir().join(format!("pendulab-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let first = Store::open(&dir, 4).expect("the first store opens");
        match Store::open(&dir, 4) {
            Err(StoreError::InUse { holder, .. }) => {
                assert_eq!(holder, format!("pid {}", std::process::id()))
            }
            Err(other) => panic!("{other}"),
            Ok(_) => panic!("a second store opened the same directory"),
        }
        first.close();
        drop(first);
        let again = Store::open(&dir, 4).expect("free again once the first is gone");
        again.close();
        drop(again);
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn sample(k: u64) -> Sample {
        let v = |i: u64| ((k * 17 + i) as f64 * 0.37).sin() / 3.0;
        Sample {
            k,
            t: k as f64 * 1e-3,
            x: [v(1), v(2), v(3), v(4)],
            x_hat: [v(5), v(6), v(7), v(8)],
            y: [v(9), v(10)],
            r: [v(11), v(12), v(13), v(14)],
            u: v(15),
        }
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("pendulab-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn start(store: &Store, id: &str) {
        store
            .send_blocking(StoreMsg::RunStart {
                id: id.into(),
                session_id: None,
                kind: RunKind::Batch,
                plant: "simulated".into(),
                started_ms: 1,
                config: Box::default(),
            })
            .unwrap();
    }

    #[test]
    fn batches_read_back_bit_for_bit_from_any_step() {
        let dir = temp_dir("batches");
        let store = Store::open(&dir, 8).unwrap();
        start(&store, "r1");
        let all: Vec<Sample> = (0..1_050).map(sample).collect();
        for chunk in all.chunks(100) {
            store
                .send_blocking(StoreMsg::Samples {
                    run_id: "r1".into(),
                    samples: chunk.to_vec(),
                })
                .unwrap();
        }
        store.close();
        drop(store);
        let store = Store::open(&dir, 8).unwrap();
        let r = store.reader().unwrap();
        assert_eq!(r.samples("r1").unwrap(), all);
        // A page that starts inside a batch and ends inside another.
        assert_eq!(
            r.samples_from("r1", 150, 301).unwrap(),
            all[150..451].to_vec()
        );
        assert_eq!(
            r.samples_from("r1", 1_049, 10).unwrap(),
            all[1_049..].to_vec()
        );
        assert!(r.samples_from("r1", 1_050, 10).unwrap().is_empty());
        assert!(r.samples_from("nope", 0, 10).unwrap().is_empty());
        // A run still marked running was recovered with its count.
        assert_eq!(r.run("r1").unwrap().unwrap().samples, 1_050);
        store.close();
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn runs_stored_a_row_per_sample_still_read() {
        let dir = temp_dir("legacy");
        std::fs::create_dir_all(&dir).unwrap();
        // A store as the row-per-sample version wrote it.
        {
            let conn = open_conn(&dir.join(DB_FILE)).unwrap();
            conn.execute_batch(SCHEMA).unwrap();
            conn.execute(
                "INSERT INTO runs (id, kind, plant, state, started_ms, ended_ms, config)
                 VALUES ('old', 'batch', 'simulated', 'finished', 1, 2, '{}')",
                [],
            )
            .unwrap();
            let mut stmt = conn
                .prepare("INSERT INTO samples VALUES (1, ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17)")
                .unwrap();
            for k in 0..250 {
                let s = sample(k);
                stmt.execute(params![
                    s.k as i64, s.t, s.x[0], s.x[1], s.x[2], s.x[3], s.x_hat[0], s.x_hat[1],
                    s.x_hat[2], s.x_hat[3], s.y[0], s.y[1], s.r[0], s.r[1], s.r[2], s.r[3], s.u
                ])
                .unwrap();
            }
        }
        let store = Store::open(&dir, 8).unwrap();
        let r = store.reader().unwrap();
        let want: Vec<Sample> = (0..250).map(sample).collect();
        assert_eq!(r.samples("old").unwrap(), want);
        assert_eq!(
            r.samples_from("old", 200, 20).unwrap(),
            want[200..220].to_vec()
        );
        assert_eq!(r.run("old").unwrap().unwrap().samples, 250);
        store.close();
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
