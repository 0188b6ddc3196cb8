//! The robustness protocols robustness_v1 and robustness_v2 (realaigym.md §4; DP
//! `analysis/benchmark.py`, `analysis/benchmark_scores.py`, `analysis/utils.py`,
//! `leaderboard/pendubot/robustness_v*/`): the success rule, the six families and their
//! values as data, the runs they expand to, and the family and overall scores.
//!
//! The protocol only describes runs and scores outcomes; a runner simulates. It takes the
//! board's [`RunSpec`]s, simulates each ([`Condition`] says what differs from the nominal
//! run), decides success with [`SuccessRule::is_success`] on the true states it recorded,
//! and hands the [`RunOutcome`]s back to [`Protocol::score`].

use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};

use super::model_file::ModelParams;
use super::perturbation::{PulseSet, PulseSpec, ROBUST_V2_PULSES};
use super::trajectory::RelState;
use super::BenchmarkError;
use crate::noise::Rng;

/// Values per swept family (`N_var = 21`).
pub const LEVELS: usize = 21;
/// Repetitions per noise level (`repetitions=10`).
pub const NOISE_REPETITIONS: usize = 10;
/// Runs of the perturbation family (`perturbation_repetitions = 50`).
pub const PERTURBATION_RUNS: usize = 50;

/// numpy's `linspace(lo, hi, n)` element by element: `i·step + lo` with
/// step = (hi − lo)/(n − 1), and the last element exactly `hi`, so the values are the
/// doubles their benchmark ran with. Like numpy, n = 1 gives [lo] and n = 0 nothing.
pub fn linspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if n < 2 {
        return vec![lo; n];
    }
    let step = (hi - lo) / (n - 1) as f64;
    (0..n)
        .map(|i| if i == n - 1 { hi } else { i as f64 * step + lo })
        .collect()
}

/// `wrap_angles_top`: q1 mod 2π into [0, 2π), q2 into [−π, π) (Python's float `%`, which
/// takes the divisor's sign, as `rem_euclid` does for a positive divisor).
pub fn wrap_top(x: &RelState) -> RelState {
    RelState {
        q_rad: [
            x.q_rad[0].rem_euclid(TAU),
            (x.q_rad[1] + PI).rem_euclid(TAU) - PI,
        ],
        qd_rad_s: x.qd_rad_s,
    }
}

/// Where the ε-ball is checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Check {
    /// v1: at any recorded state (`check_only_final_state=False`).
    AnyStep,
    /// v2: at the final state only (`check_only_final_state=True`).
    FinalStep,
}

/// One run's success (`benchmarker.check_goal_success`, `goal_check_method="epsilon"`):
/// |wrap_top(x) − goal|_i < ε_i for all four coordinates, strictly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuccessRule {
    /// [π, 0, 0, 0].
    pub goal: RelState,
    /// ε for (q1, q2, q̇1, q̇2) (rad, rad, rad/s, rad/s).
    pub eps: [f64; 4],
    /// Any step or the final one.
    pub check: Check,
}

/// Upright at rest, [π, 0, 0, 0]: every board's goal.
pub const UPRIGHT: RelState = RelState {
    q_rad: [PI, 0.0],
    qd_rad_s: [0.0, 0.0],
};

/// robustness_v1: ε = (0.1, 0.1, 0.5, 0.5) at any step.
pub const SUCCESS_V1: SuccessRule = SuccessRule {
    goal: UPRIGHT,
    eps: [0.1, 0.1, 0.5, 0.5],
    check: Check::AnyStep,
};

/// robustness_v2: ε = (0.35, 0.35, 1.0, 1.0) at the final step.
pub const SUCCESS_V2: SuccessRule = SuccessRule {
    goal: UPRIGHT,
    eps: [0.35, 0.35, 1.0, 1.0],
    check: Check::FinalStep,
};

impl SuccessRule {
    /// Whether one state is inside the ε-ball around the goal, angles wrapped.
    pub fn holds_at(&self, x: &RelState) -> bool {
        let w = wrap_top(x).to_array();
        let g = self.goal.to_array();
        (0..4).all(|i| (w[i] - g[i]).abs() < self.eps[i])
    }

    /// A run's success from the true states the simulator recorded (x0 first, the state
    /// after the last step last: `simulate`'s `X`). False for no states.
    pub fn is_success(&self, states: &[RelState]) -> bool {
        match self.check {
            Check::AnyStep => states.iter().any(|x| self.holds_at(x)),
            Check::FinalStep => states.last().is_some_and(|x| self.holds_at(x)),
        }
    }
}

/// A robustness family (§4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Family {
    /// Plant parameters off nominal, controller on the nominal model.
    Model,
    /// Gaussian noise on the measured velocities.
    VelocityNoise,
    /// Gaussian noise on the applied torque.
    TorqueNoise,
    /// A first-order torque response.
    TorqueResponse,
    /// A delayed measurement.
    Delay,
    /// Gaussian torque pulses on both joints (v2 only).
    Perturbation,
}

