//! The Foxglove WebSocket protocol at `/foxglove`: the subprotocol handshake, serverInfo,
//! channels advertised and unadvertised as sessions come and go, subscriptions that
//! stream binary Message Data frames, and status messages instead of closes.
//!
//! The client is the synchronous `tungstenite` one over a loopback `TcpStream` with read
//! and write timeouts, so every wait is bounded.

use std::net::TcpStream;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir, Value};
use tungstenite::client::ClientRequestBuilder;
use tungstenite::{Message, WebSocket};

use crate::{serial, short};

const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// Longest a single read may block.
const READ_TIMEOUT: Duration = Duration::from_secs(10);

type Ws = WebSocket<TcpStream>;

fn tcp(srv: &Server) -> (TcpStream, String) {
    let hostport = srv.base.trim_start_matches("http://").to_string();
    let tcp = TcpStream::connect(&hostport).unwrap();
    tcp.set_read_timeout(Some(READ_TIMEOUT)).unwrap();
    tcp.set_write_timeout(Some(READ_TIMEOUT)).unwrap();
    (tcp, hostport)
}

fn connect(srv: &Server) -> Ws {
    let (tcp, hostport) = tcp(srv);
    let uri = format!("ws://{hostport}/foxglove").parse().unwrap();
    let mut req = ClientRequestBuilder::new(uri).with_sub_protocol(SUBPROTOCOL);
    if let Some(t) = srv.token() {
        req = req.with_header("Authorization", format!("Bearer {t}"));
    }
    let (ws, resp) = tungstenite::client::client(req, tcp).unwrap();
    assert_eq!(resp.status().as_u16(), 101);
    assert_eq!(
        resp.headers()["sec-websocket-protocol"],
        SUBPROTOCOL,
        "the server echoes the subprotocol"
    );
    ws
}

/// A server message: JSON text or a binary frame.
enum In {
    Json(Value),
    Binary(Vec<u8>),
}

fn read(ws: &mut Ws) -> In {
    loop {
        match ws.read().unwrap() {
            Message::Text(t) => return In::Json(serde_json::from_str(t.as_str()).unwrap()),
            Message::Binary(b) => return In::Binary(b.to_vec()),
            Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => {}
            m => panic!("unexpected message {m:?}"),
        }
    }
}

/// The next JSON message whose `op` is `op`, skipping others (bounded).
fn next_op(ws: &mut Ws, op: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(15);
    while Instant::now() < deadline {
        if let In::Json(v) = read(ws) {
            if v["op"] == op {
                return v;
            }
        }
    }
    panic!("no '{op}' in time");
}

fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::text(v.to_string())).unwrap();
}

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn topic(id: &str) -> String {
    format!("/pendulab/{id}/state")
}

