//! The link against a tiny in-test device, over real loopback UDP and a pty pair. Every
//! wait is bounded.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use pendulab_protocol::device::{
    encode_array, status, Fault, FaultCode, FrameDecoder, Hello, Measurement, Message,
    FAULT_REPEAT_MS,
};

use super::*;

const WAIT: Duration = Duration::from_secs(3);

const HELLO: Hello = Hello {
    firmware_version: 0x0001_0203,
    device_id: 0xDEC0_0001,
    counts_per_rev: [4096, 2048],
    torque_limit_nm: 1.5,
    max_rate_hz: 1000,
};

/// The device end of a transport.
enum End {
    Udp(UdpSocket, Option<SocketAddr>),
    Pty(serialport::TTYPort),
}

impl End {
    fn recv(&mut self, buf: &mut [u8]) -> usize {
        match self {
            End::Udp(s, peer) => match s.recv_from(buf) {
                Ok((n, from)) => {
                    *peer = Some(from);
                    n
                }
                Err(_) => 0,
            },
            End::Pty(p) => p.read(buf).unwrap_or(0),
        }
    }

    fn send(&mut self, bytes: &[u8]) {
        match self {
            End::Udp(s, Some(peer)) => {
                let _ = s.send_to(bytes, *peer);
            }
            End::Udp(_, None) => {}
            End::Pty(p) => {
                let _ = p.write_all(bytes);
            }
        }
    }
}

#[derive(Default)]
struct DevState {
    received: Vec<(Instant, Message)>,
    /// When each `Fault` frame went out.
    faults_sent: Vec<Instant>,
    /// A fault to enter at the next period.
    trip: Option<Trip>,
    /// Act as a board that just powered up: disabled, seq from 0, no fault.
    restart: bool,
}

/// How the test device enters a fault.
#[derive(Clone, Copy)]
struct Trip {
    code: FaultCode,
    /// The `Fault` frame at entry goes out (false: lost on the way).
    announce: bool,
    /// `Fault` again every FAULT_REPEAT_MS while in fault, as DEVICE.md 1.1 asks (false:
    /// a 1.0 device).
    repeat: bool,
}

struct DevShared {
    state: Mutex<DevState>,
    changed: Condvar,
    stop: AtomicBool,
    /// Stop answering and streaming (a cable pulled).
    silent: AtomicBool,
    /// Flip a bit of the next measurement frame.
    corrupt_next: AtomicBool,
}

/// A device that answers HelloRequest and Heartbeat, follows Enable, Disable and faults as
/// DEVICE.md's state machine does (status bits, `Fault` answers), streams a measurement
/// every ms with counts [seq, -seq], and records everything it receives.
struct TestDevice {
    shared: Arc<DevShared>,
    thread: Option<JoinHandle<()>>,
}