impl Family {
    /// The leaderboard's column name.
    pub fn label(&self) -> &'static str {
        match self {
            Family::Model => "Model",
            Family::VelocityNoise => "Velocity Noise",
            Family::TorqueNoise => "Torque Noise",
            Family::TorqueResponse => "Torque Step Response",
            Family::Delay => "Time delay",
            Family::Perturbation => "Perturbations",
        }
    }
}

/// The model parameters the model family varies, in `mpar_vars` order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelParameter {
    /// Rotor inertia Ir (kg·m²), absolute.
    Ir,
    /// m1·r1 (kg·m), relative; r1 = value / m1.
    M1R1,
    /// I1 (kg·m²), relative.
    I1,
    /// b1 (N·m·s), absolute.
    B1,
    /// cf1 (N·m), absolute.
    Cf1,
    /// m2·r2 (kg·m), relative; r2 = value / m2.
    M2R2,
    /// m2 (kg), relative; the mass only (r2 and I2 stay).
    M2,
    /// I2 (kg·m²), relative.
    I2,
    /// b2 (N·m·s), absolute.
    B2,
    /// cf2 (N·m), absolute.
    Cf2,
}

/// How a parameter's 21 values are laid out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sweep {
    /// `linspace(lo, hi, 21)` in the parameter's unit.
    Absolute(f64, f64),
    /// `get_par_list(nominal, lo, hi, 21)` = `linspace(lo, hi, 21) · nominal`.
    Relative(f64, f64),
}

impl ModelParameter {
    /// `mpar_vars` of `benchmark_controller`.
    pub const ALL: [ModelParameter; 10] = [
        ModelParameter::Ir,
        ModelParameter::M1R1,
        ModelParameter::I1,
        ModelParameter::B1,
        ModelParameter::Cf1,
        ModelParameter::M2R2,
        ModelParameter::M2,
        ModelParameter::I2,
        ModelParameter::B2,
        ModelParameter::Cf2,
    ];

    /// Their name in `mpar_vars`.
    pub fn name(&self) -> &'static str {
        match self {
            ModelParameter::Ir => "Ir",
            ModelParameter::M1R1 => "m1r1",
            ModelParameter::I1 => "I1",
            ModelParameter::B1 => "b1",
            ModelParameter::Cf1 => "cf1",
            ModelParameter::M2R2 => "m2r2",
            ModelParameter::M2 => "m2",
            ModelParameter::I2 => "I2",
            ModelParameter::B2 => "b2",
            ModelParameter::Cf2 => "cf2",
        }
    }

    /// §4's ranges: Ir ∈ [0, 1e-4], b ∈ [−0.1, 0.1], cf ∈ [−0.2, 0.2], the rest
    /// nominal × [0.75, 1.25].
    pub fn sweep(&self) -> Sweep {
        match self {
            ModelParameter::Ir => Sweep::Absolute(0.0, 1e-4),
            ModelParameter::B1 | ModelParameter::B2 => Sweep::Absolute(-0.1, 0.1),
            ModelParameter::Cf1 | ModelParameter::Cf2 => Sweep::Absolute(-0.2, 0.2),
            _ => Sweep::Relative(0.75, 1.25),
        }
    }

    /// The parameter's nominal value in `p`.
    pub fn nominal(&self, p: &ModelParams) -> f64 {
        match self {
            ModelParameter::Ir => p.ir_kg_m2,
            ModelParameter::M1R1 => p.m_kg[0] * p.r_m[0],
            ModelParameter::I1 => p.i_kg_m2[0],
            ModelParameter::B1 => p.b_nm_s[0],
            ModelParameter::Cf1 => p.cf_nm[0],
            ModelParameter::M2R2 => p.m_kg[1] * p.r_m[1],
            ModelParameter::M2 => p.m_kg[1],
            ModelParameter::I2 => p.i_kg_m2[1],
            ModelParameter::B2 => p.b_nm_s[1],
            ModelParameter::Cf2 => p.cf_nm[1],
        }
    }

    /// The 21 values around `nominal`'s (`get_par_list` multiplies after the linspace;
    /// it would add a point for an even count, never for 21).
    pub fn values(&self, nominal: &ModelParams) -> Vec<f64> {
        match self.sweep() {
            Sweep::Absolute(lo, hi) => linspace(lo, hi, LEVELS),
            Sweep::Relative(lo, hi) => {
                let x0 = self.nominal(nominal);
                linspace(lo, hi, LEVELS)
                    .into_iter()
                    .map(|v| v * x0)
                    .collect()
            }
        }
    }

    /// The plant for one value: `nominal` with this parameter set as
    /// `check_modelpar_robustness` sets it.
    pub fn apply(&self, nominal: &ModelParams, value: f64) -> ModelParams {
        let mut p = *nominal;
        match self {
            ModelParameter::Ir => p.ir_kg_m2 = value,
            ModelParameter::M1R1 => p.r_m[0] = value / p.m_kg[0],
            ModelParameter::I1 => p.i_kg_m2[0] = value,
            ModelParameter::B1 => p.b_nm_s[0] = value,
            ModelParameter::Cf1 => p.cf_nm[0] = value,
            ModelParameter::M2R2 => p.r_m[1] = value / p.m_kg[1],
            ModelParameter::M2 => p.m_kg[1] = value,
            ModelParameter::I2 => p.i_kg_m2[1] = value,
            ModelParameter::B2 => p.b_nm_s[1] = value,
            ModelParameter::Cf2 => p.cf_nm[1] = value,
        }
        p
    }
}

