//! The server's options: defaults, an optional TOML file, `PENDULAB_*` variables and flags.
//!
//! Precedence, lowest first: built-in defaults, the TOML file (`--config FILE`), then each
//! flag or its environment variable (clap merges those two: a flag beats its variable).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The shards' SCHED_FIFO priority unless told otherwise: mid-range, as ros2_control's
/// default; above every normal thread, below the kernel's own RT threads' usual 99.
pub const DEFAULT_RT_PRIORITY: u8 = 50;

/// Where the shard threads run (`--rt-cpus`, `rt_cpus` in the file).
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(try_from = "RtCpusInFile")]
pub enum RtCpus {
    /// Pinned to [`pendulab_lab::rt::auto_shard_cpus`] (the first CPU of two) when the
    /// process may use two or more CPUs and SCHED_FIFO is granted; otherwise not pinned.
    #[default]
    Auto,
    /// Not pinned: the scheduler places every thread.
    Unpinned,
    /// Pinned to these CPUs.
    List(Vec<usize>),
}

impl RtCpus {
    /// `List`, or `Unpinned` for no CPU.
    pub fn from_cpus(cpus: Vec<usize>) -> RtCpus {
        if cpus.is_empty() {
            RtCpus::Unpinned
        } else {
            RtCpus::List(cpus)
        }
    }
}

impl std::str::FromStr for RtCpus {
    type Err = String;

    fn from_str(s: &str) -> Result<RtCpus, String> {
        match s.trim() {
            "auto" => Ok(RtCpus::Auto),
            "none" => Ok(RtCpus::Unpinned),
            list => pendulab_lab::rt::parse_cpus(list)
                .map(RtCpus::from_cpus)
                .ok_or_else(|| {
                    format!("`{s}`: give `auto`, `none` or CPU numbers separated by commas (0,1)")
                }),
        }
    }
}

/// `rt_cpus` as a TOML file may spell it: `"auto"`, `"none"` or `[0]`.
#[derive(Deserialize)]
#[serde(untagged)]
enum RtCpusInFile {
    Word(String),
    Cpus(Vec<usize>),
}

impl TryFrom<RtCpusInFile> for RtCpus {
    type Error = String;

    fn try_from(v: RtCpusInFile) -> Result<RtCpus, String> {
        match v {
            RtCpusInFile::Word(w) if w == "auto" || w == "none" => w.parse(),
            RtCpusInFile::Word(w) => Err(format!(
                "rt_cpus `{w}`: give \"auto\", \"none\" or a list of CPU numbers ([0])"
            )),
            RtCpusInFile::Cpus(cpus) => Ok(RtCpus::from_cpus(cpus)),
        }
    }
}

