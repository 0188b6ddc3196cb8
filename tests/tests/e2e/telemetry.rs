//! The WebSocket stream: gap-free frames, a stalled client that harms no one, e-stop and
//! malformed commands over the socket.
//!
//! The client is the synchronous `tungstenite` one over a `TcpStream` with read and write
//! timeouts, so every wait is bounded.

use std::net::TcpStream;
use std::time::{Duration, Instant};

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};
use tungstenite::{Message, WebSocket};

use crate::{serial, short};

/// Longest a single read may block.
const READ_TIMEOUT: Duration = Duration::from_secs(10);

type Ws = WebSocket<TcpStream>;

fn connect(srv: &Server, id: &str, query: &str) -> Ws {
    let hostport = srv.base.trim_start_matches("http://");
    let tcp = TcpStream::connect(hostport).unwrap();
    tcp.set_read_timeout(Some(READ_TIMEOUT)).unwrap();
    tcp.set_write_timeout(Some(READ_TIMEOUT)).unwrap();
    let uri = format!("ws://{hostport}/api/v1/sessions/{id}/stream?{query}")
        .parse()
        .unwrap();
    let mut req = tungstenite::client::ClientRequestBuilder::new(uri);
    if let Some(t) = srv.token() {
        req = req.with_header("Authorization", format!("Bearer {t}"));
    }
    let (ws, resp) = tungstenite::client::client(req, tcp).unwrap();
    assert_eq!(resp.status().as_u16(), 101);
    ws
}

/// The next JSON text message (pings and pongs are answered by tungstenite and skipped).
fn next(ws: &mut Ws) -> Value {
    loop {
        match ws.read().unwrap() {
            Message::Text(t) => return serde_json::from_str(t.as_str()).unwrap(),
            Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => {}
            m => panic!("unexpected message {m:?}"),
        }
    }
}

fn send(ws: &mut Ws, text: &str) {
    ws.send(Message::text(text)).unwrap();
}

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn post(srv: &Server, path: &str) -> Value {
    let (st, v) = json_of(srv.post(path, &json!({})).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{path}: {v}");
    v
}

/// What a client saw of one run.
#[derive(Default)]
struct Seen {
    ks: Vec<u64>,
    dropped: u64,
    run_id: String,
    end: Value,
}

/// Reads until the run's `run_ended` event (bounded), checking `seq` has no gaps.
fn read_run(ws: &mut Ws, within: Duration) -> Seen {
    let deadline = Instant::now() + within;
    let mut seen = Seen::default();
    let mut seq: Option<u64> = None;
    while Instant::now() < deadline {
        let m = next(ws);
        if let Some(s) = m["seq"].as_u64() {
            if let Some(prev) = seq {
                assert_eq!(s, prev + 1, "seq has no gaps: {m}");
            }
            seq = Some(s);
        }
        match m["type"].as_str().unwrap() {
            "frames" => {
                assert_eq!(m["v"], 1);
                seen.run_id = m["run"].as_str().unwrap().to_string();
                for s in m["samples"].as_array().unwrap() {
                    seen.ks.push(s["k"].as_u64().unwrap());
                }
            }
            "dropped" => seen.dropped += m["count"].as_u64().unwrap(),
            "event" if m["event"] == "run_ended" => {
                seen.end = m;
                return seen;
            }
            "event" | "subscribed" => {}
            other => panic!("unexpected {other}: {m}"),
        }
    }
    panic!("no run_ended within {within:?}");
}

fn assert_gap_free(seen: &Seen, recorded: u64) {
    let n = seen.ks.len() as u64;
    assert!(n > 1000, "a 2 s run has ~2000 steps, saw {n}");
    for (i, k) in seen.ks.iter().enumerate() {
        assert_eq!(*k, i as u64, "k is contiguous from 0");
    }
    assert_eq!(n, recorded, "every recorded sample was streamed");
}

fn recorded_samples(srv: &Server, run_id: &str) -> u64 {
    wait_for(Duration::from_secs(10), || {
        let (st, v) = json_of(srv.get(&format!("/api/v1/runs/{run_id}"))?)?;
        Ok((st == StatusCode::OK && v["ended_at_ms"].is_number())
            .then(|| v["samples"].as_u64())
            .flatten())
    })
    .unwrap()
}

fn misses(srv: &Server, id: &str) -> (u64, u64) {
    let (_, s) = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap()).unwrap();
    (
        s["deadline_misses"].as_u64().unwrap(),
        s["steps"].as_u64().unwrap(),
    )
}

