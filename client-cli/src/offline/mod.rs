//! What the CLI computes without a server: the paper's analyses and simulations, the
//! configuration they start from, and the files they write (CSV, plots).
//!
//! # Layout
//! Each module imports only from those listed above it (and the crate's [`crate::assign`],
//! [`crate::output`]); nothing here talks to a server.
//! - [`args`]: the clap types of `analyze` and `simulate`, and the preset, `--controller`
//!   and `--set` every configuration built here starts from.
//! - [`config`]: preset + `--controller` + `--set` → a validated
//!   [`pendulab_protocol::RunConfig`].
//! - [`csv`]: the per-step CSV format (header and rows).
//! - [`plot`]: the three-panel PNG of θ1 with its reference, θ2 and u (the paper's Figs. 5, 6).
//! - [`metric`]: the per-point quantities of a design study, and their aggregation.
//! - [`study_plot`]: a study's heatmap (two axes, infeasible cells crossed) and line plot.
//! - [`analyze`]: `pendulab analyze`: the linear analysis at an equilibrium, as JSON or a table.
//! - [`simulate`]: `pendulab simulate`: runs a maneuver, streams CSV, keeps a plot's worth of
//!   samples, prints the [`pendulab_protocol::RunSummary`].

pub mod args;
pub mod config;

pub mod csv;
pub mod metric;
pub mod plot;

pub mod study_plot;

pub mod analyze;
pub mod simulate;
