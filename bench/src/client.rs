//! The bench's client side, run in a *separate process* (`pendulab-bench client …`, which
//! the scenarios spawn): WebSocket stream clients, zenoh subscribers and an HTTP load
//! generator. Each prints `ready` once connected, then one JSON line with what it saw.
//!
//! Latency is the receive time minus the frame's `ns` (when the server's loop produced the
//! batch's last sample, Unix ns): both read the same machine's clock, the server through
//! a monotonic clock anchored to the wall clock once at its start, the client the wall
//! clock at receipt. The two agree to the wall clock's drift against CLOCK_MONOTONIC
//! since the server started (NTP slewing: a few µs per second at most).

use std::io::{BufRead as _, BufReader, Write as _};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context as _};
use pendulab_protocol::telemetry::EventKind;
use serde::{Deserialize, Serialize};

use crate::pace::{percentiles, Pct};

/// What one stream client saw.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct StreamSeen {
    /// Frames messages received.
    pub msgs: u64,
    /// Samples received.
    pub samples: u64,
    /// First and last k seen.
    pub first_k: Option<u64>,
    /// Last k seen.
    pub last_k: Option<u64>,
    /// Places where k did not follow on from the previous sample.
    pub gaps: u64,
    /// Messages the server said it dropped for this client.
    pub dropped: u64,
    /// The run ended (its `run_ended` event came).
    pub ended: bool,
}

impl StreamSeen {
    /// Every sample from `first_k` to `last_k` came, none twice, none lost.
    pub fn complete(&self) -> bool {
        match (self.first_k, self.last_k) {
            (Some(a), Some(b)) => self.gaps == 0 && self.dropped == 0 && self.samples == b - a + 1,
            _ => false,
        }
    }
}

/// What a client process prints at the end.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ClientReport {
    /// `ws` or `zenoh`.
    pub kind: String,
    /// One entry per client.
    pub clients: Vec<StreamSeen>,
    /// Receive time − frame `ns`, over every frames message of every client (µs).
    pub latency_us: Pct,
    /// Clients that failed to connect or broke off, with why.
    pub errors: Vec<String>,
}

/// One client's state, shared with zenoh's callback threads.
#[derive(Default)]
struct Tracker {
    seen: StreamSeen,
    latencies: Vec<f64>,
}

fn now_unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// What a bench client reads of a telemetry message ([`pendulab_protocol::telemetry::TelemetryMsg`]):
/// the parts it checks, the rest skipped unparsed. The clients share the server's two
/// cores here, so what they spend decoding is taken from the machine under test; a
/// dashboard elsewhere decodes on its own.
#[derive(Deserialize)]
struct Wire {
    #[serde(rename = "type")]
    kind: WireKind,
    /// frames: when the loop produced the last sample.
    #[serde(default)]
    ns: u64,
    #[serde(default)]
    k0: u64,
    #[serde(default)]
    samples: Vec<WireSample>,
    /// dropped: how many.
    #[serde(default)]
    count: u64,
    event: Option<EventKind>,
}

#[derive(Deserialize, PartialEq, Debug)]
#[serde(rename_all = "snake_case")]
enum WireKind {
    Frames,
    Event,
    Dropped,
    /// Replies (`subscribed`, `error`): not telemetry.
    #[serde(other)]
    Other,
}

#[derive(Deserialize)]
struct WireSample {
    k: Option<u64>,
}

impl Tracker {
    /// Reads one message's text; anything that is not telemetry is skipped.
    fn text(&mut self, text: &[u8], recv_ns: u64) {
        if let Ok(msg) = serde_json::from_slice::<Wire>(text) {
            self.message(&msg, recv_ns);
        }
    }

    fn message(&mut self, msg: &Wire, recv_ns: u64) {
        match msg.kind {
            WireKind::Frames => {
                self.seen.msgs += 1;
                self.latencies
                    .push(recv_ns.saturating_sub(msg.ns) as f64 / 1_000.0);
                for (i, s) in msg.samples.iter().enumerate() {
                    let k = s.k.unwrap_or(msg.k0 + i as u64);
                    if let Some(last) = self.seen.last_k {
                        if k != last + 1 {
                            self.seen.gaps += 1;
                        }
                    } else {
                        self.seen.first_k = Some(k);
                    }
                    self.seen.last_k = Some(k);
                    self.seen.samples += 1;
                }
            }
            WireKind::Dropped => self.seen.dropped += msg.count,
            WireKind::Event => {
                if matches!(
                    msg.event,
                    Some(EventKind::RunEnded | EventKind::SessionClosed)
                ) {
                    self.seen.ended = true;
                }
            }
            WireKind::Other => {}
        }
    }
}

