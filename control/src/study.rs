//! Design studies: expand a [`StudyRequest`] into runs and measure what each needs from a
//! motor (the paper's headline use, §4–6). Pure and sequential; the lab runs points in
//! parallel by calling [`evaluate`] per point (each is independent and deterministic).
//!
//! Order: row-major over the axes as listed (the first outermost), seeds innermost; the
//! point's index is its position in that order.
//!
//! The success rule ([`succeeded`]): the run reached the end without a fault (link 2
//! inside the safety envelope, every number finite), θ1 settled into the 1° band around
//! its final value at least 1 s before the end and stayed there, and link 2 ends within
//! 1° of upright (angles wrapped: a full turn is the same pose). A torque limit clips u (a motor cannot give more): clipping is allowed,
//! what it does to the run is judged by the rule.
//!
//! Motor work: u is held over each period (zero-order hold, eq. 20), so the work of
//! period k is exactly u_k (θ1_{k+1} − θ1_k); ∫ u ω1 dt is their sum and ∫ |u ω1| dt the
//! sum of their magnitudes (ω1 keeps its sign within a 1 ms period except at reversals).
//! The energy balance E_end − E_0 = ∫ u ω1 dt − ∫ P_d dt is tested below.

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use pendulab_protocol::geometry::{LinkSpec, RigSpec};
use pendulab_protocol::study::{
    AxisParam, AxisValue, BisectSpec, PointMetrics, PointResult, StudyRequest, StudySummary,
    TradeOff, Verdict,
};
use pendulab_protocol::{PendulumParams, RunConfig, RunSummary, Validate, ValidationErrors};

use crate::benchmark::as_study;
use crate::benchmark::robust::RunSpec;
use crate::benchmark::runner::{run_config, BoardRunner};
use crate::closed_loop::{simulate, SETTLING_BAND_RAD};
use crate::inertia::resolve;
use crate::linear::{controllability, controllability_rank, linearize};
use crate::schedule::grid;
use crate::{ControlError, Model};

/// One expanded point: where it sits and the run it stands for.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyPoint {
    /// Position in the expansion order.
    pub index: u64,
    /// Its value on each axis, in axis order.
    pub coords: Vec<AxisValue>,
    /// The sensor seed.
    pub seed: u64,
    /// The whole run, or why these axis values make no valid run.
    pub config: Result<RunConfig, ControlError>,
    /// A benchmark's point: the board's runner and the run, which it evaluates instead.
    pub benchmark: Option<as_study::BoardPoint>,
}

fn invalid(field: &str, message: impl Into<String>) -> ControlError {
    let mut e = ValidationErrors::new();
    e.push(field, message);
    ControlError::Invalid(e)
}

/// Link 1 or 2 of the rig, when there is one.
fn link_mut(rig: &mut Option<RigSpec>, n: u8) -> Option<&mut LinkSpec> {
    rig.as_mut()
        .map(move |r| if n == 1 { &mut r.link1 } else { &mut r.link2 })
}

/// Sets one axis value on a run and its rig; the error says what does not fit.
fn apply(
    cfg: &mut RunConfig,
    rig: &mut Option<RigSpec>,
    param: AxisParam,
    v: &AxisValue,
) -> Result<(), String> {
    let num = match v {
        AxisValue::Number(x) => Some(*x),
        _ => None,
    };
    if let (Some(name), Some(x)) = (param.rig_param(), num) {
        // The rig's own damping is the rig document's; friction and the rotor are not in it.
        match (name, rig.as_mut()) {
            ("d1", Some(r)) => r.d1 = x,
            ("d2", Some(r)) => r.d2 = x,
            _ => cfg.params.set(name, x)?,
        }
        if let Some(plant) = &mut cfg.plant {
            plant.0.set(name, x)?;
        }
        return Ok(());
    }
    if let (Some(name), Some(x)) = (param.plant_param(), num) {
        return cfg.set(&format!("plant.{name}"), x);
    }
    match (param, v, num) {
        (AxisParam::L1 | AxisParam::L2, _, Some(x)) => {
            let n = if param == AxisParam::L1 { 1 } else { 2 };
            match link_mut(rig, n) {
                Some(LinkSpec::Mass(l)) => l.length_m = x,
                Some(LinkSpec::Material(l)) => l.length_m = x,
                None if n == 1 => cfg.params.l1 = x,
                None => cfg.params.l2 = x,
            }
        }
        (AxisParam::M1 | AxisParam::M2, _, Some(x)) => {
            let n = if param == AxisParam::M1 { 1 } else { 2 };
            match link_mut(rig, n) {
                Some(LinkSpec::Mass(l)) => l.mass_kg = x,
                Some(LinkSpec::Material(_)) => {
                    return Err("a material link's mass follows from its material".into())
                }
                None if n == 1 => cfg.params.m1 = x,
                None => cfg.params.m2 = x,
            }
        }
        (AxisParam::Material1 | AxisParam::Material2, AxisValue::Material(m), _) => {
            let n = if param == AxisParam::Material1 { 1 } else { 2 };
            match link_mut(rig, n) {
                Some(LinkSpec::Material(l)) => l.material = *m,
                _ => return Err("a material axis needs a material link".into()),
            }
        }
        (AxisParam::Section1 | AxisParam::Section2, AxisValue::Section(s), _) => {
            let n = if param == AxisParam::Section1 { 1 } else { 2 };
            match link_mut(rig, n) {
                Some(LinkSpec::Material(l)) => l.section = *s,
                _ => return Err("a section axis needs a material link".into()),
            }
        }
        (AxisParam::Rho, _, Some(x)) => cfg.set("rho", x)?,
        (AxisParam::Eta, _, Some(x)) => cfg.set("eta", x)?,
        // Both limits: a swing_up's own `u_max_nm` and the loop's (the tighter applies).
        (AxisParam::UMax, _, Some(x)) => set_u_max(cfg, x),
        (AxisParam::DwellS, _, Some(x)) => cfg.maneuver.schedule.dwell_s = x,
        (AxisParam::StepRad, _, Some(x)) => cfg.maneuver.schedule.step_rad = x,
        (AxisParam::NoiseStd, _, Some(x)) => cfg.sensor.noise_std_rad = [x; 2],
        (AxisParam::Seed, _, Some(x)) => cfg.sensor.seed = x as u64,
        (AxisParam::Rule, AxisValue::Rule(r), _) => cfg.maneuver.schedule.rule = *r,
        _ => return Err(format!("{param:?} does not take {v:?}")),
    }
    Ok(())
}

