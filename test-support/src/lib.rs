//! The one harness that starts pendulab's processes for every test and the bench: the real
//! `pendulab-server` binary on a free loopback port (talked to over HTTP with bounded
//! timeouts), the `pendulab` CLI's device emulator, zenoh peers.
//!
//! # Layout
//! - [`server_binary`]: the binary, built once per test process with cargo.
//! - [`first_line`]: waiting (bounded) for the line a child process prints when ready.
//! - [`cli_binary`]: the `pendulab` CLI, likewise (for tests that drive real clients).
//! - [`bench_binary`]: the `pendulab-bench` harness, likewise (its smoke test).
//! - [`Launch`]: how a server is started (binary, flags, log, trusted CA).
//! - [`Server`]: one running server process with its own data directory, and HTTP helpers.
//! - [`TempDir`]: a scratch directory removed on drop.
//! - [`emulator`]: `pendulab emulate-device` on a loopback UDP port, killable.
//! - [`zenoh_peer`]: zenoh sessions for tests (loopback, scouting off), free ports, `zsub`.
//!
//! The end-to-end tests live in `tests/e2e/` (one test binary, modules inside); the CLI's
//! tests and `pendulab-bench` start their processes here too.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

pub mod emulator;
pub mod zenoh_peer;

pub use reqwest::blocking::Response;
pub use reqwest::StatusCode;
pub use serde_json::{json, Value};

/// Every request gives up after this long.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// A server must print its address within this long.
pub const START_TIMEOUT: Duration = Duration::from_secs(60);

/// Errors of the harness, as text (tests unwrap them).
pub type HarnessResult<T> = Result<T, String>;

fn target_dir() -> PathBuf {
    // The test binary lives in <target>/<profile>/deps/.
    if let Ok(dir) = std::env::var("CARGO_TARGET_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    exe.ancestors()
        .nth(3)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("target"))
}

fn profile_is_release() -> bool {
    std::env::current_exe()
        .ok()
        .and_then(|e| e.ancestors().nth(2).map(|p| p.ends_with("release")))
        .unwrap_or(false)
}

/// The server binary, built with cargo the first time it is asked for in this process
/// (a no-op when it is up to date), in the same profile as the tests.
pub fn server_binary() -> HarnessResult<PathBuf> {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BIN.get_or_init(|| build_binary("pendulab-server")).clone()
}

/// The CLI binary `pendulab`, built with cargo the first time it is asked for in this
/// process, in the same profile as the tests.
pub fn cli_binary() -> HarnessResult<PathBuf> {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BIN.get_or_init(|| build_binary("pendulab")).clone()
}

/// The benchmark harness `pendulab-bench`, likewise (for its smoke test).
pub fn bench_binary() -> HarnessResult<PathBuf> {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BIN.get_or_init(|| build_binary("pendulab-bench")).clone()
}

/// Builds the workspace's binaries with cargo in the tests' profile and returns the path
/// of `bin`.
fn build_binary(bin: &str) -> Result<PathBuf, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    // Every binary of the workspace, so the feature set is the one `cargo test --workspace`
    // already built its dependencies with: `-p` alone resolves other features, and so do
    // binaries alone, without a target that takes the dev-dependencies (the examples are
    // the smallest such target); either rebuilds tokio, hyper and zenoh a second time.
    cmd.args(["build", "--workspace", "--bins", "--examples"]);
    // The variables cargo sets for the running test describe the test's package, not the
    // build: build scripts that watch them (ring's watches CARGO_MANIFEST_DIR and
    // CARGO_PKG_*) would run again, and ring, rustls and everything above them (reqwest,
    // zenoh's TLS, the server) would be rebuilt, here and again by the next cargo run from
    // a shell.
    for (key, _) in std::env::vars_os() {
        if let Some(key) = key.to_str() {
            if key.starts_with("CARGO_MANIFEST_")
                || key.starts_with("CARGO_PKG_")
                || key.starts_with("CARGO_BIN_")
                || matches!(
                    key,
                    "CARGO_CRATE_NAME" | "CARGO_PRIMARY_PACKAGE" | "CARGO_TARGET_TMPDIR"
                )
            {
                cmd.env_remove(key);
            }
        }
    }
    let release = profile_is_release();
    if release {
        cmd.arg("--release");
    }
    let status = cmd
        .status()
        .map_err(|e| format!("running cargo build: {e}"))?;
    if !status.success() {
        return Err(format!(
            "cargo build --workspace --bins --examples failed: {status}"
        ));
    }
    let path = target_dir()
        .join(if release { "release" } else { "debug" })
        .join(bin);
    if path.exists() {
        Ok(path)
    } else {
        Err(format!("built, but {} does not exist", path.display()))
    }
}

