//! A swing-up plan: the iLQR trajectory on the design model, the TVLQR gains along it and
//! the catch LQR at the top; and the law that follows it, period by period.
//!
//! A plan depends only on the design parameters, Ts and the spec, and the optimisation is
//! deterministic, so plans are kept in a small in-process cache keyed by exactly those:
//! a board's 722 runs, or every session of one configuration, share one optimisation.

use std::f64::consts::FRAC_PI_2;
use std::sync::{Arc, Mutex};

use pendulab_protocol::swing_up::SwingUpSpec;
use pendulab_protocol::trajectory_swing_up::TrajectorySwingUpSpec;
use pendulab_protocol::{PendulumParams, Validate, ValidationErrors};

use super::ilqr::{Problem, Weights};
use super::tvlqr::{gains, top_lqr};
use crate::equilibrium::{u0, upright};
use crate::swing_up::{hanging, upright_error, Mode, SwingUp};
use crate::{ControlError, Mat4, Model, Row4, Vec4};

/// Everything the law needs, computed once.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The period the plan was made for (s).
    pub ts: f64,
    /// x_0 … x_N on the design model.
    pub x: Vec<Vec4>,
    /// u_0 … u_{N−1} (N·m).
    pub u: Vec<f64>,
    /// TVLQR gains K_0 … K_{N−1}.
    pub k_gains: Vec<Row4>,
    /// The catch LQR's gain at the top.
    pub k_top: Row4,
    /// Its Riccati solution S_∞.
    pub s_top: Mat4,
    /// The torque holding the top, u0(π/2) (≈ 0).
    pub u_top: f64,
    /// The iLQR's accepted costs, the initial guess's first.
    pub costs: Vec<f64>,
    /// Whether the iLQR met its tolerance.
    pub converged: bool,
}

/// Most plans kept (oldest dropped first).
const CACHE_SIZE: usize = 16;

type CacheEntry = (String, Arc<Plan>);

static CACHE: Mutex<Vec<CacheEntry>> = Mutex::new(Vec::new());

impl Plan {
    /// The plan for this design and spec, from the cache or optimised now.
    pub fn for_config(
        params: &PendulumParams,
        spec: &TrajectorySwingUpSpec,
        ts: f64,
    ) -> Result<Arc<Plan>, ControlError> {
        // Debug prints every f64 to round-trip precision: equal keys, equal inputs.
        let key = format!("{params:?}|{spec:?}|{:?}", ts.to_bits());
        if let Ok(cache) = CACHE.lock() {
            if let Some((_, plan)) = cache.iter().find(|(k, _)| *k == key) {
                return Ok(plan.clone());
            }
        }
        let plan = Arc::new(Self::design(params, spec, ts)?);
        if let Ok(mut cache) = CACHE.lock() {
            if !cache.iter().any(|(k, _)| *k == key) {
                if cache.len() >= CACHE_SIZE {
                    cache.remove(0);
                }
                cache.push((key, plan.clone()));
            }
        }
        Ok(plan)
    }

    /// Optimises the swing-up from hanging at rest to upright at rest and designs the
    /// tracking gains (no cache).
    pub fn design(
        params: &PendulumParams,
        spec: &TrajectorySwingUpSpec,
        ts: f64,
    ) -> Result<Plan, ControlError> {
        let mut errs = ValidationErrors::new();
        params.validate_into("params", &mut errs);
        spec.validate_into("trajectory_swing_up", &mut errs);
        if !(1.0e-5..=0.05).contains(&ts) {
            errs.push("ts", "must satisfy 0.00001 <= value <= 0.05");
        }
        errs.into_result()?;
        let model = Model::new(params);
        let goal = upright(FRAC_PI_2);
        let steps = (spec.horizon_s / ts).round().max(1.0) as usize;
        let problem = Problem {
            model: &model,
            h: ts,
            steps,
            x0: hanging(),
            goal,
            u_limit: spec.plan_share * spec.u_max_nm,
            weights: Weights {
                torque: spec.torque_weight,
                smoothness: spec.smoothness_weight,
                velocity: spec.velocity_weight,
                goal: spec.goal_weight,
                final_: spec.final_weight,
            },
        };
        let sol = problem.solve(spec.iterations);
        let q1 = Mat4::from_diagonal(&Vec4::from(spec.tracking_q));
        let top = top_lqr(&model, &goal, ts, &q1, spec.tracking_r)?;
        let k_gains = gains(&model, &sol.x, &sol.u, ts, &q1, spec.tracking_r, &top.s);
        Ok(Plan {
            ts,
            x: sol.x,
            u: sol.u,
            k_gains,
            k_top: top.k,
            s_top: top.s,
            u_top: u0(&model, FRAC_PI_2),
            costs: sol.costs,
            converged: sol.converged,
        })
    }

