//! `pendulab runs list|show|export|plot|import`, and the run outputs `pendulab run` writes too:
//! the server's exports (CSV, JSON, MCAP) and the three-panel plot.
//!
//! Every file is written to a temporary file beside it and renamed into place only when
//! the whole output is there ([`PendingFile`]): a refused request, a broken connection or
//! a bad plot leaves no file behind.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use pendulab_protocol::{RunConfig, RunSummary, Sample};
use serde_json::Value;

use super::args::{
    ExportArgs, ExportFormat, ImportArgs, RunId, RunsArgs, RunsCommand, RunsListArgs, ServerArgs,
};
use super::client::{seg, Remote};
use super::table::{age, now_ms, num, utc, Table};
use crate::offline::plot::{self, Decimator, PlotLabels};
use crate::offline::simulate::{describe_controller, plot_title, write_summary};
use crate::output::PendingFile;
use crate::CliError;

/// Points kept for a plot (as `simulate --plot`).
const PLOT_POINTS: usize = 7500;

/// Runs one `runs` subcommand.
pub fn run(a: &RunsArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    match &a.command {
        RunsCommand::List(l) => list(l, &Remote::new(server)?, out),
        RunsCommand::Show(r) => show(r, &Remote::new(server)?, out),
        RunsCommand::Export(e) => export(e, server, out),
        RunsCommand::Plot(p) => {
            let outputs = Outputs::open(&[(Output::Plot, Some(&p.output))])?;
            let remote = Remote::new(server)?;
            let run = remote.get(&run_path(&p.run))?;
            report(outputs.write(&remote, &run.value)?);
            Ok(())
        }
        RunsCommand::Import(i) => import(i, server, out),
    }
}

/// Reads and checks the file here (a malformed one is refused naming its line and column
/// before anything is sent), then uploads it as it is.
fn import(a: &ImportArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    let name = a.file.display();
    let text =
        std::fs::read_to_string(&a.file).map_err(|e| CliError::usage(format!("{name}: {e}")))?;
    let rec = pendulab_protocol::trajectory::parse_csv(&text)
        .map_err(|e| CliError::usage(format!("{name}: {e}")))?;
    let remote = Remote::new(server)?;
    let mut path = "/api/v1/runs/import".to_string();
    if let Some(s) = &a.session {
        path.push_str(&format!("?session={}", seg(s)));
    }
    let reply = remote.post_csv(&path, &text)?;
    if a.out.json {
        return reply.print(out);
    }
    let torque2 = if rec.u2.is_some() {
        ", with the torque at A"
    } else {
        ""
    };
    eprintln!(
        "pendulab: imported {name} ({} layout, {} rows{torque2})",
        rec.layout.name(),
        rec.t.len()
    );
    writeln!(out, "{}", reply.str("id")).context("stdout")?;
    Ok(())
}

/// `/api/v1/runs/{id}`.
pub fn run_path(id: &str) -> String {
    format!("/api/v1/runs/{}", seg(id))
}

