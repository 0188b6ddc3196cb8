//! The model (eqs. 1–12 with the general terms), RK4, linearization (eqs. 13–20),
//! DARE/LQR (eqs. 26–30) and the EKF (eqs. 31–44), on numpy arrays.
//!
//! States here are pendulab's absolute `[θ1, ω1, θ2, ω2]` (from the horizontal), as in
//! every document; [`crate::plants`] is the place that speaks RealAIGym's relative state.

use nalgebra::SMatrix;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pendulab_control::ekf::Ekf as CoreEkf;
use pendulab_control::integrate::advance;
use pendulab_control::{equilibrium, linear, lqr, Mat4, Model, Vec2, Vec4};
use pendulab_protocol::merge_patch::merge_patch;
use pendulab_protocol::{EkfSpec, PendulumParams, PlantParams, Validate};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{matrix, scalar, vector};
use crate::doc::{from_value, json_text, to_py};
use crate::errors::{field_error, input_error, validation, DesignError};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyModel>()?;
    m.add_class::<PyEkf>()?;
    m.add_function(wrap_pyfunction!(dare, m)?)?;
    m.add_function(wrap_pyfunction!(lqr_gain, m)?)?;
    Ok(())
}

/// Parameters from a dict of the general model's members over Table 1's (the paper's)
/// defaults; `plant` applies a simulated truth's rules (damping and friction may be < 0).
pub(crate) fn params_from(
    obj: Option<&Bound<'_, PyAny>>,
    what: &str,
    plant: bool,
) -> PyResult<PendulumParams> {
    let mut doc = serde_json::to_value(PendulumParams::default())
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    if let Some(obj) = obj {
        let text = json_text(obj, what)?;
        let patch: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| field_error(what, format!("must be JSON: {e}")))?;
        if !patch.is_object() {
            return Err(field_error(what, "must be an object of parameters"));
        }
        merge_patch(&mut doc, &patch);
    }
    let p: PendulumParams = from_value(doc, what)?;
    let mut e = pendulab_protocol::ValidationErrors::new();
    if plant {
        PlantParams(p).validate_into(what, &mut e);
    } else {
        p.validate_into(what, &mut e);
    }
    if !e.is_empty() {
        return Err(validation(&e));
    }
    Ok(p)
}

pub(crate) fn vec_out<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

pub(crate) fn mat_out<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &SMatrix<f64, R, C>,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(i, j)| m[(i, j)]).into_pyarray(py)
}

fn mat4_in(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<Mat4> {
    let rows = matrix::<4, 4>(obj, field)?;
    Ok(Mat4::from_fn(|i, j| rows[i][j]))
}

/// (F, G) as numpy arrays.
type Jacobians<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

/// The pendulum's dynamics f(x, u), built once from its parameters.
///
/// ``Model(params=None, *, plant=False)``: ``params`` is a dict of the general model's
/// members (m1, m2, l1, l2, d1, d2, g, i_o1, i_g2, r1, r2, cf1, cf2, cf_k, ir, gr) over the
/// paper's Table 1; ``plant=True`` checks it as a simulated truth (damping and friction
/// may be negative). A broken rule raises ``ConfigError`` naming ``params.<member>``.
#[pyclass(name = "Model", module = "pendulab.core", frozen)]
#[derive(Clone)]
pub(crate) struct PyModel {
    pub(crate) model: Model,
}

#[pymethods]
impl PyModel {
    #[new]
    #[pyo3(signature = (params=None, *, plant=false))]
    fn new(params: Option<&Bound<'_, PyAny>>, plant: bool) -> PyResult<Self> {
        Ok(Self {
            model: Model::new(&params_from(params, "params", plant)?),
        })
    }

    /// The parameters, every member resolved, as a dict.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.model.params)
    }

    /// ẋ = f(x, u) (eqs. 1–2 in the general form) at the absolute state x.
    fn f<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: f64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = Vec4::from(vector::<4>(x, "x")?);
        let dx = self.model.f(&x, scalar(u, "u")?);
        Ok(vec_out(py, dx.as_slice()))
    }

    /// One period of classical RK4 with u held (`substeps` steps of dt/substeps).
    #[pyo3(signature = (x, u, dt, substeps=1))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: f64,
        dt: f64,
        substeps: u32,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = Vec4::from(vector::<4>(x, "x")?);
        let dt = scalar(dt, "dt")?;
        if dt <= 0.0 {
            return Err(input_error("dt", "must be > 0"));
        }
        if substeps == 0 {
            return Err(input_error("substeps", "must be >= 1"));
        }
        let next = advance(&self.model, &x, scalar(u, "u")?, dt, substeps);
        Ok(vec_out(py, next.as_slice()))
    }

    /// (F, G) = (∂f/∂x, ∂f/∂u) at (x, u), analytic.
    fn jacobians<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: f64,
    ) -> PyResult<Jacobians<'py>> {
        let x = Vec4::from(vector::<4>(x, "x")?);
        let (f, g) = self.model.jacobians(&x, scalar(u, "u")?);
        Ok((mat_out(py, &f), vec_out(py, g.as_slice())))
    }

    /// Total mechanical energy at x (J), zero at θ1 = θ2 = 0 (both links horizontal).
    fn energy(&self, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.model.energy(&Vec4::from(vector::<4>(x, "x")?)))
    }

    /// The torque u0(θ1) that holds the upright equilibrium at θ1 (eq. 22).
    fn u0(&self, theta1: f64) -> PyResult<f64> {
        Ok(equilibrium::u0(&self.model, scalar(theta1, "theta1")?))
    }

    /// The linear model at the upright equilibrium θ1, sampled at ts (eqs. 13–20): a dict
    /// of ``theta1, x0, u0, F, G, Phi, Gamma, H``.
    fn linearize<'py>(
        &self,
        py: Python<'py>,
        theta1: f64,
        ts: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let theta1 = scalar(theta1, "theta1")?;
        if scalar(ts, "ts")? <= 0.0 {
            return Err(input_error("ts", "must be > 0"));
        }
        let lin = linear::linearize(&self.model, theta1, ts).map_err(crate::errors::control)?;
        let d = PyDict::new(py);
        d.set_item("theta1", lin.theta1)?;
        d.set_item("x0", vec_out(py, lin.x0.as_slice()))?;
        d.set_item("u0", lin.u0)?;
        d.set_item("F", mat_out(py, &lin.f))?;
        d.set_item("G", vec_out(py, lin.g.as_slice()))?;
        d.set_item("ts", lin.ts)?;
        d.set_item("Phi", mat_out(py, &lin.phi))?;
        d.set_item("Gamma", vec_out(py, lin.gamma.as_slice()))?;
        d.set_item("H", mat_out(py, &pendulab_control::h_matrix()))?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let p = &self.model.params;
        format!(
            "Model(m1={}, m2={}, l1={}, l2={}, d1={}, d2={}, g={})",
            p.m1, p.m2, p.l1, p.l2, p.d1, p.d2, p.g
        )
    }
}