impl TestDevice {
    fn start(mut end: End) -> TestDevice {
        let shared = Arc::new(DevShared {
            state: Mutex::default(),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
            silent: AtomicBool::new(false),
            corrupt_next: AtomicBool::new(false),
        });
        let s = shared.clone();
        let thread = thread::spawn(move || {
            let mut decoder = FrameDecoder::new();
            let mut buf = [0u8; 512];
            let mut seq = 0u32;
            let mut enabled = false;
            // The fault code, whether it repeats, and when it was last sent.
            let mut fault: Option<(FaultCode, bool, Instant)> = None;
            let start = Instant::now();
            let mut next = start;
            let send_fault = |end: &mut End, code: FaultCode| {
                let (f, n) = encode_array(&Message::Fault(Fault { code }));
                end.send(&f[..n]);
                s.state.lock().unwrap().faults_sent.push(Instant::now());
            };
            // Bounded: no test runs a device for longer than this.
            while !s.stop.load(Ordering::Acquire) && start.elapsed() < Duration::from_secs(30) {
                let n = end.recv(&mut buf);
                let silent = s.silent.load(Ordering::Acquire);
                let msgs: Vec<Message> = decoder.feed(&buf[..n]).filter_map(Result::ok).collect();
                for msg in msgs {
                    if silent {
                        continue;
                    }
                    match msg {
                        Message::HelloRequest => {
                            (enabled, fault) = (false, None);
                            let (f, n) = encode_array(&Message::Hello(HELLO));
                            end.send(&f[..n]);
                        }
                        Message::Heartbeat(h) => {
                            let (f, n) = encode_array(&Message::Heartbeat(h));
                            end.send(&f[..n]);
                        }
                        Message::Enable => match &mut fault {
                            Some((code, _, at)) => {
                                *at = Instant::now();
                                send_fault(&mut end, *code);
                            }
                            None => enabled = true,
                        },
                        Message::Disable => (enabled, fault) = (false, None),
                        _ => {}
                    }
                    s.state.lock().unwrap().received.push((Instant::now(), msg));
                    s.changed.notify_all();
                }
                if Instant::now() >= next && !silent {
                    next += Duration::from_millis(1);
                    let (trip, restart) = {
                        let mut st = s.state.lock().unwrap();
                        (st.trip.take(), std::mem::take(&mut st.restart))
                    };
                    if restart {
                        (enabled, fault, seq) = (false, None, 0);
                    }
                    if let Some(t) = trip {
                        enabled = false;
                        fault = Some((t.code, t.repeat, Instant::now()));
                        if t.announce {
                            send_fault(&mut end, t.code);
                        }
                    }
                    if let Some((code, true, at)) = &mut fault {
                        if at.elapsed() >= Duration::from_millis(u64::from(FAULT_REPEAT_MS)) {
                            *at = Instant::now();
                            send_fault(&mut end, *code);
                        }
                    }
                    let status = match (enabled, fault.is_some()) {
                        (_, true) => status::FAULT,
                        (true, false) => status::ENABLED,
                        (false, false) => 0,
                    };
                    let m = Message::Measurement(Measurement {
                        seq,
                        device_time_us: start.elapsed().as_micros() as u64,
                        counts: [seq as i32, -(seq as i32)],
                        status,
                    });
                    seq += 1;
                    let (mut f, n) = encode_array(&m);
                    if s.corrupt_next.swap(false, Ordering::AcqRel) {
                        f[2] ^= 0x10; // the version byte: a payload bit, so a CRC error
                    }
                    end.send(&f[..n]);
                }
            }
        });
        TestDevice {
            shared,
            thread: Some(thread),
        }
    }

    /// Waits until a received message satisfies `pred`; returns it.
    fn wait_for(&self, mut pred: impl FnMut(&Message) -> bool) -> Option<Message> {
        let guard = self.shared.state.lock().unwrap();
        let (guard, _) = self
            .shared
            .changed
            .wait_timeout_while(guard, WAIT, |st| !st.received.iter().any(|(_, m)| pred(m)))
            .unwrap();
        guard.received.iter().map(|(_, m)| *m).find(|m| pred(m))
    }

    fn count_since(&self, since: Instant, mut pred: impl FnMut(&Message) -> bool) -> usize {
        let st = self.shared.state.lock().unwrap();
        st.received
            .iter()
            .filter(|(t, m)| *t >= since && pred(m))
            .count()
    }

    fn clear(&self) {
        self.shared.state.lock().unwrap().received.clear();
    }

    /// Faults at the next period.
    fn trip(&self, trip: Trip) {
        self.shared.state.lock().unwrap().trip = Some(trip);
    }

    /// When `msg` first arrived, if it has.
    fn received_at(&self, msg: Message) -> Option<Instant> {
        let st = self.shared.state.lock().unwrap();
        st.received.iter().find(|(_, m)| *m == msg).map(|(t, _)| *t)
    }

    /// Every received message, in order.
    fn received(&self) -> Vec<Message> {
        let st = self.shared.state.lock().unwrap();
        st.received.iter().map(|(_, m)| *m).collect()
    }

    fn faults_sent(&self) -> Vec<Instant> {
        self.shared.state.lock().unwrap().faults_sent.clone()
    }
}

impl Drop for TestDevice {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn udp_device() -> (TestDevice, DeviceUrl) {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_micros(200)))
        .unwrap();
    let port = socket.local_addr().unwrap().port();
    let url = format!("udp://127.0.0.1:{port}").parse().unwrap();
    (TestDevice::start(End::Udp(socket, None)), url)
}

fn up(link: &DeviceLink) -> LinkStatus {
    link.wait_for(WAIT, |s| s.state == LinkState::Up)
        .unwrap_or_else(|| panic!("link not up: {:?}", link.status()))
}

