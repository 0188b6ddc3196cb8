//! The host side of a device link: a reader and a writer thread over UDP or a serial port,
//! with never-block hand-offs to the control loop.
//!
//! The hot path, written where it lives: the loop calls [`DeviceLink::latest`] (a seqlock
//! read) and [`DeviceLink::send_command`] (a seqlock write and an unpark: one futex wake
//! when the writer sleeps). Neither takes a lock, allocates or waits for I/O; every read
//! and write of the transport happens on the link's own threads. Everything else (state,
//! Hello, Fault) sits behind a mutex that the loop never touches.
//!
//! A `Disable` is held back while the device reports `FAULT` in its status but its `Fault`
//! frame has not arrived: `Disable` clears the fault, and with it the device's repeats of
//! the code (DEVICE.md, "Faults"). The device already holds zero torque in fault, so
//! the wait costs nothing; it ends when the code arrives or after [`FAULT_CODE_WAIT`], and
//! any later control message sends the held `Disable` first, so it never lands after a
//! new session's `HelloRequest` or `Enable`.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Condvar, Mutex, MutexGuard, OnceLock};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

use pendulab_protocol::device::{
    self, status, Command, DeviceCodecError, Fault, FrameDecoder, Heartbeat, Hello, Measurement,
    Message, FAULT_REPEAT_MS, HOST_FEED_INTERVAL_MS,
};

use super::slot::SeqSlot;
use super::url::DeviceUrl;

/// How long a `Disable` waits for the code of a fault the device reports only in its status:
/// two and a half of the device's repeat intervals, so that one lost repeat leaves another.
pub const FAULT_CODE_WAIT: Duration = Duration::from_millis(FAULT_REPEAT_MS as u64 * 5 / 2);

/// Timings of a link; the defaults suit a 1 kHz loop and any watchdog timeout DEVICE.md
/// allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkOptions {
    /// A heartbeat goes out when no Command or Heartbeat was sent for this long (feeds the
    /// device's watchdog while no session streams commands; control messages are no
    /// feed); at most DEVICE.md's host feed interval, half the shortest watchdog timeout a
    /// device may have.
    pub heartbeat_interval: Duration,
    /// While no `Hello` has arrived, a `HelloRequest` is repeated this often.
    pub hello_retry: Duration,
    /// No frame for this long: the link is [`LinkState::Lost`].
    pub lost_after: Duration,
    /// How long a blocking read waits before the reader checks for shutdown and loss.
    pub read_timeout: Duration,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self {
            heartbeat_interval: Duration::from_millis(u64::from(HOST_FEED_INTERVAL_MS)),
            hello_retry: Duration::from_millis(100),
            lost_after: Duration::from_millis(200),
            read_timeout: Duration::from_millis(5),
        }
    }
}

/// Where a link is in its life.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkState {
    /// Open, asking for `Hello`, none received yet.
    Connecting,
    /// The device answered and frames keep arriving.
    Up,
    /// No frame for [`LinkOptions::lost_after`]; frames arriving again bring it back up.
    Lost {
        /// What was missed, e.g. "no frame for 200 ms".
        why: String,
    },
    /// The transport failed (a serial port unplugged); the link stays down.
    Down {
        /// The I/O error.
        why: String,
    },
    /// Closed by its owner.
    Closed,
}

/// What the link knows beyond the hot path; handed out as a copy.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkStatus {
    /// The link's state.
    pub state: LinkState,
    /// The device's latest `Hello`.
    pub hello: Option<Hello>,
    /// The device's latest `Fault` (kept until the next `enable`); it may arrive after the
    /// status bit that ended a run, when the first `Fault` frame was lost.
    pub fault: Option<Fault>,
    /// When the reader decoded that fault (wall time, for the API).
    pub fault_at: Option<std::time::SystemTime>,
    /// How many `Hello`s arrived (a device reset shows up as one more).
    pub hellos: u64,
}

/// A measurement with the host's receive time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StampedMeasurement {
    /// What the device sent.
    pub measurement: Measurement,
    /// When the reader thread decoded it.
    pub received: Instant,
}