/// The stabilizing solution X of X = AᵀXA − AᵀXB(R + BᵀXB)⁻¹BᵀXA + Q with G = BR⁻¹Bᵀ, by
/// structure-preserving doubling; returns ``(X, iterations)``.
#[pyfunction]
fn dare<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    g: &Bound<'py, PyAny>,
    q: &Bound<'py, PyAny>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, usize)> {
    let (a, g, q) = (mat4_in(a, "a")?, mat4_in(g, "g")?, mat4_in(q, "q")?);
    let (x, n) = lqr::dare_sda(&a, &g, &q).map_err(|e| DesignError::new_err(e.to_string()))?;
    Ok((mat_out(py, &x), n))
}

/// The discrete LQR of (Φ, Γ) with weights Q1 (4×4) and Q2 (scalar) (eqs. 26–30): a dict
/// of ``K`` (4,), ``S`` (4, 4), ``residual`` and ``iterations``.
#[pyfunction]
#[pyo3(name = "lqr")]
fn lqr_gain<'py>(
    py: Python<'py>,
    phi: &Bound<'py, PyAny>,
    gamma: &Bound<'py, PyAny>,
    q1: &Bound<'py, PyAny>,
    q2: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let phi = mat4_in(phi, "phi")?;
    let gamma = Vec4::from(vector::<4>(gamma, "gamma")?);
    let q1 = mat4_in(q1, "q1")?;
    if scalar(q2, "q2")? <= 0.0 {
        return Err(input_error("q2", "must be > 0"));
    }
    let d = lqr::lqr(&phi, &gamma, &q1, q2).map_err(|e| DesignError::new_err(e.to_string()))?;
    let out = PyDict::new(py);
    out.set_item("K", vec_out(py, d.k.as_slice()))?;
    out.set_item("S", mat_out(py, &d.s))?;
    out.set_item("residual", d.residual)?;
    out.set_item("iterations", d.iterations)?;
    Ok(out)
}

/// The LQG design's extended Kalman filter (eqs. 31–44).
///
/// ``Ekf(x0, ts, spec=None)``: ``spec`` is the EKF document ``{"p0", "q", "r"}``
/// (the paper's eq. 43 when absent).
#[pyclass(name = "Ekf", module = "pendulab.core")]
pub(crate) struct PyEkf {
    ekf: CoreEkf,
}

#[pymethods]
impl PyEkf {
    #[new]
    #[pyo3(signature = (x0, ts, spec=None))]
    fn new(x0: &Bound<'_, PyAny>, ts: f64, spec: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let x0 = Vec4::from(vector::<4>(x0, "x0")?);
        if scalar(ts, "ts")? <= 0.0 {
            return Err(input_error("ts", "must be > 0"));
        }
        let spec: EkfSpec = match spec {
            Some(s) => crate::doc::from_py(s, "spec")?,
            None => EkfSpec::default(),
        };
        let mut e = pendulab_protocol::ValidationErrors::new();
        e.covariance("spec.p0", &spec.p0, false);
        e.covariance("spec.q", &spec.q, false);
        e.covariance("spec.r", &spec.r, true);
        if !e.is_empty() {
            return Err(validation(&e));
        }
        Ok(Self {
            ekf: CoreEkf::new(x0, &spec, ts),
        })
    }

    /// One period: predict with the last command u_prev, correct with the measured angles
    /// y = [θ1, θ2]; returns x̂.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        model: &PyModel,
        u_prev: f64,
        y: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let y = Vec2::from(vector::<2>(y, "y")?);
        let x = self.ekf.step(&model.model, scalar(u_prev, "u_prev")?, &y);
        Ok(vec_out(py, x.as_slice()))
    }

    /// The estimate x̂.
    #[getter]
    fn x<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vec_out(py, self.ekf.x.as_slice())
    }

    /// The estimate's covariance P.
    #[getter(P)]
    fn p<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_out(py, &self.ekf.p)
    }
}