/// σ of the velocity noise (rad/s): `linspace(0, 0.5, 21)`.
pub const VELOCITY_NOISE_RAD_S: (f64, f64) = (0.0, 0.5);
/// σ of the torque noise (N·m): `linspace(0, 1.1, 21)`.
pub const TORQUE_NOISE_NM: (f64, f64) = (0.0, 1.1);
/// Torque responsiveness k: `linspace(0.1, 2.0, 21)`.
pub const TORQUE_RESPONSE: (f64, f64) = (0.1, 2.0);
/// Measurement delay τ (s): `linspace(0, 0.04, 21)`.
pub const DELAY_S: (f64, f64) = (0.0, 0.04);

/// What one run changes from the nominal run (board plant, RK4, dt, t_final, from x0, the
/// true state to the controller, torque clipped to the limit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Condition {
    /// Nothing: the simulation boards' one run.
    Nominal,
    /// The plant gets `parameter = value` ([`ModelParameter::apply`]); the controller
    /// keeps the nominal model.
    Model {
        /// Which parameter.
        parameter: ModelParameter,
        /// Index into its 21 values.
        level: usize,
        /// The value, in the parameter's unit (m·r in kg·m).
        value: f64,
    },
    /// The controller reads x + N(0, diag(0, 0, σ², σ²)) each step, unfiltered; positions
    /// exact (`meas_noise_mode="vel"`).
    VelocityNoise {
        /// Index into the 21 σ.
        level: usize,
        /// Repetition 0…9 at that σ.
        rep: usize,
        /// σ (rad/s).
        sigma_rad_s: f64,
    },
    /// u_applied = u + N(0, σ²) on the actuated joints (limit ≠ 0: joint 1), then clipped.
    TorqueNoise {
        /// Index into the 21 σ.
        level: usize,
        /// Repetition 0…9 at that σ.
        rep: usize,
        /// σ (N·m).
        sigma_nm: f64,
    },
    /// u_applied = u_prev + k (u_cmd − u_prev), u_prev the last applied torque (0 first).
    TorqueResponse {
        /// Index into the 21 k.
        level: usize,
        /// k.
        k: f64,
    },
    /// The controller sees the whole state `steps` steps old, x0 until there is one
    /// (`delay_mode="posvel"`).
    Delay {
        /// Index into the 21 τ.
        level: usize,
        /// τ (s).
        tau_s: f64,
        /// ⌊τ/dt⌋ as their simulator truncates it (`int(delay / dt)`).
        steps: usize,
    },
    /// The pulses' torques added to both joints after clipping, step k at t = k·dt.
    Perturbation {
        /// Run 0…49.
        rep: usize,
        /// The pulses, drawn from the run's seed.
        pulses: PulseSet,
    },
}

impl Condition {
    /// The family the run belongs to; `None` for the nominal run.
    pub fn family(&self) -> Option<Family> {
        match self {
            Condition::Nominal => None,
            Condition::Model { .. } => Some(Family::Model),
            Condition::VelocityNoise { .. } => Some(Family::VelocityNoise),
            Condition::TorqueNoise { .. } => Some(Family::TorqueNoise),
            Condition::TorqueResponse { .. } => Some(Family::TorqueResponse),
            Condition::Delay { .. } => Some(Family::Delay),
            Condition::Perturbation { .. } => Some(Family::Perturbation),
        }
    }
}

/// One run to simulate: plain data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSpec {
    /// Position in the board's run list.
    pub index: usize,
    /// Seeds the run's noise ([`Rng::new`]); the perturbation pulses are already drawn
    /// from it. Derived from the board's seed and `index`.
    pub seed: u64,
    /// What differs from the nominal run.
    pub condition: Condition,
}

/// The seed of run `index` under the board seed `base`: one SplitMix-seeded draw, so
/// neighbouring runs get unrelated streams and a run's seed does not depend on the others.
pub fn run_seed(base: u64, index: usize) -> u64 {
    Rng::new(base ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64()
}

/// A simulated run and whether it succeeded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOutcome {
    /// The run as the board listed it.
    pub spec: RunSpec,
    /// [`SuccessRule::is_success`] on its true states.
    pub success: bool,
}

/// Which robustness board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobustVersion {
    /// robustness_v1: five families, ε at any step.
    V1,
    /// robustness_v2: six families, ε at the final step.
    V2,
}

