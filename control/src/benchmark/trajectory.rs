//! A trajectory in RealAIGym's terms (realaigym.md §1, "Trajectory rows" and "Model"):
//! rows k = 0…N−1 with time t_k, relative angles q = [q1, q2] (q1 from hanging, q2 of
//! link 2 relative to link 1), their rates q̇, and the torques u_k held over [t_k, t_{k+1}).
//!
//! pendulab's state is absolute, [θ1, ω1, θ2, ω2] from the horizontal (hanging −π/2);
//! realaigym.md §5 gives the exact map, written once here in [`RelState::from_absolute`] and
//! [`RelState::to_absolute`].

use std::f64::consts::FRAC_PI_2;

use super::BenchmarkError;
use crate::Vec4;

/// A state in RealAIGym's relative coordinates, ordered as their `x = [q1, q2, q̇1, q̇2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelState {
    /// [q1, q2] (rad): q1 from hanging (0 down, π up), q2 of link 2 relative to link 1.
    pub q_rad: [f64; 2],
    /// [q̇1, q̇2] (rad/s).
    pub qd_rad_s: [f64; 2],
}

impl RelState {
    /// Hanging at rest, x = [0, 0, 0, 0]: every board's x0 (§1).
    pub const HANGING: RelState = RelState {
        q_rad: [0.0, 0.0],
        qd_rad_s: [0.0, 0.0],
    };

    /// Builds a state from RealAIGym's `[q1, q2, q̇1, q̇2]`.
    pub fn from_array(x: [f64; 4]) -> Self {
        Self {
            q_rad: [x[0], x[1]],
            qd_rad_s: [x[2], x[3]],
        }
    }

    /// RealAIGym's `[q1, q2, q̇1, q̇2]`.
    pub fn to_array(&self) -> [f64; 4] {
        [
            self.q_rad[0],
            self.q_rad[1],
            self.qd_rad_s[0],
            self.qd_rad_s[1],
        ]
    }

    /// From pendulab's absolute [θ1, ω1, θ2, ω2] (§5): q1 = θ1 + π/2, q2 = θ2 − θ1,
    /// q̇1 = ω1, q̇2 = ω2 − ω1.
    pub fn from_absolute(x: &Vec4) -> Self {
        Self {
            q_rad: [x[0] + FRAC_PI_2, x[2] - x[0]],
            qd_rad_s: [x[1], x[3] - x[1]],
        }
    }

    /// To pendulab's absolute [θ1, ω1, θ2, ω2] (§5): θ1 = q1 − π/2, θ2 = q1 + q2 − π/2,
    /// ω1 = q̇1, ω2 = q̇1 + q̇2.
    pub fn to_absolute(&self) -> Vec4 {
        let [q1, q2] = self.q_rad;
        let [qd1, qd2] = self.qd_rad_s;
        Vec4::new(q1 - FRAC_PI_2, qd1, q1 + q2 - FRAC_PI_2, qd1 + qd2)
    }
}

/// End-effector height y = −l1 cos q1 − l2 cos(q1 + q2) (§1, `model/plant.py`), with the
/// real link lengths (RealAIGym's l, not pendulab's l2' = 2 r2 of the §5 mapping).
pub fn end_effector_height_m(q_rad: [f64; 2], link_lengths_m: [f64; 2]) -> f64 {
    -link_lengths_m[0] * q_rad[0].cos() - link_lengths_m[1] * (q_rad[0] + q_rad[1]).cos()
}

/// One row k of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// t_k (s).
    pub t_s: f64,
    /// The state at t_k (RealAIGym's `X_meas` column group: what the scorer reads).
    pub x: RelState,
    /// [u1, u2] (N·m), held over [t_k, t_{k+1}); u2 = 0 on the pendubot.
    pub u_nm: [f64; 2],
}

impl Row {
    /// A row from a pendulab sample: absolute state and the torque at joint O (link 1);
    /// the elbow is passive, so u2 = 0.
    pub fn from_absolute(t_s: f64, x: &Vec4, u_o_nm: f64) -> Self {
        Self {
            t_s,
            x: RelState::from_absolute(x),
            u_nm: [u_o_nm, 0.0],
        }
    }
}

/// Rows k = 0…N−1 with N ≥ 2, every value finite and times strictly increasing, so every
/// metric of §2 is defined on it.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    rows: Vec<Row>,
}

impl Trajectory {
    /// Checks the rows and wraps them.
    pub fn new(rows: Vec<Row>) -> Result<Self, BenchmarkError> {
        if rows.len() < 2 {
            return Err(BenchmarkError::TooFewRows(rows.len()));
        }
        for (k, row) in rows.iter().enumerate() {
            let fields = [
                ("time", row.t_s),
                ("pos1", row.x.q_rad[0]),
                ("pos2", row.x.q_rad[1]),
                ("vel1", row.x.qd_rad_s[0]),
                ("vel2", row.x.qd_rad_s[1]),
                ("tau1", row.u_nm[0]),
                ("tau2", row.u_nm[1]),
            ];
            if let Some((field, _)) = fields.iter().find(|(_, v)| !v.is_finite()) {
                return Err(BenchmarkError::NotFinite { row: k, field });
            }
            if k > 0 && row.t_s <= rows[k - 1].t_s {
                return Err(BenchmarkError::TimeNotIncreasing {
                    row: k,
                    t_s: row.t_s,
                    prev_s: rows[k - 1].t_s,
                });
            }
        }
        Ok(Self { rows })
    }

