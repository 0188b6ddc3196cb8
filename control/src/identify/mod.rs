//! System identification: the model's base parameters from a recorded run, by least
//! squares on the linear-in-parameters form of its inverse dynamics.
//!
//! # Method
//! 1. The dynamics are τ = Y(θ, ω, α)·p in nine base parameters p (masses, centres of
//!    mass and inertias in the combinations the motion determines, the rotor inertia, the
//!    viscous and the Coulomb friction of both joints); [`regressor`] derives Y from
//!    `model.rs`, row R1 for the torque at O and R2 for the torque at A (0 on the passive
//!    joint unless a torque there was recorded).
//! 2. Speeds and accelerations come from the measured angles by Savitzky–Golay
//!    differentiation ([`smooth`]): a local cubic least-squares fit in a symmetric window,
//!    zero-phase, giving θ, θ̇ and θ̈ from the same fit. It is chosen over a forward-backward
//!    low-pass because it needs no uniform grid (imported runs are sampled every 2–30 ms),
//!    differentiates analytically instead of by finite differences of a filtered signal,
//!    and has no start-up transient to trim beyond its half window. The torque goes
//!    through the same fit, so both sides of τ = Y·p carry the same smoothing (Gautier's
//!    parallel filtering): the cubic's θ̈ is the biweight kernel's smoothing of θ̈, so the
//!    torque held over each period is integrated against that kernel, shifted by the
//!    measurements' delay, and the terms of Y without θ̈ (gravity, speeds, friction) are
//!    smoothed by it too, so that every term of τ = Y·p sees the same filter (to first
//!    order in the slowly varying coefficients of θ̈, cos(θ2 − θ1) and the constants); an unknown delay is the one of a grid scan with
//!    the smallest residual.
//! 3. Weighted least squares ([`lsq`]), each joint's rows weighted by the inverse of its
//!    residual variance from a first unweighted pass. Standard errors are σ (G⁻¹)_jj^½
//!    inflated by the residuals' integrated autocorrelation time (neighbouring rows of a
//!    smoothed 1 kHz run are not independent).
//! 4. A parameter the run does not determine is held at its prior and named with the
//!    reason: its column is zero (the motion never exercises it), it is collinear with
//!    others (condition number above [`lsq::COND_LIMIT`]), or its standard error exceeds
//!    `rel_std_limit` of its scale (the larger magnitude of the prior and the estimate,
//!    or the floor of [`scale_floors`]); the least determined goes first and the rest is
//!    fitted again. The four rigid-body parameters must be identified, or the fit is
//!    refused: a model half fitted and half assumed would pass the prior's errors off as
//!    measured.
//! 5. [`map`] turns the base parameters into a parameter block for the design model, the
//!    masses and lengths held at the prior.

pub mod excite;
pub mod lsq;
pub mod map;
pub mod regressor;
pub mod smooth;

use pendulab_protocol::identify::{
    BaseEstimate, FitPoint, Identification, IdentifyOptions, BASE_NAMES,
};
use pendulab_protocol::PendulumParams;

use lsq::{Degenerate, System};
use regressor::{Known, N};

/// A recorded trajectory in pendulab's coordinates: absolute angles from the horizontal,
/// torques at O and (when recorded) at A. Row k's torque was held over [t_k, t_{k+1}).
#[derive(Debug, Clone, Copy)]
pub struct Trajectory<'a> {
    /// Time (s), strictly increasing.
    pub t: &'a [f64],
    /// Measured θ1 (rad).
    pub theta1: &'a [f64],
    /// Measured θ2 (rad).
    pub theta2: &'a [f64],
    /// Torque at O (N·m).
    pub u1: &'a [f64],
    /// Torque at A (N·m), when recorded; otherwise the joint is passive.
    pub u2: Option<&'a [f64]>,
}

/// Why a run could not be identified.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// The input is malformed (lengths, order, non-finite values).
    #[error("{0}")]
    Invalid(String),
    /// Too few whole windows to fit.
    #[error("the run is too short to identify: {usable_s:.3} s usable after the {half_window_s} s windows at its ends, at least {need_s} s needed")]
    TooShort {
        /// Time covered by samples with a whole window (s).
        usable_s: f64,
        /// Half window (s).
        half_window_s: f64,
        /// The least usable time (s).
        need_s: f64,
    },
    /// Rigid-body parameters the run does not determine, with every refused parameter.
    #[error("the run does not identify {}", list(.0))]
    NotExcited(Vec<(String, String)>),
    /// The fit maps to parameters the design model refuses.
    #[error("{0}")]
    NotPhysical(String),
    /// The caller cancelled.
    #[error("cancelled")]
    Cancelled,
}

