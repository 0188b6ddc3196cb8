//! One dashboard over many sites: two real servers as zenoh peers on loopback; one lists
//! both (`GET /api/v1/sites`) and streams the other's session read-only from zenoh.

use std::net::TcpStream;
use std::time::{Duration, Instant};

use pendulab_test_support::zenoh_peer::{endpoint, free_port};
use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};
use tungstenite::{Message, WebSocket};

use crate::serial;

const WAIT: Duration = Duration::from_secs(20);

type Ws = WebSocket<TcpStream>;

fn sites(srv: &Server) -> Value {
    let (st, v) = json_of(srv.get("/api/v1/sites").unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    v
}

fn site<'a>(list: &'a Value, node: &str) -> Option<&'a Value> {
    list["sites"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["node"] == node)
}

/// The remote stream's upgrade, answered 101 or the HTTP status it was refused with.
fn connect(srv: &Server, path: &str) -> Result<Ws, u16> {
    let hostport = srv.base.trim_start_matches("http://");
    let tcp = TcpStream::connect(hostport).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    tcp.set_write_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let uri = format!("ws://{hostport}{path}").parse().unwrap();
    let mut req = tungstenite::client::ClientRequestBuilder::new(uri);
    if let Some(t) = srv.token() {
        req = req.with_header("Authorization", format!("Bearer {t}"));
    }
    match tungstenite::client::client(req, tcp) {
        Ok((ws, _)) => Ok(ws),
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
            Err(r.status().as_u16())
        }
        Err(e) => panic!("handshake: {e}"),
    }
}

/// The next JSON text message, or `None` once the server closed the socket.
fn next(ws: &mut Ws) -> Option<Value> {
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => return Some(serde_json::from_str(t.as_str()).unwrap()),
            Ok(Message::Close(_)) => return None,
            Ok(_) => {}
            Err(tungstenite::Error::ConnectionClosed) => return None,
            Err(e) => panic!("read: {e}"),
        }
    }
}

