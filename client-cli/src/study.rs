//! `pendulab study FILE.toml`: a design study in this process (a `rayon` pool) or on a lab
//! server (`--remote`, or an explicit `--server URL` / `PENDULAB_SERVER`), with a progress
//! bar and ETA; writes the points as CSV, prints the summary, draws the plots.
//!
//! The file is a [`StudyRequest`] in TOML, with two conveniences: `base` is merged
//! (RFC 7396) over `preset` (default `table1`), so a study changes only what it names;
//! and an optional `[output]` table says what to write, relative to the file:
//!
//! ```toml
//! preset = "figure6"
//! seeds_per_point = 10
//! [base.controller]
//! kind = "lqr"
//! [[axes]]
//! param = "dwell_s"
//! from = 0.05
//! to = 1.0
//! count = 20
//! [output]
//! csv = "dwell_lqr.csv"
//! [[output.plot]]
//! kind = "line"          # or "heatmap" (first two axes)
//! file = "dwell_lqr.png"
//! metric = "max_abs_u"   # torque, max_abs_u, rms_u, cond, success, diverged, settling, abs_work
//! agg = "max"            # mean (default), max, min over the seeds and other axes
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context as _};
use clap::Args;
use pendulab_control::study::{evaluate_point, needed_torque, summarize_study, Expansion};
use pendulab_protocol::study::{csv_header, csv_row, PointResult, StudyRequest, StudySummary};
use rayon::prelude::*;
use serde::Deserialize;
use serde_json::Value;

use crate::offline::metric::{Agg, Metric};
use crate::offline::study_plot::{self, PlotKind, PlotSpec};
use crate::output::PendingFile;
use crate::remote::args::ServerArgs;
use crate::CliError;

/// The `[output]` table of a study file.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// The points as CSV (relative to the file).
    pub csv: Option<PathBuf>,
    /// The summary as JSON (relative to the file).
    pub summary: Option<PathBuf>,
    /// Plots to draw.
    #[serde(default)]
    pub plot: Vec<PlotSpec>,
}

/// A study file: the request (its `base` merged over its `preset`) and its outputs.
pub fn read_file(path: &Path) -> Result<(StudyRequest, OutputSpec), CliError> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let doc: toml::Value =
        toml::from_str(&text).map_err(|e| CliError::usage(format!("{}: {e}", path.display())))?;
    let mut doc = serde_json::to_value(doc).context("the study file as JSON")?;
    let output = match doc.as_object_mut().and_then(|m| m.remove("output")) {
        Some(o) => serde_json::from_value(o)
            .map_err(|e| CliError::usage(format!("{}: [output]: {e}", path.display())))?,
        None => OutputSpec::default(),
    };
    if let Some(m) = doc.as_object_mut() {
        if let Some(base) = m.remove("base") {
            let preset = match m.remove("preset") {
                Some(Value::String(p)) => p,
                Some(other) => {
                    return Err(CliError::usage(format!(
                        "{}: preset must be a name, not {other}",
                        path.display()
                    )))
                }
                None => "table1".into(),
            };
            let Some(cfg) = pendulab_protocol::presets::by_name(&preset) else {
                return Err(CliError::usage(format!(
                    "{}: preset must be one of {}",
                    path.display(),
                    pendulab_protocol::presets::NAMES.join(", ")
                )));
            };
            let mut merged = serde_json::to_value(cfg).context("the preset as JSON")?;
            // A controller of another kind replaces the preset's (as a session PATCH does).
            let kind = |v: &Value| v.get("controller").and_then(|c| c.get("kind")).cloned();
            if kind(&base).is_some() && kind(&base) != kind(&merged) {
                if let (Some(obj), Some(c)) = (merged.as_object_mut(), base.get("controller")) {
                    obj.insert("controller".into(), c.clone());
                }
            }
            pendulab_protocol::merge_patch::merge_patch(&mut merged, &base);
            m.insert("base".into(), merged);
        }
    }
    let req: StudyRequest = serde_json::from_value(doc)
        .map_err(|e| CliError::usage(format!("{}: {e}", path.display())))?;
    pendulab_protocol::Validate::validate(&req)?;
    Ok((req, output))
}