/// Sets the torque limit a run obeys (N·m): `loop.u_max`, and a swing-up's own
/// `u_max_nm` too (its limit is the tighter of the two), so an axis or a bisection over
/// u_max moves the limit that actually applies.
pub fn set_u_max(cfg: &mut RunConfig, u_max_nm: f64) {
    match &mut cfg.controller {
        pendulab_protocol::ControllerSpec::SwingUp(s) => s.u_max_nm = u_max_nm,
        pendulab_protocol::ControllerSpec::TrajectorySwingUp(s) => s.u_max_nm = u_max_nm,
        _ => {}
    }
    cfg.loop_.u_max = Some(u_max_nm);
}

/// A validated study, ready to produce any of its points on demand (so a 100 000-point
/// study never holds 100 000 configurations at once).
#[derive(Debug, Clone)]
pub struct Expansion {
    req: StudyRequest,
    base: RunConfig,
    values: Vec<Vec<AxisValue>>,
    total: u64,
    /// A benchmark's runner (its controller designed once) and the board's runs.
    benchmark: Option<(Arc<BoardRunner>, Arc<Vec<RunSpec>>)>,
}

impl Expansion {
    /// Validates the request and resolves its base.
    pub fn new(req: &StudyRequest) -> Result<Expansion, ControlError> {
        req.validate()?;
        if let Some(b) = &req.benchmark {
            let runner = as_study::runner_for(b)?;
            let runs = Arc::new(runner.runs());
            return Ok(Expansion {
                base: runner.nominal().clone(),
                values: Vec::new(),
                total: runs.len() as u64,
                req: req.clone(),
                benchmark: Some((runner, runs)),
            });
        }
        let base = req
            .base_config()
            .ok_or_else(|| invalid("preset", "give either preset or base, not both"))?;
        Ok(Expansion {
            values: req.axes.iter().map(|a| a.values()).collect(),
            total: req.point_count(),
            req: req.clone(),
            base,
            benchmark: None,
        })
    }

    /// Points in all.
    pub fn len(&self) -> u64 {
        self.total
    }

    /// True for a study of no points (an axis with no values; validation refuses it).
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// The request it expands.
    pub fn request(&self) -> &StudyRequest {
        &self.req
    }

    /// Point `index` (< [`Expansion::len`]) in the documented order; its configuration is
    /// validated (and its rig resolved) on its own.
    pub fn point(&self, index: u64) -> StudyPoint {
        if let Some((runner, runs)) = &self.benchmark {
            let spec = usize::try_from(index)
                .ok()
                .and_then(|i| runs.get(i))
                .copied();
            let Some(spec) = spec else {
                return StudyPoint {
                    index,
                    coords: Vec::new(),
                    seed: 0,
                    config: Err(invalid("index", "beyond the board's runs")),
                    benchmark: None,
                };
            };
            return StudyPoint {
                index,
                coords: Vec::new(),
                seed: spec.seed,
                config: Ok(run_config(runner.board(), runner.nominal(), &spec)),
                benchmark: Some(as_study::BoardPoint {
                    runner: runner.clone(),
                    spec,
                }),
            };
        }
        let seeds = u64::from(self.req.seeds_per_point);
        // Mixed radix: seeds innermost, then the last axis, …, the first axis outermost.
        let mut idx = vec![0usize; self.values.len()];
        let mut rest = index / seeds;
        for (i, v) in self.values.iter().enumerate().rev() {
            let n = (v.len() as u64).max(1);
            idx[i] = (rest % n) as usize;
            rest /= n;
        }
        let coords: Vec<AxisValue> = idx
            .iter()
            .zip(&self.values)
            .filter_map(|(&j, v)| v.get(j).copied())
            .collect();
        let mut cfg = self.base.clone();
        let mut rig = self.req.rig;
        // Truth-only axes last: the truth starts as a copy of the design, which a rig
        // resolves first.
        let mut config = Ok(());
        for truth_only in [false, true] {
            for (i, (axis, value)) in self.req.axes.iter().zip(&coords).enumerate() {
                let Some(param) = axis.param else { continue };
                if param.plant_param().is_some() != truth_only {
                    continue;
                }
                config = config.and_then(|_| {
                    apply(&mut cfg, &mut rig, param, value)
                        .map_err(|m| invalid(&format!("axes[{i}]"), m))
                });
            }
            if !truth_only && config.is_ok() {
                if let Some(r) = rig.take() {
                    config = resolve(&r).map(|resolved| {
                        cfg.params = with_rig(&cfg.params, resolved.params);
                    });
                }
            }
        }
        cfg.sensor.seed = cfg.sensor.seed.wrapping_add(index % seeds);
        let seed = cfg.sensor.seed;
        let config = config
            .and_then(|_| cfg.validate().map_err(ControlError::from))
            .map(|_| cfg);
        StudyPoint {
            index,
            coords,
            seed,
            config,
            benchmark: None,
        }
    }
}