/// Everything [`crate::run`] needs to know.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Address to listen on; port 0 picks a free one (the bound address is logged).
    pub listen: SocketAddr,
    /// Directory of the run store (`pendulab.sqlite` inside), created on first start.
    pub data_dir: PathBuf,
    /// This node's name (zenoh key expressions, logs); default: the host name.
    pub node: String,
    /// Request bodies larger than this get 413.
    pub max_body_bytes: usize,
    /// Sessions that may exist at once; creating more gets 429.
    pub max_sessions: usize,
    /// Control periods a single run may have (batch or real time); more is a 422.
    pub max_run_steps: u64,
    /// Real-time shard threads that drive the sessions; 0 picks one per two cores (at least
    /// one), so a core is left to HTTP, telemetry and the recorder.
    pub rt_threads: usize,
    /// How long before a deadline the loop stops sleeping and starts spinning (µs).
    pub spin_margin_us: u64,
    /// SCHED_FIFO priority (1..=99) of the shard threads; 0 keeps the normal scheduler.
    /// Asked for by default; without CAP_SYS_NICE (or an RLIMIT_RTPRIO) the server warns
    /// once and runs under the normal scheduler. `/healthz` → `rt` says what it got.
    pub rt_priority: u8,
    /// Lock the process's memory (`mlockall`) where that cannot make allocations fail
    /// (CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK), so no page fault lands in a period.
    pub mlockall: bool,
    /// Where the shard threads run: `auto` (pinned where SCHED_FIFO is granted on two or
    /// more CPUs), `none`, or a list of CPUs; the rest of the server (HTTP, telemetry
    /// encoding, the recorder, zenoh) then runs on the other CPUs.
    pub rt_cpus: RtCpus,
    /// Capacity of the recorder's queue, in sample batches (a full queue backs up in the
    /// loop's own buffer; samples are never dropped).
    pub recorder_queue_batches: usize,
    /// zenoh: the `[zenoh]` table (see [`crate::zenoh_link::conf`]).
    pub zenoh: crate::zenoh_link::ZenohOptions,
    /// Turn token checks off (one user on a laptop); the server says so loudly at start.
    pub no_auth: bool,
    /// Let reads and streams through without a token, as the `public` observer.
    pub public_read: bool,
    /// Origins besides the server's own whose pages may act on it (`scheme://host[:port]`).
    pub allowed_origins: Vec<String>,
    /// The base URL other nodes' dashboards link to (`scheme://host[:port][/path]`), put
    /// on `pendulab/<node>/info`; default: `http://` and the bound address (the host name
    /// when it listens on every address).
    pub public_url: Option<String>,
    /// Requests per second per token below admin.
    pub rate_limit_per_s: u32,
    /// Requests at once per token below admin, before the rate applies.
    pub rate_limit_burst: u32,
    /// Open WebSockets per token below admin.
    pub max_streams_per_token: usize,
    /// Sessions one owner below admin may hold at once.
    pub max_sessions_per_owner: usize,
    /// Connections open at once; 0 picks the descriptor limit less 128.
    pub max_connections: usize,
    /// Longest wait for a request head (and between requests on a kept-alive connection), s.
    pub header_timeout_s: f64,
    /// Devices that may be registered at once (each holds a link: two threads and a socket
    /// or port; `/metrics` labels device series by id).
    pub max_devices: usize,
    /// Serve the test hooks (`POST /api/v1/test/sessions/{id}/freeze`, admin only): for
    /// end-to-end tests of a stalled loop. Off unless asked for; never in the OpenAPI.
    pub test_hooks: bool,
    /// Worker threads of the design-study pool; 0 means one per core.
    pub study_threads: usize,
    /// Start the study workers at the lowest priority (SCHED_BATCH, nice 19).
    pub study_low_priority: bool,
    /// Ceiling of samples owed to the recorder, in MiB: new runs are refused (503) above a
    /// quarter of it, and running runs stop ("recorder overloaded") at it.
    pub recorder_backlog_mb: u64,
    /// Bytes one stream subscriber may have queued (messages beyond: its oldest dropped).
    pub stream_buffer_kb: usize,
    /// Bytes all stream subscribers together may have queued, in MiB; each gets an equal
    /// share when they are many.
    pub stream_budget_mb: usize,
    /// Open WebSockets (stream and Foxglove) on one session, whoever holds them.
    pub max_streams_per_session: usize,
    /// Open WebSockets on the whole server, whoever holds them.
    pub max_streams: usize,
    /// HTTPS: the certificate chain (PEM, leaf first); with [`Config::tls_key`], every
    /// connection (REST, WebSockets, the dashboard) is TLS.
    pub tls_cert: Option<PathBuf>,
    /// HTTPS: the private key of [`Config::tls_cert`] (PEM).
    pub tls_key: Option<PathBuf>,
    /// HTTPS with mutual TLS: clients must show a certificate this CA (PEM) signed.
    pub tls_client_ca: Option<PathBuf>,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("./pendulab-data"),
            node: default_node(),
            max_body_bytes: 256 * 1024,
            max_sessions: 256,
            max_run_steps: 5_000_000,
            rt_threads: 0,
            spin_margin_us: 150,
            rt_priority: DEFAULT_RT_PRIORITY,
            mlockall: true,
            rt_cpus: RtCpus::Auto,
            recorder_queue_batches: 16_384,
            zenoh: crate::zenoh_link::ZenohOptions::default(),
            no_auth: false,
            public_read: false,
            allowed_origins: Vec::new(),
            public_url: None,
            rate_limit_per_s: 100,
            rate_limit_burst: 200,
            max_streams_per_token: 32,
            max_sessions_per_owner: 16,
            max_connections: 0,
            header_timeout_s: 10.0,
            max_devices: pendulab_lab::devices::DEFAULT_MAX_DEVICES,
            test_hooks: false,
            study_threads: 0,
            study_low_priority: true,
            recorder_backlog_mb: 256,
            stream_buffer_kb: 1024,
            stream_budget_mb: 64,
            max_streams_per_session: 256,
            max_streams: 1024,
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
        }
    }
}

/// Why the configuration could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The TOML file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML file is not a valid configuration.
    #[error("invalid config file {path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML error.
        source: toml::de::Error,
    },
    /// A value is out of its range.
    #[error("invalid option {name}: {message}")]
    Invalid {
        /// The option.
        name: &'static str,
        /// The rule.
        message: &'static str,
    },
}