/// `pendulab study`.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// The study: a StudyRequest in TOML (`base` merged over `preset`), with an optional
    /// `[output]` table of files to write (see docs/studies/*.toml).
    pub file: PathBuf,
    /// Run it on the lab server (--server) instead of in this process.
    #[arg(long)]
    pub remote: bool,
    /// Worker threads of a local study; 0 = one per core.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub threads: usize,
    /// Write the points as CSV here [default: the file's [output] csv, else FILE.csv].
    #[arg(long, value_name = "FILE.csv")]
    pub csv: Option<PathBuf>,
    /// Write the summary as JSON here.
    #[arg(long, value_name = "FILE.json")]
    pub summary: Option<PathBuf>,
    /// Also draw a heatmap of --metric over the first two axes (infeasible cells crossed).
    #[arg(long, value_name = "FILE.png")]
    pub heatmap: Option<PathBuf>,
    /// Also draw --metric against the first axis, one line per value of the second.
    #[arg(long, value_name = "FILE.png")]
    pub line: Option<PathBuf>,
    /// What --heatmap and --line show.
    #[arg(long, value_enum, default_value = "torque")]
    pub metric: Metric,
    /// How --heatmap and --line combine the seeds and other axes [default: mean].
    #[arg(long, value_enum)]
    pub agg: Option<Agg>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `pendulab study`.
pub fn run(a: &StudyArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    let (req, mut output) = read_file(&a.file)?;
    let dir = a.file.parent().map(Path::to_path_buf).unwrap_or_default();
    let csv_path = a
        .csv
        .clone()
        .or_else(|| output.csv.as_ref().map(|p| dir.join(p)))
        .unwrap_or_else(|| a.file.with_extension("csv"));
    let summary_path = a
        .summary
        .clone()
        .or_else(|| output.summary.as_ref().map(|p| dir.join(p)));
    for p in &mut output.plot {
        p.file = dir.join(&p.file);
    }
    let agg = a.agg.unwrap_or(Agg::Mean);
    if let Some(f) = &a.heatmap {
        output
            .plot
            .push(PlotSpec::new(PlotKind::Heatmap, f.clone(), a.metric, agg));
    }
    if let Some(f) = &a.line {
        output
            .plot
            .push(PlotSpec::new(PlotKind::Line, f.clone(), a.metric, agg));
    }
    for p in &output.plot {
        study_plot::check(p, &req).map_err(|e| CliError::usage(e.to_string()))?;
    }
    // Every output is creatable before any work starts.
    let (csv_file, csv) = PendingFile::create(&csv_path)?;
    let t0 = std::time::Instant::now();
    let mut w = std::io::BufWriter::new(csv);
    let (results, summary) = if a.remote || crate::remote::args::server_named() {
        // The server's own CSV, as it streams it (its numbers are the stored f64s exactly).
        remote(&req, server, a.quiet, &mut w)?
    } else {
        let (results, summary) = local(&req, a.threads, a.quiet)?;
        w.write_all(csv_header(&req).as_bytes())
            .and_then(|_| {
                results
                    .iter()
                    .try_for_each(|r| w.write_all(csv_row(r).as_bytes()))
            })
            .with_context(|| format!("writing {}", csv_path.display()))?;
        (results, summary)
    };
    let wall = t0.elapsed().as_secs_f64();
    w.flush()
        .with_context(|| format!("writing {}", csv_path.display()))?;
    drop(w);
    csv_file.commit()?;
    for p in &output.plot {
        study_plot::render(p, &req, &results)?;
    }
    if let Some(path) = &summary_path {
        let (f, file) = PendingFile::create(path)?;
        serde_json::to_writer_pretty(file, &summary).context("writing the summary")?;
        f.commit()?;
    }
    if a.json {
        writeln!(
            out,
            "{}",
            serde_json::to_string(&summary).context("summary")?
        )
        .context("stdout")?;
    } else {
        print_summary(out, &req, &results, &summary, wall, &csv_path, &output.plot)
            .context("stdout")?;
    }
    Ok(())
}

