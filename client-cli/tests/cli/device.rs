//! `pendulab emulate-device` as a real process, driven by the lab's `DeviceLink`. Every
//! wait is bounded; the emulator is killed when a test ends, passing or not.

use std::path::Path;
use std::process::Command;
use std::thread;
use std::time::{Duration, Instant};

use pendulab_test_support::emulator::Emulator;

use pendulab_lab::device::{Calibration, DeviceLink, DeviceUrl, LinkOptions, LinkState};
use pendulab_protocol::device::{self, status, FaultCode, Message};

const WAIT: Duration = Duration::from_secs(10);

/// `pendulab emulate-device` with `args` (the transport first), from the shared harness;
/// bounded to 60 s even if the test's kill never runs.
fn emulator(args: &[&str]) -> Emulator {
    let mut args = args.to_vec();
    args.extend(["--duration-s", "60"]);
    Emulator::start_from(Path::new(env!("CARGO_BIN_EXE_pendulab")), &args).unwrap()
}

/// The URL the emulator printed, as the lab's link reads it.
fn url(emu: &Emulator) -> DeviceUrl {
    emu.url.parse().unwrap()
}

fn up(link: &DeviceLink) {
    assert!(
        link.wait_for(WAIT, |s| s.state == LinkState::Up).is_some(),
        "not up: {:?}",
        link.status()
    );
}

