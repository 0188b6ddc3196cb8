//! The command line of the server commands (`session`, `run`, `runs`, `watch`, `control`)
//! and the global `--server` / `--token` / `--ca-cert` every command that talks to a server
//! reads.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};

use crate::assign::{self, Assignment};

/// A session or run id as the server gave it: not empty, not `.` or `..` (which a URL
/// would read as a move up the path, whatever the encoding).
pub fn parse_id(s: &str) -> Result<String, String> {
    match s.trim() {
        "" => Err("the id is empty".into()),
        "." | ".." => Err(format!("'{s}' is not an id")),
        id => Ok(id.to_string()),
    }
}

/// Where the lab server is and the token to show it (global: before or after the
/// subcommand).
#[derive(Debug, Clone, Args)]
pub struct ServerArgs {
    /// The lab server (commands that talk to one: session, run, runs, watch, control).
    #[arg(
        long,
        global = true,
        env = "PENDULAB_SERVER",
        default_value = "http://127.0.0.1:8080",
        value_name = "URL",
        help_heading = "Server"
    )]
    pub server: String,
    /// Bearer token (`plb_…`). Default: PENDULAB_TOKEN, else the file
    /// `<PENDULAB_DATA_DIR or ./pendulab-data>/admin.token` when it exists, else none.
    #[arg(
        long,
        global = true,
        env = "PENDULAB_TOKEN",
        hide_env_values = true,
        value_name = "TOKEN",
        help_heading = "Server"
    )]
    pub token: Option<String>,
    /// A CA certificate (PEM) to trust for an https:// server besides the web's roots,
    /// e.g. the lab's own CA.
    #[arg(
        long,
        global = true,
        env = "PENDULAB_CA_CERT",
        value_name = "PEM",
        help_heading = "Server"
    )]
    pub ca_cert: Option<PathBuf>,
}

/// `--json`: the server's document as it sent it, for scripts.
#[derive(Debug, Clone, Copy, Args)]
pub struct JsonFlag {
    /// Print the server's JSON document (one line, as sent) instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The preset and the `--set`s a new configuration is made of.
#[derive(Debug, Clone, Args)]
pub struct RemoteConfigArgs {
    /// The configuration the settings are merged over: table1 (the server's default) or
    /// figure6 (`GET /api/v1/presets` lists them).
    #[arg(long, value_name = "NAME")]
    pub preset: Option<String>,
    /// Set a member of the configuration document by its dotted path, e.g. params.m2=0.2,
    /// controller.kind=lqr, controller.rho=10, maneuver.duration_s=5, loop.u_max=1.5,
    /// real_time_factor=10 (`pendulab session show ID` prints the document). VALUE is JSON
    /// when it parses (0.2, null, [1,2], {"kind":"lqr"}), else a string. Repeatable, in order.
    #[arg(long = "set", value_name = "PATH=VALUE", value_parser = assign::parse)]
    pub set: Vec<Assignment>,
}

/// `pendulab session …`.
#[derive(Debug, Args)]
pub struct SessionArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: SessionCommand,
}

/// One session id, and `--json`.
#[derive(Debug, Clone, Args)]
pub struct SessionId {
    /// The session id.
    #[arg(value_name = "ID", value_parser = parse_id)]
    pub id: String,
    /// Output.
    #[command(flatten)]
    pub out: JsonFlag,
}

/// `pendulab session create`.
#[derive(Debug, Clone, Args)]
pub struct CreateArgs {
    /// Preset and settings.
    #[command(flatten)]
    pub config: RemoteConfigArgs,
    /// Output.
    #[command(flatten)]
    pub out: JsonFlag,
}

/// `pendulab session set`.
#[derive(Debug, Clone, Args)]
pub struct SetArgs {
    /// The session id.
    #[arg(value_name = "ID", value_parser = parse_id)]
    pub id: String,
    /// The changes, as `--set` takes them (params.m2=0.2 controller.rho=10 …): one merge
    /// patch, all or nothing.
    #[arg(value_name = "PATH=VALUE", required = true, value_parser = assign::parse)]
    pub assignments: Vec<Assignment>,
    /// Output.
    #[command(flatten)]
    pub out: JsonFlag,
}