fn report(kind: &str, trackers: &[Arc<Mutex<Tracker>>], errors: Vec<String>) -> ClientReport {
    let mut all = Vec::new();
    let mut clients = Vec::new();
    for t in trackers {
        if let Ok(t) = t.lock() {
            all.extend_from_slice(&t.latencies);
            clients.push(t.seen.clone());
        }
    }
    ClientReport {
        kind: kind.into(),
        clients,
        latency_us: percentiles(&mut all),
        errors,
    }
}

/// `n` WebSocket clients of each of `urls` (`ws://…/stream?…`) with bearer `token`, each
/// in its own thread, until its run ends or `seconds` pass.
pub fn run_ws(
    urls: &[String],
    token: &str,
    n: usize,
    seconds: f64,
) -> anyhow::Result<ClientReport> {
    use tungstenite::client::IntoClientRequest as _;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let mut sockets = Vec::new();
    let mut errors = Vec::new();
    for url in urls.iter().flat_map(|u| std::iter::repeat_n(u, n)) {
        let mut req = url.as_str().into_client_request()?;
        req.headers_mut()
            .insert("Authorization", format!("Bearer {token}").parse()?);
        // tungstenite zero-fills its free read buffer before every read (128 KiB by
        // default): at 50 messages/s on 100 sockets that is the clients' largest cost.
        let config = tungstenite::protocol::WebSocketConfig::default().read_buffer_size(4096);
        match tungstenite::client::connect_with_config(req, Some(config), 3) {
            Ok((ws, _)) => sockets.push(ws),
            Err(e) => errors.push(format!("connect: {e}")),
        }
    }
    println!("ready");
    std::io::stdout().flush()?;
    let trackers: Vec<Arc<Mutex<Tracker>>> = (0..sockets.len())
        .map(|_| Arc::new(Mutex::new(Tracker::default())))
        .collect();
    let errs = Arc::new(Mutex::new(errors));
    let mut threads = Vec::new();
    for (mut ws, t) in sockets.into_iter().zip(trackers.iter().cloned()) {
        let errs = errs.clone();
        threads.push(std::thread::spawn(move || {
            if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
                // Bounded reads, so the deadline is checked.
                let _ = s.set_read_timeout(Some(Duration::from_millis(500)));
            }
            while Instant::now() < deadline {
                match ws.read() {
                    Ok(tungstenite::Message::Text(text)) => {
                        let recv = now_unix_ns();
                        if let Ok(mut t) = t.lock() {
                            t.text(text.as_bytes(), recv);
                            if t.seen.ended {
                                break;
                            }
                        }
                    }
                    Ok(tungstenite::Message::Close(_)) => break,
                    Ok(_) => {}
                    Err(tungstenite::Error::Io(e))
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(e) => {
                        if let Ok(mut v) = errs.lock() {
                            v.push(format!("read: {e}"));
                        }
                        break;
                    }
                }
            }
            // Closing politely; a socket the server already closed is fine.
            let _ = ws.close(None);
            let _ = ws.flush();
        }));
    }
    for th in threads {
        let _ = th.join();
    }
    let errors = errs.lock().map(|v| v.clone()).unwrap_or_default();
    Ok(report("ws", &trackers, errors))
}

