//! The board runner: every [`RunSpec`] of a board simulated through pendulab's own control
//! loop ([`LoopCore`] on a [`SimPlant`], the loop every batch run and session uses), the
//! trajectories and true states collected, and the board's table computed from them.
//!
//! One run, as RealAIGym runs it (realaigym.md §1, §4): the board's nominal model is the
//! design (`params`); the plant is the nominal one or the model family's perturbed one;
//! RK4 at dt = 0.002 s for 10 s from hanging; the law reads the true state (velocity noise
//! and delay applied by [`crate::sensing`], torque response and noise by
//! [`crate::actuator`], clipped at 6 N·m); the perturbation pulses are added by the plant
//! after the clip. The controller is designed once per board and copied into each run.
//!
//! The safety envelope cannot end a benchmark run: their simulator has none, so θ2's limit
//! is π (wrapped, never exceeded) and θ1 and the speeds are unbounded. A non-finite state
//! still ends a run, which then fails.
//!
//! Single-threaded and deterministic; a caller may run the specs in parallel
//! ([`BoardRunner`] is `Sync`) and hand the outcomes back in any order.

use std::f64::consts::PI;

use pendulab_protocol::trajectory_swing_up::TrajectorySwingUpSpec;
use pendulab_protocol::{
    ActuatorSpec, ControllerSpec, DisturbanceSpec, Joint, LoopSpec, Maneuver, PlantParams,
    RunConfig, SensorSpec, TorquePulse,
};

use super::board::{Board, BoardName, Scoring};
use super::metrics::Metrics;
use super::robust::{Condition, RobustnessScore, RunOutcome, RunSpec};
use super::trajectory::{RelState, Row, Trajectory};
use super::BenchmarkError;
use crate::actuator::Motor;
use crate::closed_loop::LoopCore;
use crate::design::LoopDesign;
use crate::plant::SimPlant;
use crate::sensing::Sensing;
use crate::ControlError;

/// The trajectory swing-up's settings for each board: one set per board, chosen on the
/// nominal model only (the robustness boards' settings are never tuned per family).
pub fn trajectory_swing_up_for(board: BoardName) -> TrajectorySwingUpSpec {
    let base = TrajectorySwingUpSpec {
        use_true_state: true,
        u_max_nm: 6.0,
        ..TrajectorySwingUpSpec::default()
    };
    match board {
        // design A.0, robustness: the defaults' 3 s plan at up to 4.8 N·m, whose margin
        // to the limit the tracking feedback uses.
        BoardName::RobustV1 => base,
        // design A.0: v1's linear score charges the peak torque, so the plan keeps to
        // 2.1 N·m and takes 2.5 s.
        BoardName::SimV1 => TrajectorySwingUpSpec {
            horizon_s: 2.5,
            plan_share: 0.35,
            goal_weight: 2.0,
            velocity_weight: 3.0,
            final_weight: 1.0e6,
            ..base
        },
        // design C.1: v2's tanh score charges the speeds most, so they weigh 30.
        BoardName::SimV2 | BoardName::RobustV2 => TrajectorySwingUpSpec {
            horizon_s: 2.4,
            plan_share: 0.6,
            goal_weight: 10.0,
            velocity_weight: 30.0,
            torque_weight: 3.0,
            final_weight: 1.0e6,
            ..base
        },
    }
}

/// What a board is run with unless told otherwise: the trajectory swing-up with the
/// board's settings.
pub fn default_controller(board: BoardName) -> ControllerSpec {
    ControllerSpec::TrajectorySwingUp(trajectory_swing_up_for(board))
}

/// The run configuration of a board's nominal run with `controller`: the board's model as
/// `params`, dt, 10 s, 6 N·m, noise-free angles, the true state to the law.
pub fn nominal_config(board: &Board, controller: &ControllerSpec) -> RunConfig {
    let mut controller = controller.clone();
    // The protocol feeds the controller the true state.
    match &mut controller {
        ControllerSpec::SwingUp(s) => s.use_true_state = true,
        ControllerSpec::TrajectorySwingUp(s) => s.use_true_state = true,
        _ => {}
    }
    RunConfig {
        params: board.plant.to_pendulum(),
        controller,
        maneuver: Maneuver {
            duration_s: board.t_final_s,
            ..Maneuver::default()
        },
        sensor: SensorSpec {
            noise_std_rad: [0.0, 0.0],
            seed: board.seed,
            velocity_noise_std_rad_s: 0.0,
            delay_steps: 0,
        },
        loop_: LoopSpec {
            ts: board.dt_s,
            substeps: 1,
            u_max: Some(board.torque_limit_nm()[0]),
            theta2_limit_rad: PI,
            ..LoopSpec::default()
        },
        plant: None,
        actuator: ActuatorSpec::default(),
        disturbance: DisturbanceSpec::default(),
    }
}

