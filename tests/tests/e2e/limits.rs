//! Connections cannot exhaust the server: a half-sent request head is cut off after the
//! header timeout, connections over the cap are refused at once with a 503 problem, and
//! running out of file descriptors only makes accept back off; `/healthz` answers again as
//! soon as the pressure goes.

use std::io::{Read as _, Write as _};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use pendulab_test_support::{Server, StatusCode, TempDir};

use crate::serial;

fn hostport(srv: &Server) -> String {
    srv.base.trim_start_matches("http://").to_string()
}

/// Reads until the peer closes or `limit` passes; returns what arrived and whether it closed.
fn read_until_closed(s: &mut TcpStream, limit: Duration) -> (Vec<u8>, bool) {
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let start = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while start.elapsed() < limit {
        match s.read(&mut buf) {
            Ok(0) => return (got, true),
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return (got, true),
        }
    }
    (got, false)
}

#[test]
fn half_sent_heads_time_out_and_connections_over_the_cap_get_503() {
    let _s = serial();
    let dir = TempDir::new("limits-cap").unwrap();
    let srv = Server::start_with(
        dir.path(),
        &["--max-connections", "8", "--header-timeout-s", "1"],
    )
    .unwrap();
    let hp = hostport(&srv);
    // Slowloris: a head that never ends is cut off after the header timeout.
    let mut slow = TcpStream::connect(&hp).unwrap();
    slow.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\n")
        .unwrap();
    let t0 = Instant::now();
    let (_, closed) = read_until_closed(&mut slow, Duration::from_secs(10));
    assert!(closed, "a half-sent head held its connection for 10 s");
    assert!(
        t0.elapsed() >= Duration::from_millis(800),
        "{:?}",
        t0.elapsed()
    );

    // Eight idle connections fill the cap; the ninth is answered 503 and closed at once.
    let idle: Vec<TcpStream> = (0..8).map(|_| TcpStream::connect(&hp).unwrap()).collect();
    std::thread::sleep(Duration::from_millis(200));
    let mut ninth = TcpStream::connect(&hp).unwrap();
    let (answer, closed) = read_until_closed(&mut ninth, Duration::from_secs(5));
    let text = String::from_utf8_lossy(&answer);
    assert!(closed && text.starts_with("HTTP/1.1 503"), "{text}");
    assert!(
        text.contains("retry-after: 1") && text.contains("\"status\":503"),
        "{text}"
    );
    // The idle ones are closed by the header timeout; the server answers again.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Ok(r) = srv.get("/healthz") {
            if r.status() == StatusCode::OK {
                break;
            }
        }
        assert!(Instant::now() < deadline, "/healthz never came back");
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(idle);
    let m = srv.get("/metrics").unwrap().text().unwrap();
    let refused = m
        .lines()
        .find_map(|l| l.strip_prefix("pendulab_connections_refused_total "))
        .unwrap();
    assert!(refused.parse::<u64>().unwrap() >= 1, "{refused}");
}

#[test]
fn out_of_descriptors_accept_backs_off_and_serving_resumes() {
    let _s = serial();
    let dir = TempDir::new("limits-emfile").unwrap();
    // A cap above the descriptor limit, so accept itself runs out.
    let srv = Server::start_with(dir.path(), &["--max-connections", "4096"]).unwrap();
    let pid = srv.pid().unwrap().to_string();
    let ok = std::process::Command::new("prlimit")
        .args(["--pid", &pid, "--nofile=256:256"])
        .status()
        .unwrap();
    assert!(ok.success(), "prlimit");
    let hp = hostport(&srv);
    let flood: Vec<TcpStream> = (0..400)
        .filter_map(|_| TcpStream::connect(&hp).ok())
        .collect();
    assert!(
        flood.len() > 256,
        "the kernel's backlog took {} connections",
        flood.len()
    );
    std::thread::sleep(Duration::from_millis(500));
    drop(flood);
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Ok(r) = srv.get("/healthz") {
            if r.status() == StatusCode::OK {
                break;
            }
        }
        assert!(
            Instant::now() < deadline,
            "/healthz never came back after EMFILE"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let m = srv.get("/metrics").unwrap().text().unwrap();
    let errors: u64 = m
        .lines()
        .find_map(|l| l.strip_prefix("pendulab_accept_errors_total "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(errors >= 1, "accept never ran out of descriptors: {errors}");
}
