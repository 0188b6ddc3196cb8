//! pendulab's command line: the paper's analyses and simulations without a server, and
//! experiments against a running lab server.
//!
//! # Layout
//! By what it does; each module imports only from those listed above it.
//! - [`assign`]: `--set PATH=VALUE` (or a short name), one vocabulary for every command,
//!   checked against the wire types' JSON Schema.
//! - [`output`]: files that appear only when complete (temporary file, then rename).
//! - [`offline`]: the mathematics without a server: `analyze`, `simulate`, the
//!   configuration they build, CSV and plots.
//! - [`emulate`]: `pendulab emulate-device`: a rig speaking the device protocol over UDP or a
//!   pty, the nonlinear model behind it, fault injection; its engine is I/O-free.
//! - [`remote`]: the commands against a server (`session`, `run`, `runs`, `watch`,
//!   `control`): the HTTP client with its token, tables, the progress bar of a real-time
//!   run, exports, the zenoh client.
//! - [`study`]: `pendulab study FILE.toml`: a design study on a local `rayon` pool or on a
//!   server, its CSV, summary and plots.
//! - [`benchmark`]: `pendulab benchmark realaigym --board NAME`: RealAIGym's pendubot
//!   leaderboards run here or on a server, the board's table, their CSV.
//! - [`identify`]: `pendulab identify`: the model's base parameters fitted from a CSV file
//!   here, or from a run on a server.
//! - [`args`]: the clap command line, each subcommand's arguments from the module above
//!   that runs it.
//!
//! `main.rs` only parses the command line and maps a [`CliError`] to an exit code (one
//! table: [`CliError::exit_code`]). Every check that can fail on the input runs before any
//! file is created or any request is sent.
//!
//! [`RunConfig`]: pendulab_protocol::RunConfig

pub mod assign;
pub mod output;

pub mod offline;

pub mod emulate;
pub mod remote;

pub mod benchmark;
pub mod identify;
pub mod study;

pub mod args;

use std::fmt;

/// Exit code: something failed that is not the input's fault (I/O, network, a 5xx), or the
/// run itself failed: it diverged or faulted (its summary and files are still written).
pub const EXIT_FAILED: u8 = 1;
/// Exit code: bad input, found here or by the server (400, 413, 415, 422).
pub const EXIT_USAGE: u8 = 2;
/// Exit code: the server has no such session, run or route (404).
pub const EXIT_NOT_FOUND: u8 = 3;
/// Exit code: the session's state does not allow the request (409).
pub const EXIT_CONFLICT: u8 = 4;
/// Exit code: no token, a bad one, or a role too low (401, 403).
pub const EXIT_DENIED: u8 = 5;

/// Why a command failed, split by who has to act: the user (usage), the environment, or
/// what the server said.
#[derive(Debug)]
pub enum CliError {
    /// Bad input: an unknown preset or `--set` name, a non-number, a configuration that breaks
    /// a rule. One line per problem. Exit code 2.
    Usage(Vec<String>),
    /// The input was fine but the work failed (an output file, a controller design). Exit 1.
    Failed(anyhow::Error),
    /// The server refused a request: its status picks the exit code.
    Server(remote::problem::ServerError),
    /// The command did its work, but the run it made diverged or faulted: the reason.
    /// Exit 1, so a script notices without parsing the summary.
    RunFailed(String),
}

impl CliError {
    /// A usage error with one message.
    pub fn usage(message: impl Into<String>) -> Self {
        CliError::Usage(vec![message.into()])
    }

    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) => EXIT_USAGE,
            CliError::Failed(_) | CliError::RunFailed(_) => EXIT_FAILED,
            CliError::Server(e) => e.exit_code(),
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Usage(lines) => write!(f, "{}", lines.join("\n")),
            CliError::Failed(e) => write!(f, "{e:#}"),
            CliError::Server(e) => write!(f, "{e}"),
            CliError::RunFailed(why) => write!(f, "the run failed: {why}"),
        }
    }
}

impl CliError {
    /// Whether this is a write to a closed pipe (`pendulab … | head`): the reader has all it
    /// wanted, which is no error to report.
    pub fn is_broken_pipe(&self) -> bool {
        let CliError::Failed(e) = self else {
            return false;
        };
        e.chain().any(|c| {
            c.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
        })
    }
}

impl From<anyhow::Error> for CliError {
    fn from(e: anyhow::Error) -> Self {
        CliError::Failed(e)
    }
}

impl From<pendulab_protocol::ValidationErrors> for CliError {
    fn from(e: pendulab_protocol::ValidationErrors) -> Self {
        CliError::Usage(
            std::iter::once("invalid configuration:".to_string())
                .chain(
                    e.errors
                        .iter()
                        .map(|fe| format!("  {}: {}", fe.field, fe.message)),
                )
                .collect(),
        )
    }
}

impl From<pendulab_control::ControlError> for CliError {
    fn from(e: pendulab_control::ControlError) -> Self {
        match e {
            pendulab_control::ControlError::Invalid(v) => v.into(),
            other => CliError::Failed(other.into()),
        }
    }
}

/// Runs one parsed command line, writing results to stdout (and notes to stderr).
pub fn run(cli: args::Cli) -> Result<(), CliError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let server = &cli.server;
    match cli.command {
        args::Command::Analyze(a) => offline::analyze::run(&a, &mut out),
        args::Command::Simulate(s) => offline::simulate::run(&s, &mut out),
        args::Command::Watch(w) => remote::watch::run(&w, server, &mut out),
        args::Command::Control(c) => remote::control::run(&c, server, &mut out),
        args::Command::EmulateDevice(e) => emulate::run(&e, &mut out),
        args::Command::Session(s) => remote::session::run(&s, server, &mut out),
        args::Command::Run(r) => remote::run::run(&r, server, &mut out),
        args::Command::Runs(r) => remote::runs::run(&r, server, &mut out),
        args::Command::Study(s) => study::run(&s, server, &mut out),
        args::Command::Benchmark(b) => benchmark::run(&b, server, &mut out),
        args::Command::Identify(i) => identify::run(&i, server, &mut out),
    }
}
