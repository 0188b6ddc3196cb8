//! N pendubots stepped in one call, in RealAIGym's coordinates: the engine of the
//! Gymnasium environments (`pendulab.gym`).
//!
//! Each plant has its own model (domain randomisation draws one per episode), its own
//! state and step count, and its own seeded noise stream. A step, for every plant i:
//!
//! ```text
//! u_i  = clip(a_i + σ_u·N(0, 1), −limit, limit)          (torque noise, then the limit:
//!                                                          RealAIGym's robustness rule)
//! x_i ← RK4(f_i, x_i, u_i + pulses at O, pulses at A, dt, substeps)
//! obs_i = rel(x_{max(k−n, 0)}) + σ_obs ⊙ N(0, I)          (rel: realaigym.md §5; a delay
//!                                                          of n steps, RealAIGym's
//!                                                          robustness rule: the start
//!                                                          state before that)
//! r_i  = −(eᵀ Q e + R u_i²),  e = [wrap(q1 − π), wrap(q2), q̇1, q̇2]
//! term_i = x_i not finite, or |q̇1| or |q̇2| > the speed limit
//! ```
//!
//! The reward is the quadratic cost to RealAIGym's goal (upright at rest), the form of
//! their LQR and the cost their trained policies are scored near; Q and R are arguments.

use std::collections::VecDeque;
use std::f64::consts::PI;

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyUntypedArray};
use pendulab_control::benchmark::trajectory::RelState;
use pendulab_control::integrate::{advance, advance_with_joint_a};
use pendulab_control::noise::Rng;
use pendulab_control::{Model, Vec4};
use pendulab_protocol::{DisturbanceSpec, Validate};
use pyo3::prelude::*;

use crate::arrays::{scalar, vector};
use crate::errors::{input_error, validation};
use crate::model::params_from;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Plants>()?;
    Ok(())
}

/// Plant i's noise stream of `seed`: the first 64 are xoshiro jumps of one seed (never
/// overlapping); past them the seed is mixed with i instead (a jump per plant would cost
/// O(n²) draws for a large vector).
fn plant_rng(seed: u64, i: usize) -> Rng {
    if i < 64 {
        Rng::stream(seed, i as u32)
    } else {
        Rng::new(seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }
}

/// Wraps an angle to [−π, π).
#[inline]
fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// (obs (n, 4), reward (n,), terminated (n,)).
type VectorStep<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
);

/// N plants, one call a step (see the module doc).
///
/// ``Plants(n, params=None, *, dt=0.002, substeps=1, torque_limit=6.0, torque_noise=0.0,
/// obs_noise=(0, 0, 0, 0), disturbance=None, q=(10, 10, 0.1, 0.1), r=0.01,
/// speed_limit=50.0, delay_steps=0, seed=0)``: ``params`` is the general model's members over Table 1,
/// checked as a simulated truth; ``disturbance`` the run document's
/// ``{"pulses": [...]}``, timed from each plant's reset.
#[pyclass(name = "Plants", module = "pendulab.core")]
pub(crate) struct Plants {
    models: Vec<Model>,
    x: Vec<Vec4>,
    k: Vec<u64>,
    rng: Vec<Rng>,
    dt: f64,
    substeps: u32,
    limit: f64,
    torque_noise: f64,
    obs_noise: [f64; 4],
    disturbance: DisturbanceSpec,
    q: [f64; 4],
    r: f64,
    speed_limit: f64,
    /// The observation's delay n (steps), and each plant's last n + 1 relative states.
    delay: usize,
    history: Vec<VecDeque<[f64; 4]>>,
}

impl Plants {
    fn check_index(&self, i: usize) -> PyResult<()> {
        if i >= self.x.len() {
            return Err(input_error(
                "i",
                format!("must be < {} (the number of plants)", self.x.len()),
            ));
        }
        Ok(())
    }

