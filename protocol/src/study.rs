//! Design studies: a base run swept over axes (geometry, materials, tuning, torque limit,
//! schedule, noise, seed), and what each point needs from a motor (paper §4–6: the torque
//! a choice of lengths and materials requires). `pendulab_control::study` expands and
//! evaluates them; running them in parallel and serving them is the lab's business.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::geometry::{LinkSpec, Material, RigSpec, Section};
use crate::validate::{join, Bound, Validate, ValidationErrors};
use crate::{presets, RunConfig, ScheduleRule};

/// The most points (axes product × seeds) one study may expand to.
pub const MAX_POINTS: u64 = 100_000;

/// What an axis varies. Geometry axes act on `rig` when the study has one, else on
/// `params`; material and section axes need a rig whose link is a material link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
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
    /// Viscous damping at the motor joint d1 (N·m·s/rad): the rig's, so the design model
    /// and the simulated truth alike (on a rig, its `d1`).
    D1,
    /// Viscous damping at the passive joint d2 (N·m·s/rad), as `d1`.
    D2,
    /// Coulomb friction at the motor joint cf1 (N·m), design model and truth alike.
    Cf1,
    /// Coulomb friction at the passive joint cf2 (N·m), design model and truth alike.
    Cf2,
    /// Rotor inertia ir (kg·m²), design model and truth alike.
    Ir,
    /// Gear ratio gr, design model and truth alike.
    Gr,
    /// The simulated truth's m1 only (kg): the controller keeps its design model.
    PlantM1,
    /// The truth's m2 only (kg).
    PlantM2,
    /// The truth's l1 only (m).
    PlantL1,
    /// The truth's l2 only (m).
    PlantL2,
    /// The truth's d1 only (N·m·s/rad; may be negative, as the benchmark's).
    PlantD1,
    /// The truth's d2 only (N·m·s/rad; may be negative).
    PlantD2,
    /// The truth's cf1 only (N·m).
    PlantCf1,
    /// The truth's cf2 only (N·m).
    PlantCf2,
    /// The truth's rotor inertia only (kg·m²).
    PlantIr,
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
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
    /// A RealAIGym board instead of a design study: one point per run of the board, and
    /// the board's table in the summary. Exclusive with preset, base, rig, axes, bisect.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub benchmark: Option<crate::benchmark::BenchmarkRequest>,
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
            benchmark: None,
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
        if let Some(b) = &self.benchmark {
            return crate::benchmark::board_runs(&b.board).unwrap_or(0);
        }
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
        if let Some(b) = &self.benchmark {
            b.validate_into(&f("benchmark"), e);
            let others = [
                ("preset", self.preset.is_some()),
                ("base", self.base.is_some()),
                ("rig", self.rig.is_some()),
                ("axes", !self.axes.is_empty()),
                ("bisect", self.bisect.is_some()),
                ("seeds_per_point", self.seeds_per_point != 1),
            ];
            for (name, given) in others {
                if given {
                    e.push(
                        f(name),
                        "must be left out of a benchmark (the board says it)",
                    );
                }
            }
            return;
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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

/// The metric columns, in the one order every table of points uses (the store's columns,
/// CSV, the CLI's plots): [`PointMetrics::to_row`] and [`PointMetrics::from_row`].
/// Booleans are 0/1, counts whole numbers; `None` is an empty cell / SQL NULL.
pub const METRIC_COLUMNS: [&str; 11] = [
    "max_abs_u_nm",
    "rms_u_nm",
    "motor_work_j",
    "motor_abs_work_j",
    "settling_time_s",
    "max_theta2_dev_rad",
    "saturated_steps",
    "diverged",
    "success",
    "max_controllability_cond",
    "min_u_max_nm",
];

impl PointMetrics {
    /// The metrics as numbers in [`METRIC_COLUMNS`] order (exact: every value is an f64,
    /// counts below 2⁵³).
    pub fn to_row(&self) -> [Option<f64>; 11] {
        let b = |x: bool| Some(if x { 1.0 } else { 0.0 });
        [
            Some(self.max_abs_u_nm),
            Some(self.rms_u_nm),
            Some(self.motor_work_j),
            Some(self.motor_abs_work_j),
            self.settling_time_s,
            Some(self.max_theta2_dev_rad),
            Some(self.saturated_steps as f64),
            b(self.diverged),
            b(self.success),
            Some(self.max_controllability_cond),
            self.min_u_max_nm,
        ]
    }

    /// The metrics back from a row in [`METRIC_COLUMNS`] order (missing numbers read 0).
    pub fn from_row(r: &[Option<f64>; 11]) -> PointMetrics {
        let n = |i: usize| r[i].unwrap_or(0.0);
        PointMetrics {
            max_abs_u_nm: n(0),
            rms_u_nm: n(1),
            motor_work_j: n(2),
            motor_abs_work_j: n(3),
            settling_time_s: r[4],
            max_theta2_dev_rad: n(5),
            saturated_steps: n(6).max(0.0) as u64,
            diverged: n(7) != 0.0,
            success: n(8) != 0.0,
            max_controllability_cond: n(9),
            min_u_max_nm: r[10],
        }
    }
}

impl AxisParam {
    /// The wire name (`m2`, `dwell_s`, …): an axis's CSV column.
    pub fn name(self) -> &'static str {
        match self {
            AxisParam::L1 => "l1",
            AxisParam::L2 => "l2",
            AxisParam::M1 => "m1",
            AxisParam::M2 => "m2",
            AxisParam::Material1 => "material1",
            AxisParam::Material2 => "material2",
            AxisParam::Section1 => "section1",
            AxisParam::Section2 => "section2",
            AxisParam::Rho => "rho",
            AxisParam::Eta => "eta",
            AxisParam::UMax => "u_max",
            AxisParam::DwellS => "dwell_s",
            AxisParam::Rule => "rule",
            AxisParam::StepRad => "step_rad",
            AxisParam::NoiseStd => "noise_std",
            AxisParam::Seed => "seed",
            AxisParam::D1 => "d1",
            AxisParam::D2 => "d2",
            AxisParam::Cf1 => "cf1",
            AxisParam::Cf2 => "cf2",
            AxisParam::Ir => "ir",
            AxisParam::Gr => "gr",
            AxisParam::PlantM1 => "plant_m1",
            AxisParam::PlantM2 => "plant_m2",
            AxisParam::PlantL1 => "plant_l1",
            AxisParam::PlantL2 => "plant_l2",
            AxisParam::PlantD1 => "plant_d1",
            AxisParam::PlantD2 => "plant_d2",
            AxisParam::PlantCf1 => "plant_cf1",
            AxisParam::PlantCf2 => "plant_cf2",
            AxisParam::PlantIr => "plant_ir",
        }
    }

    /// The parameter a truth-only axis sets (`plant_m2` → `m2`); `None` for the others.
    pub fn plant_param(self) -> Option<&'static str> {
        self.name().strip_prefix("plant_")
    }

    /// The parameter a rig axis sets in the design model and the truth alike (`cf1`).
    pub fn rig_param(self) -> Option<&'static str> {
        match self {
            AxisParam::D1
            | AxisParam::D2
            | AxisParam::Cf1
            | AxisParam::Cf2
            | AxisParam::Ir
            | AxisParam::Gr => Some(self.name()),
            _ => None,
        }
    }
}

