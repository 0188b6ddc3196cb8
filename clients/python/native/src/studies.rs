//! A study request (the document `POST /api/v1/studies` takes) evaluated point by point
//! from its index, as the server's studies service does (`lab/src/studies.rs`): the same
//! `Expansion::point` and `evaluate_point`, so a point's result is the server's bit for
//! bit whichever process, machine or thread computes it. `pendulab.ray_study` hands
//! chunks of indices to Ray workers with these.

use pendulab_control::study::{evaluate_point, summarize_study, Expansion};
use pendulab_protocol::study::{PointResult, StudyRequest};
use pyo3::prelude::*;
use pyo3::types::PyList;

use crate::doc::{from_py, to_py};
use crate::errors::{control, input_error};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(study_len, m)?)?;
    m.add_function(wrap_pyfunction!(study_points, m)?)?;
    m.add_function(wrap_pyfunction!(study_summary, m)?)?;
    Ok(())
}

fn expansion(request: &Bound<'_, PyAny>) -> PyResult<(StudyRequest, Expansion)> {
    let req: StudyRequest = from_py(request, "")?;
    let e = Expansion::new(&req).map_err(control)?;
    Ok((req, e))
}

/// The number of points of a study request (validated as the server validates it).
#[pyfunction]
fn study_len(request: &Bound<'_, PyAny>) -> PyResult<u64> {
    Ok(expansion(request)?.1.len())
}

/// Points ``start`` ≤ i < ``stop`` of a study evaluated on ``threads`` threads (1: this
/// one; 0: one per core), the interpreter detached: a list of point-result dicts (the
/// server's `GET …/results?format=json` rows).
#[pyfunction]
#[pyo3(signature = (request, start, stop, *, threads=1))]
fn study_points<'py>(
    py: Python<'py>,
    request: &Bound<'py, PyAny>,
    start: u64,
    stop: u64,
    threads: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let (req, e) = expansion(request)?;
    if start > stop || stop > e.len() {
        return Err(input_error(
            "stop",
            format!(
                "must satisfy start <= stop <= {} (the points of the study)",
                e.len()
            ),
        ));
    }
    let results: Vec<PointResult> = py
        .detach(|| {
            let one = |i: u64| evaluate_point(&e.point(i), req.bisect.as_ref());
            if threads == 1 {
                Ok((start..stop).map(one).collect())
            } else {
                use rayon::prelude::*;
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map(|pool| pool.install(|| (start..stop).into_par_iter().map(one).collect()))
            }
        })
        .map_err(|err| pyo3::exceptions::PyRuntimeError::new_err(err.to_string()))?;
    to_py(py, &results)
}

/// The study's summary (its trade-offs included) from its point results in index order,
/// as the server summarizes a finished or cancelled study.
#[pyfunction]
fn study_summary<'py>(
    py: Python<'py>,
    request: &Bound<'py, PyAny>,
    results: &Bound<'py, PyList>,
) -> PyResult<Bound<'py, PyAny>> {
    let (req, _) = expansion(request)?;
    let results: Vec<PointResult> = from_py(results.as_any(), "results")?;
    to_py(py, &summarize_study(&req, &results))
}