fn list(v: &[(String, String)]) -> String {
    v.iter()
        .map(|(n, r)| format!("{n} ({r})"))
        .collect::<Vec<_>>()
        .join("; ")
}

/// The least time with whole windows that a fit needs (s).
pub const MIN_USABLE_S: f64 = 1.0;

/// The rigid-body parameters that must be identified.
const RIGID: [usize; 4] = [
    regressor::M11,
    regressor::M22,
    regressor::BETA,
    regressor::GAMMA,
];

/// The floor of each parameter's scale (below which the prior's magnitude does not shrink
/// it): 5 % of link 2's own β and γ scales, a rotor 1 % of M22 through M12's rotor factor,
/// 1e-3 N·m·s of damping (RealAIGym's rigs' b) and 0.01 N·m of Coulomb friction.
pub fn scale_floors(p: &PendulumParams) -> [f64; N] {
    let base = regressor::base_of(p);
    let rotor12 = (p.gr * p.gr + p.gr).max(f64::MIN_POSITIVE);
    [
        1e-3 * base[regressor::M11],
        1e-3 * base[regressor::M22],
        0.05 * p.m2 * p.l2,
        0.05 * (p.m1 + p.m2) * p.l1,
        0.01 * base[regressor::M22] / rotor12,
        1e-3,
        1e-3,
        0.01,
        0.01,
    ]
}