#[test]
fn every_frame_arrives_and_a_stalled_client_harms_no_one() {
    let _s = serial();
    let dir = TempDir::new("ws-stream").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({"maneuver": short(2.0)}));

    // (a) One client, decimation 1: every step, in order, as recorded.
    let mut a = connect(&srv, &id, "decimation=1&batch_hz=100&fields=k,u");
    let sub = next(&mut a);
    assert_eq!(sub["type"], "subscribed", "{sub}");
    assert_eq!(sub["fields"], "k,u");
    post(&srv, &format!("/api/v1/sessions/{id}/start"));
    let seen = read_run(&mut a, Duration::from_secs(20));
    assert_eq!(seen.dropped, 0);
    assert_eq!(seen.end["state"], "finished", "{}", seen.end);
    let recorded = recorded_samples(&srv, &seen.run_id);
    assert_gap_free(&seen, recorded);
    let (base_misses, base_steps) = misses(&srv, &id);

    // (b) The same run with a second client that subscribes at full rate with a tiny
    // queue and does not read.
    post(&srv, &format!("/api/v1/sessions/{id}/reset"));
    let mut stalled = connect(&srv, &id, "batch_hz=1000&queue=4&fields=all");
    assert_eq!(next(&mut stalled)["type"], "subscribed");
    post(&srv, &format!("/api/v1/sessions/{id}/start"));
    let seen = read_run(&mut a, Duration::from_secs(20));
    assert_eq!(seen.dropped, 0, "the reading client lost nothing");
    let recorded = recorded_samples(&srv, &seen.run_id);
    assert_gap_free(&seen, recorded);
    let (stalled_misses, steps) = misses(&srv, &id);
    // A client that could stall the loop would make it miss nearly every period (and a
    // loop that waited on it would never finish the run); the slack (25 % of steps)
    // absorbs this shared machine's scheduling noise in a debug build, which reached
    // 6.6 % in one CI run against 0.05 % in the run before it.
    let bound = base_misses + 20 + steps / 4;
    assert!(
        stalled_misses <= bound,
        "deadline misses {stalled_misses} with a stalled client vs {base_misses} without \
         ({base_steps} and {steps} steps)"
    );
    // The stalled client resumes and is told what it lost.
    let late = read_run(&mut stalled, Duration::from_secs(30));
    assert!(
        late.dropped > 0,
        "the stalled client is told it dropped batches"
    );
    assert_eq!(late.run_id, seen.run_id);
    // Its frames are still in order, with holes only where it was told of drops.
    assert!(late.ks.windows(2).all(|w| w[0] < w[1]));

    // An unknown session is a 404 before any upgrade.
    let hostport = srv.base.trim_start_matches("http://");
    let tcp = TcpStream::connect(hostport).unwrap();
    tcp.set_read_timeout(Some(READ_TIMEOUT)).unwrap();
    let url = format!("ws://{hostport}/api/v1/sessions/nope/stream");
    match tungstenite::client::client(url.as_str(), tcp) {
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
            assert_eq!(r.status().as_u16(), 404)
        }
        other => panic!("expected 404, got {:?}", other.map(|(_, r)| r.status())),
    }
}

