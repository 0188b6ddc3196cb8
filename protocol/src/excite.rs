//! The excitation controller's settings: a torque at O that moves the pendulum from
//! hanging through enough of its dynamics for identification (`docs/identification.md`).
//! Implemented by `pendulab_control::identify::excite`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};

/// Which torque signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ExciteSignal {
    /// A multisine around hanging over harmonics of 0.1 Hz in [f_lo_hz, f_hi_hz]: Schroeder's
    /// phases (a low crest factor), or random phases drawn from `seed`.
    #[default]
    Multisine,
    /// A linear chirp from f_lo_hz to f_hi_hz over the run.
    Chirp,
    /// Energy pumping toward a target that rises from hanging to `level` of the way to
    /// upright and falls back, twice over the run, plus a quarter-amplitude multisine: the
    /// speeds sweep from zero to large, so friction separates from inertia.
    Swing,
}

/// An excitation run: from hanging, the torque of `signal` with peak `amplitude_nm`.
///
/// In a session or batch run (`{"controller": {"kind": "excitation", ...}}`) the run starts
/// hanging; the torque limit is the smaller of `amplitude_nm` and `loop.u_max`; θ1's range
/// and both speed limits of the envelope apply; θ2's limit about upright does not (the
/// pendulum hangs), as for a swing-up's pumping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExciteSpec {
    /// The signal.
    #[serde(default)]
    pub signal: ExciteSignal,
    /// Peak torque at O (N·m), 0 < amplitude_nm <= 1e4; default 0.5.
    #[serde(default = "default_amplitude")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e4))]
    pub amplitude_nm: f64,
    /// Lowest frequency (Hz), 0.1 <= f_lo_hz < f_hi_hz; default 0.2.
    #[serde(default = "default_f_lo")]
    #[schemars(range(min = 0.1, max = 50.0))]
    pub f_lo_hz: f64,
    /// Highest frequency (Hz), f_lo_hz < f_hi_hz <= 50 and below a quarter of the
    /// sampling rate; default 4.
    #[serde(default = "default_f_hi")]
    #[schemars(range(min = 0.1, max = 50.0))]
    pub f_hi_hz: f64,
    /// Swing: the peak target energy as a fraction of the way from hanging to upright,
    /// 0 < level < 1; default 0.6.
    #[serde(default = "default_level")]
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub level: f64,
    /// Swing: the energy gain k_e of u = k_e (E* − E) ω1 (N·m per J per rad/s),
    /// 0 < k_e <= 1e3; default 2.
    #[serde(default = "default_k_e")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e3))]
    pub k_e: f64,
    /// The multisine's phases: absent, Schroeder's; a seed, uniform random phases from it
    /// (another seed, another signal of the same spectrum). Every run of one spec applies
    /// the same torque for the same motion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The swing's energy law reads the plant's true state (a simulation only) instead of
    /// the EKF estimate; the multisine and the chirp read no state.
    #[serde(default)]
    pub use_true_state: bool,
}

impl Default for ExciteSpec {
    fn default() -> Self {
        Self {
            signal: ExciteSignal::Multisine,
            amplitude_nm: default_amplitude(),
            f_lo_hz: default_f_lo(),
            f_hi_hz: default_f_hi(),
            level: default_level(),
            k_e: default_k_e(),
            seed: None,
            use_true_state: false,
        }
    }
}

fn default_amplitude() -> f64 {
    0.5
}
fn default_f_lo() -> f64 {
    0.2
}
fn default_f_hi() -> f64 {
    4.0
}
fn default_level() -> f64 {
    0.6
}
fn default_k_e() -> f64 {
    2.0
}

impl ExciteSpec {
    /// The highest frequency a loop of period `ts` (s) can excite: a quarter of its rate,
    /// so each period of the top tone has at least four torque samples.
    pub fn max_frequency_hz(ts: f64) -> f64 {
        0.25 / ts
    }
}

impl Validate for ExciteSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        e.range(
            &join(prefix, "amplitude_nm"),
            self.amplitude_nm,
            Bound::Excl(0.0),
            Bound::Incl(1.0e4),
        );
        e.range(
            &join(prefix, "f_lo_hz"),
            self.f_lo_hz,
            Bound::Incl(0.1),
            Bound::Incl(50.0),
        );
        e.range(
            &join(prefix, "f_hi_hz"),
            self.f_hi_hz,
            Bound::Incl(0.1),
            Bound::Incl(50.0),
        );
        if self.f_lo_hz.is_finite() && self.f_hi_hz.is_finite() && self.f_hi_hz <= self.f_lo_hz {
            e.push(join(prefix, "f_hi_hz"), "must be > f_lo_hz");
        }
        e.range(
            &join(prefix, "level"),
            self.level,
            Bound::Excl(0.0),
            Bound::Excl(1.0),
        );
        e.range(
            &join(prefix, "k_e"),
            self.k_e,
            Bound::Excl(0.0),
            Bound::Incl(1.0e3),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_each_rule_names_its_field() {
        assert!(ExciteSpec::default().validate().is_ok());
        let bad = ExciteSpec {
            amplitude_nm: 0.0,
            f_lo_hz: 3.0,
            f_hi_hz: 2.0,
            level: 1.0,
            k_e: f64::NAN,
            ..ExciteSpec::default()
        };
        let err = bad.validate().unwrap_err();
        let fields: Vec<&str> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["amplitude_nm", "f_hi_hz", "level", "k_e"]);
        let s: ExciteSpec = serde_json::from_str(r#"{"signal":"swing","seed":7}"#).unwrap();
        assert_eq!((s.signal, s.seed), (ExciteSignal::Swing, Some(7)));
        let e = serde_json::from_str::<ExciteSpec>(r#"{"signal":"square"}"#).unwrap_err();
        assert!(e.to_string().contains("unknown variant `square`"), "{e}");
    }
}
