//! `pendulab session create|list|show|set|start|pause|resume|stop|estop|reset|delete`.
//!
//! Each is one request. `--set` paths are checked before it is sent; the server checks the
//! values (a 422 naming the field, exit 2) and the state (a 409, exit 4).

use std::io::Write;

use anyhow::Context as _;
use pendulab_protocol::RunConfig;
use serde_json::{Map, Value};

use super::args::{RemoteConfigArgs, ServerArgs, SessionArgs, SessionCommand, SessionId};
use super::client::{seg, Remote, Reply};
use super::table::{age, now_ms, utc, write_pairs, Table};
use crate::assign::{self, Document};
use crate::offline::simulate::describe_controller;
use crate::CliError;

/// Runs one `session` subcommand.
pub fn run(a: &SessionArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    match &a.command {
        SessionCommand::Create(c) => {
            let body = create_body(&c.config)?;
            let reply = Remote::new(server)?.post("/api/v1/sessions", &Value::Object(body))?;
            if c.out.json {
                return reply.print(out);
            }
            writeln!(out, "{}", reply.str("id")).context("stdout")?;
            Ok(())
        }
        SessionCommand::List(j) => {
            let reply = Remote::new(server)?.get("/api/v1/sessions")?;
            if j.json {
                return reply.print(out);
            }
            list(&reply, out)
        }
        SessionCommand::Show(s) => {
            let reply = Remote::new(server)?.get(&session_path(&s.id))?;
            if s.out.json {
                return reply.print(out);
            }
            show(&reply.value, out)
        }
        SessionCommand::Set(s) => {
            let patch = assign::build(Document::SessionPatch, &s.assignments)?;
            let reply = Remote::new(server)?.patch(&session_path(&s.id), &Value::Object(patch))?;
            if s.out.json {
                return reply.print(out);
            }
            show(&reply.value, out)
        }
        SessionCommand::Start(s) => action(server, s, "start", out),
        SessionCommand::Pause(s) => action(server, s, "pause", out),
        SessionCommand::Resume(s) => action(server, s, "resume", out),
        SessionCommand::Stop(s) => action(server, s, "stop", out),
        SessionCommand::Estop(s) => action(server, s, "estop", out),
        SessionCommand::Reset(s) => action(server, s, "reset", out),
        SessionCommand::Delete(s) => {
            Remote::new(server)?.delete(&session_path(&s.id))?;
            if !s.out.json {
                writeln!(out, "deleted session {}", s.id).context("stdout")?;
            }
            Ok(())
        }
    }
}

/// `/api/v1/sessions/{id}`.
pub fn session_path(id: &str) -> String {
    format!("/api/v1/sessions/{}", seg(id))
}

/// The body of `POST /api/v1/sessions`: the preset, then every `--set` in order.
pub fn create_body(c: &RemoteConfigArgs) -> Result<Map<String, Value>, CliError> {
    let sets = assign::build(Document::CreateSession, &c.set)?;
    let mut body = Map::new();
    if let Some(p) = &c.preset {
        body.insert("preset".into(), Value::String(p.clone()));
    }
    body.extend(sets);
    Ok(body)
}

/// `POST /api/v1/sessions/{id}/{verb}`, then one line: the id, the state, the run.
fn action(
    server: &ServerArgs,
    s: &SessionId,
    verb: &str,
    out: &mut impl Write,
) -> Result<(), CliError> {
    let reply = Remote::new(server)?.post_empty(&format!("{}/{verb}", session_path(&s.id)))?;
    if s.out.json {
        return reply.print(out);
    }
    let v = &reply.value;
    let mut line = format!("session {}: {}", s.id, v["state"].as_str().unwrap_or("?"));
    if let Some(r) = v["reason"].as_str() {
        line.push_str(&format!(" ({r})"));
    }
    if let Some(run) = v["run_id"].as_str() {
        line.push_str(&format!(", run {run}"));
    }
    writeln!(out, "{line}").context("stdout")?;
    Ok(())
}