impl Config {
    /// Reads a TOML file (every key optional, unknown keys rejected).
    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Checks the limits.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |name, message| Err(ConfigError::Invalid { name, message });
        if self.max_body_bytes < 1024 {
            return bad("max_body_bytes", "must be at least 1024");
        }
        if self.max_sessions == 0 {
            return bad("max_sessions", "must be at least 1");
        }
        if self.max_run_steps == 0 {
            return bad("max_run_steps", "must be at least 1");
        }
        if !(1..=1024).contains(&self.max_devices) {
            return bad("max_devices", "must be in 1..=1024");
        }
        if self.spin_margin_us > 10_000 {
            return bad("spin_margin_us", "must be at most 10000");
        }
        if self.rt_priority > 99 {
            return bad("rt_priority", "must be 0 (off) or 1..=99");
        }
        if self.recorder_queue_batches == 0 {
            return bad("recorder_queue_batches", "must be at least 1");
        }
        if let RtCpus::List(cpus) = &self.rt_cpus {
            let allowed = pendulab_lab::rt::current_cpus();
            if !allowed.is_empty() {
                if cpus.iter().any(|c| !allowed.contains(c)) {
                    return bad("rt_cpus", "each must be a CPU this process may use");
                }
                if allowed.iter().all(|c| cpus.contains(c)) {
                    return bad(
                        "rt_cpus",
                        "must leave at least one CPU to the rest of the server",
                    );
                }
            }
        }
        if self.zenoh.enabled && !pendulab_protocol::keys::is_valid_chunk(&self.node) {
            return bad(
                "node",
                "must be usable as a zenoh key chunk: no '/', '*', '$', '#', '?' or spaces",
            );
        }
        if self.rate_limit_per_s == 0 || self.rate_limit_burst == 0 {
            return bad(
                "rate_limit_per_s",
                "rate_limit_per_s and rate_limit_burst must be at least 1",
            );
        }
        if self.max_streams_per_token == 0 {
            return bad("max_streams_per_token", "must be at least 1");
        }
        if !(self.header_timeout_s.is_finite() && (0.1..=3600.0).contains(&self.header_timeout_s)) {
            return bad("header_timeout_s", "must be within 0.1..=3600");
        }
        if self.max_sessions_per_owner == 0 {
            return bad("max_sessions_per_owner", "must be at least 1");
        }
        if !(1..=65_536).contains(&self.recorder_backlog_mb) {
            return bad("recorder_backlog_mb", "must be within 1..=65536");
        }
        if !(16..=1_048_576).contains(&self.stream_buffer_kb) {
            return bad("stream_buffer_kb", "must be within 16..=1048576");
        }
        if !(1..=65_536).contains(&self.stream_budget_mb) {
            return bad("stream_budget_mb", "must be within 1..=65536");
        }
        if self.max_streams_per_session == 0 || self.max_streams == 0 {
            return bad(
                "max_streams",
                "max_streams and max_streams_per_session must be at least 1",
            );
        }
        if let Some(o) = self
            .allowed_origins
            .iter()
            .find(|o| !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/'))
        {
            let _ = o;
            return bad(
                "allowed_origins",
                "each must be scheme://host[:port] with http or https and no path",
            );
        }
        if let Some(u) = &self.public_url {
            if !public_url_ok(u) {
                return bad(
                    "public_url",
                    "must be http://host[:port][/path] or https://…, with no query, fragment or trailing '/'",
                );
            }
        }
        if let Err(message) = self.zenoh.check() {
            return bad("zenoh", message);
        }
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => return bad(
                "--tls-cert (tls_cert)",
                "needs --tls-key (tls_key), the certificate's private key: give both or neither",
            ),
            (None, Some(_)) => return bad(
                "--tls-key (tls_key)",
                "needs --tls-cert (tls_cert), the certificate it belongs to: give both or neither",
            ),
            _ => {}
        }
        if self.tls_client_ca.is_some() && self.tls_cert.is_none() {
            return bad(
                "--tls-client-ca (tls_client_ca)",
                "needs --tls-cert and --tls-key: client certificates are asked for only over TLS",
            );
        }
        Ok(())
    }

    /// `https` when the server speaks TLS, else `http`.
    pub fn scheme(&self) -> &'static str {
        if self.tls_cert.is_some() {
            "https"
        } else {
            "http"
        }
    }

    /// What the shards ask the OS for.
    pub fn rt_options(&self) -> pendulab_lab::rt::RtOptions {
        pendulab_lab::rt::RtOptions {
            priority: self.rt_priority,
            lock_memory: self.mlockall,
            shard_cpus: self.shard_cpus(),
        }
    }

    /// The CPUs the shard threads are pinned to (empty: not pinned). `auto` reads the CPUs
    /// the calling thread may use and tries SCHED_FIFO in a throwaway thread: a shard at
    /// normal priority gains nothing from a CPU it does not have to itself, and loses the
    /// scheduler's freedom to move it to an idle one.
    pub fn shard_cpus(&self) -> Vec<usize> {
        match &self.rt_cpus {
            RtCpus::Unpinned => Vec::new(),
            RtCpus::List(cpus) => cpus.clone(),
            RtCpus::Auto => {
                if self.rt_priority == 0 || !pendulab_lab::rt::fifo_allowed(self.rt_priority) {
                    return Vec::new();
                }
                pendulab_lab::rt::auto_shard_cpus(
                    &pendulab_lab::rt::current_cpus(),
                    self.shard_count(),
                )
            }
        }
    }

    /// The number of real-time shard threads to start.
    pub fn shard_count(&self) -> usize {
        if self.rt_threads > 0 {
            self.rt_threads
        } else {
            // On 2 cores, 100 sessions: one SCHED_FIFO shard missed 0.10 % beside a 0.06 %
            // empty loop; two missed 0.52 % beside 0.22 % with 41 ms period stalls (both
            // cores under FIFO starve the recorder and the runtime the shards feed).
            let cores = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1);
            (cores / 2).max(1)
        }
    }
}