/// The session subcommands.
#[derive(Debug, Subcommand)]
pub enum SessionCommand {
    /// Create an idle session from a preset and settings; prints its id.
    Create(CreateArgs),
    /// List the sessions.
    List(JsonFlag),
    /// Show a session: state, run, and its configuration document.
    Show(SessionId),
    /// Change a session's configuration (PATCH, an RFC 7396 merge patch); while running
    /// only maneuver.final may change.
    Set(SetArgs),
    /// Start a run on the server's real-time loop.
    Start(SessionId),
    /// Hold the loop (no steps, no torque).
    Pause(SessionId),
    /// Continue a paused run.
    Resume(SessionId),
    /// Stop the run (zero torque); answers once the loop has ended it.
    Stop(SessionId),
    /// Emergency stop: zero torque at the next period; the run ends stopped ("e-stop").
    Estop(SessionId),
    /// Put an ended session back to idle (same configuration, no run).
    Reset(SessionId),
    /// Delete the session (a running one is stopped first); its runs stay recorded.
    Delete(SessionId),
}

/// `pendulab run`.
#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    /// Preset and settings.
    #[command(flatten)]
    pub config: RemoteConfigArgs,
    /// Run in a new session on the server's real-time loop (wall clock, live telemetry,
    /// stoppable from elsewhere), with a progress bar. Default: a batch run
    /// (POST /api/v1/runs/simulate), as fast as the server computes it.
    #[arg(long)]
    pub real_time: bool,
    /// With --real-time: delete the session once its run is recorded.
    #[arg(long, requires = "real_time")]
    pub rm: bool,
    /// Write every sample as CSV (the server's export).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Write every sample as JSON (the server's export).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write the run as MCAP (Foxglove, the server's export).
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
    /// Draw θ1 with its reference, θ2 and u against time as a PNG (like `simulate --plot`).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
}

/// `pendulab runs …`.
#[derive(Debug, Args)]
pub struct RunsArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: RunsCommand,
}

/// One run id, and `--json`.
#[derive(Debug, Clone, Args)]
pub struct RunId {
    /// The run id.
    #[arg(value_name = "RUN", value_parser = parse_id)]
    pub run: String,
    /// Output.
    #[command(flatten)]
    pub out: JsonFlag,
}

/// `pendulab runs list`.
#[derive(Debug, Clone, Args)]
pub struct RunsListArgs {
    /// Only this session's runs.
    #[arg(long, value_name = "ID", value_parser = parse_id)]
    pub session: Option<String>,
    /// Runs per page (1..=1000), newest first.
    #[arg(long, default_value_t = 50, value_name = "N")]
    pub limit: u64,
    /// Runs to skip.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub offset: u64,
    /// Output.
    #[command(flatten)]
    pub out: JsonFlag,
}

/// `--format` of an export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// One header line, one row per sample.
    Csv,
    /// An array of samples.
    Json,
    /// An MCAP file (Foxglove Studio opens it).
    Mcap,
}

impl ExportFormat {
    /// The `format` query value.
    pub fn as_str(self) -> &'static str {
        match self {
            ExportFormat::Csv => "csv",
            ExportFormat::Json => "json",
            ExportFormat::Mcap => "mcap",
        }
    }
}

/// `pendulab runs export`.
#[derive(Debug, Clone, Args)]
pub struct ExportArgs {
    /// The run id.
    #[arg(value_name = "RUN", value_parser = parse_id)]
    pub run: String,
    /// The file format.
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// The file to write (`-`: stdout). It appears only once complete.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
}

/// `pendulab runs plot`.
#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// The run id.
    #[arg(value_name = "RUN", value_parser = parse_id)]
    pub run: String,
    /// The PNG to write.
    #[arg(short, long, value_name = "FILE.png")]
    pub output: PathBuf,
}

