//! `pendulab control SESSION --lqr`: an external controller in the loop, over the network.
//!
//! The example client of the `external` controller kind. It fetches the session's
//! configuration over REST, designs the same gain schedule the server would (an LQR of
//! the given ρ, η along the maneuver's path), connects to the session's WebSocket stream
//! with `observations=true`, and answers each period's observation with the torque of
//! the paper's control law on the server's estimate:
//!
//! ```text
//! u_k = u0(r1_k) − K_k (x̂_k − r_k)        (eq. 24, with K and r from the client's schedule)
//! ```
//!
//! sent as `{"type":"torque","k":k,"u":u_k}` before the session's deadline. It runs until
//! the session's run ends (or the socket closes) and prints how many periods it answered.
//!
//! With `--transport zenoh` it joins the server's zenoh session as a client instead,
//! subscribes to `pendulab/<node>/sessions/<id>/observation` and answers each with a put
//! of `{"k":k,"u":u_k}` on `…/cmd/torque`, from zenoh's callback (no thread hop); the run's
//! end comes from `…/events`.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context};
use pendulab_control::closed_loop::LoopCore;
use pendulab_control::equilibrium::u0;
use pendulab_control::{Model, Vec4};
use pendulab_protocol::external::{ExternalMsg, ObservationMsg};
use pendulab_protocol::session::SessionInfo;
use pendulab_protocol::telemetry::{EventKind, TelemetryMsg};
use pendulab_protocol::{ControllerSpec, LqgSpec, RunConfig, SessionState};
use tungstenite::Message;

use crate::remote::args::ServerArgs;
use crate::remote::args::{ControlArgs, Transport};
use crate::remote::client::Remote;
use crate::CliError;

/// How long the client waits for the server to say anything before it gives up.
const SILENCE: Duration = Duration::from_secs(10);
/// Timings kept for the final report (an hour at 1 kHz is 3.6 M; keep the first 10 min).
const MAX_TIMINGS: usize = 600_000;

/// The client-side control law: the server's schedule design, evaluated locally.
pub struct ClientLqr {
    model: Model,
    schedule: pendulab_control::schedule::Schedule,
}

impl ClientLqr {
    /// The schedule of `cfg` with its controller replaced by an LQR of weights ρ, η.
    pub fn new(cfg: &RunConfig, rho: f64, eta: f64) -> Result<Self, CliError> {
        let mut c = cfg.clone();
        c.controller = ControllerSpec::Lqg(LqgSpec {
            rho,
            eta,
            ..LqgSpec::default()
        });
        let core = LoopCore::new(&c)?;
        // An LQG design always has a schedule; only a swing-up has none.
        let schedule = core
            .schedule()
            .cloned()
            .ok_or_else(|| anyhow::anyhow!("the LQG design built no gain schedule"))?;
        Ok(Self {
            model: Model::new(&c.params),
            schedule,
        })
    }

    /// u = u0(r1) − K(x̂ − r) at time t.
    pub fn torque(&mut self, t: f64, x_hat: &[f64; 4]) -> f64 {
        let x = Vec4::from(*x_hat);
        let c = self.schedule.command(t, &x);
        u0(&self.model, c.r[0]) - (c.k * (x - c.r))[(0, 0)]
    }
}

/// What a run of the client did.
#[derive(Debug, Default, Clone)]
pub struct ControlReport {
    /// Observations received.
    pub observations: u64,
    /// Torques sent.
    pub torques: u64,
    /// Observations whose step was not the next one after the previous (gaps).
    pub gaps: u64,
    /// Server publish → received here (µs, one machine's clock only: loopback), sorted.
    pub one_way_us: Vec<f64>,
    /// Received → torque written to the socket (µs), sorted.
    pub answer_us: Vec<f64>,
}