/// Counters since the link opened.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkStats {
    /// Frames decoded.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Measurements received.
    pub measurements_rx: u64,
    /// Measurements missing by their sequence numbers (lost on the way, or dropped).
    pub measurements_missed: u64,
    /// Commands sent.
    pub commands_tx: u64,
    /// Heartbeats sent.
    pub heartbeats_tx: u64,
    /// Frames dropped for a bad CRC.
    pub crc_errors: u64,
    /// Frames dropped for any other decoding error (COBS, version, type, length, size).
    pub decode_errors: u64,
    /// Transport errors that did not end the link (e.g. UDP "connection refused").
    pub io_errors: u64,
    /// Measurements per second over the last full second.
    pub measurement_rate_hz: f64,
    /// The latest heartbeat round trip (µs), if one was echoed.
    pub heartbeat_rtt_us: Option<u64>,
}

/// Why a link could not open or act.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The UDP host did not resolve.
    #[error("device {url}: cannot resolve the host: {source}")]
    Resolve {
        /// The device URL.
        url: String,
        /// The resolver's error.
        source: io::Error,
    },
    /// Opening or configuring the transport failed.
    #[error("device {url}: {what}: {source}")]
    Io {
        /// The device URL.
        url: String,
        /// What was being done.
        what: &'static str,
        /// The error.
        source: io::Error,
    },
    /// The serial port could not be opened.
    #[error("device {url}: opening the serial port: {source}")]
    Serial {
        /// The device URL.
        url: String,
        /// The error.
        source: serialport::Error,
    },
    /// The link's writer has stopped (closed, or the transport failed).
    #[error("device link closed")]
    Closed,
}

/// Both ends of a transport: the reader's and the writer's handles.
enum Transport {
    Udp(UdpSocket),
    Serial(Box<dyn serialport::SerialPort>),
}

impl Transport {
    fn try_clone(&self) -> io::Result<Transport> {
        Ok(match self {
            Transport::Udp(s) => Transport::Udp(s.try_clone()?),
            Transport::Serial(p) => Transport::Serial(p.try_clone().map_err(io::Error::from)?),
        })
    }

    /// Reads what arrived within the read timeout; `Ok(0)` on timeout.
    fn recv(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let r = match self {
            Transport::Udp(s) => s.recv(buf),
            Transport::Serial(p) => p.read(buf),
        };
        match r {
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Ok(0)
            }
            other => other,
        }
    }

    fn send(&mut self, frame: &[u8]) -> io::Result<()> {
        match self {
            Transport::Udp(s) => s.send(frame).map(|_| ()),
            Transport::Serial(p) => p.write_all(frame),
        }
    }

    /// Errors that a datagram socket reports for an earlier send (an ICMP unreachable
    /// while the device is not up yet): counted, not fatal.
    fn transient(&self, e: &io::Error) -> bool {
        matches!(self, Transport::Udp(_))
            && matches!(
                e.kind(),
                io::ErrorKind::ConnectionRefused
                    | io::ErrorKind::ConnectionReset
                    | io::ErrorKind::Interrupted
            )
    }
}

/// Words of the measurement slot: seq | status << 32, device time, counts, receive time.
const MEAS_WORDS: usize = 4;

/// State shared by the link's owner, its reader and its writer.
struct Shared {
    options: LinkOptions,
    /// The link's time origin; receive times are stored as nanoseconds since it.
    epoch: Instant,
    /// Set by the owner to stop both threads.
    stop: AtomicBool,
    /// The latest measurement (written by the reader).
    measurement: SeqSlot<MEAS_WORDS>,
    /// The newest command: k, torque bits (written by the loop, read by the writer).
    command: SeqSlot<2>,
    /// Nanoseconds since `epoch` of the latest decoded frame; 0: never.
    last_rx_ns: AtomicU64,
    /// Whether the host asked the device to enable (for the heartbeat rule).
    enabled: AtomicBool,
    /// A `Hello` has arrived (the writer stops asking).
    have_hello: AtomicBool,
    /// The latest heartbeat the writer sent: seq, nanoseconds since `epoch`.
    heartbeat_sent: SeqSlot<2>,
    counters: Counters,
    /// State, Hello, Fault: behind a mutex the loop never takes.
    status: Mutex<LinkStatus>,
    /// Notified on every status change.
    changed: Condvar,
    /// The writer thread, for the reader to wake when a held `Disable` may go.
    writer: OnceLock<Thread>,
}

