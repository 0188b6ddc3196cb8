//! Restarts, SIGTERM and SIGKILL: finished runs survive; crashed runs read stopped.

use std::time::Duration;

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir};

use crate::{serial, short};

#[test]
fn restart_keeps_sessions_and_runs_and_sigterm_finalizes_running_ones() {
    let _s = serial();
    let dir = TempDir::new("restart").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let (_, s) = json_of(
        srv.post("/api/v1/sessions", &json!({"maneuver": short(0.5)}))
            .unwrap(),
    )
    .unwrap();
    let id = s["id"].as_str().unwrap().to_string();
    let (st, sim) = json_of(
        srv.post("/api/v1/runs/simulate", &json!({"session": id}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED);
    let (_, long) = json_of(
        srv.post("/api/v1/sessions", &json!({"maneuver": short(600.0)}))
            .unwrap(),
    )
    .unwrap();
    let long_id = long["id"].as_str().unwrap().to_string();
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{long_id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let rt_run = v["run_id"].as_str().unwrap().to_string();
    std::thread::sleep(Duration::from_millis(300));
    assert!(srv.terminate().unwrap(), "clean exit on SIGTERM");

    let srv = Server::start(dir.path()).unwrap();
    let (_, list) = json_of(srv.get(&format!("/api/v1/runs?session={id}")).unwrap()).unwrap();
    assert_eq!(list["total"], 1);
    assert_eq!(list["runs"][0]["id"], sim["run_id"]);
    assert_eq!(list["runs"][0]["state"], "finished");
    assert_eq!(list["runs"][0]["summary"], sim["summary"]);
    let (_, run) = json_of(srv.get(&format!("/api/v1/runs/{rt_run}")).unwrap()).unwrap();
    assert_eq!(run["state"], "stopped", "{run}");
    assert_eq!(run["reason"], "server shutting down");
    assert!(run["samples"].as_u64().unwrap() >= 200, "{run}");
    assert_eq!(
        run["samples"], run["summary"]["steps"],
        "every step recorded at shutdown"
    );
    // Sessions come back idle.
    let (st, s) = json_of(srv.get(&format!("/api/v1/sessions/{long_id}")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(s["state"], "idle");
    let (_, page) = json_of(srv.get("/api/v1/runs?limit=1&offset=1").unwrap()).unwrap();
    assert_eq!(page["total"], 2);
    assert_eq!(page["runs"].as_array().unwrap().len(), 1);
}

#[test]
fn sigkill_during_a_real_time_run_leaves_finished_runs_intact() {
    let _s = serial();
    let dir = TempDir::new("sigkill").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let mut finished = Vec::new();
    for d in [0.3, 0.4] {
        let (st, sim) = json_of(
            srv.post(
                "/api/v1/runs/simulate",
                &json!({"config": {"maneuver": short(d)}}),
            )
            .unwrap(),
        )
        .unwrap();
        assert_eq!(st, StatusCode::CREATED);
        finished.push(sim);
    }
    let (_, s) = json_of(
        srv.post("/api/v1/sessions", &json!({"maneuver": short(600.0)}))
            .unwrap(),
    )
    .unwrap();
    let id = s["id"].as_str().unwrap();
    let (_, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    let rt_run = v["run_id"].as_str().unwrap().to_string();
    std::thread::sleep(Duration::from_millis(700));
    srv.kill().unwrap();

    // The database opens and every finished run is whole.
    let db = dir.path().join("pendulab.sqlite");
    let conn = rusqlite::Connection::open(&db).unwrap();
    let check: String = conn
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(check, "ok");
    for sim in &finished {
        let rid = sim["run_id"].as_str().unwrap();
        let (state, n): (String, i64) = conn
            .query_row(
                "SELECT state, (SELECT COALESCE(SUM(n), 0) FROM sample_batches WHERE run = runs.seq)
                 FROM runs WHERE id = ?1",
                [rid],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .unwrap();
        assert_eq!(state, "finished");
        assert_eq!(n as u64, sim["summary"]["steps"].as_u64().unwrap());
    }
    drop(conn);

    // On restart the crashed run reads stopped ("server exited"), with what was flushed.
    let srv = Server::start(dir.path()).unwrap();
    let (_, run) = json_of(srv.get(&format!("/api/v1/runs/{rt_run}")).unwrap()).unwrap();
    assert_eq!(run["state"], "stopped", "{run}");
    assert_eq!(run["reason"], "server exited");
    assert!(run["samples"].as_u64().unwrap() > 0, "{run}");
    for sim in &finished {
        let (_, r) = json_of(
            srv.get(&format!("/api/v1/runs/{}", sim["run_id"].as_str().unwrap()))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(r["state"], "finished");
        assert_eq!(r["summary"], sim["summary"]);
    }
}

#[test]
fn a_second_server_on_the_same_data_directory_refuses_to_start() {
    let _s = serial();
    let dir = TempDir::new("lock").unwrap();
    let first = Server::start(dir.path()).unwrap();
    let (_, s) = json_of(first.post("/api/v1/sessions", &json!({})).unwrap()).unwrap();
    let out = std::process::Command::new(pendulab_test_support::server_binary().unwrap())
        .args([
            "--listen",
            "127.0.0.1:0",
            "--zenoh-listen",
            "tcp/127.0.0.1:0",
        ])
        .arg("--data-dir")
        .arg(dir.path())
        .env("PENDULAB_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the second server exited non-zero");
    assert!(
        stderr.contains("in use by another pendulab-server") && stderr.contains("pid "),
        "names the holder: {stderr}"
    );
    // The first server is untouched: its session is still there.
    let id = s["id"].as_str().unwrap();
    let (st, _) = json_of(first.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
}

#[test]
fn the_session_limit_holds_for_restored_sessions() {
    let _s = serial();
    let dir = TempDir::new("restore-limit").unwrap();
    let srv = Server::start_with(dir.path(), &["--max-sessions", "3"]).unwrap();
    let mut ids = Vec::new();
    for _ in 0..3 {
        let (st, s) = json_of(srv.post("/api/v1/sessions", &json!({})).unwrap()).unwrap();
        assert_eq!(st, StatusCode::CREATED);
        ids.push(s["id"].as_str().unwrap().to_string());
        std::thread::sleep(Duration::from_millis(5)); // distinct creation times
    }
    assert!(srv.terminate().unwrap());
    let srv = Server::start_with(dir.path(), &["--max-sessions", "2"]).unwrap();
    let (_, list) = json_of(srv.get("/api/v1/sessions").unwrap()).unwrap();
    let restored: Vec<&str> = list["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        restored,
        [ids[0].as_str(), ids[1].as_str()],
        "the oldest two"
    );
    let (st, _) = json_of(srv.post("/api/v1/sessions", &json!({})).unwrap()).unwrap();
    assert_eq!(st, StatusCode::TOO_MANY_REQUESTS);
    assert!(srv.terminate().unwrap());
    // Nothing was lost: a larger limit brings the third back.
    let srv = Server::start_with(dir.path(), &["--max-sessions", "3"]).unwrap();
    let (_, list) = json_of(srv.get("/api/v1/sessions").unwrap()).unwrap();
    assert_eq!(list["sessions"].as_array().unwrap().len(), 3);
}