/// `pendulab runs import`.
#[derive(Debug, Clone, Args)]
pub struct ImportArgs {
    /// The CSV file: pendulab's export, or RealAIGym's trajectory layout.
    #[arg(value_name = "FILE.csv")]
    pub file: PathBuf,
    /// File the run under this session (its design model becomes the run's).
    #[arg(long, value_name = "ID", value_parser = parse_id)]
    pub session: Option<String>,
    /// Output.
    #[command(flatten)]
    pub out: JsonFlag,
}

/// The runs subcommands.
#[derive(Debug, Subcommand)]
pub enum RunsCommand {
    /// List recorded runs, newest first.
    List(RunsListArgs),
    /// Show a run: where it ran, how it ended, its summary.
    Show(RunId),
    /// Write a run's samples as CSV, JSON or MCAP.
    Export(ExportArgs),
    /// Draw a run's three panels (θ1 and its reference, θ2, u) as a PNG.
    Plot(PlotArgs),
    /// Bring in a trajectory recorded elsewhere (CSV) as a run, to identify, plot and
    /// export like any other.
    Import(ImportArgs),
}

/// `pendulab control`.
#[derive(Debug, Args)]
pub struct ControlArgs {
    /// The session id (its controller must be `external`).
    pub session: String,
    /// The control law: the LQR gain schedule of the session's maneuver, designed here.
    #[arg(long)]
    pub lqr: bool,
    /// LQR state weight ρ (default: the session's external spec's).
    #[arg(long, value_name = "R")]
    pub rho: Option<f64>,
    /// LQR input weight η (default: the session's external spec's).
    #[arg(long, value_name = "E")]
    pub eta: Option<f64>,
    /// How observations and torques travel.
    #[arg(long, value_enum, default_value = "ws")]
    pub transport: Transport,
    /// zenoh endpoints and node (with `--transport zenoh`).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Start the session once connected (POST …/start), so no period is missed.
    #[arg(long)]
    pub start: bool,
}

/// How the CLI reaches a server's zenoh session (with `--transport zenoh`).
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// The server's zenoh endpoint (its `--zenoh-listen`, or a router it is connected
    /// to), e.g. tcp/127.0.0.1:7447. Repeatable; needed with `--transport zenoh` unless
    /// the `--zenoh-config` file names one. The CLI joins as a zenoh client with scouting
    /// off.
    #[arg(long = "zenoh-connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A zenoh JSON5 file to start from, e.g. the user and password a router asks for
    /// (docker/zenoh-operator.json5). Client mode, no listening and no scouting still
    /// apply; `--zenoh-connect` replaces the file's endpoints.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The server's node name in the zenoh keys (`pendulab/<node>/…`); default: asked
    /// of the server (`GET /healthz`).
    #[arg(long, value_name = "NAME")]
    pub node: Option<String>,
}

/// `--transport`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// The session's WebSocket stream (`observations=true`).
    Ws,
    /// zenoh (`…/observation`, `…/cmd/torque`).
    Zenoh,
}

/// `pendulab watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// The session id.
    pub session: String,
    /// Every Nth sample.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub decimation: u32,
    /// Messages per second.
    #[arg(long, default_value_t = 10.0, value_name = "HZ")]
    pub batch_hz: f64,
    /// Print the first frames message's line and exit.
    #[arg(long)]
    pub once: bool,
    /// Exit after this many frames messages (one line each).
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Where the stream comes from: the WebSocket (`--decimation`, `--batch-hz` ask the
    /// server), or zenoh's `…/telemetry` and `…/events` (the server's zenoh batch rate;
    /// `--batch-hz` only limits how many lines a second are printed).
    #[arg(long, value_enum, default_value = "ws")]
    pub transport: Transport,
    /// zenoh endpoints and node (with `--transport zenoh`).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Whether the user named a server explicitly (flag or environment): then a study or a
/// benchmark runs there, as `--remote` asks.
pub fn server_named() -> bool {
    std::env::var_os("PENDULAB_SERVER").is_some()
        || std::env::args_os().any(|a| {
            let a = a.to_string_lossy();
            a == "--server" || a.starts_with("--server=")
        })
}
