//! pendulab's core for Python: the native module `pendulab._native`, which the Python
//! package re-exports as `pendulab.core` (built by maturin from `pip install ./clients/python`).
//!
//! Every entry point reads the same documents the CLI and the server read (a run
//! configuration, a study request), through the protocol crate's serde types and its
//! `Validate` rules, so a field is named the same way in a Python exception as in a 422.
//! Long work (a run, a batch, a chunk of study points, a vector step) runs with the
//! interpreter detached, so other Python threads go on.
//!
//! # Layout
//! - [`errors`]: the exception classes and the conversions that name a field.
//! - [`doc`]: documents in and out (a dict or a JSON string in, a dict out).
//! - [`arrays`]: numpy inputs checked for shape, dtype and finiteness.
//! - [`model`]: the model, RK4, linearization, DARE/LQR, the EKF.
//! - [`runs`]: closed-loop runs: one, a batch, and a run whose torque a Python policy gives.
//! - [`plants`]: N plants stepped in one call, in RealAIGym's coordinates (the Gymnasium
//!   environments' engine).
//! - [`studies`]: a study request's points, by index, and its summary.
//! - [`score`]: the RealAIGym leaderboard scorer.

mod arrays;
mod doc;
mod errors;
mod model;
mod plants;
mod runs;
mod score;
mod studies;

use pyo3::prelude::*;

/// The native module; `pendulab.core` documents and re-exports it.
#[pymodule]
#[pyo3(name = "_native")]
fn pendulab_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    doc::register(m)?;
    model::register(m)?;
    runs::register(m)?;
    plants::register(m)?;
    studies::register(m)?;
    score::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