/// `n` zenoh client sessions of `endpoint`, each subscribed to session `id`'s telemetry
/// and events on node `node`, until every one saw the run end or `seconds` pass.
pub fn run_zenoh(
    endpoint: &str,
    node: &str,
    id: &str,
    n: usize,
    seconds: f64,
) -> anyhow::Result<ClientReport> {
    use zenoh::Wait as _;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let tele_key = pendulab_protocol::keys::telemetry(node, id);
    let event_key = pendulab_protocol::keys::events(node, id);
    let mut keep = Vec::new();
    let mut trackers = Vec::new();
    let mut errors = Vec::new();
    for _ in 0..n {
        let mut c = zenoh::Config::default();
        for (k, v) in [
            ("mode", serde_json::json!("client")),
            ("listen/endpoints", serde_json::json!([])),
            ("connect/endpoints", serde_json::json!([endpoint])),
            ("scouting/multicast/enabled", serde_json::json!(false)),
            ("scouting/gossip/enabled", serde_json::json!(false)),
        ] {
            c.insert_json5(k, &v.to_string())
                .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))?;
        }
        let session = match zenoh::open(c).wait() {
            Ok(s) => s,
            Err(e) => {
                errors.push(format!("zenoh open: {e}"));
                continue;
            }
        };
        let t = Arc::new(Mutex::new(Tracker::default()));
        let mut subs = Vec::new();
        for key in [&tele_key, &event_key] {
            let t2 = t.clone();
            let sub = session
                .declare_subscriber(key.as_str())
                .callback(move |sample| {
                    let recv = now_unix_ns();
                    let bytes = sample.payload().to_bytes();
                    if let Ok(mut t) = t2.lock() {
                        t.text(&bytes, recv);
                    }
                })
                .wait();
            match sub {
                Ok(s) => subs.push(s),
                Err(e) => errors.push(format!("subscribe {key}: {e}")),
            }
        }
        trackers.push(t);
        keep.push((session, subs));
    }
    println!("ready");
    std::io::stdout().flush()?;
    while Instant::now() < deadline {
        let all_ended = trackers
            .iter()
            .all(|t| t.lock().map(|t| t.seen.ended).unwrap_or(true));
        if all_ended {
            // The last frames may trail the event by a batch.
            std::thread::sleep(Duration::from_millis(200));
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let r = report("zenoh", &trackers, errors);
    for (s, subs) in keep {
        drop(subs);
        // Closing is best effort at the end of a bench.
        let _ = s.close().wait();
    }
    Ok(r)
}

/// What the HTTP load generator saw.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ApiReport {
    /// Requests sent.
    pub requests: u64,
    /// Answers that were not 2xx (or failed).
    pub errors: u64,
    /// Wall time of the whole load (s).
    pub seconds: f64,
    /// Request latency (µs).
    pub latency_us: Pct,
}

/// Sends requests from `threads` threads (each its own kept-alive connection) for
/// `seconds`, at most `max` in all, paced at `rate` per second overall (0: as fast as
/// answers come). `what` is `GET:<path>` or `create` (POST a session, then DELETE it;
/// only the POST is timed).
pub fn run_api(
    base: &str,
    token: &str,
    what: &str,
    threads: usize,
    rate: f64,
    seconds: f64,
    max: u64,
) -> anyhow::Result<ApiReport> {
    let threads = threads.max(1);
    let per_thread_max = max.div_ceil(threads as u64);
    let interval = (rate > 0.0).then(|| Duration::from_secs_f64(threads as f64 / rate));
    println!("ready");
    std::io::stdout().flush()?;
    let t0 = Instant::now();
    let end = t0 + Duration::from_secs_f64(seconds);
    let mut handles = Vec::new();
    for i in 0..threads {
        let (base, token, what) = (base.to_string(), token.to_string(), what.to_string());
        handles.push(std::thread::spawn(move || {
            let client = reqwest::blocking::Client::builder()
                .timeout(Duration::from_secs(10))
                .no_proxy()
                .build();
            let Ok(client) = client else {
                return (0u64, per_thread_max, Vec::new());
            };
            let (mut sent, mut errors, mut lat) = (0u64, 0u64, Vec::new());
            // Threads start spread over one interval.
            let mut next = t0
                + interval
                    .map(|d| d * i as u32 / threads as u32)
                    .unwrap_or_default();
            while sent < per_thread_max && Instant::now() < end {
                if let Some(d) = interval {
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    }
                    next += d;
                }
                let start = Instant::now();
                let ok = if what == "create" {
                    let r = client
                        .post(format!("{base}/api/v1/sessions"))
                        .bearer_auth(&token)
                        .json(&serde_json::json!({}))
                        .send();
                    let elapsed = start.elapsed();
                    lat.push(elapsed.as_secs_f64() * 1e6);
                    match r.and_then(|r| r.error_for_status()) {
                        Ok(r) => {
                            let id = r
                                .json::<serde_json::Value>()
                                .ok()
                                .and_then(|v| v["id"].as_str().map(str::to_string));
                            match id {
                                Some(id) => client
                                    .delete(format!("{base}/api/v1/sessions/{id}"))
                                    .bearer_auth(&token)
                                    .send()
                                    .map(|r| r.status().is_success())
                                    .unwrap_or(false),
                                None => false,
                            }
                        }
                        Err(_) => false,
                    }
                } else {
                    let path = what.strip_prefix("GET:").unwrap_or(&what);
                    let r = client
                        .get(format!("{base}{path}"))
                        .bearer_auth(&token)
                        .send()
                        .and_then(|r| {
                            let ok = r.status().is_success();
                            r.bytes().map(|_| ok)
                        });
                    lat.push(start.elapsed().as_secs_f64() * 1e6);
                    r.unwrap_or(false)
                };
                sent += 1;
                if !ok {
                    errors += 1;
                }
            }
            (sent, errors, lat)
        }));
    }
    let (mut requests, mut errors, mut lat) = (0, 0, Vec::new());
    for h in handles {
        if let Ok((s, e, l)) = h.join() {
            requests += s;
            errors += e;
            lat.extend(l);
        }
    }
    Ok(ApiReport {
        requests,
        errors,
        seconds: t0.elapsed().as_secs_f64(),
        latency_us: percentiles(&mut lat),
    })
}

