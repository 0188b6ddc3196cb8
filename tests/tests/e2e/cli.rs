//! The `pendulab` CLI against the real server: every `session`, `run` and `runs`
//! subcommand as a process, its exit code, its output (tables, `--json`) and its files
//! (CSV, JSON, MCAP, PNG), checked against what the server itself answers.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use pendulab_test_support::{json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

/// No CLI call in these tests takes longer (the slowest is a 1 s real-time run).
const CLI_TIMEOUT: Duration = Duration::from_secs(60);
/// An MCAP file's first bytes (the magic, then the format version).
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// A PNG file's first bytes.
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// What one CLI process did.
#[derive(Debug)]
struct Out {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Out {
    /// Asserts success and returns stdout.
    fn ok(&self) -> &str {
        assert_eq!(
            self.code,
            Some(0),
            "stderr: {}\nstdout: {}",
            self.stderr,
            self.stdout
        );
        &self.stdout
    }

    /// Asserts exit code `code`, an error on stderr and nothing on stdout; returns stderr.
    fn fails(&self, code: i32) -> &str {
        assert_eq!(
            self.code,
            Some(code),
            "stderr: {}\nstdout: {}",
            self.stderr,
            self.stdout
        );
        assert!(self.stderr.contains("error: "), "{}", self.stderr);
        assert_eq!(self.stdout, "", "a failed command prints no result");
        &self.stderr
    }

