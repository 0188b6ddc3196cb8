//! The pendulum's physical parameters (paper, Fig. 2 and Table 1).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};

/// Physical parameters of the two-link rotary inverted pendulum, SI units.
///
/// Link 1 (motor at joint O) and link 2 (passive joint A at the tip of link 1). Without
/// explicit inertias both links are uniform rods: `I_O1 = m1 l1²/3`, `I_G2 = m2 l2²/12`,
/// which turns the paper's eqs. (1)–(5) into eqs. (8) and (10).
///
/// The general model adds, each off by default (the paper's ideal pendulum): centres of
/// mass apart from the middle of the links (`r1`, `r2`), Coulomb friction per joint
/// (`cf1`, `cf2`, smoothed by `cf_k`) and the rotor inertia of the motors seen through
/// their gear ratio (`ir`, `gr`). The inertias keep their uniform-rod defaults whatever
/// `r1` and `r2` say: a link that is not a uniform rod names its `i_o1`, `i_g2` too.
///
/// As the design model (`params`), damping and friction are ≥ 0; the truth a simulation
/// integrates ([`PlantParams`]) may have them negative, as robustness benchmarks do.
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
    /// Viscous damping at joint O (N·m·s), 0 <= d1 <= 1000 (a plant's: −1000 <= d1 <= 1000).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub d1: f64,
    /// Viscous damping at joint A, on the relative speed ω2 − ω1 (N·m·s), 0 <= d2 <= 1000
    /// (a plant's: −1000 <= d2 <= 1000).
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
    /// Distance from O to link 1's centre of mass along the link (m), −100 <= r1 <= 100
    /// (negative: behind O, a counterweight); `None` means l1/2. Only gravity reads it
    /// (the inertia about O is `i_o1`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = -100.0, max = 100.0))]
    pub r1: Option<f64>,
    /// Distance from A to link 2's centre of mass along the link (m), −100 <= r2 <= 100;
    /// `None` means l2/2. Gravity, the coupling m2 l1 r2 and M22 = I_G2 + m2 r2² read it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = -100.0, max = 100.0))]
    pub r2: Option<f64>,
    /// Coulomb friction at O (N·m), the torque cf1·atan(cf_k·ω1) against ω1; 0 <= cf1 <= 1000
    /// (a plant's: −1000 <= cf1 <= 1000). Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0.0, max = 1000.0), extend("default" = 0.0))]
    pub cf1: f64,
    /// Coulomb friction at A on the relative speed (N·m), cf2·atan(cf_k·(ω2 − ω1)), as d2;
    /// 0 <= cf2 <= 1000 (a plant's: −1000 <= cf2 <= 1000). Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0.0, max = 1000.0), extend("default" = 0.0))]
    pub cf2: f64,
    /// Sharpness of the Coulomb friction's smooth sign atan(cf_k·q̇) (s/rad),
    /// 0 < cf_k <= 1e6; default 100, RealAIGym's.
    #[serde(default = "default_cf_k", skip_serializing_if = "is_default_cf_k")]
    #[schemars(extend("exclusiveMinimum" = 0.0, "default" = DEFAULT_CF_K))]
    #[schemars(range(max = 1.0e6))]
    pub cf_k: f64,
    /// Rotor inertia of each motor (kg·m²), 0 <= ir <= 1000; default 0. Two equal motors, as
    /// on RealAIGym's rig: the one driving O, and the one at A riding on link 1 (the passive
    /// joint's, unpowered), both behind a gearbox of ratio `gr`.
    #[serde(default, skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0.0, max = 1000.0), extend("default" = 0.0))]
    pub ir: f64,
    /// Gear ratio of the motors (rotor turns per joint turn), 0 < gr <= 1e4; default 1.
    /// Only the rotor inertia reads it.
    #[serde(default = "default_gr", skip_serializing_if = "is_default_gr")]
    #[schemars(extend("exclusiveMinimum" = 0.0, "default" = 1.0))]
    #[schemars(range(max = 1.0e4))]
    pub gr: f64,
}

fn default_g() -> f64 {
    9.81
}

/// RealAIGym's atan(100 q̇) (`model/plant.py`).
const DEFAULT_CF_K: f64 = 100.0;

fn default_cf_k() -> f64 {
    DEFAULT_CF_K
}