fn list(reply: &Reply, out: &mut impl Write) -> Result<(), CliError> {
    let sessions = reply.value["sessions"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    if sessions.is_empty() {
        eprintln!("pendulab: no sessions");
        return Ok(());
    }
    // Owners appear once the server has them (auth on).
    let owners = sessions.iter().any(|s| s.get("owner").is_some());
    let mut header = vec![
        "ID",
        "STATE",
        "PLANT",
        "CONTROLLER",
        "RTF",
        "RUN",
        "AGE",
        "REASON",
    ];
    if owners {
        header.insert(1, "OWNER");
    }
    let mut t = Table::new(&header);
    let now = now_ms();
    for s in &sessions {
        let text = |v: &Value| v.as_str().unwrap_or("-").to_string();
        let mut row = vec![
            text(&s["id"]),
            text(&s["state"]),
            text(&s["plant"]),
            text(&s["config"]["controller"]["kind"]),
            s["real_time_factor"]
                .as_f64()
                .map_or("-".into(), |f| f.to_string()),
            text(&s["run_id"]),
            s["created_at_ms"]
                .as_i64()
                .map_or("-".into(), |ms| age(ms, now)),
            s["reason"].as_str().unwrap_or("").to_string(),
        ];
        if owners {
            row.insert(1, text(&s["owner"]));
        }
        t.row(row);
    }
    t.write(out).context("stdout")?;
    Ok(())
}

/// A session for people: what it is, then its configuration document, whose dotted paths
/// are what `--set` and `session set` take.
fn show(v: &Value, out: &mut impl Write) -> Result<(), CliError> {
    let text = |v: &Value| v.as_str().unwrap_or("-").to_string();
    let mut pairs = vec![("id", text(&v["id"]))];
    let state = match v["reason"].as_str() {
        Some(r) => format!("{} ({r})", text(&v["state"])),
        None => text(&v["state"]),
    };
    pairs.push(("state", state));
    if let Some(owner) = v["owner"].as_str() {
        pairs.push(("owner", owner.to_string()));
    }
    pairs.push(("plant", text(&v["plant"])));
    if let Ok(cfg) = serde_json::from_value::<RunConfig>(v["config"].clone()) {
        let p = &cfg.params;
        pairs.push(("controller", describe_controller(&cfg.controller)));
        pairs.push((
            "pendulum",
            format!(
                "l1 = {} m, l2 = {} m, m1 = {} kg, m2 = {} kg",
                p.l1, p.l2, p.m1, p.m2
            ),
        ));
        pairs.push((
            "maneuver",
            format!(
                "θ1 from {:.4} rad to {:.4} rad in {} s",
                cfg.maneuver.initial[0], cfg.maneuver.final_state[0], cfg.maneuver.duration_s
            ),
        ));
        pairs.push((
            "loop",
            format!(
                "Ts = {} s, u_max = {}, θ2 limit {:.4} rad",
                cfg.loop_.ts,
                cfg.loop_
                    .u_max
                    .map_or("none".into(), |u| format!("{u} N·m")),
                cfg.loop_.theta2_limit_rad
            ),
        ));
    }
    if let Some(f) = v["real_time_factor"].as_f64() {
        pairs.push(("real time", format!("×{f}")));
    }
    pairs.push(("run", text(&v["run_id"])));
    if let Some(ms) = v["created_at_ms"].as_i64() {
        pairs.push((
            "created",
            format!("{} ({} ago)", utc(ms), age(ms, now_ms())),
        ));
    }
    let w = |e| CliError::Failed(anyhow::anyhow!("stdout: {e}"));
    write_pairs(out, &pairs).map_err(w)?;
    let config = serde_json::to_string_pretty(&v["config"]).context("the configuration")?;
    writeln!(out, "config:").map_err(w)?;
    for line in config.lines() {
        writeln!(out, "  {line}").map_err(w)?;
    }
    Ok(())
}
