//! Memory that clients control is bounded: stream WebSockets are
//! limited per session and in all (429 beyond, whoever asks), and a client that does not
//! read holds at most its byte share of queued telemetry, which is freed when it goes.

use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir};
use tungstenite::WebSocket;

use crate::{serial, short};

fn hostport(srv: &Server) -> String {
    srv.base.trim_start_matches("http://").to_string()
}

/// Opens a session's stream with a small receive buffer (so a client that does not read
/// backs up into the server soon); returns the socket or the refused status and body.
fn open_stream(srv: &Server, id: &str, query: &str) -> Result<WebSocket<TcpStream>, (u16, String)> {
    let addr: SocketAddr = hostport(srv).parse().unwrap();
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    sock.connect(&addr.into()).unwrap();
    let tcp: TcpStream = sock.into();
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    tcp.set_write_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let uri = format!("ws://{addr}/api/v1/sessions/{id}/stream?{query}")
        .parse()
        .unwrap();
    let mut req = tungstenite::client::ClientRequestBuilder::new(uri);
    if let Some(t) = srv.token() {
        req = req.with_header("Authorization", format!("Bearer {t}"));
    }
    match tungstenite::client::client(req, tcp) {
        Ok((ws, _)) => Ok(ws),
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
            let body = r
                .body()
                .as_ref()
                .map(|b| String::from_utf8_lossy(b).into_owned())
                .unwrap_or_default();
            Err((r.status().as_u16(), body))
        }
        Err(e) => panic!("handshake: {e}"),
    }
}

fn create(srv: &Server, duration_s: f64) -> String {
    let (st, v) = json_of(
        srv.post("/api/v1/sessions", &json!({"maneuver": short(duration_s)}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

/// One unlabelled-but-for-node gauge or counter from `/metrics`.
fn metric(srv: &Server, name: &str) -> f64 {
    let text = srv.get("/metrics").unwrap().text().unwrap();
    text.lines()
        .find(|l| l.starts_with(name) && l[name.len()..].starts_with(['{', ' ']))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{name} not in /metrics"))
}

#[test]
fn streams_are_limited_per_session_and_in_all() {
    let _s = serial();
    let dir = TempDir::new("stream-limits").unwrap();
    let srv = Server::start_with(
        dir.path(),
        &["--max-streams-per-session", "2", "--max-streams", "3"],
    )
    .unwrap();
    let (a, b) = (create(&srv, 1.0), create(&srv, 1.0));
    let _a1 = open_stream(&srv, &a, "").unwrap();
    let _a2 = open_stream(&srv, &a, "").unwrap();
    // The admin is refused too: the limit bounds the server's memory, not people.
    let Err((status, body)) = open_stream(&srv, &a, "") else {
        panic!("a third on one session was accepted");
    };
    assert_eq!(status, 429, "{body}");
    assert!(
        body.contains(&format!("session {a} has 2 open streams")),
        "{body}"
    );
    let _b1 = open_stream(&srv, &b, "").unwrap();
    let Err((status, body)) = open_stream(&srv, &b, "") else {
        panic!("a fourth in all was accepted");
    };
    assert_eq!(status, 429, "{body}");
    assert!(body.contains("the server has 3 open streams"), "{body}");
    assert_eq!(metric(&srv, "pendulab_streams_open"), 3.0);
    drop(_a1);
    // The place comes back once the server sees the socket close.
    let since = Instant::now();
    loop {
        match open_stream(&srv, &b, "") {
            Ok(_) => break,
            Err((429, _)) if since.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(100))
            }
            Err(e) => panic!("{e:?}"),
        }
    }
}

#[test]
fn a_client_that_does_not_read_holds_only_its_share_and_frees_it() {
    let _s = serial();
    let dir = TempDir::new("stream-share").unwrap();
    let share = 64 * 1024;
    // No zenoh: its feed is a subscriber too, and this test counts only the socket's.
    let srv = Server::start_with(dir.path(), &["--stream-buffer-kb", "64", "--no-zenoh"]).unwrap();
    let id = create(&srv, 20.0);
    // Every sample, every field, one message a period, and the longest queue it may ask
    // for: only the byte share can bound it.
    let stalled = open_stream(&srv, &id, "batch_hz=1000&fields=all&queue=4096").unwrap();
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    // The socket's buffers fill within a second or two; then the queue grows to its share
    // and drops its oldest frames.
    let since = Instant::now();
    while metric(&srv, "pendulab_stream_dropped_total") == 0.0 {
        assert!(
            since.elapsed() < Duration::from_secs(15),
            "the stalled client never reached its share"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    for _ in 0..10 {
        let queued = metric(&srv, "pendulab_stream_queued_bytes");
        // One message over the share may stand alone; a frames message here is one sample.
        assert!(queued <= (share + 4096) as f64, "{queued} bytes queued");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(metric(&srv, "pendulab_stream_share_bytes"), share as f64);
    drop(stalled);
    let since = Instant::now();
    while metric(&srv, "pendulab_stream_queued_bytes") > 0.0 {
        assert!(
            since.elapsed() < Duration::from_secs(10),
            "the stalled client's queue was not freed after it left"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(metric(&srv, "pendulab_stream_subscribers"), 0.0);
    let _ = srv.post(&format!("/api/v1/sessions/{id}/stop"), &json!({}));
}