/// One robustness board's protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protocol {
    /// v1 or v2.
    pub version: RobustVersion,
    /// The success rule.
    pub success: SuccessRule,
    /// The scored families, in the leaderboard's column order.
    pub families: &'static [Family],
    /// The pulse generator (v2's perturbation family).
    pub pulses: PulseSpec,
}

/// robustness_v1: model, velocity noise, torque noise, response, delay (672 runs).
pub const ROBUST_V1: Protocol = Protocol {
    version: RobustVersion::V1,
    success: SUCCESS_V1,
    families: &[
        Family::Model,
        Family::VelocityNoise,
        Family::TorqueNoise,
        Family::TorqueResponse,
        Family::Delay,
    ],
    pulses: ROBUST_V2_PULSES,
};

/// robustness_v2: v1's five and the perturbations (722 runs).
pub const ROBUST_V2: Protocol = Protocol {
    version: RobustVersion::V2,
    success: SUCCESS_V2,
    families: &[
        Family::Model,
        Family::VelocityNoise,
        Family::TorqueNoise,
        Family::TorqueResponse,
        Family::Delay,
        Family::Perturbation,
    ],
    pulses: ROBUST_V2_PULSES,
};

/// One family's score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FamilyScore {
    /// Which family.
    pub family: Family,
    /// passed / out_of (the leaderboard shows 100 ×, one decimal).
    pub fraction: f64,
    /// Successful runs, or for the noise families levels with > 50 % successes.
    pub passed: usize,
    /// Runs, or levels for the noise families.
    pub out_of: usize,
}

/// A robustness board's result.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustnessScore {
    /// Each scored family, in the protocol's order.
    pub families: Vec<FamilyScore>,
    /// R: the mean of the family fractions (v1: 0.2 · Σ of five; v2: 1/6 · Σ of six).
    pub overall: f64,
}

impl RobustnessScore {
    /// One family's score, if the board scores it.
    pub fn family(&self, family: Family) -> Option<&FamilyScore> {
        self.families.iter().find(|f| f.family == family)
    }
}

impl Protocol {
    /// Every run, family by family in the protocol's order: model (parameters in
    /// `mpar_vars` order, 21 values each), velocity noise and torque noise (21 levels × 10
    /// repetitions), response and delay (21 each), perturbations (50). `nominal` is the
    /// board's plant, `dt_s` its step, `base_seed` the board's seed.
    pub fn runs(&self, nominal: &ModelParams, dt_s: f64, base_seed: u64) -> Vec<RunSpec> {
        let mut runs = Vec::new();
        // The seed comes from the run's index, and the perturbation pulses from the seed.
        let mut push = |make: &dyn Fn(u64) -> Condition| {
            let index = runs.len();
            let seed = run_seed(base_seed, index);
            runs.push(RunSpec {
                index,
                seed,
                condition: make(seed),
            });
        };
        for family in self.families {
            match family {
                Family::Model => {
                    for parameter in ModelParameter::ALL {
                        for (level, value) in parameter.values(nominal).into_iter().enumerate() {
                            push(&|_| Condition::Model {
                                parameter,
                                level,
                                value,
                            });
                        }
                    }
                }
                Family::VelocityNoise => {
                    let (lo, hi) = VELOCITY_NOISE_RAD_S;
                    for (level, sigma_rad_s) in linspace(lo, hi, LEVELS).into_iter().enumerate() {
                        for rep in 0..NOISE_REPETITIONS {
                            push(&|_| Condition::VelocityNoise {
                                level,
                                rep,
                                sigma_rad_s,
                            });
                        }
                    }
                }
                Family::TorqueNoise => {
                    let (lo, hi) = TORQUE_NOISE_NM;
                    for (level, sigma_nm) in linspace(lo, hi, LEVELS).into_iter().enumerate() {
                        for rep in 0..NOISE_REPETITIONS {
                            push(&|_| Condition::TorqueNoise {
                                level,
                                rep,
                                sigma_nm,
                            });
                        }
                    }
                }
                Family::TorqueResponse => {
                    let (lo, hi) = TORQUE_RESPONSE;
                    for (level, k) in linspace(lo, hi, LEVELS).into_iter().enumerate() {
                        push(&|_| Condition::TorqueResponse { level, k });
                    }
                }
                Family::Delay => {
                    let (lo, hi) = DELAY_S;
                    for (level, tau_s) in linspace(lo, hi, LEVELS).into_iter().enumerate() {
                        // `int(delay / dt)`: truncation of the same quotient.
                        let steps = (tau_s / dt_s) as usize;
                        push(&|_| Condition::Delay {
                            level,
                            tau_s,
                            steps,
                        });
                    }
                }
                Family::Perturbation => {
                    for rep in 0..PERTURBATION_RUNS {
                        push(&|seed| Condition::Perturbation {
                            rep,
                            pulses: PulseSet::draw(&self.pulses, &mut Rng::new(seed)),
                        });
                    }
                }
            }
        }
        runs
    }