/// The configuration of one run: the nominal one with the run's condition.
pub fn run_config(board: &Board, nominal: &RunConfig, run: &RunSpec) -> RunConfig {
    let mut cfg = nominal.clone();
    cfg.sensor.seed = run.seed;
    match run.condition {
        Condition::Nominal => {}
        Condition::Model { .. } => {
            cfg.plant = Some(PlantParams(board.plant_for(run).to_pendulum()));
        }
        Condition::VelocityNoise { sigma_rad_s, .. } => {
            cfg.sensor.velocity_noise_std_rad_s = sigma_rad_s;
        }
        Condition::TorqueNoise { sigma_nm, .. } => cfg.actuator.noise_std_nm = sigma_nm,
        Condition::TorqueResponse { k, .. } => cfg.actuator.response = k,
        Condition::Delay { steps, .. } => cfg.sensor.delay_steps = steps as u32,
        Condition::Perturbation { pulses, .. } => {
            cfg.disturbance.pulses = [Joint::O, Joint::A]
                .into_iter()
                .zip(pulses.joints)
                .flat_map(|(joint, ps)| {
                    ps.map(|p| TorquePulse {
                        joint,
                        amplitude_nm: p.amplitude_nm,
                        center_s: p.center_s,
                        width_s: p.width_s,
                    })
                })
                .collect();
        }
    }
    cfg
}

/// The start state twice, a second apart: a trajectory that never swings up, standing in
/// for a run cut short before its second row.
fn standing_in(cfg: &RunConfig) -> Result<Trajectory, BenchmarkError> {
    let x0 = crate::Vec4::from(cfg.initial_state());
    Trajectory::new(vec![
        Row::from_absolute(0.0, &x0, 0.0),
        Row::from_absolute(1.0, &x0, 0.0),
    ])
}

/// One simulated run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// The run as the board listed it.
    pub spec: RunSpec,
    /// Rows k = 0…N−1 (t_k, true x_k, applied u_k); fewer if the state became non-finite.
    pub trajectory: Trajectory,
    /// The state after the last step, x_N.
    pub final_state: RelState,
    /// The run ended early on a non-finite state.
    pub faulted: bool,
}

/// A board and one controller design, ready to run any of the board's runs.
#[derive(Debug, Clone)]
pub struct BoardRunner {
    board: Board,
    nominal: RunConfig,
    design: LoopDesign,
}

impl BoardRunner {
    /// Designs `controller` once on the board's nominal model.
    pub fn new(board: Board, controller: &ControllerSpec) -> Result<Self, ControlError> {
        let nominal = nominal_config(&board, controller);
        let design = LoopDesign::try_from(&nominal)?;
        Ok(Self {
            board,
            nominal,
            design,
        })
    }

    /// The board.
    pub fn board(&self) -> &Board {
        &self.board
    }

    /// The nominal run's configuration (what a session running the board's protocol uses).
    pub fn nominal(&self) -> &RunConfig {
        &self.nominal
    }

    /// Every run of the board.
    pub fn runs(&self) -> Vec<RunSpec> {
        self.board.runs()
    }

    /// Simulates one run.
    pub fn run(&self, spec: &RunSpec) -> RunResult {
        let cfg = run_config(&self.board, &self.nominal, spec);
        // The design is the board's; only the motor and the sensors are the run's own.
        let mut design = self.design.clone();
        design.motor = Motor::new(&cfg.actuator, cfg.sensor.seed);
        design.sensing = Sensing::new(&cfg.sensor);
        let mut core = LoopCore::from_design(design);
        let mut plant = SimPlant::new(&cfg);
        let steps = self.board.steps();
        let mut rows = Vec::with_capacity(steps);
        let mut faulted = false;
        for _ in 0..steps {
            let Ok(out) = core.step(&mut plant) else {
                faulted = true;
                break;
            };
            let x = crate::Vec4::from(out.sample.x);
            if out.fault.is_some() || !x.iter().all(|v| v.is_finite()) || !out.sample.u.is_finite()
            {
                faulted = true;
                break;
            }
            rows.push(Row::from_absolute(out.sample.t, &x, out.sample.u));
        }
        let last = plant.state();
        faulted |= !last.iter().all(|v| v.is_finite());
        // A run cut short before its second row still needs two rows to be a trajectory:
        // its start state twice, a second apart, which never counts as a swing-up.
        if rows.len() < 2 {
            let x0 = crate::Vec4::from(cfg.initial_state());
            rows = vec![
                Row::from_absolute(0.0, &x0, 0.0),
                Row::from_absolute(1.0, &x0, 0.0),
            ];
        }
        // Every row is finite (checked above) at t_k = k·dt, increasing; were one not, the
        // run would count as the never-swung-up stand-in.
        let trajectory = Trajectory::new(rows)
            .or_else(|_| standing_in(&cfg))
            .map_err(|_| ());
        let Ok(trajectory) = trajectory else {
            unreachable!("two finite rows one second apart are a trajectory")
        };
        RunResult {
            spec: *spec,
            trajectory,
            final_state: RelState::from_absolute(&last),
            faulted,
        }
    }

