//! `pendulab emulate-device`: a pendulum rig that speaks the device protocol
//! (`protocol/DEVICE.md`) over UDP or a pseudo-terminal, so the hardware path is tested
//! without hardware.
//!
//! The decisions (state machine, watchdog, plant, quantization, injected faults) live in
//! [`engine`], which never touches a socket or a clock. This module is the thin I/O layer:
//! a receiver thread blocks on the transport and hands bytes over a channel, and the
//! pacing thread steps the engine on an absolute deadline grid of its period (1/ts, the
//! rate its `Hello` announces; sleep to just before the deadline, then spin), never
//! catching up missed periods (hardware does not). Over UDP the engine decides whether a
//! datagram came from a host (it held a valid frame); the port only remembers the address
//! to answer.
//!
//! Unlike a rig, the emulated pendulum is held at the maneuver's initial state until the
//! first `Enable`, and a `HelloRequest` puts it back there: each session starts where its
//! maneuver does.

pub mod args;
pub mod engine;

use std::io::{self, Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::Context;
use pendulab_protocol::device::{FaultCode, HOST_TIMEOUT_MS, WATCHDOG_TIMEOUT_MS};

use crate::emulate::args::EmulateArgs;
use crate::offline::args::ConfigArgs;
use crate::offline::config::{self, Overrides};
use crate::CliError;
use engine::{Engine, EngineConfig, FaultInjection};

/// The pacer sleeps until this long before a deadline, then spins.
const SPIN: Duration = Duration::from_micros(200);
/// The receiver's blocking read wakes this often to see whether to stop.
const RECV_WAKE: Duration = Duration::from_millis(50);

/// Seconds → µs for a flag, refusing what is not a finite non-negative number.
fn micros(flag: &str, value: f64, scale: f64) -> Result<u64, CliError> {
    if value.is_finite() && value >= 0.0 {
        Ok((value * scale).round() as u64)
    } else {
        Err(CliError::usage(format!(
            "{flag} must be a finite number >= 0, got {value}"
        )))
    }
}

fn pct(flag: &str, value: f64) -> Result<f64, CliError> {
    if (0.0..=100.0).contains(&value) {
        Ok(value)
    } else {
        Err(CliError::usage(format!(
            "{flag} must be a percentage in 0-100, got {value}"
        )))
    }
}

/// The run configuration (physics) and the engine configuration from the flags; every
/// rule is checked here, before anything is opened.
pub fn configure(
    args: &EmulateArgs,
) -> Result<(pendulab_protocol::RunConfig, EngineConfig), CliError> {
    let run = config::build(
        &ConfigArgs {
            preset: args.preset.clone(),
            controller: None,
            set: args.set.clone(),
        },
        Overrides::default(),
    )?;
    if args.udp.is_none() && !args.pty {
        return Err(CliError::usage(
            "emulate-device needs a transport: --udp ADDR (e.g. 127.0.0.1:9000) or --pty",
        ));
    }
    if args.counts_per_rev == 0 {
        return Err(CliError::usage("--counts-per-rev must be > 0"));
    }
    let torque_limit_nm = args.torque_limit.or(run.loop_.u_max).unwrap_or(5.0);
    if !(torque_limit_nm.is_finite() && torque_limit_nm > 0.0) {
        return Err(CliError::usage(format!(
            "--torque-limit must be a finite number > 0, got {torque_limit_nm}"
        )));
    }
    if !(args.noise_std.is_finite() && args.noise_std >= 0.0) {
        return Err(CliError::usage(format!(
            "--noise-std must be a finite number >= 0 (rad), got {}",
            args.noise_std
        )));
    }
    if !WATCHDOG_TIMEOUT_MS.contains(&args.watchdog_ms) {
        return Err(CliError::usage(format!(
            "--watchdog-ms must be within {}..={} (DEVICE.md), got {}",
            WATCHDOG_TIMEOUT_MS.start(),
            WATCHDOG_TIMEOUT_MS.end(),
            args.watchdog_ms
        )));
    }
    // The device measures at max_rate_hz, a whole number of Hz in a u16 (DEVICE.md,
    // "The measurement period"): a period that is not 1/N s would make its Hello lie.
    let rate_hz = 1.0 / run.loop_.ts;
    if !(rate_hz.round() >= 1.0
        && rate_hz.round() <= f64::from(u16::MAX)
        && (rate_hz - rate_hz.round()).abs() <= 1e-6 * rate_hz)
    {
        return Err(CliError::usage(format!(
            "ts = {} s: the emulated device measures at a whole number of Hz up to {} \
             (ts = 1/N s), not {rate_hz} Hz",
            run.loop_.ts,
            u16::MAX
        )));
    }
    let Some(fault_code) = FaultCode::parse(&args.fault_code) else {
        return Err(CliError::usage(format!(
            "--fault-code '{}': expected watchdog, overcurrent, limit, internal or a \
             number 1..=65535",
            args.fault_code
        )));
    };
    let opt_s = |flag: &str, v: Option<f64>| v.map(|s| micros(flag, s, 1e6)).transpose();
    let faults = FaultInjection {
        drop_pct: pct("--drop-pct", args.drop_pct)?,
        corrupt_pct: pct("--corrupt-pct", args.corrupt_pct)?,
        delay_us: micros("--delay-ms", args.delay_ms, 1e3)?,
        jitter_us: micros("--jitter-ms", args.jitter_ms, 1e3)?,
        stop_after_us: opt_s("--stop-after-s", args.stop_after_s)?,
        fault_after_us: opt_s("--fault-after-s", args.fault_after_s)?,
        fault_code,
        lose_fault_frame: args.lose_fault_frame,
    };
    opt_s("--duration-s", args.duration_s)?;
    let cfg = EngineConfig {
        counts_per_rev: [args.counts_per_rev; 2],
        torque_limit_nm,
        noise_std_rad: args.noise_std,
        watchdog_us: u64::from(args.watchdog_ms) * 1000,
        host_timeout_us: u64::from(HOST_TIMEOUT_MS) * 1000,
        device_id: args.device_id,
        seed: args.seed,
        faults,
    };
    Ok((run, cfg))
}

/// The emulator's transport: where bytes come from and go to.
enum Port {
    Udp {
        socket: UdpSocket,
        /// The host's latest address (answers go there).
        peer: Option<SocketAddr>,
    },
    Pty {
        master: serialport::TTYPort,
        /// Held open so the master never sees a hang-up between two host sessions.
        _slave: serialport::TTYPort,
        /// Bytes have arrived before (the first ones are a new host).
        heard: bool,
    },
}

/// Bytes the receiver read, with the UDP sender's address.
type Input = (Vec<u8>, Option<SocketAddr>);

/// Runs the emulator until `--duration-s` (or forever), printing the transport's address
/// first and a summary on stderr at the end.
pub fn run(args: &EmulateArgs, out: &mut impl Write) -> Result<(), CliError> {
    let (run_cfg, cfg) = configure(args)?;
    let duration = args.duration_s.map(Duration::from_secs_f64);
    let mut port = match args.udp {
        Some(addr) => {
            let socket = UdpSocket::bind(addr).with_context(|| format!("binding UDP {addr}"))?;
            let local = socket.local_addr().context("reading the bound address")?;
            writeln!(out, "udp: {local}").context("writing stdout")?;
            Port::Udp { socket, peer: None }
        }
        None => {
            let (master, slave) = serialport::TTYPort::pair().context("opening a pty pair")?;
            let path = serialport::SerialPort::name(&slave).context("the pty has no path")?;
            writeln!(out, "pty: {path}").context("writing stdout")?;
            Port::Pty {
                master,
                _slave: slave,
                heard: false,
            }
        }
    };
    // The caller (a test, a script) reads the address before talking to us.
    out.flush().context("flushing stdout")?;

    let stop = Arc::new(AtomicBool::new(false));
    let pacer = thread::current();
    let (tx, rx) = mpsc::channel::<Input>();
    let receiver = spawn_receiver(&port, stop.clone(), pacer, tx)?;
    let mut engine = Engine::new(&run_cfg, cfg);
    let result = pace(&mut engine, &mut port, &rx, duration);
    stop.store(true, Ordering::Release);
    // The receiver wakes within RECV_WAKE and sees the flag.
    let _ = receiver.join();
    let (stats, misses, elapsed) = result?;
    let secs = elapsed.as_secs_f64().max(1e-9);
    eprintln!(
        "emulate-device: {} steps in {:.2} s ({:.0} Hz), {} late periods skipped, \
         frames rx {} tx {} ({:.0}/s), {} dropped, {} corrupted, {} watchdog trips",
        stats.steps,
        secs,
        stats.steps as f64 / secs,
        misses,
        stats.frames_rx,
        stats.frames_tx,
        stats.frames_tx as f64 / secs,
        stats.dropped,
        stats.corrupted,
        stats.watchdog_trips
    );
    Ok(())
}

/// A thread that blocks on the transport and hands every read to the pacer.
fn spawn_receiver(
    port: &Port,
    stop: Arc<AtomicBool>,
    pacer: thread::Thread,
    tx: mpsc::Sender<Input>,
) -> Result<thread::JoinHandle<()>, CliError> {
    enum Rx {
        Udp(UdpSocket),
        Pty(serialport::TTYPort),
    }
    let mut rx = match port {
        Port::Udp { socket, .. } => {
            let s = socket.try_clone().context("cloning the socket")?;
            s.set_read_timeout(Some(RECV_WAKE))
                .context("setting the read timeout")?;
            Rx::Udp(s)
        }
        Port::Pty { master, .. } => {
            let mut m = master.try_clone_native().context("cloning the pty")?;
            serialport::SerialPort::set_timeout(&mut m, RECV_WAKE)
                .context("setting the pty timeout")?;
            Rx::Pty(m)
        }
    };
    let handle = thread::Builder::new()
        .name("emulator-rx".into())
        .spawn(move || {
            let mut buf = [0u8; 2048];
            while !stop.load(Ordering::Acquire) {
                let got = match &mut rx {
                    Rx::Udp(s) => s.recv_from(&mut buf).map(|(n, a)| (n, Some(a))),
                    Rx::Pty(m) => m.read(&mut buf).map(|n| (n, None)),
                };
                match got {
                    Ok((n, from)) if n > 0 => {
                        if tx.send((buf[..n].to_vec(), from)).is_err() {
                            return;
                        }
                        pacer.unpark();
                    }
                    Ok(_) => {}
                    Err(e) if is_timeout(&e) => {}
                    // ICMP errors from an earlier send to a host that left, or a pty
                    // between hosts: wait and read again.
                    Err(_) => thread::sleep(Duration::from_millis(1)),
                }
            }
        })
        .context("spawning the receiver")?;
    Ok(handle)
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

/// The pacing loop: inputs as they come, a step on every deadline, frames when due.
/// Returns the engine's counters, the skipped (late) periods and the time run.
fn pace(
    engine: &mut Engine,
    port: &mut Port,
    rx: &mpsc::Receiver<Input>,
    duration: Option<Duration>,
) -> Result<(engine::EngineStats, u64, Duration), CliError> {
    let period = Duration::from_micros(engine.period_us());
    let start = Instant::now();
    let us = |t: Instant| t.saturating_duration_since(start).as_micros() as u64;
    let mut deadline = start;
    let mut misses = 0u64;
    loop {
        let now = Instant::now();
        if duration.is_some_and(|d| now.duration_since(start) >= d) {
            return Ok((engine.stats(), misses, now.duration_since(start)));
        }
        while let Ok((bytes, from)) = rx.try_recv() {
            let new_host = port.is_new_sender(from);
            if engine.on_input(us(Instant::now()), &bytes, new_host) {
                port.answer(from);
            }
        }
        let now = Instant::now();
        if now >= deadline {
            engine.step(us(deadline));
            deadline += period;
            if now >= deadline {
                // More than a period late: skip the missed deadlines (a rig's time is
                // the wall's, it never steps twice to catch up).
                let behind = now.duration_since(deadline).as_micros() / period.as_micros();
                misses += behind as u64 + 1;
                deadline += period * (behind as u32 + 1);
            }
        }
        let now_us = us(Instant::now());
        while let Some((frame, n)) = engine.poll_output(now_us) {
            port.send(&frame[..n]);
        }
        let wake = engine
            .next_due_us()
            .map(|d| start + Duration::from_micros(d))
            .map_or(deadline, |t| t.min(deadline));
        let left = wake.saturating_duration_since(Instant::now());
        if left > SPIN {
            // Woken early by the receiver when bytes arrive.
            thread::park_timeout(left - SPIN);
        } else {
            std::hint::spin_loop();
        }
    }
}

impl Port {
    /// Whether bytes from `from` come from someone other than the host answered now.
    fn is_new_sender(&self, from: Option<SocketAddr>) -> bool {
        match self {
            Port::Udp { peer, .. } => from.is_some() && *peer != from,
            Port::Pty { heard, .. } => !heard,
        }
    }

    /// Answers `from` from now on: its bytes held a valid frame.
    fn answer(&mut self, from: Option<SocketAddr>) {
        match self {
            Port::Udp { peer, .. } => {
                if from.is_some() {
                    *peer = from;
                }
            }
            Port::Pty { heard, .. } => *heard = true,
        }
    }

    /// Sends one frame; a failed send is a lost frame, as on a real wire.
    fn send(&mut self, frame: &[u8]) {
        match self {
            Port::Udp {
                socket,
                peer: Some(peer),
            } => {
                let _ = socket.send_to(frame, *peer);
            }
            Port::Udp { peer: None, .. } => {}
            Port::Pty { master, .. } => {
                let _ = master.write_all(frame);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use clap::Parser;

    /// `emulate-device`'s flags alone, parsed as the command line parses them.
    #[derive(Parser)]
    struct EmulateDevice {
        #[command(flatten)]
        args: EmulateArgs,
    }

    fn args(extra: &[&str]) -> EmulateArgs {
        EmulateDevice::try_parse_from(["emulate-device"].iter().chain(extra))
            .unwrap()
            .args
    }

    #[test]
    fn flags_become_the_engine_configuration() {
        let (run, cfg) = configure(&args(&[
            "--udp",
            "127.0.0.1:0",
            "--preset",
            "figure6",
            "--set",
            "m2=0.25",
            "--counts-per-rev",
            "1024",
            "--watchdog-ms",
            "20",
            "--delay-ms",
            "1.5",
            "--stop-after-s",
            "2",
            "--fault-code",
            "limit",
        ]))
        .unwrap();
        assert_eq!(run.params.l1, 0.2);
        assert_eq!(run.params.m2, 0.25);
        assert_eq!(cfg.counts_per_rev, [1024, 1024]);
        assert_eq!(cfg.watchdog_us, 20_000);
        assert_eq!(cfg.faults.delay_us, 1500);
        assert_eq!(cfg.faults.stop_after_us, Some(2_000_000));
        assert_eq!(cfg.faults.fault_code, FaultCode::LIMIT);
        assert!(!cfg.faults.lose_fault_frame);
        assert_eq!(cfg.torque_limit_nm, 5.0);
        assert_eq!(cfg.watchdog_us, 20_000);
        assert_eq!(cfg.host_timeout_us, 1_000_000);
    }

    #[test]
    fn the_watchdog_defaults_to_50_ms_within_the_range_devices_must_keep() {
        let (_, cfg) = configure(&args(&["--pty"])).unwrap();
        assert_eq!(cfg.watchdog_us, 50_000);
        for ms in ["20", "250"] {
            let (_, cfg) = configure(&args(&["--pty", "--watchdog-ms", ms])).unwrap();
            assert_eq!(cfg.watchdog_us, ms.parse::<u64>().unwrap() * 1000);
        }
        for ms in ["19", "251", "0"] {
            let e = configure(&args(&["--pty", "--watchdog-ms", ms])).unwrap_err();
            assert!(e.to_string().contains("within 20..=250"), "{ms}: {e}");
        }
    }

    #[test]
    fn the_measurement_rate_is_a_whole_number_of_hz_the_hello_can_carry() {
        for (ts, hz) in [("0.001", 1000), ("0.002", 500), ("0.0005", 2000)] {
            let (run, cfg) = configure(&args(&["--pty", "--set", &format!("ts={ts}")])).unwrap();
            let e = engine::Engine::new(&run, cfg);
            assert_eq!(e.hello().max_rate_hz, hz, "ts {ts}");
            assert_eq!(e.period_us() * u64::from(hz), 1_000_000, "ts {ts}");
        }
        // 3333.3 Hz has no Hello; 100 kHz does not fit in its u16.
        for ts in ["0.0003", "0.00001"] {
            let e = configure(&args(&["--pty", "--set", &format!("ts={ts}")])).unwrap_err();
            assert!(e.to_string().contains("whole number of Hz"), "{ts}: {e}");
        }
    }

    #[test]
    fn an_unnamed_fault_code_is_injected_by_number() {
        let (_, cfg) =
            configure(&args(&["--pty", "--fault-code", "7", "--lose-fault-frame"])).unwrap();
        assert_eq!(cfg.faults.fault_code, FaultCode(7));
        assert_eq!(cfg.faults.fault_code.to_string(), "code 7");
        assert!(cfg.faults.lose_fault_frame);
        for bad in ["0", "65536", "code"] {
            let e = configure(&args(&["--pty", "--fault-code", bad])).unwrap_err();
            assert!(e.to_string().contains("--fault-code"), "{bad}: {e}");
        }
    }

    #[test]
    fn bad_flags_are_usage_errors_naming_the_flag() {
        for (extra, needle) in [
            (vec![], "needs a transport"),
            (
                vec!["--pty", "--drop-pct", "120"],
                "--drop-pct must be a percentage",
            ),
            (
                vec!["--pty", "--counts-per-rev", "0"],
                "--counts-per-rev must be > 0",
            ),
            (vec!["--pty", "--torque-limit=-1"], "--torque-limit must be"),
            (
                vec!["--pty", "--fault-code", "melted"],
                "--fault-code 'melted'",
            ),
            (vec!["--pty", "--jitter-ms=-2"], "--jitter-ms must be"),
            (
                vec!["--pty", "--preset", "table9"],
                "unknown preset 'table9'",
            ),
        ] {
            let e = configure(&args(&extra)).unwrap_err();
            assert_eq!(e.exit_code(), 2, "{extra:?}");
            assert!(e.to_string().contains(needle), "{extra:?}: {e}");
        }
    }
}
