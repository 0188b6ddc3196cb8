//! Gain scheduling along the path of equilibria (paper §4, eqs. 22–25).
//!
//! The path from θ1_initial to θ1_final is cut into grid points pⱼ = θ1_initial + j·step
//! (the last one exactly θ1_final). At each point the model is linearized and a gain Kⱼ
//! designed once, before the run. During the run a rule (see [`ScheduleRule`]) picks the
//! active point j and the reference r; the control law is eq. (24):
//! u = u_ss(r) − Kⱼ(x̂ − r), with u_ss(r) = u0(r₁) because r is an equilibrium (eq. 22).

use nalgebra::Complex;
use pendulab_protocol::{ControllerSpec, PolePlane, ScheduleRule, ScheduleSpec};

use crate::equilibrium::{u0, upright};
use crate::linear::{linearize, LinearModel};
use crate::lqr::{lqr, q1_from_rho, LqrDesign};
use crate::place::{place, s_to_z};
use crate::{mat4_from_rows, ControlError, Mat4, Model, Row4, Vec4};

/// How the gain at a grid point is designed.
#[derive(Debug, Clone, PartialEq)]
pub enum GainDesign {
    /// Discrete LQR with state weight Q1 and input weight Q2 (eqs. 26–30).
    Lqr {
        /// Q1.
        q1: Mat4,
        /// Q2 = η.
        q2: f64,
    },
    /// Ackermann placement at these z-plane poles.
    Place {
        /// Desired poles of Φ − ΓK.
        z_poles: [Complex<f64>; 4],
    },
    /// No feedback: a constant torque.
    OpenLoop {
        /// The torque (N·m).
        u: f64,
    },
}

impl GainDesign {
    /// The design a controller spec asks for at sampling period `ts`.
    pub fn from_spec(spec: &ControllerSpec, ts: f64) -> Self {
        match spec {
            ControllerSpec::Lqr(s) => Self::lqr(s.rho, s.eta, s.q1.as_ref()),
            ControllerSpec::Lqg(s) => Self::lqr(s.rho, s.eta, s.q1.as_ref()),
            ControllerSpec::PolePlacement(s) => {
                let mut z = [Complex::new(0.0, 0.0); 4];
                for (zi, p) in z.iter_mut().zip(&s.poles) {
                    let c = Complex::new(p.re, p.im);
                    *zi = match s.plane {
                        PolePlane::S => s_to_z(c, ts),
                        PolePlane::Z => c,
                    };
                }
                GainDesign::Place { z_poles: z }
            }
            ControllerSpec::OpenLoop(s) => GainDesign::OpenLoop { u: s.u },
            // The server's own LQR stands in when the external command is late.
            ControllerSpec::External(s) => Self::lqr(s.rho, s.eta, None),
            ControllerSpec::SwingUp(s) => Self::swing_up_balance(s),
            // Its catch LQR is designed by `crate::trajopt` on the tracking weights.
            ControllerSpec::TrajectorySwingUp(s) => GainDesign::Lqr {
                q1: crate::Mat4::from_diagonal(&crate::Vec4::from(s.tracking_q)),
                q2: s.tracking_r,
            },
            // It has no schedule ([`crate::design::LoopDesign`]); its torque is open loop.
            ControllerSpec::Excitation(_) => GainDesign::OpenLoop { u: 0.0 },
        }
    }

    /// The swing-up's balance LQR at upright: Q1 = ρHᵀH + w·diag(0, 1, 0, 1), Q2 = η,
    /// w = `speed_weight` (so S is a real neighbourhood metric for the catch).
    pub fn swing_up_balance(s: &pendulab_protocol::swing_up::SwingUpSpec) -> Self {
        let w = s.speed_weight;
        GainDesign::Lqr {
            q1: q1_from_rho(s.rho) + crate::Mat4::from_diagonal(&crate::Vec4::new(0.0, w, 0.0, w)),
            q2: s.eta,
        }
    }

    /// LQR weights: the explicit Q1 or ρHᵀH (eq. 30), and Q2 = η (eq. 42).
    fn lqr(rho: f64, eta: f64, q1: Option<&pendulab_protocol::Mat4>) -> Self {
        GainDesign::Lqr {
            q1: q1.map_or_else(|| q1_from_rho(rho), mat4_from_rows),
            q2: eta,
        }
    }

    /// Designs the gain for one linear model; also returns the Riccati solution for LQR.
    pub fn design(&self, lin: &LinearModel) -> Result<(Row4, Option<LqrDesign>), ControlError> {
        match self {
            GainDesign::Lqr { q1, q2 } => {
                let d = lqr(&lin.phi, &lin.gamma, q1, *q2).map_err(|e| ControlError::Riccati {
                    theta1: lin.theta1,
                    reason: e.to_string(),
                })?;
                Ok((d.k, Some(d)))
            }
            GainDesign::Place { z_poles } => {
                let k = place(&lin.phi, &lin.gamma, z_poles, lin.ts).map_err(|e| {
                    ControlError::Placement {
                        theta1: lin.theta1,
                        reason: e.to_string(),
                    }
                })?;
                Ok((k, None))
            }
            GainDesign::OpenLoop { .. } => Ok((Row4::zeros(), None)),
        }
    }
}