/// The advertised channel of `id` in an advertise message.
fn channel_of(adv: &Value, id: &str) -> Option<Value> {
    adv["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == topic(id))
        .cloned()
}

fn check_channel(c: &Value) {
    assert_eq!(c["encoding"], "json", "{c}");
    assert_eq!(c["schemaName"], "pendulab.State", "{c}");
    assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
    let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
    for f in ["k", "t", "theta1", "omega2", "theta1_hat", "r_theta1", "u"] {
        assert!(schema["properties"][f].is_object(), "{f} in {schema}");
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn foxglove_advertises_sessions_and_streams_message_data() {
    let _s = serial();
    let dir = TempDir::new("foxglove").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let before = create(&srv, json!({"maneuver": short(1.0)}));

    // A client that does not offer the subprotocol is refused before the upgrade.
    let (plain, hostport) = tcp(&srv);
    let url = format!("ws://{hostport}/foxglove");
    match tungstenite::client::client(url.as_str(), plain) {
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
            assert_eq!(r.status().as_u16(), 400);
            let body = String::from_utf8_lossy(r.body().as_deref().unwrap_or_default());
            assert!(body.contains(SUBPROTOCOL), "{body}");
        }
        other => panic!("expected 400, got {:?}", other.map(|(_, r)| r.status())),
    }

    let mut ws = connect(&srv);
    let info = match read(&mut ws) {
        In::Json(v) => v,
        In::Binary(_) => panic!("serverInfo first"),
    };
    assert_eq!(info["op"], "serverInfo", "{info}");
    assert!(
        info["name"].as_str().unwrap().starts_with("pendulab "),
        "{info}"
    );
    assert_eq!(info["capabilities"], json!([]));
    assert_eq!(info["supportedEncodings"], json!(["json"]));
    assert!(!info["sessionId"].as_str().unwrap().is_empty());

    // The existing session is advertised on connect.
    let adv = next_op(&mut ws, "advertise");
    let c_before = channel_of(&adv, &before).unwrap_or_else(|| panic!("{adv}"));
    check_channel(&c_before);

    // A new session is advertised as it is created.
    let id = create(&srv, json!({"maneuver": short(1.0)}));
    let adv = next_op(&mut ws, "advertise");
    let c = channel_of(&adv, &id).unwrap_or_else(|| panic!("{adv}"));
    check_channel(&c);
    let channel = c["id"].as_u64().unwrap();
    assert_ne!(channel, c_before["id"].as_u64().unwrap());

    // Unknown ops, unsupported capabilities and bad subscriptions get statuses, not closes.
    for (bad, needle) in [
        (json!({"op": "warp"}), "unknown op"),
        (
            json!({"op": "getParameters", "parameterNames": []}),
            "parameters",
        ),
        (
            json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 9999}]}),
            "no channel",
        ),
        (json!({"op": "subscribe"}), "malformed"),
        (
            json!({"op": "unsubscribe", "subscriptionIds": [424242]}),
            "no subscription",
        ),
    ] {
        send(&mut ws, bad.clone());
        let st = next_op(&mut ws, "status");
        let level = st["level"].as_u64().unwrap();
        assert!(level == 1 || level == 2, "{bad} → {st}");
        assert!(
            st["message"].as_str().unwrap().contains(needle),
            "{bad} → {st}"
        );
    }
    ws.send(Message::binary(vec![1u8, 0, 0, 0, 0])).unwrap();
    assert_eq!(next_op(&mut ws, "status")["level"], 2);

    // Subscribe, run ~1 s in real time: every sample arrives as Message Data.
    let sub_id = 7u32;
    send(
        &mut ws,
        json!({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": channel}]}),
    );
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let mut ks: Vec<u64> = Vec::new();
    let mut dropped = false;
    let mut ended = false;
    let deadline = Instant::now() + Duration::from_secs(20);
    while !ended {
        assert!(Instant::now() < deadline, "no run_ended status in time");
        match read(&mut ws) {
            In::Binary(b) => {
                assert!(b.len() > 13, "{b:?}");
                assert_eq!(b[0], 0x01, "opcode Message Data");
                assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), sub_id);
                let ts = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let now = now_ns();
                assert!(
                    ts <= now + 1_000_000_000 && ts + 60_000_000_000 > now,
                    "log time {ts} is the sample's Unix time (now {now})"
                );
                let p: Value = serde_json::from_slice(&b[13..]).unwrap();
                assert!(p["theta2"].is_number() && p["u"].is_number(), "{p}");
                let k = p["k"].as_u64().unwrap();
                if let Some(prev) = ks.last() {
                    assert!(k > *prev, "k increases: {prev} then {k}");
                }
                ks.push(k);
            }
            In::Json(v) => {
                assert_ne!(v["op"], "unadvertise", "{v}");
                if v["op"] == "status" {
                    let msg = v["message"].as_str().unwrap();
                    assert_ne!(v["level"], 2, "{v}");
                    if msg.contains("dropped") {
                        dropped = true;
                    }
                    if msg.contains("run_ended") {
                        assert!(msg.contains(&id), "{msg}");
                        ended = true;
                    }
                }
            }
        }
    }
    assert!(
        ks.len() > 500,
        "a 1 s run at 1 kHz streams ~1000 samples, saw {}",
        ks.len()
    );
    if !dropped {
        assert_eq!(ks[0], 0, "from the first step");
        assert!(
            ks.windows(2).all(|w| w[1] == w[0] + 1),
            "no drop announced, so no gap"
        );
    }

    // Unsubscribe, then delete: the channel is unadvertised and nothing more arrives.
    send(
        &mut ws,
        json!({"op": "unsubscribe", "subscriptionIds": [sub_id]}),
    );
    assert_eq!(
        srv.delete(&format!("/api/v1/sessions/{id}"))
            .unwrap()
            .status(),
        StatusCode::NO_CONTENT
    );
    let un = next_op(&mut ws, "unadvertise");
    assert_eq!(un["channelIds"], json!([channel]), "{un}");

    // The socket still serves: the other session is still there and subscribable.
    send(
        &mut ws,
        json!({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": c_before["id"]}]}),
    );
    ws.send(Message::Ping(Default::default())).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no pong");
        match ws.read().unwrap() {
            Message::Pong(_) => break,
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                assert_ne!(v["level"], 2, "{v}");
            }
            _ => {}
        }
    }
    ws.close(None).unwrap();
}

#[test]
fn an_oversized_subscribe_is_answered_with_close_code_1009() {
    let _s = serial();
    let dir = TempDir::new("fox-big").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let mut ws = connect(&srv);
    let subscriptions: Vec<Value> = (0..6_000)
        .map(|i| json!({"id": i, "channelId": 1}))
        .collect();
    let big = json!({"op": "subscribe", "subscriptions": subscriptions}).to_string();
    assert!(big.len() > 150_000, "{}", big.len());
    ws.send(tungstenite::Message::text(big)).unwrap();
    let code = loop {
        match ws.read() {
            Ok(tungstenite::Message::Close(frame)) => break frame.map(|f| u16::from(f.code)),
            Ok(_) => {}
            Err(e) => panic!("no close frame before the socket ended: {e}"),
        }
    };
    assert_eq!(code, Some(1009), "message too big");
}
