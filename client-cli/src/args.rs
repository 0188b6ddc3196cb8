//! The command line, as clap derive types.

use std::path::PathBuf;

use crate::metric::Metric;
use clap::{Args, Parser, Subcommand, ValueEnum};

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

/// `pendulab study`.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// The study: a StudyRequest in TOML (`base` merged over `preset`), with an optional
    /// `[output]` table of files to write (see docs/studies/*.toml).
    pub file: PathBuf,
    /// Run it on the lab server (--server) instead of in this process.
    #[arg(long)]
    pub remote: bool,
    /// Worker threads of a local study; 0 = one per core.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub threads: usize,
    /// Write the points as CSV here [default: the file's [output] csv, else FILE.csv].
    #[arg(long, value_name = "FILE.csv")]
    pub csv: Option<PathBuf>,
    /// Write the summary as JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub summary: Option<PathBuf>,
    /// Also draw a heatmap of --metric over the first two axes (infeasible cells crossed).
    #[arg(long, value_name = "FILE.png")]
    pub heatmap: Option<PathBuf>,
    /// Also draw --metric against the first axis, one line per value of the second.
    #[arg(long, value_name = "FILE.png")]
    pub line: Option<PathBuf>,
    /// What --heatmap and --line show.
    #[arg(long, value_enum, default_value = "torque")]
    pub metric: Metric,
    /// How --heatmap and --line combine the seeds and other axes [default: mean].
    #[arg(long, value_enum)]
    pub agg: Option<crate::metric::Agg>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// What `analyze` and `simulate` use to build a configuration offline.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// Starting configuration: `table1` (the paper's Table 1, ρ = 1, η = 10) or `figure6`
    /// (l1 = 0.2 m, m2 = 0.2 kg, ρ = 10, η = 1).
    #[arg(long, default_value = "table1", value_name = "NAME")]
    pub preset: String,
    /// Controller: `lqg` (the preset's LQR fed the EKF estimate), `lqr` (the same weights fed
    /// the true state) or `place` (pole placement, default poles). Default: the preset's (lqg).
    #[arg(long, value_enum)]
    pub controller: Option<ControllerChoice>,
    /// Change one setting, applied in order after the preset and --controller: a dotted
    /// path of the configuration document (params.m2=0.4, controller.rho=5, loop.u_max=1.2,
    /// maneuver.duration_s=3, the same paths `run` and `session` take) or a short name:
    /// m1, m2 (kg), l1, l2 (m), d1, d2 (N·m·s/rad), g (m/s²), i_o1, i_g2 (kg·m²), r1, r2
    /// (m), cf1, cf2 (N·m), cf_k (s/rad), ir (kg·m²), gr, rho, eta, ts (s), u_max (N·m),
    /// theta2_limit, theta1_min, theta1_max (rad), omega1_limit, omega2_limit (rad/s),
    /// duration (s), seed, noise_std (rad), velocity_noise_std (rad/s), delay_steps,
    /// torque_noise_std (N·m), torque_response; plant.NAME (plant.m2=0.6) for the
    /// simulated truth, a copy of params until set. Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE", value_parser = crate::assign::parse)]
    pub set: Vec<crate::assign::Assignment>,
}