fn list(a: &RunsListArgs, remote: &Remote, out: &mut impl Write) -> Result<(), CliError> {
    if !(1..=1000).contains(&a.limit) {
        return Err(CliError::usage("--limit must satisfy 1 <= N <= 1000"));
    }
    let mut path = format!("/api/v1/runs?limit={}&offset={}", a.limit, a.offset);
    if let Some(s) = &a.session {
        path.push_str(&format!("&session={}", seg(s)));
    }
    let reply = remote.get(&path)?;
    if a.out.json {
        return reply.print(out);
    }
    let runs = reply.value["runs"].as_array().cloned().unwrap_or_default();
    let now = now_ms();
    let mut t = Table::new(&[
        "ID", "SESSION", "KIND", "STATE", "SAMPLES", "MAX|U|", "RMS U", "AGE", "REASON",
    ]);
    for r in &runs {
        let s = &r["summary"];
        t.row(vec![
            str_of(r, "id"),
            r["session_id"].as_str().unwrap_or("-").to_string(),
            str_of(r, "kind"),
            str_of(r, "state"),
            r["samples"].as_u64().map_or("-".into(), |n| n.to_string()),
            num(s["max_abs_u"].as_f64(), 4),
            num(s["rms_u"].as_f64(), 4),
            r["started_at_ms"]
                .as_i64()
                .map_or("-".into(), |ms| age(ms, now)),
            str_of(r, "reason"),
        ]);
    }
    if t.is_empty() {
        eprintln!("pendulab: no runs");
        return Ok(());
    }
    t.write(out).context("stdout")?;
    let total = reply.value["total"].as_u64().unwrap_or(0);
    if total > runs.len() as u64 {
        eprintln!(
            "pendulab: runs {}–{} of {total} (--offset, --limit for others)",
            a.offset + 1,
            a.offset + runs.len() as u64
        );
    }
    Ok(())
}

fn show(a: &RunId, remote: &Remote, out: &mut impl Write) -> Result<(), CliError> {
    let reply = remote.get(&run_path(&a.run))?;
    if a.out.json {
        return reply.print(out);
    }
    write_run(out, &reply.value)
}

/// A member as text, `""` when absent.
fn str_of(v: &Value, name: &str) -> String {
    v[name].as_str().unwrap_or("").to_string()
}

/// The readable form of a run document: where and how it ran, then its summary.
pub fn write_run(out: &mut impl Write, run: &Value) -> Result<(), CliError> {
    let id = str_of(run, "id");
    let cfg: Option<RunConfig> = serde_json::from_value(run["config"].clone()).ok();
    let summary: Option<RunSummary> = serde_json::from_value(run["summary"].clone()).ok();
    let state = match run["reason"].as_str() {
        Some(r) => format!("{} ({r})", str_of(run, "state")),
        None => str_of(run, "state"),
    };
    let controller = cfg
        .as_ref()
        .map_or_else(String::new, |c| describe_controller(&c.controller));
    let heading = format!(
        "run {id} — {} on {}, {state}: {controller}",
        str_of(run, "kind"),
        str_of(run, "plant")
    );
    let w = |e: std::io::Error| CliError::Failed(anyhow::anyhow!("stdout: {e}"));
    match (&cfg, &summary) {
        (Some(cfg), Some(s)) => write_summary(out, &heading, cfg, s).map_err(w)?,
        _ => writeln!(out, "{heading}").map_err(w)?,
    }
    let mut pairs = vec![(
        "  session",
        run["session_id"]
            .as_str()
            .unwrap_or("- (a batch run of a configuration)")
            .to_string(),
    )];
    pairs.push(("  samples", run["samples"].to_string()));
    if let Some(ms) = run["started_at_ms"].as_i64() {
        pairs.push(("  started", utc(ms)));
    }
    if let Some(ms) = run["ended_at_ms"].as_i64() {
        pairs.push(("  ended", utc(ms)));
    }
    write_pairs_padded(out, &pairs).map_err(w)?;
    Ok(())
}

/// `key value` lines aligned with [`write_summary`]'s block (its labels take 16 columns).
fn write_pairs_padded(out: &mut impl Write, pairs: &[(&str, String)]) -> std::io::Result<()> {
    for (k, v) in pairs {
        writeln!(out, "{k:<16}{v}")?;
    }
    Ok(())
}

/// What one output file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// The server's export in this format.
    Samples(ExportFormat),
    /// The three-panel PNG.
    Plot,
}

/// Output files opened (as temporary files) before any request, filled from a recorded
/// run, and renamed into place together at the end.
pub struct Outputs {
    /// Each output, its pending file and the open temporary file.
    files: Vec<(Output, PendingFile, File)>,
}

