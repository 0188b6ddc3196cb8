//! `rig_rtt`: the round trip server → emulator → server over UDP and over a pty, through
//! the lab's own [`DeviceLink`] (its reader and writer threads, the seqlock hand-offs) and
//! the real `pendulab emulate-device` process.
//!
//! Three figures per transport, each p50 / p99 / max:
//! - **echo**: a `Heartbeat` out, its echo back (the link's own RTT measurement: writer
//!   thread → transport → emulator's receive and pacing threads → transport → reader
//!   thread). The emulator answers a heartbeat as soon as its pacer sees it.
//! - **measurement → command → measurement**, in the loop's cadence: when measurement s
//!   arrives, wait `d` µs (a control law that takes `d`), hand command k to the link; the
//!   device's next measurement s+1 says whether that command arrived within its period
//!   (`STALE` clear) or not. `STALE` says that *a* command arrived, not which, so only
//!   every other measurement is answered (the torque is held in between). For several `d`: the share in time, and the host's reaction
//!   (measurement decoded by the reader thread → command handed to the writer). The largest
//!   `d` that keeps ~100 % in time is what a 1 ms period leaves for the control law; 1 ms
//!   less that is the command's trip (writer thread → transport → device).
//!
//! Run: `cargo run -p pendulab-lab --example rig_rtt -- [--emulator PATH] [--periods N]
//! [udp] [pty]`. The emulator defaults to `pendulab` beside this example's own binary
//! (`target/<profile>/pendulab`: build it first with `cargo build -p pendulab-cli`).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use pendulab_lab::device::{DeviceLink, DeviceUrl, LinkOptions, LinkState};
use pendulab_protocol::device::{status, WATCHDOG_TIMEOUT_MS};

/// Control-law times between a measurement and its command (µs).
const PAUSES_US: [u64; 7] = [0, 250, 500, 700, 800, 900, 950];

fn main() -> anyhow::Result<()> {
    let mut emulator = None;
    let mut periods = 2000usize;
    let mut transports = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--emulator" => emulator = Some(PathBuf::from(args.next().context("--emulator PATH")?)),
            "--periods" => periods = args.next().context("--periods N")?.parse()?,
            "udp" | "pty" => transports.push(a),
            other => bail!("unknown argument {other}"),
        }
    }
    if transports.is_empty() {
        transports = vec!["udp".into(), "pty".into()];
    }
    let emulator = match emulator {
        Some(p) => p,
        None => std::env::current_exe()?
            .parent()
            .and_then(|examples| examples.parent())
            .map(|profile| profile.join("pendulab"))
            .context("no default emulator path")?,
    };
    println!(
        "# rig_rtt: {periods} periods per point, Ts = 1 ms, emulator {}",
        emulator.display()
    );
    for t in transports {
        let (mut child, url) = spawn(&emulator, &t)?;
        let result = measure(&url, periods);
        let _ = child.kill();
        let _ = child.wait();
        result.with_context(|| format!("{t} ({url})"))?;
    }
    Ok(())
}

/// Starts the emulator on `transport` and reads the URL it prints.
fn spawn(emulator: &PathBuf, transport: &str) -> anyhow::Result<(Child, String)> {
    let flags: &[&str] = match transport {
        "udp" => &["--udp", "127.0.0.1:0"],
        _ => &["--pty"],
    };
    // The longest watchdog DEVICE.md allows: this measures latency, and a stall of a loaded
    // host must not end the measurement with a tripped rig.
    let watchdog_ms = WATCHDOG_TIMEOUT_MS.end().to_string();
    let mut child = Command::new(emulator)
        .arg("emulate-device")
        .args(flags)
        .args(["--watchdog-ms", &watchdog_ms])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", emulator.display()))?;
    let stdout = child.stdout.take().context("no stdout")?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    let url = if let Some(a) = line.trim().strip_prefix("udp: ") {
        format!("udp://{a}")
    } else if let Some(p) = line.trim().strip_prefix("pty: ") {
        format!("serial://{p}?baud=921600")
    } else {
        let _ = child.kill();
        bail!("unexpected first line from the emulator: {line:?}");
    };
    Ok((child, url))
}

/// p50, p99, max of `v` (µs), sorted in place.
fn quantiles(v: &mut [f64]) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99), v[v.len() - 1])
}