/// The parameters of a resolved rig, keeping what a rig document does not describe: the
/// motor's rotor and gear, and Coulomb friction.
fn with_rig(design: &PendulumParams, rig: PendulumParams) -> PendulumParams {
    PendulumParams {
        cf1: design.cf1,
        cf2: design.cf2,
        cf_k: design.cf_k,
        ir: design.ir,
        gr: design.gr,
        ..rig
    }
}

/// Expands a validated study into all its points, in the documented order.
pub fn expand(req: &StudyRequest) -> Result<Vec<StudyPoint>, ControlError> {
    let e = Expansion::new(req)?;
    Ok((0..e.len()).map(|i| e.point(i)).collect())
}

/// The run's summary with the motor's net and absolute work (J).
pub fn run_with_work(cfg: &RunConfig) -> Result<(RunSummary, f64, f64), ControlError> {
    let (mut work, mut abs_work) = (0.0, 0.0);
    let mut prev: Option<(f64, f64)> = None;
    let summary = simulate(cfg, |s| {
        if let Some((u, th1)) = prev {
            let w = u * (s.x[0] - th1);
            work += w;
            abs_work += w.abs();
        }
        prev = Some((s.u, s.x[0]));
    })?;
    Ok((summary, work, abs_work))
}

/// The success rule of the module doc.
pub fn succeeded(cfg: &RunConfig, s: &RunSummary) -> bool {
    let end = s.duration_s;
    !s.diverged
        && s.steps == crate::closed_loop::step_count(cfg)
        && s.settling_time_s.is_some_and(|t| t <= end - 1.0)
        // Wrapped: a swing-up may turn link 2 over on its way up, and a full turn is the
        // same pose (the settling time is judged wrapped too).
        && crate::swing_up::wrap(s.final_state[2] - FRAC_PI_2).abs() < SETTLING_BAND_RAD
}

/// Largest controllability condition number over the schedule's linearization points.
pub fn max_controllability_cond(cfg: &RunConfig) -> Result<f64, ControlError> {
    let model = Model::new(&cfg.params);
    let m = &cfg.maneuver;
    let mut worst: f64 = 0.0;
    for theta1 in grid(m.initial[0], m.final_state[0], m.schedule.step_rad) {
        let lin = linearize(&model, theta1, cfg.loop_.ts)?;
        let (_, cond) = controllability_rank(&controllability(&lin.phi, &lin.gamma));
        worst = worst.max(cond);
    }
    Ok(worst)
}

/// Bisects the torque limit in [lo, hi] down to `tol` (N·m): the smallest limit that
/// still succeeds, keeping `lo_fail` (a limit that does not). `None` when `hi` fails;
/// `(lo, None)` when `lo` already succeeds.
pub fn min_u_max(
    cfg: &RunConfig,
    b: &BisectSpec,
) -> Result<Option<(f64, Option<f64>)>, ControlError> {
    let ok = |u: f64| -> Result<bool, ControlError> {
        let mut c = cfg.clone();
        set_u_max(&mut c, u);
        let s = simulate(&c, |_| {})?;
        Ok(succeeded(&c, &s))
    };
    if !ok(b.hi_nm)? {
        return Ok(None);
    }
    if ok(b.lo_nm)? {
        return Ok(Some((b.lo_nm, None)));
    }
    let (mut fail, mut good) = (b.lo_nm, b.hi_nm);
    while good - fail > b.tol_nm {
        let mid = 0.5 * (fail + good);
        if ok(mid)? {
            good = mid;
        } else {
            fail = mid;
        }
    }
    Ok(Some((good, Some(fail))))
}

/// Evaluates one run: its metrics, the success rule, the controllability along its path,
/// and (when `bisect` is given) its smallest successful torque limit.
pub fn evaluate(
    cfg: &RunConfig,
    bisect: Option<&BisectSpec>,
) -> Result<PointMetrics, ControlError> {
    let (s, work, abs_work) = run_with_work(cfg)?;
    let min_u = match bisect {
        Some(b) => min_u_max(cfg, b)?.map(|(u, _)| u),
        None => None,
    };
    Ok(PointMetrics {
        max_abs_u_nm: s.max_abs_u,
        rms_u_nm: s.rms_u,
        motor_work_j: work,
        motor_abs_work_j: abs_work,
        settling_time_s: s.settling_time_s,
        max_theta2_dev_rad: s.max_theta2_dev,
        saturated_steps: s.saturated_steps,
        diverged: s.diverged,
        success: succeeded(cfg, &s),
        max_controllability_cond: max_controllability_cond(cfg)?,
        min_u_max_nm: min_u,
    })
}