/// One grid point of the schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainPoint {
    /// θ1 of the linearization (rad).
    pub theta1: f64,
    /// The gain Kⱼ designed there.
    pub k: Row4,
}

/// Grid points from `from` to `to`, spaced at most `step` (the last one exactly `to`).
pub fn grid(from: f64, to: f64, step: f64) -> Vec<f64> {
    let span = to - from;
    // The 1e-9 keeps a span that is an exact multiple of step from gaining a sliver interval.
    let n = ((span.abs() / step) - 1e-9).ceil().max(0.0) as usize;
    let mut pts: Vec<f64> = (0..n)
        .map(|j| from + span.signum() * step * j as f64)
        .collect();
    pts.push(to);
    pts
}

/// The schedule: the designed grid and the rule that walks it.
#[derive(Debug, Clone)]
pub struct Schedule {
    model: Model,
    design: GainDesign,
    spec: ScheduleSpec,
    ts: f64,
    points: Vec<GainPoint>,
    /// Active grid index.
    stage: usize,
    /// Time the current stage began (settle rule) or the path began (stair, ramp) (s).
    stage_start: f64,
    path_start: f64,
    /// θ1 where the path begins.
    from: f64,
    /// The last reference θ1 and its u_ss: the reference holds for whole stages, and its
    /// cosine would otherwise be taken again every period.
    u_ss_memo: (f64, f64),
}

/// What the schedule commands at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Reference r.
    pub r: Vec4,
    /// Active gain K.
    pub k: Row4,
    /// Steady-state torque u_ss(r) (eq. 22).
    pub u_ss: f64,
    /// θ1 of the active linearization (rad).
    pub lin_theta1: f64,
}

impl Schedule {
    /// Designs every grid point from `from_theta1` to `to_theta1`, starting at time `t0`.
    pub fn new(
        model: &Model,
        design: &GainDesign,
        spec: &ScheduleSpec,
        ts: f64,
        from_theta1: f64,
        to_theta1: f64,
        t0: f64,
    ) -> Result<Self, ControlError> {
        let mut s = Self {
            model: *model,
            design: design.clone(),
            spec: spec.clone(),
            ts,
            points: Vec::new(),
            stage: 0,
            stage_start: t0,
            path_start: t0,
            from: from_theta1,
            u_ss_memo: (f64::NAN, f64::NAN),
        };
        s.points = s.design_points(from_theta1, to_theta1)?;
        Ok(s)
    }

    fn design_points(&self, from: f64, to: f64) -> Result<Vec<GainPoint>, ControlError> {
        grid(from, to, self.spec.step_rad)
            .into_iter()
            .map(|theta1| {
                let lin = linearize(&self.model, theta1, self.ts)?;
                let (k, _) = self.design.design(&lin)?;
                Ok(GainPoint { theta1, k })
            })
            .collect()
    }

    /// A new final θ1 from wherever the reference is now, restarting the path at `t_now`.
    /// On error nothing changes.
    pub fn retarget(
        &mut self,
        from_theta1: f64,
        to_theta1: f64,
        t_now: f64,
    ) -> Result<(), ControlError> {
        let points = self.design_points(from_theta1, to_theta1)?;
        self.points = points;
        self.stage = 0;
        self.stage_start = t_now;
        self.path_start = t_now;
        self.from = from_theta1;
        Ok(())
    }

    /// The designed grid.
    pub fn points(&self) -> &[GainPoint] {
        &self.points
    }

    /// The final θ1 of the path.
    pub fn final_theta1(&self) -> f64 {
        self.points.last().map_or(self.from, |p| p.theta1)
    }