fn default_gr() -> f64 {
    1.0
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_default_cf_k(v: &f64) -> bool {
    *v == DEFAULT_CF_K
}

fn is_default_gr(v: &f64) -> bool {
    *v == 1.0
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
            r1: None,
            r2: None,
            cf1: 0.0,
            cf2: 0.0,
            cf_k: DEFAULT_CF_K,
            ir: 0.0,
            gr: 1.0,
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

    /// Distance from O to link 1's centre of mass: `r1`, or l1/2.
    pub fn com1(&self) -> f64 {
        self.r1.unwrap_or(0.5 * self.l1)
    }

    /// Distance from A to link 2's centre of mass: `r2`, or l2/2.
    pub fn com2(&self) -> f64 {
        self.r2.unwrap_or(0.5 * self.l2)
    }

    /// The names [`PendulumParams::set`] knows, in the struct's order.
    pub const NAMES: [&'static str; 16] = [
        "m1", "m2", "l1", "l2", "d1", "d2", "g", "i_o1", "i_g2", "r1", "r2", "cf1", "cf2", "cf_k",
        "ir", "gr",
    ];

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
            "r1" => self.r1 = Some(value),
            "r2" => self.r2 = Some(value),
            "cf1" => self.cf1 = value,
            "cf2" => self.cf2 = value,
            "cf_k" => self.cf_k = value,
            "ir" => self.ir = value,
            "gr" => self.gr = value,
            _ => return Err(format!("unknown parameter '{name}'")),
        }
        Ok(())
    }
}

/// Which side of a run a parameter set is on: the rules differ only in the sign of the
/// dissipation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    /// The model the controller and the estimator are designed on: d, cf ≥ 0.
    Design,
    /// The truth a simulation integrates: d, cf may be negative (energy fed in), as the
    /// robustness benchmarks perturb them (RealAIGym: b ∈ [−0.1, 0.1], cf ∈ [−0.2, 0.2]).
    Plant,
}

impl PendulumParams {
    fn validate_side(&self, prefix: &str, e: &mut ValidationErrors, side: Side) {
        let f = |n: &str| join(prefix, n);
        let dissipation_lo = match side {
            Side::Design => Bound::Incl(0.0),
            Side::Plant => Bound::Incl(-1000.0),
        };
        e.range(&f("m1"), self.m1, Bound::Excl(0.0), Bound::Incl(1000.0));
        e.range(&f("m2"), self.m2, Bound::Excl(0.0), Bound::Incl(1000.0));
        e.range(&f("l1"), self.l1, Bound::Excl(0.0), Bound::Incl(100.0));
        e.range(&f("l2"), self.l2, Bound::Excl(0.0), Bound::Incl(100.0));
        e.range(&f("d1"), self.d1, dissipation_lo, Bound::Incl(1000.0));
        e.range(&f("d2"), self.d2, dissipation_lo, Bound::Incl(1000.0));
        e.range(&f("g"), self.g, Bound::Excl(0.0), Bound::Incl(100.0));
        if let Some(i) = self.i_o1 {
            e.range(&f("i_o1"), i, Bound::Excl(0.0), Bound::Incl(1.0e6));
        }
        if let Some(i) = self.i_g2 {
            e.range(&f("i_g2"), i, Bound::Excl(0.0), Bound::Incl(1.0e6));
        }
        for (name, r) in [("r1", self.r1), ("r2", self.r2)] {
            if let Some(r) = r {
                e.range(&f(name), r, Bound::Incl(-100.0), Bound::Incl(100.0));
            }
        }
        e.range(&f("cf1"), self.cf1, dissipation_lo, Bound::Incl(1000.0));
        e.range(&f("cf2"), self.cf2, dissipation_lo, Bound::Incl(1000.0));
        e.range(&f("cf_k"), self.cf_k, Bound::Excl(0.0), Bound::Incl(1.0e6));
        e.range(&f("ir"), self.ir, Bound::Incl(0.0), Bound::Incl(1000.0));
        e.range(&f("gr"), self.gr, Bound::Excl(0.0), Bound::Incl(1.0e4));
    }
}

/// Bounds a bench-top lab can build: no massless or kilometre-long links.
impl Validate for PendulumParams {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        self.validate_side(prefix, e, Side::Design);
    }
}

/// The truth a simulation integrates when it is not the design model: a run's `plant`
/// block beside its `params`. The same fields and rules as [`PendulumParams`], except that
/// damping and friction may be negative (−1000 <= d1, d2, cf1, cf2 <= 1000).
///
/// On the wire it is a parameter object like `params`; a whole one, not a patch of them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PlantParams(pub PendulumParams);

impl From<PendulumParams> for PlantParams {
    fn from(p: PendulumParams) -> Self {
        Self(p)
    }
}

impl Validate for PlantParams {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        self.0.validate_side(prefix, e, Side::Plant);
    }
}

