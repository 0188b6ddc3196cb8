//! Closed-loop runs of a run configuration (the document the CLI's `--config` and a
//! session take), with every perturbation it can carry: a separate plant truth, the
//! actuator's response and noise, the sensor's noise and delay, torque pulses.
//!
//! - `simulate`: one run, as `pendulab simulate` runs it (`closed_loop::simulate`).
//! - `simulate_batch`: many, on a pool of threads, the interpreter detached.
//! - `run_policy`: one run whose torque a Python callable gives each period: the loop of
//!   an external-controller session (`LoopCore::begin_step`/`finish_step`), offline. The
//!   callable sees what an external controller on a server sees, the EKF estimate x̂_k,
//!   in RealAIGym's relative coordinates.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1};
use pendulab_control::benchmark::trajectory::RelState;
use pendulab_control::closed_loop::{
    simulate as core_simulate, step_count, LoopCore, SummaryBuilder,
};
use pendulab_control::plant::SimPlant;
use pendulab_control::Vec4;
use pendulab_protocol::{ControllerSpec, RunConfig, RunSummary, Sample};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::doc::{run_config, to_py};
use crate::errors::{control, field_error, input_error};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_batch, m)?)?;
    m.add_function(wrap_pyfunction!(run_policy, m)?)?;
    Ok(())
}

/// The samples of a run as a dict of arrays: `k`, `t`, `u` (N,), `x`, `x_hat`, `r` (N, 4),
/// `y` (N, 2); x is pendulab's absolute state.
fn samples_out<'py>(py: Python<'py>, s: &[Sample]) -> PyResult<Bound<'py, PyDict>> {
    let n = s.len();
    let d = PyDict::new(py);
    let col = |f: &dyn Fn(&Sample) -> f64| -> Vec<f64> { s.iter().map(f).collect() };
    d.set_item(
        "k",
        PyArray1::from_vec(py, s.iter().map(|x| x.k).collect::<Vec<u64>>()),
    )?;
    d.set_item("t", PyArray1::from_vec(py, col(&|x| x.t)))?;
    d.set_item("u", PyArray1::from_vec(py, col(&|x| x.u)))?;
    let m4 = |f: &dyn Fn(&Sample) -> [f64; 4]| Array2::from_shape_fn((n, 4), |(i, j)| f(&s[i])[j]);
    d.set_item("x", m4(&|x| x.x).into_pyarray(py))?;
    d.set_item("x_hat", m4(&|x| x.x_hat).into_pyarray(py))?;
    d.set_item("r", m4(&|x| x.r).into_pyarray(py))?;
    d.set_item(
        "y",
        Array2::from_shape_fn((n, 2), |(i, j)| s[i].y[j]).into_pyarray(py),
    )?;
    Ok(d)
}

fn run_one(
    cfg: &RunConfig,
    keep: bool,
) -> Result<(RunSummary, Vec<Sample>), pendulab_control::ControlError> {
    let mut samples = Vec::new();
    if keep {
        samples.reserve(step_count(cfg) as usize);
    }
    let summary = core_simulate(cfg, |s| {
        if keep {
            samples.push(*s)
        }
    })?;
    Ok((summary, samples))
}

/// Runs a configuration to its end (or its fault) on the simulated plant. Returns
/// ``(summary, samples)``; ``samples`` is a dict of arrays, or ``None`` with
/// ``samples=False``.
#[pyfunction]
#[pyo3(signature = (config, *, samples=true))]
fn simulate<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    samples: bool,
) -> PyResult<(Bound<'py, PyAny>, Option<Bound<'py, PyDict>>)> {
    let cfg = run_config(config)?;
    let (summary, rows) = py.detach(|| run_one(&cfg, samples)).map_err(control)?;
    let s = if samples {
        Some(samples_out(py, &rows)?)
    } else {
        None
    };
    Ok((to_py(py, &summary)?, s))
}