/// Identifies the base parameters of `traj` starting from `prior`; `progress` receives
/// the fraction done and returns false to cancel.
pub fn identify(
    traj: &Trajectory,
    prior: &PendulumParams,
    opts: &IdentifyOptions,
    progress: &mut dyn FnMut(f64) -> bool,
) -> Result<Identification, IdentifyError> {
    opts.validate().map_err(IdentifyError::Invalid)?;
    check(traj)?;
    let n = traj.t.len();
    let half = opts.half_window_s;
    let a1 = smooth::local_cubic(traj.t, traj.theta1, traj.t, half);
    let a2 = smooth::local_cubic(traj.t, traj.theta2, traj.t, half);
    // The terms without θ̈ (gravity, speeds, friction) at every sample, smoothed by the
    // same biweight as the torque (module doc); R1 and R2 side by side.
    let known = Known::of(prior);
    let rest: Vec<Option<[f64; 2 * N]>> = (0..n)
        .map(|k| {
            let (f1, f2) = (a1[k]?, a2[k]?);
            let (r1, r2) = regressor::rows(&known, [f1.v, f1.d1, f2.v, f2.d1], 0.0, 0.0);
            Some(std::array::from_fn(
                |c| if c < N { r1[c] } else { r2[c - N] },
            ))
        })
        .collect();
    let rest = smooth::biweight_samples(traj.t, &rest, traj.t, half);
    let usable: Vec<usize> = (0..n)
        .filter(|&k| a1[k].is_some() && a2[k].is_some() && rest[k].is_some())
        .collect();
    let usable_s = match (usable.first(), usable.last()) {
        (Some(&f), Some(&l)) => traj.t[l] - traj.t[f],
        _ => 0.0,
    };
    if usable_s < MIN_USABLE_S {
        return Err(IdentifyError::TooShort {
            usable_s,
            half_window_s: half,
            need_s: MIN_USABLE_S,
        });
    }
    if !progress(0.2) {
        return Err(IdentifyError::Cancelled);
    }
    let noise_var = [angle_noise_var(&a1), angle_noise_var(&a2)];
    let prior_p = regressor::base_of(prior);
    let floors = scale_floors(prior);
    let scale: [f64; N] = std::array::from_fn(|j| prior_p[j].abs().max(floors[j]));
    // The motion's rows, the same for every delay; only the torque's times move.
    let motion: Vec<Instant> = usable
        .iter()
        .map(|&k| {
            let (f1, f2) = (a1[k].unwrap_or(ZERO), a2[k].unwrap_or(ZERO));
            let x = [f1.v, f1.d1, f2.v, f2.d1];
            // Y is linear in θ̈: its θ̈ part at the centre, the rest smoothed.
            let (i1, i2) = regressor::rows(&known, x, f1.d2, f2.d2);
            let (z1, z2) = regressor::rows(&known, x, 0.0, 0.0);
            let smooth_rest = rest[k].unwrap_or([0.0; 2 * N]);
            let r1: [f64; N] = std::array::from_fn(|c| i1[c] - z1[c] + smooth_rest[c]);
            let r2: [f64; N] = std::array::from_fn(|c| i2[c] - z2[c] + smooth_rest[N + c]);
            // The variances of α1, α2 from the angles' noise.
            let var = [noise_var[0] * f1.gain[1], noise_var[1] * f2.gain[1]];
            let noise = noise_gram(&known, x, var);
            Instant {
                noise,
                t: traj.t[k],
                rows: [r1, r2],
                speeds: [f1.d1.abs(), (f2.d1 - f1.d1).abs()],
                decel: [f1.d2.abs(), (f2.d2 - f1.d2).abs()],
                b: [0.0; 2],
            }
        })
        .collect();

    let step = median_step(traj.t);
    let delays: Vec<f64> = match opts.delay_s {
        Some(d) => vec![d],
        None => {
            let m = (opts.max_delay_s / step + 1e-9).floor() as usize;
            (0..=m).map(|i| i as f64 * step).collect()
        }
    };
    // The delay is chosen on every fourth instant (plenty to rank a few milliseconds) and
    // the plain fit of every parameter that can be solved at all.
    let sample: Vec<Instant> = motion.iter().step_by(4).cloned().collect();
    let mut best: Option<(f64, f64)> = None;
    let mut active: Option<[bool; N]> = None;
    for (i, &d) in delays.iter().enumerate() {
        let (sys, _) = torque_system(traj, &sample, d, half, opts.min_speed_rad_s);
        let act = *active.get_or_insert_with(|| structural(&sys, &prior_p, &scale).0);
        let rss = match lsq::solve(&sys, &act, &prior_p, &scale, [1.0, 1.0]) {
            Ok(sol) => weighted_rss(&sys, &sol.p),
            Err(_) => f64::INFINITY,
        };
        if best.is_none_or(|b| rss < b.1) {
            best = Some((d, rss));
        }
        if !progress(0.2 + 0.6 * (i + 1) as f64 / delays.len() as f64) {
            return Err(IdentifyError::Cancelled);
        }
    }
    let Some((delay, _)) = best else {
        return Err(IdentifyError::Invalid("no delay to try".into()));
    };
    let (sys, instants) = torque_system(traj, &motion, delay, half, opts.min_speed_rad_s);
    if sys.rows.len() < 4 * N {
        let why = format!(
            "the joints moved faster than {} rad/s in only {} regressor rows ({} needed)",
            opts.min_speed_rad_s,
            sys.rows.len(),
            4 * N
        );
        return Err(IdentifyError::NotExcited(
            BASE_NAMES
                .iter()
                .map(|n| (n.to_string(), why.clone()))
                .collect(),
        ));
    }
    let out = fit(
        &sys,
        &instants,
        prior,
        &prior_p,
        &scale,
        opts,
        traj.u2.is_some(),
        delay,
    )?;
    progress(1.0);
    Ok(out)
}

const ZERO: smooth::Fit = smooth::Fit {
    v: 0.0,
    d1: 0.0,
    d2: 0.0,
    gain: [0.0; 2],
    rss: 0.0,
    dof: 0.0,
};

fn check(traj: &Trajectory) -> Result<(), IdentifyError> {
    let n = traj.t.len();
    let bad = |what: &str| Err(IdentifyError::Invalid(what.to_string()));
    if traj.theta1.len() != n
        || traj.theta2.len() != n
        || traj.u1.len() != n
        || traj.u2.is_some_and(|u| u.len() != n)
    {
        return bad("the trajectory's columns differ in length");
    }
    if let Some(k) = (1..n).find(|&k| traj.t[k] <= traj.t[k - 1] || traj.t[k].is_nan()) {
        return Err(IdentifyError::Invalid(format!(
            "time must increase: row {k} has t = {} after {}",
            traj.t[k],
            traj.t[k - 1]
        )));
    }
    let cols = [
        ("t", traj.t),
        ("theta1", traj.theta1),
        ("theta2", traj.theta2),
        ("u1", traj.u1),
    ];
    for (name, c) in cols.into_iter().chain(traj.u2.map(|u| ("u2", u))) {
        if let Some(k) = c.iter().position(|v| !v.is_finite()) {
            return Err(IdentifyError::Invalid(format!(
                "{name} is not finite at row {k}"
            )));
        }
    }
    Ok(())
}