    /// A trajectory from pendulab samples `(t, [θ1, ω1, θ2, ω2], u at O)`.
    pub fn from_absolute(
        samples: impl IntoIterator<Item = (f64, Vec4, f64)>,
    ) -> Result<Self, BenchmarkError> {
        Self::new(
            samples
                .into_iter()
                .map(|(t, x, u)| Row::from_absolute(t, &x, u))
                .collect(),
        )
    }

    /// The rows, k = 0…N−1 (N ≥ 2).
    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// t_{N−1}, the last row's time.
    pub fn t_last_s(&self) -> f64 {
        // `new` guarantees at least two rows.
        self.rows[self.rows.len() - 1].t_s
    }

    /// The rows back, for a caller that edits and re-checks them.
    pub fn into_rows(self) -> Vec<Row> {
        self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;
    use std::f64::consts::PI;

    fn row(t: f64) -> Row {
        Row {
            t_s: t,
            x: RelState::HANGING,
            u_nm: [0.0, 0.0],
        }
    }

    #[test]
    fn absolute_and_relative_round_trip_and_hanging_upright_map() {
        // Hanging: θ1 = θ2 = −π/2 ↔ q = 0; upright: θ = +π/2 ↔ q1 = π, q2 = 0.
        let hanging = RelState::from_absolute(&Vec4::new(-FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0));
        assert_eq!(hanging, RelState::HANGING);
        let up = RelState::from_absolute(&Vec4::new(FRAC_PI_2, 0.0, FRAC_PI_2, 0.0));
        assert_eq!(up.q_rad, [PI, 0.0]);
        // Link 2 folded straight down while link 1 is up: θ2 = −π/2, so q2 = −π.
        let folded = RelState::from_absolute(&Vec4::new(FRAC_PI_2, 1.0, -FRAC_PI_2, 3.0));
        assert_eq!(folded.q_rad, [PI, -PI]);
        assert_eq!(folded.qd_rad_s, [1.0, 2.0]);

        let mut rng = Rng::new(11);
        for _ in 0..1000 {
            let x = Vec4::from_fn(|_, _| rng.uniform(-10.0, 10.0));
            let back = RelState::from_absolute(&x).to_absolute();
            assert!((back - x).amax() < 1e-14, "{x} -> {back}");
            let rel = RelState::from_array([
                rng.uniform(-7.0, 7.0),
                rng.uniform(-7.0, 7.0),
                rng.uniform(-20.0, 20.0),
                rng.uniform(-20.0, 20.0),
            ]);
            let again = RelState::from_absolute(&rel.to_absolute());
            for (a, b) in again.to_array().iter().zip(rel.to_array()) {
                assert!((a - b).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn end_effector_height_is_pendulab_geometry_with_the_real_lengths() {
        // In absolute angles the tip's height is l1 sin θ1 + l2 sin θ2: the same point.
        let l = [0.3, 0.2];
        let mut rng = Rng::new(5);
        for _ in 0..1000 {
            let x = Vec4::new(rng.uniform(-7.0, 7.0), 0.0, rng.uniform(-7.0, 7.0), 0.0);
            let y = end_effector_height_m(RelState::from_absolute(&x).q_rad, l);
            let expected = l[0] * x[0].sin() + l[1] * x[2].sin();
            assert!((y - expected).abs() < 1e-14, "{y} vs {expected}");
        }
        assert_eq!(end_effector_height_m([0.0, 0.0], l), -0.5);
        assert!((end_effector_height_m([PI, 0.0], l) - 0.5).abs() < 1e-15);
    }

    #[test]
    fn a_trajectory_refuses_short_non_finite_and_non_increasing_rows() {
        assert!(matches!(
            Trajectory::new(vec![row(0.0)]),
            Err(BenchmarkError::TooFewRows(1))
        ));
        let mut bad = row(0.1);
        bad.x.qd_rad_s[1] = f64::NAN;
        assert!(matches!(
            Trajectory::new(vec![row(0.0), bad]),
            Err(BenchmarkError::NotFinite {
                row: 1,
                field: "vel2"
            })
        ));
        assert!(matches!(
            Trajectory::new(vec![row(0.0), row(0.1), row(0.1)]),
            Err(BenchmarkError::TimeNotIncreasing { row: 2, .. })
        ));
        let ok = Trajectory::new(vec![row(0.0), row(0.1)]).expect("valid");
        assert_eq!(ok.t_last_s(), 0.1);
    }

    #[test]
    fn rows_from_pendulab_samples_put_the_motor_torque_on_joint_1() {
        let traj = Trajectory::from_absolute([
            (0.0, Vec4::new(-FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0), 1.5),
            (0.002, Vec4::new(-FRAC_PI_2, 0.5, -FRAC_PI_2, 0.25), -2.0),
        ])
        .expect("valid");
        assert_eq!(traj.rows()[0].u_nm, [1.5, 0.0]);
        assert_eq!(traj.rows()[1].u_nm, [-2.0, 0.0]);
        assert_eq!(traj.rows()[1].x.qd_rad_s, [0.5, -0.25]);
    }
}