/// The first line of `child`'s stdout that `pick` maps to `Some`, waited for at most
/// `timeout` (`None` when none came). The rest of stdout is read on a thread of its own,
/// so the child never blocks on a full pipe.
pub fn first_line<T: Send + 'static>(
    child: &mut Child,
    timeout: Duration,
    pick: impl Fn(&str) -> Option<T> + Send + 'static,
) -> Option<T> {
    let stdout = child.stdout.take()?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(v) = pick(&line) {
                // The caller may have given up waiting; nothing to do then.
                let _ = tx.send(v);
            }
        }
    });
    rx.recv_timeout(timeout).ok()
}

/// A scratch directory under the system temp dir, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    /// A new empty directory named after the test.
    pub fn new(name: &str) -> HarnessResult<TempDir> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let p = std::env::temp_dir().join(format!(
            "pendulab-e2e-{name}-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&p).map_err(|e| format!("creating {}: {e}", p.display()))?;
        Ok(TempDir(p))
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // Best effort: a leftover scratch dir is harmless.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// One running server.
pub struct Server {
    child: Option<Child>,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    client: reqwest::blocking::Client,
    /// The bearer token every request carries: `<data dir>/admin.token` when the server
    /// wrote one (auth on), else none.
    token: Option<String>,
}

/// How a server is started; every field has a default ([`Launch::default`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct Launch<'a> {
    /// The binary; default: [`server_binary`], built with cargo in the tests' profile.
    pub bin: Option<&'a Path>,
    /// Flags after `--listen 127.0.0.1:0 --data-dir DIR` (and an OS-chosen zenoh port
    /// unless one of them names zenoh).
    pub extra: &'a [&'a str],
    /// Where stderr goes and the `PENDULAB_LOG` filter it is written at; default: the
    /// caller's stderr at `warn`.
    pub log: Option<(&'a Path, &'a str)>,
    /// HTTPS: the only CA the requests trust (PEM), not the system's roots.
    pub ca_pem: Option<&'a [u8]>,
}

impl Server {
    /// Starts the server on `127.0.0.1:0` with `data_dir`, waiting for its address line.
    pub fn start(data_dir: &Path) -> HarnessResult<Server> {
        Self::start_with(data_dir, &[])
    }

    /// Same, with extra flags.
    pub fn start_with(data_dir: &Path, extra: &[&str]) -> HarnessResult<Server> {
        Self::launch(
            data_dir,
            Launch {
                extra,
                ..Launch::default()
            },
        )
    }

    /// Same, for a server that serves HTTPS (`extra` has `--tls-cert` and `--tls-key`): its
    /// requests trust the CA `ca_pem` only, not the system's roots.
    pub fn start_tls(data_dir: &Path, extra: &[&str], ca_pem: &[u8]) -> HarnessResult<Server> {
        Self::launch(
            data_dir,
            Launch {
                extra,
                ca_pem: Some(ca_pem),
                ..Launch::default()
            },
        )
    }

    /// Same, with the server's log (at `info`) written to `log` instead of the test's stderr.
    pub fn start_logged(data_dir: &Path, extra: &[&str], log: &Path) -> HarnessResult<Server> {
        Self::start_logged_at(data_dir, extra, log, "info")
    }

    /// Same, with the log at `level` (a `PENDULAB_LOG` filter, e.g. `debug`): for tests
    /// that grep the log for what must never be in it.
    pub fn start_logged_at(
        data_dir: &Path,
        extra: &[&str],
        log: &Path,
        level: &str,
    ) -> HarnessResult<Server> {
        Self::launch(
            data_dir,
            Launch {
                extra,
                log: Some((log, level)),
                ..Launch::default()
            },
        )
    }