    /// Scores the outcomes of exactly `runs` (each once, any order): §4's family scores —
    /// model, response, delay, perturbations: successes / runs; the noise families: levels
    /// whose repetitions succeed more than half the time (`np.average(…) > 0.5`; 5 of 10
    /// does not pass) / levels — and R, their mean.
    pub fn score(
        &self,
        board: &'static str,
        runs: &[RunSpec],
        outcomes: &[RunOutcome],
    ) -> Result<RobustnessScore, BenchmarkError> {
        let mismatch = |reason: String| BenchmarkError::Outcomes { board, reason };
        if outcomes.len() != runs.len() {
            return Err(mismatch(format!(
                "{} outcomes for {} runs",
                outcomes.len(),
                runs.len()
            )));
        }
        let mut seen = vec![false; runs.len()];
        for o in outcomes {
            let i = o.spec.index;
            if runs.get(i) != Some(&o.spec) {
                return Err(mismatch(format!("run {i} is not this board's run {i}")));
            }
            if std::mem::replace(&mut seen[i], true) {
                return Err(mismatch(format!("run {i} appears twice")));
            }
        }

        let mut families = Vec::with_capacity(self.families.len());
        for &family in self.families {
            let of_family = outcomes
                .iter()
                .filter(|o| o.spec.condition.family() == Some(family));
            let (passed, out_of) = match family {
                Family::VelocityNoise | Family::TorqueNoise => {
                    let mut levels: BTreeMap<usize, (usize, usize)> = BTreeMap::new();
                    for o in of_family {
                        let level = match o.spec.condition {
                            Condition::VelocityNoise { level, .. }
                            | Condition::TorqueNoise { level, .. } => level,
                            _ => continue,
                        };
                        let entry = levels.entry(level).or_default();
                        entry.0 += usize::from(o.success);
                        entry.1 += 1;
                    }
                    // successes / reps > 1/2 ⇔ 2 · successes > reps, exactly.
                    let passed = levels.values().filter(|(s, n)| 2 * s > *n).count();
                    (passed, levels.len())
                }
                _ => {
                    let (mut s, mut n) = (0, 0);
                    for o in of_family {
                        s += usize::from(o.success);
                        n += 1;
                    }
                    (s, n)
                }
            };
            if out_of == 0 {
                return Err(mismatch(format!("no runs of family {}", family.label())));
            }
            families.push(FamilyScore {
                family,
                fraction: passed as f64 / out_of as f64,
                passed,
                out_of,
            });
        }
        let overall = families.iter().map(|f| f.fraction).sum::<f64>() / families.len() as f64;
        Ok(RobustnessScore { families, overall })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::benchmark::model_file::{DESIGN_A0_MODEL_2_0, DESIGN_C1_MODEL_1_0};

    fn state(q1: f64, q2: f64, v1: f64, v2: f64) -> RelState {
        RelState::from_array([q1, q2, v1, v2])
    }

    #[test]
    fn linspace_is_numpys_element_by_element() {
        let v = linspace(0.75, 1.25, 21);
        assert_eq!(v.len(), 21);
        assert_eq!((v[0], v[10], v[20]), (0.75, 10.0 * 0.025 + 0.75, 1.25));
        for (i, x) in v.iter().enumerate().take(20) {
            assert_eq!(*x, i as f64 * (0.5 / 20.0) + 0.75);
        }
        let d = linspace(0.0, 0.04, 21);
        // The doubles numpy 2.4 gives for this sweep: 0.018000000000000002 at i = 9, …
        assert_eq!(d[9], 0.018000000000000002);
        assert_eq!(d[13], 0.026000000000000002);
        assert_eq!(d[20], 0.04);
        assert_eq!(linspace(0.1, 2.0, 21)[20], 2.0);
        assert_eq!(linspace(0.1, 2.0, 1), [0.1]);
        assert!(linspace(0.1, 2.0, 0).is_empty());
    }

    #[test]
    fn wrapping_puts_q1_in_0_2pi_and_q2_in_minus_pi_pi() {
        let w = wrap_top(&state(3.0 * PI + 0.05, 2.0 * PI - 0.05, 1.0, 2.0));
        assert!((w.q_rad[0] - (PI + 0.05)).abs() < 1e-12);
        assert!((w.q_rad[1] + 0.05).abs() < 1e-12);
        assert_eq!(w.qd_rad_s, [1.0, 2.0]);
        // q1 just below 0 goes to just below 2π (far from π); q2 = π goes to −π.
        let w = wrap_top(&state(-0.05, PI, 0.0, 0.0));
        assert!((w.q_rad[0] - (TAU - 0.05)).abs() < 1e-12);
        assert!((w.q_rad[1] + PI).abs() < 1e-12);
        // Upright after a full turn of each link counts as upright.
        assert!(SUCCESS_V1.holds_at(&state(-PI, -TAU, 0.0, 0.0)));
    }

    #[test]
    fn the_eps_balls_are_strict_and_v1_looks_everywhere_v2_at_the_end() {
        // v1: 0.5 rad/s is outside (|·| < ε); just under is inside.
        assert!(!SUCCESS_V1.holds_at(&state(PI, 0.0, 0.5, 0.0)));
        assert!(SUCCESS_V1.holds_at(&state(PI, 0.0, 0.4999, 0.0)));
        assert!(!SUCCESS_V1.holds_at(&state(PI + 0.1, 0.0, 0.0, 0.0)));
        assert!(SUCCESS_V1.holds_at(&state(PI + 0.0999, -0.0999, -0.4999, 0.4999)));
        // v2's ball is wider.
        assert!(SUCCESS_V2.holds_at(&state(PI + 0.3, -0.3, 0.9, -0.9)));
        assert!(!SUCCESS_V2.holds_at(&state(PI, 0.0, 0.0, 1.0)));

        // Through upright at k = 1, hanging at the end.
        let passes_through = [
            RelState::HANGING,
            state(PI, 0.0, 0.1, 0.0),
            RelState::HANGING,
        ];
        assert!(SUCCESS_V1.is_success(&passes_through));
        assert!(!SUCCESS_V2.is_success(&passes_through));
        // Ends inside v2's ball but never inside v1's.
        let ends_near = [RelState::HANGING, state(PI + 0.2, 0.0, 0.0, 0.0)];
        assert!(!SUCCESS_V1.is_success(&ends_near));
        assert!(SUCCESS_V2.is_success(&ends_near));
        assert!(!SUCCESS_V1.is_success(&[]));
        assert!(!SUCCESS_V2.is_success(&[]));
    }

    #[test]
    fn model_values_are_the_sweeps_of_the_spec() {
        let p = DESIGN_C1_MODEL_1_0.with_board_overrides();
        let ir = ModelParameter::Ir.values(&p);
        assert_eq!((ir[0], ir[20], ir.len()), (0.0, 1e-4, 21));
        assert_eq!(ModelParameter::B2.values(&p)[0], -0.1);
        assert_eq!(ModelParameter::Cf1.values(&p)[20], 0.2);
        // Relative: nominal × linspace(0.75, 1.25): the middle is the nominal itself.
        let m1r1 = ModelParameter::M1R1.values(&p);
        let nominal = p.m_kg[0] * p.r_m[0];
        assert_eq!(m1r1[0], 0.75 * nominal);
        assert_eq!(m1r1[10], nominal * (10.0 * 0.025 + 0.75));
        assert_eq!(m1r1[20], 1.25 * nominal);

        // Applying: m1r1 moves r1 (m1 fixed); m2r2 moves r2; m2 moves the mass only.
        let q = ModelParameter::M1R1.apply(&p, m1r1[20]);
        assert_eq!(q.m_kg, p.m_kg);
        assert!((q.r_m[0] - 1.25 * p.r_m[0]).abs() < 1e-15);
        let q = ModelParameter::M2R2.apply(&p, 0.75 * p.m_kg[1] * p.r_m[1]);
        assert!((q.r_m[1] - 0.75 * p.r_m[1]).abs() < 1e-15);
        assert_eq!(q.m_kg, p.m_kg);
        let q = ModelParameter::M2.apply(&p, 1.1);
        assert_eq!((q.m_kg[1], q.r_m, q.i_kg_m2), (1.1, p.r_m, p.i_kg_m2));
        let q = ModelParameter::Ir.apply(&p, 5e-5);
        assert_eq!((q.ir_kg_m2, q.gr), (5e-5, 6.0));
        let q = ModelParameter::Cf2.apply(&p, -0.2);
        assert_eq!(q.cf_nm, [0.0, -0.2]);
        // Every parameter's nominal is its own middle value (relative) or in range.
        for mp in ModelParameter::ALL {
            let v = mp.values(&DESIGN_A0_MODEL_2_0);
            assert_eq!(v.len(), LEVELS, "{}", mp.name());
            assert!(v.windows(2).all(|w| w[0] < w[1]), "{}", mp.name());
        }
    }

    #[test]
    fn runs_expand_to_672_and_722_with_the_families_in_order() {
        let p = DESIGN_A0_MODEL_2_0.with_board_overrides();
        let v1 = ROBUST_V1.runs(&p, 0.002, 0);
        assert_eq!(v1.len(), 210 + 210 + 210 + 21 + 21);
        let v2 = ROBUST_V2.runs(&p, 0.002, 0);
        assert_eq!(v2.len(), 722);
        let count = |runs: &[RunSpec], f: Family| {
            runs.iter()
                .filter(|r| r.condition.family() == Some(f))
                .count()
        };
        assert_eq!(count(&v2, Family::Model), 210);
        assert_eq!(count(&v2, Family::VelocityNoise), 210);
        assert_eq!(count(&v2, Family::TorqueNoise), 210);
        assert_eq!(count(&v2, Family::TorqueResponse), 21);
        assert_eq!(count(&v2, Family::Delay), 21);
        assert_eq!(count(&v2, Family::Perturbation), 50);
        assert_eq!(count(&v1, Family::Perturbation), 0);
        assert!(v2.iter().enumerate().all(|(i, r)| r.index == i));
        // Families in protocol order.
        let order: Vec<Family> = v2.iter().filter_map(|r| r.condition.family()).collect();
        assert!(order.windows(2).all(|w| w[0] <= w[1]));
        // The first model runs sweep Ir; then m1r1.
        assert_eq!(
            v2[0].condition,
            Condition::Model {
                parameter: ModelParameter::Ir,
                level: 0,
                value: 0.0
            }
        );
        assert!(matches!(
            v2[21].condition,
            Condition::Model {
                parameter: ModelParameter::M1R1,
                level: 0,
                ..
            }
        ));
        // Noise: level-major, 10 repetitions of each σ.
        let Condition::VelocityNoise {
            level,
            rep,
            sigma_rad_s,
        } = v2[210 + 13].condition
        else {
            panic!("velocity noise expected at 223");
        };
        assert_eq!((level, rep, sigma_rad_s), (1, 3, 0.025));
        // Delay steps: linspace(0, 0.04, 21) / 0.002 truncates to the level itself.
        for r in &v2 {
            if let Condition::Delay { level, steps, .. } = r.condition {
                assert_eq!(steps, level);
            }
        }
        // Seeds: distinct, stable, and a different base seed changes them all.
        let mut seeds: Vec<u64> = v2.iter().map(|r| r.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), 722);
        assert_eq!(ROBUST_V2.runs(&p, 0.002, 0), v2);
        let other = ROBUST_V2.runs(&p, 0.002, 1);
        assert!(other.iter().zip(&v2).all(|(a, b)| a.seed != b.seed));
    }

