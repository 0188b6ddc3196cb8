//! The external controller in the loop: the real `pendulab control` client balances a
//! session over WebSocket and over zenoh (`…/observation`, `…/cmd/torque`); killed
//! mid-run, the session's fallback takes over. A client-side LQR inside the test (same
//! law as the CLI) also drives one through zenoh, and `pendulab watch --transport zenoh`
//! shows a running session.

use std::f64::consts::FRAC_PI_2;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

/// A `pendulab control` process, killed (SIGKILL) on drop.
struct Client(Option<Child>);

impl Client {
    /// `pendulab control ID --lqr --start`: connects, then starts the session itself.
    fn spawn(srv: &Server, id: &str) -> Client {
        Client::spawn_with(srv, id, &[])
    }

    /// The same with more arguments (`--transport zenoh …`).
    fn spawn_with(srv: &Server, id: &str, extra: &[&str]) -> Client {
        let child = srv
            .cli()
            .unwrap()
            .args(["control", id, "--lqr", "--start", "--server", &srv.base])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        Client(Some(child))
    }

    /// SIGKILL, and wait for the process to be gone.
    fn kill(&mut self) {
        if let Some(mut c) = self.0.take() {
            c.kill().unwrap();
            c.wait().unwrap();
        }
    }

    /// Waits (bounded) for a clean exit; returns what it printed.
    fn finish(&mut self, timeout: Duration) -> String {
        let mut c = self.0.take().unwrap();
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = c.try_wait().unwrap() {
                let mut out = String::new();
                if let Some(mut so) = c.stdout.take() {
                    std::io::Read::read_to_string(&mut so, &mut out).unwrap();
                }
                assert!(st.success(), "pendulab control failed: {st}; {out}");
                return out;
            }
            if Instant::now() > deadline {
                let _ = c.kill();
                let _ = c.wait();
                panic!("pendulab control did not exit within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The deadline the tests give the client inside the 1 ms period: generous, because
/// this machine's two cores are shared with debug servers and compilers (at 800 µs a slow
/// host hour made a zero-fallback run fall before its client was killed: round trip p50
/// 663 µs, 54 % fallbacks).
const DEADLINE_US: u32 = 900;

fn create_external(srv: &Server, fallback: &str, duration_s: f64) -> String {
    let body = json!({
        "controller": {"kind": "external", "fallback": fallback, "deadline_us": DEADLINE_US},
        "maneuver": {"duration_s": duration_s},
        "commands": {"zenoh": true},
    });
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn get(srv: &Server, path: &str) -> Value {
    let (st, v) = json_of(srv.get(path).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{path}: {v}");
    v
}

fn stats(srv: &Server, id: &str) -> Value {
    get(srv, &format!("/api/v1/sessions/{id}/stats"))
}

/// Waits for the run to end; returns the session document.
fn ended(srv: &Server, id: &str, timeout: Duration) -> Value {
    wait_for(timeout, || {
        let v = get(srv, &format!("/api/v1/sessions/{id}"));
        let st = v["state"].as_str().unwrap_or("");
        Ok(matches!(st, "finished" | "stopped" | "faulted").then_some(v))
    })
    .unwrap()
}

/// The recorded samples of the session's run, once its run is durable.
fn samples(srv: &Server, info: &Value) -> Vec<Value> {
    let run = info["run_id"].as_str().unwrap();
    wait_for(Duration::from_secs(10), || {
        let v = get(srv, &format!("/api/v1/runs/{run}"));
        Ok(v["summary"].is_object().then_some(()))
    })
    .unwrap();
    let v = get(srv, &format!("/api/v1/runs/{run}/samples?format=json"));
    v.as_array().unwrap().clone()
}

fn ext(v: &Value, field: &str) -> u64 {
    v["external"][field].as_u64().unwrap_or(0)
}

#[test]
fn the_cli_client_balances_an_external_session_over_websocket() {
    let _s = serial();
    let dir = TempDir::new("ext-ws").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create_external(&srv, "zero", 3.0);
    let mut client = Client::spawn(&srv, &id);
    let info = ended(&srv, &id, Duration::from_secs(60));
    let out = client.finish(Duration::from_secs(20));
    let st = stats(&srv, &id);
    eprintln!("external over WebSocket: {}\nclient: {out}", st["external"]);
    assert_eq!(info["state"], "finished", "{info}");
    let steps = st["steps"].as_u64().unwrap();
    assert_eq!(steps, 3000, "{st}");
    let (commands, fallbacks) = (ext(&st, "commands"), ext(&st, "fallbacks"));
    assert_eq!(commands + fallbacks, steps, "{st}");
    // Generous: debug builds on two cores shared with compilers see 4–21 % here, and a
    // slow host hour took the zenoh twin below to 70 %. The real check is that a zero
    // fallback would have let it fall: it finished upright. A client whose torques never
    // count is ~100 %.
    assert!(
        (fallbacks as f64) < 0.9 * steps as f64,
        "too many fallbacks: {st}"
    );
    let rtt = &st["external"]["rtt_us"];
    assert!(rtt["p50"].as_f64().unwrap() > 0.0, "{st}");
    let samples = samples(&srv, &info);
    assert_eq!(samples.len(), 3000);
    let worst = samples
        .iter()
        .map(|s| (s["x"][2].as_f64().unwrap() - FRAC_PI_2).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.2, "θ2 strayed {worst} rad from upright");
    // Not every torque was the server's: the client's ones are non-zero (zero fallback).
    assert!(samples.iter().filter(|s| s["u"] != 0.0).count() as u64 >= commands);
    // The metrics carry the same counters.
    let text = srv.get("/metrics").unwrap().text().unwrap();
    assert!(
        text.contains(&format!(
            "pendulab_external_fallbacks_total{{node=\"{}\",session=\"{id}\"}} {fallbacks}",
            get(&srv, "/healthz")["node"].as_str().unwrap()
        )),
        "{text}"
    );
}

/// Runs with the client killed after ~1 s of a `duration_s` run; returns (session at the
/// end, stats at the kill, stats at the end, samples).
fn kill_mid_run(fallback: &str, duration_s: f64) -> (Value, Value, Value, Vec<Value>) {
    let dir = TempDir::new(&format!("ext-kill-{fallback}")).unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create_external(&srv, fallback, duration_s);
    let mut client = Client::spawn(&srv, &id);
    wait_for(Duration::from_secs(60), || {
        let st = stats(&srv, &id);
        let state = get(&srv, &format!("/api/v1/sessions/{id}"))["state"].clone();
        assert!(
            state == "running" || state == "idle",
            "the run ended ({state}) before the client was killed: {st}"
        );
        Ok((ext(&st, "commands") > 1000).then_some(()))
    })
    .unwrap();
    client.kill();
    let at_kill = stats(&srv, &id);
    let info = ended(&srv, &id, Duration::from_secs(60));
    let end = stats(&srv, &id);
    eprintln!(
        "fallback {fallback}: at kill {}, at end {}, state {} ({})",
        at_kill["external"], end["external"], info["state"], info["reason"]
    );
    let samples = samples(&srv, &info);
    (info, at_kill, end, samples)
}

#[test]
fn killed_client_lqr_fallback_keeps_balancing() {
    let _s = serial();
    let (info, at_kill, end, samples) = kill_mid_run("lqr", 4.0);
    assert_eq!(info["state"], "finished", "{info}");
    // Once the client is gone no torque arrives: every later period is a fallback, one a
    // period (a torque or two may have been in flight at the kill).
    let commands_after = ext(&end, "commands") - ext(&at_kill, "commands");
    assert!(commands_after <= 3, "{at_kill} {end}");
    let steps_after = end["steps"].as_u64().unwrap() - at_kill["steps"].as_u64().unwrap();
    let fallbacks_after = ext(&end, "fallbacks") - ext(&at_kill, "fallbacks");
    assert!(steps_after > 1000, "{at_kill} {end}");
    assert!(fallbacks_after + 3 >= steps_after, "{at_kill} {end}");
    let worst = samples
        .iter()
        .map(|s| (s["x"][2].as_f64().unwrap() - FRAC_PI_2).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.2, "θ2 strayed {worst} rad from upright");
}

#[test]
fn killed_client_zero_fallback_falls_and_faults() {
    let _s = serial();
    let (info, at_kill, end, samples) = kill_mid_run("zero", 20.0);
    assert_eq!(info["state"], "faulted", "{info}");
    assert!(
        info["reason"].as_str().unwrap().contains("theta2"),
        "{info}"
    );
    // The client's torques are never exactly zero; the fallback's always are. The last
    // answered step is the last non-zero torque before the fault, and every period after
    // it is the fallback's: it took over at the very next period.
    let u: Vec<f64> = samples.iter().map(|s| s["u"].as_f64().unwrap()).collect();
    let last_answered = u.iter().rposition(|u| *u != 0.0).unwrap();
    assert!(u[last_answered + 1..].iter().all(|u| *u == 0.0));
    assert!(
        last_answered as u64 + 1 >= ext(&at_kill, "commands"),
        "{at_kill}"
    );
    let fallen = u.len() - 1 - last_answered;
    // From the kill on, the fallback counter rises by one a period (the stats are read
    // field by field, so allow a period or two of skew).
    let periods_after = samples.len() as i64 - at_kill["steps"].as_i64().unwrap();
    let fallbacks_after = (ext(&end, "fallbacks") - ext(&at_kill, "fallbacks")) as i64;
    assert!(
        (periods_after - fallbacks_after).abs() <= 3,
        "{periods_after} periods, {fallbacks_after} fallbacks: {at_kill} {end}"
    );
    assert!(fallen > 10, "it fell over {fallen} periods");
    assert!(u.len() < 20_000, "it must fall before the end");
}

/// Over zenoh the torques reach the loop and are applied; the fallback is `lqr` because
/// this client (a FIFO subscriber read by a thread of the debug test binary) is slower
/// than the CLI's callback one (p50 ≈ 0.6 ms measured, 20–30 % fallbacks), so a zero
/// fallback could let it fall: this checks the transport, not the margin (the CLI test
/// below checks the margin).
#[test]
fn a_client_side_lqr_drives_an_external_session_over_zenoh() {
    use ::zenoh::Wait as _;
    use pendulab_control::closed_loop::LoopCore;
    use pendulab_control::{equilibrium::u0, Model, Vec4};
    use pendulab_protocol::external::{ExternalMsg, TorqueCmd};
    use pendulab_protocol::{keys, ControllerSpec, LqgSpec, RunConfig};
    use pendulab_test_support::zenoh_peer::{self, endpoint, free_port};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    let _s = serial();
    let dir = TempDir::new("ext-zenoh").unwrap();
    let zep = endpoint(free_port().unwrap());
    let srv = Server::start_with(dir.path(), &["--node", "rig-x", "--zenoh-listen", &zep]).unwrap();
    let id = create_external(&srv, "lqr", 3.0);
    let info = get(&srv, &format!("/api/v1/sessions/{id}"));
    let mut cfg: RunConfig = serde_json::from_value(info["config"].clone()).unwrap();
    cfg.controller = ControllerSpec::Lqg(LqgSpec::default());
    let model = Model::new(&cfg.params);
    let mut schedule = LoopCore::new(&cfg).unwrap().schedule().unwrap().clone();

    let z = zenoh_peer::peer_to(&zep).unwrap();
    // Routing is up once the session's state queryable answers.
    wait_for(Duration::from_secs(20), || {
        let r = zenoh_peer::query(&z, &keys::state("rig-x", &id), Duration::from_secs(1))?;
        Ok((!r.is_empty()).then_some(()))
    })
    .unwrap();
    let sub = z
        .declare_subscriber(keys::observation("rig-x", &id))
        .wait()
        .unwrap();
    let publisher = z
        .declare_publisher(keys::cmd("rig-x", &id, keys::Cmd::Torque))
        .express(true)
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500)); // the subscription reaches the server
    let stop = Arc::new(AtomicBool::new(false));
    let client = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut answered = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(100)) else {
                    continue;
                };
                let text = sample.payload().try_to_string().unwrap().into_owned();
                let ExternalMsg::Observation(obs) = serde_json::from_str(&text).unwrap();
                let x = Vec4::from(obs.x_hat.unwrap());
                let c = schedule.command(obs.t, &x);
                let u = u0(&model, c.r[0]) - (c.k * (x - c.r))[(0, 0)];
                let cmd = serde_json::to_vec(&TorqueCmd { k: obs.k, u }).unwrap();
                publisher.put(cmd).wait().unwrap();
                answered += 1;
            }
            answered
        })
    };
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let info = ended(&srv, &id, Duration::from_secs(60));
    stop.store(true, Ordering::Relaxed);
    let answered = client.join().unwrap();
    let st = stats(&srv, &id);
    eprintln!(
        "external over zenoh: {} (client answered {answered})",
        st["external"]
    );
    assert_eq!(info["state"], "finished", "{info} {st}");
    let steps = st["steps"].as_u64().unwrap();
    let (commands, fallbacks) = (ext(&st, "commands"), ext(&st, "fallbacks"));
    assert_eq!(commands + fallbacks, steps, "{st}");
    assert!(
        answered > steps / 2,
        "the client saw {answered} observations: {st}"
    );
    assert!(commands > 0, "no zenoh torque was applied: {st}");
    let worst = samples(&srv, &info)
        .iter()
        .map(|s| (s["x"][2].as_f64().unwrap() - FRAC_PI_2).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.2, "θ2 strayed {worst} rad from upright");
}