/// The study in this process: every point on a pool of `threads` (0: one per core).
pub fn local(
    req: &StudyRequest,
    threads: usize,
    quiet: bool,
) -> Result<(Vec<PointResult>, StudySummary), CliError> {
    let exp = Expansion::new(req)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| CliError::Failed(anyhow!("worker pool: {e}")))?;
    let bar = crate::remote::progress::bar(
        if quiet { 0 } else { exp.len() },
        "{spinner} study [{bar:40}] {pos}/{len} points  {per_sec}  ETA {eta}",
    );
    let bisect = req.bisect;
    let results: Vec<PointResult> = pool.install(|| {
        (0..exp.len())
            .into_par_iter()
            .map(|i| {
                let r = evaluate_point(&exp.point(i), bisect.as_ref());
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let summary = summarize_study(req, &results);
    Ok((results, summary))
}

/// The study on the server: POST, follow its progress, copy its CSV to `csv`, read its
/// points as JSON (for the plots and the summary's words).
fn remote(
    req: &StudyRequest,
    server: &ServerArgs,
    quiet: bool,
    csv: &mut impl Write,
) -> Result<(Vec<PointResult>, StudySummary), CliError> {
    let r = crate::remote::client::Remote::new(server)?;
    let (end, path) = crate::remote::studies::follow(&r, req, "study", "points", quiet)?;
    r.download(&format!("{path}/results?format=csv"), csv)?;
    let results: Vec<PointResult> = r
        .get(&format!("{path}/results?format=json"))?
        .parse("results")?;
    let summary = match (end.summary, end.error) {
        (Some(s), _) => s,
        (None, Some(e)) => return Err(CliError::Failed(anyhow!("the study failed: {e}"))),
        (None, None) => summarize_study(req, &results),
    };
    Ok((results, summary))
}

/// The summary as a person reads it: counts, the least torque, the feasible set, each
/// trade-off's verdict and numbers.
fn print_summary(
    out: &mut impl Write,
    req: &StudyRequest,
    results: &[PointResult],
    s: &StudySummary,
    wall_s: f64,
    csv: &Path,
    plots: &[PlotSpec],
) -> std::io::Result<()> {
    writeln!(
        out,
        "points {}  successes {}  errors {}  ({wall_s:.2} s, {:.1} points/s)",
        s.points,
        s.successes,
        s.errors,
        s.points as f64 / wall_s.max(1e-9)
    )?;
    if let (Some(i), Some(u)) = (s.least_torque_index, s.least_torque_nm) {
        let coords = results
            .iter()
            .find(|r| r.index == i)
            .map(|r| describe(req, r))
            .unwrap_or_default();
        writeln!(out, "least torque: {u:.4} N·m at point {i} ({coords})")?;
    }
    if let Some(t) = s.feasible_at_nm {
        writeln!(
            out,
            "feasible at {t} N·m: {} of {} points",
            s.feasible.len(),
            s.points
        )?;
    }
    for t in &s.tradeoffs {
        writeln!(out, "{:?}: {} — {}", t.verdict, t.claim, t.evidence)?;
    }
    let needed: Vec<f64> = results
        .iter()
        .filter_map(|r| r.metrics.as_ref().and_then(needed_torque))
        .collect();
    if !needed.is_empty() {
        let max = needed.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        writeln!(out, "largest needed torque among successes: {max:.4} N·m")?;
    }
    writeln!(out, "wrote {}", csv.display())?;
    for p in plots {
        writeln!(out, "wrote {}", p.file.display())?;
    }
    Ok(())
}

/// `m2=0.3, l1=0.25, seed 1`.
fn describe(req: &StudyRequest, r: &PointResult) -> String {
    let mut parts: Vec<String> = req
        .axes
        .iter()
        .zip(&r.coords)
        .map(|(a, c)| format!("{}={}", a.param.map_or("axis", |p| p.name()), c.cell()))
        .collect();
    parts.push(format!("seed {}", r.seed));
    parts.join(", ")
}