    /// stdout as one JSON document.
    fn json(&self) -> Value {
        let text = self.ok();
        assert_eq!(text.trim_end().lines().count(), 1, "one line: {text}");
        serde_json::from_str(text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
    }
}

/// `pendulab` against `srv` (its URL and token in the environment), in `cwd`, with no
/// token file to fall back on.
fn command(srv: &Server, cwd: &Path) -> Command {
    let mut c = srv.cli().unwrap();
    c.current_dir(cwd)
        .env("PENDULAB_DATA_DIR", cwd.join("no-data-dir"));
    c
}

/// Spawns with both pipes read.
fn spawn(mut c: Command) -> Child {
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits (bounded) for `child` and collects what it printed; kills it on timeout.
fn finish(mut child: Child) -> Out {
    fn reader(mut pipe: impl std::io::Read + Send + 'static) -> std::thread::JoinHandle<String> {
        std::thread::spawn(move || {
            let mut s = String::new();
            // A killed child closes its pipes: the read ends either way.
            let _ = pipe.read_to_string(&mut s);
            s
        })
    }
    let stdout = reader(child.stdout.take().unwrap());
    let stderr = reader(child.stderr.take().unwrap());
    let deadline = Instant::now() + CLI_TIMEOUT;
    let status: ExitStatus = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "pendulab did not exit within {CLI_TIMEOUT:?}; stderr: {}",
                stderr.join().unwrap()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    Out {
        code: status.code(),
        stdout: stdout.join().unwrap(),
        stderr: stderr.join().unwrap(),
    }
}

/// Runs `pendulab ARGS` to its end.
fn cli(srv: &Server, cwd: &Path, args: &[&str]) -> Out {
    let mut c = command(srv, cwd);
    c.args(args);
    finish(spawn(c))
}

/// The files in `dir` (temporary files included: none may be left).
fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != "no-data-dir")
        .collect();
    v.sort();
    v
}

fn get(srv: &Server, path: &str) -> Value {
    let (st, v) = json_of(srv.get(path).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{path}: {v}");
    v
}

/// The run id a `pendulab run` summary starts with (`run ID — …`).
fn run_id_of(summary: &str) -> String {
    let first = summary.lines().next().unwrap_or_default();
    let id = first
        .strip_prefix("run ")
        .and_then(|r| r.split_whitespace().next());
    id.unwrap_or_else(|| panic!("no run id in: {summary}"))
        .to_string()
}

fn scratch(dir: &TempDir, name: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::create_dir_all(&p).unwrap();
    p
}

#[test]
fn session_subcommands_drive_a_session_and_map_refusals_to_exit_codes() {
    let _s = serial();
    let dir = TempDir::new("cli-session").unwrap();
    let srv = Server::start(&dir.path().join("data")).unwrap();
    let cwd = scratch(&dir, "cwd");
    let c = |args: &[&str]| cli(&srv, &cwd, args);

    // A bad --set is refused here: exit 2, and nothing reached the server.
    for bad in [
        &["session", "create", "--set", "params.mass=1"][..],
        &["session", "create", "--set", "params.m2"],
        &["session", "create", "--set", "loop.ts.x=1"],
    ] {
        let err = c(bad).fails(2).to_string();
        assert!(
            err.contains("params") || err.contains("PATH=VALUE") || err.contains("loop.ts"),
            "{err}"
        );
    }
    assert_eq!(
        get(&srv, "/api/v1/sessions")["sessions"],
        Value::Array(vec![])
    );
    let out = c(&["session", "list"]);
    assert_eq!(out.ok(), "", "an empty list prints no table");

    // create: prints the id; the server has the settings merged over the preset.
    let id = c(&[
        "session",
        "create",
        "--preset",
        "figure6",
        "--set",
        "params.m2=0.25",
        "--set",
        "maneuver.duration_s=30",
    ])
    .ok()
    .trim()
    .to_string();
    let info = get(&srv, &format!("/api/v1/sessions/{id}"));
    assert_eq!(info["config"]["params"]["m2"], 0.25);
    assert_eq!(info["config"]["params"]["l1"], 0.2, "figure6's l1");
    assert_eq!(info["config"]["maneuver"]["duration_s"], 30.0);

    // list and show, for people and for scripts.
    let table = c(&["session", "list"]).ok().to_string();
    let lines: Vec<&str> = table.lines().collect();
    assert!(
        lines[0].starts_with("ID ") && lines[0].contains("STATE"),
        "{table}"
    );
    assert!(
        lines[1].starts_with(&id) && lines[1].contains("idle"),
        "{table}"
    );
    let list = c(&["session", "list", "--json"]).json();
    assert_eq!(
        list,
        get(&srv, "/api/v1/sessions"),
        "--json is the server's document"
    );
    let shown = c(&["session", "show", &id]).ok().to_string();
    assert!(
        shown.contains("m2 = 0.25 kg") && shown.contains("\"duration_s\": 30.0"),
        "{shown}"
    );
    assert_eq!(
        c(&["session", "show", &id, "--json"]).json()["id"],
        id.as_str()
    );

    // set: one merge patch; a value the server refuses is exit 2 with its field named.
    let patched = c(&[
        "session",
        "set",
        &id,
        "params.m2=0.3",
        "controller.rho=5",
        "--json",
    ])
    .json();
    assert_eq!(patched["config"]["params"]["m2"], 0.3);
    assert_eq!(
        get(&srv, &format!("/api/v1/sessions/{id}"))["config"]["controller"]["rho"],
        5.0
    );
    let err = c(&["session", "set", &id, "params.m2=-1"])
        .fails(2)
        .to_string();
    assert!(
        err.contains("422") && err.contains("params.m2: must satisfy"),
        "{err}"
    );
    c(&["session", "set", &id, "params.nope=1"]).fails(2);
    c(&["session", "set", &id]).fails(2);
    assert_eq!(
        get(&srv, &format!("/api/v1/sessions/{id}"))["config"]["params"]["m2"],
        0.3
    );

    // The lifecycle, and the 409s on the way: exit 4 with the state named.
    let err = c(&["session", "pause", &id]).fails(4).to_string();
    assert!(err.contains("409") && err.contains("idle"), "{err}");
    assert!(c(&["session", "start", &id])
        .ok()
        .contains(": running, run "));
    c(&["session", "start", &id]).fails(4);
    assert_eq!(
        c(&["session", "pause", &id, "--json"]).json()["state"],
        "paused"
    );
    assert_eq!(
        get(&srv, &format!("/api/v1/sessions/{id}"))["state"],
        "paused"
    );
    assert!(c(&["session", "resume", &id]).ok().contains(": running"));
    assert!(c(&["session", "stop", &id]).ok().contains(": stopped"));
    assert!(c(&["session", "reset", &id]).ok().contains(": idle"));
    c(&["session", "start", &id]).ok();
    let estopped = c(&["session", "estop", &id]).ok().to_string();
    assert!(estopped.contains("stopped (e-stop)"), "{estopped}");
    let info = get(&srv, &format!("/api/v1/sessions/{id}"));
    assert_eq!(
        (&info["state"], &info["reason"]),
        (&"stopped".into(), &"e-stop".into())
    );

    // delete, then the id is unknown: exit 3 everywhere.
    assert_eq!(
        c(&["session", "delete", &id]).ok().trim(),
        format!("deleted session {id}")
    );
    let err = c(&["session", "show", &id]).fails(3).to_string();
    assert!(err.contains("404") && err.contains("not found"), "{err}");
    c(&["session", "delete", &id]).fails(3);
    c(&["session", "start", "no-such-session"]).fails(3);
    c(&["runs", "show", "no-such-run"]).fails(3);
    // An unreachable server is exit 1, naming it.
    let err = cli(
        &srv,
        &cwd,
        &["--server", "http://127.0.0.1:1", "session", "list"],
    )
    .fails(1)
    .to_string();
    assert!(err.contains("127.0.0.1:1"), "{err}");
}

#[test]
fn run_batch_writes_every_file_and_runs_subcommands_read_it_back() {
    let _s = serial();
    let dir = TempDir::new("cli-run").unwrap();
    let srv = Server::start(&dir.path().join("data")).unwrap();
    let cwd = scratch(&dir, "cwd");
    let c = |args: &[&str]| cli(&srv, &cwd, args);

    // Refused before anything is sent (exit 2): no file, no run.
    for bad in [
        &["run", "--set", "params.mass=1", "--csv", "bad.csv"][..],
        &["run", "--set", "real_time_factor=2", "--csv", "bad.csv"],
        &["run", "--plot", "bad.jpg"],
        &["run", "--csv", "same", "--json", "same"],
    ] {
        c(bad).fails(2);
    }
    // Refused by the server (422, exit 2): no file either.
    let err = c(&[
        "run",
        "--set",
        "params.m2=-1",
        "--csv",
        "bad.csv",
        "--plot",
        "bad.png",
    ])
    .fails(2)
    .to_string();
    assert!(err.contains("params.m2"), "{err}");
    assert_eq!(files(&cwd), Vec::<String>::new(), "nothing written");
    assert_eq!(get(&srv, "/api/v1/runs")["total"], 0);

    let out = c(&[
        "run",
        "--preset",
        "figure6",
        "--set",
        "maneuver.duration_s=1.5",
        "--csv",
        "r.csv",
        "--json",
        "r.json",
        "--mcap",
        "r.mcap",
        "--plot",
        "r.png",
    ]);
    let summary = out.ok().to_string();
    assert!(
        summary.contains("batch on simulated, finished") && summary.contains("max |u|"),
        "{summary}"
    );
    let run_id = run_id_of(&summary);
    let run = get(&srv, &format!("/api/v1/runs/{run_id}"));
    assert_eq!(run["samples"], 1500, "1.5 s at Ts = 1 ms");
    assert_eq!(run["config"]["params"]["l1"], 0.2, "figure6");
    assert_eq!(
        files(&cwd),
        ["r.csv", "r.json", "r.mcap", "r.png"],
        "no temporary file left"
    );
    let csv = std::fs::read_to_string(cwd.join("r.csv")).unwrap();
    assert_eq!(
        csv.lines().count() as u64 - 1,
        1500,
        "a header and one row per sample"
    );
    assert!(csv.starts_with("k,t,"), "{}", &csv[..40]);
    let samples: Value =
        serde_json::from_slice(&std::fs::read(cwd.join("r.json")).unwrap()).unwrap();
    assert_eq!(samples.as_array().unwrap().len(), 1500);
    let mcap = std::fs::read(cwd.join("r.mcap")).unwrap();
    assert!(
        mcap.len() > 1500 && mcap.starts_with(MCAP_MAGIC),
        "{} bytes",
        mcap.len()
    );
    assert!(
        mcap.ends_with(MCAP_MAGIC),
        "a complete MCAP file ends with the magic too"
    );
    let png = std::fs::read(cwd.join("r.png")).unwrap();
    assert!(png.starts_with(PNG_MAGIC), "{} bytes", png.len());

    // runs list / show, for people and for scripts.
    let table = c(&["runs", "list"]).ok().to_string();
    assert!(
        table.starts_with("ID ") && table.lines().nth(1).unwrap().starts_with(&run_id),
        "{table}"
    );
    let list = c(&["runs", "list", "--json", "--limit", "5"]).json();
    assert_eq!(list, get(&srv, "/api/v1/runs?limit=5&offset=0"));
    c(&["runs", "list", "--limit", "0"]).fails(2);
    assert_eq!(c(&["runs", "show", &run_id, "--json"]).json(), run);
    let shown = c(&["runs", "show", &run_id]).ok().to_string();
    assert!(
        shown.contains("samples") && shown.contains("1500") && shown.contains("rms u"),
        "{shown}"
    );

    // export: the server's bytes, atomically; an unknown run writes nothing (exit 3).
    c(&["runs", "export", &run_id, "--format", "csv", "-o", "e.csv"]).ok();
    let served = srv
        .get(&format!("/api/v1/runs/{run_id}/samples?format=csv"))
        .unwrap();
    assert_eq!(
        std::fs::read_to_string(cwd.join("e.csv")).unwrap(),
        served.text().unwrap()
    );
    c(&[
        "runs", "export", &run_id, "--format", "mcap", "-o", "e.mcap",
    ])
    .ok();
    assert!(std::fs::read(cwd.join("e.mcap"))
        .unwrap()
        .starts_with(MCAP_MAGIC));
    let to_stdout = c(&["runs", "export", &run_id, "--format", "json", "-o", "-"]);
    let parsed: Value = serde_json::from_str(to_stdout.ok()).unwrap();
    assert_eq!(parsed, samples);
    c(&[
        "runs",
        "export",
        "no-such-run",
        "--format",
        "csv",
        "-o",
        "x.csv",
    ])
    .fails(3);
    c(&["runs", "export", &run_id, "--format", "xml", "-o", "x.xml"]).fails(2);
    c(&["runs", "plot", &run_id, "-o", "p.png"]).ok();
    assert!(std::fs::read(cwd.join("p.png"))
        .unwrap()
        .starts_with(PNG_MAGIC));
    c(&["runs", "plot", "no-such-run", "-o", "x.png"]).fails(3);
    assert_eq!(
        files(&cwd),
        ["e.csv", "e.mcap", "p.png", "r.csv", "r.json", "r.mcap", "r.png"],
        "the refused exports left nothing"
    );
}

#[test]
fn run_real_time_follows_its_session_to_the_end_or_to_a_stop_from_elsewhere() {
    let _s = serial();
    let dir = TempDir::new("cli-rt").unwrap();
    let srv = Server::start(&dir.path().join("data")).unwrap();
    let cwd = scratch(&dir, "cwd");

    // To the end: 1 s of maneuver at twice real time; --rm deletes the session, the run stays.
    let out = cli(
        &srv,
        &cwd,
        &[
            "run",
            "--real-time",
            "--set",
            "maneuver.duration_s=1",
            "--set",
            "real_time_factor=2",
            "--csv",
            "rt.csv",
            "--mcap",
            "rt.mcap",
            "--rm",
        ],
    );
    let summary = out.ok().to_string();
    assert!(
        summary.contains("real_time on simulated, finished"),
        "{summary}"
    );
    assert!(
        summary.contains("deadline misses in 1000 steps"),
        "{summary}"
    );
    let run = get(&srv, &format!("/api/v1/runs/{}", run_id_of(&summary)));
    assert_eq!(
        (&run["kind"], &run["state"]),
        (&"real_time".into(), &"finished".into())
    );
    assert_eq!(run["samples"], 1000);
    let csv = std::fs::read_to_string(cwd.join("rt.csv")).unwrap();
    assert_eq!(
        csv.lines().count() as u64 - 1,
        1000,
        "every recorded sample"
    );
    assert!(std::fs::read(cwd.join("rt.mcap"))
        .unwrap()
        .starts_with(MCAP_MAGIC));
    assert_eq!(
        get(&srv, "/api/v1/sessions")["sessions"],
        Value::Array(vec![]),
        "--rm"
    );

    // Stopped from another client mid-run: the follower sees the end, writes the files.
    let mut c = command(&srv, &cwd);
    c.args([
        "run",
        "--real-time",
        "--set",
        "maneuver.duration_s=60",
        "--csv",
        "stop.csv",
    ]);
    let child = spawn(c);
    let id = wait_for(Duration::from_secs(20), || {
        let v = get(&srv, "/api/v1/sessions");
        let running = v["sessions"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["state"] == "running");
        Ok(running.map(|s| s["id"].as_str().unwrap().to_string()))
    })
    .unwrap();
    // A few frames in, so the run has samples.
    std::thread::sleep(Duration::from_millis(300));
    assert!(cli(&srv, &cwd, &["session", "stop", &id])
        .ok()
        .contains("stopped"));
    let out = finish(child);
    let summary = out.ok().to_string();
    assert!(
        summary.contains("real_time on simulated, stopped"),
        "{summary}"
    );
    let run = get(&srv, &format!("/api/v1/runs/{}", run_id_of(&summary)));
    let rows = std::fs::read_to_string(cwd.join("stop.csv"))
        .unwrap()
        .lines()
        .count() as u64
        - 1;
    assert_eq!(Some(rows), run["samples"].as_u64(), "{run}");
    assert!(rows > 0 && rows < 60_000, "{rows}");
    assert_eq!(
        get(&srv, &format!("/api/v1/sessions/{id}"))["state"],
        "stopped",
        "kept without --rm"
    );
}

#[test]
fn tokens_come_from_the_flag_the_environment_or_the_data_dir() {
    let _s = serial();
    let dir = TempDir::new("cli-token").unwrap();
    let data = dir.path().join("data");
    let srv = Server::start(&data).unwrap();
    let cwd = scratch(&dir, "cwd");
    let Some(token) = srv.token() else {
        // The server admits everyone until auth lands: a token changes nothing to check.
        eprintln!("auth is off on this server: only the tokenless path is exercised");
        cli(&srv, &cwd, &["session", "list"]).ok();
        return;
    };
    let no_token = |args: &[&str], data_dir: &Path| {
        let mut c = command(&srv, &cwd);
        c.env_remove("PENDULAB_TOKEN")
            .env("PENDULAB_DATA_DIR", data_dir)
            .args(args);
        finish(spawn(c))
    };
    let err = no_token(&["session", "list"], &cwd.join("none"))
        .fails(5)
        .to_string();
    assert!(err.contains("401") && err.contains("--token"), "{err}");
    // The server's own token file, found through PENDULAB_DATA_DIR.
    no_token(&["session", "list"], &data).ok();
    let mut c = command(&srv, &cwd);
    c.args(["--token", "plb_not-a-token", "session", "list"]);
    finish(spawn(c)).fails(5);
    cli(&srv, &cwd, &["--token", token, "session", "list"]).ok();
    assert!(!err.contains(token), "never printed");
}

#[test]
fn shortened_ids_name_sessions_and_runs_as_the_tables_show_them() {
    let _s = serial();
    let dir = TempDir::new("cli-prefix").unwrap();
    let srv = Server::start(&dir.path().join("data")).unwrap();
    let cwd = scratch(&dir, "cwd");
    let c = |args: &[&str]| cli(&srv, &cwd, args);

    // Short names and dotted paths are one vocabulary, here as offline.
    let id = c(&[
        "session",
        "create",
        "--set",
        "m2=0.25",
        "--set",
        "duration=0.2",
    ])
    .ok()
    .trim()
    .to_string();
    let info = get(&srv, &format!("/api/v1/sessions/{}", &id[..8]));
    assert_eq!(
        info["id"],
        id.as_str(),
        "the 8 characters the dashboard shows"
    );
    assert_eq!(info["config"]["params"]["m2"], 0.25);
    assert_eq!(info["config"]["maneuver"]["duration_s"], 0.2);

    c(&["session", "start", &id[..6]]).ok();
    let run_id = wait_for(Duration::from_secs(30), || {
        let s = get(&srv, &format!("/api/v1/sessions/{id}"));
        Ok((s["state"] == "finished")
            .then(|| s["run_id"].as_str().map(str::to_string))
            .flatten())
    })
    .unwrap();
    let shown = c(&["runs", "show", &run_id[..8], "--json"]).json();
    assert_eq!(shown["id"], run_id.as_str());
    let (status, body) = json_of(
        srv.get(&format!(
            "/api/v1/runs/{}/samples?format=json",
            &run_id[..8]
        ))
        .unwrap(),
    )
    .unwrap();
    assert_eq!(status, StatusCode::OK, "{body}");

    // Too short to be safe, or naming nothing: not found, as before.
    let (status, _) = json_of(srv.get(&format!("/api/v1/runs/{}", &run_id[..3])).unwrap()).unwrap();
    assert_eq!(status, StatusCode::NOT_FOUND);
    let other = if run_id.starts_with("0000") {
        "ffff"
    } else {
        "0000"
    };
    let (status, _) = json_of(srv.get(&format!("/api/v1/runs/{other}")).unwrap()).unwrap();
    assert_eq!(status, StatusCode::NOT_FOUND);
    // Without a token the lab says nothing of what a prefix could mean.
    let anon = srv.as_token(None);
    let (status, _) =
        json_of(anon.get(&format!("/api/v1/runs/{}", &run_id[..8])).unwrap()).unwrap();
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    c(&["session", "delete", &id[..8]]).ok();
    assert_eq!(
        get(&srv, "/api/v1/sessions")["sessions"],
        Value::Array(vec![])
    );
}