    #[test]
    fn perturbation_runs_carry_the_pulses_of_their_own_seed() {
        let p = DESIGN_C1_MODEL_1_0.with_board_overrides();
        let runs = ROBUST_V2.runs(&p, 0.002, 42);
        let mut distinct = Vec::new();
        for r in runs
            .iter()
            .filter(|r| r.condition.family() == Some(Family::Perturbation))
        {
            let Condition::Perturbation { pulses, .. } = r.condition else {
                unreachable!("filtered on the family");
            };
            assert_eq!(
                pulses,
                PulseSet::draw(&ROBUST_V2_PULSES, &mut Rng::new(r.seed))
            );
            distinct.push(pulses);
        }
        distinct.dedup();
        assert_eq!(distinct.len(), 50);
    }

    /// Outcomes with `passed[f]` successes per family: the first runs of a counted family
    /// succeed; a noise family passes its first `passed` levels with 6 of 10 and fails
    /// the rest with exactly 5 of 10 (the > 50 % boundary).
    fn outcomes(protocol: &Protocol, passed: &[usize]) -> (Vec<RunSpec>, Vec<RunOutcome>) {
        let p = DESIGN_C1_MODEL_1_0.with_board_overrides();
        let runs = protocol.runs(&p, 0.002, 9);
        let mut seen: BTreeMap<Family, usize> = BTreeMap::new();
        let outcomes = runs
            .iter()
            .map(|spec| {
                let family = spec.condition.family().expect("robustness run");
                let i = protocol
                    .families
                    .iter()
                    .position(|f| *f == family)
                    .expect("scored family");
                let success = match spec.condition {
                    Condition::VelocityNoise { level, rep, .. }
                    | Condition::TorqueNoise { level, rep, .. } => {
                        rep < if level < passed[i] { 6 } else { 5 }
                    }
                    _ => {
                        let n = seen.entry(family).or_default();
                        *n += 1;
                        *n <= passed[i]
                    }
                };
                RunOutcome {
                    spec: *spec,
                    success,
                }
            })
            .collect();
        (runs, outcomes)
    }