    /// One plant's period; writes its observation, returns (reward, terminated).
    #[inline]
    fn advance_one(&mut self, i: usize, a: f64, obs: &mut [f64]) -> (f64, bool) {
        let mut u = a;
        if self.torque_noise > 0.0 {
            u += self.torque_noise * self.rng[i].gaussian();
        }
        let u = u.clamp(-self.limit, self.limit);
        let model = &self.models[i];
        let x = if self.disturbance.is_empty() {
            advance(model, &self.x[i], u, self.dt, self.substeps)
        } else {
            let (at_o, at_a) = self.disturbance.torques_at(self.k[i] as f64 * self.dt);
            advance_with_joint_a(model, &self.x[i], u + at_o, at_a, self.dt, self.substeps)
        };
        self.x[i] = x;
        self.k[i] += 1;
        let rel = RelState::from_absolute(&x).to_array();
        let e = [wrap(rel[0] - PI), wrap(rel[1]), rel[2], rel[3]];
        let cost = self.q[0] * e[0] * e[0]
            + self.q[1] * e[1] * e[1]
            + self.q[2] * e[2] * e[2]
            + self.q[3] * e[3] * e[3]
            + self.r * u * u;
        let finite = rel.iter().all(|v| v.is_finite());
        let terminated =
            !finite || rel[2].abs() > self.speed_limit || rel[3].abs() > self.speed_limit;
        self.observe_into(i, &rel, obs);
        (if finite { -cost } else { f64::MIN }, terminated)
    }

    /// Plant i's observation of its newest state `rel`: the state n steps old (the
    /// episode's first before that), plus noise.
    #[inline]
    fn observe_into(&mut self, i: usize, rel: &[f64; 4], obs: &mut [f64]) {
        let seen = if self.delay == 0 {
            *rel
        } else {
            let h = &mut self.history[i];
            h.push_back(*rel);
            if h.len() > self.delay + 1 {
                h.pop_front();
            }
            h.front().copied().unwrap_or(*rel)
        };
        for j in 0..4 {
            obs[j] = seen[j];
            if self.obs_noise[j] > 0.0 {
                obs[j] += self.obs_noise[j] * self.rng[i].gaussian();
            }
        }
    }
}

