//! The four pendubot boards pendulab scores against (realaigym.md §1, §4): `sim-v1`,
//! `sim-v2` (performance, one nominal run, RealAI score v1/v2) and `robust-v1`,
//! `robust-v2` (robustness, 672/722 runs, family scores and R).
//!
//! A board is resolved once into everything a runner and the scorer need: its model file
//! and the nominal plant after the boards' overrides, dt, t_final, x0, goal, the height
//! rule and how it is scored.

use std::fmt;
use std::str::FromStr;

use super::metrics::{HeightRule, Metrics};
use super::model_file::{ModelParams, DESIGN_A0_MODEL_2_0, DESIGN_C1_MODEL_1_0};
use super::robust::{
    run_seed, Condition, Protocol, RobustnessScore, RunOutcome, RunSpec, ROBUST_V1, ROBUST_V2,
    UPRIGHT,
};
use super::score::{ScoreTable, SIM_V1, SIM_V2};
use super::trajectory::{RelState, Trajectory};
use super::BenchmarkError;

/// A board's name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BoardName {
    /// simulation_v1: design A.0, RealAI score v1.
    SimV1,
    /// simulation_v2: design C.1, RealAI score v2.
    SimV2,
    /// robustness_v1: design A.0, five families.
    RobustV1,
    /// robustness_v2: design C.1, six families.
    RobustV2,
}

impl BoardName {
    /// Every board, in the order the names are listed.
    pub const ALL: [BoardName; 4] = [
        BoardName::SimV1,
        BoardName::SimV2,
        BoardName::RobustV1,
        BoardName::RobustV2,
    ];

    /// The name as written on a command line or in a config.
    pub fn as_str(&self) -> &'static str {
        match self {
            BoardName::SimV1 => "sim-v1",
            BoardName::SimV2 => "sim-v2",
            BoardName::RobustV1 => "robust-v1",
            BoardName::RobustV2 => "robust-v2",
        }
    }
}

impl fmt::Display for BoardName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for BoardName {
    type Err = BenchmarkError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        BoardName::ALL
            .into_iter()
            .find(|b| b.as_str() == s)
            .ok_or_else(|| BenchmarkError::UnknownBoard {
                name: s.to_owned(),
                valid: BoardName::ALL.map(|b| b.as_str()).join(", "),
            })
    }
}

/// How a board scores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scoring {
    /// One trajectory's metrics through a RealAI score table.
    Performance(ScoreTable),
    /// Run outcomes through a robustness protocol.
    Robustness(Protocol),
}

/// One board, resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Which board.
    pub name: BoardName,
    /// The model file, a DP path (§1).
    pub model_file: &'static str,
    /// The file's parameters as identified.
    pub identified: ModelParams,
    /// The nominal plant: the file with the boards' overrides (limit [6, 0], Ir = b = cf
    /// = 0). Its l are the real link lengths the height rule uses.
    pub plant: ModelParams,
    /// Control and integration step (s): 0.002, one RK4 step with the torque held.
    pub dt_s: f64,
    /// Run length (s): 10.
    pub t_final_s: f64,
    /// Start state: hanging at rest.
    pub x0: RelState,
    /// Goal: upright at rest, [π, 0, 0, 0].
    pub goal: RelState,
    /// Up ⇔ y_ee > 0.9 (l1 + l2) = 0.45 m.
    pub height: HeightRule,
    /// How it is scored.
    pub scoring: Scoring,
    /// Base of the runs' seeds ([`super::robust::run_seed`]); 0 unless set.
    pub seed: u64,
}

impl Board {
    /// The board's definition (§1 for the files and run settings, §3 and §4 for scoring).
    pub fn new(name: BoardName) -> Self {
        let (model_file, identified, scoring) = match name {
            BoardName::SimV1 => (A0_FILE, DESIGN_A0_MODEL_2_0, Scoring::Performance(SIM_V1)),
            BoardName::SimV2 => (C1_FILE, DESIGN_C1_MODEL_1_0, Scoring::Performance(SIM_V2)),
            BoardName::RobustV1 => (A0_FILE, DESIGN_A0_MODEL_2_0, Scoring::Robustness(ROBUST_V1)),
            BoardName::RobustV2 => (C1_FILE, DESIGN_C1_MODEL_1_0, Scoring::Robustness(ROBUST_V2)),
        };
        let plant = identified.with_board_overrides();
        Self {
            name,
            model_file,
            identified,
            plant,
            dt_s: 0.002,
            t_final_s: 10.0,
            x0: RelState::HANGING,
            goal: UPRIGHT,
            height: HeightRule::new(plant.l_m),
            scoring,
            seed: 0,
        }
    }

    /// The same board with another base seed for its runs.
    pub fn with_seed(self, seed: u64) -> Self {
        Self { seed, ..self }
    }