fn measure(url: &str, periods: usize) -> anyhow::Result<()> {
    let parsed: DeviceUrl = url.parse()?;
    let link = DeviceLink::open(&parsed, LinkOptions::default())?;
    if link
        .wait_for(Duration::from_secs(3), |s| s.state == LinkState::Up)
        .is_none()
    {
        bail!("the link did not come up");
    }
    // Echo: the link sends a heartbeat every 10 ms while no session commands; each one's
    // echo has arrived (~100 µs) long before the next is sent, so sample on each send.
    let mut echo = Vec::new();
    let mut beats = link.stats().heartbeats_tx;
    let until = Instant::now() + Duration::from_secs(4);
    while Instant::now() < until {
        std::thread::sleep(Duration::from_micros(500));
        let s = link.stats();
        if s.heartbeats_tx != beats {
            beats = s.heartbeats_tx;
            if let Some(rtt) = s.heartbeat_rtt_us {
                echo.push(rtt as f64);
            }
        }
    }
    let (e50, e99, emax) = quantiles(&mut echo);
    println!(
        "{url}: echo (heartbeat → echo, {} samples): p50 {e50:.0} µs, p99 {e99:.0} µs, max {emax:.0} µs",
        echo.len()
    );

    let hellos = link.status().hellos;
    link.request_hello()?;
    link.wait_for(Duration::from_secs(1), |s| s.hellos > hellos)
        .context("no Hello")?;
    link.enable()?;
    let enabled_at = Instant::now();
    let mut k = 0u64;
    // Wait for an enabled measurement, feeding the watchdog meanwhile.
    loop {
        if let Some(m) = link.latest() {
            if m.received > enabled_at && m.measurement.status & status::ENABLED != 0 {
                break;
            }
        }
        if enabled_at.elapsed() > Duration::from_secs(1) {
            bail!("no enabled measurement");
        }
        link.send_command(k, 0.0);
        k += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    for pause_us in PAUSES_US {
        let pause = Duration::from_micros(pause_us);
        // Host reaction: the reader decoded measurement s, the loop handed command k.
        let mut reaction = Vec::with_capacity(periods);
        let (mut in_time, mut late, mut unseen) = (0usize, 0usize, 0usize);
        let mut last = link.latest().map(|m| m.measurement.seq);
        // The seq of the measurement the latest command answered.
        let mut answered: Option<u32> = None;
        let deadline = Instant::now() + Duration::from_secs(periods as u64 / 200 + 10);
        // A point that cannot gather its periods in time (a host this loaded that few
        // measurements are seen) reports what it has, saying so, and the next goes on.
        let mut cut_short = false;
        while in_time + late + unseen < periods {
            if Instant::now() > deadline {
                cut_short = true;
                break;
            }
            let Some(m) = link.latest() else { continue };
            let seq = m.measurement.seq;
            if Some(seq) == last {
                std::hint::spin_loop();
                continue;
            }
            last = Some(seq);
            if m.measurement.status & status::FAULT != 0 {
                bail!("the device faulted (pause {pause_us} µs)");
            }
            // Measurement s+1 tells whether the command for s arrived within the period
            // (not STALE); a later one cannot tell (the slot keeps only the newest).
            match answered.take() {
                Some(s) if seq == s.wrapping_add(1) => {
                    if m.measurement.status & status::STALE == 0 {
                        in_time += 1;
                    } else {
                        late += 1;
                    }
                }
                Some(_) => unseen += 1,
                None => {}
            }
            // `STALE` says whether *a* command arrived in the period, not which: answer
            // every other measurement only, so that s+1's flag belongs to s's command.
            if seq % 2 == 1 {
                continue;
            }
            // The control law's time, then the command.
            let t = Instant::now();
            while t.elapsed() < pause {
                std::hint::spin_loop();
            }
            link.send_command(k, 0.0);
            k += 1;
            reaction.push(
                Instant::now()
                    .saturating_duration_since(m.received)
                    .as_secs_f64()
                    * 1e6,
            );
            answered = Some(seq);
        }
        let (r50, r99, rmax) = quantiles(&mut reaction);
        let judged = (in_time + late).max(1);
        println!(
            "{url}: law {pause_us:>3} µs: measurement decoded → command handed p50 {r50:.0} µs, p99 {r99:.0} µs, max {rmax:.0} µs; commands in the device's next period {:.2} % ({late} late of {judged}; {unseen} not judged: a measurement passed unseen)",
            in_time as f64 * 100.0 / judged as f64
        );
        if cut_short {
            println!(
                "{url}: law {pause_us:>3} µs: cut short at its deadline with {} of {periods} periods",
                in_time + late + unseen
            );
        }
    }
    link.disable()?;
    let stats = link.close();
    println!(
        "{url}: link: {} measurements, {} missed, {} commands, {} CRC errors",
        stats.measurements_rx, stats.measurements_missed, stats.commands_tx, stats.crc_errors
    );
    Ok(())
}