#[pymethods]
impl Plants {
    #[new]
    #[pyo3(signature = (n, params=None, *, dt=0.002, substeps=1, torque_limit=6.0,
        torque_noise=0.0, obs_noise=None, disturbance=None, q=None, r=0.01,
        speed_limit=50.0, delay_steps=0, seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        n: usize,
        params: Option<&Bound<'_, PyAny>>,
        dt: f64,
        substeps: u32,
        torque_limit: f64,
        torque_noise: f64,
        obs_noise: Option<&Bound<'_, PyAny>>,
        disturbance: Option<&Bound<'_, PyAny>>,
        q: Option<&Bound<'_, PyAny>>,
        r: f64,
        speed_limit: f64,
        delay_steps: usize,
        seed: u64,
    ) -> PyResult<Self> {
        if delay_steps > 1000 {
            return Err(input_error(
                "delay_steps",
                "must satisfy 0 <= delay_steps <= 1000",
            ));
        }
        if n == 0 || n > 1 << 20 {
            return Err(input_error("n", "must satisfy 1 <= n <= 1048576"));
        }
        let model = Model::new(&params_from(params, "params", true)?);
        if !(scalar(dt, "dt")? > 0.0 && dt <= 0.05) {
            return Err(input_error("dt", "must satisfy 0 < dt <= 0.05"));
        }
        if !(1..=100).contains(&substeps) {
            return Err(input_error("substeps", "must satisfy 1 <= substeps <= 100"));
        }
        if scalar(torque_limit, "torque_limit")? <= 0.0 {
            return Err(input_error("torque_limit", "must be > 0"));
        }
        if scalar(torque_noise, "torque_noise")? < 0.0 {
            return Err(input_error("torque_noise", "must be >= 0"));
        }
        let obs_noise = match obs_noise {
            Some(o) => vector::<4>(o, "obs_noise")?,
            None => [0.0; 4],
        };
        if obs_noise.iter().any(|v| *v < 0.0) {
            return Err(input_error("obs_noise", "must be >= 0"));
        }
        let q = match q {
            Some(o) => vector::<4>(o, "q")?,
            None => [10.0, 10.0, 0.1, 0.1],
        };
        if q.iter().any(|v| *v < 0.0) || scalar(r, "r")? < 0.0 {
            return Err(input_error("q", "the weights q and r must be >= 0"));
        }
        if scalar(speed_limit, "speed_limit")? <= 0.0 {
            return Err(input_error("speed_limit", "must be > 0"));
        }
        let disturbance: DisturbanceSpec = match disturbance {
            Some(d) => crate::doc::from_py(d, "disturbance")?,
            None => DisturbanceSpec::default(),
        };
        disturbance.validate().map_err(|e| {
            let mut named = pendulab_protocol::ValidationErrors::new();
            for f in e.errors {
                named.push(format!("disturbance.{}", f.field), f.message);
            }
            validation(&named)
        })?;
        let hanging = RelState::HANGING.to_absolute();
        Ok(Self {
            models: vec![model; n],
            x: vec![hanging; n],
            k: vec![0; n],
            rng: (0..n).map(|i| plant_rng(seed, i)).collect(),
            dt,
            substeps,
            limit: torque_limit,
            torque_noise,
            obs_noise,
            disturbance,
            q,
            r,
            speed_limit,
            delay: delay_steps,
            history: vec![
                VecDeque::with_capacity(delay_steps + 1);
                if delay_steps > 0 { n } else { 0 }
            ],
        })
    }

    /// The number of plants.
    fn __len__(&self) -> usize {
        self.x.len()
    }

    /// The step, the torque limit and the model parameters of plant 0, for repr and checks.
    #[getter]
    fn dt(&self) -> f64 {
        self.dt
    }

    /// |u| ≤ torque_limit (N·m).
    #[getter]
    fn torque_limit(&self) -> f64 {
        self.limit
    }

    /// Plant i's model from a dict of parameters over Table 1 (checked as a truth).
    fn set_params(&mut self, i: usize, params: &Bound<'_, PyAny>) -> PyResult<()> {
        self.check_index(i)?;
        self.models[i] = Model::new(&params_from(Some(params), "params", true)?);
        Ok(())
    }

    /// Plant i's parameters as a dict.
    fn params<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyAny>> {
        self.check_index(i)?;
        crate::doc::to_py(py, &self.models[i].params)
    }

    /// Puts plant i at the relative state x = [q1, q2, q̇1, q̇2], its clock at 0, its noise
    /// stream reseeded when a seed is given; returns its observation.
    #[pyo3(signature = (i, x, seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        i: usize,
        x: &Bound<'py, PyAny>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.check_index(i)?;
        let rel = vector::<4>(x, "x")?;
        self.x[i] = RelState::from_array(rel).to_absolute();
        self.k[i] = 0;
        if let Some(s) = seed {
            self.rng[i] = Rng::new(s);
        }
        if let Some(h) = self.history.get_mut(i) {
            h.clear();
        }
        let mut obs = [0.0; 4];
        self.observe_into(i, &rel, &mut obs);
        Ok(PyArray1::from_slice(py, &obs))
    }

    /// The true relative states, (n, 4).
    fn states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let n = self.x.len();
        let rel: Vec<[f64; 4]> = self
            .x
            .iter()
            .map(|x| RelState::from_absolute(x).to_array())
            .collect();
        Array2::from_shape_fn((n, 4), |(i, j)| rel[i][j]).into_pyarray(py)
    }

    /// One period of plant 0 (a single environment): ``action`` is a float or a float64
    /// array of one; returns ``(obs, reward, terminated)``.
    fn step1<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, f64, bool)> {
        let a = match action.cast::<PyArray1<f64>>() {
            Ok(arr) => {
                let ro = arr.readonly();
                match ro.as_slice() {
                    Ok([v]) => *v,
                    _ => return Err(input_error("action", "must have shape (1,)")),
                }
            }
            Err(_) => action_fallback(action)?,
        };
        if !a.is_finite() {
            return Err(input_error("action", format!("must be finite, got {a}")));
        }
        let mut obs = [0.0; 4];
        let (reward, term) = self.advance_one(0, a, &mut obs);
        Ok((PyArray1::from_slice(py, &obs), reward, term))
    }

    /// One period of every plant: ``actions`` is float64 of shape (n,) or (n, 1); returns
    /// ``(obs (n, 4), reward (n,), terminated (n,))``, computed with the interpreter
    /// detached.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<VectorStep<'py>> {
        let n = self.x.len();
        // A contiguous float64 (n,) array is read in place; any other layout is copied.
        let borrowed = actions.cast::<PyArray1<f64>>().ok().map(|a| a.readonly());
        let copied: Vec<f64>;
        let a: &[f64] = match borrowed.as_ref().and_then(|ro| ro.as_slice().ok()) {
            Some(slice) if slice.len() == n => slice,
            _ => {
                copied = read_actions(actions, n)?;
                &copied
            }
        };
        if let Some(i) = a.iter().position(|v| !v.is_finite()) {
            return Err(input_error(
                "actions",
                format!("must be finite (entry {i} is {})", a[i]),
            ));
        }
        // The outputs are written here and handed to numpy as they are (no copy).
        let mut obs = vec![0.0; n * 4];
        let mut rew = vec![0.0; n];
        let mut term = vec![false; n];
        py.detach(|| {
            for i in 0..n {
                let (r, t) = self.advance_one(i, a[i], &mut obs[4 * i..4 * i + 4]);
                rew[i] = r;
                term[i] = t;
            }
        });
        let obs = Array2::from_shape_vec((n, 4), obs)
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
        Ok((
            obs.into_pyarray(py),
            PyArray1::from_vec(py, rew),
            PyArray1::from_vec(py, term),
        ))
    }
}

