//! The pendulum's physical parameters (paper, Fig. 2 and Table 1).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};

/// Physical parameters of the two-link rotary inverted pendulum, SI units.
///
/// Link 1 (motor at joint O) and link 2 (passive joint A at the tip of link 1). Without
/// explicit inertias both links are uniform rods: `I_O1 = m1 l1²/3`, `I_G2 = m2 l2²/12`,
/// which turns the paper's eqs. (1)–(5) into eqs. (8) and (10).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PendulumParams {
    /// Mass of link 1 (kg), 0 < m1 <= 1000.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1000.0))]
    pub m1: f64,
    /// Mass of link 2 (kg), 0 < m2 <= 1000.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1000.0))]
    pub m2: f64,
    /// Length of link 1, O to A (m), 0 < l1 <= 100.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 100.0))]
    pub l1: f64,
    /// Length of link 2 (m), 0 < l2 <= 100; its centre of mass sits at l2/2.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 100.0))]
    pub l2: f64,
    /// Viscous damping at joint O (N·m·s), 0 <= d1 <= 1000.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub d1: f64,
    /// Viscous damping at joint A, on the relative speed ω2 − ω1 (N·m·s), 0 <= d2 <= 1000.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub d2: f64,
    /// Gravitational acceleration along −y (m/s²), 0 < g <= 100.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 100.0))]
    #[serde(default = "default_g")]
    pub g: f64,
    /// Inertia of link 1 about O (kg·m²), 0 < i_o1 <= 1e6; `None` means a uniform rod, m1 l1²/3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e6))]
    pub i_o1: Option<f64>,
    /// Inertia of link 2 about its centre of mass (kg·m²), 0 < i_g2 <= 1e6; `None` means a uniform rod, m2 l2²/12.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e6))]
    pub i_g2: Option<f64>,
}

fn default_g() -> f64 {
    9.81
}

impl Default for PendulumParams {
    /// The paper's Table 1.
    fn default() -> Self {
        Self {
            m1: 0.3,
            m2: 0.5,
            l1: 0.3,
            l2: 0.3,
            d1: 0.01,
            d2: 0.01,
            g: 9.81,
            i_o1: None,
            i_g2: None,
        }
    }
}

impl PendulumParams {
    /// Inertia of link 1 about O: the explicit value or the uniform rod's m1 l1²/3.
    pub fn inertia_o1(&self) -> f64 {
        self.i_o1.unwrap_or(self.m1 * self.l1 * self.l1 / 3.0)
    }

    /// Inertia of link 2 about its centre of mass: explicit or the uniform rod's m2 l2²/12.
    pub fn inertia_g2(&self) -> f64 {
        self.i_g2.unwrap_or(self.m2 * self.l2 * self.l2 / 12.0)
    }

    /// Sets one parameter by name (the CLI's `--set`); errors name the field and the rule.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), String> {
        match name {
            "m1" => self.m1 = value,
            "m2" => self.m2 = value,
            "l1" => self.l1 = value,
            "l2" => self.l2 = value,
            "d1" => self.d1 = value,
            "d2" => self.d2 = value,
            "g" => self.g = value,
            "i_o1" => self.i_o1 = Some(value),
            "i_g2" => self.i_g2 = Some(value),
            _ => return Err(format!("unknown parameter '{name}'")),
        }
        Ok(())
    }
}

/// Bounds a bench-top lab can build: no massless or kilometre-long links.
impl Validate for PendulumParams {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        e.range(&f("m1"), self.m1, Bound::Excl(0.0), Bound::Incl(1000.0));
        e.range(&f("m2"), self.m2, Bound::Excl(0.0), Bound::Incl(1000.0));
        e.range(&f("l1"), self.l1, Bound::Excl(0.0), Bound::Incl(100.0));
        e.range(&f("l2"), self.l2, Bound::Excl(0.0), Bound::Incl(100.0));
        e.range(&f("d1"), self.d1, Bound::Incl(0.0), Bound::Incl(1000.0));
        e.range(&f("d2"), self.d2, Bound::Incl(0.0), Bound::Incl(1000.0));
        e.range(&f("g"), self.g, Bound::Excl(0.0), Bound::Incl(100.0));
        if let Some(i) = self.i_o1 {
            e.range(&f("i_o1"), i, Bound::Excl(0.0), Bound::Incl(1.0e6));
        }
        if let Some(i) = self.i_g2 {
            e.range(&f("i_g2"), i, Bound::Excl(0.0), Bound::Incl(1.0e6));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table1_and_valid() {
        let p = PendulumParams::default();
        assert_eq!(
            (p.m1, p.m2, p.l1, p.l2, p.d1, p.d2),
            (0.3, 0.5, 0.3, 0.3, 0.01, 0.01)
        );
        assert!(p.validate().is_ok());
        assert!((p.inertia_o1() - 0.009).abs() < 1e-15);
        assert!((p.inertia_g2() - 0.00375).abs() < 1e-15);
    }

    #[test]
    fn bad_values_are_named() {
        let p = PendulumParams {
            m1: -1.0,
            l2: f64::INFINITY,
            ..Default::default()
        };
        let err = p.validate().unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["m1", "l2"]);
        let mut e = ValidationErrors::new();
        p.validate_into("params", &mut e);
        assert_eq!(e.errors[0].field, "params.m1");
    }

    #[test]
    fn unknown_fields_are_rejected_and_g_defaults() {
        let ok: PendulumParams =
            serde_json::from_str(r#"{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01}"#)
                .unwrap();
        assert_eq!(ok.g, 9.81);
        let bad = serde_json::from_str::<PendulumParams>(
            r#"{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01,"mass":1}"#,
        );
        assert!(bad
            .unwrap_err()
            .to_string()
            .contains("unknown field `mass`"));
    }
}
