//! `pendulab run`: one experiment on a server, end to end.
//!
//! Batch (the default): `POST /api/v1/runs/simulate` with the preset and the `--set`
//! document as `config`; the server computes the whole run before it answers (a spinner
//! meanwhile). `--real-time`: a new session (`POST /api/v1/sessions`), its stream
//! subscribed, `POST …/start`, a progress bar until the stream's `run_ended`, then the
//! recorded run. Either way the summary is printed and the files are written from the
//! recorded run (the server's exports, and the plot from its samples).
//!
//! Input is checked and the output files opened (as temporary files) before the first
//! request; a failed request leaves no file.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _};
use serde_json::{Map, Value};

use super::args::{ExportFormat, RunArgs, ServerArgs};
use super::client::Remote;
use super::progress;
use super::runs::{report, run_path, write_run, Output, Outputs};
use super::session::{create_body, session_path};
use crate::assign::{self, Document};
use crate::CliError;

/// How long a run may take to appear as ended in the store after its `run_ended` event
/// (the recorder writes the last samples behind the loop).
const RECORDED_WAIT: Duration = Duration::from_secs(30);

/// Runs one experiment and writes its outputs.
pub fn run(a: &RunArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    let body = if a.real_time {
        create_body(&a.config)?
    } else {
        batch_body(a)?
    };
    let outputs = Outputs::open(&[
        (Output::Samples(ExportFormat::Csv), a.csv.as_ref()),
        (Output::Samples(ExportFormat::Json), a.json.as_ref()),
        (Output::Samples(ExportFormat::Mcap), a.mcap.as_ref()),
        (Output::Plot, a.plot.as_ref()),
    ])?;
    let remote = Remote::new(server)?;
    let (run, session) = if a.real_time {
        let (run, session, end) = real_time(&remote, body)?;
        (run, Some((session, end)))
    } else {
        (batch(&remote, body)?, None)
    };
    report(outputs.write(&remote, &run)?);
    write_run(out, &run)?;
    if let Some((id, end)) = session {
        let stats = remote.get(&format!("{}/stats", session_path(&id)))?.value;
        writeln!(
            out,
            "  loop          {} deadline misses in {} steps; {} stream messages dropped for this client",
            stats["deadline_misses"], stats["steps"], end.dropped
        )
        .context("stdout")?;
        if a.rm {
            remote.delete(&session_path(&id))?;
            eprintln!("pendulab: deleted session {id}");
        }
    }
    failed(&run).map_or(Ok(()), |why| Err(CliError::RunFailed(why)))
}

/// Why a recorded run failed, if it did: it faulted, or its summary says it diverged.
pub fn failed(run: &Value) -> Option<String> {
    let reason = run["reason"].as_str().unwrap_or("no reason recorded");
    if run["state"] == "faulted" {
        return Some(format!("faulted: {reason}"));
    }
    if run["summary"]["diverged"] == true {
        let why = run["summary"]["divergence"].as_str().unwrap_or(reason);
        return Some(format!("diverged: {why}"));
    }
    None
}

/// The batch request: `{"preset":…,"config":{…}}`.
fn batch_body(a: &RunArgs) -> Result<Map<String, Value>, CliError> {
    let config = assign::build(Document::BatchConfig, &a.config.set)?;
    let mut body = Map::new();
    if let Some(p) = &a.config.preset {
        body.insert("preset".into(), Value::String(p.clone()));
    }
    if !config.is_empty() {
        body.insert("config".into(), Value::Object(config));
    }
    Ok(body)
}

/// The batch run; returns the recorded run's document.
fn batch(remote: &Remote, body: Map<String, Value>) -> Result<Value, CliError> {
    let spinner = progress::spinner("simulating on the server");
    let answer = remote.post_long("/api/v1/runs/simulate", &Value::Object(body));
    spinner.finish_and_clear();
    let answer = answer?;
    let run_id = answer.str("run_id").to_string();
    if run_id.is_empty() {
        return Err(anyhow!("the server's answer has no run_id: {}", answer.text).into());
    }
    Ok(remote.get(&run_path(&run_id))?.value)
}

/// The real-time run: session, stream, start, follow, recorded run. Returns the run's
/// document, the session id and how it ended.
fn real_time(
    remote: &Remote,
    body: Map<String, Value>,
) -> Result<(Value, String, progress::Ended), CliError> {
    let session = remote.post("/api/v1/sessions", &Value::Object(body))?.value;
    let id = session["id"]
        .as_str()
        .ok_or_else(|| anyhow!("the created session has no id: {session}"))?
        .to_string();
    let ts = session["config"]["loop"]["ts"].as_f64().unwrap_or(0.001);
    let duration_s = session["config"]["maneuver"]["duration_s"]
        .as_f64()
        .unwrap_or(0.0);
    let ws = progress::subscribe(remote, &id, ts)?;
    let started = remote.post_empty(&format!("{}/start", session_path(&id)))?;
    let run_id = started.str("run_id").to_string();
    if run_id.is_empty() {
        return Err(anyhow!("the started session has no run_id: {}", started.text).into());
    }
    eprintln!("pendulab: session {id} running (stop it with: pendulab session stop {id})");
    let end = progress::follow(remote, ws, &id, &run_id, duration_s)?;
    let run = recorded(remote, &run_id)?;
    Ok((run, id, end))
}

/// The run's document once the store has its end (the `run_ended` event can precede the
/// recorder's last write by a few milliseconds; the REST API offers no way to wait for it).
fn recorded(remote: &Remote, run_id: &str) -> Result<Value, CliError> {
    let deadline = Instant::now() + RECORDED_WAIT;
    let mut pause = Duration::from_millis(10);
    loop {
        let run = remote.get(&run_path(run_id))?.value;
        if run["ended_at_ms"].is_i64() {
            return Ok(run);
        }
        if Instant::now() > deadline {
            return Err(anyhow!(
                "run {run_id} ended but is not recorded as ended after {RECORDED_WAIT:?}"
            )
            .into());
        }
        std::thread::sleep(pause);
        pause = (pause * 2).min(Duration::from_millis(200));
    }
}
