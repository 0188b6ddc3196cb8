//! `pendulab benchmark realaigym --board NAME`: one of RealAIGym's pendubot leaderboards
//! run here, on a `rayon` pool, through pendulab's own control loop
//! ([`pendulab_control::benchmark::runner`]); prints the board's table and can write every
//! trajectory in their CSV layout, so their scripts can score it too.
//!
//! With `--server` (or `--remote`) the board runs on the lab server as a study of one
//! point per run, with its progress, and the server's summary carries the table.
//!
//! `--set` takes the paths and short names of `simulate` and changes the controller or the
//! design model (`params.*`); the rest of a run is the board's and a set there is refused.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::{Args, Subcommand};
use pendulab_control::benchmark::as_study::document;
use pendulab_control::benchmark::board::{Board, BoardName};
use pendulab_control::benchmark::robust::{Condition, RunSpec};
use pendulab_control::benchmark::runner::{
    default_controller, nominal_config, BoardRunner, RunResult,
};
use pendulab_control::benchmark::score::{Criterion, ScoreVersion};
use pendulab_control::benchmark::{board::Scoring, csv};
use pendulab_protocol::benchmark::{BenchmarkRequest, BenchmarkTable};
use pendulab_protocol::study::StudyRequest;
use pendulab_protocol::swing_up::SwingUpSpec;
use pendulab_protocol::{ControllerSpec, Validate};
use rayon::prelude::*;

use crate::output::PendingFile;
use crate::remote::args::ServerArgs;
use crate::CliError;

/// `pendulab benchmark`.
#[derive(Debug, Args)]
pub struct BenchmarkArgs {
    /// Which benchmark.
    #[command(subcommand)]
    pub suite: Suite,
}

/// The benchmarks pendulab knows.
#[derive(Debug, Subcommand)]
pub enum Suite {
    /// RealAIGym's pendubot leaderboards (DFKI `double_pendulum`): sim-v1, sim-v2 (one
    /// nominal run, every metric and the RealAI score), robust-v1, robust-v2 (672 / 722
    /// runs, the family fractions and their mean).
    Realaigym(RealAiGymArgs),
}

/// `pendulab benchmark realaigym`.
#[derive(Debug, Args)]
pub struct RealAiGymArgs {
    /// The board: sim-v1, sim-v2, robust-v1 or robust-v2.
    #[arg(long, value_name = "NAME")]
    pub board: String,
    /// The controller: `trajectory_swing_up` (iLQR plan, TVLQR tracking, LQR catch; the
    /// board's settings) or `swing_up` (energy pumping, LQR catch; limit 6 N·m).
    #[arg(long, value_name = "NAME", default_value = "trajectory_swing_up")]
    pub controller: String,
    /// Change the controller or the design model, as `simulate --set` (controller.horizon_s=2,
    /// rho=5, params.m2=0.6). Repeatable; applied in order.
    #[arg(long = "set", value_name = "PATH=VALUE", value_parser = crate::assign::parse)]
    pub set: Vec<crate::assign::Assignment>,
    /// Write every run's trajectory here in RealAIGym's CSV layout
    /// (time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2).
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Base seed of the robustness runs' noise and pulses.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub seed: u64,
    /// Worker threads; 0 = one per core.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub threads: usize,
    /// Print the table as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
    /// Run the board on the lab server (--server) as a study, with its progress; also when
    /// a server is named explicitly (--server or PENDULAB_SERVER).
    #[arg(long)]
    pub remote: bool,
}

/// The controller names `--controller` takes.
const CONTROLLERS: [&str; 2] = ["trajectory_swing_up", "swing_up"];

/// Runs `pendulab benchmark`.
pub fn run(
    args: &BenchmarkArgs,
    server: &ServerArgs,
    out: &mut impl Write,
) -> Result<(), CliError> {
    match &args.suite {
        Suite::Realaigym(a) => realaigym(a, server, out),
    }
}

