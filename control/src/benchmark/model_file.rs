//! RealAIGym's model parameter files in their own terms (realaigym.md §1, "Model"): masses
//! m, link lengths l, centre-of-mass distances r, inertias I about each link's own joint,
//! rotor inertia Ir with gear ratio gr, viscous b and Coulomb cf friction, gravity g and the
//! torque limit.
//!
//! The presets carry the files' full digits (DP `data/system_identification/
//! identified_parameters/<design>/<model>/model_parameters.yml`); §1's table shows them to
//! five significant digits, and a transcription of their plant needs the digits to
//! reproduce their stored trajectories step for step.

use pendulab_protocol::PendulumParams;

/// One model file: the parameters of `model/plant.py`'s equations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelParams {
    /// [m1, m2] (kg).
    pub m_kg: [f64; 2],
    /// [l1, l2] (m): the real link lengths; the end-effector height uses these.
    pub l_m: [f64; 2],
    /// [r1, r2] (m): each link's centre of mass from its joint.
    pub r_m: [f64; 2],
    /// [I1, I2] (kg·m²): each link about its own joint.
    pub i_kg_m2: [f64; 2],
    /// Ir (kg·m²): rotor inertia, entering M through gr (§1).
    pub ir_kg_m2: f64,
    /// gr: gear ratio.
    pub gr: f64,
    /// [b1, b2] (N·m·s): viscous friction on q̇1, q̇2.
    pub b_nm_s: [f64; 2],
    /// [cf1, cf2] (N·m): Coulomb friction cf·atan(100 q̇).
    pub cf_nm: [f64; 2],
    /// g (m/s²).
    pub g_m_s2: f64,
    /// [tl1, tl2] (N·m): the torque limit per joint; 0 means passive.
    pub torque_limit_nm: [f64; 2],
}

/// The torque limit every pendubot board sets (`set_torque_limit([6, 0])`, §1).
pub const BOARD_TORQUE_LIMIT_NM: [f64; 2] = [6.0, 0.0];

/// design_A.0 / model_2.0: the v1 boards' file (simulation_v1, robustness_v1).
pub const DESIGN_A0_MODEL_2_0: ModelParams = ModelParams {
    m_kg: [0.5593806151425046, 0.6043459469186889],
    l_m: [0.3, 0.2],
    r_m: [0.3, 0.18377686083653508],
    i_kg_m2: [0.053470810264216295, 0.02392374528789766],
    ir_kg_m2: 7.659297952841183e-05,
    gr: 6.0,
    b_nm_s: [0.001, 0.001],
    cf_nm: [0.093, 0.078],
    g_m_s2: 9.81,
    torque_limit_nm: [10.0, 10.0],
};

/// design_C.1 / model_1.0: the v2 boards' file (simulation_v2, robustness_v2).
pub const DESIGN_C1_MODEL_1_0: ModelParams = ModelParams {
    m_kg: [0.5234602302310271, 0.6255677234174437],
    l_m: [0.2, 0.3],
    r_m: [0.2, 0.25569305436052964],
    i_kg_m2: [0.031887199591513114, 0.05086984812807257],
    ir_kg_m2: 6.287203962819607e-05,
    gr: 6.0,
    b_nm_s: [0.001, 0.001],
    cf_nm: [0.16, 0.12],
    g_m_s2: 9.81,
    torque_limit_nm: [10.0, 10.0],
};