    fn percent(x: f64) -> String {
        format!("{:.1}", 100.0 * x)
    }

    #[test]
    fn the_published_robustness_rows_reproduce() {
        // LB `archived_leaderboards/pendubot_simulation_robustness_leaderboard_v1.csv`:
        // model, velocity noise, torque noise, response, delay (%), R; the counts are the
        // only ones out of 210/21/21/21/21 that print as those percentages.
        let v1: [(&str, [usize; 5], [&str; 5], &str); 8] = [
            (
                "iLQR MPC stab.",
                [93, 21, 21, 21, 18],
                ["44.3", "100.0", "100.0", "100.0", "85.7"],
                "0.860",
            ),
            (
                "SAC LQR",
                [151, 21, 21, 21, 16],
                ["71.9", "100.0", "100.0", "100.0", "76.2"],
                "0.896",
            ),
            (
                "iLQR Riccati",
                [22, 21, 13, 19, 7],
                ["10.5", "100.0", "61.9", "90.5", "33.3"],
                "0.592",
            ),
            (
                "MC-PILCO",
                [95, 19, 21, 21, 19],
                ["45.2", "90.5", "100.0", "100.0", "90.5"],
                "0.852",
            ),
            (
                "Energy PFL",
                [23, 2, 2, 2, 4],
                ["11.0", "9.5", "9.5", "9.5", "19.0"],
                "0.117",
            ),
            (
                "DQN LQR",
                [37, 1, 2, 11, 6],
                ["17.6", "4.8", "9.5", "52.4", "28.6"],
                "0.226",
            ),
            (
                "iLQR MPC",
                [40, 1, 1, 13, 2],
                ["19.0", "4.8", "4.8", "61.9", "9.5"],
                "0.200",
            ),
            (
                "TVLQR",
                [158, 21, 21, 21, 21],
                ["75.2", "100.0", "100.0", "100.0", "100.0"],
                "0.950",
            ),
        ];
        for (name, counts, shown, r) in v1 {
            let (runs, outs) = outcomes(&ROBUST_V1, &counts);
            let s = ROBUST_V1
                .score("robust-v1", &runs, &outs)
                .expect("complete");
            let got: Vec<String> = s.families.iter().map(|f| percent(f.fraction)).collect();
            assert_eq!(got, shown, "{name}");
            assert_eq!(format!("{:.3}", s.overall), r, "{name}");
        }
        // LB `leaderboards/pendubot_simulation_robustness_leaderboard_v2.csv`, with the
        // perturbations out of 50.
        let v2: [(&str, [usize; 6], [&str; 6], &str); 7] = [
            (
                "MC-PILCO",
                [52, 16, 13, 20, 6, 41],
                ["24.8", "76.2", "61.9", "95.2", "28.6", "82.0"],
                "0.614",
            ),
            (
                "History SAC",
                [143, 10, 21, 21, 21, 23],
                ["68.1", "47.6", "100.0", "100.0", "100.0", "46.0"],
                "0.770",
            ),
            (
                "AR-EAPO",
                [184, 17, 21, 21, 17, 49],
                ["87.6", "81.0", "100.0", "100.0", "81.0", "98.0"],
                "0.913",
            ),
            (
                "iLQR Riccati",
                [11, 8, 2, 18, 3, 0],
                ["5.2", "38.1", "9.5", "85.7", "14.3", "0.0"],
                "0.255",
            ),
            (
                "evolsac",
                [158, 12, 21, 21, 15, 34],
                ["75.2", "57.1", "100.0", "100.0", "71.4", "68.0"],
                "0.786",
            ),
            (
                "TVLQR",
                [132, 19, 21, 21, 9, 32],
                ["62.9", "90.5", "100.0", "100.0", "42.9", "64.0"],
                "0.767",
            ),
            (
                "iLQR MPC stab.",
                [67, 19, 21, 21, 8, 22],
                ["31.9", "90.5", "100.0", "100.0", "38.1", "44.0"],
                "0.674",
            ),
        ];
        for (name, counts, shown, r) in v2 {
            let (runs, outs) = outcomes(&ROBUST_V2, &counts);
            let s = ROBUST_V2
                .score("robust-v2", &runs, &outs)
                .expect("complete");
            let got: Vec<String> = s.families.iter().map(|f| percent(f.fraction)).collect();
            assert_eq!(got, shown, "{name}");
            assert_eq!(format!("{:.3}", s.overall), r, "{name}");
        }
    }