/// The controller a board runs with: the name's, `--set` applied, validated. Errors are
/// usage errors naming the controller, the path or each field and its rule.
pub fn controller_for(board: &Board, args: &RealAiGymArgs) -> Result<ControllerSpec, CliError> {
    let controller = match args.controller.as_str() {
        "trajectory_swing_up" => default_controller(board.name),
        "swing_up" => ControllerSpec::SwingUp(SwingUpSpec {
            u_max_nm: board.torque_limit_nm()[0],
            use_true_state: true,
            ..SwingUpSpec::default()
        }),
        other => {
            return Err(CliError::usage(format!(
                "unknown controller '{other}' (known: {})",
                CONTROLLERS.join(", ")
            )))
        }
    };
    if let Some(a) = args.set.iter().find(|a| {
        !matches!(
            a.path.first().map(String::as_str),
            Some("controller" | "params")
        )
    }) {
        return Err(CliError::usage(format!(
            "--set {}: the board fixes the loop, the sensors and the plant; --set changes \
             the controller (controller.*) or the design model (params.*)",
            a.dotted()
        )));
    }
    let nominal = nominal_config(board, &controller);
    let cfg = crate::offline::config::apply(nominal, &args.set)?;
    cfg.validate()?;
    Ok(cfg.controller)
}