/// The latest measurement's status once it satisfies `pred` (bounded).
fn status_until(link: &DeviceLink, pred: impl Fn(u16) -> bool) -> u16 {
    let deadline = Instant::now() + WAIT;
    loop {
        if let Some(m) = link.latest() {
            if pred(m.measurement.status) {
                return m.measurement.status;
            }
        }
        assert!(
            Instant::now() < deadline,
            "status never matched: {:?}",
            link.latest()
        );
        thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn emulator_over_udp_says_hello_streams_at_1khz_and_its_watchdog_trips() {
    let emu = emulator(&["--udp", "127.0.0.1:0", "--watchdog-ms", "50"]);
    assert!(emu.url.starts_with("udp://127.0.0.1:"), "{}", emu.url);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    let hello = link.status().hello.unwrap();
    assert_eq!(hello.counts_per_rev, [4096, 4096]);
    assert_eq!(hello.max_rate_hz, 1000);
    // Held at the preset's initial state until enabled: θ1 = π/4, θ2 = π/2 (upright).
    status_until(&link, |_| true);
    let cal = Calibration::from_hello(&hello);
    let [t1, t2] = cal.angles_rad(link.latest().unwrap().measurement.counts);
    assert!((t1 - std::f64::consts::FRAC_PI_4).abs() < 0.01, "θ1 {t1}");
    assert!((t2 - std::f64::consts::FRAC_PI_2).abs() < 0.01, "θ2 {t2}");

    let before = link.stats().measurements_rx;
    let t0 = Instant::now();
    thread::sleep(Duration::from_secs(1));
    let n = link.stats().measurements_rx - before;
    let rate = n as f64 / t0.elapsed().as_secs_f64();
    eprintln!("emulator → host: {rate:.0} measurements/s");
    // ~1000 at 1 kHz; a stalled or unpaced emulator breaks this, the host's noise does not.
    assert!((200.0..1500.0).contains(&rate), "{rate} measurements/s");

    // Enabled and commanded: the device reports ENABLED.
    link.enable().unwrap();
    for k in 0..100 {
        link.send_command(k, 0.5);
        thread::sleep(Duration::from_millis(1));
    }
    let st = status_until(&link, |s| s & status::ENABLED != 0);
    assert_eq!(st & status::FAULT, 0);
    // The host goes silent: the watchdog zeroes torque and says why.
    let silent = Instant::now();
    let s = link
        .wait_for(WAIT, |s| s.fault.is_some())
        .expect("a fault after silence");
    assert_eq!(s.fault.unwrap().code, FaultCode::WATCHDOG);
    assert!(
        silent.elapsed() >= Duration::from_millis(40),
        "not before 50 ms"
    );
    let st = status_until(&link, |s| s & status::FAULT != 0);
    assert_eq!(st & status::ENABLED, 0, "torque is off in fault");

    // A fresh handshake recovers the board.
    link.request_hello().unwrap();
    assert!(link.wait_for(WAIT, |s| s.hellos >= 2).is_some());
    status_until(&link, |s| s == 0);
    link.enable().unwrap();
    link.send_command(1000, 0.1);
    status_until(&link, |s| s & status::ENABLED != 0);
    let stats = link.close();
    eprintln!(
        "host ⇄ emulator: heartbeat round trip {:?} µs, {} of {} measurements missed",
        stats.heartbeat_rtt_us, stats.measurements_missed, stats.measurements_rx
    );
    assert_eq!(stats.crc_errors + stats.decode_errors, 0, "{stats:?}");
}

#[test]
fn emulator_on_a_pty_prints_a_path_the_link_can_open() {
    let emu = emulator(&["--pty"]);
    assert!(emu.url.starts_with("serial:///dev/"), "{}", emu.url);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    let seq = |l: &DeviceLink| l.latest().map(|m| m.measurement.seq);
    let deadline = Instant::now() + WAIT;
    while seq(&link).is_none_or(|s| s < 50) {
        assert!(Instant::now() < deadline, "no stream over the pty");
        thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn emulator_fault_injection_shows_up_in_the_link_counters() {
    let emu = emulator(&[
        "--udp",
        "127.0.0.1:0",
        "--corrupt-pct",
        "10",
        "--drop-pct",
        "10",
        "--seed",
        "3",
    ]);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    thread::sleep(Duration::from_millis(500));
    let s = link.stats();
    // 10 % of ~500 frames corrupted, 10 % dropped: dozens each, never zero.
    assert!(s.crc_errors + s.decode_errors >= 5, "{s:?}");
    assert!(s.measurements_missed >= 10, "{s:?}");
}

#[test]
fn emulator_injected_fault_and_pulled_cable_reach_the_host() {
    let emu = emulator(&[
        "--udp",
        "127.0.0.1:0",
        "--fault-after-s",
        "0.3",
        "--fault-code",
        "overcurrent",
        "--stop-after-s",
        "1",
    ]);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    let s = link
        .wait_for(WAIT, |s| s.fault.is_some())
        .expect("the injected fault");
    assert_eq!(s.fault.unwrap().code, FaultCode::OVERCURRENT);
    let t0 = Instant::now();
    let s = link
        .wait_for(WAIT, |s| matches!(s.state, LinkState::Lost { .. }))
        .expect("the link is lost once the device stops");
    // The device stops at 1 s; the link notices after lost_after (200 ms).
    assert!(t0.elapsed() >= Duration::from_millis(300), "{s:?}");
}

#[test]
fn garbage_from_another_address_neither_steals_the_stream_nor_gets_an_answer() {
    let emu = emulator(&["--udp", "127.0.0.1:0"]);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    let addr = emu.url.strip_prefix("udp://").unwrap().to_string();
    let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    stranger
        .set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    // Frames that fail their checks: a HelloRequest with a flipped payload bit, a
    // truncated one, bytes that are not COBS.
    let (mut bad, n) = device::encode_array(&Message::HelloRequest);
    bad[2] ^= 0x10;
    for garbage in [&bad[..n], &bad[..n - 3], &[0x00, 0x09, 0x01, 0x00][..]] {
        stranger.send_to(garbage, &addr).unwrap();
    }
    let mut buf = [0u8; 128];
    assert!(
        stranger.recv(&mut buf).is_err(),
        "the emulator answered a sender with no valid frame"
    );
    // The host's stream went on throughout.
    let before = link.stats().measurements_rx;
    thread::sleep(Duration::from_millis(200));
    assert!(
        link.stats().measurements_rx > before + 50,
        "{:?}",
        link.stats()
    );
    assert_eq!(link.status().state, LinkState::Up);
    // One valid frame, and the stranger is the host now (UDP has no other notion of one).
    let (hb, n) = device::encode_array(&Message::Heartbeat(device::Heartbeat { seq: 9 }));
    stranger.send_to(&hb[..n], &addr).unwrap();
    // The short timeout above bounds a silence; an answer may take a loaded machine longer.
    stranger.set_read_timeout(Some(WAIT)).unwrap();
    let n = stranger.recv(&mut buf).expect("a valid frame is answered");
    assert!(device::decode(&buf[..n]).is_ok());
}

#[test]
fn an_unnamed_fault_code_reaches_the_host_as_code_n() {
    let emu = emulator(&[
        "--udp",
        "127.0.0.1:0",
        "--fault-after-s",
        "0.3",
        "--fault-code",
        "7",
    ]);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    let s = link
        .wait_for(WAIT, |s| s.fault.is_some())
        .expect("the injected fault");
    let code = s.fault.unwrap().code;
    assert_eq!(code, FaultCode(7));
    assert_eq!(code.to_string(), "code 7");
}

#[test]
fn a_lost_fault_frame_is_repeated_while_the_device_stays_in_fault() {
    let emu = emulator(&[
        "--udp",
        "127.0.0.1:0",
        "--fault-after-s",
        "0.3",
        "--fault-code",
        "limit",
        "--lose-fault-frame",
    ]);
    let link = DeviceLink::open(&url(&emu), LinkOptions::default()).unwrap();
    up(&link);
    status_until(&link, |s| s & status::FAULT != 0);
    let seen = Instant::now();
    // The host sends no Enable, so only a repeat can carry the code.
    let s = link
        .wait_for(WAIT, |s| s.fault.is_some())
        .expect("the repeat brings the code");
    assert_eq!(s.fault.unwrap().code, FaultCode::LIMIT);
    // Within one repeat interval of the status (100 ms), plus a loaded host's delays.
    assert!(
        seen.elapsed() < Duration::from_secs(2),
        "{:?}",
        seen.elapsed()
    );
}

#[test]
fn emulator_without_a_transport_is_a_usage_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_pendulab"))
        .args(["emulate-device", "--preset", "table1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--udp ADDR") && err.contains("--pty"), "{err}");
}