    /// A robustness run's verdict: the board's ε rule on x_0 … x_N; a faulted run fails.
    pub fn outcome(&self, result: &RunResult) -> Result<RunOutcome, BenchmarkError> {
        if result.faulted {
            return Ok(RunOutcome {
                spec: result.spec,
                success: false,
            });
        }
        let mut states: Vec<RelState> = result.trajectory.rows().iter().map(|r| r.x).collect();
        states.push(result.final_state);
        Ok(RunOutcome {
            spec: result.spec,
            success: self.board.run_success(&states)?,
        })
    }

    /// The board's table from the results of all its runs (any order).
    pub fn table(&self, results: &[RunResult]) -> Result<BoardTable, BenchmarkError> {
        match self.board.scoring {
            Scoring::Performance(_) => {
                let [only] = results else {
                    return Err(BenchmarkError::Outcomes {
                        board: self.board.name.as_str(),
                        reason: format!("{} results for its one run", results.len()),
                    });
                };
                let (metrics, score) = self.board.score_trajectory(&only.trajectory)?;
                Ok(BoardTable::Performance { metrics, score })
            }
            Scoring::Robustness(_) => {
                let outcomes = results
                    .iter()
                    .map(|r| self.outcome(r))
                    .collect::<Result<Vec<_>, _>>()?;
                Ok(BoardTable::Robustness(self.board.score_runs(&outcomes)?))
            }
        }
    }

    /// Runs every run in order and scores the board.
    pub fn run_all(&self) -> Result<BoardTable, BenchmarkError> {
        let results: Vec<RunResult> = self.runs().iter().map(|s| self.run(s)).collect();
        self.table(&results)
    }
}

/// A board's table.
#[derive(Debug, Clone, PartialEq)]
pub enum BoardTable {
    /// A simulation board: every metric, success and the RealAI score.
    Performance {
        /// The metrics of the one run.
        metrics: Metrics,
        /// Its RealAI score (v1 or v2).
        score: f64,
    },
    /// A robustness board: the family fractions and R.
    Robustness(RobustnessScore),
}

