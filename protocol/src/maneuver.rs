//! Where the pendulum goes: the path from the initial to the final equilibrium (paper Table 1).

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};
use crate::State;

/// The paper's largest distance between the reference and the linearization point (§4).
pub const MAX_SCHEDULE_STEP: f64 = PI / 36.0;

/// A maneuver: start somewhere, end at an upright equilibrium, via a gain schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Maneuver {
    /// Initial state of the plant `[θ1, ω1, θ2, ω2]`; default Table 1: [π/4, 0, π/2, 0].
    #[serde(default = "default_initial")]
    pub initial: State,
    /// Final reference, an equilibrium `[θ1, 0, π/2, 0]`; default Table 1: [3π/4, 0, π/2, 0].
    #[serde(rename = "final", default = "default_final")]
    pub final_state: State,
    /// How the reference and the active linearization move along the path.
    #[serde(default)]
    pub schedule: ScheduleSpec,
    /// Length of the run (s), 0 < duration_s <= 86400.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 86_400.0))]
    #[serde(default = "default_duration")]
    pub duration_s: f64,
}

impl Default for Maneuver {
    fn default() -> Self {
        Self {
            initial: default_initial(),
            final_state: default_final(),
            schedule: ScheduleSpec::default(),
            duration_s: default_duration(),
        }
    }
}

fn default_initial() -> State {
    [FRAC_PI_4, 0.0, FRAC_PI_2, 0.0]
}
fn default_final() -> State {
    [3.0 * FRAC_PI_4, 0.0, FRAC_PI_2, 0.0]
}
fn default_duration() -> f64 {
    25.0
}

/// When the reference advances along the grid of linearization points.
///
/// The paper says only that the reference is never more than π/36 from the point the active
/// model was linearized at; the rule that moves it is ours to choose, so it is explicit here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleRule {
    /// Timed stair: during stage j (`dwell_s` long) the model is linearized at p_j and the
    /// reference is p_{j+1}; at the last point both sit at the final θ1.
    #[default]
    Stair,
    /// The reference θ1 moves continuously at `rate_rad_s`; the model is re-linearized at
    /// each grid point the reference reaches (the nearest point behind it).
    Ramp,
    /// Like the stair, but stage j ends once θ1 is within `settle_tol_rad` of the reference
    /// and |ω1| below `settle_tol_rad` per second (and at least `dwell_s` has passed).
    Settle,
}

/// The gain schedule: grid step, rule and its timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScheduleSpec {
    /// Which rule advances the reference.
    #[serde(default)]
    pub rule: ScheduleRule,
    /// Grid spacing along θ1 (rad), at most π/36 (paper §4).
    #[serde(default = "default_step")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 0.087_266_462_601))]
    pub step_rad: f64,
    /// Stage length of the stair rule; minimum stage length of the settle rule (s).
    #[serde(default = "default_dwell")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 3600.0))]
    pub dwell_s: f64,
    /// Reference speed of the ramp rule (rad/s); default `step_rad / dwell_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 100.0))]
    pub rate_rad_s: Option<f64>,
    /// Settle rule tolerance on |θ1 − r1| (rad) and on |ω1| (rad/s); default 1°.
    #[serde(default = "default_settle_tol")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0))]
    pub settle_tol_rad: f64,
}

impl Default for ScheduleSpec {
    fn default() -> Self {
        Self {
            rule: ScheduleRule::Stair,
            step_rad: default_step(),
            dwell_s: default_dwell(),
            rate_rad_s: None,
            settle_tol_rad: default_settle_tol(),
        }
    }
}

impl ScheduleSpec {
    /// The ramp speed with its default resolved.
    pub fn ramp_rate(&self) -> f64 {
        self.rate_rad_s.unwrap_or(self.step_rad / self.dwell_s)
    }
}

fn default_step() -> f64 {
    MAX_SCHEDULE_STEP
}
fn default_dwell() -> f64 {
    1.0
}
fn default_settle_tol() -> f64 {
    PI / 180.0
}

impl Validate for Maneuver {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        for (i, name) in ["initial[0]", "initial[1]", "initial[2]", "initial[3]"]
            .iter()
            .enumerate()
        {
            if i % 2 == 0 {
                e.angle(&f(name), self.initial[i]);
            } else {
                e.range(
                    &f(name),
                    self.initial[i],
                    Bound::Incl(-100.0),
                    Bound::Incl(100.0),
                );
            }
        }
        let fin = &self.final_state;
        e.angle(&f("final[0]"), fin[0]);
        // The final reference must be an equilibrium (f(r, u_ss) = 0, eq. 22): upright link 2, at rest.
        if !fin[1].is_finite() || fin[1] != 0.0 {
            e.push(
                f("final[1]"),
                "must be 0 (the final state is an equilibrium, at rest)",
            );
        }
        if !fin[2].is_finite() || (fin[2] - FRAC_PI_2).abs() > 1e-9 {
            e.push(
                f("final[2]"),
                "must be π/2 (the final state is an equilibrium, link 2 upright)",
            );
        }
        if !fin[3].is_finite() || fin[3] != 0.0 {
            e.push(
                f("final[3]"),
                "must be 0 (the final state is an equilibrium, at rest)",
            );
        }
        e.range(
            &f("duration_s"),
            self.duration_s,
            Bound::Excl(0.0),
            Bound::Incl(86_400.0),
        );
        let s = &self.schedule;
        e.range(
            &f("schedule.step_rad"),
            s.step_rad,
            Bound::Excl(0.0),
            Bound::Incl(MAX_SCHEDULE_STEP + 1e-12),
        );
        e.range(
            &f("schedule.dwell_s"),
            s.dwell_s,
            Bound::Excl(0.0),
            Bound::Incl(3600.0),
        );
        if let Some(r) = s.rate_rad_s {
            e.range(
                &f("schedule.rate_rad_s"),
                r,
                Bound::Excl(0.0),
                Bound::Incl(100.0),
            );
        }
        e.range(
            &f("schedule.settle_tol_rad"),
            s.settle_tol_rad,
            Bound::Excl(0.0),
            Bound::Incl(1.0),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table1() {
        let m = Maneuver::default();
        assert_eq!(m.initial, [FRAC_PI_4, 0.0, FRAC_PI_2, 0.0]);
        assert_eq!(m.final_state[0], 3.0 * FRAC_PI_4);
        assert!(m.validate().is_ok());
        let json = serde_json::to_value(&m).unwrap();
        assert!(json.get("final").is_some());
    }

    #[test]
    fn final_must_be_equilibrium_and_step_bounded() {
        let mut m = Maneuver::default();
        m.final_state[2] = 1.0;
        m.schedule.step_rad = 0.2;
        let err = m.validate().unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["final[2]", "schedule.step_rad"]);
    }
}
