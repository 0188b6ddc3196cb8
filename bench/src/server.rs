//! One real `pendulab-server` process for a scenario: a fresh temp data dir, 127.0.0.1
//! port 0, its zenoh on a free loopback port, the admin token from `<data dir>/admin.token`,
//! and what `/proc/<pid>` says about it (CPU, RSS, threads).

use std::collections::BTreeMap;
use std::io::{BufRead as _, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use serde_json::{json, Value};

use crate::host::proc_cpu_s;

/// Every request gives up after this long.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Below the server's idle timeout (its 10 s header timeout): a scenario that waits
/// through a baseline must not reuse a connection the server is closing ("connection reset").
const POOL_IDLE: Duration = Duration::from_secs(5);

/// The server binary: `--server-bin`, else `pendulab-server` beside this binary (both
/// are in `target/release/` after `cargo build --release -p pendulab-server -p
/// pendulab-bench`).
pub fn server_binary(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let exe = std::env::current_exe().context("current exe")?;
    let dir = exe.parent().context("exe dir")?;
    // Under `cargo test` the bench binary's tests live in deps/.
    for d in [dir, dir.parent().unwrap_or(dir)] {
        let p = d.join("pendulab-server");
        if p.exists() {
            return Ok(p);
        }
    }
    bail!(
        "no pendulab-server beside {}: build it (cargo build --release -p pendulab-server) or pass --server-bin",
        exe.display()
    )
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// One running server.
pub struct Server {
    child: Child,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// `tcp/127.0.0.1:PORT`: its zenoh endpoint.
    pub zenoh: String,
    /// Its admin token.
    pub token: String,
    /// Its node name (zenoh keys).
    pub node: String,
    /// What `/healthz` said about real time.
    pub rt: Value,
    http: reqwest::blocking::Client,
    dir: PathBuf,
}

impl Server {
    /// Starts `bin` with `extra` flags in a fresh data dir and waits for it to listen.
    pub fn start(bin: &Path, extra: &[String]) -> anyhow::Result<Server> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let dir =
            std::env::temp_dir().join(format!("pendulab-bench-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let zport = free_port()?;
        let zenoh = format!("tcp/127.0.0.1:{zport}");
        let log = std::fs::File::create(dir.join("server.log"))?;
        let mut child = Command::new(bin)
            .args(["--listen", "127.0.0.1:0", "--node", "bench", "--data-dir"])
            .arg(dir.join("data"))
            .args(["--zenoh-listen", &zenoh])
            .args(extra)
            .env("PENDULAB_LOG", "warn,zenoh::net::routing::hat::peer=error")
            .env("NO_COLOR", "1")
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log))
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        let stdout = child.stdout.take().context("server stdout")?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(addr) = line.strip_prefix("listening on ") {
                    // The bench may have given up waiting; nothing to do then.
                    let _ = tx.send(addr.trim().to_string());
                }
            }
        });
        let base = match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(b) => b,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                let log = std::fs::read_to_string(dir.join("server.log")).unwrap_or_default();
                bail!("the server did not start in 60 s:\n{log}");
            }
        };
        let token = std::fs::read_to_string(dir.join("data").join("admin.token"))
            .map(|t| t.trim().to_string())
            .unwrap_or_default();
        let http = reqwest::blocking::Client::builder()
            .timeout(REQUEST_TIMEOUT)
            .pool_idle_timeout(POOL_IDLE)
            .no_proxy()
            .build()?;
        let mut s = Server {
            child,
            base,
            zenoh,
            token,
            node: String::new(),
            rt: Value::Null,
            http,
            dir,
        };
        let h = s.get("/healthz")?;
        s.node = h["node"].as_str().unwrap_or("bench").to_string();
        s.rt = h["rt"].clone();
        crate::client::note_shard_cpus(&s.shard_cpus());
        Ok(s)
    }

    /// The server's pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The SCHED_FIFO priority the server's shards got (0: none), for the baseline.
    pub fn fifo_priority(&self) -> u8 {
        if self.rt["policy"] == "fifo" {
            self.rt["priority"].as_u64().unwrap_or(0) as u8
        } else {
            0
        }
    }

    /// The CPUs the server pinned its shards to (empty: not pinned).
    pub fn shard_cpus(&self) -> Vec<usize> {
        self.rt["shard_cpus"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|c| c.as_u64())
                    .map(|c| c as usize)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// An HTTP client with no proxy and the bench's timeout.
    pub fn client(&self) -> reqwest::blocking::Client {
        self.http.clone()
    }

    /// GET `path` as JSON.
    pub fn get(&self, path: &str) -> anyhow::Result<Value> {
        let r = self
            .http
            .get(format!("{}{path}", self.base))
            .bearer_auth(&self.token)
            .send()
            .with_context(|| format!("GET {path}"))?;
        let st = r.status();
        let v: Value = r.json().unwrap_or(Value::Null);
        if !st.is_success() {
            bail!("GET {path}: {st}: {v}");
        }
        Ok(v)
    }

    /// POST `body` to `path`, as JSON.
    pub fn post(&self, path: &str, body: &Value) -> anyhow::Result<Value> {
        let r = self
            .http
            .post(format!("{}{path}", self.base))
            .bearer_auth(&self.token)
            .json(body)
            .send()
            .with_context(|| format!("POST {path}"))?;
        let st = r.status();
        let v: Value = r.json().unwrap_or(Value::Null);
        if !st.is_success() {
            bail!("POST {path}: {st}: {v}");
        }
        Ok(v)
    }

    /// Creates a simulated Table 1 session of `duration_s` (sensor seed `seed`).
    pub fn create_session(&self, duration_s: f64, seed: u64) -> anyhow::Result<String> {
        let v = self.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": duration_s}, "sensor": {"seed": seed}}),
        )?;
        v["id"]
            .as_str()
            .map(str::to_string)
            .context("session id in the answer")
    }

    /// Starts session `id`.
    pub fn start_session(&self, id: &str) -> anyhow::Result<()> {
        self.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))?;
        Ok(())
    }

    /// Stops session `id` (ignoring one that already ended).
    pub fn stop_session(&self, id: &str) {
        // A session that finished by itself answers 409; either way it is not running.
        let _ = self.post(&format!("/api/v1/sessions/{id}/stop"), &json!({}));
    }

    /// `GET …/stats` of session `id`.
    pub fn stats(&self, id: &str) -> anyhow::Result<Value> {
        self.get(&format!("/api/v1/sessions/{id}/stats"))
    }

    /// The server's CPU time so far (user + system, s), from `/proc/<pid>/stat`.
    pub fn cpu_s(&self) -> f64 {
        proc_cpu_s(&format!("/proc/{}/stat", self.pid()))
    }

    /// CPU time so far of each thread (s), by thread id, with its name (a pool's trailing
    /// number dropped), from `/proc/<pid>/task/*/stat`.
    pub fn cpu_by_thread(&self) -> BTreeMap<u32, (String, f64)> {
        let mut out = BTreeMap::new();
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{}/task", self.pid())) else {
            return out;
        };
        for t in tasks.flatten() {
            let Some(tid) = t.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
                continue;
            };
            let stat = t.path().join("stat");
            let Ok(text) = std::fs::read_to_string(&stat) else {
                continue;
            };
            let name = text
                .split_once('(')
                .and_then(|(_, r)| r.rsplit_once(')'))
                .map(|(n, _)| n.trim_end_matches(|c: char| c.is_ascii_digit() || c == '-'))
                .unwrap_or("?")
                .to_string();
            out.insert(tid, (name, proc_cpu_s(&stat.to_string_lossy())));
        }
        out
    }

    /// Resident set size (KiB), from `/proc/<pid>/status`.
    pub fn rss_kib(&self) -> u64 {
        std::fs::read_to_string(format!("/proc/{}/status", self.pid()))
            .ok()
            .and_then(|t| {
                t.lines()
                    .find_map(|l| l.strip_prefix("VmRSS:"))
                    .and_then(|v| v.split_whitespace().next())
                    .and_then(|v| v.parse().ok())
            })
            .unwrap_or(0)
    }

    /// The server's log so far (warnings and errors).
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("server.log")).unwrap_or_default()
    }

    /// Asks the server to stop (SIGTERM: sessions end with zero torque, the recorder
    /// commits), waits up to 30 s, then kills it; removes the data dir.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if let Some(pid) = rustix::process::Pid::from_raw(self.child.id() as i32) {
            // Already gone is fine.
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        }
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            match self.child.try_wait() {
                Ok(Some(_)) | Err(_) => break,
                Ok(None) if Instant::now() > deadline => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    break;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
        // Scratch data only.
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            self.shutdown();
        }
    }
}

/// Runs `f` once per 10 ms until `until`, bounded; for waiting on a condition the
/// server exposes only by polling (the bench is a client: it has no watch channel).
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}
