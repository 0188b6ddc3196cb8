//! One real `pendulab-server` process for a scenario, started by the shared harness
//! (`pendulab-test-support`): a fresh temp data dir, 127.0.0.1 port 0, its zenoh on a free
//! loopback port, the admin token from `<data dir>/admin.token`; and what `/proc/<pid>`
//! says about it (CPU, RSS, threads).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use serde_json::{json, Value};

use crate::host::proc_cpu_s;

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

/// One running server, started by the shared harness ([`pendulab_test_support::Server`]),
/// with what a scenario reads of it.
pub struct Server {
    /// The process; `None` only while it is being stopped.
    inner: Option<pendulab_test_support::Server>,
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
    /// Its pid, read once (the `/proc` figures).
    pid: u32,
    http: reqwest::blocking::Client,
    /// Scratch: `data/` and `server.log`, removed when the server is dropped.
    dir: pendulab_test_support::TempDir,
}

impl Server {
    /// Starts `bin` with `extra` flags in a fresh data dir and waits for it to listen.
    pub fn start(bin: &Path, extra: &[String]) -> anyhow::Result<Server> {
        let dir = pendulab_test_support::TempDir::new("bench").map_err(anyhow::Error::msg)?;
        let zport = pendulab_test_support::zenoh_peer::free_port().map_err(anyhow::Error::msg)?;
        let zenoh = pendulab_test_support::zenoh_peer::endpoint(zport);
        let mut flags = vec!["--node", "bench", "--zenoh-listen", &zenoh];
        flags.extend(extra.iter().map(String::as_str));
        let log = dir.path().join("server.log");
        let inner = pendulab_test_support::Server::launch(
            &dir.path().join("data"),
            pendulab_test_support::Launch {
                bin: Some(bin),
                extra: &flags,
                log: Some((&log, "warn,zenoh::net::routing::hat::peer=error")),
                ca_pem: None,
            },
        )
        .map_err(|e| {
            let log = std::fs::read_to_string(&log).unwrap_or_default();
            anyhow::anyhow!("starting {}: {e}\n{log}", bin.display())
        })?;
        let mut s = Server {
            base: inner.base.clone(),
            zenoh,
            token: inner.token().unwrap_or_default().to_string(),
            node: String::new(),
            rt: Value::Null,
            pid: inner.pid().context("the server's pid")?,
            http: inner.http_client(),
            inner: Some(inner),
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
        self.pid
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
        std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default()
    }

    /// Asks the server to stop (SIGTERM: sessions end with zero torque, the recorder
    /// commits), waits for it (bounded), then kills it; removes the data dir.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if let Some(s) = self.inner.take() {
            // A server that did not exit in time is killed by the harness; either way it
            // is gone, and the scratch data goes with `dir`.
            let _ = s.terminate();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown();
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