/// The q-quantile of sorted values (0 when empty).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn weights(cfg: &RunConfig, a: &ControlArgs) -> (f64, f64) {
    let (rho, eta) = match &cfg.controller {
        ControllerSpec::External(s) => (s.rho, s.eta),
        ControllerSpec::Lqr(s) => (s.rho, s.eta),
        ControllerSpec::Lqg(s) => (s.rho, s.eta),
        _ => (LqgSpec::default().rho, LqgSpec::default().eta),
    };
    (a.rho.unwrap_or(rho), a.eta.unwrap_or(eta))
}

/// Runs `pendulab control`.
pub fn run(a: &ControlArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    if !a.lqr {
        return Err(CliError::usage(
            "choose the client's control law: --lqr (the only one so far)",
        ));
    }
    if a.transport == Transport::Zenoh {
        // Endpoints and file checked before anything reaches the server.
        crate::remote::zlink::config(&a.zenoh)?;
    }
    let remote = Remote::new(server)?;
    let info: SessionInfo = remote
        .get(&format!("/api/v1/sessions/{}", a.session))?
        .parse("session")?;
    let ControllerSpec::External(spec) = &info.config.controller else {
        return Err(CliError::usage(format!(
            "session {} runs the {} controller, not external",
            a.session,
            info.config.controller.kind()
        )));
    };
    if !spec.send_estimate {
        return Err(CliError::usage(
            "the session does not send its estimate x̂ (send_estimate: false); this client needs it",
        ));
    }
    let (rho, eta) = weights(&info.config, a);
    let mut law = ClientLqr::new(&info.config, rho, eta)?;
    let mut report = match a.transport {
        Transport::Ws => serve_ws(&remote, &a.session, &mut law, a.start)?,
        Transport::Zenoh => serve_zenoh(a, &remote, law)?,
    };
    report.one_way_us.sort_by(f64::total_cmp);
    report.answer_us.sort_by(f64::total_cmp);
    writeln!(
        out,
        "pendulab control: {} observations, {} torques sent, {} gaps (ρ = {rho}, η = {eta}); \
         server → client p50 {:.0} µs p99 {:.0} µs; answer p50 {:.0} µs p99 {:.0} µs",
        report.observations,
        report.torques,
        report.gaps,
        quantile(&report.one_way_us, 0.5),
        quantile(&report.one_way_us, 0.99),
        quantile(&report.answer_us, 0.5),
        quantile(&report.answer_us, 0.99),
    )
    .context("stdout")?;
    Ok(())
}

/// Connects to the stream and answers observations until the run ends.
fn serve_ws(
    remote: &Remote,
    session: &str,
    law: &mut ClientLqr,
    start: bool,
) -> Result<ControlReport, CliError> {
    let mut ws = remote.websocket(
        &format!(
            "/api/v1/sessions/{session}/stream?observations=true&batch_hz=1&decimation=1000&fields=k"
        ),
        SILENCE,
    )?;
    if start {
        remote.post_empty(&format!("/api/v1/sessions/{session}/start"))?;
    }
    let mut report = ControlReport::default();
    let mut last_k: Option<u64> = None;
    let mut heard = Instant::now();
    loop {
        let msg = match ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                return Ok(report)
            }
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                bail_silent(heard)?;
                continue;
            }
            Err(e) => return Err(anyhow!("WebSocket: {e}").into()),
        };
        heard = Instant::now();
        let received_ns = unix_ns();
        let Message::Text(text) = msg else {
            continue;
        };
        let text = text.as_str();
        if text.starts_with(r#"{"type":"observation""#) {
            let Ok(ExternalMsg::Observation(mut obs)) = serde_json::from_str::<ExternalMsg>(text)
            else {
                continue;
            };
            // Behind (a stall here or on the way)? Answer only the newest observation:
            // the server ignores torques for any other step anyway.
            let mut ended = false;
            while let Some(newer) = newest_waiting(&mut ws, &mut ended)? {
                report.observations += 1;
                obs = newer;
            }
            report.observations += 1;
            if last_k.is_some_and(|k| obs.k != k + 1) {
                report.gaps += 1;
            }
            last_k = Some(obs.k);
            let u = answer(law, &obs)?;
            let reply = format!(r#"{{"type":"torque","k":{},"u":{u:e}}}"#, obs.k);
            ws.send(Message::text(reply))
                .map_err(|e| anyhow!("sending the torque: {e}"))?;
            report.torques += 1;
            if ended {
                let _ = ws.close(None);
                return Ok(report);
            }
            if report.one_way_us.len() < MAX_TIMINGS {
                report
                    .one_way_us
                    .push(received_ns.saturating_sub(obs.server_ns) as f64 / 1e3);
                report.answer_us.push(heard.elapsed().as_secs_f64() * 1e6);
            }
        } else if run_ended(text) && report.observations > 0 {
            let _ = ws.close(None);
            return Ok(report);
        }
    }
}

