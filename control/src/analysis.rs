//! The linear analysis at one equilibrium: what `pendulab analyze` prints.

use pendulab_protocol::{Analysis, RunConfig, Validate, SCHEMA_VERSION};

use crate::ekf::steady_state_gain;
use crate::linear::{
    controllability, controllability_rank, linearize, observability, observability_rank,
};
use crate::lqr::{eigenvalues, riccati_residual};
use crate::place::z_to_s;
use crate::schedule::GainDesign;
use crate::{h_matrix, mat2_from_rows, mat4_from_rows, ControlError, Mat4, Model};

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|i| (0..C).map(|j| m[(i, j)]).collect())
        .collect()
}

/// Linearizes at θ1 (default: the maneuver's initial θ1), designs the configured
/// controller there and reports the matrices, gains, poles and ranks.
pub fn analyze(cfg: &RunConfig, theta1: Option<f64>) -> Result<Analysis, ControlError> {
    cfg.validate()?;
    let theta1 = theta1.unwrap_or(cfg.maneuver.initial[0]);
    if !pendulab_protocol::validate::angle_ok(theta1) {
        let mut e = pendulab_protocol::ValidationErrors::new();
        e.push(
            "theta1",
            "must satisfy -6.283185307179586 <= value <= 6.283185307179586",
        );
        return Err(e.into());
    }
    let model = Model::new(&cfg.params);
    let ts = cfg.loop_.ts;
    let lin = linearize(&model, theta1, ts)?;
    let design = GainDesign::from_spec(&cfg.controller, ts);
    let (k, lqr) = design.design(&lin)?;
    let feedback = !matches!(design, GainDesign::OpenLoop { .. });
    let a_cl = if feedback {
        lin.phi - lin.gamma * k
    } else {
        lin.phi
    };
    let poles = eigenvalues(&a_cl);
    let (rank_c, cond_c) = controllability_rank(&controllability(&lin.phi, &lin.gamma));
    let (rank_o, cond_o) = observability_rank(&observability(&lin.phi));
    let ekf = cfg.ekf();
    let phi_e = Mat4::identity() + lin.f * ts;
    let (l, _) = steady_state_gain(&phi_e, &mat4_from_rows(&ekf.q), &mat2_from_rows(&ekf.r))
        .map_err(|e| ControlError::Riccati {
            theta1,
            reason: format!("Kalman filter: {e}"),
        })?;
    let q1q2 = match &design {
        GainDesign::Lqr { q1, q2 } => Some((*q1, *q2)),
        _ => None,
    };
    Ok(Analysis {
        v: SCHEMA_VERSION,
        theta1,
        u0: lin.u0,
        ts,
        f: rows(&lin.f),
        g: rows(&lin.g),
        phi: rows(&lin.phi),
        gamma: rows(&lin.gamma),
        h: rows(&h_matrix()),
        open_loop_poles_s: {
            let e = lin.f.complex_eigenvalues();
            e.iter().map(|z| [z.re, z.im]).collect()
        },
        k: if feedback {
            k.iter().copied().collect()
        } else {
            Vec::new()
        },
        closed_loop_poles: poles.iter().map(|z| [z.re, z.im]).collect(),
        closed_loop_poles_s: poles
            .iter()
            .map(|z| z_to_s(*z, ts))
            .map(|s| [s.re, s.im])
            .collect(),
        riccati_residual: lqr
            .zip(q1q2)
            .map(|(d, (q1, q2))| riccati_residual(&lin.phi, &lin.gamma, &q1, q2, &d.s)),
        controllability_rank: rank_c,
        controllability_condition: cond_c,
        observability_rank: rank_o,
        observability_condition: cond_o,
        kalman_gain: rows(&l),
        controller: cfg.controller.kind().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::presets;

    #[test]
    fn table1_analysis_is_consistent() {
        let a = analyze(&presets::table1(), None).unwrap();
        assert_eq!(a.controllability_rank, 4);
        assert_eq!(a.observability_rank, 4);
        assert!(a.closed_loop_poles.iter().all(|p| p[0].hypot(p[1]) < 1.0));
        assert!(a.closed_loop_poles_s.iter().all(|p| p[0] < 0.0));
        assert!(a.riccati_residual.unwrap() < 1e-9);
        assert_eq!(a.kalman_gain.len(), 4);
        assert_eq!(a.kalman_gain[0].len(), 2);
        let json = serde_json::to_value(&a).unwrap();
        for key in [
            "u0",
            "F",
            "G",
            "Phi",
            "Gamma",
            "K",
            "closed_loop_poles",
            "controllability_rank",
            "observability_rank",
            "controllability_condition",
            "kalman_gain",
        ] {
            assert!(json.get(key).is_some(), "missing {key}");
        }
    }

    #[test]
    fn bad_theta1_and_config_are_errors() {
        assert!(analyze(&presets::table1(), Some(f64::NAN)).is_err());
        let mut cfg = presets::table1();
        cfg.params.m1 = 0.0;
        match analyze(&cfg, None) {
            Err(ControlError::Invalid(e)) => assert_eq!(e.errors[0].field, "params.m1"),
            other => panic!("{other:?}"),
        }
    }
}
