//! `pendulab benchmark realaigym --board NAME`: one of RealAIGym's pendubot leaderboards
//! run here, on a `rayon` pool, through pendulab's own control loop
//! ([`pendulab_control::benchmark::runner`]); prints the board's table and can write every
//! trajectory in their CSV layout, so their scripts can score it too.
//!
//! `--set` takes the paths and short names of `simulate` and changes the controller or the
//! design model (`params.*`); the rest of a run is the board's and a set there is refused.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Context as _;
use clap::{Args, Subcommand};
use pendulab_control::benchmark::board::{Board, BoardName};
use pendulab_control::benchmark::robust::{Condition, RunSpec};
use pendulab_control::benchmark::runner::{
    default_controller, nominal_config, BoardRunner, BoardTable, RunResult,
};
use pendulab_control::benchmark::score::{Criterion, ScoreVersion};
use pendulab_control::benchmark::{board::Scoring, csv};
use pendulab_protocol::swing_up::SwingUpSpec;
use pendulab_protocol::{ControllerSpec, Validate};
use rayon::prelude::*;

use crate::output::PendingFile;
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
}

/// The controller names `--controller` takes.
const CONTROLLERS: [&str; 2] = ["trajectory_swing_up", "swing_up"];

/// Runs `pendulab benchmark`.
pub fn run(args: &BenchmarkArgs, out: &mut impl Write) -> Result<(), CliError> {
    match &args.suite {
        Suite::Realaigym(a) => realaigym(a, out),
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
    let cfg = crate::config::apply(nominal, &args.set)?;
    cfg.validate()?;
    Ok(cfg.controller)
}

fn realaigym(args: &RealAiGymArgs, out: &mut impl Write) -> Result<(), CliError> {
    let name: BoardName = args
        .board
        .parse()
        .map_err(|e: pendulab_control::benchmark::BenchmarkError| CliError::usage(e.to_string()))?;
    let board = Board::new(name).with_seed(args.seed);
    let controller = controller_for(&board, args)?;
    if let Some(dir) = &args.csv {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let runner = BoardRunner::new(board, &controller)?;
    let runs = runner.runs();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()
        .context("the worker pool")?;
    let done = AtomicUsize::new(0);
    let total = runs.len();
    let started = std::time::Instant::now();
    let results: Vec<Result<RunResult, CliError>> = pool.install(|| {
        runs.par_iter()
            .map(|spec| {
                let r = runner.run(spec);
                if let Some(dir) = &args.csv {
                    write_csv(&dir.join(file_name(spec, total)), &r)?;
                }
                let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                if !args.quiet && (n % 50 == 0 || n == total) && total > 1 {
                    eprint!("\r{n}/{total} runs");
                    if n == total {
                        eprintln!();
                    }
                }
                Ok(r)
            })
            .collect()
    });
    let results = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    let table = runner
        .table(&results)
        .map_err(|e| CliError::Failed(e.into()))?;
    let elapsed = started.elapsed().as_secs_f64();
    if args.json {
        writeln!(out, "{}", table_json(&board, &controller, &table)).context("stdout")?;
    } else {
        print_table(out, &board, &controller, &table).context("stdout")?;
        if !args.quiet {
            eprintln!("{total} runs in {elapsed:.1} s");
        }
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

fn criterion_label(c: Criterion) -> &'static str {
    match c {
        Criterion::SwingupTime => "swing-up time [s]",
        Criterion::MaxTau => "max torque [N·m]",
        Criterion::Energy => "energy [J]",
        Criterion::IntegratedTau => "integrated torque [N·m·s]",
        Criterion::TorqueCost => "torque cost [N²m²]",
        Criterion::TauSmoothness => "torque smoothness [N·m]",
        Criterion::VelocityCost => "velocity cost [m²/s²]",
        Criterion::Uptime => "uptime [s]",
    }
}

const SHOWN: [Criterion; 7] = [
    Criterion::SwingupTime,
    Criterion::Energy,
    Criterion::MaxTau,
    Criterion::IntegratedTau,
    Criterion::TorqueCost,
    Criterion::TauSmoothness,
    Criterion::VelocityCost,
];

fn print_table(
    out: &mut impl Write,
    board: &Board,
    controller: &ControllerSpec,
    table: &BoardTable,
) -> std::io::Result<()> {
    writeln!(
        out,
        "board {} ({}), controller {}",
        board.name,
        board.model_file,
        controller.kind()
    )?;
    match (table, &board.scoring) {
        (BoardTable::Performance { metrics, score }, Scoring::Performance(t)) => {
            writeln!(
                out,
                "{:<28} {:>12}  {:>12}",
                "metric", "value", "weight / norm"
            )?;
            for c in SHOWN {
                let w = t
                    .weights
                    .iter()
                    .find(|w| w.criterion == c)
                    .map_or("–".to_string(), |w| format!("{} / {}", w.weight, w.norm));
                writeln!(
                    out,
                    "{:<28} {:>12.4}  {:>12}",
                    criterion_label(c),
                    metrics.value(c),
                    w
                )?;
            }
            writeln!(out, "{:<28} {:>12}", "success", metrics.success)?;
            let version = match t.version {
                ScoreVersion::V1 => "v1",
                ScoreVersion::V2 => "v2",
                ScoreVersion::V3 => "v3",
            };
            writeln!(
                out,
                "{:<28} {:>12.3}",
                format!("RealAI score ({version})"),
                score
            )?;
        }
        (BoardTable::Robustness(r), _) => {
            writeln!(out, "{:<24} {:>12}  {:>7}", "family", "passed / of", "%")?;
            for f in &r.families {
                writeln!(
                    out,
                    "{:<24} {:>12}  {:>7.1}",
                    f.family.label(),
                    format!("{} / {}", f.passed, f.out_of),
                    100.0 * f.fraction
                )?;
            }
            writeln!(
                out,
                "{:<24} {:>12}  {:>7.3}",
                "robustness score", "", r.overall
            )?;
        }
        _ => {}
    }
    Ok(())
}

fn table_json(board: &Board, controller: &ControllerSpec, table: &BoardTable) -> serde_json::Value {
    let body = match table {
        BoardTable::Performance { metrics, score } => serde_json::json!({
            "swingup_time_s": metrics.swingup_time_s,
            "success": metrics.success,
            "max_tau_nm": metrics.max_tau_nm,
            "energy_j": metrics.energy_j,
            "integrated_tau_nm_s": metrics.integrated_tau_nm_s,
            "torque_cost": metrics.torque_cost,
            "tau_smoothness_nm": metrics.tau_smoothness_nm,
            "velocity_cost": metrics.velocity_cost,
            "score": score,
        }),
        BoardTable::Robustness(r) => serde_json::json!({
            "families": r.families.iter().map(|f| serde_json::json!({
                "family": f.family.label(),
                "passed": f.passed,
                "out_of": f.out_of,
                "fraction": f.fraction,
            })).collect::<Vec<_>>(),
            "score": r.overall,
        }),
    };
    serde_json::json!({
        "board": board.name.as_str(),
        "model_file": board.model_file,
        "seed": board.seed,
        "controller": controller,
        "table": body,
    })
}
