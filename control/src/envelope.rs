//! The one safety envelope, in front of every plant: a simulated session and a rig are
//! checked by this code, on the state the loop acts on (a simulation's true state, a rig's
//! EKF estimate), so a controller that would wreck a rig faults its simulation first, with
//! the same reason.
//!
//! Checks, in this order: finite numbers, θ1 range, |θ2 − π/2|, |ω1|, |ω2|. Torque
//! saturation at u_max is not a breach (the motor saturates); it is applied before.
//! Each breach has one wire text ([`Breach::reason`]): the `EndReason` of the run.

use std::f64::consts::FRAC_PI_2;

use pendulab_protocol::LoopSpec;

use crate::swing_up::wrap;
use crate::Vec4;

/// Why the envelope ended a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Breach {
    /// A state or the torque is NaN or infinite.
    NonFinite,
    /// θ1 left `[loop.theta1_min_rad, loop.theta1_max_rad]`.
    Theta1,
    /// |θ2 − π/2| beyond `loop.theta2_limit_rad`.
    Theta2,
    /// |ω1| beyond `loop.omega1_limit_rad_s`.
    Omega1,
    /// |ω2| beyond `loop.omega2_limit_rad_s`.
    Omega2,
}

impl Breach {
    /// The wire text: a run's end reason, the same for every plant kind.
    pub const fn reason(self) -> &'static str {
        match self {
            Breach::NonFinite => "non-finite state or torque",
            Breach::Theta1 => "theta1 left the safety envelope",
            Breach::Theta2 => "theta2 left the safety envelope",
            Breach::Omega1 => "omega1 exceeded its speed limit",
            Breach::Omega2 => "omega2 exceeded its speed limit",
        }
    }
}

/// How θ2 is checked this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Theta2Check {
    /// |θ2 − π/2| as it is (a balance along a path).
    Plain,
    /// |wrap(θ2 − π/2)|: a swing-up's converged balance (a full turn is the same pose).
    Wrapped,
    /// Not checked: a swing-up pumping or catching passes θ2 through every angle.
    Off,
}

/// The limits of a run (from its `loop` spec).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// θ1 bounds (rad); either may be open.
    pub theta1_min_rad: Option<f64>,
    /// Upper θ1 bound (rad).
    pub theta1_max_rad: Option<f64>,
    /// |θ2 − π/2| bound (rad).
    pub theta2_limit_rad: f64,
    /// |ω1| bound (rad/s).
    pub omega1_limit_rad_s: Option<f64>,
    /// |ω2| bound (rad/s).
    pub omega2_limit_rad_s: Option<f64>,
}

impl From<&LoopSpec> for Envelope {
    fn from(l: &LoopSpec) -> Self {
        Self {
            theta1_min_rad: l.theta1_min_rad,
            theta1_max_rad: l.theta1_max_rad,
            theta2_limit_rad: l.theta2_limit_rad,
            omega1_limit_rad_s: l.omega1_limit_rad_s,
            omega2_limit_rad_s: l.omega2_limit_rad_s,
        }
    }
}

impl Envelope {
    /// The first limit `x` (with torque `u`) breaks, if any. No allocation, no branch on
    /// the plant kind.
    #[inline]
    pub fn check(&self, x: &Vec4, u: f64, theta2: Theta2Check) -> Option<Breach> {
        if !(x.iter().all(|v| v.is_finite()) && u.is_finite()) {
            return Some(Breach::NonFinite);
        }
        if self.theta1_min_rad.is_some_and(|lo| x[0] < lo)
            || self.theta1_max_rad.is_some_and(|hi| x[0] > hi)
        {
            return Some(Breach::Theta1);
        }
        let e2 = match theta2 {
            Theta2Check::Plain => Some((x[2] - FRAC_PI_2).abs()),
            Theta2Check::Wrapped => Some(wrap(x[2] - FRAC_PI_2).abs()),
            Theta2Check::Off => None,
        };
        if e2.is_some_and(|e| e > self.theta2_limit_rad) {
            return Some(Breach::Theta2);
        }
        if self.omega1_limit_rad_s.is_some_and(|l| x[1].abs() > l) {
            return Some(Breach::Omega1);
        }
        if self.omega2_limit_rad_s.is_some_and(|l| x[3].abs() > l) {
            return Some(Breach::Omega2);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn upright() -> Vec4 {
        Vec4::new(1.0, 0.0, FRAC_PI_2, 0.0)
    }

    #[test]
    fn each_limit_names_its_breach_and_open_limits_never_fire() {
        let open = Envelope::from(&LoopSpec::default());
        let mut wild = upright();
        wild[0] = 100.0;
        wild[1] = 1e5;
        wild[3] = -1e5;
        assert_eq!(open.check(&wild, 0.0, Theta2Check::Plain), None);
        let env = Envelope {
            theta1_min_rad: Some(0.5),
            theta1_max_rad: Some(1.5),
            theta2_limit_rad: 0.3,
            omega1_limit_rad_s: Some(2.0),
            omega2_limit_rad_s: Some(3.0),
        };
        let at = |i: usize, v: f64| {
            let mut x = upright();
            x[i] = v;
            env.check(&x, 0.0, Theta2Check::Plain)
        };
        assert_eq!(at(0, 1.0), None);
        assert_eq!(at(0, 0.49), Some(Breach::Theta1));
        assert_eq!(at(0, 1.51), Some(Breach::Theta1));
        assert_eq!(at(2, FRAC_PI_2 + 0.31), Some(Breach::Theta2));
        assert_eq!(at(1, -2.01), Some(Breach::Omega1));
        assert_eq!(at(1, 1.99), None);
        assert_eq!(at(3, 3.01), Some(Breach::Omega2));
        assert_eq!(at(3, f64::NAN), Some(Breach::NonFinite));
        assert_eq!(
            env.check(&upright(), f64::INFINITY, Theta2Check::Plain),
            Some(Breach::NonFinite)
        );
        // θ2 a full turn away is upright when wrapped, and unchecked while pumping.
        let mut turned = upright();
        turned[2] += std::f64::consts::TAU;
        assert_eq!(
            env.check(&turned, 0.0, Theta2Check::Plain),
            Some(Breach::Theta2)
        );
        assert_eq!(env.check(&turned, 0.0, Theta2Check::Wrapped), None);
        let mut hanging = upright();
        hanging[2] = -FRAC_PI_2;
        assert_eq!(env.check(&hanging, 0.0, Theta2Check::Off), None);
        // θ1 and speeds hold while pumping too: they are the rig's, not the balance's.
        hanging[1] = 5.0;
        assert_eq!(
            env.check(&hanging, 0.0, Theta2Check::Off),
            Some(Breach::Omega1)
        );
    }

    #[test]
    fn every_breach_has_its_own_text() {
        let all = [
            Breach::NonFinite,
            Breach::Theta1,
            Breach::Theta2,
            Breach::Omega1,
            Breach::Omega2,
        ];
        let texts: std::collections::BTreeSet<_> = all.iter().map(|b| b.reason()).collect();
        assert_eq!(texts.len(), all.len());
        assert_eq!(Breach::Theta2.reason(), "theta2 left the safety envelope");
    }
}