/// `pendulab control --transport zenoh` (a zenoh client of the server's listen endpoint,
/// node name from `/healthz`) balances a session whose fallback is `zero`.
#[test]
fn the_cli_client_balances_an_external_session_over_zenoh() {
    let _s = serial();
    let dir = TempDir::new("ext-zenoh-cli").unwrap();
    let zep = pendulab_test_support::zenoh_peer::endpoint(
        pendulab_test_support::zenoh_peer::free_port().unwrap(),
    );
    let srv = Server::start_with(dir.path(), &["--node", "rig-z", "--zenoh-listen", &zep]).unwrap();
    // Fallback `hold` repeats the last torque in a late period: the pendulum still falls
    // without the client (see the control crate's fallback tests), but a zenoh round trip
    // that overruns the deadline now and then (debug build, p99 ~1.05 ms) costs one period
    // of a stale torque instead of a zero one.
    let id = create_external(&srv, "hold", 3.0);
    let mut client = Client::spawn_with(
        &srv,
        &id,
        &["--transport", "zenoh", "--zenoh-connect", &zep],
    );
    let info = ended(&srv, &id, Duration::from_secs(60));
    let out = client.finish(Duration::from_secs(20));
    let st = stats(&srv, &id);
    eprintln!(
        "external over zenoh (CLI): {}\nclient: {out}",
        st["external"]
    );
    assert_eq!(info["state"], "finished", "{info} {st}");
    let steps = st["steps"].as_u64().unwrap();
    assert_eq!(steps, 3000, "{st}");
    let (commands, fallbacks) = (ext(&st, "commands"), ext(&st, "fallbacks"));
    assert_eq!(commands + fallbacks, steps, "{st}");
    // The balance check is that a fallback-hold run finished upright: without the client's
    // torques it falls (the SIGKILL test shows it). The fallback share is a latency figure (debug build,
    // p50 round trip ~0.5-0.65 ms against the 800 µs deadline on this shared VM: measured
    // 10-37 %, and 70 % in one CI run on a slow host hour: p50 639 µs, 1,984 answers
    // stale); the bound only catches a client whose torques (nearly) never count.
    assert!(
        (fallbacks as f64) < 0.9 * steps as f64,
        "too many fallbacks: {st}"
    );
    assert!(out.contains("torques sent"), "{out}");
    let worst = samples(&srv, &info)
        .iter()
        .map(|s| (s["x"][2].as_f64().unwrap() - FRAC_PI_2).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.2, "θ2 strayed {worst} rad from upright");
}

