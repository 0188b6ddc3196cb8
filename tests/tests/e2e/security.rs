//! Who may do what, against the real server with auth on (the default): every deny path
//! of the access rules, cross-site requests, WebSocket logins and revocation, rate and
//! ownership limits, and what reaches the log.

use std::net::TcpStream;
use std::time::Duration;

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};
use tungstenite::client::ClientRequestBuilder;
use tungstenite::{Message, WebSocket};

use crate::serial;

type Ws = WebSocket<TcpStream>;

/// Mints a token of `role` named `name` with the admin token; returns its secret.
fn mint(srv: &Server, name: &str, role: &str) -> String {
    let (st, v) = json_of(
        srv.post("/api/v1/tokens", &json!({"name": name, "role": role}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["role"], role);
    v["token"].as_str().unwrap().to_string()
}

fn create(srv: &Server) -> (StatusCode, Value) {
    json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 30.0}}),
        )
        .unwrap(),
    )
    .unwrap()
}

fn status(r: pendulab_test_support::Response) -> StatusCode {
    r.status()
}

/// Opens `path` as a WebSocket with optional token and Origin headers; the HTTP status
/// when the upgrade is refused.
fn ws(srv: &Server, path: &str, token: Option<&str>, origin: Option<&str>) -> Result<Ws, u16> {
    let hostport = srv.base.trim_start_matches("http://");
    let tcp = TcpStream::connect(hostport).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut req = ClientRequestBuilder::new(format!("ws://{hostport}{path}").parse().unwrap());
    if let Some(t) = token {
        req = req.with_header("Authorization", format!("Bearer {t}"));
    }
    if let Some(o) = origin {
        req = req.with_header("Origin", o);
    }
    if path == "/foxglove" {
        req = req.with_sub_protocol("foxglove.websocket.v1");
    }
    match tungstenite::client::client(req, tcp) {
        Ok((ws, _)) => Ok(ws),
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(resp))) => {
            Err(resp.status().as_u16())
        }
        Err(e) => panic!("handshake: {e}"),
    }
}

/// The next message that is not a ping or pong: `Ok(json)` for text, `Err(close code)`.
fn next(ws: &mut Ws) -> Result<Value, u16> {
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => return Ok(serde_json::from_str(t.as_str()).unwrap()),
            Ok(Message::Close(f)) => return Err(f.map(|f| u16::from(f.code)).unwrap_or(0)),
            Ok(_) => {}
            Err(e) => panic!("read: {e}"),
        }
    }
}

