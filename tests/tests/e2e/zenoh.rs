//! zenoh: telemetry to a subscriber in another process, two nodes through a router,
//! commands on exact and wildcard keys. Loopback endpoints on free ports, scouting off,
//! every wait bounded (zenoh's synchronous API with timeouts).

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use ::zenoh::Wait as _;
use pendulab_protocol::keys;
use pendulab_test_support::zenoh_peer::{self, endpoint, free_port, Zsub};
use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

const WAIT: Duration = Duration::from_secs(20);

fn zsub_bin() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_zsub"))
}

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn post(srv: &Server, path: &str) -> (StatusCode, Value) {
    json_of(srv.post(path, &json!({})).unwrap()).unwrap()
}

fn session_state(srv: &Server, id: &str) -> Value {
    json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap())
        .unwrap()
        .1
}

/// Waits for the liveliness token `key` (history on: tokens declared before count).
fn wait_token(z: &::zenoh::Session, key: &str) {
    let live = z
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .wait()
        .unwrap();
    let got = live.recv_timeout(WAIT).unwrap();
    assert!(got.is_some(), "no liveliness token {key}");
}

#[test]
fn subscriber_in_another_process_gets_every_frame_of_a_real_time_run() {
    let _s = serial();
    let dir = TempDir::new("zenoh-frames").unwrap();
    let zport = free_port().unwrap();
    let zep = endpoint(zport);
    let srv = Server::start_with(dir.path(), &["--node", "rig-a", "--zenoh-listen", &zep]).unwrap();
    let id = create(&srv, json!({"maneuver": {"duration_s": 2.0}}));

    let telemetry = keys::telemetry("rig-a", &id);
    let token = keys::session("rig-a", &id);
    let state = keys::state("rig-a", &id);
    let sub = Zsub::start(
        zsub_bin(),
        &[
            "--connect",
            &zep,
            "--key",
            &telemetry,
            "--wait-token",
            &token,
            "--ready-query",
            &state,
            "--idle-exit-ms",
            "1500",
        ],
        WAIT,
    )
    .unwrap();

    let (st, v) = post(&srv, &format!("/api/v1/sessions/{id}/start"));
    assert_eq!(st, StatusCode::OK, "{v}");
    let run_id = v["run_id"].as_str().unwrap().to_string();
    wait_for(Duration::from_secs(30), || {
        let s = session_state(&srv, &id);
        Ok((s["state"] != "running").then_some(()))
    })
    .unwrap();
    assert_eq!(session_state(&srv, &id)["state"], "finished");
    let lines = sub.finish(Duration::from_secs(30)).unwrap();

    let (st, run) = json_of(srv.get(&format!("/api/v1/runs/{run_id}")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{run}");
    let recorded = run["samples"].as_u64().unwrap();
    assert!(recorded >= 1990, "a 2 s run at 1 kHz: {run}");

    let mut ks = Vec::new();
    let mut seqs = Vec::new();
    for line in &lines {
        let m: Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        assert_eq!(m["v"], 1, "{m}");
        assert_ne!(m["type"], "dropped", "the zenoh feed lost messages: {m}");
        if m["type"] != "frames" || m["run"] != run_id.as_str() {
            continue;
        }
        seqs.push(m["seq"].as_u64().unwrap());
        let k0 = m["k0"].as_u64().unwrap();
        for (i, s) in m["samples"].as_array().unwrap().iter().enumerate() {
            let k = s["k"].as_u64().unwrap();
            assert_eq!(k, k0 + i as u64, "{m}");
            assert_eq!(s["x"].as_array().unwrap().len(), 4);
            assert!(s["u"].is_number());
            ks.push(k);
        }
    }
    assert!(!ks.is_empty(), "no frames received ({} lines)", lines.len());
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "frames out of order: {seqs:?}"
    );
    for w in ks.windows(2) {
        assert_eq!(w[1], w[0] + 1, "gap or reorder in k after {}", w[0]);
    }
    assert_eq!(
        ks.len() as u64,
        recorded,
        "zenoh frames vs recorded samples (k {}..={})",
        ks[0],
        ks[ks.len() - 1]
    );
}

#[test]
fn two_nodes_through_a_router_are_seen_and_both_answer_the_sessions_query() {
    let _s = serial();
    let router_ep = endpoint(free_port().unwrap());
    let router = zenoh_peer::open(
        zenoh_peer::config("router", std::slice::from_ref(&router_ep), &[]).unwrap(),
    )
    .unwrap();
    let (da, db) = (
        TempDir::new("zenoh-node-a").unwrap(),
        TempDir::new("zenoh-node-b").unwrap(),
    );
    let (pa, pb) = (
        endpoint(free_port().unwrap()),
        endpoint(free_port().unwrap()),
    );
    let a = Server::start_with(
        da.path(),
        &[
            "--node",
            "lab-a",
            "--zenoh-listen",
            &pa,
            "--zenoh-connect",
            &router_ep,
        ],
    )
    .unwrap();
    let b = Server::start_with(
        db.path(),
        &[
            "--node",
            "lab-b",
            "--zenoh-listen",
            &pb,
            "--zenoh-connect",
            &router_ep,
        ],
    )
    .unwrap();
    let ida = create(&a, json!({}));
    let idb = create(&b, json!({}));

    // The watcher is a dashboard: a client of the router. (A peer behind the router got
    // no liveliness tokens from zenoh 1.10.2 in this topology, though the router had them
    // and queries went through; clients are how dashboards attach to a router anyway.)
    let watcher = zenoh_peer::open(
        zenoh_peer::config("client", &[], std::slice::from_ref(&router_ep)).unwrap(),
    )
    .unwrap();
    let live = watcher
        .liveliness()
        .declare_subscriber("pendulab/**")
        .history(true)
        .wait()
        .unwrap();
    let want: BTreeSet<String> = [
        keys::node("lab-a"),
        keys::node("lab-b"),
        keys::session("lab-a", &ida),
        keys::session("lab-b", &idb),
    ]
    .into_iter()
    .collect();
    let mut seen = BTreeSet::new();
    let deadline = Instant::now() + WAIT;
    while !want.is_subset(&seen) {
        match live.recv_deadline(deadline).unwrap() {
            Some(s) => {
                seen.insert(s.key_expr().as_str().to_string());
            }
            None => panic!("liveliness tokens seen {seen:?}, wanted {want:?}"),
        }
    }

    let replies =
        zenoh_peer::query(&watcher, "pendulab/*/sessions", Duration::from_secs(5)).unwrap();
    let mut by_key = std::collections::BTreeMap::new();
    for (key, payload) in replies {
        let v: Value = serde_json::from_str(&payload).unwrap();
        let ids: Vec<String> = v["sessions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["id"].as_str().unwrap().to_string())
            .collect();
        by_key.insert(key, ids);
    }
    assert_eq!(
        by_key.get(&keys::sessions("lab-a")),
        Some(&vec![ida.clone()]),
        "{by_key:?}"
    );
    assert_eq!(
        by_key.get(&keys::sessions("lab-b")),
        Some(&vec![idb.clone()]),
        "{by_key:?}"
    );

    // A deleted session's token goes away.
    let (st, _) = (
        a.delete(&format!("/api/v1/sessions/{ida}"))
            .unwrap()
            .status(),
        (),
    );
    assert_eq!(st, StatusCode::NO_CONTENT);
    let gone = keys::session("lab-a", &ida);
    loop {
        match live.recv_deadline(Instant::now() + WAIT).unwrap() {
            Some(s) if s.key_expr().as_str() == gone => {
                assert_eq!(s.kind(), ::zenoh::sample::SampleKind::Delete);
                break;
            }
            Some(_) => {}
            None => panic!("the token of a deleted session stayed"),
        }
    }
    drop(live);
    watcher.close().wait().unwrap();
    assert!(a.terminate().unwrap());
    assert!(b.terminate().unwrap());
    router.close().wait().unwrap();
}

#[test]
fn estop_on_the_exact_key_stops_a_run_and_a_wildcard_put_does_not() {
    let _s = serial();
    let dir = TempDir::new("zenoh-estop").unwrap();
    let zep = endpoint(free_port().unwrap());
    let srv = Server::start_with(dir.path(), &["--node", "rig-e", "--zenoh-listen", &zep]).unwrap();
    let id = create(&srv, json!({"maneuver": {"duration_s": 60.0}}));
    let z = zenoh_peer::peer_to(&zep).unwrap();
    wait_token(&z, &keys::session("rig-e", &id));
    let (st, v) = post(&srv, &format!("/api/v1/sessions/{id}/start"));
    assert_eq!(st, StatusCode::OK, "{v}");

    // zenoh puts carry no token: until the owner turns zenoh commands on, even a valid
    // e-stop on the exact key is refused.
    z.put(keys::cmd("rig-e", &id, keys::Cmd::Estop), "")
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(session_state(&srv, &id)["state"], "running");
    let (st, v) = json_of(
        srv.patch(
            &format!("/api/v1/sessions/{id}"),
            &json!({"commands": {"zenoh": true}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["commands"]["zenoh"], true, "{v}");

    // A wildcard put, and invalid payloads on the exact keys: nothing happens.
    z.put("pendulab/*/sessions/*/cmd/estop", "{}")
        .wait()
        .unwrap();
    z.put(format!("pendulab/rig-e/sessions/{id}/cmd/*"), "{}")
        .wait()
        .unwrap();
    z.put(keys::cmd("rig-e", &id, keys::Cmd::Estop), r#"{"bogus":1}"#)
        .wait()
        .unwrap();
    z.put(
        keys::cmd("rig-e", &id, keys::Cmd::Reference),
        r#"{"theta1":"up"}"#,
    )
    .wait()
    .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let s = session_state(&srv, &id);
    assert_eq!(s["state"], "running", "{s}");

    // A valid reference on the exact key reaches the loop (the session records it).
    z.put(
        keys::cmd("rig-e", &id, keys::Cmd::Reference),
        r#"{"theta1":0.8}"#,
    )
    .wait()
    .unwrap();
    wait_for(WAIT, || {
        let s = session_state(&srv, &id);
        Ok((s["config"]["maneuver"]["final"][0] == 0.8).then_some(()))
    })
    .unwrap();

    z.put(keys::cmd("rig-e", &id, keys::Cmd::Estop), "")
        .wait()
        .unwrap();
    let s = wait_for(WAIT, || {
        let s = session_state(&srv, &id);
        Ok((s["state"] != "running").then_some(s))
    })
    .unwrap();
    assert_eq!(s["state"], "stopped", "{s}");
    assert_eq!(s["reason"], "e-stop", "{s}");

    // The state queryable answers like GET …/state.
    let replies =
        zenoh_peer::query(&z, &keys::state("rig-e", &id), Duration::from_secs(5)).unwrap();
    assert_eq!(replies.len(), 1, "{replies:?}");
    let frame: Value = serde_json::from_str(&replies[0].1).unwrap();
    assert_eq!(frame["state"], "stopped");
    assert!(frame["k"].as_u64().unwrap() > 0);
    z.close().wait().unwrap();
}