fn median_step(t: &[f64]) -> f64 {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return 1e-3;
    }
    let mid = d.len() / 2;
    *d.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// One usable instant: its regressor rows, joint speeds |ω1|, |ω2 − ω1| and torques.
#[derive(Debug, Clone)]
struct Instant {
    t: f64,
    /// E[ΔyΔyᵀ] of each row's error from the noise in the derivatives (`lsq` doc).
    noise: [Box<[[f64; N]; N]>; 2],
    rows: [[f64; N]; 2],
    speeds: [f64; 2],
    /// |α1|, |α2 − α1|: with the speeds, whether a joint's speed can reverse in the window.
    decel: [f64; 2],
    b: [f64; 2],
}

/// The regressor rows with the torque fitted at the motion's instants, the torque's
/// biweight of each hold interval shifted by the delay. A joint's row is left out while
/// the joint moves slower than `min_speed`, or slowly enough (|q̇| < |q̈| H) to reverse
/// within the window: near rest the smooth Coulomb term is a stiff damper whose torque
/// the filtered speed cannot resolve (a real joint sticks), and across a reversal the
/// window averages a friction torque of both signs that atan(k q̇) at its centre does not
/// have. The instants are kept whole for the fit series.
fn torque_system(
    traj: &Trajectory,
    motion: &[Instant],
    delay: f64,
    half: f64,
    min_speed: f64,
) -> (System, Vec<Instant>) {
    let start: Vec<f64> = traj.t.iter().map(|t| t + delay).collect();
    let q: Vec<f64> = motion.iter().map(|m| m.t).collect();
    let f1 = smooth::biweight_held(&start, traj.u1, &q, half);
    let f2 = traj.u2.map(|u| smooth::biweight_held(&start, u, &q, half));
    let mut sys = System::default();
    let mut instants = Vec::with_capacity(motion.len());
    for (i, m) in motion.iter().enumerate() {
        let Some(u1) = f1[i] else { continue };
        let u2 = match &f2 {
            Some(f) => match f[i] {
                Some(v) => v,
                None => continue,
            },
            None => 0.0,
        };
        let inst = Instant {
            b: [u1, u2],
            ..m.clone()
        };
        for j in 0..2 {
            if inst.speeds[j] >= min_speed && inst.speeds[j] >= inst.decel[j] * half {
                sys.rows.push(inst.rows[j]);
                sys.b.push(inst.b[j]);
                sys.joint.push(j as u8);
                sys.t.push(inst.t);
                let acc = &mut sys.noise[j];
                for (r, row) in inst.noise[j].iter().enumerate() {
                    for (c, v) in row.iter().enumerate() {
                        acc[r][c] += v;
                    }
                }
            }
        }
        instants.push(inst);
    }
    (sys, instants)
}

/// The angles' noise variance: the pooled residual of the local cubics (their residual
/// misfit of a smooth signal is far below a sensor's noise at these windows).
fn angle_noise_var(fits: &[Option<smooth::Fit>]) -> f64 {
    let (rss, dof) = fits
        .iter()
        .flatten()
        .fold((0.0, 0.0), |a, f| (a.0 + f.rss, a.1 + f.dof));
    if dof > 0.0 {
        rss / dof
    } else {
        0.0
    }
}

/// Σ_i var_i v_i v_iᵀ over the accelerations α1, α2 (independent: from different
/// angles), v_i = ∂row/∂α_i, which the regressor gives exactly (it is linear in α):
/// R1: ∂/∂α1 = e_M11 + (l1 cδ) e_β − (gr² + gr) e_Ir, ∂/∂α2 the same with e_M22;
/// R2: ∂/∂α1 = (l1 cδ) e_β − (gr² + gr) e_Ir, ∂/∂α2 = e_M22. The speeds' noise is left
/// out: the terms they enter are smoothed by the biweight, which averages it away.
fn noise_gram(k: &Known, x: [f64; 4], var: [f64; 2]) -> [Box<[[f64; N]; N]>; 2] {
    use regressor::{BETA, IR, M11, M22};
    let lc = k.l1 * (x[2] - x[0]).cos();
    let mut v1 = [[0.0; N]; 2];
    let mut v2 = [[0.0; N]; 2];
    v1[0][M11] = 1.0;
    v1[0][BETA] = lc;
    v1[0][IR] = -k.rotor12;
    v2[0][M22] = 1.0;
    v2[0][BETA] = lc;
    v2[0][IR] = -k.rotor12;
    v1[1][BETA] = lc;
    v1[1][IR] = -k.rotor12;
    v2[1][M22] = 1.0;
    let mut out = [Box::new([[0.0; N]; N]), Box::new([[0.0; N]; N])];
    for (j, acc) in out.iter_mut().enumerate() {
        for (v, var) in [(&v1[j], var[0]), (&v2[j], var[1])] {
            for r in 0..N {
                if v[r] == 0.0 {
                    continue;
                }
                for c in 0..N {
                    acc[r][c] += var * v[r] * v[c];
                }
            }
        }
    }
    out
}