fn realaigym(
    args: &RealAiGymArgs,
    server: &ServerArgs,
    out: &mut impl Write,
) -> Result<(), CliError> {
    let name: BoardName = args
        .board
        .parse()
        .map_err(|e: pendulab_control::benchmark::BenchmarkError| CliError::usage(e.to_string()))?;
    let board = Board::new(name).with_seed(args.seed);
    let controller = controller_for(&board, args)?;
    if args.remote || crate::remote::args::server_named() {
        if args.csv.is_some() {
            return Err(CliError::usage(
                "--csv writes trajectories of a board run here; the server keeps only each \
                 run's figures",
            ));
        }
        let table = remote(&board, &controller, server, args.quiet)?;
        return write_table(out, args.json, &board, &controller, &table);
    }
    if let Some(dir) = &args.csv {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let runner = BoardRunner::new(board, &controller)?;
    let runs = runner.runs();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()
        .context("the worker pool")?;
    let total = runs.len();
    let bar = crate::remote::progress::bar(
        if args.quiet || total == 1 {
            0
        } else {
            total as u64
        },
        "{spinner} board [{bar:40}] {pos}/{len} runs  {per_sec}  ETA {eta}",
    );
    let started = std::time::Instant::now();
    let results: Vec<Result<RunResult, CliError>> = pool.install(|| {
        runs.par_iter()
            .map(|spec| {
                let r = runner.run(spec);
                if let Some(dir) = &args.csv {
                    write_csv(&dir.join(file_name(spec, total)), &r)?;
                }
                bar.inc(1);
                Ok(r)
            })
            .collect()
    });
    bar.finish_and_clear();
    let results = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    let table = runner
        .table(&results)
        .map_err(|e| CliError::Failed(e.into()))?;
    let elapsed = started.elapsed().as_secs_f64();
    write_table(
        out,
        args.json,
        &board,
        &controller,
        &document(&board, &table),
    )?;
    if !args.quiet && !args.json && total > 1 {
        eprintln!("{total} runs in {elapsed:.1} s");
    }
    Ok(())
}

fn write_table(
    out: &mut impl Write,
    json: bool,
    board: &Board,
    controller: &ControllerSpec,
    table: &BenchmarkTable,
) -> Result<(), CliError> {
    if json {
        writeln!(out, "{}", table_json(board, controller, table)).context("stdout")?;
    } else {
        print_table(out, board, controller, table).context("stdout")?;
    }
    Ok(())
}

/// `run_000.csv`, … for a robustness board, `trajectory.csv` for a simulation board.
fn file_name(spec: &RunSpec, total: usize) -> String {
    if total == 1 {
        return "trajectory.csv".into();
    }
    let what = match spec.condition {
        Condition::Nominal => "nominal".to_string(),
        Condition::Model {
            parameter, level, ..
        } => format!("model_{}_{level:02}", parameter.name()),
        Condition::VelocityNoise { level, rep, .. } => format!("velocity_noise_{level:02}_{rep}"),
        Condition::TorqueNoise { level, rep, .. } => format!("torque_noise_{level:02}_{rep}"),
        Condition::TorqueResponse { level, .. } => format!("torque_response_{level:02}"),
        Condition::Delay { level, .. } => format!("delay_{level:02}"),
        Condition::Perturbation { rep, .. } => format!("perturbation_{rep:02}"),
    };
    format!("run_{:03}_{what}.csv", spec.index)
}

fn write_csv(path: &Path, r: &RunResult) -> Result<(), CliError> {
    let (pending, file) = PendingFile::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    csv::write(&r.trajectory, &mut w)
        .and_then(|()| w.flush())
        .with_context(|| format!("cannot write {}", path.display()))?;
    drop(w);
    pending.commit()?;
    Ok(())
}

fn print_table(
    out: &mut impl Write,
    board: &Board,
    controller: &ControllerSpec,
    t: &BenchmarkTable,
) -> std::io::Result<()> {
    writeln!(
        out,
        "board {} ({}), controller {}",
        board.name,
        board.model_file,
        controller.kind()
    )?;
    if let (Some(m), Scoring::Performance(table)) = (&t.metrics, &board.scoring) {
        let rows = [
            (
                Criterion::SwingupTime,
                "swing-up time [s]",
                m.swingup_time_s,
            ),
            (Criterion::Energy, "energy [J]", m.energy_j),
            (Criterion::MaxTau, "max torque [N·m]", m.max_tau_nm),
            (
                Criterion::IntegratedTau,
                "integrated torque [N·m·s]",
                m.integrated_tau_nm_s,
            ),
            (Criterion::TorqueCost, "torque cost [N²m²]", m.torque_cost),
            (
                Criterion::TauSmoothness,
                "torque smoothness [N·m]",
                m.tau_smoothness_nm,
            ),
            (
                Criterion::VelocityCost,
                "velocity cost [m²/s²]",
                m.velocity_cost,
            ),
        ];
        writeln!(
            out,
            "{:<28} {:>12}  {:>12}",
            "metric", "value", "weight / norm"
        )?;
        for (c, label, value) in rows {
            let w = table
                .weights
                .iter()
                .find(|w| w.criterion == c)
                .map_or("–".to_string(), |w| format!("{} / {}", w.weight, w.norm));
            writeln!(out, "{label:<28} {value:>12.4}  {w:>12}")?;
        }
        writeln!(out, "{:<28} {:>12}", "success", m.success)?;
        let version = match table.version {
            ScoreVersion::V1 => "v1",
            ScoreVersion::V2 => "v2",
            ScoreVersion::V3 => "v3",
        };
        writeln!(
            out,
            "{:<28} {:>12.3}",
            format!("RealAI score ({version})"),
            t.score
        )?;
    } else {
        writeln!(out, "{:<24} {:>12}  {:>7}", "family", "passed / of", "%")?;
        for f in &t.families {
            writeln!(
                out,
                "{:<24} {:>12}  {:>7.1}",
                f.family,
                format!("{} / {}", f.passed, f.out_of),
                100.0 * f.fraction
            )?;
        }
        writeln!(
            out,
            "{:<24} {:>12}  {:>7.3}",
            "robustness score", "", t.score
        )?;
    }
    Ok(())
}

fn table_json(board: &Board, controller: &ControllerSpec, t: &BenchmarkTable) -> serde_json::Value {
    serde_json::json!({
        "board": board.name.as_str(),
        "model_file": board.model_file,
        "seed": board.seed,
        "controller": controller,
        "table": t,
    })
}

/// The board as a study on the server: POST it, follow its progress, read its table.
fn remote(
    board: &Board,
    controller: &ControllerSpec,
    server: &ServerArgs,
    quiet: bool,
) -> Result<BenchmarkTable, CliError> {
    let req = StudyRequest {
        benchmark: Some(BenchmarkRequest {
            board: board.name.as_str().into(),
            controller: Some(controller.clone()),
            seed: board.seed,
        }),
        ..StudyRequest::default()
    };
    let r = crate::remote::client::Remote::new(server)?;
    let (end, _) = crate::remote::studies::follow(&r, &req, "board", "runs", quiet)?;
    match (end.summary.and_then(|s| s.benchmark), end.error) {
        (Some(t), _) => Ok(t),
        (None, Some(e)) => Err(CliError::Failed(anyhow::anyhow!("the board failed: {e}"))),
        (None, None) => Err(CliError::Failed(anyhow::anyhow!(
            "the study ended {} without the board's table",
            end.progress.state.as_str()
        ))),
    }
}