impl ModelParams {
    /// pendulab's parameters for this file (realaigym.md §5, with r1 and r2 direct):
    /// i_o1 = I1, i_g2 = I2 − m2 r2², d = b, the real link lengths, cf·atan(100 q̇).
    ///
    /// A perturbed plant may have I2 < m2 r2² (the model family sweeps I2 down to 0.75 of
    /// the file's); i_g2 is then negative, which the design side refuses but the model's
    /// mass matrix (M22 = i_g2 + m2 r2² = I2) integrates as RealAIGym's does.
    pub fn to_pendulum(&self) -> PendulumParams {
        PendulumParams {
            m1: self.m_kg[0],
            m2: self.m_kg[1],
            l1: self.l_m[0],
            l2: self.l_m[1],
            d1: self.b_nm_s[0],
            d2: self.b_nm_s[1],
            g: self.g_m_s2,
            i_o1: Some(self.i_kg_m2[0]),
            i_g2: Some(self.i_kg_m2[1] - self.m_kg[1] * self.r_m[1] * self.r_m[1]),
            r1: Some(self.r_m[0]),
            r2: Some(self.r_m[1]),
            cf1: self.cf_nm[0],
            cf2: self.cf_nm[1],
            cf_k: 100.0,
            ir: self.ir_kg_m2,
            gr: self.gr,
        }
    }

    /// The simulation and robustness boards' nominal plant (§1 "overrides"): torque limit
    /// [6, 0], `set_motor_inertia(0)`, `set_damping([0, 0])`, `set_cfric([0, 0])`; the
    /// ideal rigid double pendulum.
    pub fn with_board_overrides(self) -> Self {
        Self {
            ir_kg_m2: 0.0,
            b_nm_s: [0.0, 0.0],
            cf_nm: [0.0, 0.0],
            torque_limit_nm: BOARD_TORQUE_LIMIT_NM,
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `x` to `digits` significant digits.
    fn sig(x: f64, digits: i32) -> f64 {
        if x == 0.0 {
            return 0.0;
        }
        let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
        (x * scale).round() / scale
    }

    fn assert_table_row(p: &ModelParams, row: [f64; 13]) {
        let values = [
            p.m_kg[0],
            p.m_kg[1],
            p.l_m[0],
            p.l_m[1],
            p.r_m[0],
            p.r_m[1],
            p.i_kg_m2[0],
            p.i_kg_m2[1],
            p.ir_kg_m2,
            p.b_nm_s[0],
            p.b_nm_s[1],
            p.cf_nm[0],
            p.cf_nm[1],
        ];
        for (v, t) in values.iter().zip(row) {
            let digits = if t == sig(t, 3) { 3 } else { 5 };
            assert!(
                (sig(*v, digits) - t).abs() <= 1e-12 * t.abs(),
                "{v} is not {t} to {digits} digits"
            );
        }
    }

    #[test]
    fn presets_round_to_the_spec_table() {
        // realaigym.md §1: m1, m2, l1, l2, r1, r2, I1, I2, Ir, b1, b2, cf1, cf2.
        assert_table_row(
            &DESIGN_A0_MODEL_2_0,
            [
                0.55938, 0.60435, 0.3, 0.2, 0.3, 0.18378, 0.053471, 0.023924, 7.66e-5, 0.001,
                0.001, 0.093, 0.078,
            ],
        );
        assert_table_row(
            &DESIGN_C1_MODEL_1_0,
            [
                0.52346, 0.62557, 0.2, 0.3, 0.2, 0.25569, 0.031887, 0.050870, 6.29e-5, 0.001,
                0.001, 0.16, 0.12,
            ],
        );
        assert_eq!(DESIGN_A0_MODEL_2_0.gr, 6.0);
        assert_eq!(DESIGN_C1_MODEL_1_0.gr, 6.0);
    }

    #[test]
    fn board_overrides_leave_the_rigid_pendulum_with_a_passive_elbow() {
        let p = DESIGN_C1_MODEL_1_0.with_board_overrides();
        assert_eq!(p.torque_limit_nm, [6.0, 0.0]);
        assert_eq!((p.ir_kg_m2, p.b_nm_s, p.cf_nm), (0.0, [0.0; 2], [0.0; 2]));
        // Geometry and inertia untouched.
        assert_eq!(p.m_kg, DESIGN_C1_MODEL_1_0.m_kg);
        assert_eq!(p.r_m, DESIGN_C1_MODEL_1_0.r_m);
        assert_eq!(p.i_kg_m2, DESIGN_C1_MODEL_1_0.i_kg_m2);
        assert_eq!(p.l_m[0] + p.l_m[1], 0.5);
    }
}