#[test]
fn a_node_lists_both_sites_and_streams_the_other_nodes_session() {
    let _s = serial();
    let (da, db) = (
        TempDir::new("sites-a").unwrap(),
        TempDir::new("sites-b").unwrap(),
    );
    let (pa, pb) = (
        endpoint(free_port().unwrap()),
        endpoint(free_port().unwrap()),
    );
    let a = Server::start_with(da.path(), &["--node", "site-a", "--zenoh-listen", &pa]).unwrap();
    let b = Server::start_with(
        db.path(),
        &[
            "--node",
            "site-b",
            "--zenoh-listen",
            &pb,
            "--zenoh-connect",
            &pa,
            "--public-url",
            "https://b.lab.example/pendulab",
        ],
    )
    .unwrap();
    let (st, v) = json_of(
        b.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 1.5}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();

    // Node a sees both: itself (marked, at its bound address) and b (its --public-url,
    // its session).
    let list = wait_for(WAIT, || {
        let l = sites(&a);
        let ready =
            site(&l, "site-b").is_some_and(|s| s["sessions"].as_array().unwrap().len() == 1);
        Ok(ready.then_some(l))
    })
    .unwrap();
    assert_eq!(list["zenoh"], true, "{list}");
    let here = site(&list, "site-a").unwrap();
    assert_eq!(here["this_node"], true, "{list}");
    assert_eq!(here["url"], a.base.as_str(), "{list}");
    let there = site(&list, "site-b").unwrap();
    assert_eq!(there["this_node"], false, "{list}");
    assert_eq!(there["url"], "https://b.lab.example/pendulab", "{list}");
    assert_eq!(there["sessions"][0]["id"], id.as_str(), "{list}");
    assert_eq!(there["sessions"][0]["state"], "idle", "{list}");
    assert!(there.get("error").is_none(), "{list}");

    // An observer of node a may read the view.
    let (st, tok) = json_of(
        a.post(
            "/api/v1/tokens",
            &json!({"name": "watcher", "role": "observer"}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{tok}");
    let observer = a.as_token(tok["token"].as_str());
    assert_eq!(
        observer.get("/api/v1/sites").unwrap().status(),
        StatusCode::OK
    );
    let anonymous = a.as_token(None);
    assert_eq!(
        anonymous.get("/api/v1/sites").unwrap().status(),
        StatusCode::UNAUTHORIZED
    );

    // Bad input is refused before any upgrade.
    let stream = format!("/api/v1/sites/site-b/sessions/{id}/stream");
    assert_eq!(connect(&a, &format!("{stream}?queue=0")).err(), Some(400));
    assert_eq!(
        connect(&a, "/api/v1/sites/site-b/sessions/nope/stream").err(),
        Some(404)
    );
    assert_eq!(
        connect(&a, &format!("/api/v1/sites/site-c/sessions/{id}/stream")).err(),
        Some(404)
    );

    // The remote stream, through node a, of a run on node b.
    let mut ws = connect(&observer, &stream).unwrap();
    ws.send(Message::text(r#"{"type":"estop"}"#)).unwrap();
    let refusal = next(&mut ws).unwrap();
    assert_eq!(refusal["type"], "error", "{refusal}");
    assert!(
        refusal["message"].as_str().unwrap().contains("read-only"),
        "{refusal}"
    );
    let (st, v) = json_of(
        b.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let run = v["run_id"].as_str().unwrap().to_string();
    let (mut ks, mut events, mut dropped) = (Vec::new(), Vec::new(), 0);
    let deadline = Instant::now() + WAIT;
    while !events.iter().any(|e| e == "run_ended") {
        assert!(
            Instant::now() < deadline,
            "no end of run; events {events:?}"
        );
        let m = next(&mut ws).expect("the stream closed during the run");
        match m["type"].as_str().unwrap() {
            "frames" if m["run"] == run.as_str() => {
                for s in m["samples"].as_array().unwrap() {
                    ks.push(s["k"].as_u64().unwrap());
                }
            }
            "event" => events.push(m["event"].as_str().unwrap().to_string()),
            "dropped" => dropped += m["count"].as_u64().unwrap(),
            _ => {}
        }
    }
    assert!(events.contains(&"run_started".to_string()), "{events:?}");
    assert!(
        ks.len() > 1000,
        "{} samples of a 1.5 s run at 1 kHz",
        ks.len()
    );
    if dropped == 0 {
        assert!(
            ks.windows(2).all(|w| w[1] == w[0] + 1),
            "a gap with no drop notice"
        );
    }

    // The session deleted on b: the stream closes; b stopped: a forgets it.
    assert_eq!(
        b.delete(&format!("/api/v1/sessions/{id}"))
            .unwrap()
            .status(),
        StatusCode::NO_CONTENT
    );
    let end = Instant::now() + WAIT;
    while next(&mut ws).is_some() {
        assert!(
            Instant::now() < end,
            "the stream stayed open after the session went"
        );
    }
    assert!(b.terminate().unwrap());
    wait_for(WAIT, || {
        Ok(site(&sites(&a), "site-b").is_none().then_some(()))
    })
    .unwrap();
    assert!(a.terminate().unwrap());
}

/// `connect-src` of a `Content-Security-Policy`, its sources after `'self'`.
fn connect_sources(csp: &str) -> Vec<String> {
    csp.split(';')
        .map(str::trim)
        .find_map(|d| d.strip_prefix("connect-src "))
        .map(|d| d.split_whitespace().map(str::to_string).collect())
        .unwrap_or_default()
}

#[test]
fn a_sites_page_commands_the_owning_node_with_that_nodes_token() {
    let _s = serial();
    let (da, db) = (
        TempDir::new("sites-cmd-a").unwrap(),
        TempDir::new("sites-cmd-b").unwrap(),
    );
    let (pa, pb) = (
        endpoint(free_port().unwrap()),
        endpoint(free_port().unwrap()),
    );
    let a = Server::start_with(da.path(), &["--node", "cmd-a", "--zenoh-listen", &pa]).unwrap();
    // b admits pages from a's origin, and only those besides its own.
    let b = Server::start_with(
        db.path(),
        &[
            "--node",
            "cmd-b",
            "--zenoh-listen",
            &pb,
            "--zenoh-connect",
            &pa,
            "--allowed-origins",
            &a.base,
        ],
    )
    .unwrap();
    let page_origin = a.base.as_str();
    let evil = "http://evil.example";

    // a's page may connect to b: its CSP lists b's advertised origin once b is known.
    let csp = wait_for(WAIT, || {
        let r = a.as_token(None).get("/").unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let csp = r.headers()["content-security-policy"]
            .to_str()
            .unwrap()
            .to_string();
        Ok(connect_sources(&csp).contains(&b.base).then_some(csp))
    })
    .unwrap();
    assert_eq!(
        connect_sources(&csp)[0],
        "'self'",
        "its own origin first: {csp}"
    );
    assert!(
        csp.contains("script-src 'self';") && !csp.contains("unsafe"),
        "only connect-src grows: {csp}"
    );
    // Assets keep the fixed policy: only the document's connect-src counts.
    let asset = a.as_token(None).get("/assets/js/api.js").unwrap();
    assert_eq!(
        connect_sources(asset.headers()["content-security-policy"].to_str().unwrap()),
        ["'self'"]
    );

    let (st, v) = json_of(
        b.post("/api/v1/sessions", &json!({"maneuver": {"duration_s": 30}}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let start = format!("/api/v1/sessions/{id}/start");
    let stop = format!("/api/v1/sessions/{id}/stop");
    let from_page = b.as_token(None);

    // The preflight: allowed for a's origin, with the Authorization header and no
    // credentials (cookies) admitted; another origin gets no CORS headers at all.
    let preflight = |origin: &str| {
        from_page
            .send_with(
                "OPTIONS",
                &start,
                &[
                    ("origin", origin),
                    ("access-control-request-method", "POST"),
                    (
                        "access-control-request-headers",
                        "authorization,content-type",
                    ),
                ],
                "",
            )
            .unwrap()
    };
    let r = preflight(page_origin);
    assert!(r.status().is_success(), "{}", r.status());
    let h = r.headers();
    assert_eq!(h["access-control-allow-origin"], page_origin);
    let allowed = h["access-control-allow-headers"]
        .to_str()
        .unwrap()
        .to_ascii_lowercase();
    assert!(allowed.contains("authorization"), "{allowed}");
    assert!(h["access-control-allow-methods"]
        .to_str()
        .unwrap()
        .contains("POST"));
    assert!(h.get("access-control-allow-credentials").is_none());
    let r = preflight(evil);
    assert!(
        r.headers().get("access-control-allow-origin").is_none(),
        "{:?}",
        r.headers()
    );

    let command = |path: &str, origin: &str, token: &str| {
        let auth = format!("Bearer {token}");
        from_page
            .send_with(
                "POST",
                path,
                &[
                    ("origin", origin),
                    ("authorization", &auth),
                    ("content-type", "application/json"),
                ],
                "{}",
            )
            .unwrap()
    };
    let b_admin = b.token().unwrap().to_string();

    // A token b does not know: 401, readable by the page (CORS headers on the refusal).
    let r = command(&start, page_origin, "plb_not-a-token-of-b");
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(r.headers()["access-control-allow-origin"], page_origin);
    let ct = r.headers()["content-type"].to_str().unwrap().to_string();
    assert!(ct.starts_with("application/problem+json"), "{ct}");
    // a's own admin token means nothing to b.
    let r = command(&start, page_origin, a.token().unwrap());
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    // b's observer may not drive it: 403, and nothing changed.
    let (st, tok) = json_of(
        b.post(
            "/api/v1/tokens",
            &json!({"name": "watcher", "role": "observer"}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{tok}");
    let r = command(&start, page_origin, tok["token"].as_str().unwrap());
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    // b's own token from a page b does not admit: 403.
    let r = command(&start, evil, &b_admin);
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    let (_, s) = json_of(b.get(&format!("/api/v1/sessions/{id}")).unwrap()).unwrap();
    assert_eq!(s["state"], "idle", "a refused command changed nothing: {s}");

    // b's token from a's page: accepted by b, and a's view of the network shows it.
    let (st, v) = json_of(command(&start, page_origin, &b_admin)).unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "running", "{v}");
    wait_for(WAIT, || {
        let l = sites(&a);
        let running = site(&l, "cmd-b").is_some_and(|s| {
            s["sessions"]
                .as_array()
                .unwrap()
                .iter()
                .any(|x| x["id"] == id.as_str() && x["state"] == "running")
        });
        Ok(running.then_some(()))
    })
    .unwrap();
    let r = command(&stop, page_origin, &b_admin);
    assert_eq!(r.status(), StatusCode::OK);
    assert_eq!(r.headers()["access-control-allow-origin"], page_origin);
    assert!(b.terminate().unwrap());
    assert!(a.terminate().unwrap());
}