#[test]
fn estop_over_the_socket_stops_the_run_with_zero_torque() {
    let _s = serial();
    let dir = TempDir::new("ws-estop").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({"maneuver": short(60.0)}));
    let mut ws = connect(&srv, &id, "batch_hz=50&fields=k,u");
    assert_eq!(next(&mut ws)["type"], "subscribed");
    post(&srv, &format!("/api/v1/sessions/{id}/start"));
    // Some frames first.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no frames");
        if next(&mut ws)["type"] == "frames" {
            break;
        }
    }
    send(&mut ws, r#"{"type":"estop"}"#);
    let mut acked = false;
    let mut ended = None;
    let deadline = Instant::now() + Duration::from_secs(10);
    while ended.is_none() || !acked {
        assert!(Instant::now() < deadline, "no ack and run_ended");
        let m = next(&mut ws);
        match (m["type"].as_str().unwrap(), m["event"].as_str()) {
            ("ack", _) => {
                assert_eq!(m["command"], "estop");
                acked = true;
            }
            ("event", Some("run_ended")) => ended = Some(m),
            ("error", _) => panic!("{m}"),
            _ => {}
        }
    }
    let ended = ended.unwrap();
    assert_eq!(ended["state"], "stopped", "{ended}");
    assert_eq!(ended["reason"], "e-stop", "{ended}");
    let (_, info) = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
    assert_eq!(info["state"], "stopped");
    assert_eq!(info["reason"], "e-stop");
    // Zero torque from then on: the loop no longer steps (the plant got u = 0 at the end).
    let (_, s1) = misses(&srv, &id);
    std::thread::sleep(Duration::from_millis(200));
    let (_, s2) = misses(&srv, &id);
    assert_eq!(s1, s2, "no steps after the e-stop");
    let run_id = ended["run"].as_str().unwrap();
    let (_, run) = json_of(srv.get(&format!("/api/v1/runs/{run_id}")).unwrap()).unwrap();
    assert_eq!(run["state"], "stopped");
    assert_eq!(run["reason"], "e-stop");
    // A second e-stop is refused politely.
    send(&mut ws, r#"{"type":"estop"}"#);
    loop {
        let m = next(&mut ws);
        if m["type"] == "error" {
            assert!(m["message"].as_str().unwrap().contains("stopped"), "{m}");
            break;
        }
    }
}

#[test]
fn malformed_commands_get_errors_and_the_socket_stays_open() {
    let _s = serial();
    let dir = TempDir::new("ws-bad").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({"maneuver": short(60.0)}));
    let mut ws = connect(&srv, &id, "");
    let sub = next(&mut ws);
    assert_eq!(sub["type"], "subscribed");
    assert_eq!(sub["batch_hz"], 50.0);
    for (bad, needle) in [
        ("not json", "malformed"),
        (r#"{"type":"warp"}"#, "unknown variant"),
        (r#"{"type":"set_reference","theta1":"up"}"#, "malformed"),
        (r#"{"type":"set_reference","theta1":1e9}"#, "theta1"),
        (r#"{"type":"subscribe","decimation":0}"#, "decimation"),
        (r#"{"type":"subscribe","fields":"x,q"}"#, "unknown field"),
        (r#"{"type":"torque","k":1,"u":0.1}"#, "external"),
        (r#"{"type":"estop"}"#, "idle"),
    ] {
        send(&mut ws, bad);
        let m = next(&mut ws);
        assert_eq!(m["type"], "error", "{bad} → {m}");
        assert_eq!(m["v"], 1);
        let msg = m["message"].as_str().unwrap();
        assert!(msg.contains(needle), "{bad} → {msg}");
    }
    ws.send(Message::binary(vec![1u8, 2, 3])).unwrap();
    assert_eq!(next(&mut ws)["type"], "error");
    // Still open: a valid subscribe is honoured, and a run streams.
    send(
        &mut ws,
        r#"{"type":"subscribe","batch_hz":20,"decimation":10,"fields":"k,x"}"#,
    );
    let sub = next(&mut ws);
    assert_eq!(sub["type"], "subscribed", "{sub}");
    assert_eq!(sub["decimation"], 10);
    post(&srv, &format!("/api/v1/sessions/{id}/start"));
    let deadline = Instant::now() + Duration::from_secs(10);
    let frames = loop {
        assert!(Instant::now() < deadline, "no frames");
        let m = next(&mut ws);
        if m["type"] == "frames" {
            break m;
        }
    };
    let s0 = &frames["samples"][0];
    assert_eq!(s0["k"].as_u64().unwrap() % 10, 0, "{frames}");
    assert!(s0["x"].is_array() && s0["u"].is_null(), "{frames}");
    send(&mut ws, r#"{"type":"set_reference","theta1":2.0}"#);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no ack");
        let m = next(&mut ws);
        if m["type"] == "ack" {
            assert_eq!(m["command"], "set_reference");
            break;
        }
        assert_ne!(m["type"], "error", "{m}");
    }
    let (_, info) = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
    assert_eq!(info["config"]["maneuver"]["final"][0], 2.0);
    // Deleting the session ends the stream with session_closed.
    assert_eq!(
        srv.delete(&format!("/api/v1/sessions/{id}"))
            .unwrap()
            .status(),
        StatusCode::NO_CONTENT
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no session_closed");
        let m = next(&mut ws);
        if m["event"] == "session_closed" {
            break;
        }
    }
}

#[test]
fn an_oversized_message_is_answered_with_close_code_1009() {
    let _s = serial();
    let dir = TempDir::new("ws-big").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({"maneuver": short(60.0)}));
    let mut ws = connect(&srv, &id, "");
    assert_eq!(next(&mut ws)["type"], "subscribed");
    let big = format!(
        r#"{{"type":"subscribe","fields":"{}"}}"#,
        "x,".repeat(50_000)
    );
    send(&mut ws, &big);
    let code = loop {
        match ws.read() {
            Ok(Message::Close(frame)) => break frame.map(|f| u16::from(f.code)),
            Ok(_) => {}
            Err(e) => panic!("no close frame before the socket ended: {e}"),
        }
    };
    assert_eq!(code, Some(1009), "message too big");
    // The server is fine, and so is a new client.
    let mut again = connect(&srv, &id, "");
    assert_eq!(next(&mut again)["type"], "subscribed");
}