#[derive(Default)]
struct Counters {
    frames_rx: AtomicU64,
    frames_tx: AtomicU64,
    measurements_rx: AtomicU64,
    measurements_missed: AtomicU64,
    commands_tx: AtomicU64,
    heartbeats_tx: AtomicU64,
    crc_errors: AtomicU64,
    decode_errors: AtomicU64,
    io_errors: AtomicU64,
    /// f64 bits.
    rate_hz: AtomicU64,
    /// µs + 1; 0: none yet.
    rtt_us: AtomicU64,
}

impl Shared {
    fn status(&self) -> MutexGuard<'_, LinkStatus> {
        // A panicking holder leaves plain data behind; keep using it.
        self.status.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn update(&self, f: impl FnOnce(&mut LinkStatus)) {
        let mut s = self.status();
        f(&mut s);
        drop(s);
        self.changed.notify_all();
    }

    fn nanos(&self, t: Instant) -> u64 {
        // +1 so that 0 stays "never"; u64 nanoseconds last 584 years.
        t.saturating_duration_since(self.epoch).as_nanos() as u64 + 1
    }
}

/// An open link to one device. Its threads stop, after a `Disable` to the device, on
/// [`DeviceLink::close`] or drop.
pub struct DeviceLink {
    shared: Arc<Shared>,
    url: DeviceUrl,
    /// Control messages (Enable, Disable, HelloRequest) for the writer.
    control: mpsc::Sender<Message>,
    /// The writer thread, unparked when there is something to send.
    writer_thread: Thread,
    threads: Vec<JoinHandle<()>>,
}

// A `Plant` must be `Send`, and the link is shared by a loop and its owner: keep it so.
const _: () = {
    const fn send_sync<T: Send + Sync>() {}
    send_sync::<DeviceLink>();
};

impl std::fmt::Debug for DeviceLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceLink")
            .field("url", &self.url)
            .field("state", &self.status().state)
            .finish_non_exhaustive()
    }
}

