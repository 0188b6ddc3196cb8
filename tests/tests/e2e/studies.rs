//! Design studies against the real server: create (202 + Location), progress to done over
//! REST, the WebSocket and zenoh, results as CSV and JSON (one row per point), cancel by
//! the owner (not by another operator), 422 naming the field, 403 for an observer.

use std::net::TcpStream;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pendulab_protocol::keys;
use pendulab_test_support::zenoh_peer::{self, endpoint, free_port};
use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};
use tungstenite::Message;
use zenoh::Wait as _;

use crate::serial;

fn mint(srv: &Server, name: &str, role: &str) -> String {
    let (st, v) = json_of(
        srv.post("/api/v1/tokens", &json!({"name": name, "role": role}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["token"].as_str().unwrap().to_string()
}

/// Table 1 LQG, `secs` long with a 0.1 s dwell per step (the path takes 1.8 s), m2 over
/// `m2`, `seeds` per point. Runs of 8 s: with sensor noise θ1 settles into its 1° band
/// as late as 5.8 s for some seeds, and the success rule asks for 1 s of it before the end
/// (6 s runs made half the points fail on the seed alone).
fn study(secs: f64, m2: Value, seeds: u32) -> Value {
    json!({
        "base": {"maneuver": {"duration_s": secs, "schedule": {"dwell_s": 0.1}}},
        "axes": [{"param": "m2", "values": m2}],
        "seeds_per_point": seeds,
        "feasible_at_nm": 1.5,
    })
}

fn get(srv: &Server, id: &str) -> Value {
    let (st, v) = json_of(srv.get(&format!("/api/v1/studies/{id}")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    v
}

fn wait_state(srv: &Server, id: &str, state: &str) -> Value {
    wait_for(Duration::from_secs(120), || {
        let v = get(srv, id);
        Ok((v["progress"]["state"] == state).then_some(v))
    })
    .unwrap_or_else(|e| panic!("study {id} never {state}: {e}; {}", get(srv, id)))
}

/// Every StudyProgress message of the study's WebSocket, until the server closes it.
fn events(srv: &Server, id: &str) -> Vec<Value> {
    let hostport = srv.base.trim_start_matches("http://");
    let tcp = TcpStream::connect(hostport).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let uri = format!("ws://{hostport}/api/v1/studies/{id}/events")
        .parse()
        .unwrap();
    let mut req = tungstenite::client::ClientRequestBuilder::new(uri);
    if let Some(t) = srv.token() {
        req = req.with_header("Authorization", format!("Bearer {t}"));
    }
    let (mut ws, resp) = tungstenite::client::client(req, tcp).unwrap();
    assert_eq!(resp.status().as_u16(), 101);
    let mut out = Vec::new();
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => out.push(serde_json::from_str(t.as_str()).unwrap()),
            Ok(Message::Close(_)) | Err(_) => return out,
            Ok(_) => {}
        }
    }
}

#[test]
fn a_study_runs_to_done_reports_progress_and_exports_every_point() {
    let _s = serial();
    let dir = TempDir::new("studies").unwrap();
    let zep = endpoint(free_port().unwrap());
    let srv = Server::start_with(dir.path(), &["--node", "rig-s", "--zenoh-listen", &zep]).unwrap();
    // zenoh: every progress message of this node's studies.
    let z = zenoh_peer::peer_to(&zep).unwrap();
    let seen: Arc<Mutex<Vec<(String, Value)>>> = Arc::default();
    let sink = seen.clone();
    let _sub = z
        .declare_subscriber("pendulab/rig-s/studies/**")
        .callback(move |s| {
            let text = s.payload().try_to_string().unwrap_or_default().into_owned();
            if let Ok(v) = serde_json::from_str::<Value>(&text) {
                sink.lock()
                    .unwrap()
                    .push((s.key_expr().as_str().to_string(), v));
            }
        })
        .wait()
        .unwrap();
    // The subscriber's interest reaches the server before the study starts.
    std::thread::sleep(Duration::from_millis(500));

    let alice = srv.as_token(Some(&mint(&srv, "alice", "operator")));
    let resp = alice
        .post("/api/v1/studies", &study(8.0, json!([0.3, 0.5, 0.8]), 2))
        .unwrap();
    let location = resp
        .headers()
        .get("location")
        .and_then(|l| l.to_str().ok())
        .map(str::to_string);
    let (st, info) = json_of(resp).unwrap();
    assert_eq!(st, StatusCode::ACCEPTED, "{info}");
    let id = info["id"].as_str().unwrap().to_string();
    assert_eq!(location.as_deref(), Some(&*format!("/api/v1/studies/{id}")));
    assert_eq!(info["owner"], "alice");
    assert_eq!(info["progress"]["total"], 6);

    let ws = events(&srv, &id);
    let last = ws.last().cloned().unwrap_or(Value::Null);
    assert_eq!(last["state"], "done", "{ws:?}");
    assert_eq!(last["done"], 6);
    let done = wait_state(&srv, &id, "done");
    assert_eq!(done["progress"]["done"], 6);
    let summary = &done["summary"];
    assert_eq!(summary["points"], 6, "{summary}");
    assert_eq!(summary["successes"], 6, "{summary}");
    assert_eq!(summary["tradeoffs"][0]["verdict"], "confirmed", "{summary}");

    // Results: one CSV row per point under the header, and the same points as JSON.
    let resp = srv
        .get(&format!("/api/v1/studies/{id}/results?format=csv"))
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let csv = resp.text().unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + 6, "{csv}");
    assert!(
        lines[0].starts_with("index,m2,seed,max_abs_u_nm"),
        "{}",
        lines[0]
    );
    assert!(lines[6].starts_with("5,0.8,2,"), "{}", lines[6]);
    let feasible = summary["feasible"].as_array().map(Vec::len).unwrap_or(0);
    assert!(feasible >= 2, "m2 = 0.3 needs < 1.5 N·m: {summary}");
    let (st, points) = json_of(
        srv.get(&format!("/api/v1/studies/{id}/results?format=json"))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(points.as_array().map(Vec::len), Some(6));
    assert_eq!(points[5]["coords"], json!([0.8]));
    assert_eq!(
        status_of(srv.get(&format!("/api/v1/studies/{id}/results?format=xml"))),
        StatusCode::BAD_REQUEST
    );

    // The list, paged.
    let (st, list) = json_of(srv.get("/api/v1/studies?limit=10").unwrap()).unwrap();
    assert_eq!((st, list["total"].as_u64()), (StatusCode::OK, Some(1)));
    assert_eq!(list["studies"][0]["id"], id.as_str());

    // zenoh saw it end, on its own key.
    let key = keys::study_progress("rig-s", &id);
    wait_for(Duration::from_secs(10), || {
        let s = seen.lock().unwrap();
        Ok(s.iter()
            .any(|(k, v)| *k == key && v["state"] == "done")
            .then_some(()))
    })
    .unwrap_or_else(|e| panic!("no done on {key}: {e}; {:?}", seen.lock().unwrap()));
}

fn status_of(r: Result<pendulab_test_support::Response, String>) -> StatusCode {
    r.unwrap().status()
}

#[test]
fn owners_cancel_others_may_not_and_bad_studies_name_the_field() {
    let _s = serial();
    let dir = TempDir::new("studies-cancel").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let alice = srv.as_token(Some(&mint(&srv, "alice", "operator")));
    let bob = srv.as_token(Some(&mint(&srv, "bob", "operator")));
    let eve = srv.as_token(Some(&mint(&srv, "eve", "observer")));

    // An observer reads, but may not start a study.
    let (st, p) = json_of(
        eve.post("/api/v1/studies", &study(1.0, json!([0.3]), 1))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::FORBIDDEN, "{p}");

    // 422s that name the field; 400 for an unknown one.
    for (body, field) in [
        (json!({"axes": [{"param": "m2", "from": 0.1}]}), "axes[0]"),
        (json!({"seeds_per_point": 0}), "seeds_per_point"),
        (
            json!({"axes": [{"param": "l1", "from": 0.1, "to": 0.5, "count": 200000}]}),
            "axes",
        ),
        (json!({"preset": "table9"}), "preset"),
        (json!({"feasible_at_nm": -1}), "feasible_at_nm"),
    ] {
        let (st, p) = json_of(alice.post("/api/v1/studies", &body).unwrap()).unwrap();
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {p}");
        assert_eq!(p["errors"][0]["field"], field, "{body}: {p}");
    }
    let (st, p) = json_of(alice.post("/api/v1/studies", &json!({"axis": []})).unwrap()).unwrap();
    assert!(st.is_client_error(), "{p}");
    assert!(p["detail"].as_str().unwrap_or("").contains("axis"), "{p}");

    // A long study: 2000 points of 10 s.
    let (st, info) = json_of(
        alice
            .post(
                "/api/v1/studies",
                &json!({"base": {"maneuver": {"duration_s": 10.0}},
                        "axes": [{"param": "seed", "values": (1..=2000).collect::<Vec<u32>>()}]}),
            )
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::ACCEPTED, "{info}");
    let id = info["id"].as_str().unwrap().to_string();
    wait_for(Duration::from_secs(60), || {
        Ok((get(&srv, &id)["progress"]["done"].as_u64().unwrap_or(0) > 0).then_some(()))
    })
    .unwrap();
    let cancel = format!("/api/v1/studies/{id}/cancel");
    let (st, p) = json_of(bob.post(&cancel, &json!({})).unwrap()).unwrap();
    assert_eq!(st, StatusCode::FORBIDDEN, "{p}");
    assert!(p["detail"].as_str().unwrap_or("").contains("alice"), "{p}");
    let (st, p) = json_of(eve.post(&cancel, &json!({})).unwrap()).unwrap();
    assert_eq!(st, StatusCode::FORBIDDEN, "{p}");
    let (st, v) = json_of(alice.post(&cancel, &json!({})).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let end = wait_state(&srv, &id, "cancelled");
    let done = end["progress"]["done"].as_u64().unwrap();
    assert!(done > 0 && done < 2000, "{end}");
    assert_eq!(end["summary"]["points"].as_u64(), Some(done), "{end}");
    // Its finished points are kept: one row each.
    let csv = srv
        .get(&format!("/api/v1/studies/{id}/results"))
        .unwrap()
        .text()
        .unwrap();
    assert_eq!(csv.lines().count() as u64, 1 + done);
    // An unknown study.
    assert_eq!(
        status_of(srv.get("/api/v1/studies/no-such-study")),
        StatusCode::NOT_FOUND
    );
}

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// `pendulab study FILE.toml`: in this process (no server named) and on the server
/// (`--remote`); the same points either way, one CSV row each, and the plots drawn.
#[test]
fn the_cli_runs_a_study_here_and_on_the_server_with_the_same_points() {
    let _s = serial();
    let dir = TempDir::new("studies-cli").unwrap();
    let file = dir.path().join("s.toml");
    std::fs::write(
        &file,
        r#"
preset = "table1"
seeds_per_point = 2
[base.maneuver]
duration_s = 8.0
schedule = { dwell_s = 0.1 }
[[axes]]
param = "m2"
values = [0.3, 0.5]
[[axes]]
param = "u_max"
values = [0.05, 5.0]
[output]
csv = "here.csv"
[[output.plot]]
kind = "heatmap"
file = "heat.png"
[[output.plot]]
kind = "line"
file = "line.png"
metric = "max_abs_u"
"#,
    )
    .unwrap();
    let run = |cmd: &mut std::process::Command| {
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{:?}\n{}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let here = run(
        std::process::Command::new(pendulab_test_support::cli_binary().unwrap())
            .env_remove("PENDULAB_SERVER")
            .args(["study", "--quiet"])
            .arg(&file),
    );
    assert!(here.contains("points 8  successes 4"), "{here}");
    let csv = std::fs::read_to_string(dir.path().join("here.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 8, "{csv}");
    for png in ["heat.png", "line.png"] {
        let bytes = std::fs::read(dir.path().join(png)).unwrap();
        assert!(bytes.starts_with(PNG_MAGIC), "{png}");
    }
    // The same study on the server: the same rows, bit for bit.
    let srv = Server::start(&dir.path().join("data")).unwrap();
    let there_csv = dir.path().join("there.csv");
    let there = run(srv
        .cli()
        .unwrap()
        .args(["study", "--quiet", "--remote", "--csv"])
        .arg(&there_csv)
        .arg(&file));
    assert!(there.contains("points 8  successes 4"), "{there}");
    assert_eq!(std::fs::read_to_string(&there_csv).unwrap(), csv);
}

#[test]
fn a_benchmark_board_runs_as_a_study_and_the_cli_prints_the_same_table() {
    let _s = serial();
    let dir = TempDir::new("studies-bench").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    // An unknown board is refused by name, and nothing is queued.
    let (st, v) = json_of(
        srv.post(
            "/api/v1/studies",
            &json!({"benchmark": {"board": "sim-v9"}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v.to_string().contains("benchmark.board"), "{v}");
    assert!(v.to_string().contains("sim-v9"), "{v}");
    // sim-v1 over REST: one point, the board's table in the summary.
    let (st, v) = json_of(
        srv.post(
            "/api/v1/studies",
            &json!({"benchmark": {"board": "sim-v1"}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::ACCEPTED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let done = wait_state(&srv, &id, "done");
    assert_eq!(done["progress"]["total"], 1);
    let table = &done["summary"]["benchmark"];
    assert_eq!(table["board"], "sim-v1");
    assert_eq!(table["metrics"]["success"], true, "{done}");
    let score = table["score"].as_f64().unwrap();
    // The CLI here and on the server print the same table.
    let cli = |remote: bool| {
        let mut cmd = srv.cli().unwrap();
        if !remote {
            cmd.env_remove("PENDULAB_SERVER");
        }
        cmd.args([
            "benchmark",
            "realaigym",
            "--board",
            "sim-v1",
            "--json",
            "--quiet",
        ]);
        if remote {
            cmd.arg("--remote");
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<Value>(&out.stdout).unwrap()
    };
    let there = cli(true);
    assert_eq!(there["table"]["score"].as_f64(), Some(score));
    let here = cli(false);
    assert_eq!(here["table"], there["table"]);
}