    /// The command at time t given the state the controller sees.
    #[inline]
    pub fn command(&mut self, t: f64, x: &Vec4) -> Command {
        let last = self.points.len() - 1;
        let (j, r1) = match self.spec.rule {
            ScheduleRule::Stair => {
                let j = (((t - self.path_start) / self.spec.dwell_s + 1e-9)
                    .floor()
                    .max(0.0) as usize)
                    .min(last);
                (j, self.points[(j + 1).min(last)].theta1)
            }
            ScheduleRule::Settle => {
                let r1 = self.points[(self.stage + 1).min(last)].theta1;
                let tol = self.spec.settle_tol_rad;
                if self.stage < last
                    && t - self.stage_start >= self.spec.dwell_s - 1e-9
                    && (x[0] - r1).abs() < tol
                    && x[1].abs() < tol
                {
                    self.stage += 1;
                    self.stage_start = t;
                }
                (self.stage, self.points[(self.stage + 1).min(last)].theta1)
            }
            ScheduleRule::Ramp => {
                let to = self.points[last].theta1;
                let span = (to - self.from).abs();
                let travelled = (self.spec.ramp_rate() * (t - self.path_start).max(0.0)).min(span);
                let r1 = if travelled >= span {
                    to
                } else {
                    self.from + (to - self.from).signum() * travelled
                };
                let j = if travelled >= span {
                    last
                } else {
                    ((travelled / self.spec.step_rad + 1e-9).floor() as usize).min(last)
                };
                (j, r1)
            }
        };
        let r = upright(r1);
        if self.u_ss_memo.0.to_bits() != r1.to_bits() {
            self.u_ss_memo = (r1, u0(&self.model, r1));
        }
        Command {
            r,
            k: self.points[j].k,
            u_ss: self.u_ss_memo.1,
            lin_theta1: self.points[j].theta1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::PendulumParams;
    use std::f64::consts::{FRAC_PI_4, PI};

    fn table1(rule: ScheduleRule) -> Schedule {
        let m = Model::new(&PendulumParams::default());
        let spec = ScheduleSpec {
            rule,
            ..ScheduleSpec::default()
        };
        let design = GainDesign::Lqr {
            q1: q1_from_rho(1.0),
            q2: 10.0,
        };
        Schedule::new(&m, &design, &spec, 1e-3, FRAC_PI_4, 3.0 * FRAC_PI_4, 0.0).unwrap()
    }

    #[test]
    fn grid_is_spaced_by_at_most_the_step_and_ends_on_target() {
        let g = grid(FRAC_PI_4, 3.0 * FRAC_PI_4, PI / 36.0);
        assert_eq!(g.len(), 19, "π/2 in steps of π/36 is 18 intervals");
        assert!((g[18] - 3.0 * FRAC_PI_4).abs() < 1e-15);
        for w in g.windows(2) {
            assert!(w[1] - w[0] <= PI / 36.0 + 1e-12 && w[1] > w[0]);
        }
        let down = grid(1.0, 0.3, 0.2);
        let want = [1.0, 0.8, 0.6, 0.4, 0.3];
        assert_eq!(down.len(), want.len());
        assert!(
            down.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{down:?}"
        );
        assert_eq!(grid(1.0, 1.0, 0.1), vec![1.0]);
    }

    #[test]
    fn reference_never_leaves_the_step_from_the_linearization_point() {
        for rule in [ScheduleRule::Stair, ScheduleRule::Ramp] {
            let mut s = table1(rule);
            let mut visited = std::collections::BTreeSet::new();
            for i in 0..25_000 {
                let t = i as f64 * 1e-3;
                let c = s.command(t, &Vec4::zeros());
                let j = s
                    .points()
                    .iter()
                    .position(|p| p.theta1 == c.lin_theta1)
                    .unwrap();
                assert_eq!(c.k, s.points()[j].k, "the gain belongs to the active point");
                visited.insert(j);
                assert!(
                    (c.r[0] - c.lin_theta1).abs() <= PI / 36.0 + 1e-12,
                    "{rule:?} t={t}"
                );
                assert!((c.u_ss - u0(&s.model, c.r[0])).abs() < 1e-15);
            }
            assert_eq!(visited.len(), 19, "{rule:?} visits every grid point");
            let end = s.command(30.0, &Vec4::zeros());
            assert!((end.r[0] - 3.0 * FRAC_PI_4).abs() < 1e-15);
        }
    }

    #[test]
    fn stair_timing_follows_the_dwell() {
        let mut s = table1(ScheduleRule::Stair);
        let p = |j: usize| FRAC_PI_4 + j as f64 * PI / 36.0;
        assert!((s.command(0.0, &Vec4::zeros()).r[0] - p(1)).abs() < 1e-12);
        assert!((s.command(0.999, &Vec4::zeros()).r[0] - p(1)).abs() < 1e-12);
        assert!((s.command(1.0, &Vec4::zeros()).r[0] - p(2)).abs() < 1e-12);
        assert!((s.command(17.5, &Vec4::zeros()).r[0] - 3.0 * FRAC_PI_4).abs() < 1e-12);
    }

    #[test]
    fn settle_rule_waits_for_the_state() {
        let mut s = table1(ScheduleRule::Settle);
        let far = upright(0.0);
        let r_first = s.command(0.0, &far).r[0];
        assert_eq!(
            s.command(5.0, &far).r[0],
            r_first,
            "never advances while far away"
        );
        let near = upright(r_first);
        let r_next = s.command(5.001, &near).r[0];
        assert!(r_next > r_first);
    }

    #[test]
    fn retarget_failure_changes_nothing() {
        let mut s = table1(ScheduleRule::Stair);
        let before: Vec<_> = s.points().to_vec();
        s.design = GainDesign::Lqr {
            q1: Mat4::zeros(),
            q2: -1.0,
        };
        assert!(s.retarget(1.0, 2.0, 3.0).is_err());
        assert_eq!(s.points(), &before[..]);
    }
}