/// [`PendulumParams`]' schema with the plant's wider dissipation bounds.
impl JsonSchema for PlantParams {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "PlantParams".into()
    }

    fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let mut schema = PendulumParams::json_schema(generator);
        schema.insert(
            "description".into(),
            "The truth a simulation integrates, apart from the design's `params`: the same \
             fields, with damping and friction allowed negative (-1000 <= d1, d2, cf1, cf2 \
             <= 1000)."
                .into(),
        );
        for name in ["d1", "d2", "cf1", "cf2"] {
            if let Some(prop) = schema
                .pointer_mut(&format!("/properties/{name}"))
                .and_then(serde_json::Value::as_object_mut)
            {
                prop.insert("minimum".into(), (-1000.0).into());
            }
        }
        schema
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
    fn the_general_terms_default_off_and_leave_the_wire_form_as_it_was() {
        let p = PendulumParams::default();
        assert_eq!(
            (p.r1, p.r2, p.cf1, p.cf2, p.ir),
            (None, None, 0.0, 0.0, 0.0)
        );
        assert_eq!((p.cf_k, p.gr), (100.0, 1.0));
        assert_eq!((p.com1(), p.com2()), (0.15, 0.15));
        // Exactly the keys (and numbers) a document had before the general terms.
        assert_eq!(
            serde_json::to_string(&p).unwrap(),
            r#"{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01,"g":9.81}"#
        );
        let general = PendulumParams {
            r1: Some(0.3),
            r2: Some(0.18),
            cf1: 0.093,
            cf2: 0.078,
            cf_k: 50.0,
            ir: 7.66e-5,
            gr: 6.0,
            ..p
        };
        let text = serde_json::to_string(&general).unwrap();
        assert!(
            text.ends_with(
                r#""r1":0.3,"r2":0.18,"cf1":0.093,"cf2":0.078,"cf_k":50.0,"ir":0.0000766,"gr":6.0}"#
            ),
            "{text}"
        );
        assert_eq!(
            serde_json::from_str::<PendulumParams>(&text).unwrap(),
            general
        );
        assert!(general.validate().is_ok());
        for name in PendulumParams::NAMES {
            let mut q = p;
            q.set(name, 0.25).unwrap();
            assert_ne!(q, p, "{name} is settable");
        }
        let mut q = p;
        assert!(q.set("b1", 1.0).is_err());
    }

    #[test]
    fn general_terms_are_validated_by_name_and_rule() {
        let p = PendulumParams {
            r1: Some(-101.0),
            r2: Some(f64::NAN),
            cf1: -0.1,
            cf2: 1001.0,
            cf_k: 0.0,
            ir: -1e-6,
            gr: 0.0,
            ..Default::default()
        };
        let err = p.validate().unwrap_err();
        let got: Vec<_> = err
            .errors
            .iter()
            .map(|e| (e.field.as_str(), e.message.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("r1", "must satisfy -100 <= value <= 100"),
                ("r2", "must be a finite number"),
                ("cf1", "must satisfy 0 <= value <= 1000"),
                ("cf2", "must satisfy 0 <= value <= 1000"),
                ("cf_k", "must satisfy 0 < value <= 1000000"),
                ("ir", "must satisfy 0 <= value <= 1000"),
                ("gr", "must satisfy 0 < value <= 10000"),
            ]
        );
    }

    #[test]
    fn only_a_plant_may_feed_energy_in() {
        // RealAIGym's robustness extremes: b = −0.1, cf = −0.2.
        let negative = PendulumParams {
            d1: -0.1,
            d2: -0.1,
            cf1: -0.2,
            cf2: -0.2,
            ..Default::default()
        };
        let design = negative.validate().unwrap_err();
        let fields: Vec<_> = design.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["d1", "d2", "cf1", "cf2"]);
        assert_eq!(design.errors[0].message, "must satisfy 0 <= value <= 1000");
        assert!(PlantParams(negative).validate().is_ok());
        // Beyond the plant's own bound, and every other rule, still refused, with its prefix.
        let mut e = ValidationErrors::new();
        PlantParams(PendulumParams {
            d1: -1000.5,
            m2: 0.0,
            ..negative
        })
        .validate_into("plant", &mut e);
        let got: Vec<_> = e
            .errors
            .iter()
            .map(|e| (e.field.as_str(), e.message.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("plant.m2", "must satisfy 0 < value <= 1000"),
                ("plant.d1", "must satisfy -1000 <= value <= 1000"),
            ]
        );
        // The wire form is the parameter object itself.
        let text = serde_json::to_string(&PlantParams(negative)).unwrap();
        assert_eq!(text, serde_json::to_string(&negative).unwrap());
    }

    #[test]
    fn the_plant_schema_widens_only_the_dissipation() {
        let design = serde_json::to_value(schemars::schema_for!(PendulumParams)).unwrap();
        let plant = serde_json::to_value(schemars::schema_for!(PlantParams)).unwrap();
        for name in ["d1", "d2", "cf1", "cf2"] {
            assert_eq!(design["properties"][name]["minimum"], 0.0, "{name}");
            assert_eq!(plant["properties"][name]["minimum"], -1000.0, "{name}");
            assert_eq!(plant["properties"][name]["maximum"], 1000.0, "{name}");
        }
        let props = design["properties"].as_object().unwrap();
        assert_eq!(props.len(), PendulumParams::NAMES.len());
        for (name, schema) in props {
            if !["d1", "d2", "cf1", "cf2"].contains(&name.as_str()) {
                assert_eq!(&plant["properties"][name], schema, "{name}");
            }
        }
        assert_eq!(plant["required"], design["required"]);
        assert_eq!(plant["additionalProperties"], false);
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