impl DeviceLink {
    /// Opens the transport, starts the reader and writer threads and asks for `Hello`.
    /// Returns at once: wait with [`DeviceLink::wait_for`] for [`LinkState::Up`].
    pub fn open(url: &DeviceUrl, options: LinkOptions) -> Result<DeviceLink, DeviceError> {
        let name = url.to_string();
        let io_err = |what| {
            let name = name.clone();
            move |source| DeviceError::Io {
                url: name,
                what,
                source,
            }
        };
        let transport = match url {
            DeviceUrl::Udp { host, port } => {
                let addr = (host.as_str(), *port)
                    .to_socket_addrs()
                    .map_err(|source| DeviceError::Resolve {
                        url: name.clone(),
                        source,
                    })?
                    .next()
                    .ok_or_else(|| DeviceError::Resolve {
                        url: name.clone(),
                        source: io::Error::new(io::ErrorKind::NotFound, "no address"),
                    })?;
                let socket = UdpSocket::bind(local_for(addr)).map_err(io_err("binding"))?;
                socket.connect(addr).map_err(io_err("connecting"))?;
                socket
                    .set_read_timeout(Some(options.read_timeout))
                    .map_err(io_err("setting the read timeout"))?;
                Transport::Udp(socket)
            }
            DeviceUrl::Serial { path, baud } => {
                let port = serialport::new(path.as_str(), *baud)
                    .timeout(options.read_timeout)
                    .open()
                    .map_err(|source| DeviceError::Serial {
                        url: name.clone(),
                        source,
                    })?;
                // Bytes a device sent to an earlier host (a pty keeps them until read):
                // stale frames, an old Hello. The first HelloRequest gets fresh ones.
                port.clear(serialport::ClearBuffer::Input)
                    .map_err(|source| DeviceError::Serial {
                        url: name.clone(),
                        source,
                    })?;
                Transport::Serial(port)
            }
        };
        let writer_transport = transport
            .try_clone()
            .map_err(io_err("cloning the handle"))?;
        let shared = Arc::new(Shared {
            options,
            epoch: Instant::now(),
            stop: AtomicBool::new(false),
            measurement: SeqSlot::new(),
            command: SeqSlot::new(),
            last_rx_ns: AtomicU64::new(0),
            enabled: AtomicBool::new(false),
            have_hello: AtomicBool::new(false),
            heartbeat_sent: SeqSlot::new(),
            counters: Counters::default(),
            status: Mutex::new(LinkStatus {
                state: LinkState::Connecting,
                hello: None,
                fault: None,
                fault_at: None,
                hellos: 0,
            }),
            changed: Condvar::new(),
            writer: OnceLock::new(),
        });
        let (control, control_rx) = mpsc::channel();
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(io_err("spawning a thread"))
        };
        let s = shared.clone();
        let writer = spawn(
            "device-writer",
            Box::new(move || writer_loop(&s, writer_transport, control_rx)),
        )?;
        let writer_thread = writer.thread().clone();
        // Set once, here, before the reader starts.
        let _ = shared.writer.set(writer_thread.clone());
        let s = shared.clone();
        let reader = match spawn(
            "device-reader",
            Box::new(move || reader_loop(&s, transport)),
        ) {
            Ok(r) => r,
            Err(e) => {
                shared.stop.store(true, Ordering::Release);
                writer_thread.unpark();
                let _ = writer.join();
                return Err(e);
            }
        };
        Ok(DeviceLink {
            shared,
            url: url.clone(),
            control,
            writer_thread,
            threads: vec![reader, writer],
        })
    }

    /// The device's address.
    pub fn url(&self) -> &DeviceUrl {
        &self.url
    }

    /// The latest measurement and when it arrived; `None` before the first. Hot path:
    /// lock-free, never blocks.
    #[inline]
    pub fn latest(&self) -> Option<StampedMeasurement> {
        let (_, w) = self.shared.measurement.read()?;
        Some(StampedMeasurement {
            measurement: Measurement {
                seq: w[0] as u32,
                status: (w[0] >> 32) as u16,
                device_time_us: w[1],
                counts: [w[2] as u32 as i32, (w[2] >> 32) as u32 as i32],
            },
            received: self.shared.epoch + Duration::from_nanos(w[3].saturating_sub(1)),
        })
    }

    /// Hands the torque for step `k` to the writer; the newest command wins if the writer
    /// has not sent the previous one yet. Hot path: lock-free, never blocks.
    #[inline]
    pub fn send_command(&self, k: u64, torque_nm: f32) {
        self.shared
            .command
            .write([k, u64::from(torque_nm.to_bits())]);
        self.writer_thread.unpark();
    }

    /// Asks the device to arm the motor; clears the last fault.
    pub fn enable(&self) -> Result<(), DeviceError> {
        self.shared.update(|s| {
            s.fault = None;
            s.fault_at = None;
        });
        self.shared.enabled.store(true, Ordering::Release);
        self.control_message(Message::Enable)
    }

    /// Asks the device to zero torque and disarm. While the device reports `FAULT` without
    /// its code, the `Disable` waits for the code (at most [`FAULT_CODE_WAIT`]; see the
    /// module's docs).
    pub fn disable(&self) -> Result<(), DeviceError> {
        self.shared.enabled.store(false, Ordering::Release);
        self.control_message(Message::Disable)
    }

    /// Asks the device for a fresh `Hello` (it also resets it to disabled).
    pub fn request_hello(&self) -> Result<(), DeviceError> {
        self.shared.enabled.store(false, Ordering::Release);
        self.control_message(Message::HelloRequest)
    }

    fn control_message(&self, msg: Message) -> Result<(), DeviceError> {
        self.control.send(msg).map_err(|_| DeviceError::Closed)?;
        self.writer_thread.unpark();
        Ok(())
    }

    /// State, Hello and Fault, as of now.
    pub fn status(&self) -> LinkStatus {
        self.shared.status().clone()
    }

    /// Waits until `pred` holds for the status, at most `timeout`; the status then, or
    /// `None` on timeout. Woken by every change (no polling).
    pub fn wait_for(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&LinkStatus) -> bool,
    ) -> Option<LinkStatus> {
        let guard = self.shared.status();
        let (guard, result) = self
            .shared
            .changed
            .wait_timeout_while(guard, timeout, |s| !pred(s))
            .unwrap_or_else(|p| p.into_inner());
        (!result.timed_out() || pred(&guard)).then(|| guard.clone())
    }

    /// How long ago the latest frame arrived; `None` before the first.
    pub fn last_seen_age(&self) -> Option<Duration> {
        let ns = self.shared.last_rx_ns.load(Ordering::Acquire);
        (ns != 0).then(|| {
            self.shared
                .epoch
                .elapsed()
                .saturating_sub(Duration::from_nanos(ns - 1))
        })
    }

    /// Frames dropped for a bad CRC so far: one relaxed load, for the hot path.
    #[inline]
    pub fn crc_errors(&self) -> u64 {
        self.shared.counters.crc_errors.load(Ordering::Relaxed)
    }

    /// The counters, as of now.
    pub fn stats(&self) -> LinkStats {
        let c = &self.shared.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LinkStats {
            frames_rx: get(&c.frames_rx),
            frames_tx: get(&c.frames_tx),
            measurements_rx: get(&c.measurements_rx),
            measurements_missed: get(&c.measurements_missed),
            commands_tx: get(&c.commands_tx),
            heartbeats_tx: get(&c.heartbeats_tx),
            crc_errors: get(&c.crc_errors),
            decode_errors: get(&c.decode_errors),
            io_errors: get(&c.io_errors),
            measurement_rate_hz: f64::from_bits(get(&c.rate_hz)),
            heartbeat_rtt_us: get(&c.rtt_us).checked_sub(1),
        }
    }

    /// Sends `Disable`, stops and joins both threads, and returns the final counters.
    pub fn close(mut self) -> LinkStats {
        self.shutdown();
        self.stats()
    }

    fn shutdown(&mut self) {
        if self.threads.is_empty() {
            return;
        }
        // The writer sends Disable on its way out (see writer_loop).
        self.shared.stop.store(true, Ordering::Release);
        self.writer_thread.unpark();
        for t in self.threads.drain(..) {
            // A thread that panicked has nothing left to clean up.
            let _ = t.join();
        }
        self.shared.update(|s| s.state = LinkState::Closed);
    }
}