#[test]
fn every_deny_path_is_refused_and_changes_nothing() {
    let _s = serial();
    let dir = TempDir::new("sec-deny").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let admin = srv.token().expect("auth is on by default").to_string();
    assert!(admin.starts_with("plb_") && admin.len() >= 4 + 32);

    // No token: 401 with the challenge, on reads and writes alike.
    let anon = srv.as_token(None);
    let r = anon.get("/api/v1/sessions").unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert!(r.headers()["www-authenticate"]
        .to_str()
        .unwrap()
        .starts_with("Bearer"));
    assert_eq!(create(&anon).0, StatusCode::UNAUTHORIZED);
    // Health and the API's own description stay open.
    assert_eq!(status(anon.get("/healthz").unwrap()), StatusCode::OK);
    assert_eq!(
        status(anon.get("/api/v1/openapi.json").unwrap()),
        StatusCode::OK
    );
    // A bad token, and a malformed header: 401.
    let bad = srv.as_token(Some("plb_0123456789abcdef0123456789abcdef"));
    assert_eq!(
        status(bad.get("/api/v1/sessions").unwrap()),
        StatusCode::UNAUTHORIZED
    );
    let r = srv
        .as_token(None)
        .send_with(
            "GET",
            "/api/v1/sessions",
            &[("authorization", "Basic x")],
            "",
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);

    let alice = srv.as_token(Some(&mint(&srv, "alice", "operator")));
    let bob = srv.as_token(Some(&mint(&srv, "bob", "operator")));
    let eve = srv.as_token(Some(&mint(&srv, "eve", "observer")));
    let (_, who) = json_of(eve.get("/api/v1/whoami").unwrap()).unwrap();
    assert_eq!(
        who,
        json!({"name": "eve", "role": "observer", "auth": true})
    );

    // Observers read but never write: 403, and nothing is created.
    assert_eq!(create(&eve).0, StatusCode::FORBIDDEN);
    let (st, v) = create(&alice);
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["owner"], "alice");
    let id = v["id"].as_str().unwrap().to_string();
    let (_, list) = json_of(eve.get("/api/v1/sessions").unwrap()).unwrap();
    assert_eq!(list["sessions"].as_array().unwrap().len(), 1, "{list}");
    let s = format!("/api/v1/sessions/{id}");
    for (m, p) in [
        ("POST", format!("{s}/start")),
        ("POST", format!("{s}/estop")),
        ("DELETE", s.clone()),
    ] {
        assert_eq!(
            status(eve.request(m, &p).unwrap()),
            StatusCode::FORBIDDEN,
            "{m} {p}"
        );
    }
    // An operator on another's session: 403 for every kind of change; it stays idle.
    for (m, p) in [
        ("POST", format!("{s}/start")),
        ("POST", format!("{s}/stop")),
        ("POST", format!("{s}/estop")),
        ("POST", format!("{s}/reset")),
        ("DELETE", s.clone()),
    ] {
        let r = bob.request(m, &p).unwrap();
        assert_eq!(r.status(), StatusCode::FORBIDDEN, "{m} {p}");
    }
    let r = bob
        .patch(&s, &json!({"maneuver": {"duration_s": 1.0}}))
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    let (_, now) = json_of(alice.get(&s).unwrap()).unwrap();
    assert_eq!(now["state"], "idle");
    assert_eq!(now["config"]["maneuver"]["duration_s"], 30.0);
    // Token management is for admins only.
    assert_eq!(
        status(alice.get("/api/v1/tokens").unwrap()),
        StatusCode::FORBIDDEN
    );
    let r = alice
        .post(
            "/api/v1/tokens",
            &json!({"name": "mallory", "role": "admin"}),
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    // The owner drives it; an admin drives anyone's.
    assert_eq!(
        status(alice.post(&format!("{s}/start"), &json!({})).unwrap()),
        StatusCode::OK
    );
    assert_eq!(
        status(srv.post(&format!("{s}/stop"), &json!({})).unwrap()),
        StatusCode::OK
    );

    // A revoked token is refused from the next request on.
    let (_, tokens) = json_of(srv.get("/api/v1/tokens").unwrap()).unwrap();
    let text = tokens.to_string();
    assert!(!text.contains("plb_"), "secrets are never listed: {text}");
    let bob_id = tokens["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "bob")
        .unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(
        status(srv.delete(&format!("/api/v1/tokens/{bob_id}")).unwrap()),
        StatusCode::NO_CONTENT
    );
    assert_eq!(
        status(bob.get("/api/v1/sessions").unwrap()),
        StatusCode::UNAUTHORIZED
    );
    // A bad token body names the field.
    let (st, v) = json_of(
        srv.post(
            "/api/v1/tokens",
            &json!({"name": "a b", "role": "operator"}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["errors"][0]["field"], "name");
}

#[test]
fn cross_site_requests_are_refused() {
    let _s = serial();
    let dir = TempDir::new("sec-csrf").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let evil = [("origin", "http://evil.example")];
    let body = r#"{"maneuver":{"duration_s":5}}"#;
    // A "simple" cross-site POST (text/plain needs no preflight): refused, nothing made.
    let r = srv
        .send_with(
            "POST",
            "/api/v1/sessions",
            &[
                ("origin", "http://evil.example"),
                ("content-type", "text/plain"),
            ],
            body,
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    // text/plain from no page at all is still not JSON: 415.
    let r = srv
        .send_with(
            "POST",
            "/api/v1/sessions",
            &[("content-type", "text/plain")],
            body,
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let (_, list) = json_of(srv.get("/api/v1/sessions").unwrap()).unwrap();
    assert_eq!(list["sessions"], json!([]));

    let (st, v) = create(&srv);
    assert_eq!(st, StatusCode::CREATED);
    let id = v["id"].as_str().unwrap().to_string();
    // A body-less start from a foreign page: 403, still idle.
    let r = srv
        .send_with("POST", &format!("/api/v1/sessions/{id}/start"), &evil, "")
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    let (_, s) = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
    assert_eq!(s["state"], "idle");
    // The server's own origin may act.
    let own = srv.base.clone();
    let r = srv
        .send_with(
            "POST",
            &format!("/api/v1/sessions/{id}/start"),
            &[("origin", &own)],
            "",
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    // WebSockets (stream and Foxglove) from a foreign page: refused before the upgrade,
    // even with a valid token.
    let token = srv.token().unwrap();
    let stream = format!("/api/v1/sessions/{id}/stream");
    assert_eq!(
        ws(&srv, &stream, Some(token), Some("http://evil.example")).err(),
        Some(403)
    );
    assert_eq!(
        ws(&srv, "/foxglove", Some(token), Some("http://evil.example")).err(),
        Some(403)
    );
    let mut own_ws = ws(&srv, &stream, Some(token), Some(&own)).unwrap();
    assert_eq!(next(&mut own_ws).unwrap()["type"], "subscribed");
}

#[test]
fn websockets_log_in_and_are_closed_when_their_token_is_revoked() {
    let _s = serial();
    let dir = TempDir::new("sec-ws").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let alice_token = mint(&srv, "alice", "operator");
    let eve_token = mint(&srv, "eve", "observer");
    let alice = srv.as_token(Some(&alice_token));
    let (st, v) = create(&alice);
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let stream = format!("/api/v1/sessions/{id}/stream");

    // No header: the first message logs in (as a browser does) …
    let mut w = ws(&srv, &stream, None, None).unwrap();
    w.send(Message::text(
        json!({"type": "auth", "token": alice_token}).to_string(),
    ))
    .unwrap();
    assert_eq!(next(&mut w).unwrap()["type"], "subscribed");
    // … and anything else first, or a bad token, closes it with 1008.
    let mut w2 = ws(&srv, &stream, None, None).unwrap();
    w2.send(Message::text(r#"{"type":"estop"}"#)).unwrap();
    assert_eq!(next(&mut w2), Err(1008));
    let mut w3 = ws(&srv, &stream, None, None).unwrap();
    w3.send(Message::text(r#"{"type":"auth","token":"plb_nope"}"#))
        .unwrap();
    assert_eq!(next(&mut w3), Err(1008));
    // Foxglove clients cannot send a login first: a token header is needed.
    assert_eq!(ws(&srv, "/foxglove", None, None).err(), Some(401));

    // An observer's socket streams, but its e-stop is refused and the run goes on.
    assert_eq!(
        status(
            alice
                .post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
                .unwrap()
        ),
        StatusCode::OK
    );
    let mut obs = ws(&srv, &stream, Some(&eve_token), None).unwrap();
    assert_eq!(next(&mut obs).unwrap()["type"], "subscribed");
    obs.send(Message::text(r#"{"type":"estop"}"#)).unwrap();
    let refusal = loop {
        let m = next(&mut obs).unwrap();
        if m["type"] == "error" {
            break m;
        }
    };
    assert!(
        refusal["message"]
            .as_str()
            .unwrap()
            .contains("operator role"),
        "{refusal}"
    );
    let (_, s) = json_of(alice.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
    assert_eq!(s["state"], "running", "{s}");

    // Revoking alice's token closes her open socket with 1008.
    let (_, tokens) = json_of(srv.get("/api/v1/tokens").unwrap()).unwrap();
    let alice_id = tokens["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "alice")
        .unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(
        status(srv.delete(&format!("/api/v1/tokens/{alice_id}")).unwrap()),
        StatusCode::NO_CONTENT
    );
    let code = loop {
        match next(&mut w) {
            Ok(_) => continue, // frames already on their way
            Err(code) => break code,
        }
    };
    assert_eq!(code, 1008);
    // The admin stops the run alice can no longer reach.
    assert_eq!(
        status(
            srv.post(&format!("/api/v1/sessions/{id}/stop"), &json!({}))
                .unwrap()
        ),
        StatusCode::OK
    );
}

#[test]
fn rates_sessions_and_streams_are_limited_per_token() {
    let _s = serial();
    let dir = TempDir::new("sec-limits").unwrap();
    let srv = Server::start_with(
        dir.path(),
        &[
            "--rate-limit-per-s",
            "5",
            "--rate-limit-burst",
            "10",
            "--max-sessions-per-owner",
            "2",
            "--max-streams-per-token",
            "2",
        ],
    )
    .unwrap();
    let alice_token = mint(&srv, "alice", "operator");
    let alice = srv.as_token(Some(&alice_token));
    let mut ids = Vec::new();
    for _ in 0..2 {
        let (st, v) = create(&alice);
        assert_eq!(st, StatusCode::CREATED, "{v}");
        ids.push(v["id"].as_str().unwrap().to_string());
    }
    let (st, v) = create(&alice);
    assert_eq!(st, StatusCode::TOO_MANY_REQUESTS, "{v}");
    assert!(v["detail"].as_str().unwrap().contains("per owner"), "{v}");
    // The admin is not bound by an operator's limits.
    assert_eq!(create(&srv).0, StatusCode::CREATED);

    let stream = format!("/api/v1/sessions/{}/stream", ids[0]);
    let _a = ws(&srv, &stream, Some(&alice_token), None).unwrap();
    let _b = ws(&srv, &stream, Some(&alice_token), None).unwrap();
    assert_eq!(ws(&srv, &stream, Some(&alice_token), None).err(), Some(429));

    // A burst over the rate: 429 with Retry-After, and the admin still gets through.
    let mut limited = None;
    for _ in 0..40 {
        let r = alice.get("/api/v1/sessions").unwrap();
        if r.status() == StatusCode::TOO_MANY_REQUESTS {
            limited = Some(r);
            break;
        }
    }
    let r = limited.expect("40 requests at once exceed a burst of 10 at 5/s");
    let retry: u64 = r.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=2).contains(&retry), "{retry}");
    assert_eq!(status(srv.get("/api/v1/sessions").unwrap()), StatusCode::OK);
}

#[test]
fn the_admin_token_is_private_and_never_logged() {
    use std::os::unix::fs::PermissionsExt as _;
    let _s = serial();
    let dir = TempDir::new("sec-log").unwrap();
    let log = dir.path().with_extension("log");
    let srv = Server::start_logged(dir.path(), &[], &log).unwrap();
    let token_file = dir.path().join("admin.token");
    let mode = std::fs::metadata(&token_file).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let admin = srv.token().unwrap().to_string();
    // Exercise what logs: tokens minted and revoked, sessions made, refusals.
    let t = mint(&srv, "carol", "operator");
    let carol = srv.as_token(Some(&t));
    let (_, v) = create(&carol);
    let id = v["id"].as_str().unwrap().to_string();
    let _ = srv.as_token(Some("plb_wrong")).get("/api/v1/sessions");
    let _ = carol.post(&format!("/api/v1/sessions/{id}/start"), &json!({}));
    let _ = carol.post(&format!("/api/v1/sessions/{id}/estop"), &json!({}));
    // A restart on the same directory keeps the token (and writes no new one).
    assert!(srv.terminate().unwrap());
    let srv = Server::start_logged(dir.path(), &[], &dir.path().with_extension("log2")).unwrap();
    assert_eq!(srv.token(), Some(admin.as_str()));
    assert_eq!(status(srv.get("/api/v1/sessions").unwrap()), StatusCode::OK);
    drop(srv);
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str(&std::fs::read_to_string(dir.path().with_extension("log2")).unwrap());
    assert!(text.contains("admin.token"), "the path is printed: {text}");
    for secret in [&admin, &t] {
        assert!(!text.contains(&secret[4..]), "a secret reached the log");
    }
    let _ = std::fs::remove_file(&log);
    let _ = std::fs::remove_file(dir.path().with_extension("log2"));
}

#[test]
fn without_auth_everyone_is_the_admin_and_public_read_lets_readers_in() {
    let _s = serial();
    let dir = TempDir::new("sec-modes").unwrap();
    let srv = Server::start_with(dir.path(), &["--no-auth"]).unwrap();
    assert_eq!(srv.token(), None, "no admin token without auth");
    assert!(!dir.path().join("admin.token").exists());
    let (_, who) = json_of(srv.get("/api/v1/whoami").unwrap()).unwrap();
    assert_eq!(
        who,
        json!({"name": "anonymous", "role": "admin", "auth": false})
    );
    assert_eq!(create(&srv).0, StatusCode::CREATED);
    drop(srv);

    let dir = TempDir::new("sec-public").unwrap();
    let srv = Server::start_with(dir.path(), &["--public-read"]).unwrap();
    let anon = srv.as_token(None);
    assert_eq!(
        status(anon.get("/api/v1/sessions").unwrap()),
        StatusCode::OK
    );
    let (_, who) = json_of(anon.get("/api/v1/whoami").unwrap()).unwrap();
    assert_eq!(who["role"], "observer");
    assert_eq!(create(&anon).0, StatusCode::UNAUTHORIZED);
    let (_, v) = create(&srv);
    let id = v["id"].as_str().unwrap();
    let mut w = ws(&srv, &format!("/api/v1/sessions/{id}/stream"), None, None).unwrap();
    assert_eq!(next(&mut w).unwrap()["type"], "subscribed");
    // The public reader may not command what it watches.
    w.send(Message::text(r#"{"type":"estop"}"#)).unwrap();
    loop {
        let m = next(&mut w).unwrap();
        if m["type"] == "error" {
            break;
        }
        assert_ne!(m["type"], "ack", "{m}");
    }
}

#[test]
fn client_text_cannot_forge_or_flood_log_lines() {
    use ::zenoh::Wait as _;
    use pendulab_protocol::keys;
    use pendulab_test_support::zenoh_peer::{self, endpoint, free_port};
    let _s = serial();
    let dir = TempDir::new("sec-inject").unwrap();
    let log = dir.path().with_extension("log");
    let zep = endpoint(free_port().unwrap());
    let srv = Server::start_logged(
        dir.path(),
        &["--node", "rig-l", "--zenoh-listen", &zep],
        &log,
    )
    .unwrap();
    let (st, v) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 30.0}, "commands": {"zenoh": true}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let z = zenoh_peer::peer_to(&zep).unwrap();
    let live = z
        .liveliness()
        .declare_subscriber(keys::session("rig-l", &id))
        .history(true)
        .wait()
        .unwrap();
    assert!(live
        .recv_timeout(Duration::from_secs(20))
        .unwrap()
        .is_some());
    let forged = "stop\n2026-12-15T00:00:00.000000Z  INFO pendulab_server: FAKE LINE";
    let huge = "x".repeat(100_000);
    for reason in [forged, huge.as_str()] {
        for step in ["reset", "start"] {
            let (st, v) = json_of(
                srv.post(&format!("/api/v1/sessions/{id}/{step}"), &json!({}))
                    .unwrap(),
            )
            .unwrap();
            assert_eq!(st, StatusCode::OK, "{step}: {v}");
        }
        let payload = json!({ "reason": reason }).to_string();
        z.put(keys::cmd("rig-l", &id, keys::Cmd::Estop), payload)
            .wait()
            .unwrap();
        wait_for(Duration::from_secs(20), || {
            let (_, s) = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
            Ok((s["state"] == "stopped").then_some(()))
        })
        .unwrap();
    }
    z.close().wait().unwrap();
    drop(srv);
    let text = std::fs::read_to_string(&log).unwrap();
    let _ = std::fs::remove_file(&log);
    let estops: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("zenoh command: e-stop"))
        .collect();
    assert_eq!(estops.len(), 2, "both e-stops are logged: {text}");
    // The newline arrives escaped inside the e-stop's own line, never as a line of its own.
    assert!(estops[0].contains("\\n2026-12-15") && estops[0].contains("FAKE LINE"));
    for l in text.lines().filter(|l| l.contains("FAKE LINE")) {
        assert!(
            l.contains("zenoh command: e-stop"),
            "a client forged a log line: {l}"
        );
    }
    // 100 kB of reason is cut to a bounded line that says how long it was.
    assert!(estops[1].len() < 1000, "{} bytes", estops[1].len());
    assert!(estops[1].contains("(100000 bytes in all)"), "{}", estops[1]);
}

#[test]
fn cors_is_off_unless_origins_are_allowed() {
    let _s = serial();
    let dir = TempDir::new("sec-cors").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let r = srv
        .send_with(
            "GET",
            "/api/v1/sessions",
            &[("origin", "http://evil.example")],
            "",
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK, "a read is answered …");
    assert!(
        r.headers().get("access-control-allow-origin").is_none(),
        "… but no page of another site may read it"
    );
    drop(srv);
    let dir = TempDir::new("sec-cors2").unwrap();
    let dash = "http://dash.lab:3000";
    let srv = Server::start_with(dir.path(), &["--allowed-origins", dash]).unwrap();
    let r = srv
        .as_token(None)
        .send_with(
            "OPTIONS",
            "/api/v1/sessions",
            &[
                ("origin", dash),
                ("access-control-request-method", "POST"),
                (
                    "access-control-request-headers",
                    "authorization,content-type",
                ),
            ],
            "",
        )
        .unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    assert_eq!(r.headers()["access-control-allow-origin"], dash);
    let r = srv
        .send_with(
            "POST",
            "/api/v1/sessions",
            &[("origin", dash), ("content-type", "application/json")],
            "{}",
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::CREATED);
    assert_eq!(r.headers()["access-control-allow-origin"], dash);
    let r = srv
        .send_with(
            "POST",
            "/api/v1/sessions",
            &[
                ("origin", "http://evil.example"),
                ("content-type", "application/json"),
            ],
            "{}",
        )
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
}