    /// Starts a server as `how` says with `data_dir`, waiting (bounded) for its address line.
    pub fn launch(data_dir: &Path, how: Launch<'_>) -> HarnessResult<Server> {
        let Launch {
            bin,
            extra,
            log,
            ca_pem,
        } = how;
        let bin = match bin {
            Some(b) => b.to_path_buf(),
            None => server_binary()?,
        };
        let (stderr, level) = match log {
            Some((path, level)) => (
                Stdio::from(std::fs::File::create(path).map_err(|e| format!("log file: {e}"))?),
                level,
            ),
            None => (Stdio::inherit(), "warn"),
        };
        // zenoh: never the default port in tests; an OS-chosen one unless the test picks.
        let zenoh_default: &[&str] = if extra.iter().any(|a| a.contains("zenoh")) {
            &[]
        } else {
            &["--zenoh-listen", "tcp/127.0.0.1:0"]
        };
        let mut child = Command::new(bin)
            .args(["--listen", "127.0.0.1:0", "--data-dir"])
            .arg(data_dir)
            .args(zenoh_default)
            .args(extra)
            .env("PENDULAB_LOG", level)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(|e| format!("spawning the server: {e}"))?;
        let addr = first_line(&mut child, START_TIMEOUT, |line| {
            line.strip_prefix("listening on ")
                .map(|addr| addr.trim().to_string())
        });
        let Some(base) = addr else {
            let _ = child.kill();
            let _ = child.wait();
            return Err("the server did not print its address in time".into());
        };
        let mut client = reqwest::blocking::Client::builder()
            .timeout(REQUEST_TIMEOUT)
            // Below the server's idle timeout (its 10 s header timeout): a test that waits
            // must not reuse a connection the server is closing ("connection reset").
            .pool_idle_timeout(Duration::from_secs(5))
            .no_proxy();
        if let Some(pem) = ca_pem {
            let ca = reqwest::Certificate::from_pem(pem).map_err(|e| format!("CA: {e}"))?;
            client = client
                .use_rustls_tls()
                .tls_built_in_root_certs(false)
                .add_root_certificate(ca);
        }
        let client = client.build().map_err(|e| format!("http client: {e}"))?;
        // The server writes its admin token before it prints its address.
        let token = std::fs::read_to_string(data_dir.join("admin.token"))
            .ok()
            .map(|t| t.trim().to_string())
            .filter(|t| !t.is_empty());
        Ok(Server {
            child: Some(child),
            base,
            client,
            token,
        })
    }

    /// The HTTP client the helpers use (no proxy, bounded timeouts), for callers that build
    /// their own requests.
    pub fn http_client(&self) -> reqwest::blocking::Client {
        self.client.clone()
    }

    /// The admin token requests carry (for CLI runs: `PENDULAB_TOKEN`), if auth is on.
    pub fn token(&self) -> Option<&str> {
        self.token.as_deref()
    }

    /// The same server seen through another token (`None`: no token at all), for tests of
    /// who may do what.
    pub fn as_token(&self, token: Option<&str>) -> Server {
        Server {
            child: None,
            base: self.base.clone(),
            client: self.client.clone(),
            token: token.map(str::to_string),
        }
    }

    /// Any method with extra headers (an `Origin`, a content type) and a raw body.
    pub fn send_with(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: &str,
    ) -> HarnessResult<Response> {
        let m = reqwest::Method::from_bytes(method.as_bytes()).map_err(|e| e.to_string())?;
        let mut rb = self.builder(m, path).body(body.to_string());
        for (k, v) in headers {
            rb = rb.header(*k, *v);
        }
        rb.send().map_err(|e| format!("{method} {path}: {e}"))
    }