/// Runs many configurations on `threads` threads (0: one per core), the interpreter
/// detached. Returns the summaries in order, and with ``samples=True`` each run's sample
/// dict as well (a list of ``(summary, samples)``). A configuration that breaks a rule
/// raises ``ConfigError`` naming ``[i].<field>`` before any run starts.
#[pyfunction]
#[pyo3(signature = (configs, *, threads=0, samples=false))]
fn simulate_batch<'py>(
    py: Python<'py>,
    configs: &Bound<'py, PyList>,
    threads: usize,
    samples: bool,
) -> PyResult<Bound<'py, PyList>> {
    let mut cfgs = Vec::with_capacity(configs.len());
    for (i, c) in configs.iter().enumerate() {
        cfgs.push(run_config(&c).map_err(|e| prefix_error(py, e, i))?);
    }
    let results = py.detach(|| {
        use rayon::prelude::*;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("pendulab-py-batch-{i}"))
            .build()
            .map_err(|e| e.to_string())?;
        Ok::<_, String>(pool.install(|| {
            cfgs.par_iter()
                .map(|c| run_one(c, samples))
                .collect::<Vec<_>>()
        }))
    });
    let results = results.map_err(pyo3::exceptions::PyRuntimeError::new_err)?;
    let out = PyList::empty(py);
    for r in results {
        let (summary, rows) = r.map_err(control)?;
        if samples {
            out.append((to_py(py, &summary)?, samples_out(py, &rows)?))?;
        } else {
            out.append(to_py(py, &summary)?)?;
        }
    }
    Ok(out)
}

/// The i-th configuration's error, its fields named `[i].field`.
fn prefix_error(py: Python<'_>, e: PyErr, i: usize) -> PyErr {
    let pairs: Option<Vec<(String, String)>> = e
        .value(py)
        .getattr("errors")
        .ok()
        .and_then(|v| v.extract().ok());
    match pairs {
        Some(p) => crate::errors::config_error(
            &p.into_iter()
                .map(|(f, m)| {
                    (
                        if f.is_empty() {
                            format!("[{i}]")
                        } else {
                            format!("[{i}].{f}")
                        },
                        m,
                    )
                })
                .collect::<Vec<_>>(),
        ),
        None => e,
    }
}

/// Runs a configuration whose controller is ``{"kind": "external", …}`` with ``policy``
/// as the external controller: each period ``policy(obs)`` with ``obs`` = x̂_k as
/// RealAIGym's ``[q1, q2, q̇1, q̇2]`` (a float64 array of 4) returns the shoulder torque
/// (a float, or an array of one), limited by ``loop.u_max`` as any law's. Returns
/// ``(summary, samples)`` as :func:`simulate`. The policy's exception ends the run and is
/// raised; a torque that is not a finite number raises ``InputError`` naming the step.
#[pyfunction]
#[pyo3(signature = (config, policy, *, samples=true))]
fn run_policy<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    policy: &Bound<'py, PyAny>,
    samples: bool,
) -> PyResult<(Bound<'py, PyAny>, Option<Bound<'py, PyDict>>)> {
    let cfg = run_config(config)?;
    if !matches!(cfg.controller, ControllerSpec::External(_)) {
        return Err(field_error(
            "controller.kind",
            "must be \"external\" for a policy run (the policy is the external controller)",
        ));
    }
    if !policy.is_callable() {
        return Err(input_error("policy", "must be callable: obs -> torque"));
    }
    let mut core = LoopCore::new(&cfg).map_err(control)?;
    let mut plant = SimPlant::new(&cfg);
    let mut summary = SummaryBuilder::new(&cfg);
    let mut rows = Vec::new();
    for _ in 0..step_count(&cfg) {
        let Ok(obs) = core.begin_step(&mut plant) else {
            summary.diverged("plant error");
            break;
        };
        let rel = RelState::from_absolute(&Vec4::from(obs.x_hat)).to_array();
        // A fresh array each period: the policy may keep what it was given.
        let x = PyArray1::from_slice(py, &rel);
        let u = torque_of(&policy.call1((x,))?, obs.k)?;
        let Ok(out) = core.finish_step(&mut plant, Some(u)) else {
            summary.diverged("plant error");
            break;
        };
        summary.push(&out.sample, out.saturated);
        if samples {
            rows.push(out.sample);
        }
        if let Some(reason) = out.fault {
            summary.diverged(reason);
            break;
        }
    }
    let s = if samples {
        Some(samples_out(py, &rows)?)
    } else {
        None
    };
    Ok((to_py(py, &summary.finish())?, s))
}

/// A policy's answer as a torque: a number, or an array/sequence of exactly one.
pub(crate) fn torque_of(v: &Bound<'_, PyAny>, k: u64) -> PyResult<f64> {
    let u = match v.extract::<f64>() {
        Ok(u) => u,
        Err(_) => {
            let a = crate::arrays::vec_any(v, "policy(obs)")?;
            if a.len() != 1 {
                return Err(input_error(
                    "policy(obs)",
                    format!("must be a torque: one number, got {} at step {k}", a.len()),
                ));
            }
            a[0]
        }
    };
    if !u.is_finite() {
        return Err(input_error(
            "policy(obs)",
            format!("must be a finite torque, got {u} at step {k}"),
        ));
    }
    Ok(u)
}