impl Outputs {
    /// Checks the names (a plot ends in `.png`, no file named twice) and creates the
    /// temporary files, so an unwritable directory fails before the run.
    pub fn open(wanted: &[(Output, Option<&PathBuf>)]) -> Result<Outputs, CliError> {
        let given: Vec<(Output, &PathBuf)> = wanted
            .iter()
            .filter_map(|(o, p)| p.map(|p| (*o, p)))
            .collect();
        for (i, (o, p)) in given.iter().enumerate() {
            if *o == Output::Plot && !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                return Err(CliError::usage(format!(
                    "{}: a plot's file name must end in .png",
                    p.display()
                )));
            }
            if given[..i].iter().any(|(_, q)| q == p) {
                return Err(CliError::usage(format!(
                    "{} is named for two outputs",
                    p.display()
                )));
            }
        }
        let mut files = Vec::new();
        for (o, p) in given {
            let (pending, file) = PendingFile::create(p)?;
            files.push((o, pending, file));
        }
        Ok(Outputs { files })
    }

    /// Fills every file from `run` (a run document) and renames them all into place;
    /// returns their paths. On any error none is renamed (the temporary files go).
    pub fn write(self, remote: &Remote, run: &Value) -> Result<Vec<PathBuf>, CliError> {
        let id = str_of(run, "id");
        let mut done = Vec::new();
        for (o, pending, file) in self.files {
            match o {
                Output::Samples(format) => {
                    let mut w = BufWriter::new(file);
                    remote.download(
                        &format!("{}/samples?format={}", run_path(&id), format.as_str()),
                        &mut w,
                    )?;
                    let file = w
                        .into_inner()
                        .map_err(|e| e.into_error())
                        .and_then(|f| f.sync_all().map(|_| f))
                        .with_context(|| format!("cannot write {}", pending.dest().display()))?;
                    drop(file);
                }
                Output::Plot => {
                    drop(file);
                    draw(remote, run, pending.tmp_path())?;
                }
            }
            done.push(pending);
        }
        let mut paths = Vec::new();
        for pending in done {
            paths.push(pending.dest().to_path_buf());
            pending.commit()?;
        }
        Ok(paths)
    }
}

/// Draws run `run`'s samples (its JSON export) as the three panels at `path`.
fn draw(remote: &Remote, run: &Value, path: &Path) -> Result<(), CliError> {
    let id = str_of(run, "id");
    let samples: Vec<Sample> = remote
        .get(&format!("{}/samples?format=json", run_path(&id)))?
        .parse("samples")?;
    let cfg: RunConfig =
        serde_json::from_value(run["config"].clone()).context("the run's configuration")?;
    let diverged = run["summary"]["diverged"].as_bool().unwrap_or(false);
    let mut d = Decimator::new(PLOT_POINTS);
    for s in &samples {
        d.push(s);
    }
    let short: String = id.chars().take(8).collect();
    let labels = PlotLabels {
        title: plot_title(&format!("run {short}"), &cfg, diverged),
        u_max_nm: cfg.loop_.u_max,
    };
    plot::render(path, &d.finish(), &labels)?;
    Ok(())
}

/// Says which files were written (stderr: stdout holds the result).
pub fn report(paths: Vec<PathBuf>) {
    for p in paths {
        eprintln!("pendulab: wrote {}", p.display());
    }
}

fn export(a: &ExportArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    if a.output.as_os_str() == "-" {
        let remote = Remote::new(server)?;
        let path = format!("{}/samples?format={}", run_path(&a.run), a.format.as_str());
        remote.download(&path, out)?;
        out.flush().context("stdout")?;
        return Ok(());
    }
    let outputs = Outputs::open(&[(Output::Samples(a.format), Some(&a.output))])?;
    let remote = Remote::new(server)?;
    // The run document is only needed for its id; asking it first makes an unknown run
    // a plain 404 before any download.
    let run = remote.get(&run_path(&a.run))?;
    report(outputs.write(&remote, &run.value)?);
    Ok(())
}
