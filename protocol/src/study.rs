//! Design studies: a base run swept over axes (geometry, materials, tuning, torque limit,
//! schedule, noise, seed), and what each point needs from a motor (paper §4–6: the torque
//! a choice of lengths and materials requires). `pendulab_control::study` expands and
//! evaluates them; running them in parallel and serving them is the lab's business.

use serde::{Deserialize, Serialize};

use crate::geometry::{LinkSpec, Material, RigSpec, Section};
use crate::validate::{join, Bound, Validate, ValidationErrors};
use crate::{presets, RunConfig, ScheduleRule};

/// The most points (axes product × seeds) one study may expand to.
pub const MAX_POINTS: u64 = 100_000;

/// What an axis varies. Geometry axes act on `rig` when the study has one, else on
/// `params`; material and section axes need a rig whose link is a material link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AxisParam {
    /// Length of link 1 (m).
    L1,
    /// Length of link 2 (m).
    L2,
    /// Mass of link 1 (kg); on a rig, link 1 must be given by mass.
    M1,
    /// Mass of link 2 (kg); on a rig, link 2 must be given by mass.
    M2,
    /// Link 1's material (`materials`).
    Material1,
    /// Link 2's material (`materials`).
    Material2,
    /// Link 1's section (`sections`).
    Section1,
    /// Link 2's section (`sections`).
    Section2,
    /// LQR state weight ρ (eq. 30); LQR, LQG and external controllers.
    Rho,
    /// LQR input weight η (eq. 42).
    Eta,
    /// Torque limit u_max (N·m).
    UMax,
    /// The schedule's dwell time (s).
    DwellS,
    /// The schedule's rule (`rules`).
    Rule,
    /// The schedule's grid step (rad).
    StepRad,
    /// Sensor noise standard deviation on both angles (rad).
    NoiseStd,
    /// Sensor seed (whole numbers).
    Seed,
}

impl AxisParam {
    /// Whether the axis takes numbers (`from`/`to`/`count` or `values`).
    pub fn is_numeric(self) -> bool {
        !matches!(
            self,
            AxisParam::Material1
                | AxisParam::Material2
                | AxisParam::Section1
                | AxisParam::Section2
                | AxisParam::Rule
        )
    }
}

/// One swept dimension: numbers as a linear range (`from`, `to`, `count`) or a list
/// (`values`); materials, sections and rules as lists.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    /// What the axis varies.
    pub param: Option<AxisParam>,
    /// Start of a linear range (inclusive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<f64>,
    /// End of a linear range (inclusive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<f64>,
    /// Points of a linear range (≥ 1; 1 gives `from`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u32>,
    /// An explicit list of numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<Vec<f64>>,
    /// An explicit list of materials (material axes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub materials: Option<Vec<Material>>,
    /// An explicit list of sections (section axes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sections: Option<Vec<Section>>,
    /// An explicit list of schedule rules (rule axis).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rules: Option<Vec<ScheduleRule>>,
}

/// One coordinate of a point along an axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AxisValue {
    /// A number (SI units of the parameter).
    Number(f64),
    /// A material.
    Material(Material),
    /// A section.
    Section(Section),
    /// A schedule rule.
    Rule(ScheduleRule),
}