/// Where the bench's client processes run (`--client-cpus`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum ClientCpus {
    /// Off the CPUs the last server started pinned its shards to, as clients on other
    /// machines would be; anywhere when it pinned none.
    #[default]
    OffTheShards,
    /// Anywhere: the scheduler places them, beside the shards too.
    Any,
    /// On these CPUs.
    List(Vec<usize>),
}

impl std::str::FromStr for ClientCpus {
    type Err = String;

    fn from_str(s: &str) -> Result<ClientCpus, String> {
        match s.trim() {
            "auto" => Ok(ClientCpus::OffTheShards),
            "any" => Ok(ClientCpus::Any),
            list => pendulab_lab::rt::parse_cpus(list)
                .map(ClientCpus::List)
                .ok_or_else(|| format!("`{s}`: give `auto`, `any` or CPU numbers (1 or 0,1)")),
        }
    }
}

/// Where client processes go (`--client-cpus`), set once at start.
static CLIENT_CPUS: std::sync::OnceLock<ClientCpus> = std::sync::OnceLock::new();

/// The shard CPUs of the last server started (its `/healthz` → `rt.shard_cpus`).
static SHARD_CPUS: std::sync::Mutex<Vec<usize>> = std::sync::Mutex::new(Vec::new());

/// Starts every later client process as `cpus` says.
pub fn pin_clients(cpus: ClientCpus) {
    let _ = CLIENT_CPUS.set(cpus);
}

/// Tells the placement of later clients where the server's shards run.
pub fn note_shard_cpus(cpus: &[usize]) {
    if let Ok(mut s) = SHARD_CPUS.lock() {
        *s = cpus.to_vec();
    }
}

/// The CPUs the next client process is pinned to (empty: not pinned).
pub fn client_cpus() -> Vec<usize> {
    match CLIENT_CPUS.get().cloned().unwrap_or_default() {
        ClientCpus::List(cpus) => cpus,
        ClientCpus::Any => Vec::new(),
        ClientCpus::OffTheShards => {
            let shard = SHARD_CPUS.lock().map(|s| s.clone()).unwrap_or_default();
            if shard.is_empty() {
                return Vec::new();
            }
            let rest: Vec<usize> = pendulab_lab::rt::current_cpus()
                .into_iter()
                .filter(|c| !shard.contains(c))
                .collect();
            rest
        }
    }
}

/// A client process this bench started: `pendulab-bench client <args>`.
pub struct ChildClient {
    child: Child,
    out: BufReader<ChildStdout>,
}

impl ChildClient {
    /// Starts this binary as `client <args>` and waits (≤ 60 s) for its `ready` line.
    pub fn spawn(args: &[String]) -> anyhow::Result<ChildClient> {
        let exe = std::env::current_exe()?;
        Self::spawn_bin(&exe, args)
    }

