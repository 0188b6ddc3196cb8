//! Issue 14's findings, each against the real binary with a variant of the reported
//! example: stop is never refused by command traffic, client-chosen methods are no
//! label, pacing that asks for less than 100 µs of wall time is a 422 naming both fields
//! and misses never exceed steps, a huge offset is no first page, and every error the
//! transport itself answers (400, 414, 431) is a problem document; exports stream with
//! flat memory, two at a time.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn state(srv: &Server, id: &str) -> Value {
    json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap())
        .unwrap()
        .1
}

/// Sends raw bytes and reads the answer until the server closes or 5 s pass.
fn raw(srv: &Server, bytes: &[u8]) -> String {
    let mut s = TcpStream::connect(srv.base.trim_start_matches("http://")).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(5))).unwrap();
    // The server may answer (and close) before it has read everything: a reset on the
    // rest of the write is fine, the answer is what is checked.
    let _ = s.write_all(bytes);
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => out.extend_from_slice(&buf[..n]),
            Err(_) => break,
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Splits a raw HTTP/1.1 answer into its status, lower-cased head and body.
fn answer(text: &str) -> (u16, String, Value) {
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((text, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {text:?}"));
    let body = serde_json::from_str(body).unwrap_or(Value::Null);
    (status, head.to_ascii_lowercase(), body)
}

#[test]
fn stop_and_estop_are_never_refused_while_commands_flood_the_loop() {
    let _s = serial();
    let dir = TempDir::new("harden-stop").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    for (what, reason) in [("stop", "stopped by request"), ("estop", "e-stop")] {
        let id = create(&srv, json!({"maneuver": {"duration_s": 60.0}}));
        let (st, v) = json_of(
            srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(st, StatusCode::OK, "{v}");
        // Eight clients move the final reference as fast as they can: each change is a
        // command slot in the loop's queue, so the queue stays full.
        let done = Arc::new(AtomicBool::new(false));
        let busy = Arc::new(AtomicU64::new(0));
        let flood: Vec<_> = (0..8)
            .map(|t| {
                let (srv, id, done, busy) =
                    (srv.as_token(srv.token()), id.clone(), done.clone(), busy.clone());
                std::thread::spawn(move || {
                    let mut i = 0u64;
                    while !done.load(Ordering::Relaxed) {
                        i += 1;
                        let theta = 1.4 + 0.001 * ((i + t) % 50) as f64;
                        let body = json!({"duration_s": 60.0, "final": [theta, 0.0, std::f64::consts::FRAC_PI_2, 0.0]});
                        let Ok(r) = srv.send(
                            "PUT",
                            &format!("/api/v1/sessions/{id}/maneuver"),
                            "application/json",
                            &body.to_string(),
                        ) else {
                            continue;
                        };
                        match r.status().as_u16() {
                            200 | 409 => {}
                            503 => {
                                assert!(r.headers().contains_key("retry-after"), "503 without Retry-After");
                                busy.fetch_add(1, Ordering::Relaxed);
                            }
                            other => panic!("a reference change got {other}: {:?}", r.text()),
                        }
                    }
                })
            })
            .collect();
        std::thread::sleep(Duration::from_millis(800));
        let asked = Instant::now();
        let (st, v) = json_of(
            srv.post(&format!("/api/v1/sessions/{id}/{what}"), &json!({}))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(
            st,
            StatusCode::OK,
            "{what} refused under a command flood: {v}"
        );
        let stopped = wait_for(Duration::from_secs(5), || {
            let s = state(&srv, &id);
            Ok((s["state"] == "stopped").then_some(s))
        });
        let took = asked.elapsed();
        done.store(true, Ordering::Relaxed);
        for t in flood {
            t.join().unwrap();
        }
        let s = stopped.unwrap_or_else(|e| panic!("{what} did not stop the run: {e}"));
        assert_eq!(s["reason"], reason, "{s}");
        // The loop reads the flag every period; 5 s would be a queue, not a flag.
        assert!(took < Duration::from_secs(3), "{what} took {took:?}");
    }
}

#[test]
fn client_chosen_methods_are_no_label() {
    let _s = serial();
    let dir = TempDir::new("harden-methods").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let series = |srv: &Server| {
        let text = srv.get("/metrics").unwrap().text().unwrap();
        let n = text
            .lines()
            .filter(|l| l.starts_with("pendulab_http_requests_total{"))
            .count();
        (n, text)
    };
    for i in 0..20 {
        let _ = srv.request(&format!("ZQ{i}"), "/api/v1/sessions");
    }
    let (after_20, _) = series(&srv);
    for i in 20..400 {
        let _ = srv.request(&format!("ZQ{i}"), &format!("/api/v1/no/such/{i}"));
    }
    let (after_400, text) = series(&srv);
    assert!(!text.contains("ZQ"), "a method token became a label");
    // The 380 new methods on new paths add at most the few (route, other, status) series
    // that unmatched paths and the /metrics reads themselves give.
    assert!(after_400 <= after_20 + 4, "{after_20} → {after_400} series");
    assert!(text.contains("method=\"other\""), "{text}");
}

#[test]
fn pacing_below_100_us_of_wall_time_is_refused_and_misses_never_exceed_steps() {
    let _s = serial();
    let dir = TempDir::new("harden-pacing").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    // Created with it: one 422 naming both fields, and no session.
    let (st, v) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"loop": {"ts": 2e-4}, "real_time_factor": 50.0}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    let fields: Vec<&str> = v["errors"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|e| e["field"].as_str())
        .collect();
    assert!(
        fields.contains(&"loop.ts") && fields.contains(&"real_time_factor"),
        "{v}"
    );
    let (_, list) = json_of(srv.get("/api/v1/sessions").unwrap()).unwrap();
    assert_eq!(list["total"], 0, "{list}");

    // Reached by a change of one part: the same rule.
    let id = create(
        &srv,
        json!({"maneuver": {"duration_s": 2.0}, "real_time_factor": 10.0}),
    );
    let before = state(&srv, &id);
    let (st, v) = json_of(
        srv.put_raw(&format!("/api/v1/sessions/{id}/loop"), r#"{"ts":5e-4}"#)
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v.to_string().contains("real_time_factor"), "{v}");
    assert_eq!(
        state(&srv, &id),
        before,
        "a refused change changed the session"
    );

    // At the bound itself (1 ms at 10×: 100 µs of wall time) the run is kept, and however
    // many periods the host misses, a miss is a step that was late, never more.
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let s = wait_for(Duration::from_secs(30), || {
        let s = state(&srv, &id);
        Ok((s["state"] != "running").then_some(s))
    })
    .unwrap();
    let (_, stats) = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap()).unwrap();
    let steps = stats["steps"].as_u64().unwrap();
    let misses = stats["deadline_misses"].as_u64().unwrap();
    assert!(steps > 0, "{s} {stats}");
    assert!(misses <= steps, "misses {misses} > steps {steps}: {stats}");
}

#[test]
fn offsets_past_the_store_range_are_no_first_page() {
    let _s = serial();
    let dir = TempDir::new("harden-offset").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    create(&srv, json!({}));
    for huge in ["9223372036854775808", "18446744073709551615"] {
        let (st, v) = json_of(srv.get(&format!("/api/v1/runs?offset={huge}")).unwrap()).unwrap();
        assert_eq!(st, StatusCode::BAD_REQUEST, "{v}");
        assert!(v.to_string().contains("offset"), "{v}");
        let (st, v) =
            json_of(srv.get(&format!("/api/v1/sessions?offset={huge}")).unwrap()).unwrap();
        assert_eq!(st, StatusCode::OK, "{v}");
        assert_eq!(v["sessions"], json!([]), "a huge offset gave a page: {v}");
        assert_eq!(v["total"], 1, "{v}");
    }
    let (st, v) = json_of(srv.get("/api/v1/runs?offset=18446744073709551616").unwrap()).unwrap();
    assert_eq!(st, StatusCode::BAD_REQUEST, "{v}");
}

#[test]
fn errors_the_transport_answers_are_problem_documents() {
    let _s = serial();
    let dir = TempDir::new("harden-transport").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let long_uri = format!(
        "GET /api/v1/sessions?x={} HTTP/1.1\r\nhost: a\r\n\r\n",
        "a".repeat(90_000)
    );
    let big_head = format!(
        "GET /api/v1/sessions HTTP/1.1\r\nhost: a\r\n{}\r\n",
        (0..4000)
            .map(|i| format!("x-pad-{i}: {}\r\n", "b".repeat(100)))
            .collect::<String>()
    );
    let cases: [(&str, Vec<u8>, u16); 4] = [
        ("a 90 KB URI", long_uri.into_bytes(), 414),
        ("400 KB of headers", big_head.into_bytes(), 431),
        (
            "a request line that is no HTTP",
            b"HELLO THERE\r\n\r\n".to_vec(),
            400,
        ),
        (
            "a header with a byte no header may hold",
            b"GET / HTTP/1.1\r\nhost: a\r\nx-bad\x01: 1\r\n\r\n".to_vec(),
            400,
        ),
    ];
    for (what, bytes, want) in cases {
        let text = raw(&srv, &bytes);
        let (status, head, body) = answer(&text);
        assert_eq!(status, want, "{what}: {text:?}");
        assert!(
            head.contains("content-type: application/problem+json"),
            "{what}: {head}"
        );
        assert_eq!(body["status"], want, "{what}: {text:?}");
        assert!(
            body["title"].is_string() && body["detail"].is_string(),
            "{what}: {body}"
        );
    }
    // A path that is not UTF-8 once decoded is answered by the router: a problem too.
    let text = raw(
        &srv,
        b"GET /api/v1/sessions/%FF%FE HTTP/1.1\r\nhost: a\r\nconnection: close\r\n\r\n",
    );
    let (status, head, body) = answer(&text);
    assert!((400..500).contains(&status), "{text:?}");
    assert!(head.contains("application/problem+json"), "{head}");
    assert_eq!(body["status"], status, "{body}");
    // And the server still serves.
    assert_eq!(srv.get("/healthz").unwrap().status(), StatusCode::OK);
}

fn rss_mb(srv: &Server) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", srv.pid().unwrap())).unwrap();
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    kb / 1024.0
}

#[test]
fn exports_stream_from_the_store_two_at_a_time_and_a_third_is_refused() {
    let _s = serial();
    let dir = TempDir::new("exports").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    // 200,000 samples: about 65 MB of JSON, which a body built in memory would hold
    // whole (before the fix, 450 B a sample).
    let (st, run) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"maneuver": {"duration_s": 200.0}}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{run}");
    let steps = run["summary"]["steps"].as_u64().unwrap();
    assert_eq!(steps, 200_000);
    let url = format!(
        "/api/v1/runs/{}/samples?format=",
        run["run_id"].as_str().unwrap()
    );
    let idle = rss_mb(&srv);

    // Two clients take the first bytes and stop reading: the first byte is there long
    // before a whole body could be encoded, and the server holds only its pages.
    let mut held = Vec::new();
    for fmt in ["json", "csv"] {
        let t0 = Instant::now();
        let mut r = srv.get(&format!("{url}{fmt}")).unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let mut first = [0u8; 1];
        r.read_exact(&mut first).unwrap();
        let took = t0.elapsed();
        assert!(
            took < Duration::from_secs(5),
            "{fmt}: first byte after {took:?}"
        );
        held.push(r);
    }
    std::thread::sleep(Duration::from_millis(500));
    let grown = rss_mb(&srv) - idle;
    assert!(
        grown < 30.0,
        "two stalled exports grew RSS by {grown:.1} MB"
    );

    // A third is refused at once, a problem document with Retry-After.
    let r = srv.get(&format!("{url}mcap")).unwrap();
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert!(r.headers().contains_key("retry-after"));
    let (_, v) = json_of(r).unwrap();
    assert!(v["detail"].as_str().unwrap().contains("exports"), "{v}");

    // The held ones read on to the end, whole.
    let mut bodies = Vec::new();
    for mut r in held {
        let mut rest = Vec::new();
        r.read_to_end(&mut rest).unwrap();
        bodies.push(rest);
    }
    // The first byte each client took: JSON's "[", the CSV header's first letter.
    let samples: Vec<Value> =
        serde_json::from_slice(&[b"[".as_slice(), &bodies[0]].concat()).unwrap();
    assert_eq!(samples.len() as u64, steps);
    let lines = bodies[1].iter().filter(|&&b| b == b'\n').count() as u64;
    assert_eq!(lines, steps + 1, "a header and a row per sample");
    // With both done, an export is accepted again.
    let r = srv.get(&format!("{url}mcap")).unwrap();
    assert_eq!(r.status(), StatusCode::OK);
}