/// Whether `u` can be the base of the node's URLs: http(s), a host, no query or fragment,
/// no trailing `/`.
fn public_url_ok(u: &str) -> bool {
    let Some(rest) = u
        .strip_prefix("http://")
        .or_else(|| u.strip_prefix("https://"))
    else {
        return false;
    };
    let host = rest.split('/').next().unwrap_or_default();
    !host.is_empty()
        && !u.ends_with('/')
        && !u.contains(['?', '#'])
        && !u.chars().any(|c| c.is_whitespace() || c.is_control())
}

/// The URL a node advertises: `public_url`, else its scheme and the bound address (the host
/// name in place of an unspecified address).
pub fn advertised_url(public_url: Option<&str>, scheme: &str, bound: SocketAddr) -> String {
    if let Some(u) = public_url {
        return u.to_string();
    }
    if bound.ip().is_unspecified() {
        format!("{scheme}://{}:{}", default_node(), bound.port())
    } else {
        format!("{scheme}://{bound}")
    }
}

/// The host name (from the kernel), or `pendulab` when it cannot be read.
pub fn default_node() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()))
        .unwrap_or_else(|| "pendulab".to_string())
}

/// Command-line flags; each has a `PENDULAB_*` variable.
#[derive(Debug, Clone, Default, clap::Parser)]
#[command(
    name = "pendulab-server",
    version,
    about = "pendulab's lab server: sessions, the 1 kHz loop, the run store"
)]
pub struct Args {
    /// TOML file with any of the options below (flags and variables override it).
    #[arg(long, env = "PENDULAB_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Address to listen on [default: 127.0.0.1:8080]; port 0 picks a free port.
    #[arg(long, env = "PENDULAB_LISTEN", value_name = "ADDR:PORT")]
    pub listen: Option<SocketAddr>,
    /// Data directory [default: ./pendulab-data].
    #[arg(long, env = "PENDULAB_DATA_DIR", value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
    /// Node name [default: the host name].
    #[arg(long, env = "PENDULAB_NODE", value_name = "NAME")]
    pub node: Option<String>,
    /// Largest request body in bytes [default: 262144].
    #[arg(long, env = "PENDULAB_MAX_BODY_BYTES", value_name = "BYTES")]
    pub max_body_bytes: Option<usize>,
    /// Sessions that may exist at once [default: 256].
    #[arg(long, env = "PENDULAB_MAX_SESSIONS", value_name = "N")]
    pub max_sessions: Option<usize>,
    /// Control periods one run may have [default: 5000000].
    #[arg(long, env = "PENDULAB_MAX_RUN_STEPS", value_name = "N")]
    pub max_run_steps: Option<u64>,
    /// Real-time shard threads; 0 = one per two cores, at least one [default: 0].
    #[arg(long, env = "PENDULAB_RT_THREADS", value_name = "N")]
    pub rt_threads: Option<usize>,
    /// Spin this long before each deadline, in µs [default: 150].
    #[arg(long, env = "PENDULAB_SPIN_MARGIN_US", value_name = "US")]
    pub spin_margin_us: Option<u64>,
    /// SCHED_FIFO priority 1..=99 for the real-time threads; 0 = off [default: 50].
    #[arg(long, env = "PENDULAB_RT_PRIORITY", value_name = "N")]
    pub rt_priority: Option<u8>,
    /// No real-time scheduling: no SCHED_FIFO and no mlockall (e.g. on a shared laptop).
    #[arg(long, env = "PENDULAB_NO_RT", conflicts_with = "rt_priority")]
    pub no_rt: bool,
    /// Pin the real-time shard threads to these CPUs (comma-separated) and keep the rest of
    /// the server off them; `auto`: the first CPU of two when SCHED_FIFO is granted on two
    /// or more CPUs; `none`: not pinned [default: auto].
    #[arg(long, env = "PENDULAB_RT_CPUS", value_name = "CPUS|auto|none")]
    pub rt_cpus: Option<RtCpus>,
    /// Recorder queue capacity in sample batches [default: 16384].
    #[arg(long, env = "PENDULAB_RECORDER_QUEUE_BATCHES", value_name = "N")]
    pub recorder_queue_batches: Option<usize>,
    /// Design-study worker threads; 0 = one per core [default: 0].
    #[arg(long, env = "PENDULAB_STUDY_THREADS", value_name = "N")]
    pub study_threads: Option<usize>,
    /// Run without zenoh.
    #[arg(long, env = "PENDULAB_NO_ZENOH")]
    pub no_zenoh: bool,
    /// A standard zenoh JSON5 config file to start from (the zenoh flags override it).
    #[arg(long, env = "PENDULAB_ZENOH_CONFIG", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// zenoh endpoint to listen on, repeatable [default: tcp/127.0.0.1:7447, or an
    /// OS-chosen port when that one is busy].
    #[arg(
        long,
        env = "PENDULAB_ZENOH_LISTEN",
        value_name = "ENDPOINT",
        value_delimiter = ','
    )]
    pub zenoh_listen: Vec<String>,
    /// zenoh endpoint (router or peer) to connect to, repeatable, e.g. tcp/router:7447.
    #[arg(
        long,
        env = "PENDULAB_ZENOH_CONNECT",
        value_name = "ENDPOINT",
        value_delimiter = ','
    )]
    pub zenoh_connect: Vec<String>,
    /// zenoh role [default: peer].
    #[arg(long, env = "PENDULAB_ZENOH_MODE", value_name = "MODE")]
    pub zenoh_mode: Option<crate::zenoh_link::ZenohMode>,
    /// Turn on zenoh multicast and gossip scouting (off by default: multicast leaves the machine).
    #[arg(long, env = "PENDULAB_ZENOH_SCOUTING")]
    pub zenoh_scouting: bool,
    /// Telemetry batches per second per session on zenoh, 1..=1000 [default: 1000].
    #[arg(long, env = "PENDULAB_ZENOH_BATCH_HZ", value_name = "HZ")]
    pub zenoh_batch_hz: Option<f64>,
    /// No tokens: anyone who reaches the port may do anything. For one user on a laptop.
    #[arg(long, env = "PENDULAB_NO_AUTH")]
    pub no_auth: bool,
    /// Reads and streams need no token (as the `public` observer); acting still does.
    #[arg(long, env = "PENDULAB_PUBLIC_READ")]
    pub public_read: bool,
    /// Origins besides the server's own whose pages may act on it, comma-separated
    /// (e.g. http://dash.lab:3000).
    #[arg(
        long,
        env = "PENDULAB_ALLOWED_ORIGINS",
        value_name = "ORIGIN",
        value_delimiter = ','
    )]
    pub allowed_origins: Vec<String>,
    /// The base URL other nodes' dashboards link to [default: http:// and the bound address].
    #[arg(long, env = "PENDULAB_PUBLIC_URL", value_name = "URL")]
    pub public_url: Option<String>,
    /// Requests per second per token below admin [default: 100].
    #[arg(long, env = "PENDULAB_RATE_LIMIT_PER_S", value_name = "N")]
    pub rate_limit_per_s: Option<u32>,
    /// Requests at once per token below admin before the rate applies [default: 200].
    #[arg(long, env = "PENDULAB_RATE_LIMIT_BURST", value_name = "N")]
    pub rate_limit_burst: Option<u32>,
    /// Open WebSockets per token below admin [default: 32].
    #[arg(long, env = "PENDULAB_MAX_STREAMS_PER_TOKEN", value_name = "N")]
    pub max_streams_per_token: Option<usize>,
    /// Sessions one owner below admin may hold at once [default: 16].
    #[arg(long, env = "PENDULAB_MAX_SESSIONS_PER_OWNER", value_name = "N")]
    pub max_sessions_per_owner: Option<usize>,
    /// Connections open at once; more are refused with 503 [default: 0 = the
    /// open-file limit less 128].
    #[arg(long, env = "PENDULAB_MAX_CONNECTIONS", value_name = "N")]
    pub max_connections: Option<usize>,
    /// Seconds a client has to send a whole request head, and may idle between requests on
    /// a kept-alive connection [default: 10].
    #[arg(long, env = "PENDULAB_HEADER_TIMEOUT_S", value_name = "S")]
    pub header_timeout_s: Option<f64>,
    /// Devices that may be registered at once [default: 32].
    #[arg(long, env = "PENDULAB_MAX_DEVICES", value_name = "N")]
    pub max_devices: Option<usize>,
    /// Serve the test hooks (an admin may freeze a session's loop), for end-to-end tests;
    /// never on a lab with real rigs.
    #[arg(long, env = "PENDULAB_TEST_HOOKS")]
    pub test_hooks: bool,
    /// MiB of samples the recorder may owe: new runs are refused above a quarter, running
    /// runs stop at it [default: 256].
    #[arg(long, env = "PENDULAB_RECORDER_BACKLOG_MB", value_name = "MIB")]
    pub recorder_backlog_mb: Option<u64>,
    /// KiB one stream subscriber may have queued [default: 1024].
    #[arg(long, env = "PENDULAB_STREAM_BUFFER_KB", value_name = "KIB")]
    pub stream_buffer_kb: Option<usize>,
    /// MiB all stream subscribers together may have queued [default: 64].
    #[arg(long, env = "PENDULAB_STREAM_BUDGET_MB", value_name = "MIB")]
    pub stream_budget_mb: Option<usize>,
    /// Open WebSockets on one session [default: 256].
    #[arg(long, env = "PENDULAB_MAX_STREAMS_PER_SESSION", value_name = "N")]
    pub max_streams_per_session: Option<usize>,
    /// Open WebSockets on the server [default: 1024].
    #[arg(long, env = "PENDULAB_MAX_STREAMS", value_name = "N")]
    pub max_streams: Option<usize>,
    /// Serve HTTPS (REST, WebSockets, dashboard) with this certificate chain (PEM, leaf
    /// first); needs --tls-key.
    #[arg(long, env = "PENDULAB_TLS_CERT", value_name = "PEM")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM); needs --tls-cert.
    #[arg(long, env = "PENDULAB_TLS_KEY", value_name = "PEM")]
    pub tls_key: Option<PathBuf>,
    /// Mutual TLS: refuse every HTTPS client without a certificate this CA (PEM) signed.
    #[arg(long, env = "PENDULAB_TLS_CLIENT_CA", value_name = "PEM")]
    pub tls_client_ca: Option<PathBuf>,
    /// zenoh over TLS: the CA (PEM) that signed the router's and the nodes' certificates;
    /// peers and routers this node connects to, and nodes that connect to it, must show one.
    #[arg(long, env = "PENDULAB_ZENOH_TLS_CA", value_name = "PEM")]
    pub zenoh_tls_ca: Option<PathBuf>,
    /// zenoh over TLS: this node's certificate (PEM), shown on tls/ links it listens on and
    /// connects with (mutual TLS); needs --zenoh-tls-key and --zenoh-tls-ca.
    #[arg(long, env = "PENDULAB_ZENOH_TLS_CERT", value_name = "PEM")]
    pub zenoh_tls_cert: Option<PathBuf>,
    /// zenoh over TLS: the private key of --zenoh-tls-cert (PEM).
    #[arg(long, env = "PENDULAB_ZENOH_TLS_KEY", value_name = "PEM")]
    pub zenoh_tls_key: Option<PathBuf>,
}