/// Waits (bounded) for a measurement with seq > `after`.
fn measurement_after(link: &DeviceLink, after: Option<u32>) -> StampedMeasurement {
    let deadline = Instant::now() + WAIT;
    loop {
        if let Some(m) = link.latest() {
            if after.is_none_or(|a| m.measurement.seq > a) {
                return m;
            }
        }
        assert!(Instant::now() < deadline, "no measurement after {after:?}");
        thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn udp_link_handshakes_streams_commands_and_disables_on_close() {
    let (dev, url) = udp_device();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    let status = up(&link);
    assert_eq!(status.hello, Some(HELLO));
    assert_eq!(status.hellos, 1);
    let m = measurement_after(&link, None);
    // The seqlock hands over whole measurements: counts are [seq, -seq].
    assert_eq!(
        m.measurement.counts,
        [m.measurement.seq as i32, -(m.measurement.seq as i32)]
    );
    assert!(m.received.elapsed() < WAIT);
    let later = measurement_after(&link, Some(m.measurement.seq + 20));
    assert!(later.received > m.received);
    assert!(link.last_seen_age().unwrap() < Duration::from_secs(1));

    link.send_command(42, 0.25);
    let Some(Message::Command(c)) = dev.wait_for(|m| matches!(m, Message::Command(_))) else {
        panic!("no command reached the device")
    };
    assert_eq!((c.k, c.torque_nm, c.seq), (42, 0.25, 0));
    // The newest command wins: a burst leaves the last one as the latest sent.
    for k in 100..200 {
        link.send_command(k, k as f32 / 1000.0);
    }
    let last = dev.wait_for(|m| matches!(m, Message::Command(c) if c.k == 199));
    assert!(last.is_some(), "the newest command is always sent");

    link.enable().unwrap();
    assert!(dev.wait_for(|m| *m == Message::Enable).is_some());
    dev.trip(Trip {
        code: FaultCode::WATCHDOG,
        announce: true,
        repeat: true,
    });
    let status = link
        .wait_for(WAIT, |s| s.fault.is_some())
        .expect("the fault is reported");
    assert_eq!(status.fault.unwrap().code, FaultCode::WATCHDOG);

    let stats = link.stats();
    assert!(
        stats.frames_rx > 20 && stats.measurements_rx > 20,
        "{stats:?}"
    );
    assert!(stats.commands_tx >= 2, "{stats:?}");
    let t0 = Instant::now();
    let stats = link.close();
    assert!(
        t0.elapsed() < Duration::from_secs(1),
        "close joins promptly"
    );
    assert!(stats.frames_tx >= 3);
    assert!(
        dev.wait_for(|m| *m == Message::Disable).is_some(),
        "close sends Disable"
    );
}

#[test]
fn heartbeats_feed_the_watchdog_until_commands_take_over() {
    let (dev, url) = udp_device();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    up(&link);
    let t0 = Instant::now();
    thread::sleep(Duration::from_millis(300));
    let idle = dev.count_since(t0, |m| matches!(m, Message::Heartbeat(_)));
    // Every 10 ms: ~30 in 300 ms; a stopped heartbeat or one per loop turn breaks this.
    assert!((8..=80).contains(&idle), "{idle} heartbeats in 300 ms");
    assert!(
        link.stats().heartbeat_rtt_us.is_some(),
        "echoes give a round trip"
    );

    link.enable().unwrap();
    link.send_command(1, 0.1);
    assert!(dev
        .wait_for(|m| matches!(m, Message::Command(c) if c.k == 1))
        .is_some());
    let t1 = Instant::now();
    thread::sleep(Duration::from_millis(150));
    let commanding = dev.count_since(t1, |m| matches!(m, Message::Heartbeat(_)));
    assert_eq!(
        commanding, 0,
        "no heartbeat may keep a stalled loop's torque alive"
    );

    link.disable().unwrap();
    assert!(dev.wait_for(|m| *m == Message::Disable).is_some());
    let t2 = Instant::now();
    thread::sleep(Duration::from_millis(100));
    assert!(dev.count_since(t2, |m| matches!(m, Message::Heartbeat(_))) >= 3);
}

#[test]
fn control_messages_do_not_postpone_the_watchdog_feed() {
    let (dev, url) = udp_device();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    up(&link);
    // A control message every 4 ms for 300 ms: none of them feeds the device's watchdog,
    // so the heartbeats keep their 10 ms interval through them.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(300) {
        link.request_hello().unwrap();
        thread::sleep(Duration::from_millis(4));
    }
    let beats = dev.count_since(t0, |m| matches!(m, Message::Heartbeat(_)));
    // ~30; one per control message (75) would be a heartbeat per wake-up instead.
    assert!(
        (8..=45).contains(&beats),
        "{beats} heartbeats in 300 ms of control messages"
    );
}

#[test]
fn silence_marks_the_link_lost_and_frames_bring_it_back() {
    let (dev, url) = udp_device();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    up(&link);
    dev.shared.silent.store(true, Ordering::Release);
    let t0 = Instant::now();
    let lost = link
        .wait_for(WAIT, |s| matches!(s.state, LinkState::Lost { .. }))
        .expect("lost");
    assert!(
        t0.elapsed() >= Duration::from_millis(150),
        "not before lost_after"
    );
    let LinkState::Lost { why } = lost.state else {
        unreachable!()
    };
    assert!(why.contains("200 ms"), "{why}");
    dev.shared.silent.store(false, Ordering::Release);
    up(&link);
    assert_eq!(link.status().hellos, 1, "coming back needs no new hello");
}

#[test]
fn corrupted_frames_are_counted_and_the_stream_goes_on() {
    let (dev, url) = udp_device();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    up(&link);
    let before = measurement_after(&link, None).measurement.seq;
    dev.shared.corrupt_next.store(true, Ordering::Release);
    measurement_after(&link, Some(before + 50));
    let stats = link.stats();
    assert_eq!(stats.crc_errors, 1, "{stats:?}");
    assert!(
        stats.measurements_missed >= 1,
        "the corrupted one is missing: {stats:?}"
    );
}

#[test]
fn serial_link_over_a_pty_pair() {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let path = serialport::SerialPort::name(&slave).unwrap();
    let mut master = master;
    serialport::SerialPort::set_timeout(&mut master, Duration::from_micros(500)).unwrap();
    let dev = TestDevice::start(End::Pty(master));
    let url: DeviceUrl = format!("serial://{path}?baud=921600").parse().unwrap();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    assert_eq!(up(&link).hello, Some(HELLO));
    let m = measurement_after(&link, None);
    measurement_after(&link, Some(m.measurement.seq + 10));
    link.send_command(7, -0.5);
    assert!(dev
        .wait_for(|m| matches!(m, Message::Command(c) if c.k == 7 && c.torque_nm == -0.5))
        .is_some());
    dev.clear();
    drop(link);
    assert!(
        dev.wait_for(|m| *m == Message::Disable).is_some(),
        "drop sends Disable"
    );
    // The slave end stays open until here, so the master never sees a hang-up mid-test.
    drop(slave);
}

#[test]
fn opening_a_missing_serial_port_names_the_url() {
    let url: DeviceUrl = "serial:///dev/pendulab-no-such-port".parse().unwrap();
    let e = DeviceLink::open(&url, LinkOptions::default()).unwrap_err();
    assert!(matches!(e, DeviceError::Serial { .. }), "{e:?}");
    assert!(e.to_string().contains("/dev/pendulab-no-such-port"), "{e}");
}

#[test]
fn a_device_that_is_not_there_leaves_the_link_connecting() {
    // A bound socket that never answers.
    let quiet = UdpSocket::bind("127.0.0.1:0").unwrap();
    let url: DeviceUrl = format!("udp://{}", quiet.local_addr().unwrap())
        .parse()
        .unwrap();
    let link = DeviceLink::open(&url, LinkOptions::default()).unwrap();
    assert!(link
        .wait_for(Duration::from_millis(300), |s| s.state
            != LinkState::Connecting)
        .is_none());
    assert_eq!(link.latest(), None);
    assert_eq!(link.last_seen_age(), None);
    // It keeps asking: the first request and retries every 100 ms.
    let mut buf = [0u8; 64];
    quiet
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let n = quiet.recv(&mut buf).unwrap();
    assert_eq!(
        pendulab_protocol::device::decode(&buf[..n]),
        Ok(Message::HelloRequest)
    );
    assert_eq!(link.close().frames_rx, 0);
}

mod device_plant {
    use super::*;
    use crate::device::{DevicePlant, DevicePlantOptions, FAULT_CODE_WAIT};
    use crate::run::{EndReason, FaultKind};
    use pendulab_control::plant::{Plant, PlantError};
    use std::f64::consts::TAU;
    use std::sync::atomic::AtomicU64;

    /// A plant over an enabled device, as `Devices::prepare` leaves it.
    fn plant(link: &Arc<DeviceLink>, options: DevicePlantOptions) -> DevicePlant {
        let hello = up(link).hello.unwrap();
        link.enable().unwrap();
        let deadline = Instant::now() + WAIT;
        let first = loop {
            let m = measurement_after(link, None);
            if m.measurement.status & status::ENABLED != 0 {
                break m;
            }
            assert!(Instant::now() < deadline, "never enabled");
            thread::sleep(Duration::from_millis(1));
        };
        DevicePlant::new(
            link.clone(),
            Calibration::from_hello(&hello),
            options,
            first,
            Arc::new(AtomicU64::new(0)),
        )
    }

    #[test]
    fn measures_calibrated_angles_commands_carry_k_and_disarm_disables() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let mut p = plant(&link, DevicePlantOptions::default());
        let m = p.measure().unwrap();
        assert_eq!(m.x_true, None, "a rig has no true state");
        let seq = link.latest().unwrap().measurement.seq;
        // Counts [seq, -seq]: θ1 = 2π·seq/4096, θ2 = θ1 − 2π·seq/2048 (relative joint).
        let t1 = TAU * f64::from(seq) / 4096.0;
        let t2 = t1 - TAU * f64::from(seq) / 2048.0;
        // The measurement may have moved on by one between the two reads.
        assert!((m.y[0] - t1).abs() <= TAU / 4096.0 + 1e-12, "{m:?} vs {t1}");
        assert!(
            (m.y[1] - t2).abs() <= 3.0 * TAU / 4096.0 + 1e-12,
            "{m:?} vs {t2}"
        );
        for _ in 0..3 {
            p.apply(0.25).unwrap();
            thread::sleep(Duration::from_millis(2));
        }
        let last = dev
            .wait_for(|m| matches!(m, Message::Command(c) if c.k == 2))
            .expect("the third command, k = 2");
        let Message::Command(c) = last else {
            unreachable!()
        };
        assert_eq!(c.torque_nm, 0.25);
        p.disarm().unwrap();
        assert!(dev.wait_for(|m| *m == Message::Disable).is_some());
    }

    #[test]
    fn a_silent_device_is_a_lost_link_within_the_max_age() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let mut p = plant(&link, DevicePlantOptions::default());
        p.measure().unwrap();
        dev.shared.silent.store(true, Ordering::Release);
        let t0 = Instant::now();
        let e = loop {
            match p.measure() {
                Ok(_) => {}
                Err(e) => break e,
            }
            assert!(t0.elapsed() < WAIT, "never faulted");
            thread::sleep(Duration::from_millis(1));
        };
        assert!(matches!(e, PlantError::Link(_)), "{e}");
        assert!(e.to_string().contains("no frame for"), "{e}");
        // 20 ms of age plus the scheduling noise of a shared host.
        assert!(
            t0.elapsed() < Duration::from_millis(500),
            "{:?}",
            t0.elapsed()
        );
    }

    /// Measures until the plant refuses; the run's reason then, as the API shows it.
    fn run_until_refused(p: &mut DevicePlant) -> String {
        let t0 = Instant::now();
        loop {
            match p.measure() {
                Ok(_) => p.apply(0.1).unwrap(),
                Err(e) => {
                    assert!(matches!(e, PlantError::Refused(_)), "{e}");
                    return EndReason::Fault(FaultKind::from(e)).text().unwrap();
                }
            }
            assert!(t0.elapsed() < WAIT, "never refused");
            thread::sleep(Duration::from_millis(1));
        }
    }

    const DEVICE_MD: &str = include_str!("../../../protocol/DEVICE.md");

    #[test]
    fn a_fault_only_in_the_status_ends_the_run_at_once_and_its_code_comes_later() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let mut p = plant(&link, DevicePlantOptions::default());
        // The Fault frame at entry is lost; the status says FAULT from the next period.
        dev.trip(Trip {
            code: FaultCode::OVERCURRENT,
            announce: false,
            repeat: true,
        });
        let reason = run_until_refused(&mut p);
        let ended = Instant::now();
        assert_eq!(reason, "device fault: code not received");
        assert!(
            DEVICE_MD.contains(&format!("`{reason}`")),
            "DEVICE.md names it"
        );
        // The loop's end: zero torque, Disable. The Disable waits for the repeat, which
        // brings the code; then it goes.
        p.apply(0.0).unwrap();
        p.disarm().unwrap();
        let st = link
            .wait_for(WAIT, |s| s.fault.is_some())
            .expect("the repeated Fault brings the code");
        assert_eq!(st.fault.unwrap().code, FaultCode::OVERCURRENT);
        assert!(st.fault_at.is_some());
        assert!(dev.wait_for(|m| *m == Message::Disable).is_some());
        let disabled = dev.received_at(Message::Disable).unwrap();
        let repeat = dev.faults_sent()[0];
        assert!(disabled > repeat, "the Disable went after the code");
        assert!(
            disabled < ended + FAULT_CODE_WAIT + Duration::from_millis(500),
            "{:?} after the end",
            disabled - ended
        );
        drop(p);
        // Another Disable after the code is known goes at once.
        dev.clear();
        link.disable().unwrap();
        assert!(dev.wait_for(|m| *m == Message::Disable).is_some());
    }

    #[test]
    fn a_held_disable_goes_out_before_the_next_control_message_or_after_its_wait() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let mut p = plant(&link, DevicePlantOptions::default());
        // A 1.0 device: its Fault frame lost, and no repeat.
        let lost = Trip {
            code: FaultCode::LIMIT,
            announce: false,
            repeat: false,
        };
        dev.trip(lost);
        run_until_refused(&mut p);
        dev.clear();
        p.disarm().unwrap();
        thread::sleep(Duration::from_millis(20));
        assert!(dev.received_at(Message::Disable).is_none(), "held");
        // A new session's reset: the held Disable first, then the HelloRequest, at once.
        let asked = Instant::now();
        link.request_hello().unwrap();
        assert!(dev.wait_for(|m| *m == Message::HelloRequest).is_some());
        let order: Vec<Message> = dev
            .received()
            .into_iter()
            .filter(|m| matches!(m, Message::Disable | Message::HelloRequest))
            .collect();
        assert_eq!(order, [Message::Disable, Message::HelloRequest]);
        assert!(asked.elapsed() < FAULT_CODE_WAIT, "not after the wait");
        drop(p);

        // Nothing else to send: the Disable goes when the wait is over.
        let mut p = plant(&link, DevicePlantOptions::default());
        dev.trip(lost);
        run_until_refused(&mut p);
        dev.clear();
        let t0 = Instant::now();
        p.disarm().unwrap();
        assert!(dev.wait_for(|m| *m == Message::Disable).is_some());
        let waited = dev.received_at(Message::Disable).unwrap() - t0;
        assert!(waited >= FAULT_CODE_WAIT, "{waited:?}");
        assert_eq!(link.status().fault, None, "a 1.0 device's code stays lost");
    }

    #[test]
    fn a_fault_code_without_a_name_is_code_n() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let mut p = plant(&link, DevicePlantOptions::default());
        dev.trip(Trip {
            code: FaultCode(7),
            announce: true,
            repeat: true,
        });
        let reason = run_until_refused(&mut p);
        assert_eq!(reason, "device fault: code 7");
        assert!(
            DEVICE_MD.contains(&format!("`{reason}`")),
            "DEVICE.md names it"
        );
    }

    #[test]
    fn a_device_that_restarts_mid_run_ends_it() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let mut p = plant(&link, DevicePlantOptions::default());
        for _ in 0..20 {
            p.measure().unwrap();
            p.apply(0.1).unwrap();
            thread::sleep(Duration::from_millis(1));
        }
        dev.shared.state.lock().unwrap().restart = true;
        let reason = run_until_refused(&mut p);
        assert_eq!(
            reason,
            "device fault: not enabled (the device restarted or was disabled)"
        );
    }

    #[test]
    fn a_crc_burst_ends_the_run() {
        let (dev, url) = udp_device();
        let link = Arc::new(DeviceLink::open(&url, LinkOptions::default()).unwrap());
        let options = DevicePlantOptions {
            crc_burst: 1,
            ..DevicePlantOptions::default()
        };
        let mut p = plant(&link, options);
        p.measure().unwrap();
        dev.shared.corrupt_next.store(true, Ordering::Release);
        let t0 = Instant::now();
        while link.crc_errors() == 0 {
            assert!(t0.elapsed() < WAIT, "no CRC error");
            thread::sleep(Duration::from_millis(1));
        }
        let e = p.measure().unwrap_err();
        assert!(matches!(e, PlantError::Corrupt(_)), "{e}");
    }
}