/// Evaluates one expanded point; a point that cannot be designed carries its error.
pub fn evaluate_point(p: &StudyPoint, bisect: Option<&BisectSpec>) -> PointResult {
    let outcome = match &p.benchmark {
        Some(b) => Ok(as_study::evaluate(&b.runner, &b.spec)),
        None => p.config.clone().and_then(|cfg| evaluate(&cfg, bisect)),
    };
    let (metrics, error) = match outcome {
        Ok(m) => (Some(m), None),
        Err(e) => (None, Some(e.to_string())),
    };
    PointResult {
        index: p.index,
        coords: p.coords.clone(),
        seed: p.seed,
        metrics,
        error,
    }
}

/// The torque a successful point needs: its bisected min u_max, else its max |u|.
pub fn needed_torque(m: &PointMetrics) -> Option<f64> {
    match m.min_u_max_nm {
        Some(u) => Some(u),
        None if m.success => Some(m.max_abs_u_nm),
        None => None,
    }
}

/// Adds the points up: successes, the feasible set at `feasible_at_nm`, the least torque.
pub fn summarize(results: &[PointResult], feasible_at_nm: Option<f64>) -> StudySummary {
    let mut s = StudySummary {
        points: results.len() as u64,
        feasible_at_nm,
        ..StudySummary::default()
    };
    for r in results {
        let Some(m) = &r.metrics else {
            s.errors += 1;
            continue;
        };
        s.successes += u64::from(m.success);
        let Some(need) = needed_torque(m) else {
            continue;
        };
        if feasible_at_nm.is_some_and(|t| need <= t) {
            s.feasible.push(r.index);
        }
        if s.least_torque_nm.is_none_or(|best| need < best) {
            s.least_torque_nm = Some(need);
            s.least_torque_index = Some(r.index);
        }
    }
    s
}

/// The summary of a whole study: [`summarize`] plus the paper's trade-offs judged along
/// the study's own axes ([`tradeoffs`]).
pub fn summarize_study(req: &StudyRequest, results: &[PointResult]) -> StudySummary {
    let mut s = summarize(results, req.feasible_at_nm);
    s.tradeoffs = tradeoffs(req, results);
    s.benchmark = req
        .benchmark
        .as_ref()
        .and_then(|b| as_study::table(b, results));
    s
}

/// The paper's claims (§4) this module can judge: which axis, which quantity, which way.
const CLAIMS: &[(AxisParam, Quantity, &str)] = &[
    (
        AxisParam::M2,
        Quantity::Torque,
        "a heavier link 2 needs more torque",
    ),
    (
        AxisParam::M2,
        Quantity::Cond,
        "a heavier link 2 is more controllable (smaller condition number)",
    ),
    (
        AxisParam::L1,
        Quantity::Torque,
        "a longer link 1 needs more torque",
    ),
    (
        AxisParam::L2,
        Quantity::Torque,
        "a longer link 2 needs more torque",
    ),
];

/// What a claim compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    /// [`needed_torque`]: it should rise along the axis.
    Torque,
    /// The controllability condition number: it should fall along the axis.
    Cond,
}

/// Judges each of the paper's trade-offs that the study has an axis for. Lines are the
/// points that share every other coordinate and the seed; along each line, neighbours
/// (by the axis's value) with the quantity known on both are compared. A change no larger
/// than the bisection's tolerance (torque) is a tie and counts neither way.
pub fn tradeoffs(req: &StudyRequest, results: &[PointResult]) -> Vec<TradeOff> {
    use std::collections::BTreeMap;
    let tol = req.bisect.map_or(0.0, |b| b.tol_nm);
    let mut out = Vec::new();
    for (axis, a) in req.axes.iter().enumerate() {
        for &(param, quantity, claim) in CLAIMS {
            if a.param != Some(param) {
                continue;
            }
            let mut lines: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
            for r in results {
                let (Some(AxisValue::Number(x)), Some(m)) = (r.coords.get(axis), &r.metrics) else {
                    continue;
                };
                let q = match quantity {
                    Quantity::Torque => needed_torque(m),
                    Quantity::Cond => Some(m.max_controllability_cond).filter(|c| c.is_finite()),
                };
                let Some(q) = q else { continue };
                let mut key = format!("{}|", r.seed);
                for (j, c) in r.coords.iter().enumerate() {
                    if j != axis {
                        key.push_str(&format!("{c:?}|"));
                    }
                }
                lines.entry(key).or_default().push((*x, q));
            }
            let (mut agree, mut disagree) = (0u64, 0u64);
            let mut worst: Option<(f64, f64, f64, f64)> = None;
            let (mut first, mut last) = (Vec::new(), Vec::new());
            for line in lines.values_mut() {
                line.sort_by(|p, q| p.0.total_cmp(&q.0));
                if let (Some(f), Some(l)) = (line.first(), line.last()) {
                    if line.len() > 1 {
                        first.push(*f);
                        last.push(*l);
                    }
                }
                for w in line.windows(2) {
                    let d = w[1].1 - w[0].1;
                    let tie = match quantity {
                        Quantity::Torque => d.abs() <= tol,
                        Quantity::Cond => d == 0.0,
                    };
                    if tie {
                        continue;
                    }
                    let with = match quantity {
                        Quantity::Torque => d > 0.0,
                        Quantity::Cond => d < 0.0,
                    };
                    if with {
                        agree += 1;
                    } else {
                        disagree += 1;
                        let size = d.abs();
                        if worst.is_none_or(|w| size > (w.3 - w.1).abs()) {
                            worst = Some((w[0].0, w[0].1, w[1].0, w[1].1));
                        }
                    }
                }
            }
            let verdict = match (agree, disagree) {
                (_, d) if d > 0 => Verdict::Refuted,
                (0, 0) => Verdict::Inconclusive,
                _ => Verdict::Confirmed,
            };
            let mean = |v: &[(f64, f64)]| v.iter().map(|p| p.1).sum::<f64>() / v.len() as f64;
            let name = match quantity {
                Quantity::Torque => "needed_torque_nm",
                Quantity::Cond => "max_controllability_cond",
            };
            let mut evidence = if first.is_empty() {
                "no line with two points that have the quantity".to_string()
            } else {
                format!(
                    "{name}: mean {:.4} at {param:?} = {:.4} and {:.4} at {:.4} over {} lines; \
                     {agree} neighbour pairs agree, {disagree} disagree",
                    mean(&first),
                    first[0].0,
                    mean(&last),
                    last[0].0,
                    first.len()
                )
            };
            if let Some((x0, q0, x1, q1)) = worst {
                evidence.push_str(&format!(
                    "; largest counter-example {q0:.4} at {x0:.4} → {q1:.4} at {x1:.4}"
                ));
            }
            out.push(TradeOff {
                claim: claim.to_string(),
                axis,
                quantity: name.to_string(),
                agree,
                disagree,
                verdict,
                evidence,
            });
        }
    }
    out
}

