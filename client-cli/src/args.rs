//! The command line: `pendulab`'s subcommands, each with the clap type of its arguments
//! from the module that runs it.

use clap::{Parser, Subcommand};

use crate::emulate::args::EmulateArgs;
use crate::offline::args::{AnalyzeArgs, SimulateArgs};
use crate::remote::args::{ControlArgs, WatchArgs};
use crate::study::StudyArgs;

/// What `pendulab --help` ends with: the exit codes and the environment.
const AFTER_HELP: &str = "\
Exit codes:
  0  success
  1  anything else failed (I/O, network, a server error 5xx or 429)
  2  bad input: a flag, a --set path, or the server's 400, 413, 415, 422
  3  not found (the server's 404: no such session, run or route)
  4  conflict (409: the session's state does not allow it, e.g. start while running)
  5  not allowed (401, 403: no token, a bad one, or a role too low)
On an error the server's problem detail (title, detail, each field error) goes to stderr.

Environment: PENDULAB_SERVER (--server), PENDULAB_TOKEN (--token), PENDULAB_DATA_DIR (where
admin.token is looked for when no token is given; default ./pendulab-data).";

/// pendulab: a remote lab for rotary inverted pendulums. Offline: analyze, simulate,
/// emulate-device. Against a lab server: session, run, runs, watch, control.
#[derive(Debug, Parser)]
#[command(name = "pendulab", version, about, after_help = AFTER_HELP)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
    /// The server and the token (global flags).
    #[command(flatten)]
    pub server: crate::remote::args::ServerArgs,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Linearize at an upright equilibrium and design the controller there: u0, F, G, Φ, Γ,
    /// K, poles, controllability, observability and the Kalman gain.
    Analyze(AnalyzeArgs),
    /// Run the preset's maneuver (θ1 from π/4 to 3π/4) on the simulated plant.
    Simulate(SimulateArgs),
    /// Watch a session live over its WebSocket stream (or zenoh): θ1, θ2, u, state, seq and drops,
    /// updated in place; ends with the run (or Ctrl-C).
    Watch(WatchArgs),
    /// Be a session's `external` controller: answer each period's observation with a
    /// torque computed here (client-side LQR), over the network.
    Control(ControlArgs),
    /// Be a pendulum rig: speak the device protocol (protocol/DEVICE.md) over UDP or a
    /// pseudo-terminal, with the nonlinear model at 1 kHz behind it, and misbehave on demand.
    EmulateDevice(EmulateArgs),
    /// A lab server's sessions: create, list, show, set, start, pause, resume, stop,
    /// estop, reset, delete.
    Session(crate::remote::args::SessionArgs),
    /// One experiment on a lab server, end to end: configure, run, wait, summary, files.
    Run(crate::remote::args::RunArgs),
    /// A lab server's recorded runs: list, show, export (CSV, JSON, MCAP), plot.
    Runs(crate::remote::args::RunsArgs),
    /// A design study from a TOML file: here on all cores, or on a lab server (`--remote`,
    /// or an explicit --server / PENDULAB_SERVER); writes CSV, prints the summary, plots.
    Study(StudyArgs),
    /// A field benchmark run here: `benchmark realaigym --board sim-v1|sim-v2|robust-v1|
    /// robust-v2` prints the board's table (metrics, RealAI score, robustness families).
    Benchmark(crate::benchmark::BenchmarkArgs),
    /// The model's base parameters from a recorded run: a CSV file (pendulab's export or
    /// RealAIGym's layout) fitted here, or a run on a lab server; prints the estimates with
    /// their standard errors and the parameter block to apply, plots the fit (--plot).
    Identify(crate::identify::IdentifyArgs),
}
