//! A board run as a study ([`pendulab_protocol::benchmark`]): the runner for a request,
//! each run's point metrics, and the board's table from the points.
//!
//! A point is one [`RunSpec`] of the board, by index; its `success` is the board's verdict
//! on that run (the ε rule of a robustness board, the height rule of a simulation board).
//! The table is recomputed from the points' successes (robustness) or from the one run,
//! repeated (simulation: the run is deterministic and its plan cached).

use std::sync::Arc;

use pendulab_protocol::benchmark::{BenchmarkRequest, BenchmarkTable, BoardMetrics, FamilyRow};
use pendulab_protocol::study::{PointMetrics, PointResult};
use pendulab_protocol::{Validate, ValidationErrors};

use super::board::{Board, BoardName};
use super::robust::{RunOutcome, RunSpec};
use super::runner::{default_controller, BoardRunner, BoardTable, RunResult};
use crate::ControlError;

/// One run of a board as a study's point: the board's runner (shared by its points) and
/// the run.
#[derive(Debug, Clone)]
pub struct BoardPoint {
    /// The board with its controller designed.
    pub runner: Arc<BoardRunner>,
    /// The run.
    pub spec: RunSpec,
}

/// The same run of the same runner.
impl PartialEq for BoardPoint {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.runner, &other.runner) && self.spec == other.spec
    }
}

/// The runner for `req` (validated here; its controller designed once).
pub fn runner_for(req: &BenchmarkRequest) -> Result<Arc<BoardRunner>, ControlError> {
    let mut e = ValidationErrors::new();
    req.validate_into("benchmark", &mut e);
    e.into_result()?;
    let name: BoardName = req.board.parse().map_err(|err: super::BenchmarkError| {
        let mut e = ValidationErrors::new();
        e.push("benchmark.board", err.to_string());
        ControlError::Invalid(e)
    })?;
    let board = Board::new(name).with_seed(req.seed);
    let controller = req
        .controller
        .clone()
        .unwrap_or_else(|| default_controller(name));
    Ok(Arc::new(BoardRunner::new(board, &controller)?))
}

/// One run's point metrics: the torque figures of the study's columns from its
/// trajectory, `diverged` for a non-finite run, `success` the board's verdict. A benchmark
/// has no gain schedule, so the controllability column is 0.
pub fn point_metrics(runner: &BoardRunner, r: &RunResult) -> PointMetrics {
    let rows = r.trajectory.rows();
    let limit = runner.board().torque_limit_nm()[0];
    let n = rows.len() as f64;
    let (mut max_u, mut sum_u2, mut work, mut abs_work, mut saturated) = (0.0f64, 0.0, 0.0, 0.0, 0);
    for (k, row) in rows.iter().enumerate() {
        let u = row.u_nm[0];
        max_u = max_u.max(u.abs());
        sum_u2 += u * u;
        saturated += u64::from(u.abs() >= limit);
        if let Some(next) = rows.get(k + 1) {
            let dq1 = next.x.q_rad[0] - row.x.q_rad[0];
            work += u * dq1;
            abs_work += (u * dq1).abs();
        }
    }
    // Each board answers the question its scoring asks; the other errs, and is not asked.
    let success = match runner.board().scoring {
        super::board::Scoring::Performance(_) => runner
            .board()
            .score_trajectory(&r.trajectory)
            .is_ok_and(|(m, _)| m.success),
        super::board::Scoring::Robustness(_) => runner.outcome(r).is_ok_and(|o| o.success),
    };
    PointMetrics {
        max_abs_u_nm: max_u,
        rms_u_nm: (sum_u2 / n.max(1.0)).sqrt(),
        motor_work_j: work,
        motor_abs_work_j: abs_work,
        settling_time_s: None,
        max_theta2_dev_rad: 0.0,
        saturated_steps: saturated,
        diverged: r.faulted,
        success,
        max_controllability_cond: 0.0,
        min_u_max_nm: None,
    }
}