impl AxisValue {
    /// The value as one CSV cell without commas: a number in its shortest exact form, a
    /// material's or rule's wire name, a section as `shape:dims` (`round_tube:0.02:0.001`).
    pub fn cell(&self) -> String {
        match self {
            AxisValue::Number(x) => format!("{x}"),
            AxisValue::Material(m) => m.name().to_string(),
            AxisValue::Rule(r) => match r {
                ScheduleRule::Stair => "stair",
                ScheduleRule::Ramp => "ramp",
                ScheduleRule::Settle => "settle",
            }
            .to_string(),
            AxisValue::Section(Section::SolidRod { diameter_m }) => {
                format!("solid_rod:{diameter_m}")
            }
            AxisValue::Section(Section::RoundTube {
                outer_diameter_m,
                wall_m,
            }) => format!("round_tube:{outer_diameter_m}:{wall_m}"),
            AxisValue::Section(Section::RectangularBar { width_m, height_m }) => {
                format!("rectangular_bar:{width_m}:{height_m}")
            }
        }
    }

    /// The number, for numeric axes.
    pub fn number(&self) -> Option<f64> {
        match self {
            AxisValue::Number(x) => Some(*x),
            _ => None,
        }
    }
}

/// The CSV header of a study's points: `index`, one column per axis (its name), `seed`,
/// the [`METRIC_COLUMNS`], `error`.
pub fn csv_header(req: &StudyRequest) -> String {
    let mut h = vec!["index".to_string()];
    for a in &req.axes {
        h.push(a.param.map_or("axis", AxisParam::name).to_string());
    }
    h.push("seed".into());
    h.extend(METRIC_COLUMNS.iter().map(|c| c.to_string()));
    h.push("error".into());
    let mut s = h.join(",");
    s.push('\n');
    s
}

/// One point as a CSV row under [`csv_header`] (numbers in their shortest exact form; the
/// error quoted, its quotes doubled).
pub fn csv_row(r: &PointResult) -> String {
    let mut cells: Vec<String> = vec![r.index.to_string()];
    cells.extend(r.coords.iter().map(AxisValue::cell));
    cells.push(r.seed.to_string());
    match &r.metrics {
        Some(m) => cells.extend(
            m.to_row()
                .iter()
                .map(|v| v.map_or(String::new(), |x| format!("{x}"))),
        ),
        None => cells.extend(std::iter::repeat_n(String::new(), METRIC_COLUMNS.len())),
    }
    cells.push(match &r.error {
        Some(e) => format!("\"{}\"", e.replace('"', "\"\"").replace(['\n', '\r'], " ")),
        None => String::new(),
    });
    let mut s = cells.join(",");
    s.push('\n');
    s
}

