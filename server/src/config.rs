//! The server's options: each written once in [`Config`], which yields its flag, its
//! `PENDULAB_*` variable, its TOML key, its default and its help ([`crate::options`]).
//!
//! Precedence, lowest first: the default, the TOML file (`--config FILE`), the variable,
//! the flag ([`from_command_line`]).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The shards' SCHED_FIFO priority unless told otherwise: mid-range, as ros2_control's
/// default; above every normal thread, below the kernel's own RT threads' usual 99.
pub const DEFAULT_RT_PRIORITY: u8 = 50;

/// Where the shard threads run (`--rt-cpus`, `rt_cpus` in the file).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RtCpusInFile", into = "RtCpusInFile")]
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
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum RtCpusInFile {
    Word(String),
    Cpus(Vec<usize>),
}

impl From<RtCpus> for RtCpusInFile {
    fn from(c: RtCpus) -> RtCpusInFile {
        match c {
            RtCpus::Auto => RtCpusInFile::Word("auto".into()),
            RtCpus::Unpinned => RtCpusInFile::Word("none".into()),
            RtCpus::List(cpus) => RtCpusInFile::Cpus(cpus),
        }
    }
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
///
/// Each option is written once, here: its doc is the `--help` text, its name the TOML key
/// and (in kebab case) the flag, whose variable is `PENDULAB_` and the flag in capitals;
/// its `default_value_t` is the default of all three (see [`crate::options`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Address to listen on; port 0 picks a free port (the bound address is printed).
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Data directory: the run store (`pendulab.sqlite` inside), created on first start.
    #[arg(long, value_name = "DIR", default_value = "./pendulab-data")]
    pub data_dir: PathBuf,
    /// Node name (zenoh key expressions, logs) [default: the host name].
    #[arg(long, value_name = "NAME", default_value_t = default_node(), hide_default_value = true)]
    pub node: String,
    /// Largest request body in bytes; larger ones get 413.
    #[arg(long, value_name = "BYTES", default_value_t = 256 * 1024)]
    pub max_body_bytes: usize,
    /// Sessions that may exist at once; creating more gets 429.
    #[arg(long, value_name = "N", default_value_t = 256)]
    pub max_sessions: usize,
    /// Control periods one run may have (batch or real time); more is a 422.
    #[arg(long, value_name = "N", default_value_t = 5_000_000)]
    pub max_run_steps: u64,
    /// Real-time shard threads that drive the sessions; 0 = one per two cores, at least
    /// one, so a core is left to HTTP, telemetry and the recorder.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub rt_threads: usize,
    /// Spin this long before each deadline instead of sleeping, in µs.
    #[arg(long, value_name = "US", default_value_t = 150)]
    pub spin_margin_us: u64,
    /// SCHED_FIFO priority 1..=99 for the real-time threads; 0 = off. Without CAP_SYS_NICE
    /// (or an RLIMIT_RTPRIO) the server warns once and runs under the normal scheduler;
    /// `/healthz` → `rt` says what it got.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_RT_PRIORITY)]
    pub rt_priority: u8,
    /// Lock the process's memory (`mlockall`) where that cannot make allocations fail
    /// (CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK), so no page fault lands in a period.
    /// File only; `--no-rt` turns it off.
    #[arg(skip = true)]
    pub mlockall: bool,
    /// Pin the real-time shard threads to these CPUs (comma-separated) and keep the rest of
    /// the server off them; `auto`: the first CPU of two when SCHED_FIFO is granted on two
    /// or more CPUs; `none`: not pinned.
    #[arg(long, value_name = "CPUS|auto|none", default_value = "auto")]
    pub rt_cpus: RtCpus,
    /// Recorder queue capacity in sample batches (a full queue backs up in the loop's own
    /// buffer; samples are never dropped).
    #[arg(long, value_name = "N", default_value_t = 16_384)]
    pub recorder_queue_batches: usize,
    /// zenoh: the `[zenoh]` table (see [`crate::zenoh_link::conf`]).
    #[command(flatten)]
    pub zenoh: crate::zenoh_link::ZenohOptions,
    /// No tokens: anyone who reaches the port may do anything. For one user on a laptop;
    /// the server says so loudly at start.
    #[arg(long)]
    pub no_auth: bool,
    /// Reads and streams need no token (as the `public` observer); acting still does.
    #[arg(long)]
    pub public_read: bool,
    /// Origins besides the server's own whose pages may act on it, comma-separated
    /// `scheme://host[:port]` (e.g. http://dash.lab:3000).
    #[arg(long, value_name = "ORIGIN", value_delimiter = ',')]
    pub allowed_origins: Vec<String>,
    /// The base URL other nodes' dashboards link to (`scheme://host[:port][/path]`), put on
    /// `pendulab/<node>/info`; unset: http:// and the bound address (the host name when it
    /// listens on every address).
    #[arg(long, value_name = "URL")]
    pub public_url: Option<String>,
    /// Requests per second per token below admin.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub rate_limit_per_s: u32,
    /// Requests at once per token below admin before the rate applies.
    #[arg(long, value_name = "N", default_value_t = 200)]
    pub rate_limit_burst: u32,
    /// Open WebSockets per token below admin.
    #[arg(long, value_name = "N", default_value_t = 32)]
    pub max_streams_per_token: usize,
    /// Sessions one owner below admin may hold at once.
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub max_sessions_per_owner: usize,
    /// Connections open at once, more are refused with 503; 0 = the open-file limit less 128.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub max_connections: usize,
    /// Seconds a client has to send a whole request head, and may idle between requests on
    /// a kept-alive connection.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub header_timeout_s: f64,
    /// Devices that may be registered at once (each holds a link: two threads and a socket
    /// or port; `/metrics` labels device series by id).
    #[arg(long, value_name = "N", default_value_t = pendulab_lab::devices::DEFAULT_MAX_DEVICES)]
    pub max_devices: usize,
    /// Serve the test hooks (an admin may freeze a session's loop), for end-to-end tests of
    /// a stalled loop; never on a lab with real rigs, never in the OpenAPI.
    #[arg(long)]
    pub test_hooks: bool,
    /// Design-study worker threads; 0 = one per core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub study_threads: usize,
    /// Start the study workers at the lowest priority (SCHED_BATCH, nice 19). File only.
    #[arg(skip = true)]
    pub study_low_priority: bool,
    /// MiB of samples the recorder may owe: new runs are refused (503) above a quarter of
    /// it, running runs stop ("recorder overloaded") at it.
    #[arg(long, value_name = "MIB", default_value_t = 256)]
    pub recorder_backlog_mb: u64,
    /// KiB one stream subscriber may have queued (messages beyond: its oldest dropped).
    #[arg(long, value_name = "KIB", default_value_t = 1024)]
    pub stream_buffer_kb: usize,
    /// MiB all stream subscribers together may have queued; each gets an equal share when
    /// they are many.
    #[arg(long, value_name = "MIB", default_value_t = 64)]
    pub stream_budget_mb: usize,
    /// Open WebSockets (stream and Foxglove) on one session, whoever holds them.
    #[arg(long, value_name = "N", default_value_t = 256)]
    pub max_streams_per_session: usize,
    /// Open WebSockets on the whole server, whoever holds them.
    #[arg(long, value_name = "N", default_value_t = 1024)]
    pub max_streams: usize,
    /// Serve HTTPS (REST, WebSockets, dashboard) with this certificate chain (PEM, leaf
    /// first); needs --tls-key.
    #[arg(long, value_name = "PEM")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM); needs --tls-cert.
    #[arg(long, value_name = "PEM")]
    pub tls_key: Option<PathBuf>,
    /// Mutual TLS: refuse every HTTPS client without a certificate this CA (PEM) signed.
    #[arg(long, value_name = "PEM")]
    pub tls_client_ca: Option<PathBuf>,
}