    /// Periods the plan lasts, N.
    pub fn steps(&self) -> usize {
        self.u.len()
    }
}

/// |x − x_k| (rad, rad/s) beyond which the tracking has lost the plan.
const LOST_PLAN: f64 = 6.0;

/// The law: TVLQR along the plan for its N periods, then the catch LQR at the top; if the
/// pendulum is knocked out of the catch's reach after that, the energy swing-up
/// ([`SwingUp`], designed on the same model and limit) brings it back and catches it.
#[derive(Debug, Clone)]
pub struct TrajectorySwingUp {
    plan: Arc<Plan>,
    /// Periods done: the plan's time index.
    k: usize,
    /// The recovery law, designed with the plan's model and torque limit.
    recovery: SwingUp,
    /// The recovery law has taken over (it keeps the pendulum from then on).
    recovering: bool,
    /// The recovery's release level: beyond it on the recovery LQR's cost-to-go, the top's
    /// LQR has lost the pendulum.
    recovery_release: f64,
}

impl TrajectorySwingUp {
    /// The law at period 0 of `plan`, with `recovery` for a pendulum knocked off the top.
    pub fn new(plan: Arc<Plan>, recovery: SwingUp) -> Self {
        Self {
            plan,
            k: 0,
            recovery_release: SwingUpSpec::default().release_level,
            recovery,
            recovering: false,
        }
    }

    /// The recovery law for `params` and the spec's torque limit: the energy swing-up's
    /// defaults (its catch and release levels on its own LQR's cost-to-go).
    pub fn recovery_for(
        params: &PendulumParams,
        spec: &TrajectorySwingUpSpec,
        ts: f64,
    ) -> Result<SwingUp, ControlError> {
        SwingUp::new(
            params,
            &SwingUpSpec {
                u_max_nm: spec.u_max_nm,
                ..SwingUpSpec::default()
            },
            ts,
        )
    }