/// One evaluated point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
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
    /// The paper's trade-offs (§4), each judged by this study's own numbers where its axes
    /// allow (an m2, l1 or l2 axis).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tradeoffs: Vec<TradeOff>,
    /// A benchmark's table, from its runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub benchmark: Option<crate::benchmark::BenchmarkTable>,
}

/// How a study's numbers bear on one of the paper's claims.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Every comparable pair of neighbouring points moves the way the claim says.
    Confirmed,
    /// At least one comparable pair moves against it (see `evidence`).
    Refuted,
    /// No comparable pair (too few points with a needed torque on the axis).
    Inconclusive,
}

/// One of the paper's trade-offs, checked along one axis: for each line of points that
/// differ only in that axis (same other coordinates, same seed), neighbours are compared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TradeOff {
    /// The claim, as the paper states it.
    pub claim: String,
    /// The axis it is judged on (its index in `axes`).
    pub axis: usize,
    /// The quantity compared: `needed_torque_nm` or `max_controllability_cond`.
    pub quantity: String,
    /// Neighbouring pairs that move the way the claim says.
    pub agree: u64,
    /// Neighbouring pairs that move against it.
    pub disagree: u64,
    /// The verdict from those counts.
    pub verdict: Verdict,
    /// The numbers: the quantity's mean at the axis's first and last value, and the
    /// worst counter-example when there is one.
    pub evidence: String,
}

/// Where a study is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StudyState {
    /// Waiting for the running study to end.
    Queued,
    /// Its points are being evaluated.
    Running,
    /// Every point was evaluated; the summary is in.
    Done,
    /// Cancelled (by its owner or an admin, or by a server shutdown): its finished points
    /// are kept and summarized.
    Cancelled,
    /// It could not run (the reason is in `error`).
    Failed,
}

impl StudyState {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            StudyState::Queued => "queued",
            StudyState::Running => "running",
            StudyState::Done => "done",
            StudyState::Cancelled => "cancelled",
            StudyState::Failed => "failed",
        }
    }

    /// Parses the wire name.
    pub fn parse(s: &str) -> Option<StudyState> {
        [
            StudyState::Queued,
            StudyState::Running,
            StudyState::Done,
            StudyState::Cancelled,
            StudyState::Failed,
        ]
        .into_iter()
        .find(|x| x.as_str() == s)
    }

    /// Whether the study will not change any more.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            StudyState::Done | StudyState::Cancelled | StudyState::Failed
        )
    }
}

/// How far a study is: the body of `GET /api/v1/studies/{id}`'s `progress`, and the message
/// published on zenoh `pendulab/<node>/studies/<id>/progress` and the study's WebSocket.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StudyProgress {
    /// Schema version.
    pub v: u32,
    /// The study.
    pub id: String,
    /// Its state.
    pub state: StudyState,
    /// Points evaluated (and stored).
    pub done: u64,
    /// Points in all.
    pub total: u64,
    /// Points per second since the study started running (0 before).
    pub points_per_s: f64,
    /// Seconds left at that rate, when running and the rate is known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eta_s: Option<f64>,
}

/// A study as the server knows it: `POST /api/v1/studies` (202), `GET …/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StudyInfo {
    /// Schema version.
    pub v: u32,
    /// Its id.
    pub id: String,
    /// Who created it (a token name); they or an admin may cancel it.
    pub owner: String,
    /// When it was accepted (Unix ms).
    pub created_at_ms: i64,
    /// When its first point started (Unix ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_at_ms: Option<i64>,
    /// When it ended (Unix ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_at_ms: Option<i64>,
    /// Progress: state, done/total, points/s, ETA.
    pub progress: StudyProgress,
    /// The request as accepted.
    pub request: StudyRequest,
    /// What the stored points add up to, once it is done or cancelled.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub summary: Option<StudySummary>,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// `GET /api/v1/studies`: one page, newest first (without the requests' and summaries'
/// bodies: `GET …/{id}` has them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StudyList {
    /// The studies on this page, newest first.
    pub studies: Vec<StudyBrief>,
    /// Studies in all.
    pub total: u64,
    /// Page size asked for.
    pub limit: u64,
    /// Studies skipped before this page.
    pub offset: u64,
}

/// One line of the study list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StudyBrief {
    /// Its id.
    pub id: String,
    /// Who created it.
    pub owner: String,
    /// When it was accepted (Unix ms).
    pub created_at_ms: i64,
    /// Its progress.
    pub progress: StudyProgress,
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