impl Drop for DeviceLink {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The local address to bind for talking to `peer`: loopback for a loopback device (so a
/// test never opens a port beyond the machine), any interface otherwise.
fn local_for(peer: SocketAddr) -> SocketAddr {
    let ip: std::net::IpAddr = match (peer.ip().is_loopback(), peer) {
        (true, _) => peer.ip(),
        (false, SocketAddr::V4(_)) => std::net::Ipv4Addr::UNSPECIFIED.into(),
        (false, SocketAddr::V6(_)) => std::net::Ipv6Addr::UNSPECIFIED.into(),
    };
    SocketAddr::new(ip, 0)
}

/// What the reader tracks between frames.
struct ReaderState {
    /// The state the reader last published is `Up`.
    up: bool,
    /// The previous measurement's seq, for gaps.
    last_seq: Option<u32>,
    /// Start of the current rate window and measurements in it.
    window_start: Instant,
    window_count: u64,
}

fn reader_loop(shared: &Shared, mut transport: Transport) {
    let mut decoder = FrameDecoder::new();
    let mut buf = [0u8; 2048];
    let mut st = ReaderState {
        up: false,
        last_seq: None,
        window_start: Instant::now(),
        window_count: 0,
    };
    while !shared.stop.load(Ordering::Acquire) {
        let n = match transport.recv(&mut buf) {
            Ok(n) => n,
            Err(e) if transport.transient(&e) => {
                shared.counters.io_errors.fetch_add(1, Ordering::Relaxed);
                // An ICMP error returns at once: pace the retries by the read timeout.
                thread::sleep(shared.options.read_timeout);
                0
            }
            Err(e) => {
                let why = e.to_string();
                tracing::warn!(%why, "device link down");
                shared.update(|s| s.state = LinkState::Down { why });
                return;
            }
        };
        let now = Instant::now();
        for result in decoder.feed(&buf[..n]) {
            match result {
                Ok(msg) => on_message(shared, msg, now, &mut st),
                Err(DeviceCodecError::BadCrc { .. }) => {
                    shared.counters.crc_errors.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    tracing::trace!(error = %e, "device frame dropped");
                    shared
                        .counters
                        .decode_errors
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        let window = now.saturating_duration_since(st.window_start);
        if window >= Duration::from_secs(1) {
            let rate = st.window_count as f64 / window.as_secs_f64();
            shared
                .counters
                .rate_hz
                .store(rate.to_bits(), Ordering::Relaxed);
            st.window_start = now;
            st.window_count = 0;
        }
        check_lost(shared, now, &mut st);
    }
}

/// Marks the link lost when frames stopped arriving.
fn check_lost(shared: &Shared, now: Instant, st: &mut ReaderState) {
    let last = shared.last_rx_ns.load(Ordering::Acquire);
    if !st.up || last == 0 {
        return;
    }
    let silent = Duration::from_nanos(shared.nanos(now).saturating_sub(last));
    if silent >= shared.options.lost_after {
        let why = format!("no frame for {} ms", shared.options.lost_after.as_millis());
        tracing::warn!(%why, "device link lost");
        st.up = false;
        shared.update(|s| s.state = LinkState::Lost { why });
    }
}

fn on_message(shared: &Shared, msg: Message, now: Instant, st: &mut ReaderState) {
    let c = &shared.counters;
    c.frames_rx.fetch_add(1, Ordering::Relaxed);
    shared
        .last_rx_ns
        .store(shared.nanos(now), Ordering::Release);
    match msg {
        Message::Measurement(m) => {
            let words = [
                u64::from(m.seq) | u64::from(m.status) << 32,
                m.device_time_us,
                u64::from(m.counts[0] as u32) | u64::from(m.counts[1] as u32) << 32,
                shared.nanos(now),
            ];
            shared.measurement.write(words);
            c.measurements_rx.fetch_add(1, Ordering::Relaxed);
            if let Some(prev) = st.last_seq {
                let gap = m.seq.wrapping_sub(prev).wrapping_sub(1);
                // A huge "gap" is a device restart or reordering, not lost frames.
                if gap > 0 && gap < 1 << 20 {
                    c.measurements_missed
                        .fetch_add(u64::from(gap), Ordering::Relaxed);
                }
            }
            st.last_seq = Some(m.seq);
            st.window_count += 1;
        }
        Message::Hello(h) => {
            tracing::info!(device_id = h.device_id, "device said hello");
            shared.have_hello.store(true, Ordering::Release);
            st.up = true;
            shared.update(|s| {
                s.hello = Some(h);
                s.hellos += 1;
                s.state = LinkState::Up;
            });
        }
        Message::Fault(f) => {
            shared.enabled.store(false, Ordering::Release);
            let mut first = false;
            shared.update(|s| {
                // The first report of a fault dates it; a repeat (every FAULT_REPEAT_MS in
                // fault, or an Enable refused) does not.
                if s.fault != Some(f) {
                    first = true;
                    s.fault_at = Some(std::time::SystemTime::now());
                }
                s.fault = Some(f);
            });
            if first {
                tracing::warn!(code = %f.code, "device fault");
            }
            if let Some(w) = shared.writer.get() {
                w.unpark();
            }
        }
        Message::Heartbeat(h) => {
            if let Some((_, [seq, sent_ns])) = shared.heartbeat_sent.read() {
                if seq == u64::from(h.seq) {
                    let rtt_us = shared.nanos(now).saturating_sub(sent_ns) / 1000;
                    c.rtt_us.store(rtt_us + 1, Ordering::Relaxed);
                }
            }
        }
        // Host-to-device messages coming back: a loop in the wiring, or a confused device.
        Message::HelloRequest | Message::Command(_) | Message::Enable | Message::Disable => {
            c.decode_errors.fetch_add(1, Ordering::Relaxed);
        }
    }
    // Back from Lost: any frame will do once the device has said hello.
    if !st.up && shared.have_hello.load(Ordering::Acquire) {
        st.up = true;
        shared.update(|s| s.state = LinkState::Up);
    }
}

/// Sends one message; false when the transport failed for good (the link is then Down).
fn send(shared: &Shared, t: &mut Transport, msg: &Message) -> bool {
    let (buf, n) = device::encode_array(msg);
    match t.send(&buf[..n]) {
        Ok(()) => {
            shared.counters.frames_tx.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(e) if t.transient(&e) => {
            shared.counters.io_errors.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(e) => {
            let why = e.to_string();
            tracing::warn!(%why, "device link down (write)");
            shared.update(|s| s.state = LinkState::Down { why });
            false
        }
    }
}

fn writer_loop(shared: &Shared, mut t: Transport, control: mpsc::Receiver<Message>) {
    let o = shared.options;
    let mut command_seq = 0u32;
    let mut heartbeat_seq = 0u32;
    let mut command_version = 0u64;
    // A command was sent since the last Enable: from then on only commands feed the
    // device's watchdog, so a loop that stalls trips it (DEVICE.md, Heartbeat).
    let mut commanding = false;
    // The last Command or Heartbeat: only these feed the device's watchdog, so the
    // heartbeat interval counts from them, whatever control messages went in between.
    let mut last_feed = Instant::now();
    let mut last_hello_request = Instant::now();
    // A Disable waiting for a fault's code, until this deadline (see the module's docs).
    let mut held_disable: Option<Instant> = None;
    if !send(shared, &mut t, &Message::HelloRequest) {
        return;
    }
    loop {
        if shared.stop.load(Ordering::Acquire) {
            let _ = send(shared, &mut t, &Message::Disable);
            return;
        }
        let mut ok = true;
        while let Ok(msg) = control.try_recv() {
            if msg == Message::Disable {
                if held_disable.is_none() && fault_code_missing(shared) {
                    held_disable = Some(Instant::now() + FAULT_CODE_WAIT);
                }
                if held_disable.is_some() {
                    continue;
                }
            } else if held_disable.take().is_some() {
                ok &= send(shared, &mut t, &Message::Disable);
            }
            if msg == Message::Enable {
                commanding = false;
            }
            ok &= send(shared, &mut t, &msg);
        }
        if let Some(deadline) = held_disable {
            if Instant::now() >= deadline || !fault_code_missing(shared) {
                held_disable = None;
                ok &= send(shared, &mut t, &Message::Disable);
            }
        }
        if let Some((v, [k, bits])) = shared.command.read() {
            if v != command_version {
                command_version = v;
                let cmd = Message::Command(Command {
                    seq: command_seq,
                    k,
                    torque_nm: f32::from_bits(bits as u32),
                    flags: 0,
                });
                command_seq = command_seq.wrapping_add(1);
                ok &= send(shared, &mut t, &cmd);
                shared.counters.commands_tx.fetch_add(1, Ordering::Relaxed);
                last_feed = Instant::now();
                commanding |= shared.enabled.load(Ordering::Acquire);
            }
        }
        let now = Instant::now();
        let asking = !shared.have_hello.load(Ordering::Acquire);
        if asking && now >= last_hello_request + o.hello_retry {
            ok &= send(shared, &mut t, &Message::HelloRequest);
            last_hello_request = now;
        }
        let beating = !(commanding && shared.enabled.load(Ordering::Acquire));
        if beating && now >= last_feed + o.heartbeat_interval {
            shared
                .heartbeat_sent
                .write([u64::from(heartbeat_seq), shared.nanos(now)]);
            ok &= send(
                shared,
                &mut t,
                &Message::Heartbeat(Heartbeat { seq: heartbeat_seq }),
            );
            heartbeat_seq = heartbeat_seq.wrapping_add(1);
            shared
                .counters
                .heartbeats_tx
                .fetch_add(1, Ordering::Relaxed);
            last_feed = now;
        }
        if !ok {
            return;
        }
        // Sleep until the next heartbeat or Hello retry is due; send_command, the control
        // messages and close() unpark earlier.
        let mut wake = now + o.heartbeat_interval.max(o.hello_retry);
        if beating {
            wake = wake.min(last_feed + o.heartbeat_interval);
        }
        if asking {
            wake = wake.min(last_hello_request + o.hello_retry);
        }
        if let Some(deadline) = held_disable {
            wake = wake.min(deadline);
        }
        thread::park_timeout(wake.saturating_duration_since(Instant::now()));
    }
}

/// The latest measurement says `FAULT` but no `Fault` frame has told the code since the
/// last `enable`.
fn fault_code_missing(shared: &Shared) -> bool {
    let faulted = shared
        .measurement
        .read()
        .is_some_and(|(_, w)| (w[0] >> 32) as u16 & status::FAULT != 0);
    faulted && shared.status().fault.is_none()
}