/// The parameters that can be solved at all: zero and collinear columns removed one at a
/// time, each with its reason.
fn structural(
    sys: &System,
    prior: &[f64; N],
    scale: &[f64; N],
) -> ([bool; N], Vec<(usize, String)>) {
    let mut active = [true; N];
    let mut refused = Vec::new();
    loop {
        match lsq::solve(sys, &active, prior, scale, [1.0, 1.0]) {
            Ok(_) => return (active, refused),
            Err(Degenerate::Zero(j)) => {
                active[j] = false;
                refused.push((
                    j,
                    "its regressor column is zero over the run: the motion never exercises it"
                        .to_string(),
                ));
            }
            Err(Degenerate::Collinear(j, partners)) => {
                active[j] = false;
                let names: Vec<&str> = partners.iter().map(|&k| BASE_NAMES[k]).collect();
                refused.push((
                    j,
                    format!(
                        "the run cannot separate it from {} (regressor condition number above {:e})",
                        if names.is_empty() { "the others".to_string() } else { names.join(", ") },
                        lsq::COND_LIMIT
                    ),
                ));
            }
        }
    }
}

fn residuals(sys: &System, p: &[f64; N]) -> Vec<f64> {
    sys.rows
        .iter()
        .zip(&sys.b)
        .map(|(r, b)| b - regressor::dot(r, p))
        .collect()
}

/// Σ r² / Σ b² per joint, summed: each joint's misfit relative to its own torque, so that a
/// passive joint's rows count as much as the driven one's.
fn weighted_rss(sys: &System, p: &[f64; N]) -> f64 {
    let r = residuals(sys, p);
    let mut num = [0.0; 2];
    let mut den = [0.0; 2];
    for ((e, b), &j) in r.iter().zip(&sys.b).zip(&sys.joint) {
        num[usize::from(j)] += e * e;
        den[usize::from(j)] += b * b;
    }
    num[0] / den[0].max(f64::MIN_POSITIVE) + num[1] / den[1].max(num[1]).max(f64::MIN_POSITIVE)
}

/// Per joint: RMS residual, RMS torque.
fn rms_by_joint(sys: &System, r: &[f64]) -> ([f64; 2], [f64; 2]) {
    let (mut e2, mut b2, mut n) = ([0.0; 2], [0.0; 2], [0usize; 2]);
    for ((e, b), &j) in r.iter().zip(&sys.b).zip(&sys.joint) {
        let j = usize::from(j);
        e2[j] += e * e;
        b2[j] += b * b;
        n[j] += 1;
    }
    let rms = |s: f64, n: usize| (s / n.max(1) as f64).sqrt();
    (
        [rms(e2[0], n[0]), rms(e2[1], n[1])],
        [rms(b2[0], n[0]), rms(b2[1], n[1])],
    )
}