    #[test]
    fn a_noise_level_needs_more_than_half_its_repetitions() {
        // Every level at exactly 5 of 10: no level passes.
        let (runs, outs) = outcomes(&ROBUST_V1, &[0, 0, 0, 0, 0]);
        let s = ROBUST_V1
            .score("robust-v1", &runs, &outs)
            .expect("complete");
        let noise = s.family(Family::VelocityNoise).expect("scored");
        assert_eq!((noise.passed, noise.out_of), (0, 21));
        // Model family 0 of 210; the mean of zeros.
        assert_eq!(s.overall, 0.0);
        assert!(s.family(Family::Perturbation).is_none());
    }

    #[test]
    fn outcomes_must_be_the_boards_runs_each_once() {
        let (runs, mut outs) = outcomes(&ROBUST_V2, &[1, 1, 1, 1, 1, 1]);
        // Order does not matter.
        outs.reverse();
        assert!(ROBUST_V2.score("robust-v2", &runs, &outs).is_ok());
        // A missing run.
        let short = &outs[1..];
        assert!(matches!(
            ROBUST_V2.score("robust-v2", &runs, short),
            Err(BenchmarkError::Outcomes { .. })
        ));
        // A run twice (in place of another).
        let mut twice = outs.clone();
        twice[0] = twice[1];
        assert!(ROBUST_V2.score("robust-v2", &runs, &twice).is_err());
        // A run with another seed (another board seed, or edited).
        let mut edited = outs.clone();
        edited[5].spec.seed ^= 1;
        let err = ROBUST_V2
            .score("robust-v2", &runs, &edited)
            .expect_err("foreign run");
        assert!(err.to_string().contains("robust-v2"), "{err}");
    }
}
