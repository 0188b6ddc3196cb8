//! From the base parameters back to a parameter block for the design model.
//!
//! m1, m2, r1, r2, I_O1 and I_G2 enter the motion only through M11, M22, β = m2 r2 and
//! γ = m1 r1 + m2 l1 (`regressor.rs`): four equations for six unknowns. The masses are
//! held at the prior (a scale weighs them; no motion can), and then
//!
//! ```text
//! r2 = β / m2,   r1 = (γ − m2 l1) / m1,
//! I_O1 = M11 − Ir (2gr² + 2gr + 1) − m2 l1²,   I_G2 = M22 − Ir gr² − m2 r2²
//! ```
//!
//! reproduce the base parameters exactly, so the block's model is the identified one
//! whatever the masses really are. l1, l2, g, gr and cf_k are known, not fitted.

use pendulab_protocol::{PendulumParams, Validate};

use super::regressor::{BETA, CF1, CF2, D1, D2, GAMMA, IR, M11, M22, N};

/// The physical parameters held at the prior.
pub const HELD: [&str; 7] = ["m1", "m2", "l1", "l2", "g", "gr", "cf_k"];

/// The parameter block whose base parameters are `p`, the rest from `prior`; an error
/// names a field the design model's rules refuse (e.g. a negative inertia).
pub fn params_of(prior: &PendulumParams, p: &[f64; N]) -> Result<PendulumParams, String> {
    let (m1, m2, l1, gr) = (prior.m1, prior.m2, prior.l1, prior.gr);
    let r2 = p[BETA] / m2;
    let out = PendulumParams {
        r1: Some((p[GAMMA] - m2 * l1) / m1),
        r2: Some(r2),
        i_o1: Some(p[M11] - p[IR] * (2.0 * gr * gr + 2.0 * gr + 1.0) - m2 * l1 * l1),
        i_g2: Some(p[M22] - p[IR] * gr * gr - m2 * r2 * r2),
        ir: p[IR],
        d1: p[D1],
        d2: p[D2],
        cf1: p[CF1],
        cf2: p[CF2],
        ..*prior
    };
    out.validate().map_err(|e| {
        format!("the identified model is not physical with the prior's masses: {e}")
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::super::regressor::base_of;
    use super::*;

    #[test]
    fn mapping_back_reproduces_the_base_parameters() {
        let prior = PendulumParams {
            ir: 5e-5,
            gr: 6.0,
            cf1: 0.1,
            ..Default::default()
        };
        let mut p = base_of(&prior);
        for (j, v) in p.iter_mut().enumerate() {
            *v *= 1.0 + 0.03 * (j as f64 - 4.0);
        }
        let block = params_of(&prior, &p).unwrap();
        let back = base_of(&block);
        for j in 0..N {
            assert!((back[j] - p[j]).abs() < 1e-14 * (1.0 + p[j].abs()), "{j}");
        }
        assert_eq!(
            (block.m1, block.m2, block.l2),
            (prior.m1, prior.m2, prior.l2)
        );
    }

    #[test]
    fn a_negative_inertia_is_refused_by_name() {
        let prior = PendulumParams::default();
        let mut p = base_of(&prior);
        p[M22] *= 0.1;
        let err = params_of(&prior, &p).unwrap_err();
        assert!(err.contains("i_g2"), "{err}");
    }
}
