//! pendulab's command line, offline: the paper's analyses and simulations without a server.
//!
//! # Layout
//! - [`args`]: the clap command line (`analyze`, `simulate`).
//! - [`config`]: preset + `--controller` + `--set NAME=VALUE` → a validated [`RunConfig`].
//! - [`analyze`]: `pendulab analyze`: the linear analysis at an equilibrium, as JSON or a table.
//! - [`control`]: `pendulab control SESSION --lqr`: a client-side LQR as a session's
//!   external controller, over the WebSocket stream.
//! - [`watch`]: `pendulab watch SESSION`: a live terminal view of a session's stream.
//! - [`zlink`]: the CLI as a zenoh client (`--transport zenoh`): config, node name, readiness.
//! - [`simulate`]: `pendulab simulate`: runs a maneuver, streams CSV, keeps a plot's worth of
//!   samples, prints the [`pendulab_protocol::RunSummary`].
//! - [`emulate`]: `pendulab emulate-device`: a rig speaking the device protocol over UDP or a
//!   pty, the nonlinear model behind it, fault injection; its engine is I/O-free.
//! - [`csv`]: the per-step CSV format (header and rows).
//! - [`plot`]: the three-panel PNG of θ1 with its reference, θ2 and u (the paper's Figs. 5, 6).
//! - [`output`]: files that appear only when complete (temporary file, then rename).
//!
//! `main.rs` only parses the command line and maps a [`CliError`] to an exit code: 2 for
//! usage and validation errors, 1 for everything else. Every check that can fail on the input
//! runs before any file is created.
//!
//! [`RunConfig`]: pendulab_protocol::RunConfig

pub mod analyze;
pub mod args;
pub mod config;
pub mod control;
pub mod csv;
pub mod emulate;
pub mod output;
pub mod plot;
pub mod simulate;
pub mod watch;
pub mod zlink;

use std::fmt;

/// Why a command failed, split by who has to act: the user (usage) or the environment.
#[derive(Debug)]
pub enum CliError {
    /// Bad input: an unknown preset or `--set` name, a non-number, a configuration that breaks
    /// a rule. One line per problem. Exit code 2.
    Usage(Vec<String>),
    /// The input was fine but the work failed (an output file, a controller design). Exit 1.
    Failed(anyhow::Error),
}

impl CliError {
    /// A usage error with one message.
    pub fn usage(message: impl Into<String>) -> Self {
        CliError::Usage(vec![message.into()])
    }

    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) => 2,
            CliError::Failed(_) => 1,
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Usage(lines) => write!(f, "{}", lines.join("\n")),
            CliError::Failed(e) => write!(f, "{e:#}"),
        }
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
    match cli.command {
        args::Command::Analyze(a) => analyze::run(&a, &mut out),
        args::Command::Simulate(s) => simulate::run(&s, &mut out),
        args::Command::Watch(w) => watch::run(&w, &mut out),
        args::Command::Control(c) => control::run(&c, &mut out),
        args::Command::EmulateDevice(e) => emulate::run(&e, &mut out),
    }
}
