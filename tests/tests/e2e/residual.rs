//! The live residual on the real server: a real-time session whose simulated truth is its
//! design streams a residual of zero (the design model's step is the plant's own), one
//! whose truth is heavier streams one well above it, on the WebSocket (`fields` with
//! `residual`), and `/metrics` carries its RMS per session.

use std::net::TcpStream;
use std::time::{Duration, Instant};

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir, Value};
use tungstenite::{Message, WebSocket};

use crate::{serial, short};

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

fn next(ws: &mut Ws) -> Value {
    loop {
        match ws.read().unwrap() {
            Message::Text(t) => return serde_json::from_str(t.as_str()).unwrap(),
            Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => {}
            m => panic!("unexpected message {m:?}"),
        }
    }
}

/// A started session of `body`, with its truth replaced by `truth` when given.
fn session(srv: &Server, body: Value, truth: Option<Value>) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    if let Some(plant) = truth {
        let (st, v) = json_of(
            srv.patch(&format!("/api/v1/sessions/{id}"), &json!({"plant": plant}))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(st, StatusCode::OK, "{v}");
    }
    id
}

/// Every (k, residual) the stream carries for one run, until its end (bounded).
fn residuals(srv: &Server, id: &str) -> Vec<(u64, [f64; 4])> {
    let mut ws = connect(srv, id, "fields=k,residual&batch_hz=50");
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut out = Vec::new();
    while Instant::now() < deadline {
        let m = next(&mut ws);
        match m["type"].as_str().unwrap() {
            "frames" => {
                for s in m["samples"].as_array().unwrap() {
                    let k = s["k"].as_u64().unwrap();
                    let Some(e) = s.get("residual") else {
                        assert_eq!(k, 0, "only a run's first sample has no residual: {s}");
                        continue;
                    };
                    let e: Vec<f64> = e
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f64().unwrap())
                        .collect();
                    out.push((k, [e[0], e[1], e[2], e[3]]));
                }
            }
            "event" if m["event"] == "run_ended" => return out,
            _ => {}
        }
    }
    panic!("no run_ended within 30 s");
}

fn rms(e: &[(u64, [f64; 4])], i: usize) -> f64 {
    (e.iter().map(|(_, r)| r[i] * r[i]).sum::<f64>() / e.len().max(1) as f64).sqrt()
}

#[test]
fn the_residual_is_zero_on_the_design_and_shows_a_heavier_truth() {
    let _s = serial();
    let dir = TempDir::new("residual").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    // Noisy sensors: the residual compares the simulation's truth, not its measurements.
    let body = json!({"maneuver": short(1.0), "sensor": {"noise_std_rad": [4.4e-4, 4.4e-4]}});

    let same = session(&srv, body.clone(), None);
    let e = residuals(&srv, &same);
    assert!(e.len() > 900, "a 1 s run at 1 kHz: {} residuals", e.len());
    let worst = e
        .iter()
        .flat_map(|(_, r)| r.iter().map(|v| v.abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1e-12, "the plant is its design: |e| ≤ {worst}");

    let (_, cfg) = json_of(srv.get(&format!("/api/v1/sessions/{same}")).unwrap()).unwrap();
    let mut heavy = cfg["config"]["params"].clone();
    heavy["m2"] = json!(heavy["m2"].as_f64().unwrap() * 1.2);
    let apart = session(&srv, body, Some(heavy));
    let e = residuals(&srv, &apart);
    assert!(e.len() > 900, "{} residuals", e.len());
    let (w1, w2) = (rms(&e, 1), rms(&e, 3));
    // A 20 % heavier link 2 changes the accelerations by O(1) rad/s², held over 1 ms.
    assert!(w1 > 1e-5 && w2 > 1e-5, "ω residual RMS {w1}, {w2}");

    // The gauge: the last second's RMS, per session and component.
    let text = srv.get("/metrics").unwrap().text().unwrap();
    let line = |session: &str, c: &str| -> f64 {
        let head = format!("session=\"{session}\",component=\"{c}\"}} ");
        let l = text
            .lines()
            .find(|l| l.starts_with("pendulab_residual_rms{") && l.contains(&head))
            .unwrap_or_else(|| panic!("no gauge for {session} {c}:\n{text}"));
        l.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert_eq!(line(&same, "omega2"), 0.0);
    assert!(line(&apart, "omega2") > 1e-5);
}
