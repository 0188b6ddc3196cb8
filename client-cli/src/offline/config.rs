//! From the command line to a validated [`RunConfig`]: preset, then controller, then every
//! `--set` in order (one merge patch, as the server applies it), then the explicit flags;
//! validation last, before anything is written.

use pendulab_protocol::swing_up::SwingUpSpec;
use pendulab_protocol::trajectory_swing_up::TrajectorySwingUpSpec;
use pendulab_protocol::{
    presets, ControllerSpec, LqgSpec, LqrSpec, PolePlacementSpec, RunConfig, Validate,
};

use crate::assign::{self, Assignment, Document};
use crate::offline::args::{ConfigArgs, ControllerChoice, EstimatorChoice};
use crate::CliError;

/// The command-line choices that shape a configuration beyond the shared [`ConfigArgs`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Overrides {
    /// `--estimator` (simulate only).
    pub estimator: Option<EstimatorChoice>,
    /// `--duration` (s).
    pub duration_s: Option<f64>,
    /// `--seed`.
    pub seed: Option<u64>,
}

/// Builds and validates the run configuration. Errors are usage errors naming the preset, the
/// `--set` name or every `field: message` the configuration breaks.
pub fn build(args: &ConfigArgs, overrides: Overrides) -> Result<RunConfig, CliError> {
    let Some(mut cfg) = presets::by_name(&args.preset) else {
        return Err(CliError::usage(format!(
            "unknown preset '{}' (known: {})",
            args.preset,
            presets::NAMES.join(", ")
        )));
    };
    cfg.controller = controller(&cfg.controller, args.controller, overrides.estimator)?;
    let mut cfg = apply(cfg, &args.set)?;
    if let Some(d) = overrides.duration_s {
        cfg.maneuver.duration_s = d;
    }
    if let Some(seed) = overrides.seed {
        cfg.sensor.seed = seed;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Applies the `--set` assignments to `cfg` as the server applies them to a preset: one
/// partial document, merged (RFC 7396) over the configuration, read back with the path of
/// any member that does not fit. A swing-up's own limit follows the `u_max` short name,
/// since its torque is bounded by the smaller of the two.
pub fn apply(cfg: RunConfig, sets: &[Assignment]) -> Result<RunConfig, CliError> {
    if sets.is_empty() {
        return Ok(cfg);
    }
    let mut patch = assign::build(Document::BatchConfig, sets)?;
    if matches!(
        cfg.controller,
        ControllerSpec::SwingUp(_) | ControllerSpec::TrajectorySwingUp(_)
    ) {
        if let Some(u) = sets.iter().rev().find(|a| a.alias == Some("u_max")) {
            let controller = patch
                .entry("controller")
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            if let Some(c) = controller.as_object_mut() {
                c.insert("u_max_nm".into(), u.value.clone());
            }
        }
    }
    let mut doc = serde_json::to_value(&cfg)
        .map_err(|e| CliError::Failed(anyhow::anyhow!("the configuration as JSON: {e}")))?;
    let sets_plant = sets
        .iter()
        .any(|a| a.path.len() > 1 && a.path[0] == "plant");
    if sets_plant && doc.get("plant").is_none_or(serde_json::Value::is_null) {
        doc["plant"] = doc["params"].clone();
    }
    pendulab_protocol::merge_patch::merge_patch(&mut doc, &serde_json::Value::Object(patch));
    serde_path_to_error::deserialize(doc).map_err(|e| {
        let what: Vec<String> = sets
            .iter()
            .map(|a| format!("{}={}", a.dotted(), a.value))
            .collect();
        CliError::usage(format!(
            "--set {}: {}: {}",
            what.join(" "),
            e.path(),
            e.inner()
        ))
    })
}

/// The controller for `--controller` and `--estimator`, keeping the preset's LQR weights.
fn controller(
    preset: &ControllerSpec,
    choice: Option<ControllerChoice>,
    estimator: Option<EstimatorChoice>,
) -> Result<ControllerSpec, CliError> {
    let (rho, eta, q1) = match preset {
        ControllerSpec::Lqr(s) => (s.rho, s.eta, s.q1),
        ControllerSpec::Lqg(s) => (s.rho, s.eta, s.q1),
        _ => {
            let d = LqrSpec::default();
            (d.rho, d.eta, d.q1)
        }
    };
    let choice = choice.unwrap_or(match preset {
        ControllerSpec::Lqr(_) => ControllerChoice::Lqr,
        ControllerSpec::PolePlacement(_) => ControllerChoice::Place,
        ControllerSpec::SwingUp(_) => ControllerChoice::SwingUp,
        ControllerSpec::TrajectorySwingUp(_) => ControllerChoice::TrajectorySwingUp,
        _ => ControllerChoice::Lqg,
    });
    Ok(match choice {
        ControllerChoice::Lqg => {
            let mut spec = match preset {
                ControllerSpec::Lqg(s) => s.clone(),
                _ => LqgSpec {
                    rho,
                    eta,
                    q1,
                    ..LqgSpec::default()
                },
            };
            if let Some(e) = estimator {
                spec.use_true_state = e == EstimatorChoice::True;
            }
            ControllerSpec::Lqg(spec)
        }
        ControllerChoice::Lqr => {
            if estimator == Some(EstimatorChoice::Ekf) {
                return Err(CliError::usage(
                    "--controller lqr is fed the true state; for the EKF estimate use \
                     --controller lqg",
                ));
            }
            ControllerSpec::Lqr(LqrSpec { rho, eta, q1 })
        }
        ControllerChoice::Place => ControllerSpec::PolePlacement(PolePlacementSpec {
            use_true_state: estimator != Some(EstimatorChoice::Ekf),
            ..PolePlacementSpec::default()
        }),
        ControllerChoice::SwingUp => {
            let mut spec = match preset {
                ControllerSpec::SwingUp(s) => s.clone(),
                _ => SwingUpSpec::default(),
            };
            if let Some(e) = estimator {
                spec.use_true_state = e == EstimatorChoice::True;
            }
            ControllerSpec::SwingUp(spec)
        }
        ControllerChoice::TrajectorySwingUp => {
            let mut spec = match preset {
                ControllerSpec::TrajectorySwingUp(s) => s.clone(),
                _ => TrajectorySwingUpSpec::default(),
            };
            if let Some(e) = estimator {
                spec.use_true_state = e == EstimatorChoice::True;
            }
            ControllerSpec::TrajectorySwingUp(spec)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(preset: &str, controller: Option<ControllerChoice>, set: &[(&str, f64)]) -> ConfigArgs {
        ConfigArgs {
            preset: preset.into(),
            controller,
            set: set
                .iter()
                .map(|(n, v)| assign::parse(&format!("{n}={v}")).unwrap())
                .collect(),
        }
    }

    #[test]
    fn controllers_keep_the_preset_weights() {
        let lqr = build(
            &args("figure6", Some(ControllerChoice::Lqr), &[]),
            Overrides::default(),
        )
        .unwrap();
        assert_eq!(
            lqr.controller,
            ControllerSpec::Lqr(LqrSpec {
                rho: 10.0,
                eta: 1.0,
                q1: None
            })
        );
        assert_eq!(lqr.params.l1, 0.2);
        let lqg = build(&args("figure6", None, &[]), Overrides::default()).unwrap();
        assert_eq!(lqg, presets::figure6());
        let place = build(
            &args("table1", Some(ControllerChoice::Place), &[]),
            Overrides {
                estimator: Some(EstimatorChoice::Ekf),
                ..Overrides::default()
            },
        )
        .unwrap();
        assert!(!place.controller.uses_true_state());
        assert!(place.controller.ekf().is_some());
        let err = build(
            &args("table1", Some(ControllerChoice::Lqr), &[]),
            Overrides {
                estimator: Some(EstimatorChoice::Ekf),
                ..Overrides::default()
            },
        )
        .unwrap_err();
        assert_eq!(err.exit_code(), 2);
    }

    #[test]
    fn swing_up_takes_its_torque_limit_from_u_max_and_its_feed_from_the_estimator() {
        let cfg = build(
            &args("table1", Some(ControllerChoice::SwingUp), &[("u_max", 2.0)]),
            Overrides {
                estimator: Some(EstimatorChoice::True),
                ..Overrides::default()
            },
        )
        .unwrap();
        let ControllerSpec::SwingUp(s) = &cfg.controller else {
            panic!("{:?}", cfg.controller)
        };
        assert_eq!((s.u_max_nm, cfg.loop_.u_max), (2.0, Some(2.0)));
        assert!(s.use_true_state && cfg.controller.uses_true_state());
        let summary = pendulab_control::closed_loop::simulate(&cfg, |_| {}).unwrap();
        assert!(
            summary.max_abs_u <= 2.0 && summary.max_abs_u > 1.5,
            "{summary:?}"
        );
    }

    #[test]
    fn sets_apply_in_order_and_flags_win() {
        let cfg = build(
            &args(
                "table1",
                None,
                &[("m2", 0.3), ("m2", 0.25), ("duration", 3.0), ("rho", 2.0)],
            ),
            Overrides {
                duration_s: Some(2.0),
                seed: Some(7),
                ..Overrides::default()
            },
        )
        .unwrap();
        assert_eq!(cfg.params.m2, 0.25);
        assert_eq!(cfg.maneuver.duration_s, 2.0);
        assert_eq!(cfg.sensor.seed, 7);
        let ControllerSpec::Lqg(s) = &cfg.controller else {
            panic!("{:?}", cfg.controller)
        };
        assert_eq!(s.rho, 2.0);
    }

    #[test]
    fn bad_input_is_a_usage_error_naming_the_field() {
        let e = build(&args("table2", None, &[]), Overrides::default()).unwrap_err();
        assert!(e.to_string().contains("unknown preset 'table2'"), "{e}");
        let e = build(
            &args("table1", None, &[("mass", 1.0)]),
            Overrides::default(),
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("the document has no member 'mass'"),
            "{e}"
        );
        let e = build(
            &args("table1", None, &[("m1", -1.0), ("l2", 0.0)]),
            Overrides::default(),
        )
        .unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("params.m1: must satisfy 0 < value <= 1000"),
            "{text}"
        );
        assert!(text.contains("params.l2:"), "all errors are listed: {text}");
        assert_eq!(e.exit_code(), 2);
    }
}