impl Axis {
    /// The axis's values in order (a range: `from + i (to − from)/(count − 1)`); empty
    /// when the axis is malformed (validation says why).
    pub fn values(&self) -> Vec<AxisValue> {
        if let Some(v) = &self.values {
            return v.iter().map(|x| AxisValue::Number(*x)).collect();
        }
        if let Some(v) = &self.materials {
            return v.iter().map(|x| AxisValue::Material(*x)).collect();
        }
        if let Some(v) = &self.sections {
            return v.iter().map(|x| AxisValue::Section(*x)).collect();
        }
        if let Some(v) = &self.rules {
            return v.iter().map(|x| AxisValue::Rule(*x)).collect();
        }
        match (self.from, self.to, self.count) {
            (Some(a), Some(b), Some(n)) if n >= 1 => (0..n)
                .map(|i| {
                    let x = if n == 1 {
                        a
                    } else {
                        a + (b - a) * f64::from(i) / f64::from(n - 1)
                    };
                    AxisValue::Number(x)
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// How many values the axis has.
    pub fn len(&self) -> u64 {
        if let Some(v) = &self.values {
            v.len() as u64
        } else if let Some(v) = &self.materials {
            v.len() as u64
        } else if let Some(v) = &self.sections {
            v.len() as u64
        } else if let Some(v) = &self.rules {
            v.len() as u64
        } else {
            u64::from(self.count.unwrap_or(0))
        }
    }

    /// True when the axis has no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Searching each point for the smallest torque limit that still succeeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BisectSpec {
    /// Lower end of the bracket (N·m), > 0.
    #[serde(default = "default_lo")]
    pub lo_nm: f64,
    /// Upper end (N·m); a point that fails here has no torque limit (`None`).
    #[serde(default = "default_hi")]
    pub hi_nm: f64,
    /// Stop when the bracket is this narrow (N·m).
    #[serde(default = "default_tol")]
    pub tol_nm: f64,
}

impl Default for BisectSpec {
    fn default() -> Self {
        Self {
            lo_nm: default_lo(),
            hi_nm: default_hi(),
            tol_nm: default_tol(),
        }
    }
}

fn default_lo() -> f64 {
    0.01
}
fn default_hi() -> f64 {
    20.0
}
fn default_tol() -> f64 {
    1e-3
}
fn default_seeds() -> u32 {
    1
}

/// A study request: a base run (a config or a preset), an optional rig, axes, seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyRequest {
    /// A preset name (`table1`, `figure6`) as the base; exclusive with `base`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// A whole run configuration as the base (controller and maneuver included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<RunConfig>,
    /// The rig by materials; when given it replaces the base's parameters (resolved).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig: Option<RigSpec>,
    /// The swept dimensions; the first is the outermost (see [`StudyRequest::point_count`]).
    #[serde(default)]
    pub axes: Vec<Axis>,
    /// Runs per point with seeds base, base + 1, …; the innermost dimension.
    #[serde(default = "default_seeds")]
    pub seeds_per_point: u32,
    /// Also find each point's smallest successful torque limit by bisection.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bisect: Option<BisectSpec>,
    /// The summary's torque: which points are feasible with a motor of this limit (N·m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feasible_at_nm: Option<f64>,
}

impl Default for StudyRequest {
    /// Table 1, no axes, one seed: a single point.
    fn default() -> Self {
        Self {
            preset: None,
            base: None,
            rig: None,
            axes: Vec::new(),
            seeds_per_point: default_seeds(),
            bisect: None,
            feasible_at_nm: None,
        }
    }
}

impl StudyRequest {
    /// The base configuration: the preset's or `base`, Table 1 when neither is given.
    pub fn base_config(&self) -> Option<RunConfig> {
        match (&self.preset, &self.base) {
            (Some(name), None) => presets::by_name(name),
            (None, Some(b)) => Some(b.clone()),
            (None, None) => Some(RunConfig::default()),
            (Some(_), Some(_)) => None,
        }
    }

    /// Points the study expands to: ∏ axis lengths × seeds per point. Order: row-major,
    /// the first axis outermost, then each next axis, seeds innermost.
    pub fn point_count(&self) -> u64 {
        self.axes
            .iter()
            .fold(u64::from(self.seeds_per_point), |n, a| {
                n.saturating_mul(a.len())
            })
    }
}

fn material_link(rig: &Option<RigSpec>, link: u8) -> bool {
    match rig {
        Some(r) => matches!(
            if link == 1 { r.link1 } else { r.link2 },
            LinkSpec::Material(_)
        ),
        None => false,
    }
}

impl Validate for Axis {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        let Some(param) = self.param else {
            e.push(f("param"), "is required");
            return;
        };
        let lists = [
            self.values.is_some(),
            self.materials.is_some(),
            self.sections.is_some(),
            self.rules.is_some(),
        ];
        let range = self.from.is_some() || self.to.is_some() || self.count.is_some();
        let given = lists.iter().filter(|b| **b).count() + usize::from(range);
        if given != 1 {
            e.push(
                prefix.to_string(),
                "must give exactly one of from/to/count, values, materials, sections, rules",
            );
            return;
        }
        let wanted = match param {
            AxisParam::Material1 | AxisParam::Material2 => "materials",
            AxisParam::Section1 | AxisParam::Section2 => "sections",
            AxisParam::Rule => "rules",
            _ => "from/to/count or values",
        };
        let ok = match param {
            AxisParam::Material1 | AxisParam::Material2 => lists[1],
            AxisParam::Section1 | AxisParam::Section2 => lists[2],
            AxisParam::Rule => lists[3],
            _ => lists[0] || range,
        };
        if !ok {
            e.push(
                prefix.to_string(),
                format!("a {param:?} axis takes {wanted}"),
            );
            return;
        }
        if range {
            match (self.from, self.to, self.count) {
                (Some(a), Some(b), Some(n)) => {
                    e.finite(&f("from"), &[a]);
                    e.finite(&f("to"), &[b]);
                    if n == 0 {
                        e.push(f("count"), "must be >= 1");
                    }
                }
                _ => e.push(prefix.to_string(), "a range needs from, to and count"),
            }
        }
        if self.is_empty() && (!range || self.count.is_some_and(|n| n > 0)) {
            e.push(prefix.to_string(), "must have at least one value");
        }
        if let Some(v) = &self.values {
            e.finite(&f("values"), v);
            if param == AxisParam::Seed
                && v.iter()
                    .any(|s| *s < 0.0 || s.fract() != 0.0 || *s > 2f64.powi(53))
            {
                e.push(f("values"), "seeds must be non-negative whole numbers");
            }
        }
        if param == AxisParam::Seed && range {
            e.push(prefix.to_string(), "a seed axis takes values, not a range");
        }
        if let Some(s) = &self.sections {
            for (i, sec) in s.iter().enumerate() {
                sec.validate_into(&format!("{}[{i}]", f("sections")), e);
            }
        }
    }
}

/// The point count's bound, and each axis's rules; each point's own configuration is
/// validated when it is expanded (it names the axis values that broke it).
impl Validate for StudyRequest {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        match (&self.preset, &self.base) {
            (Some(_), Some(_)) => e.push(f("preset"), "give either preset or base, not both"),
            (Some(name), None) if presets::by_name(name).is_none() => e.push(
                f("preset"),
                format!("must be one of {}", presets::NAMES.join(", ")),
            ),
            (None, Some(b)) => b.validate_into(&f("base"), e),
            _ => {}
        }
        if let Some(r) = &self.rig {
            r.validate_into(&f("rig"), e);
        }
        for (i, a) in self.axes.iter().enumerate() {
            let p = format!("{}[{i}]", f("axes"));
            a.validate_into(&p, e);
            let link = match a.param {
                Some(AxisParam::Material1 | AxisParam::Section1) => Some(1),
                Some(AxisParam::Material2 | AxisParam::Section2) => Some(2),
                _ => None,
            };
            if let Some(l) = link {
                if !material_link(&self.rig, l) {
                    e.push(
                        join(&p, "param"),
                        format!("needs a rig whose link{l} is a material link"),
                    );
                }
            }
            let mass_on_material = match a.param {
                Some(AxisParam::M1) => material_link(&self.rig, 1),
                Some(AxisParam::M2) => material_link(&self.rig, 2),
                _ => false,
            };
            if mass_on_material {
                e.push(
                    join(&p, "param"),
                    "a material link's mass follows from its material and section",
                );
            }
        }
        if self.seeds_per_point == 0 || self.seeds_per_point > 1000 {
            e.push(f("seeds_per_point"), "must satisfy 1 <= value <= 1000");
        }
        let n = self.point_count();
        if n > MAX_POINTS {
            e.push(
                f("axes"),
                format!("expand to {n} points; at most {MAX_POINTS} are allowed"),
            );
        }
        if let Some(b) = &self.bisect {
            e.range(
                &f("bisect.lo_nm"),
                b.lo_nm,
                Bound::Excl(0.0),
                Bound::Incl(1.0e4),
            );
            e.range(
                &f("bisect.hi_nm"),
                b.hi_nm,
                Bound::Excl(0.0),
                Bound::Incl(1.0e4),
            );
            e.range(
                &f("bisect.tol_nm"),
                b.tol_nm,
                Bound::Excl(0.0),
                Bound::Incl(1.0e3),
            );
            if b.lo_nm.is_finite() && b.hi_nm.is_finite() && b.hi_nm <= b.lo_nm {
                e.push(f("bisect.hi_nm"), "must be > bisect.lo_nm");
            }
        }
        if let Some(t) = self.feasible_at_nm {
            e.range(
                &f("feasible_at_nm"),
                t,
                Bound::Excl(0.0),
                Bound::Incl(1.0e4),
            );
        }
    }
}

/// What one point needed and did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointMetrics {
    /// Largest |u| applied (N·m).
    pub max_abs_u_nm: f64,
    /// RMS of u (N·m).
    pub rms_u_nm: f64,
    /// Net work the motor did on the pendulum, ∫ u ω1 dt (J).
    pub motor_work_j: f64,
    /// Work the motor moved either way, ∫ |u ω1| dt (J): what its driver must handle.
    pub motor_abs_work_j: f64,
    /// θ1 settling time into the 1° band, held to the end (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settling_time_s: Option<f64>,
    /// Largest |θ2 − π/2| (rad).
    pub max_theta2_dev_rad: f64,
    /// Periods the torque limit clipped.
    pub saturated_steps: u64,
    /// The run faulted (envelope, non-finite).
    pub diverged: bool,
    /// The success rule: no fault, settled for the last second, link 2 within 1° at the end.
    pub success: bool,
    /// Largest condition number of [Γ ΦΓ Φ²Γ Φ³Γ] over the schedule's linearization points.
    pub max_controllability_cond: f64,
    /// Smallest torque limit that still succeeds, by bisection (N·m), when asked and found.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_u_max_nm: Option<f64>,
}