    /// [u1_max, u2_max] (N·m): [6, 0], the elbow passive.
    pub fn torque_limit_nm(&self) -> [f64; 2] {
        self.plant.torque_limit_nm
    }

    /// Steps per run, t_final / dt = 5000 (`while t < tf`; the CSV keeps 5000 rows).
    pub fn steps(&self) -> usize {
        (self.t_final_s / self.dt_s).round() as usize
    }

    /// The runs to simulate: the one nominal run of a performance board, or every
    /// robustness run ([`Protocol::runs`]).
    pub fn runs(&self) -> Vec<RunSpec> {
        match &self.scoring {
            Scoring::Performance(_) => vec![RunSpec {
                index: 0,
                seed: run_seed(self.seed, 0),
                condition: Condition::Nominal,
            }],
            Scoring::Robustness(p) => p.runs(&self.plant, self.dt_s, self.seed),
        }
    }

    /// The plant a run simulates: the nominal plant, or for a model-family run the
    /// nominal plant with its one parameter changed (the controller keeps the nominal).
    pub fn plant_for(&self, run: &RunSpec) -> ModelParams {
        match run.condition {
            Condition::Model {
                parameter, value, ..
            } => parameter.apply(&self.plant, value),
            _ => self.plant,
        }
    }

    /// A performance board's metrics and RealAI score of one trajectory.
    pub fn score_trajectory(&self, traj: &Trajectory) -> Result<(Metrics, f64), BenchmarkError> {
        let Scoring::Performance(table) = &self.scoring else {
            return Err(self.wrong("a trajectory score"));
        };
        let m = Metrics::of(traj, &self.height, self.t_final_s);
        Ok((m, table.score(&m)))
    }

    /// A robustness board's verdict on one run from its recorded true states.
    pub fn run_success(&self, states: &[RelState]) -> Result<bool, BenchmarkError> {
        let Scoring::Robustness(p) = &self.scoring else {
            return Err(self.wrong("a run's success"));
        };
        Ok(p.success.is_success(states))
    }

    /// A robustness board's family scores and R from the outcomes of all its runs.
    pub fn score_runs(&self, outcomes: &[RunOutcome]) -> Result<RobustnessScore, BenchmarkError> {
        let Scoring::Robustness(p) = &self.scoring else {
            return Err(self.wrong("robustness scores"));
        };
        p.score(self.name.as_str(), &self.runs(), outcomes)
    }

    fn wrong(&self, asked: &'static str) -> BenchmarkError {
        BenchmarkError::WrongScoring {
            board: self.name.as_str(),
            scored_by: match &self.scoring {
                Scoring::Performance(_) => "a RealAI score",
                Scoring::Robustness(_) => "robustness runs",
            },
            asked,
        }
    }
}

const A0_FILE: &str =
    "data/system_identification/identified_parameters/design_A.0/model_2.0/model_parameters.yml";
