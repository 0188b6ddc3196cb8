//! zenoh for the tests: sessions on loopback with scouting off, free ports, and the
//! `zsub` helper process.
//!
//! Every call here is bounded: zenoh's synchronous API (`Wait`) with `recv_timeout`, so a
//! test that loses a message fails with a message instead of hanging.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use zenoh::Wait as _;

use crate::HarnessResult;

/// A TCP port on 127.0.0.1 that was free a moment ago (bound, read, released).
pub fn free_port() -> HarnessResult<u16> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| format!("finding a free port: {e}"))
}

/// `tcp/127.0.0.1:PORT`.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A zenoh configuration: `mode`, these endpoints, multicast and gossip scouting off.
pub fn config(mode: &str, listen: &[String], connect: &[String]) -> HarnessResult<zenoh::Config> {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", serde_json::json!(mode)),
        ("listen/endpoints", serde_json::json!(listen)),
        ("connect/endpoints", serde_json::json!(connect)),
        ("scouting/multicast/enabled", serde_json::json!(false)),
        ("scouting/gossip/enabled", serde_json::json!(false)),
    ] {
        c.insert_json5(k, &v.to_string())
            .map_err(|e| format!("zenoh config {k}: {e}"))?;
    }
    Ok(c)
}

/// Opens a session (zenoh's synchronous API: no async runtime needed).
pub fn open(config: zenoh::Config) -> HarnessResult<zenoh::Session> {
    zenoh::open(config)
        .wait()
        .map_err(|e| format!("zenoh open: {e}"))
}

/// Opens a session, failing after `timeout` rather than waiting on zenoh (a refused
/// handshake or a retrying connect must end a test, not hang it).
pub fn open_within(config: zenoh::Config, timeout: Duration) -> HarnessResult<zenoh::Session> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        // The receiver may have given up; the session is then dropped (closed) here.
        let _ = tx.send(open(config));
    });
    rx.recv_timeout(timeout)
        .map_err(|_| format!("zenoh open: no answer within {timeout:?}"))?
}

/// A file of the repository's `docker/` directory (the sample lab configurations).
pub fn docker_file(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("docker")
        .join(name)
}

/// A client of `connect` (listening nowhere, scouting off), starting from the zenoh
/// JSON5 file `file` when given (e.g. a user and password), opened within `timeout`.
pub fn client_with(
    file: Option<&Path>,
    connect: &str,
    timeout: Duration,
) -> HarnessResult<zenoh::Session> {
    let mut c = match file {
        Some(f) => zenoh::Config::from_file(f).map_err(|e| format!("{}: {e}", f.display()))?,
        None => zenoh::Config::default(),
    };
    for (k, v) in [
        ("mode", serde_json::json!("client")),
        ("listen/endpoints", serde_json::json!([])),
        ("connect/endpoints", serde_json::json!([connect])),
        ("scouting/multicast/enabled", serde_json::json!(false)),
        ("scouting/gossip/enabled", serde_json::json!(false)),
    ] {
        c.insert_json5(k, &v.to_string())
            .map_err(|e| format!("zenoh config {k}: {e}"))?;
    }
    open_within(c, timeout)
}

/// A peer that listens nowhere and connects to `connect`.
pub fn peer_to(connect: &str) -> HarnessResult<zenoh::Session> {
    open(config("peer", &[], &[connect.to_string()])?)
}

/// Replies to a `get` on `selector`, as (key, payload text), until the query completes
/// or `timeout` passes.
pub fn query(
    session: &zenoh::Session,
    selector: &str,
    timeout: Duration,
) -> HarnessResult<Vec<(String, String)>> {
    let replies = session
        .get(selector)
        .timeout(timeout)
        .wait()
        .map_err(|e| format!("get {selector}: {e}"))?;
    let deadline = std::time::Instant::now() + timeout + Duration::from_secs(1);
    let mut out = Vec::new();
    loop {
        match replies.recv_deadline(deadline) {
            Ok(Some(reply)) => match reply.result() {
                Ok(sample) => out.push((
                    sample.key_expr().as_str().to_string(),
                    sample
                        .payload()
                        .try_to_string()
                        .map(|s| s.into_owned())
                        .unwrap_or_default(),
                )),
                Err(e) => {
                    return Err(format!(
                        "error reply to {selector}: {:?}",
                        e.payload().try_to_string()
                    ))
                }
            },
            // Timed out, or the query is complete (the channel closed).
            Ok(None) | Err(_) => return Ok(out),
        }
    }
}

/// A running `zsub` process and the lines it printed.
pub struct Zsub {
    child: Option<Child>,
    lines: mpsc::Receiver<String>,
}

impl Zsub {
    /// Starts `bin` (the `zsub` binary) with `args` and waits for its `ready` line.
    pub fn start(bin: &Path, args: &[&str], timeout: Duration) -> HarnessResult<Zsub> {
        let mut child = Command::new(bin)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("spawning zsub: {e}"))?;
        let stdout = child.stdout.take().ok_or("zsub: no stdout")?;
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut z = Zsub {
            child: Some(child),
            lines,
        };
        match z.lines.recv_timeout(timeout) {
            Ok(l) if l == "ready" => Ok(z),
            Ok(l) => Err(format!("zsub printed {l:?} before ready")),
            Err(_) => {
                z.kill();
                Err("zsub was not ready in time".into())
            }
        }
    }

    /// Waits (bounded) for the process to exit by itself and returns every line it
    /// printed after `ready`.
    pub fn finish(mut self, timeout: Duration) -> HarnessResult<Vec<String>> {
        let Some(mut child) = self.child.take() else {
            return Err("zsub already gone".into());
        };
        let deadline = std::time::Instant::now() + timeout;
        let status = loop {
            if let Some(st) = child.try_wait().map_err(|e| e.to_string())? {
                break st;
            }
            if std::time::Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                return Err("zsub did not exit in time".into());
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        if !status.success() {
            return Err(format!("zsub failed: {status}"));
        }
        let mut out = Vec::new();
        while let Ok(l) = self.lines.recv_timeout(Duration::from_secs(2)) {
            out.push(l);
        }
        Ok(out)
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Zsub {
    fn drop(&mut self) {
        self.kill();
    }
}