/// `pendulab analyze`.
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    /// Preset, controller and settings.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// The equilibrium's θ1 (rad); default: the maneuver's initial θ1 (π/4).
    #[arg(long, value_name = "RAD", allow_negative_numbers = true)]
    pub theta1: Option<f64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `pendulab simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Preset, controller and settings.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// What the controller is fed: `ekf` (the estimate from noisy angles) or `true` (the
    /// plant's state). Default: ekf for lqg, true for place; lqr always uses the true state.
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorChoice>,
    /// Maneuver duration (s); overrides the preset and --set duration.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Seed of the simulated sensor noise; overrides the preset and --set seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Write every step as CSV (k, t, state, estimate, measurement, reference, u).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Draw θ1 with its reference, θ2 and u against time as a PNG (like the paper's Fig. 6).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print the run summary as one JSON object instead of a readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `--controller`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerChoice {
    /// LQR fed the EKF estimate (the paper's simulations).
    Lqg,
    /// LQR fed the true state.
    Lqr,
    /// Pole placement (Ackermann) with the default poles.
    Place,
    /// Energy swing-up from hanging, then the LQR catch at upright (default 1.5 N·m;
    /// `--set u_max=X` sets its limit). The maneuver's path is not used.
    SwingUp,
    /// A swing-up trajectory optimised on the design model (iLQR, smooth torque), tracked
    /// by TVLQR, then the LQR catch (default 6 N·m). The maneuver's path is not used.
    TrajectorySwingUp,
}

/// `--estimator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EstimatorChoice {
    /// The extended Kalman filter's estimate from the noisy angle measurements.
    Ekf,
    /// The plant's true state (the paper's "real state instead of the EKF").
    True,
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

/// `pendulab emulate-device`.
#[derive(Debug, Clone, Args)]
pub struct EmulateArgs {
    /// Listen for the host on this UDP address (port 0: any free port); the bound address
    /// is printed as `udp: ADDR`. Answers the sender of the latest datagram that held a
    /// valid frame (garbage from elsewhere moves nothing).
    #[arg(long, value_name = "ADDR", conflicts_with = "pty")]
    pub udp: Option<std::net::SocketAddr>,
    /// Open a pseudo-terminal instead and print its path as `pty: PATH`; the host opens it
    /// as `serial://PATH`.
    #[arg(long)]
    pub pty: bool,
    /// The pendulum: `table1` or `figure6`; it is held at the maneuver's initial state
    /// until the first Enable (and put back there by each HelloRequest).
    #[arg(long, default_value = "table1", value_name = "NAME")]
    pub preset: String,
    /// Change one setting of the emulated pendulum, as `simulate --set` takes it
    /// (params.m2=0.4, or a short name: m1, m2, l1, l2, d1, d2, g, ts, …). Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE", value_parser = crate::assign::parse)]
    pub set: Vec<crate::assign::Assignment>,
    /// Encoder counts per revolution, both joints (the quantization).
    #[arg(long, default_value_t = 4096, value_name = "N")]
    pub counts_per_rev: u32,
    /// Commands are clamped to ±this (N·m); default: the preset's u_max, else 5.
    #[arg(long, value_name = "NM")]
    pub torque_limit: Option<f64>,
    /// Standard deviation of the noise on each encoder's angle before quantization (rad).
    #[arg(long, default_value_t = 0.0, value_name = "RAD")]
    pub noise_std: f64,
    /// Enabled and no Command or Heartbeat for this long: torque zero, Fault{watchdog}.
    /// Within DEVICE.md's range, 20..=250.
    #[arg(long, default_value_t = pendulab_protocol::device::WATCHDOG_DEFAULT_MS, value_name = "MS")]
    pub watchdog_ms: u32,
    /// Drop each frame sent or received with this probability (%).
    #[arg(long, default_value_t = 0.0, value_name = "PCT")]
    pub drop_pct: f64,
    /// Delay every frame sent by this much (ms).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub delay_ms: f64,
    /// Delay each frame sent by a further uniform [0, this) (ms); frames may reorder.
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub jitter_ms: f64,
    /// Flip one bit of each frame sent with this probability (%).
    #[arg(long, default_value_t = 0.0, value_name = "PCT")]
    pub corrupt_pct: f64,
    /// Stop answering and streaming after this many seconds (a pulled cable).
    #[arg(long, value_name = "S")]
    pub stop_after_s: Option<f64>,
    /// Fault after this many seconds (torque zero, a Fault sent).
    #[arg(long, value_name = "S")]
    pub fault_after_s: Option<f64>,
    /// The injected fault's code: watchdog, overcurrent, limit, internal, or a number
    /// (1..=65535) for a code without a name.
    #[arg(long, default_value = "internal", value_name = "NAME")]
    pub fault_code: String,
    /// Lose the Fault frame sent when the injected fault fires (its repeats every 100 ms
    /// still go): the host sees FAULT in the status before it has the code.
    #[arg(long)]
    pub lose_fault_frame: bool,
    /// Seed of the encoder noise and every fault-injection decision.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub seed: u64,
    /// The device id in Hello.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub device_id: u32,
    /// Exit after this many seconds (default: run until killed).
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
}