    fn spawn_bin(exe: &Path, args: &[String]) -> anyhow::Result<ChildClient> {
        let mut cmd = Command::new(exe);
        cmd.arg("client").args(args);
        let cpus = client_cpus();
        if !cpus.is_empty() {
            let list: Vec<String> = cpus.iter().map(ToString::to_string).collect();
            cmd.arg(format!("--client-cpus={}", list.join(",")));
        }
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("spawning a client process")?;
        let stdout = child.stdout.take().context("client stdout")?;
        let mut out = BufReader::new(stdout);
        let mut line = String::new();
        // `ready` comes once every connection is up: bounded by the client's own timeouts.
        out.read_line(&mut line)?;
        if line.trim() != "ready" {
            let _ = child.kill();
            let _ = child.wait();
            bail!("client printed {line:?} instead of ready");
        }
        Ok(ChildClient { child, out })
    }

    /// Its CPU time so far (user + system, s).
    pub fn cpu_s(&self) -> f64 {
        crate::host::proc_cpu_s(&format!("/proc/{}/stat", self.child.id()))
    }

    /// Waits for its JSON report.
    pub fn finish<T: for<'de> Deserialize<'de>>(mut self) -> anyhow::Result<T> {
        let mut line = String::new();
        self.out.read_line(&mut line)?;
        let _ = self.child.wait();
        serde_json::from_str(line.trim()).with_context(|| format!("client report {line:?}"))
    }
}

impl Drop for ChildClient {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::telemetry::{
        DroppedMsg, EventMsg, FrameSample, FramesMsg, ReplyMsg, TelemetryMsg,
    };
    use pendulab_protocol::{SessionState, SCHEMA_VERSION};

    fn frames(seq: u64, ks: std::ops::Range<u64>, with_k: bool) -> String {
        let samples = ks
            .clone()
            .map(|k| FrameSample {
                k: with_k.then_some(k),
                t: Some(k as f64 * 1e-3),
                x: Some([0.1, -0.2, 1e-300, f64::MAX]),
                x_hat: None,
                y: None,
                r: None,
                u: Some(-1.0 / 3.0),
                ns: Some(1_000 + k),
                residual: None,
            })
            .collect();
        serde_json::to_string(&TelemetryMsg::Frames(FramesMsg {
            v: SCHEMA_VERSION,
            seq,
            session: "s1".into(),
            run: "r1".into(),
            t0: 0.0,
            k0: ks.start,
            ns: 5_000,
            samples,
        }))
        .expect("json")
    }

    #[test]
    fn the_lean_reader_sees_what_the_full_message_says() {
        let mut t = Tracker::default();
        let reply = serde_json::to_string(&ReplyMsg::Error {
            v: SCHEMA_VERSION,
            message: "not telemetry".into(),
        })
        .expect("json");
        t.text(reply.as_bytes(), 0);
        t.text(frames(0, 0..20, true).as_bytes(), 7_000);
        // Without `k`, the samples count on from `k0`.
        t.text(frames(1, 20..40, false).as_bytes(), 8_000);
        assert!(t.seen.complete(), "{:?}", t.seen);
        assert_eq!((t.seen.first_k, t.seen.last_k), (Some(0), Some(39)));
        assert_eq!((t.seen.msgs, t.seen.samples), (2, 40));
        assert_eq!(t.latencies, [2.0, 3.0], "receipt − ns, µs");
        // A hole is a gap; a drop notice is counted; the end is seen.
        t.text(frames(2, 41..45, true).as_bytes(), 9_000);
        assert_eq!(t.seen.gaps, 1);
        let dropped = TelemetryMsg::Dropped(DroppedMsg {
            v: SCHEMA_VERSION,
            seq: 3,
            count: 4,
        });
        t.text(serde_json::to_string(&dropped).expect("json").as_bytes(), 0);
        assert_eq!(t.seen.dropped, 4);
        assert!(!t.seen.complete());
        assert!(!t.seen.ended);
        let ended = TelemetryMsg::Event(EventMsg {
            v: SCHEMA_VERSION,
            seq: 4,
            session: "s1".into(),
            event: EventKind::RunEnded,
            run: Some("r1".into()),
            state: SessionState::Finished,
            reason: None,
            steps: Some(45),
            ns: 10_000,
        });
        t.text(serde_json::to_string(&ended).expect("json").as_bytes(), 0);
        assert!(t.seen.ended);
    }
}