/// A single action that is not a float64 array of one: a number, or a named refusal.
fn action_fallback(action: &Bound<'_, PyAny>) -> PyResult<f64> {
    if let Ok(u) = action.cast::<PyUntypedArray>() {
        use numpy::PyUntypedArrayMethods;
        if u.shape() != [1] {
            return Err(input_error(
                "action",
                format!("must have shape (1,), got {:?}", u.shape()),
            ));
        }
        let dtype = u.dtype();
        // float32 is what many agents emit (and Box(float32) samples): widened exactly.
        if let Ok(a) = action.cast::<PyArray1<f32>>() {
            let ro = a.readonly();
            if let Ok([v]) = ro.as_slice() {
                return Ok(f64::from(*v));
            }
        }
        return Err(input_error(
            "action",
            format!("must have dtype float64 or float32, got {dtype}"),
        ));
    }
    action
        .extract::<f64>()
        .map_err(|_| input_error("action", "must be a number or a float array of shape (1,)"))
}

/// The vector of actions, (n,) or (n, 1), float64 (float32 widened).
fn read_actions(actions: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<f64>> {
    if let Ok(a) = actions.extract::<PyReadonlyArray1<'_, f64>>() {
        let len = a.as_array().len();
        if len != n {
            return Err(input_error(
                "actions",
                format!("must have shape ({n},), got ({len},)"),
            ));
        }
        return Ok(a.as_array().to_vec());
    }
    if let Ok(a) = actions.cast::<PyArray2<f64>>() {
        let ro = a.readonly();
        let v = ro.as_array();
        if v.shape() != [n, 1] {
            return Err(input_error(
                "actions",
                format!("must have shape ({n},) or ({n}, 1), got {:?}", v.shape()),
            ));
        }
        return Ok(v.iter().copied().collect());
    }
    if let Ok(a) = actions.cast::<PyArray2<f32>>() {
        let ro = a.readonly();
        let v = ro.as_array();
        if v.shape() != [n, 1] {
            return Err(input_error(
                "actions",
                format!("must have shape ({n},) or ({n}, 1), got {:?}", v.shape()),
            ));
        }
        return Ok(v.iter().map(|x| f64::from(*x)).collect());
    }
    if let Ok(a) = actions.extract::<PyReadonlyArray1<'_, f32>>() {
        let len = a.as_array().len();
        if len != n {
            return Err(input_error(
                "actions",
                format!("must have shape ({n},), got ({len},)"),
            ));
        }
        return Ok(a.as_array().iter().map(|x| f64::from(*x)).collect());
    }
    if let Ok(u) = actions.cast::<PyUntypedArray>() {
        use numpy::PyUntypedArrayMethods;
        return Err(input_error(
            "actions",
            format!(
                "must be float64 or float32 of shape ({n},), got dtype {} shape {:?}",
                u.dtype(),
                u.shape()
            ),
        ));
    }
    Err(input_error(
        "actions",
        format!("must be a float array of shape ({n},)"),
    ))
}