/// Evaluates run `spec` as a point.
pub fn evaluate(runner: &BoardRunner, spec: &RunSpec) -> PointMetrics {
    point_metrics(runner, &runner.run(spec))
}

/// The board's table from all its points (any order); `None` while points are missing
/// (a cancelled study) or on a request that is not a benchmark's.
pub fn table(req: &BenchmarkRequest, results: &[PointResult]) -> Option<BenchmarkTable> {
    let runner = runner_for(req).ok()?;
    let runs = runner.runs();
    let table = if runs.len() == 1 {
        runner.table(&[runner.run(&runs[0])]).ok()?
    } else {
        let outcomes: Vec<RunOutcome> = results
            .iter()
            .map(|p| {
                let spec = *runs.get(usize::try_from(p.index).ok()?)?;
                Some(RunOutcome {
                    spec,
                    success: p.metrics.as_ref().is_some_and(|m| m.success),
                })
            })
            .collect::<Option<_>>()?;
        BoardTable::Robustness(runner.board().score_runs(&outcomes).ok()?)
    };
    Some(document(runner.board(), &table))
}

/// The wire form of a board's table.
pub fn document(board: &Board, table: &BoardTable) -> BenchmarkTable {
    match table {
        BoardTable::Performance { metrics: m, score } => BenchmarkTable {
            board: board.name.as_str().into(),
            score: *score,
            metrics: Some(BoardMetrics {
                swingup_time_s: m.swingup_time_s,
                success: m.success,
                max_tau_nm: m.max_tau_nm,
                energy_j: m.energy_j,
                integrated_tau_nm_s: m.integrated_tau_nm_s,
                torque_cost: m.torque_cost,
                tau_smoothness_nm: m.tau_smoothness_nm,
                velocity_cost: m.velocity_cost,
            }),
            families: Vec::new(),
        },
        BoardTable::Robustness(r) => BenchmarkTable {
            board: board.name.as_str().into(),
            score: r.overall,
            metrics: None,
            families: r
                .families
                .iter()
                .map(|f| FamilyRow {
                    family: f.family.label().into(),
                    passed: f.passed as u64,
                    out_of: f.out_of as u64,
                    fraction: f.fraction,
                })
                .collect(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::study::StudyRequest;

    #[test]
    fn a_board_study_counts_its_runs_and_refuses_strangers_by_field() {
        for (name, runs) in pendulab_protocol::benchmark::BOARDS {
            let board = Board::new(name.parse().expect("the protocol's names are the boards'"));
            assert_eq!(board.runs().len() as u64, runs, "{name}");
        }
        let req = StudyRequest {
            benchmark: Some(BenchmarkRequest {
                board: "robust-v3".into(),
                controller: None,
                seed: 0,
            }),
            axes: vec![Default::default()],
            ..StudyRequest::default()
        };
        let err = req.validate().expect_err("unknown board").to_string();
        assert!(
            err.contains("benchmark.board") && err.contains("robust-v3"),
            "{err}"
        );
        assert!(err.contains("axes"), "{err}");
    }

    #[test]
    fn the_sim_board_as_one_point_gives_the_runners_table() {
        let req = BenchmarkRequest {
            board: "sim-v1".into(),
            controller: None,
            seed: 0,
        };
        let runner = runner_for(&req).expect("design");
        let runs = runner.runs();
        let m = evaluate(&runner, &runs[0]);
        assert!(m.success && !m.diverged);
        let point = PointResult {
            index: 0,
            coords: Vec::new(),
            seed: runs[0].seed,
            metrics: Some(m),
            error: None,
        };
        let t = table(&req, &[point]).expect("table");
        let direct = runner.run_all().expect("table");
        assert_eq!(t, document(runner.board(), &direct));
        assert!(t.metrics.is_some_and(|m| m.success) && t.families.is_empty());
    }
}
