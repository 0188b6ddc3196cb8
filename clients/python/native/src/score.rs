//! RealAIGym's performance boards: the metrics and RealAI score of one trajectory
//! (`control/src/benchmark`), on numpy arrays of RealAIGym's relative states.

use std::str::FromStr;

use pendulab_control::benchmark::board::{Board, BoardName};
use pendulab_control::benchmark::trajectory::{RelState, Row, Trajectory};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::vec_any;
use crate::errors::{field_error, input_error};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(score, m)?)?;
    Ok(())
}

/// The metrics and the RealAI score of a trajectory on a performance board (``sim-v1``,
/// ``sim-v2``): ``t`` (N,) strictly increasing times, ``x`` (N, 4) RealAIGym states
/// ``[q1, q2, q̇1, q̇2]``, ``u`` (N,) shoulder torques (the elbow is passive). Returns a
/// dict of every metric and ``score``.
#[pyfunction]
fn score<'py>(
    py: Python<'py>,
    board: &str,
    t: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let name = BoardName::from_str(board).map_err(|e| field_error("board", e.to_string()))?;
    let t = vec_any(t, "t")?;
    let u = vec_any(u, "u")?;
    let xs = states(x, t.len())?;
    if u.len() != t.len() {
        return Err(input_error(
            "u",
            format!("must have shape ({},) as t, got ({},)", t.len(), u.len()),
        ));
    }
    let rows: Vec<Row> = (0..t.len())
        .map(|k| Row {
            t_s: t[k],
            x: RelState::from_array(xs[k]),
            u_nm: [u[k], 0.0],
        })
        .collect();
    let traj = Trajectory::new(rows).map_err(|e| input_error("trajectory", e))?;
    let (m, s) = py
        .detach(|| Board::new(name).score_trajectory(&traj))
        .map_err(|e| field_error("board", e.to_string()))?;
    let d = PyDict::new(py);
    d.set_item("board", name.as_str())?;
    d.set_item("score", s)?;
    d.set_item("swingup_time_s", m.swingup_time_s)?;
    d.set_item("success", m.success)?;
    d.set_item("max_tau_nm", m.max_tau_nm)?;
    d.set_item("energy_j", m.energy_j)?;
    d.set_item("integrated_tau_nm_s", m.integrated_tau_nm_s)?;
    d.set_item("torque_cost", m.torque_cost)?;
    d.set_item("tau_smoothness_nm", m.tau_smoothness_nm)?;
    d.set_item("velocity_cost", m.velocity_cost)?;
    d.set_item("uptime_s", m.uptime_s)?;
    d.set_item("swingups", m.swingups)?;
    Ok(d)
}

/// An (N, 4) float64 array of states.
fn states(x: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<[f64; 4]>> {
    use numpy::{PyArray2, PyArrayMethods};
    let a = x
        .cast::<PyArray2<f64>>()
        .map_err(|_| input_error("x", format!("must be a float64 array of shape ({n}, 4)")))?;
    let ro = a.readonly();
    let v = ro.as_array();
    if v.shape() != [n, 4] {
        return Err(input_error(
            "x",
            format!(
                "must have shape ({n}, 4) (one row per t), got {:?}",
                v.shape()
            ),
        ));
    }
    Ok(v.rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect())
}