impl Default for Config {
    fn default() -> Self {
        crate::options::defaults()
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
    /// The command line could not be parsed, or asked for `--help` or `--version`.
    #[error(transparent)]
    Usage(#[from] clap::Error),
    /// The given options could not be laid over the file's.
    #[error(transparent)]
    Overlay(#[from] crate::options::OverlayError),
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

/// The command line: the file, two switches that stand for several options, and every
/// option of [`Config`]; each flag has a `PENDULAB_*` variable ([`command`] adds them).
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "pendulab-server",
    version,
    about = "pendulab's lab server: sessions, the 1 kHz loop, the run store"
)]
pub struct Args {
    /// TOML file with any of the options below (flags and variables override it).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// No real-time scheduling: no SCHED_FIFO and no mlockall (e.g. on a shared laptop).
    #[arg(long, conflicts_with = "rt_priority")]
    pub no_rt: bool,
    /// Run without zenoh (`enabled = false` under `[zenoh]` in the file).
    #[arg(long)]
    pub no_zenoh: bool,
    /// The options.
    #[command(flatten)]
    pub options: Config,
}

/// The server's command line, each flag with its `PENDULAB_*` variable.
pub fn command() -> clap::Command {
    use clap::CommandFactory as _;
    crate::options::with_variables(Args::command())
}

/// The configuration from a command line (`argv[0]` first) and the environment: defaults,
/// then the file, then variables, then flags; checked. `--help` and `--version` come back
/// as [`ConfigError::Usage`], whose `exit` prints them.
pub fn from_command_line<I, T>(argv: I) -> Result<Config, ConfigError>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    use clap::FromArgMatches as _;
    let matches = command().try_get_matches_from(argv)?;
    let args = Args::from_arg_matches(&matches)?;
    let file = match &args.config {
        Some(path) => Config::from_file(path)?,
        None => Config::default(),
    };
    let mut c = crate::options::overlay(&file, &args.options, &matches)?;
    if args.no_rt {
        c.rt_priority = 0;
        c.mlockall = false;
    }
    if args.no_zenoh {
        c.zenoh.enabled = false;
    }
    c.check()?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// Held by every test that reads `PENDULAB_*` variables, so one that sets them does not
    /// leak into another running beside it.
    static ENV: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn defaults_are_the_documented_ones() {
        let c = Config::default();
        let expected = Config {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("./pendulab-data"),
            node: default_node(),
            max_body_bytes: 262_144,
            max_sessions: 256,
            max_run_steps: 5_000_000,
            rt_threads: 0,
            spin_margin_us: 150,
            rt_priority: 50,
            mlockall: true,
            rt_cpus: RtCpus::Auto,
            recorder_queue_batches: 16_384,
            zenoh: crate::zenoh_link::ZenohOptions {
                enabled: true,
                config: None,
                mode: None,
                listen: Vec::new(),
                connect: Vec::new(),
                scouting: false,
                batch_hz: 1000.0,
                tls_ca: None,
                tls_cert: None,
                tls_key: None,
            },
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
            max_devices: 32,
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
        };
        assert_eq!(c, expected);
        assert!(c.check().is_ok());
        // An empty file is the defaults too (serde's `default` is the same `Default`).
        assert_eq!(toml::from_str::<Config>("").unwrap(), expected);
        let _env = ENV.lock().unwrap_or_else(|e| e.into_inner());
        assert_eq!(from_command_line(["pendulab-server"]).unwrap(), expected);
    }

    /// `--help` names every option's flag, its variable and its default, from the one
    /// definition; a file key is the flag's name with `_` (under `[zenoh]` for `--zenoh-*`).
    #[test]
    fn help_lists_each_flag_with_its_variable_and_default() {
        let help = command().render_long_help().to_string();
        // One entry an option: its `--flag` line (indented less than its help) and the rest.
        let mut entries: Vec<String> = Vec::new();
        for line in help.lines() {
            let indent = line.len() - line.trim_start().len();
            if indent <= 6 && line.trim_start().starts_with('-') {
                entries.push(String::new());
            }
            if let Some(e) = entries.last_mut() {
                e.push_str(line.trim_start());
                e.push('\n');
            }
        }
        for (flag, default) in [
            ("--listen", Some("127.0.0.1:8080")),
            ("--data-dir", Some("./pendulab-data")),
            ("--max-body-bytes", Some("262144")),
            ("--max-sessions", Some("256")),
            ("--rt-priority", Some("50")),
            ("--rt-cpus", Some("auto")),
            ("--header-timeout-s", Some("10")),
            ("--max-devices", Some("32")),
            ("--zenoh-batch-hz", Some("1000")),
            ("--allowed-origins", None),
            ("--zenoh-listen", None),
            ("--no-rt", None),
            ("--no-zenoh", None),
            ("--config", None),
            ("--tls-client-ca", None),
        ] {
            let entry = entries
                .iter()
                .find(|e| e.starts_with(&format!("{flag} ")) || e.starts_with(&format!("{flag}\n")))
                .unwrap_or_else(|| panic!("{flag} missing from --help:\n{help}"));
            let var = crate::options::variable_of(&flag[2..]);
            assert!(entry.contains(&format!("[env: {var}")), "{entry}");
            if let Some(d) = default {
                assert!(entry.contains(&format!("[default: {d}]")), "{entry}");
            }
        }
        let host = format!("[default: {}]", default_node());
        assert!(
            !help.contains(&host),
            "the node's default is described, not printed"
        );
        let ids: Vec<String> = command()
            .get_arguments()
            .filter_map(|a| a.get_long().map(|_| a.get_id().to_string()))
            .collect();
        // Every option of the file is a flag, except those of the file only.
        let file = toml::Table::try_from(Config::default()).unwrap();
        for (key, v) in &file {
            let keys: Vec<String> = match v.as_table() {
                Some(t) => t.keys().map(|k| format!("{key}.{k}")).collect(),
                None => vec![key.clone()],
            };
            for k in keys {
                let file_only = ["mlockall", "study_low_priority", "zenoh.enabled"];
                assert_eq!(ids.contains(&k), !file_only.contains(&k.as_str()), "{k}");
            }
        }
    }

    /// Lowest first: default, file, variable, flag; `--no-rt` and `--no-zenoh` beat the file.
    #[test]
    fn precedence_is_default_file_variable_flag() {
        let _env = ENV.lock().unwrap_or_else(|e| e.into_inner());
        let dir = std::env::temp_dir().join(format!("pendulab-prec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.toml");
        std::fs::write(
            &path,
            "max_sessions = 3\nmax_streams = 7\nno_auth = true\nrt_priority = 20\n\
             [zenoh]\nbatch_hz = 100\nlisten = [\"tcp/127.0.0.1:7990\"]\n",
        )
        .unwrap();
        let path = path.to_str().unwrap();
        let resolve = |vars: &[(&str, &str)], flags: &[&str]| {
            for (k, v) in vars {
                std::env::set_var(k, v);
            }
            let argv = ["pendulab-server", "--config", path]
                .into_iter()
                .chain(flags.iter().copied());
            let c = from_command_line(argv);
            for (k, _) in vars {
                std::env::remove_var(k);
            }
            c.unwrap()
        };
        let file = resolve(&[], &[]);
        assert_eq!(file.max_sessions, 3);
        assert_eq!(file.max_streams, 7);
        assert!(file.no_auth);
        assert_eq!(file.zenoh.batch_hz, 100.0);
        assert_eq!(file.zenoh.listen, ["tcp/127.0.0.1:7990"]);
        assert_eq!(file.max_body_bytes, 262_144, "not in the file: the default");
        let var = resolve(
            &[
                ("PENDULAB_MAX_SESSIONS", "4"),
                ("PENDULAB_ZENOH_BATCH_HZ", "50"),
                ("PENDULAB_MAX_BODY_BYTES", "4096"),
            ],
            &[],
        );
        assert_eq!(var.max_sessions, 4);
        assert_eq!(var.zenoh.batch_hz, 50.0);
        assert_eq!(var.max_body_bytes, 4096);
        assert_eq!(var.max_streams, 7, "no variable: the file's");
        assert_eq!(var.zenoh.listen, ["tcp/127.0.0.1:7990"]);
        let flag = resolve(
            &[("PENDULAB_MAX_SESSIONS", "4")],
            &[
                "--max-sessions",
                "5",
                "--zenoh-listen",
                "tcp/127.0.0.1:7991",
                "--no-zenoh",
            ],
        );
        assert_eq!(flag.max_sessions, 5);
        assert_eq!(flag.zenoh.listen, ["tcp/127.0.0.1:7991"]);
        assert!(!flag.zenoh.enabled);
        assert_eq!(flag.rt_priority, 20);
        let no_rt = resolve(&[("PENDULAB_NO_RT", "true")], &[]);
        assert_eq!((no_rt.rt_priority, no_rt.mlockall), (0, false));
        // A bad value names the option and changes nothing: the error is all there is.
        match resolve_err(&["--config", path, "--max-sessions", "0"]) {
            ConfigError::Invalid { name, .. } => assert_eq!(name, "max_sessions"),
            e => panic!("{e}"),
        }
        assert!(matches!(
            resolve_err(&["--max-sessions", "many"]),
            ConfigError::Usage(_)
        ));
        assert!(matches!(
            resolve_err(&["--no-rt", "--rt-priority", "3"]),
            ConfigError::Usage(_)
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The TOML of the deployment page is a configuration this server reads.
    #[test]
    fn the_documented_file_is_a_configuration() {
        let page = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/deployment.md");
        let text = std::fs::read_to_string(page).unwrap();
        let blocks: Vec<&str> = text
            .split("```toml\n")
            .skip(1)
            .filter_map(|b| b.split("```").next())
            .collect();
        assert!(!blocks.is_empty(), "no TOML example in docs/deployment.md");
        for b in blocks {
            let c: Config = toml::from_str(b).unwrap_or_else(|e| panic!("{e}\n{b}"));
            assert_ne!(c, Config::default(), "{b}");
        }
    }

    fn resolve_err(flags: &[&str]) -> ConfigError {
        let argv = std::iter::once("pendulab-server").chain(flags.iter().copied());
        from_command_line(argv).unwrap_err()
    }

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
        let _env = ENV.lock().unwrap_or_else(|e| e.into_inner());
        let c = from_command_line(["pendulab-server", "--rt-cpus", "none"]).unwrap();
        assert_eq!(c.rt_cpus, RtCpus::Unpinned);
        assert!(matches!(
            from_command_line(["pendulab-server", "--rt-cpus", "first"]),
            Err(ConfigError::Usage(_))
        ));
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
        let _env = ENV.lock().unwrap_or_else(|e| e.into_inner());
        let p = path.to_str().unwrap();
        let args = ["pendulab-server", "--config", p, "--max-sessions", "5"];
        let c = from_command_line(args).unwrap();
        assert_eq!(c.listen.port(), 9000);
        assert_eq!(c.max_sessions, 5);
        std::fs::write(
            &path,
            "[zenoh]\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:7999\"]\nbatch_hz = 100\n",
        )
        .unwrap();
        let c = from_command_line(args).unwrap();
        assert_eq!(c.zenoh.mode, Some(crate::zenoh_link::ZenohMode::Client));
        assert_eq!(c.zenoh.connect, vec!["tcp/127.0.0.1:7999".to_string()]);
        assert_eq!(c.zenoh.batch_hz, 100.0);
        assert!(c.zenoh.enabled);
        let off = [
            "pendulab-server",
            "--config",
            p,
            "--no-zenoh",
            "--zenoh-listen",
            "tcp/127.0.0.1:7998",
        ];
        let c = from_command_line(off).unwrap();
        assert!(!c.zenoh.enabled);
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7998".to_string()]);
        std::fs::write(&path, "[zenoh]\nbatch_hz = 0\n").unwrap();
        assert!(matches!(
            from_command_line(args),
            Err(ConfigError::Invalid { .. })
        ));
        std::fs::write(&path, "lisen = 1\n").unwrap();
        assert!(matches!(
            from_command_line(args),
            Err(ConfigError::Parse { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