impl BoardTable {
    /// The board's headline figure: the RealAI score, or R.
    pub fn score(&self) -> f64 {
        match self {
            BoardTable::Performance { score, .. } => *score,
            BoardTable::Robustness(r) => r.overall,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[ignore = "prints the table: cargo test -p pendulab-control print_board -- --ignored"]
    fn print_board() {
        let name: BoardName = std::env::var("BOARD")
            .unwrap_or_else(|_| "sim-v1".into())
            .parse()
            .expect("board");
        let mut spec = trajectory_swing_up_for(name);
        if let Ok(json) = std::env::var("SPEC") {
            spec = serde_json::from_str(&json).expect("spec json");
        }
        let board = Board::new(name);
        let plan = crate::trajopt::Plan::for_config(&board.plant.to_pendulum(), &spec, 0.002)
            .expect("plan");
        println!(
            "iLQR: {} accepted, converged {}, cost {:?} -> {:?}",
            plan.costs.len(),
            plan.converged,
            plan.costs.first(),
            plan.costs.last()
        );
        let runner =
            BoardRunner::new(board, &ControllerSpec::TrajectorySwingUp(spec)).expect("design");
        println!("{:#?}", runner.run_all().expect("table"));
    }
}

#[cfg(test)]
mod board_tests {
    use super::*;
    use crate::benchmark::robust::{Family, ModelParameter};
    use crate::trajopt::Plan;

    #[test]
    fn sim_v1_swings_up_with_the_plan_and_scores_it() {
        let board = Board::new(BoardName::SimV1);
        let spec = trajectory_swing_up_for(BoardName::SimV1);
        let runner = BoardRunner::new(board, &ControllerSpec::TrajectorySwingUp(spec.clone()))
            .expect("design");
        let results: Vec<RunResult> = runner.runs().iter().map(|s| runner.run(s)).collect();
        let [only] = &results[..] else {
            panic!("one run");
        };
        assert!(!only.faulted);
        assert_eq!(only.trajectory.rows().len(), 5000);
        // The nominal plant is the design model: the run is the plan, row for row.
        let plan = Plan::for_config(&board.plant.to_pendulum(), &spec, 0.002).expect("plan");
        for (k, row) in only.trajectory.rows().iter().take(plan.steps()).enumerate() {
            assert_eq!(row.x, RelState::from_absolute(&plan.x[k]), "row {k}");
            assert_eq!(row.u_nm, [plan.u[k], 0.0], "row {k}");
        }
        let BoardTable::Performance { metrics, score } = runner.table(&results).expect("table")
        else {
            panic!("a performance board");
        };
        assert!(metrics.success);
        assert!(
            score > 0.891,
            "{score} does not beat the best published 0.891"
        );
        assert!(metrics.max_tau_nm <= 6.0);
    }

    #[test]
    fn runs_that_change_nothing_are_the_nominal_run_and_the_rest_their_condition() {
        let board = Board::new(BoardName::RobustV1);
        let runner =
            BoardRunner::new(board, &default_controller(BoardName::RobustV1)).expect("design");
        let runs = runner.runs();
        let nominal = runner.run(&RunSpec {
            index: 0,
            seed: 0,
            condition: Condition::Nominal,
        });
        // Ir = 0 (the nominal's), σ = 0 of both noises, no delay: the nominal run bit for
        // bit, whatever the seed; and it succeeds (it ends upright at rest).
        let unchanged: Vec<&RunSpec> = runs
            .iter()
            .filter(|r| {
                matches!(
                    r.condition,
                    Condition::Model {
                        parameter: ModelParameter::Ir,
                        level: 0,
                        ..
                    } | Condition::VelocityNoise { level: 0, .. }
                        | Condition::TorqueNoise { level: 0, .. }
                        | Condition::Delay { level: 0, .. }
                )
            })
            .collect();
        assert_eq!(unchanged.len(), 1 + 10 + 10 + 1);
        for spec in unchanged {
            let r = runner.run(spec);
            assert_eq!(r.trajectory, nominal.trajectory, "{:?}", spec.condition);
            assert_eq!(r.final_state, nominal.final_state);
            assert!(runner.outcome(&r).expect("robustness").success);
        }
        // Each family's condition reaches the configuration it names.
        let cfg = |pick: &dyn Fn(&Condition) -> bool| {
            let spec = runs.iter().find(|r| pick(&r.condition)).expect("a run");
            run_config(&board, runner.nominal(), spec)
        };
        let c = cfg(&|c| matches!(c, Condition::VelocityNoise { level: 20, .. }));
        assert_eq!(c.sensor.velocity_noise_std_rad_s, 0.5);
        let c = cfg(&|c| matches!(c, Condition::TorqueNoise { level: 20, .. }));
        assert_eq!(c.actuator.noise_std_nm, 1.1);
        let c = cfg(&|c| matches!(c, Condition::TorqueResponse { level: 0, .. }));
        assert_eq!(c.actuator.response, 0.1);
        let c = cfg(&|c| matches!(c, Condition::Delay { level: 20, .. }));
        assert_eq!(c.sensor.delay_steps, 20);
        let c = cfg(&|c| {
            matches!(
                c,
                Condition::Model {
                    parameter: ModelParameter::Cf2,
                    level: 20,
                    ..
                }
            )
        });
        let plant = c.plant.expect("a plant apart from the design").0;
        assert_eq!((plant.cf2, plant.cf1), (0.2, 0.0));
        assert_eq!(c.params, board.plant.to_pendulum());
        let v2 = Board::new(BoardName::RobustV2);
        let spec = v2
            .runs()
            .into_iter()
            .find(|r| r.condition.family() == Some(Family::Perturbation))
            .expect("a perturbation run");
        let c = run_config(
            &v2,
            &nominal_config(&v2, &default_controller(v2.name)),
            &spec,
        );
        let Condition::Perturbation { pulses, .. } = spec.condition else {
            unreachable!("found by family");
        };
        assert_eq!(c.disturbance.pulses.len(), 6);
        // Joint 2's pulses act between the links, at A; their sum at any t is the set's.
        let t = pulses.joints[1][0].center_s;
        let (at_o, at_a) = c.disturbance.torques_at(t);
        let [p1, p2] = pulses.torque_nm(t);
        assert!((at_o - p1).abs() < 1e-12 && (at_a - p2).abs() < 1e-12);
    }
}