impl Args {
    /// Defaults, then the file, then flags and variables; checked.
    pub fn resolve(&self) -> Result<Config, ConfigError> {
        let mut c = match &self.config {
            Some(path) => Config::from_file(path)?,
            None => Config::default(),
        };
        if let Some(v) = self.listen {
            c.listen = v;
        }
        if let Some(v) = &self.data_dir {
            c.data_dir = v.clone();
        }
        if let Some(v) = &self.node {
            c.node = v.clone();
        }
        if let Some(v) = self.max_body_bytes {
            c.max_body_bytes = v;
        }
        if let Some(v) = self.max_sessions {
            c.max_sessions = v;
        }
        if let Some(v) = self.max_run_steps {
            c.max_run_steps = v;
        }
        if let Some(v) = self.max_devices {
            c.max_devices = v;
        }
        if self.test_hooks {
            c.test_hooks = true;
        }
        if let Some(v) = self.rt_threads {
            c.rt_threads = v;
        }
        if let Some(v) = self.spin_margin_us {
            c.spin_margin_us = v;
        }
        if let Some(v) = self.rt_priority {
            c.rt_priority = v;
        }
        if self.no_rt {
            c.rt_priority = 0;
            c.mlockall = false;
        }
        if let Some(v) = &self.rt_cpus {
            c.rt_cpus = v.clone();
        }
        if let Some(v) = self.recorder_queue_batches {
            c.recorder_queue_batches = v;
        }
        if let Some(v) = self.study_threads {
            c.study_threads = v;
        }
        if self.no_zenoh {
            c.zenoh.enabled = false;
        }
        if let Some(v) = &self.zenoh_config {
            c.zenoh.config = Some(v.clone());
        }
        if !self.zenoh_listen.is_empty() {
            c.zenoh.listen = self.zenoh_listen.clone();
        }
        if !self.zenoh_connect.is_empty() {
            c.zenoh.connect = self.zenoh_connect.clone();
        }
        if let Some(v) = self.zenoh_mode {
            c.zenoh.mode = Some(v);
        }
        if self.zenoh_scouting {
            c.zenoh.scouting = true;
        }
        if let Some(v) = self.zenoh_batch_hz {
            c.zenoh.batch_hz = v;
        }
        if self.no_auth {
            c.no_auth = true;
        }
        if self.public_read {
            c.public_read = true;
        }
        if !self.allowed_origins.is_empty() {
            c.allowed_origins = self.allowed_origins.clone();
        }
        if let Some(v) = &self.public_url {
            c.public_url = Some(v.clone());
        }
        if let Some(v) = self.rate_limit_per_s {
            c.rate_limit_per_s = v;
        }
        if let Some(v) = self.rate_limit_burst {
            c.rate_limit_burst = v;
        }
        if let Some(v) = self.max_streams_per_token {
            c.max_streams_per_token = v;
        }
        if let Some(v) = self.max_sessions_per_owner {
            c.max_sessions_per_owner = v;
        }
        if let Some(v) = self.max_connections {
            c.max_connections = v;
        }
        if let Some(v) = self.header_timeout_s {
            c.header_timeout_s = v;
        }
        if let Some(v) = self.recorder_backlog_mb {
            c.recorder_backlog_mb = v;
        }
        if let Some(v) = self.stream_buffer_kb {
            c.stream_buffer_kb = v;
        }
        if let Some(v) = self.stream_budget_mb {
            c.stream_budget_mb = v;
        }
        if let Some(v) = self.max_streams_per_session {
            c.max_streams_per_session = v;
        }
        if let Some(v) = self.max_streams {
            c.max_streams = v;
        }
        if let Some(v) = &self.tls_cert {
            c.tls_cert = Some(v.clone());
        }
        if let Some(v) = &self.tls_key {
            c.tls_key = Some(v.clone());
        }
        if let Some(v) = &self.tls_client_ca {
            c.tls_client_ca = Some(v.clone());
        }
        if let Some(v) = &self.zenoh_tls_ca {
            c.zenoh.tls_ca = Some(v.clone());
        }
        if let Some(v) = &self.zenoh_tls_cert {
            c.zenoh.tls_cert = Some(v.clone());
        }
        if let Some(v) = &self.zenoh_tls_key {
            c.zenoh.tls_key = Some(v.clone());
        }
        c.check()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[test]
    fn public_url_rule() {
        for ok in [
            "http://a:8080",
            "https://lab.example.org/pendulab",
            "http://10.0.0.2",
        ] {
            assert!(public_url_ok(ok), "{ok}");
        }
        for bad in [
            "a:8080",
            "http://",
            "http://a/",
            "http://a?x",
            "ftp://a",
            "http://a b",
        ] {
            assert!(!public_url_ok(bad), "{bad}");
        }
        let c = Config {
            public_url: Some("http://a/".into()),
            ..Config::default()
        };
        assert!(matches!(
            c.check(),
            Err(ConfigError::Invalid {
                name: "public_url",
                ..
            })
        ));
        let bound = SocketAddr::from(([127, 0, 0, 1], 8081));
        assert_eq!(advertised_url(None, "http", bound), "http://127.0.0.1:8081");
        assert_eq!(
            advertised_url(None, "https", bound),
            "https://127.0.0.1:8081"
        );
        assert_eq!(
            advertised_url(Some("https://x"), "http", bound),
            "https://x"
        );
    }

    #[test]
    fn rt_cpus_is_auto_none_or_a_list_on_the_command_line_and_in_the_file() {
        assert_eq!(Config::default().rt_cpus, RtCpus::Auto);
        assert_eq!("auto".parse::<RtCpus>(), Ok(RtCpus::Auto));
        assert_eq!("none".parse::<RtCpus>(), Ok(RtCpus::Unpinned));
        assert_eq!("0".parse::<RtCpus>(), Ok(RtCpus::List(vec![0])));
        assert_eq!("0, 1".parse::<RtCpus>(), Ok(RtCpus::List(vec![0, 1])));
        for bad in ["", "one", "0,", "-1", "0;1"] {
            let e = bad.parse::<RtCpus>().unwrap_err();
            assert!(e.contains("auto") && e.contains("none"), "{bad}: {e}");
        }
        let args = Args::try_parse_from(["pendulab-server", "--rt-cpus", "none"]).unwrap();
        assert_eq!(args.resolve().unwrap().rt_cpus, RtCpus::Unpinned);
        assert!(Args::try_parse_from(["pendulab-server", "--rt-cpus", "first"]).is_err());
        let file = |text: &str| toml::from_str::<Config>(text).map(|c| c.rt_cpus);
        assert_eq!(file("rt_cpus = \"auto\"").unwrap(), RtCpus::Auto);
        assert_eq!(file("rt_cpus = \"none\"").unwrap(), RtCpus::Unpinned);
        assert_eq!(file("rt_cpus = []").unwrap(), RtCpus::Unpinned);
        assert_eq!(file("rt_cpus = [1]").unwrap(), RtCpus::List(vec![1]));
        assert!(file("rt_cpus = \"0\"").is_err());
        assert!(file("rt_cpus = 0").is_err());
    }

    #[test]
    fn a_cpu_list_must_name_usable_cpus_and_leave_one_to_the_rest() {
        let allowed = pendulab_lab::rt::current_cpus();
        let with = |cpus: Vec<usize>| Config {
            rt_cpus: RtCpus::List(cpus),
            ..Config::default()
        };
        let named = |r: Result<(), ConfigError>| match r {
            Err(ConfigError::Invalid { name, .. }) => Some(name),
            _ => None,
        };
        assert_eq!(named(with(vec![100_000]).check()), Some("rt_cpus"));
        assert_eq!(named(with(allowed.clone()).check()), Some("rt_cpus"));
        if allowed.len() >= 2 {
            assert!(with(vec![allowed[0]]).check().is_ok());
        }
    }

    #[test]
    fn auto_pins_only_under_fifo() {
        let off = Config {
            rt_priority: 0,
            ..Config::default()
        };
        assert_eq!(off.shard_cpus(), Vec::<usize>::new());
        let none = Config {
            rt_cpus: RtCpus::Unpinned,
            ..Config::default()
        };
        assert_eq!(none.shard_cpus(), Vec::<usize>::new());
        let auto = Config::default();
        let expected = if pendulab_lab::rt::fifo_allowed(auto.rt_priority) {
            pendulab_lab::rt::auto_shard_cpus(&pendulab_lab::rt::current_cpus(), auto.shard_count())
        } else {
            Vec::new()
        };
        assert_eq!(auto.shard_cpus(), expected);
    }

    #[test]
    fn file_then_flags() {
        let dir = std::env::temp_dir().join(format!("pendulab-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.toml");
        std::fs::write(&path, "listen = \"127.0.0.1:9000\"\nmax_sessions = 3\n").unwrap();
        let args = Args {
            config: Some(path.clone()),
            max_sessions: Some(5),
            ..Args::default()
        };
        let c = args.resolve().unwrap();
        assert_eq!(c.listen.port(), 9000);
        assert_eq!(c.max_sessions, 5);
        std::fs::write(
            &path,
            "[zenoh]\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:7999\"]\nbatch_hz = 100\n",
        )
        .unwrap();
        let c = args.resolve().unwrap();
        assert_eq!(c.zenoh.mode, Some(crate::zenoh_link::ZenohMode::Client));
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:7999".to_string()]);
        assert_eq!(c.zenoh.batch_hz, 100.0);
        assert!(c.zenoh.enabled);
        let off = Args {
            config: Some(path.clone()),
            no_zenoh: true,
            zenoh_listen: vec!["tcp/127.0.0.1:7998".into()],
            ..Args::default()
        };
        let c = off.resolve().unwrap();
        assert!(!c.zenoh.enabled);
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7998".to_string()]);
        std::fs::write(&path, "[zenoh]\nbatch_hz = 0\n").unwrap();
        assert!(matches!(args.resolve(), Err(ConfigError::Invalid { .. })));
        std::fs::write(&path, "lisen = 1\n").unwrap();
        assert!(matches!(args.resolve(), Err(ConfigError::Parse { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