/// What the zenoh callbacks tell the main thread.
enum Heard {
    /// An observation was answered (or could not be: `Some(why)`).
    Observation(Option<String>),
    /// An event said the run (or the session) ended.
    Ended,
}

/// The zenoh answering side: the law and the report, used by the observation callback.
struct ZenohAnswerer {
    law: ClientLqr,
    report: ControlReport,
    last_k: Option<u64>,
}

/// Answers observations on `…/observation` with puts on `…/cmd/torque` until the run
/// ends. The torque is computed and put in zenoh's callback itself: no queue and no
/// thread hop on the round trip.
fn serve_zenoh(
    a: &ControlArgs,
    remote: &Remote,
    law: ClientLqr,
) -> Result<ControlReport, CliError> {
    use std::sync::mpsc::{sync_channel, RecvTimeoutError};
    use std::sync::{Arc, Mutex};

    use pendulab_protocol::keys::{self, Cmd};
    use zenoh::bytes::Encoding;
    use zenoh::qos::{CongestionControl, Priority};
    use zenoh::Wait as _;

    let id = a.session.as_str();
    let node = crate::remote::zlink::node(&a.zenoh, remote)?;
    let z = crate::remote::zlink::open(&a.zenoh)?;
    let zerr = |what: &'static str| move |e: zenoh::Error| anyhow!("zenoh: {what}: {e}");
    let publisher = z
        .declare_publisher(keys::cmd(&node, id, Cmd::Torque))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(zerr("declaring the torque publisher"))?;
    let answerer = Arc::new(Mutex::new(ZenohAnswerer {
        law,
        report: ControlReport::default(),
        last_k: None,
    }));
    // Bounded, never blocks a callback: a full queue only loses a heartbeat.
    let (tx, heard) = sync_channel::<Heard>(256);
    let obs_sub = {
        let answerer = answerer.clone();
        let tx = tx.clone();
        z.declare_subscriber(keys::observation(&node, id))
            .callback(move |sample| {
                let received = Instant::now();
                let received_ns = unix_ns();
                let bytes = sample.payload().to_bytes();
                let Ok(ExternalMsg::Observation(obs)) =
                    serde_json::from_slice::<ExternalMsg>(&bytes)
                else {
                    return;
                };
                let Ok(mut st) = answerer.lock() else { return };
                let u = match answer(&mut st.law, &obs) {
                    Ok(u) => u,
                    Err(e) => {
                        let _ = tx.try_send(Heard::Observation(Some(e.to_string())));
                        return;
                    }
                };
                let reply = format!(r#"{{"k":{},"u":{u:e}}}"#, obs.k);
                let sent = publisher.put(reply).wait().is_ok();
                let r = &mut st.report;
                r.observations += 1;
                if sent {
                    r.torques += 1;
                }
                if r.one_way_us.len() < MAX_TIMINGS {
                    r.one_way_us
                        .push(received_ns.saturating_sub(obs.server_ns) as f64 / 1e3);
                    r.answer_us.push(received.elapsed().as_secs_f64() * 1e6);
                }
                if st.last_k.is_some_and(|k| obs.k != k + 1) {
                    st.report.gaps += 1;
                }
                st.last_k = Some(obs.k);
                let _ = tx.try_send(Heard::Observation(None));
            })
            .wait()
            .map_err(zerr("subscribing to the observations"))?
    };
    let events_sub = z
        .declare_subscriber(keys::events(&node, id))
        .callback(move |sample| {
            let text = sample.payload().try_to_string().map(|t| t.into_owned());
            if text.is_ok_and(|t| run_ended(&t)) {
                let _ = tx.try_send(Heard::Ended);
            }
        })
        .wait()
        .map_err(zerr("subscribing to the events"))?;
    crate::remote::zlink::wait_ready(&z, &node, id)?;
    if a.start {
        remote.post_empty(&format!("/api/v1/sessions/{id}/start"))?;
    }
    let outcome: Result<(), CliError> = loop {
        match heard.recv_timeout(SILENCE) {
            Ok(Heard::Observation(None)) => {}
            Ok(Heard::Observation(Some(why))) => break Err(anyhow!(why).into()),
            Ok(Heard::Ended) => {
                let answered = answerer.lock().map(|s| s.report.observations).unwrap_or(0);
                if answered > 0 {
                    break Ok(());
                }
            }
            Err(RecvTimeoutError::Timeout) => {
                break Err(anyhow!("the server sent nothing on zenoh for {SILENCE:?}").into())
            }
            Err(RecvTimeoutError::Disconnected) => break Ok(()),
        }
    };
    let _ = obs_sub.undeclare().wait();
    let _ = events_sub.undeclare().wait();
    let _ = z.close().wait();
    outcome?;
    let report = answerer
        .lock()
        .map(|s| s.report.clone())
        .map_err(|_| anyhow!("the zenoh callback panicked"))?;
    Ok(report)
}

/// An observation already waiting in the socket, without blocking (other messages that
/// are waiting are skipped; `ended` is set if one says the run ended).
fn newest_waiting(
    ws: &mut tungstenite::WebSocket<crate::remote::tls::Conn>,
    ended: &mut bool,
) -> Result<Option<ObservationMsg>, CliError> {
    ws.get_mut()
        .set_nonblocking(true)
        .context("non-blocking read")?;
    let mut newest = None;
    let result = loop {
        match ws.read() {
            Ok(Message::Text(t)) if t.as_str().starts_with(r#"{"type":"observation""#) => {
                if let Ok(ExternalMsg::Observation(o)) = serde_json::from_str(t.as_str()) {
                    newest = Some(o);
                    break Ok(());
                }
            }
            Ok(Message::Text(t)) => *ended |= run_ended(t.as_str()),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => {
                break Ok(())
            }
            Err(e) => break Err(anyhow!("WebSocket: {e}")),
        }
    };
    ws.get_mut()
        .set_nonblocking(false)
        .context("blocking read")?;
    result?;
    Ok(newest)
}

/// Whether a stream message says the run (or the session) ended.
fn run_ended(text: &str) -> bool {
    let Ok(TelemetryMsg::Event(ev)) = serde_json::from_str::<TelemetryMsg>(text) else {
        return false;
    };
    matches!(ev.event, EventKind::RunEnded | EventKind::SessionClosed)
        || (ev.state.is_terminal() && ev.state != SessionState::Idle)
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

fn bail_silent(heard: Instant) -> Result<(), CliError> {
    if heard.elapsed() >= SILENCE {
        return Err(anyhow!("the server sent nothing for {SILENCE:?}").into());
    }
    Ok(())
}

fn answer(law: &mut ClientLqr, obs: &ObservationMsg) -> Result<f64, CliError> {
    let Some(x_hat) = obs.x_hat else {
        return Err(anyhow!("observation {} has no x_hat", obs.k).into());
    };
    Ok(law.torque(obs.t, &x_hat))
}