    /// The plan it follows.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// One period's torque before saturation (N·m) for the state `x` the law sees, and
    /// which part of the law gave it: the tracking (swing-up) or the catch (balance).
    #[inline]
    pub fn control_unsaturated(&mut self, x: &Vec4) -> (f64, Mode) {
        let p = &*self.plan;
        let k = self.k;
        self.k = self.k.saturating_add(1);
        if k < p.steps() && !self.recovering {
            let e = x - p.x[k];
            // A pendulum pushed this far off the plan is no longer in the linearisation's
            // reach: the energy law takes it from here.
            self.recovering = e.norm() > LOST_PLAN;
            if !self.recovering {
                // eq. (24) along the plan: u = u_k − K_k (x − x_k).
                let u = p.u[k] - (p.k_gains[k] * e)[(0, 0)];
                return (u, Mode::SwingUp);
            }
        }
        self.recovering |= self.recovery.cost_to_go(x) > self.recovery_release;
        if self.recovering {
            return self.recovery.control_unsaturated(x);
        }
        let u = p.u_top - (p.k_top * upright_error(x))[(0, 0)];
        (u, Mode::Balance)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::benchmark::model_file::DESIGN_A0_MODEL_2_0;
    use crate::integrate::rk4_step;

    fn board_params() -> PendulumParams {
        DESIGN_A0_MODEL_2_0.with_board_overrides().to_pendulum()
    }

    fn spec() -> TrajectorySwingUpSpec {
        TrajectorySwingUpSpec {
            horizon_s: 2.5,
            plan_share: 0.35,
            final_weight: 1e6,
            goal_weight: 2.0,
            velocity_weight: 3.0,
            ..TrajectorySwingUpSpec::default()
        }
    }

    #[test]
    fn ilqr_lowers_the_cost_every_accepted_step_and_converges_at_the_top() {
        let plan = Plan::design(&board_params(), &spec(), 0.002).expect("plan");
        assert!(plan.converged, "{} iterations", plan.costs.len());
        assert!(plan.costs.len() > 10);
        assert!(
            plan.costs.windows(2).all(|w| w[1] < w[0]),
            "not monotone: {:?}",
            plan.costs
        );
        // The zero-torque guess hangs; the plan ends upright at rest, within the limit.
        assert!(plan.costs[plan.costs.len() - 1] < 0.05 * plan.costs[0]);
        let e = upright_error(&plan.x[plan.steps()]);
        assert!(e.norm() < 1e-2, "{e}");
        let limit = spec().plan_share * spec().u_max_nm;
        assert!(plan.u.iter().all(|u| u.abs() < limit + 1e-3));
        // The plan is the model's own motion: x_{k+1} = RK4(x_k, u_k), bit for bit.
        let model = Model::new(&board_params());
        for k in 0..plan.steps() {
            assert_eq!(
                plan.x[k + 1],
                rk4_step(&model, &plan.x[k], plan.u[k], 0.002)
            );
        }
    }

    #[test]
    fn tvlqr_tracks_the_plan_on_the_nominal_plant() {
        let params = board_params();
        let plan = Plan::for_config(&params, &spec(), 0.002).expect("plan");
        let model = Model::new(&params);
        // From the plan's own start the law adds nothing: the run is the plan, exactly.
        let mut law = TrajectorySwingUp::new(
            plan.clone(),
            TrajectorySwingUp::recovery_for(&params, &spec(), 0.002).expect("recovery"),
        );
        let mut x = plan.x[0];
        for k in 0..plan.steps() {
            let (u, mode) = law.control_unsaturated(&x);
            assert_eq!((u, mode), (plan.u[k], Mode::SwingUp));
            x = rk4_step(&model, &x, u, 0.002);
        }
        assert_eq!(x, plan.x[plan.steps()]);
        // Started off the plan (0.02 rad on both links, 0.1 rad/s), the error stays small
        // and has died out by the top.
        let mut law = TrajectorySwingUp::new(
            plan.clone(),
            TrajectorySwingUp::recovery_for(&params, &spec(), 0.002).expect("recovery"),
        );
        let mut x = plan.x[0] + Vec4::new(0.02, 0.1, -0.02, -0.1);
        let mut worst: f64 = 0.0;
        for k in 0..plan.steps() {
            worst = worst.max((x - plan.x[k]).norm());
            let (u, _) = law.control_unsaturated(&x);
            x = rk4_step(&model, &x, u.clamp(-6.0, 6.0), 0.002);
        }
        assert!(worst < 0.3, "worst error {worst}");
        assert!(
            (x - plan.x[plan.steps()]).norm() < 5e-3,
            "end error {}",
            (x - plan.x[plan.steps()]).norm()
        );
        // Then the catch LQR takes over and holds the top.
        for _ in 0..1000 {
            let (u, mode) = law.control_unsaturated(&x);
            assert_eq!(mode, Mode::Balance);
            x = rk4_step(&model, &x, u, 0.002);
        }
        assert!(
            upright_error(&x).norm() < 1e-3,
            "{}",
            upright_error(&x).norm()
        );
    }

    #[test]
    fn plans_are_cached_by_configuration() {
        let params = board_params();
        let a = Plan::for_config(&params, &spec(), 0.002).expect("plan");
        let b = Plan::for_config(&params, &spec(), 0.002).expect("plan");
        assert!(Arc::ptr_eq(&a, &b));
        let other = TrajectorySwingUpSpec {
            iterations: 3,
            ..spec()
        };
        let c = Plan::for_config(&params, &other, 0.002).expect("plan");
        assert!(!Arc::ptr_eq(&a, &c));
        assert!(c.costs.len() <= 4);
        let bad = TrajectorySwingUpSpec {
            horizon_s: 100.0,
            ..spec()
        };
        let err = Plan::for_config(&params, &bad, 0.002).expect_err("out of range");
        assert!(err.to_string().contains("horizon_s"), "{err}");
    }
}