/// One evaluated point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointResult {
    /// Position in the expansion order.
    pub index: u64,
    /// The point's value on each axis, in axis order.
    pub coords: Vec<AxisValue>,
    /// The sensor seed of this run.
    pub seed: u64,
    /// The metrics, or `None` when the point could not be designed (see `error`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<PointMetrics>,
    /// Why the point has no metrics (e.g. uncontrollable at some θ1, invalid geometry).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What the points add up to.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudySummary {
    /// Points evaluated.
    pub points: u64,
    /// Points that succeeded (at their own torque limit, if any).
    pub successes: u64,
    /// Points that could not be designed.
    pub errors: u64,
    /// The torque the feasible set is for (N·m), from the request.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feasible_at_nm: Option<f64>,
    /// Indices feasible at that torque: min u_max ≤ it (with bisection), else a success
    /// whose max |u| ≤ it.
    pub feasible: Vec<u64>,
    /// The successful point needing the least torque (min u_max, else max |u|).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub least_torque_index: Option<u64>,
    /// That torque (N·m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub least_torque_nm: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_parses_counts_and_validates() {
        let r: StudyRequest = serde_json::from_str(
            r#"{"preset":"table1",
                "axes":[{"param":"m2","from":0.2,"to":0.8,"count":4},
                        {"param":"l1","values":[0.2,0.3]},
                        {"param":"rule","rules":["stair","ramp"]}],
                "seeds_per_point":2,"bisect":{"tol_nm":0.01}}"#,
        )
        .unwrap();
        assert_eq!(r.point_count(), 4 * 2 * 2 * 2);
        assert!(r.validate().is_ok(), "{:?}", r.validate());
        let m2 = r.axes[0].values();
        assert_eq!(m2.len(), 4);
        assert_eq!(m2[3], AxisValue::Number(0.8));
        assert!(matches!(m2[1], AxisValue::Number(x) if (x - 0.4).abs() < 1e-15));
        let e = serde_json::from_str::<StudyRequest>(r#"{"axis":[]}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `axis`"), "{e}");
    }

    #[test]
    fn rules_name_the_field() {
        let r = StudyRequest {
            preset: Some("table9".into()),
            axes: vec![
                Axis {
                    param: Some(AxisParam::Material2),
                    materials: Some(vec![Material::Steel]),
                    ..Axis::default()
                },
                Axis {
                    param: Some(AxisParam::Eta),
                    from: Some(1.0),
                    to: Some(2.0),
                    values: Some(vec![1.0, 2.0]),
                    ..Axis::default()
                },
                Axis {
                    param: Some(AxisParam::L1),
                    from: Some(0.1),
                    to: Some(0.5),
                    count: Some(100_000),
                    ..Axis::default()
                },
                Axis {
                    param: Some(AxisParam::L2),
                    values: Some(vec![0.2, 0.3]),
                    ..Axis::default()
                },
            ],
            seeds_per_point: 1,
            ..StudyRequest::default()
        };
        let err = r.validate().unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(
            fields,
            ["preset", "axes[0].param", "axes[1]", "axes"],
            "{err}"
        );
        assert!(err.errors[3].message.contains("at most 100000"));
    }
}