    /// A `pendulab` CLI command aimed at this server: `PENDULAB_SERVER` is its URL and
    /// `PENDULAB_TOKEN` its token when it has one (none inherited otherwise).
    pub fn cli(&self) -> HarnessResult<Command> {
        let mut c = Command::new(cli_binary()?);
        c.env("PENDULAB_SERVER", &self.base);
        match &self.token {
            Some(t) => c.env("PENDULAB_TOKEN", t),
            None => c.env_remove("PENDULAB_TOKEN"),
        };
        Ok(c)
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// A request builder for `method` on `path`, carrying the token.
    fn builder(&self, method: reqwest::Method, path: &str) -> reqwest::blocking::RequestBuilder {
        let rb = self.client.request(method, self.url(path));
        match &self.token {
            Some(t) => rb.bearer_auth(t),
            None => rb,
        }
    }

    /// GET.
    pub fn get(&self, path: &str) -> HarnessResult<Response> {
        self.builder(reqwest::Method::GET, path)
            .send()
            .map_err(|e| format!("GET {path}: {e}"))
    }

    /// POST with a JSON body.
    pub fn post(&self, path: &str, body: &Value) -> HarnessResult<Response> {
        self.builder(reqwest::Method::POST, path)
            .json(body)
            .send()
            .map_err(|e| format!("POST {path}: {e}"))
    }

    /// POST with a raw body.
    pub fn post_raw(&self, path: &str, body: Vec<u8>) -> HarnessResult<Response> {
        self.builder(reqwest::Method::POST, path)
            .header("content-type", "application/json")
            .body(body)
            .send()
            .map_err(|e| format!("POST {path}: {e}"))
    }

    /// PUT with a JSON body (raw text, so NaN and misspellings can be sent).
    pub fn put_raw(&self, path: &str, body: &str) -> HarnessResult<Response> {
        self.builder(reqwest::Method::PUT, path)
            .header("content-type", "application/json")
            .body(body.to_string())
            .send()
            .map_err(|e| format!("PUT {path}: {e}"))
    }

    /// Any method with a raw body and its content type (PATCH, a wrong media type, …).
    pub fn send(
        &self,
        method: &str,
        path: &str,
        content_type: &str,
        body: &str,
    ) -> HarnessResult<Response> {
        let m = reqwest::Method::from_bytes(method.as_bytes()).map_err(|e| e.to_string())?;
        self.builder(m, path)
            .header("content-type", content_type)
            .body(body.to_string())
            .send()
            .map_err(|e| format!("{method} {path}: {e}"))
    }

    /// PATCH with an RFC 7396 merge patch (`application/merge-patch+json`).
    pub fn patch(&self, path: &str, body: &Value) -> HarnessResult<Response> {
        self.send(
            "PATCH",
            path,
            "application/merge-patch+json",
            &body.to_string(),
        )
    }

    /// DELETE.
    pub fn delete(&self, path: &str) -> HarnessResult<Response> {
        self.builder(reqwest::Method::DELETE, path)
            .send()
            .map_err(|e| format!("DELETE {path}: {e}"))
    }

    /// Any method.
    pub fn request(&self, method: &str, path: &str) -> HarnessResult<Response> {
        let m = reqwest::Method::from_bytes(method.as_bytes()).map_err(|e| e.to_string())?;
        self.builder(m, path)
            .send()
            .map_err(|e| format!("{method} {path}: {e}"))
    }

    /// The process id.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    /// SIGKILL, and wait for the process to be gone.
    pub fn kill(mut self) -> HarnessResult<()> {
        if let Some(mut c) = self.child.take() {
            c.kill().map_err(|e| format!("kill: {e}"))?;
            c.wait().map_err(|e| format!("wait: {e}"))?;
        }
        Ok(())
    }

    /// SIGTERM, and wait (bounded) for a clean exit; returns the exit status's success.
    pub fn terminate(mut self) -> HarnessResult<bool> {
        let Some(mut c) = self.child.take() else {
            return Ok(false);
        };
        let status = Command::new("kill")
            .args(["-TERM", &c.id().to_string()])
            .status()
            .map_err(|e| format!("kill -TERM: {e}"))?;
        if !status.success() {
            return Err("kill -TERM failed".into());
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(st) = c.try_wait().map_err(|e| e.to_string())? {
                return Ok(st.success());
            }
            if Instant::now() > deadline {
                let _ = c.kill();
                return Err("the server did not exit within 20 s of SIGTERM".into());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // A test that failed midway: never leave a server behind.
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Reads a JSON body, with the status, for assertions.
pub fn json_of(resp: Response) -> HarnessResult<(StatusCode, Value)> {
    let status = resp.status();
    let text = resp.text().map_err(|e| format!("body: {e}"))?;
    let v = serde_json::from_str(&text).map_err(|e| format!("not JSON ({e}): {text}"))?;
    Ok((status, v))
}

/// Polls `f` every 20 ms until it returns `Some`, or fails after `timeout`.
pub fn wait_for<T>(
    timeout: Duration,
    mut f: impl FnMut() -> HarnessResult<Option<T>>,
) -> HarnessResult<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f()? {
            return Ok(v);
        }
        if Instant::now() > deadline {
            return Err(format!("condition not met within {timeout:?}"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