/// The weighted fit with the excitation rule, then the result document.
#[allow(clippy::too_many_arguments)]
fn fit(
    sys: &System,
    instants: &[Instant],
    prior: &PendulumParams,
    prior_p: &[f64; N],
    scale: &[f64; N],
    opts: &IdentifyOptions,
    u2_recorded: bool,
    delay: f64,
) -> Result<Identification, IdentifyError> {
    let (mut active, mut refused) = structural(sys, prior_p, scale);
    let (sol, std_err) = loop {
        let plain = lsq::solve(sys, &active, prior_p, scale, [1.0, 1.0]).map_err(internal)?;
        let r = residuals(sys, &plain.p);
        let (rms, _) = rms_by_joint(sys, &r);
        // Each joint's rows by the inverse of its residual variance; a joint fitted to
        // rounding (a passive joint of a noiseless simulation) is floored.
        let floor = 1e-9 * rms[0].max(rms[1]).max(f64::MIN_POSITIVE);
        let sigma = [rms[0].max(floor), rms[1].max(floor)];
        let w = [1.0 / (sigma[0] * sigma[0]), 1.0 / (sigma[1] * sigma[1])];
        let sol = lsq::solve(sys, &active, prior_p, scale, w).map_err(internal)?;
        let r = residuals(sys, &sol.p);
        let m = active.iter().filter(|a| **a).count();
        let mut chi2 = 0.0;
        let mut tau: f64 = 1.0;
        for j in 0..2u8 {
            let e: Vec<f64> = r
                .iter()
                .zip(&sys.joint)
                .filter(|(_, jj)| **jj == j)
                .map(|(e, _)| e / sigma[usize::from(j)])
                .collect();
            chi2 += e.iter().map(|v| v * v).sum::<f64>();
            tau = tau.max(lsq::autocorrelation_time(&e));
        }
        let s2 = chi2 / (sys.rows.len() - m).max(1) as f64;
        let se: [f64; N] =
            std::array::from_fn(|j| (s2 * tau * sol.inv_gram_diag[j]).max(0.0).sqrt());
        // The least determined parameter beyond the limit goes back to its prior.
        // A parameter's scale: the larger of the prior's and the estimate's magnitude, or
        // the floor (a friction the prior lacks is judged against what the run found).
        let judge: [f64; N] = std::array::from_fn(|j| scale[j].max(sol.p[j].abs()));
        let worst = (0..N)
            .filter(|&j| active[j] && se[j] > opts.rel_std_limit * judge[j])
            .max_by(|&a, &b| (se[a] / judge[a]).total_cmp(&(se[b] / judge[b])));
        match worst {
            Some(j) => {
                active[j] = false;
                refused.push((
                    j,
                    format!(
                        "its standard error {:.3e} is {:.0} % of its scale {:.3e} (limit {:.0} %): the run does not excite it enough",
                        se[j],
                        100.0 * se[j] / judge[j],
                        judge[j],
                        100.0 * opts.rel_std_limit
                    ),
                ));
            }
            None => break (sol, se),
        }
    };
    let unexcited: Vec<(String, String)> = refused
        .iter()
        .map(|(j, r)| (BASE_NAMES[*j].to_string(), r.clone()))
        .collect();
    if RIGID.iter().any(|j| !active[*j]) {
        return Err(IdentifyError::NotExcited(unexcited));
    }
    let params = map::params_of(prior, &sol.p).map_err(IdentifyError::NotPhysical)?;
    let r = residuals(sys, &sol.p);
    let (rms_residual_nm, rms_torque_nm) = rms_by_joint(sys, &r);
    let base = (0..N)
        .map(|j| BaseEstimate {
            name: BASE_NAMES[j].to_string(),
            meaning: regressor::MEANINGS[j].to_string(),
            prior: prior_p[j],
            value: sol.p[j],
            std_err: active[j].then_some(std_err[j]),
            identified: active[j],
            reason: refused
                .iter()
                .find(|(k, _)| *k == j)
                .map(|(_, r)| r.clone()),
        })
        .collect();
    let every = instants.len().div_ceil(opts.series_points).max(1);
    let series = instants
        .iter()
        .step_by(every)
        .map(|i| FitPoint {
            t: i.t,
            u1: i.b[0],
            u1_fit: regressor::dot(&i.rows[0], &sol.p),
            u2: i.b[1],
            u2_fit: regressor::dot(&i.rows[1], &sol.p),
        })
        .collect();
    let mut held_at_prior: Vec<String> = map::HELD.iter().map(|s| s.to_string()).collect();
    held_at_prior.extend(refused.iter().map(|(j, _)| BASE_NAMES[*j].to_string()));
    Ok(Identification {
        base,
        params,
        held_at_prior,
        condition_number: sol.cond,
        rms_residual_nm,
        rms_torque_nm,
        delay_s: delay,
        joint2_torque_recorded: u2_recorded,
        rows: sys.rows.len(),
        series,
    })
}

fn internal(e: Degenerate) -> IdentifyError {
    IdentifyError::Invalid(format!(
        "the regressor degenerated after the structural check: {e:?}"
    ))
}

#[cfg(test)]
mod tests;