/// `pendulab watch --transport zenoh --count N` prints N frames lines of a running session.
#[test]
fn watch_over_zenoh_prints_frames_of_a_running_session() {
    let _s = serial();
    let dir = TempDir::new("watch-zenoh").unwrap();
    let zep = pendulab_test_support::zenoh_peer::endpoint(
        pendulab_test_support::zenoh_peer::free_port().unwrap(),
    );
    let srv = Server::start_with(dir.path(), &["--node", "rig-w", "--zenoh-listen", &zep]).unwrap();
    let body = json!({"maneuver": {"duration_s": 30.0}});
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let child = srv
        .cli()
        .unwrap()
        .args(["watch", &id, "--server", &srv.base, "--transport", "zenoh"])
        .args(["--zenoh-connect", &zep, "--count", "5", "--batch-hz", "50"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut watch = Client(Some(child));
    let out = watch.finish(Duration::from_secs(30));
    let frames: Vec<&str> = out.lines().filter(|l| l.starts_with("seq ")).collect();
    assert_eq!(frames.len(), 5, "{out}");
    assert!(frames.iter().all(|l| l.contains("state running")), "{out}");
    // Frames of a running loop: the step numbers move on.
    let k = |l: &str| -> u64 { l.split_whitespace().nth(3).unwrap().parse().unwrap() };
    assert!(k(frames[4]) > k(frames[0]), "{out}");
    let (st, _) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/stop"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK);
}