/// Expands and evaluates a whole study, one point after another.
pub fn run_study(req: &StudyRequest) -> Result<(Vec<PointResult>, StudySummary), ControlError> {
    let e = Expansion::new(req)?;
    let results: Vec<PointResult> = (0..e.len())
        .map(|i| evaluate_point(&e.point(i), req.bisect.as_ref()))
        .collect();
    let summary = summarize_study(req, &results);
    Ok((results, summary))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::geometry::{MassLink, Material, MaterialLink, Section};
    use pendulab_protocol::presets;
    use pendulab_protocol::study::Axis;

    fn list(param: AxisParam, values: &[f64]) -> Axis {
        Axis {
            param: Some(param),
            values: Some(values.to_vec()),
            ..Axis::default()
        }
    }

    fn with_m2(m2: f64) -> RunConfig {
        let mut c = presets::table1();
        c.params.m2 = m2;
        c
    }

    const BISECT: BisectSpec = BisectSpec {
        lo_nm: 0.01,
        hi_nm: 5.0,
        tol_nm: 1e-3,
    };

    #[test]
    fn a_two_axis_study_expands_to_the_product_in_row_major_order() {
        let req = StudyRequest {
            preset: Some("table1".into()),
            axes: vec![
                list(AxisParam::M2, &[0.3, 0.5]),
                Axis {
                    param: Some(AxisParam::L1),
                    from: Some(0.2),
                    to: Some(0.3),
                    count: Some(3),
                    ..Axis::default()
                },
            ],
            seeds_per_point: 2,
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        assert_eq!(pts.len(), 12);
        for (i, p) in pts.iter().enumerate() {
            let cfg = p.config.as_ref().unwrap();
            assert_eq!(p.index, i as u64);
            // First axis outermost, seeds innermost.
            let (m2_i, l1_i, seed_i) = (i / 6, (i / 2) % 3, i % 2);
            assert_eq!(cfg.params.m2, [0.3, 0.5][m2_i]);
            assert!((cfg.params.l1 - (0.2 + 0.05 * l1_i as f64)).abs() < 1e-15);
            assert_eq!(p.seed, 1 + seed_i as u64);
            assert_eq!(cfg.sensor.seed, p.seed);
            assert_eq!(p.coords[0], AxisValue::Number(cfg.params.m2));
            // Everything not swept is the base's.
            assert_eq!(cfg.controller, presets::table1().controller);
            assert_eq!(cfg.maneuver, presets::table1().maneuver);
        }
    }

    #[test]
    fn a_weight_axis_on_pole_placement_names_the_axis() {
        let mut base = presets::table1();
        base.controller = pendulab_protocol::ControllerSpec::PolePlacement(Default::default());
        let req = StudyRequest {
            base: Some(base),
            axes: vec![list(AxisParam::Rho, &[1.0])],
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        let Err(ControlError::Invalid(e)) = &pts[0].config else {
            panic!("ρ does not apply to pole placement")
        };
        assert_eq!(e.errors[0].field, "axes[0]");
        assert!(e.errors[0].message.contains("lqr and lqg"), "{e}");
    }

    #[test]
    fn table1_point_matches_the_closed_loop_run() {
        let cfg = presets::table1();
        let m = evaluate(&cfg, None).unwrap();
        let s = simulate(&cfg, |_| {}).unwrap();
        assert_eq!(m.max_abs_u_nm, s.max_abs_u);
        assert_eq!(m.rms_u_nm, s.rms_u);
        assert_eq!(m.settling_time_s, s.settling_time_s);
        assert_eq!(m.max_theta2_dev_rad, s.max_theta2_dev);
        // The project's figure for the Table 1 LQG run with seed 1.
        assert!((m.max_abs_u_nm - 1.4881).abs() < 5e-5, "{}", m.max_abs_u_nm);
        assert!(m.success && !m.diverged && m.saturated_steps == 0);
        assert!(m.motor_abs_work_j >= m.motor_work_j.abs());
        // Controllable everywhere along the path (finite condition number), and the worst
        // point is one of the grid's.
        assert!(m.max_controllability_cond.is_finite() && m.max_controllability_cond > 1.0);
        let model = Model::new(&cfg.params);
        let at_start = {
            let lin = linearize(&model, cfg.maneuver.initial[0], cfg.loop_.ts).unwrap();
            controllability_rank(&controllability(&lin.phi, &lin.gamma)).1
        };
        assert!(m.max_controllability_cond >= at_start);
    }

    #[test]
    fn motor_work_balances_the_energy_and_the_dampers() {
        // E_end − E_0 = ∫ u ω1 dt − ∫ P_d dt (passivity, Ė = u ω1 − P_d).
        let mut cfg = presets::table1();
        cfg.maneuver.duration_s = 10.0;
        let model = Model::new(&cfg.params);
        let (mut dissipated, mut prev) = (0.0, None::<crate::Vec4>);
        let (mut first, mut last) = (None, crate::Vec4::zeros());
        simulate(&cfg, |s| {
            let x = crate::Vec4::from(s.x);
            if let Some(p) = prev {
                // Trapezoid over one period.
                dissipated +=
                    0.5 * (model.damping_power(&p) + model.damping_power(&x)) * cfg.loop_.ts;
            }
            first.get_or_insert(x);
            prev = Some(x);
            last = x;
        })
        .unwrap();
        let (_, work, abs_work) = run_with_work(&cfg).unwrap();
        let first = first.unwrap();
        let de = model.energy(&last) - model.energy(&first);
        let residual = de - (work - dissipated);
        assert!(
            residual.abs() < 1e-3 * abs_work,
            "ΔE {de} W {work} D {dissipated}: residual {residual}"
        );
        assert!(
            de > 0.1,
            "θ1 rose from π/4 toward π/2: the links were lifted ({de} J)"
        );
    }

    #[test]
    fn bisection_finds_the_smallest_torque_limit_for_table1() {
        let cfg = presets::table1();
        let (u, fail) = min_u_max(&cfg, &BISECT).unwrap().expect("5 N·m is enough");
        let fail = fail.expect("0.01 N·m is not");
        assert!(u - fail <= BISECT.tol_nm);
        let run = |lim: f64| {
            let mut c = cfg.clone();
            c.loop_.u_max = Some(lim);
            let s = simulate(&c, |_| {}).unwrap();
            succeeded(&c, &s)
        };
        assert!(run(u), "min u_max {u} succeeds");
        assert!(!run(u - BISECT.tol_nm), "min u_max − tol fails");
        // Clipping the peaks is tolerated: less than the unlimited run's max |u|.
        let unlimited = simulate(&cfg, |_| {}).unwrap().max_abs_u;
        assert!(u < unlimited, "{u} vs {unlimited}");
        eprintln!(
            "table1 min u_max: {u:.4} N·m (fails at {fail:.4}); unlimited max|u| {unlimited:.4}"
        );
    }

    #[test]
    fn a_heavier_link2_needs_more_torque_and_is_better_conditioned() {
        // Paper §4: a heavier link 2 needs a larger control signal, and improves
        // controllability (here: a smaller condition number along the path).
        let mut need = Vec::new();
        let mut cond = Vec::new();
        for m2 in [0.3, 0.5, 0.8] {
            let cfg = with_m2(m2);
            need.push(min_u_max(&cfg, &BISECT).unwrap().unwrap().0);
            cond.push(max_controllability_cond(&cfg).unwrap());
        }
        assert!(need[0] < need[1] && need[1] < need[2], "{need:?}");
        assert!(cond[0] > cond[1] && cond[1] > cond[2], "{cond:?}");
        eprintln!("min u_max for m2 = 0.3, 0.5, 0.8 kg: {need:?}; cond {cond:?}");
    }

    #[test]
    fn the_summary_gives_the_feasible_set_and_the_least_torque() {
        let req = StudyRequest {
            axes: vec![list(AxisParam::M2, &[0.8, 0.3, 0.5])],
            bisect: Some(BisectSpec {
                tol_nm: 1e-2,
                ..BISECT
            }),
            feasible_at_nm: Some(1.5),
            ..StudyRequest::default()
        };
        let (results, s) = run_study(&req).unwrap();
        assert_eq!((s.points, s.successes, s.errors), (3, 3, 0));
        let need: Vec<f64> = results
            .iter()
            .map(|r| r.metrics.as_ref().unwrap().min_u_max_nm.unwrap())
            .collect();
        assert_eq!(
            s.feasible,
            [1, 2],
            "m2 = 0.3 and 0.5 need < 1.5 N·m: {need:?}"
        );
        assert_eq!(s.least_torque_index, Some(1));
        assert_eq!(s.least_torque_nm, Some(need[1]));
        // The paper's two m2 claims, judged on the study's own three points.
        let verdicts: Vec<_> = s
            .tradeoffs
            .iter()
            .map(|t| (t.quantity.as_str(), t.verdict))
            .collect();
        assert_eq!(
            verdicts,
            [
                ("needed_torque_nm", Verdict::Confirmed),
                ("max_controllability_cond", Verdict::Confirmed)
            ],
            "{:?}",
            s.tradeoffs
        );
        assert_eq!((s.tradeoffs[0].agree, s.tradeoffs[0].disagree), (2, 0));
    }

    #[test]
    fn a_counter_example_refutes_a_claim() {
        let req = StudyRequest {
            axes: vec![list(AxisParam::L1, &[0.2, 0.3, 0.4])],
            ..StudyRequest::default()
        };
        let point = |i: u64, x: f64, u: f64| PointResult {
            index: i,
            coords: vec![AxisValue::Number(x)],
            seed: 1,
            metrics: Some(PointMetrics {
                max_abs_u_nm: u,
                rms_u_nm: 0.0,
                motor_work_j: 0.0,
                motor_abs_work_j: 0.0,
                settling_time_s: Some(1.0),
                max_theta2_dev_rad: 0.0,
                saturated_steps: 0,
                diverged: false,
                success: true,
                max_controllability_cond: 10.0,
                min_u_max_nm: None,
            }),
            error: None,
        };
        let t = tradeoffs(
            &req,
            &[point(0, 0.2, 1.0), point(1, 0.3, 2.0), point(2, 0.4, 1.5)],
        );
        assert_eq!(t.len(), 1);
        assert_eq!(
            (t[0].agree, t[0].disagree, t[0].verdict),
            (1, 1, Verdict::Refuted)
        );
        assert!(
            t[0].evidence
                .contains("2.0000 at 0.3000 → 1.5000 at 0.4000"),
            "{}",
            t[0].evidence
        );
    }

    #[test]
    fn a_u_max_axis_sets_the_swing_up_limit_too() {
        let mut base = presets::table1();
        base.controller = pendulab_protocol::ControllerSpec::SwingUp(Default::default());
        base.maneuver.duration_s = 8.0;
        let req = StudyRequest {
            base: Some(base),
            axes: vec![list(AxisParam::UMax, &[0.7, 2.5])],
            ..StudyRequest::default()
        };
        for (p, u) in expand(&req).unwrap().iter().zip([0.7, 2.5]) {
            let cfg = p.config.as_ref().unwrap();
            assert_eq!(cfg.loop_.u_max, Some(u));
            let pendulab_protocol::ControllerSpec::SwingUp(s) = &cfg.controller else {
                panic!("swing_up")
            };
            assert_eq!(s.u_max_nm, u);
        }
    }

    #[test]
    fn a_swing_up_that_turned_link_2_over_on_its_way_up_succeeds() {
        let mut base = presets::table1();
        base.controller = pendulab_protocol::ControllerSpec::SwingUp(Default::default());
        base.maneuver.duration_s = 20.0;
        base.sensor.noise_std_rad = [0.0; 2];
        set_u_max(&mut base, 1.5);
        let s = simulate(&base, |_| {}).unwrap();
        assert!(s.settling_time_s.is_some(), "balanced: {s:?}");
        // It ends a whole turn away from π/2 (unwrapped), upright all the same.
        assert!((s.final_state[2] - FRAC_PI_2).abs() > 6.0, "{s:?}");
        assert!(succeeded(&base, &s), "{s:?}");
    }

    #[test]
    fn material_axes_resolve_through_the_rig_and_bad_points_carry_their_error() {
        let tube = |d: f64| Section::RoundTube {
            outer_diameter_m: d,
            wall_m: 0.001,
        };
        let rig = RigSpec {
            link1: LinkSpec::Mass(MassLink {
                mass_kg: 0.3,
                length_m: 0.3,
            }),
            link2: LinkSpec::Material(MaterialLink {
                material: Material::Aluminium6061,
                section: tube(0.02),
                length_m: 0.3,
            }),
            ..RigSpec::default()
        };
        let req = StudyRequest {
            rig: Some(rig),
            axes: vec![
                Axis {
                    param: Some(AxisParam::Material2),
                    materials: Some(vec![Material::Aluminium6061, Material::Steel]),
                    ..Axis::default()
                },
                list(AxisParam::L2, &[0.3, 0.015]),
            ],
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        assert_eq!(pts.len(), 4);
        let area = crate::inertia::section_area(&tube(0.02));
        for (p, rho) in [(&pts[0], 2700.0), (&pts[2], 7870.0)] {
            let cfg = p.config.as_ref().unwrap();
            assert!((cfg.params.m2 - rho * area * 0.3).abs() < 1e-12);
        }
        // A 15 mm link of a 20 mm tube is a disc, not a link: that point is refused.
        let err = pts[1].config.as_ref().unwrap_err().to_string();
        assert!(err.contains("link2.section"), "{err}");
        let r = evaluate_point(&pts[1], None);
        assert!(r.metrics.is_none() && r.error.is_some());
        // Steel's link 2 (1.4 kg… heavier than Table 1's) still balances along the path.
        let steel = evaluate(pts[2].config.as_ref().unwrap(), None).unwrap();
        assert!(steel.success, "{steel:?}");
    }

    fn mass_rig(length2_m: f64) -> RigSpec {
        RigSpec {
            link1: LinkSpec::Mass(MassLink {
                mass_kg: 0.3,
                length_m: 0.25,
            }),
            link2: LinkSpec::Mass(MassLink {
                mass_kg: 0.5,
                length_m: length2_m,
            }),
            ..RigSpec::default()
        }
    }

    #[test]
    fn a_rig_axis_moves_the_design_and_the_truth_and_a_plant_axis_the_truth_only() {
        let mut base = presets::table1();
        base.set("plant.m2", 0.55).unwrap();
        let req = StudyRequest {
            base: Some(base.clone()),
            axes: vec![
                list(AxisParam::Cf1, &[0.0, 0.05]),
                list(AxisParam::PlantM1, &[0.33]),
                list(AxisParam::D2, &[0.002]),
            ],
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        assert_eq!(pts.len(), 2);
        let cfg = pts[1].config.as_ref().unwrap();
        let plant = cfg.plant.unwrap().0;
        assert_eq!((cfg.params.cf1, plant.cf1), (0.05, 0.05));
        assert_eq!((cfg.params.d2, plant.d2), (0.002, 0.002));
        assert_eq!(cfg.params.m1, base.params.m1, "the design keeps its m1");
        assert_eq!(plant.m1, 0.33);
        assert_eq!(plant.m2, 0.55, "the base's own truth stays");
        assert_eq!(cfg.params.m2, base.params.m2);
        // The CSV column names.
        assert_eq!(AxisParam::PlantCf2.name(), "plant_cf2");
        assert_eq!(AxisParam::PlantCf2.plant_param(), Some("cf2"));
        assert_eq!(AxisParam::Ir.rig_param(), Some("ir"));
        assert_eq!(AxisParam::M2.plant_param(), None);
    }

    #[test]
    fn on_a_rig_the_truth_is_the_resolved_rig_and_friction_survives_the_resolution() {
        let req = StudyRequest {
            rig: Some(mass_rig(0.3)),
            axes: vec![
                list(AxisParam::PlantM2, &[0.6]),
                list(AxisParam::L2, &[0.35]),
                list(AxisParam::Cf1, &[0.04]),
                list(AxisParam::D1, &[0.01]),
            ],
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        let cfg = pts[0].config.as_ref().unwrap();
        let plant = cfg.plant.unwrap().0;
        // The truth copies the resolved design (the rig's l1, the swept l2), then its m2.
        assert_eq!(cfg.params.l1, 0.25);
        assert_eq!((cfg.params.l2, plant.l2), (0.35, 0.35));
        assert_eq!((cfg.params.m2, plant.m2), (0.5, 0.6));
        assert_eq!((cfg.params.cf1, plant.cf1), (0.04, 0.04));
        assert_eq!((cfg.params.d1, plant.d1), (0.01, 0.01), "d1 is the rig's");
        assert_eq!(plant.i_o1, cfg.params.i_o1);
    }

    #[test]
    fn a_truth_the_design_does_not_know_is_refused_where_it_breaks_the_rules() {
        let req = StudyRequest {
            preset: Some("table1".into()),
            axes: vec![
                list(AxisParam::PlantD1, &[-0.01]),
                list(AxisParam::Cf2, &[-0.1]),
            ],
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        // The truth may be fed energy; the design may not.
        let err = pts[0].config.as_ref().unwrap_err().to_string();
        assert!(err.contains("params.cf2"), "{err}");
        let req = StudyRequest {
            preset: Some("table1".into()),
            axes: vec![list(AxisParam::PlantD1, &[-0.01])],
            ..StudyRequest::default()
        };
        let cfg = expand(&req).unwrap()[0].config.clone().unwrap();
        assert_eq!(cfg.plant.unwrap().0.d1, -0.01);
    }

    #[test]
    fn coulomb_friction_at_the_motor_raises_the_torque_a_maneuver_needs() {
        // The rig rubs; the controller (LQR on the true state) is designed on the ideal
        // model, as a motor is sized before the rig is built.
        let mut base = presets::table1();
        base.controller = pendulab_protocol::ControllerSpec::Lqr(Default::default());
        let req = StudyRequest {
            base: Some(base.clone()),
            axes: vec![list(AxisParam::PlantCf1, &[0.0, 0.05])],
            ..StudyRequest::default()
        };
        let pts = expand(&req).unwrap();
        let ideal = evaluate(pts[0].config.as_ref().unwrap(), None).unwrap();
        let rubbing = evaluate(pts[1].config.as_ref().unwrap(), None).unwrap();
        assert!(ideal.success && !rubbing.diverged, "{ideal:?} {rubbing:?}");
        // Without integral action friction leaves θ1 short of its target for longer.
        assert!(
            rubbing.settling_time_s > ideal.settling_time_s,
            "{rubbing:?}"
        );
        assert_eq!(
            ideal.max_abs_u_nm,
            simulate(&base, |_| {}).unwrap().max_abs_u
        );
        // The motor overcomes the friction on top of what the ideal rig needs.
        assert!(
            rubbing.max_abs_u_nm > ideal.max_abs_u_nm + 0.05,
            "{} vs {}",
            rubbing.max_abs_u_nm,
            ideal.max_abs_u_nm
        );
        assert!(
            rubbing.motor_abs_work_j > ideal.motor_abs_work_j,
            "{rubbing:?}"
        );
    }
}