const C1_FILE: &str =
    "data/system_identification/identified_parameters/design_C.1/model_1.0/model_parameters.yml";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::benchmark::robust::Family;
    use crate::benchmark::trajectory::Row;
    use std::f64::consts::PI;

    #[test]
    fn names_parse_print_and_refuse_strangers() {
        for b in BoardName::ALL {
            assert_eq!(b.as_str().parse::<BoardName>().expect("valid"), b);
            assert_eq!(b.to_string(), b.as_str());
        }
        let err = "sim-v3".parse::<BoardName>().expect_err("unknown");
        let msg = err.to_string();
        assert!(msg.contains("`sim-v3`"), "{msg}");
        for b in BoardName::ALL {
            assert!(msg.contains(b.as_str()), "{msg}");
        }
        assert!("Sim-V1".parse::<BoardName>().is_err());
    }

    #[test]
    fn boards_carry_the_spec_settings() {
        for name in BoardName::ALL {
            let b = Board::new(name);
            assert_eq!((b.dt_s, b.t_final_s, b.steps()), (0.002, 10.0, 5000));
            assert_eq!(b.x0.to_array(), [0.0; 4]);
            assert_eq!(b.goal.to_array(), [PI, 0.0, 0.0, 0.0]);
            assert_eq!(b.torque_limit_nm(), [6.0, 0.0]);
            assert!((b.height.threshold_m() - 0.45).abs() < 1e-15);
            assert_eq!(
                (b.plant.ir_kg_m2, b.plant.b_nm_s, b.plant.cf_nm),
                (0.0, [0.0; 2], [0.0; 2])
            );
        }
        let v1 = Board::new(BoardName::SimV1);
        assert_eq!(v1.identified, DESIGN_A0_MODEL_2_0);
        assert!(v1.model_file.contains("design_A.0/model_2.0"));
        assert!(matches!(v1.scoring, Scoring::Performance(t) if t == SIM_V1));
        let r2 = Board::new(BoardName::RobustV2);
        assert_eq!(r2.identified, DESIGN_C1_MODEL_1_0);
        assert!(r2.model_file.contains("design_C.1/model_1.0"));
        assert!(matches!(r2.scoring, Scoring::Robustness(p) if p == ROBUST_V2));
        assert_eq!(
            Board::new(BoardName::RobustV1).identified,
            DESIGN_A0_MODEL_2_0
        );
        assert_eq!(Board::new(BoardName::SimV2).identified, DESIGN_C1_MODEL_1_0);
    }

    #[test]
    fn a_runner_lists_runs_simulates_and_hands_outcomes_back() {
        let board = Board::new(BoardName::RobustV2).with_seed(3);
        let runs = board.runs();
        assert_eq!(runs.len(), 722);
        // A stand-in runner: model runs end upright, the rest hanging.
        let outcomes: Vec<RunOutcome> = runs
            .iter()
            .map(|spec| {
                let end = match spec.condition {
                    Condition::Model { .. } => UPRIGHT,
                    _ => RelState::HANGING,
                };
                RunOutcome {
                    spec: *spec,
                    success: board
                        .run_success(&[board.x0, end])
                        .expect("robustness board"),
                }
            })
            .collect();
        let s = board.score_runs(&outcomes).expect("all runs");
        assert_eq!(s.family(Family::Model).map(|f| f.fraction), Some(1.0));
        assert_eq!(s.family(Family::Delay).map(|f| f.fraction), Some(0.0));
        assert!((s.overall - 1.0 / 6.0).abs() < 1e-15);
        // The outcomes of another seed's runs are not this board's.
        assert!(Board::new(BoardName::RobustV2)
            .score_runs(&outcomes)
            .is_err());
    }

    #[test]
    fn model_runs_get_their_plant_and_the_others_the_nominal_one() {
        let board = Board::new(BoardName::RobustV1);
        for run in board.runs() {
            let plant = board.plant_for(&run);
            match run.condition {
                Condition::Model {
                    parameter, value, ..
                } => assert_eq!(plant, parameter.apply(&board.plant, value)),
                _ => assert_eq!(plant, board.plant),
            }
        }
        let sim = Board::new(BoardName::SimV1);
        let runs = sim.runs();
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].condition, Condition::Nominal);
        assert_eq!(sim.plant_for(&runs[0]), sim.plant);
    }

    #[test]
    fn each_board_refuses_the_other_kind_of_scoring() {
        let traj = Trajectory::new(vec![
            Row {
                t_s: 0.0,
                x: RelState::HANGING,
                u_nm: [0.0; 2],
            },
            Row {
                t_s: 10.0,
                x: RelState::HANGING,
                u_nm: [0.0; 2],
            },
        ])
        .expect("valid");
        let robust = Board::new(BoardName::RobustV1);
        let err = robust
            .score_trajectory(&traj)
            .expect_err("robustness board");
        assert!(err.to_string().contains("robust-v1"), "{err}");
        let sim = Board::new(BoardName::SimV2);
        assert!(sim.score_runs(&[]).is_err());
        assert!(sim.run_success(&[]).is_err());
        // Never up: a finite time t_{N−1}, no success, score 0.
        let (m, s) = sim.score_trajectory(&traj).expect("performance board");
        assert_eq!((m.swingup_time_s, m.success, s), (10.0, false, 0.0));
    }

    #[test]
    fn a_sim_board_scores_a_trajectory_with_its_table_and_real_link_lengths() {
        // Hanging until t = 1, upright from t = 1 on, u1 = 1 N·m throughout, at rest:
        // 0.5 s steps to 10 s (21 rows).
        let rows = (0..=20)
            .map(|k| {
                let t = 0.5 * k as f64;
                Row {
                    t_s: t,
                    x: if t >= 1.0 { UPRIGHT } else { RelState::HANGING },
                    u_nm: [1.0, 0.0],
                }
            })
            .collect();
        let traj = Trajectory::new(rows).expect("valid");
        let board = Board::new(BoardName::SimV1);
        let (m, s) = board.score_trajectory(&traj).expect("performance board");
        // Up from row 2 (t = 1) to the end: 1 s. One jump Δq1 = π at u1 = 1: energy π;
        // speeds 0: velocity cost 0. ∫|τ| = 1 · 10 s, cost = 1² · 10 s, smoothness 0,
        // max τ 1.
        assert_eq!(m.swingup_time_s, 1.0);
        assert!(m.success);
        assert!((m.energy_j - PI).abs() < 1e-15);
        let expected = 1.0
            - (0.2 * 1.0 / 10.0
                + 0.1 * 1.0 / 6.0
                + 0.1 * PI / 100.0
                + 0.1 * 10.0 / 60.0
                + 0.1 * 10.0 / 360.0);
        assert!((s - expected).abs() < 1e-12, "{s} vs {expected}");
    }
}
