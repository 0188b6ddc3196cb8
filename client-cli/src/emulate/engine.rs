//! The emulated device without I/O or wall time: its state machine, watchdog, plant and
//! fault-injection decisions. The caller passes the time (µs since the engine started),
//! bytes that arrived, and takes the frames that are due; so a test drives it through a
//! second of silence in a microsecond, and a seed names every decision.

use std::collections::VecDeque;
use std::f64::consts::TAU;

use pendulab_control::noise::Rng;
use pendulab_control::plant::{Plant, SimPlant};
use pendulab_protocol::device::{
    encode_array, status, Fault, FaultCode, FrameDecoder, Heartbeat, Hello, Measurement, Message,
    FAULT_REPEAT_MS, MAX_FRAME_LEN,
};
use pendulab_protocol::RunConfig;

/// The emulator's firmware version in `Hello` (0.2.0: it follows DEVICE.md 1.1).
pub const FIRMWARE_VERSION: u32 = 0x00_02_00;

/// What the device does with its inputs, beyond the physics.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineConfig {
    /// Encoder counts per revolution of joint O and joint A.
    pub counts_per_rev: [u32; 2],
    /// Commands are clamped to ±this (N·m).
    pub torque_limit_nm: f64,
    /// Standard deviation of the noise added to each encoder's angle before quantization
    /// (rad).
    pub noise_std_rad: f64,
    /// Enabled, and no Command or Heartbeat for this long: torque zero, `Fault{watchdog}`.
    pub watchdog_us: u64,
    /// Measurements stream while a host was heard within this long.
    pub host_timeout_us: u64,
    /// The device id in `Hello`.
    pub device_id: u32,
    /// Seed of the sensor noise and of every fault-injection decision.
    pub seed: u64,
    /// Faults to inject.
    pub faults: FaultInjection,
}

/// Misbehaviour on demand, decided by the seeded generator.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultInjection {
    /// Each frame received or sent is dropped with this probability (%).
    pub drop_pct: f64,
    /// Each frame sent has one bit flipped with this probability (%).
    pub corrupt_pct: f64,
    /// Each frame sent leaves this much later (µs)…
    pub delay_us: u64,
    /// …plus a uniform extra delay in [0, this) (µs); frames may overtake each other.
    pub jitter_us: u64,
    /// From this time on the device neither answers nor streams (µs): a pulled cable.
    pub stop_after_us: Option<u64>,
    /// At this time the device faults with `fault_code` (µs).
    pub fault_after_us: Option<u64>,
    /// The code of the injected fault.
    pub fault_code: FaultCode,
    /// The `Fault` frame sent when the injected fault fires is lost (its repeats are not):
    /// the host sees `FAULT` in the status before it has the code.
    pub lose_fault_frame: bool,
}

impl Default for FaultInjection {
    /// No misbehaviour; an injected fault would be `internal`.
    fn default() -> Self {
        Self {
            drop_pct: 0.0,
            corrupt_pct: 0.0,
            delay_us: 0,
            jitter_us: 0,
            stop_after_us: None,
            fault_after_us: None,
            fault_code: FaultCode::INTERNAL,
            lose_fault_frame: false,
        }
    }
}

/// The device's state (DEVICE.md's state machine).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceState {
    /// Torque zero; commands ignored.
    Disabled,
    /// The latest command's torque is applied; the watchdog runs.
    Enabled,
    /// Torque zero until a Disable or HelloRequest.
    Fault(FaultCode),
}

/// A frame waiting for its send time.
#[derive(Debug, Clone, Copy)]
struct Outgoing {
    due_us: u64,
    frame: [u8; MAX_FRAME_LEN],
    len: usize,
}

/// What the engine counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EngineStats {
    /// Periods stepped.
    pub steps: u64,
    /// Frames decoded from the host (before drops).
    pub frames_rx: u64,
    /// Frames the host sent that did not decode.
    pub decode_errors: u64,
    /// Frames handed to the transport.
    pub frames_tx: u64,
    /// Frames dropped by `drop_pct` (both ways).
    pub dropped: u64,
    /// Frames sent with a flipped bit.
    pub corrupted: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
}

/// The emulated rig.
pub struct Engine {
    cfg: EngineConfig,
    plant: SimPlant,
    /// The plant at the maneuver's initial state, for a HelloRequest to put it back.
    initial: SimPlant,
    /// The pendulum is held at its initial state (as an operator holds a rig before a
    /// run) until the first Enable after start or a HelloRequest; then it runs free.
    held: bool,
    /// Control period (s).
    ts: f64,
    state: DeviceState,
    /// The torque applied over the current period (N·m), clamped.
    torque_nm: f64,
    /// The last command's torque was clamped.
    clamped: bool,
    /// A command arrived since the last step.
    fresh_command: bool,
    /// Time of the last Command or Heartbeat (µs).
    last_feed_us: u64,
    /// Time of the last frame from a host (µs); None: no host yet.
    last_host_us: Option<u64>,
    /// A Hello went to the current host.
    greeted: bool,
    measurement_seq: u32,
    /// Sensor noise.
    noise: Rng,
    /// Fault-injection decisions, a separate stream so that turning a fault on does not
    /// change the noise.
    chaos: Rng,
    decoder: FrameDecoder,
    /// Frames to send, in due order.
    outbox: VecDeque<Outgoing>,
    /// The scheduled fault has fired.
    injected: bool,
    /// When the latest `Fault` went out (µs), for the repeat while in fault.
    last_fault_tx_us: u64,
    stats: EngineStats,
}

impl Engine {
    /// A device holding the configuration's pendulum at its maneuver's initial state,
    /// disabled, with no host.
    pub fn new(run: &RunConfig, cfg: EngineConfig) -> Self {
        let seed = cfg.seed;
        let plant = SimPlant::new(run);
        Self {
            initial: plant.clone(),
            plant,
            held: true,
            ts: run.loop_.ts,
            state: DeviceState::Disabled,
            torque_nm: 0.0,
            clamped: false,
            fresh_command: false,
            last_feed_us: 0,
            last_host_us: None,
            greeted: false,
            measurement_seq: 0,
            noise: Rng::new(seed),
            chaos: Rng::new(seed ^ 0x5EED_C4A0_5000_0000),
            decoder: FrameDecoder::new(),
            outbox: VecDeque::new(),
            injected: false,
            last_fault_tx_us: 0,
            stats: EngineStats::default(),
            cfg,
        }
    }

    /// The control period (µs).
    pub fn period_us(&self) -> u64 {
        (self.ts * 1e6).round() as u64
    }

    /// The device's state.
    pub fn state(&self) -> DeviceState {
        self.state
    }

    /// The torque applied over the current period (N·m).
    pub fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// The pendulum's true state [θ1, ω1, θ2, ω2].
    pub fn plant_state(&self) -> [f64; 4] {
        self.plant.state().into()
    }

    /// Counters so far.
    pub fn stats(&self) -> EngineStats {
        self.stats
    }

    /// The `Hello` this device sends.
    pub fn hello(&self) -> Hello {
        Hello {
            firmware_version: FIRMWARE_VERSION,
            device_id: self.cfg.device_id,
            counts_per_rev: self.cfg.counts_per_rev,
            torque_limit_nm: self.cfg.torque_limit_nm as f32,
            max_rate_hz: (1.0 / self.ts).round().min(f64::from(u16::MAX)) as u16,
        }
    }

    fn stopped(&self, now_us: u64) -> bool {
        self.cfg.faults.stop_after_us.is_some_and(|t| now_us >= t)
    }

    /// Bytes from the host arrived at `now_us`; `new_host` when they came from a sender
    /// the transport is not answering yet. Returns whether they held a valid frame: only
    /// then has a host spoken (DEVICE.md, "Who the device answers"), and only then may the
    /// transport answer this sender from now on (a new one is then greeted with `Hello`).
    pub fn on_input(&mut self, now_us: u64, bytes: &[u8], new_host: bool) -> bool {
        if self.stopped(now_us) {
            return false;
        }
        let mut valid = false;
        let mut msgs = [None; 16];
        let mut n = 0;
        let mut decoder = std::mem::take(&mut self.decoder);
        for result in decoder.feed(bytes) {
            match result {
                Ok(m) => {
                    self.stats.frames_rx += 1;
                    if self.chance(self.cfg.faults.drop_pct) {
                        self.stats.dropped += 1;
                        continue;
                    }
                    if !valid && new_host {
                        self.greeted = false;
                    }
                    valid = true;
                    if n == msgs.len() {
                        // More frames in one read than a period can matter for: handle
                        // what we have, keep going.
                        self.handle_all(now_us, &mut msgs[..n]);
                        n = 0;
                    }
                    msgs[n] = Some(m);
                    n += 1;
                }
                Err(_) => self.stats.decode_errors += 1,
            }
        }
        self.decoder = decoder;
        self.handle_all(now_us, &mut msgs[..n]);
        if self.last_host_us.is_some() && !self.greeted {
            self.greeted = true;
            self.send(now_us, &Message::Hello(self.hello()));
        }
        valid
    }

    fn handle_all(&mut self, now_us: u64, msgs: &mut [Option<Message>]) {
        for m in msgs.iter_mut().filter_map(Option::take) {
            self.handle(now_us, m);
        }
    }

    /// One message from the host (DEVICE.md's state machine).
    fn handle(&mut self, now_us: u64, msg: Message) {
        self.last_host_us = Some(now_us);
        match msg {
            Message::HelloRequest => {
                self.disarm();
                // A new session starts from the maneuver's initial state.
                self.plant = self.initial.clone();
                self.held = true;
                self.greeted = true;
                self.send(now_us, &Message::Hello(self.hello()));
            }
            Message::Heartbeat(h) => {
                self.last_feed_us = now_us;
                self.send(now_us, &Message::Heartbeat(Heartbeat { seq: h.seq }));
            }
            Message::Command(c) => {
                self.last_feed_us = now_us;
                if self.state == DeviceState::Enabled {
                    let u = f64::from(c.torque_nm);
                    let u = if u.is_finite() { u } else { 0.0 };
                    let limit = self.cfg.torque_limit_nm;
                    self.clamped = u.abs() > limit;
                    self.torque_nm = u.clamp(-limit, limit);
                    self.fresh_command = true;
                }
            }
            Message::Enable => match self.state {
                DeviceState::Disabled => {
                    self.state = DeviceState::Enabled;
                    self.held = false;
                    // Enabling starts the watchdog afresh, torque zero until a command.
                    self.last_feed_us = now_us;
                    self.torque_nm = 0.0;
                }
                DeviceState::Enabled => {}
                DeviceState::Fault(code) => {
                    self.last_fault_tx_us = now_us;
                    self.send(now_us, &Message::Fault(Fault { code }));
                }
            },
            Message::Disable => self.disarm(),
            // Device-to-host messages from a host: ignored.
            Message::Hello(_) | Message::Measurement(_) | Message::Fault(_) => {}
        }
    }

    fn disarm(&mut self) {
        self.state = DeviceState::Disabled;
        self.torque_nm = 0.0;
        self.clamped = false;
    }

    /// Enters fault; `announce` false loses the `Fault` frame (an injected loss), leaving
    /// the repeat to tell the host.
    fn fault(&mut self, now_us: u64, code: FaultCode, announce: bool) {
        self.state = DeviceState::Fault(code);
        self.torque_nm = 0.0;
        self.clamped = false;
        self.last_fault_tx_us = now_us;
        if announce {
            self.send(now_us, &Message::Fault(Fault { code }));
        }
    }

    /// One period at `now_us`: the watchdog and scheduled faults, a measurement of the
    /// pendulum now, then the pendulum integrated over the period under the held torque.
    pub fn step(&mut self, now_us: u64) {
        self.stats.steps += 1;
        if self.state == DeviceState::Enabled
            && now_us.saturating_sub(self.last_feed_us) > self.cfg.watchdog_us
        {
            self.stats.watchdog_trips += 1;
            self.fault(now_us, FaultCode::WATCHDOG, true);
        }
        let fault_due = self.cfg.faults.fault_after_us.is_some_and(|t| now_us >= t);
        if fault_due && !self.injected {
            self.injected = true;
            let announce = !self.cfg.faults.lose_fault_frame;
            self.fault(now_us, self.cfg.faults.fault_code, announce);
        }
        let host_heard = self
            .last_host_us
            .is_some_and(|t| now_us.saturating_sub(t) <= self.cfg.host_timeout_us);
        if let DeviceState::Fault(code) = self.state {
            let repeat_due =
                now_us.saturating_sub(self.last_fault_tx_us) >= u64::from(FAULT_REPEAT_MS) * 1000;
            if host_heard && repeat_due {
                self.last_fault_tx_us = now_us;
                self.send(now_us, &Message::Fault(Fault { code }));
            }
        }
        if host_heard && !self.stopped(now_us) {
            let m = Message::Measurement(self.measure(now_us));
            self.send(now_us, &m);
        }
        self.fresh_command = false;
        // Once released, the physics goes on whether or not anyone listens.
        if !self.held {
            // SimPlant::apply cannot fail (it is Result only for the device plant).
            let _ = self.plant.apply(self.torque_nm);
        }
    }

    /// The encoders now: θ1 and link 2 relative to link 1, each with noise, quantized.
    fn measure(&mut self, now_us: u64) -> Measurement {
        let x = self.plant.state();
        let joint = [x[0], x[2] - x[0]];
        let mut counts = [0i32; 2];
        for (i, angle) in joint.into_iter().enumerate() {
            let noisy = angle + self.cfg.noise_std_rad * self.noise.gaussian();
            let c = (noisy * f64::from(self.cfg.counts_per_rev[i]) / TAU).round();
            counts[i] = c.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        }
        let mut st = 0;
        match self.state {
            DeviceState::Enabled => {
                st |= status::ENABLED;
                if self.clamped {
                    st |= status::CLAMPED;
                }
                if !self.fresh_command {
                    st |= status::STALE;
                }
            }
            DeviceState::Fault(_) => st |= status::FAULT,
            DeviceState::Disabled => {}
        }
        let m = Measurement {
            seq: self.measurement_seq,
            device_time_us: now_us,
            counts,
            status: st,
        };
        self.measurement_seq = self.measurement_seq.wrapping_add(1);
        m
    }

    /// True with probability `pct` %; draws nothing when `pct` is 0, so a run without
    /// faults makes the same decisions as before faults existed.
    fn chance(&mut self, pct: f64) -> bool {
        pct > 0.0 && self.chaos.unit() * 100.0 < pct
    }

    /// Queues `msg` for sending, through the drop, corrupt and delay decisions.
    fn send(&mut self, now_us: u64, msg: &Message) {
        if self.stopped(now_us) {
            return;
        }
        if self.chance(self.cfg.faults.drop_pct) {
            self.stats.dropped += 1;
            return;
        }
        let (mut frame, len) = encode_array(msg);
        if self.chance(self.cfg.faults.corrupt_pct) {
            let bit = (self.chaos.next_u64() % (len as u64 * 8)) as usize;
            frame[bit / 8] ^= 1 << (bit % 8);
            self.stats.corrupted += 1;
        }
        let f = &self.cfg.faults;
        let jitter = if f.jitter_us > 0 {
            self.chaos.next_u64() % f.jitter_us
        } else {
            0
        };
        let due_us = now_us + self.cfg.faults.delay_us + jitter;
        let at = self.outbox.partition_point(|o| o.due_us <= due_us);
        self.outbox.insert(at, Outgoing { due_us, frame, len });
    }

    /// The next frame due by `now_us`, if any; call until `None`.
    pub fn poll_output(&mut self, now_us: u64) -> Option<([u8; MAX_FRAME_LEN], usize)> {
        if self.outbox.front()?.due_us > now_us {
            return None;
        }
        let o = self.outbox.pop_front()?;
        self.stats.frames_tx += 1;
        Some((o.frame, o.len))
    }

    /// When the next queued frame is due (µs), if any.
    pub fn next_due_us(&self) -> Option<u64> {
        self.outbox.front().map(|o| o.due_us)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use pendulab_protocol::device::{decode, Command};
    use pendulab_protocol::presets;

    fn config() -> EngineConfig {
        EngineConfig {
            counts_per_rev: [4096, 4096],
            torque_limit_nm: 2.0,
            noise_std_rad: 0.0,
            watchdog_us: 50_000,
            host_timeout_us: 1_000_000,
            device_id: 7,
            seed: 1,
            faults: FaultInjection::default(),
        }
    }

    fn frame(m: &Message) -> Vec<u8> {
        let (f, n) = encode_array(m);
        f[..n].to_vec()
    }

    /// Everything due by `now`, decoded.
    fn drain(e: &mut Engine, now: u64) -> Vec<Message> {
        let mut out = Vec::new();
        while let Some((f, n)) = e.poll_output(now) {
            out.push(decode(&f[..n]).expect("the engine's frames decode"));
        }
        out
    }

    fn command(k: u64, torque_nm: f32) -> Vec<u8> {
        frame(&Message::Command(Command {
            seq: k as u32,
            k,
            torque_nm,
            flags: 0,
        }))
    }

    /// A host that said hello and enabled the device at t = 0.
    fn enabled(cfg: EngineConfig) -> Engine {
        let mut e = Engine::new(&presets::table1(), cfg);
        e.on_input(0, &frame(&Message::HelloRequest), true);
        e.on_input(0, &frame(&Message::Enable), false);
        assert_eq!(e.state(), DeviceState::Enabled);
        drain(&mut e, 0);
        e
    }

    #[test]
    fn the_first_packet_of_a_host_gets_one_hello_and_measurements_start() {
        let mut e = Engine::new(&presets::table1(), config());
        e.step(0);
        assert!(drain(&mut e, 0).is_empty(), "no host, no stream");
        e.on_input(1, &frame(&Message::Heartbeat(Heartbeat { seq: 3 })), true);
        let out = drain(&mut e, 1);
        assert_eq!(
            out,
            vec![
                Message::Heartbeat(Heartbeat { seq: 3 }),
                Message::Hello(e.hello())
            ]
        );
        e.on_input(2, &frame(&Message::HelloRequest), false);
        assert_eq!(drain(&mut e, 2), vec![Message::Hello(e.hello())]);
        e.step(1000);
        let Some(Message::Measurement(m)) = drain(&mut e, 1000).pop() else {
            panic!("no measurement")
        };
        assert_eq!(m.status, 0, "disabled");
        assert_eq!(m.device_time_us, 1000);
        assert_eq!(e.hello().max_rate_hz, 1000);
    }

    #[test]
    fn the_watchdog_trips_after_its_timeout_of_silence_and_not_before() {
        let mut e = enabled(config());
        e.on_input(0, &command(0, 1.0), false);
        // Fed every 10 ms by heartbeats or commands: never trips.
        for t in (1000..=200_000u64).step_by(1000) {
            if t % 10_000 == 0 {
                e.on_input(t, &frame(&Message::Heartbeat(Heartbeat { seq: 0 })), false);
            }
            e.step(t);
            assert_eq!(e.state(), DeviceState::Enabled, "t = {t} µs");
        }
        assert_eq!(e.torque_nm(), 1.0, "heartbeats hold the torque");
        drain(&mut e, 200_000);
        // Silence from 200 ms: still enabled at +50 ms, faulted at the first step after.
        for t in (201_000..=250_000u64).step_by(1000) {
            e.step(t);
            assert_eq!(e.state(), DeviceState::Enabled, "t = {t} µs");
        }
        e.step(251_000);
        assert_eq!(e.state(), DeviceState::Fault(FaultCode::WATCHDOG));
        assert_eq!(e.torque_nm(), 0.0, "the watchdog zeroes torque");
        let out = drain(&mut e, 251_000);
        assert!(out.contains(&Message::Fault(Fault {
            code: FaultCode::WATCHDOG
        })));
        let Some(Message::Measurement(m)) = out.last() else {
            panic!("{out:?}")
        };
        assert_eq!(m.status, status::FAULT);
        assert_eq!(e.stats().watchdog_trips, 1);
    }

    #[test]
    fn enable_restarts_the_watchdog_and_an_enable_while_enabled_feeds_nothing() {
        let mut e = Engine::new(&presets::table1(), config());
        e.on_input(0, &frame(&Message::HelloRequest), true);
        // 900 ms with no feed at all while disabled, then Enable: the timeout counts from
        // the Enable, not from the last feed before it.
        e.on_input(900_000, &frame(&Message::Enable), false);
        for t in (901_000..=950_000u64).step_by(1000) {
            e.step(t);
            assert_eq!(e.state(), DeviceState::Enabled, "t = {t} µs");
        }
        e.step(951_000);
        assert_eq!(e.state(), DeviceState::Fault(FaultCode::WATCHDOG));

        let mut e = enabled(config());
        e.on_input(0, &command(0, 0.5), false);
        // A second Enable is not a feed: the watchdog still counts from the command.
        e.on_input(40_000, &frame(&Message::Enable), false);
        for t in (1000..=50_000u64).step_by(1000) {
            e.step(t);
        }
        assert_eq!(e.state(), DeviceState::Enabled);
        assert_eq!(e.torque_nm(), 0.5, "a second Enable keeps the torque");
        e.step(51_000);
        assert_eq!(e.state(), DeviceState::Fault(FaultCode::WATCHDOG));
    }

    #[test]
    fn stale_and_clamped_describe_the_period_the_measurement_closes() {
        let mut e = enabled(config());
        let status_at = |e: &mut Engine, t: u64| {
            e.step(t);
            match drain(e, t).pop() {
                Some(Message::Measurement(m)) => m.status,
                other => panic!("{other:?}"),
            }
        };
        // Enabled, no command yet: zero torque held, STALE.
        assert_eq!(status_at(&mut e, 1000), status::ENABLED | status::STALE);
        e.on_input(1500, &command(1, 3.0), false);
        assert_eq!(status_at(&mut e, 2000), status::ENABLED | status::CLAMPED);
        // No command in the next period: the clamped torque is still the one held.
        assert_eq!(
            status_at(&mut e, 3000),
            status::ENABLED | status::CLAMPED | status::STALE
        );
        // Two commands in one period: one measurement, the latest torque.
        e.on_input(3200, &command(2, 3.0), false);
        e.on_input(3400, &command(3, 1.0), false);
        assert_eq!(status_at(&mut e, 4000), status::ENABLED);
        assert_eq!(e.torque_nm(), 1.0);
    }

    #[test]
    fn seq_and_the_device_clock_run_on_through_hello_requests_and_states() {
        let mut e = Engine::new(&presets::table1(), config());
        e.on_input(0, &frame(&Message::HelloRequest), true);
        let mut seen = Vec::new();
        let mut t = 0;
        let mut measure = |e: &mut Engine, t: &mut u64| {
            *t += 1000;
            e.step(*t);
            for m in drain(e, *t) {
                if let Message::Measurement(m) = m {
                    seen.push((m.seq, m.device_time_us));
                }
            }
        };
        for msg in [
            Message::Enable,
            Message::Disable,
            Message::HelloRequest,
            Message::Enable,
            Message::HelloRequest,
        ] {
            measure(&mut e, &mut t);
            e.on_input(t + 500, &frame(&msg), false);
            measure(&mut e, &mut t);
        }
        let seqs: Vec<u32> = seen.iter().map(|s| s.0).collect();
        assert_eq!(seqs, (0..10).collect::<Vec<_>>(), "no reset, no skip");
        assert!(
            seen.windows(2).all(|w| w[1].1 == w[0].1 + 1000),
            "the clock is the device's, untouched by the host: {seen:?}"
        );
    }

    #[test]
    fn garbage_from_another_sender_is_not_a_host() {
        let mut e = Engine::new(&presets::table1(), config());
        let heartbeat = frame(&Message::Heartbeat(Heartbeat { seq: 1 }));
        assert!(e.on_input(0, &heartbeat, true), "a valid frame: answer it");
        drain(&mut e, 0);
        // A datagram from elsewhere that fails every check: not answered, not greeted,
        // and the transport keeps answering the host.
        let mut bad = frame(&Message::HelloRequest);
        bad[2] ^= 0x10;
        let mut garbage = bad.clone();
        garbage.extend_from_slice(&[0x00, 0x17, 0x2a, 0x00]);
        assert!(!e.on_input(500_000, &garbage, true));
        assert!(drain(&mut e, 500_000).is_empty(), "no Hello to a stranger");
        assert_eq!(e.stats().decode_errors, 2);
        // Nor does garbage keep the stream alive: 1 s after the host's last valid frame
        // the measurements stop, whatever else arrived.
        e.on_input(900_000, &bad, false);
        e.step(1_000_000);
        assert_eq!(
            drain(&mut e, 1_000_000).len(),
            1,
            "heard 1 s ago: still streams"
        );
        e.step(1_001_000);
        assert!(drain(&mut e, 1_001_000).is_empty(), "host timeout");
        // One valid frame among garbage from a new sender: it is a host, and greeted.
        let mut mixed = bad;
        mixed.extend_from_slice(&heartbeat);
        assert!(e.on_input(1_002_000, &mixed, true));
        assert_eq!(
            drain(&mut e, 1_002_000),
            vec![
                Message::Heartbeat(Heartbeat { seq: 1 }),
                Message::Hello(e.hello())
            ]
        );
    }

    #[test]
    fn in_fault_the_fault_is_sent_again_every_repeat_interval_until_cleared() {
        let mut e = enabled(config());
        let faults_until = |e: &mut Engine, from: u64, to: u64| {
            let mut at = Vec::new();
            for t in (from..=to).step_by(1000) {
                if t % 10_000 == 0 {
                    // The host keeps the stream alive with heartbeats.
                    e.on_input(t, &frame(&Message::Heartbeat(Heartbeat { seq: 0 })), false);
                }
                e.step(t);
                for m in drain(e, t) {
                    if let Message::Fault(f) = m {
                        at.push((t, f.code));
                    }
                }
            }
            at
        };
        // Silence trips the watchdog at 51 ms; the heartbeats after do not clear a fault.
        for t in (1000..=51_000u64).step_by(1000) {
            e.step(t);
        }
        assert_eq!(e.state(), DeviceState::Fault(FaultCode::WATCHDOG));
        drain(&mut e, 51_000);
        let repeats = faults_until(&mut e, 52_000, 400_000);
        let w = FaultCode::WATCHDOG;
        assert_eq!(
            repeats,
            vec![(151_000, w), (251_000, w), (351_000, w)],
            "every {FAULT_REPEAT_MS} ms after the first"
        );
        // An Enable refused in fault answers at once and restarts the interval.
        e.on_input(380_000, &frame(&Message::Enable), false);
        assert_eq!(
            drain(&mut e, 380_000),
            vec![Message::Fault(Fault { code: w })]
        );
        assert_eq!(faults_until(&mut e, 381_000, 480_000), vec![(480_000, w)]);
        e.on_input(481_000, &frame(&Message::Disable), false);
        assert!(faults_until(&mut e, 482_000, 900_000).is_empty(), "cleared");
    }

    #[test]
    fn a_lost_fault_frame_leaves_the_status_and_the_repeat_to_tell_the_host() {
        let mut e = enabled(EngineConfig {
            faults: FaultInjection {
                fault_after_us: Some(10_000),
                fault_code: FaultCode(7),
                lose_fault_frame: true,
                ..FaultInjection::default()
            },
            ..config()
        });
        let mut out = Vec::new();
        for t in (1000..=120_000u64).step_by(1000) {
            e.on_input(t, &command(t / 1000, 0.1), false);
            e.step(t);
            out.extend(drain(&mut e, t).into_iter().map(|m| (t, m)));
        }
        let first_fault_status = out.iter().find_map(|(t, m)| match m {
            Message::Measurement(m) if m.status & status::FAULT != 0 => Some(*t),
            _ => None,
        });
        assert_eq!(first_fault_status, Some(10_000));
        let faults: Vec<_> = out
            .iter()
            .filter(|(_, m)| matches!(m, Message::Fault(_)))
            .collect();
        assert_eq!(
            faults,
            vec![&(110_000, Message::Fault(Fault { code: FaultCode(7) }))]
        );
    }

    #[test]
    fn enable_disable_and_fault_follow_the_state_machine() {
        let mut e = enabled(config());
        e.on_input(1, &command(1, 9.0), false);
        assert_eq!(e.torque_nm(), 2.0, "clamped to the limit");
        e.step(1000);
        let Some(Message::Measurement(m)) = drain(&mut e, 1000).pop() else {
            panic!()
        };
        assert_eq!(m.status, status::ENABLED | status::CLAMPED);
        e.step(2000);
        let Some(Message::Measurement(m)) = drain(&mut e, 2000).pop() else {
            panic!()
        };
        assert_eq!(m.status & status::STALE, status::STALE, "no new command");
        e.on_input(2100, &command(2, f32::NAN), false);
        assert_eq!(e.torque_nm(), 0.0, "NaN is applied as zero");
        e.on_input(2200, &frame(&Message::Disable), false);
        assert_eq!((e.state(), e.torque_nm()), (DeviceState::Disabled, 0.0));
        e.on_input(2300, &command(3, 1.0), false);
        assert_eq!(e.torque_nm(), 0.0, "commands are ignored while disabled");
        // Fault: Enable is refused with the fault again; Disable or HelloRequest clear it.
        let mut e = enabled(EngineConfig {
            faults: FaultInjection {
                fault_after_us: Some(5000),
                fault_code: FaultCode::OVERCURRENT,
                ..FaultInjection::default()
            },
            ..config()
        });
        e.on_input(4000, &command(1, 1.0), false);
        e.step(5000);
        let fault = Message::Fault(Fault {
            code: FaultCode::OVERCURRENT,
        });
        assert!(drain(&mut e, 5000).contains(&fault));
        assert_eq!(e.state(), DeviceState::Fault(FaultCode::OVERCURRENT));
        e.on_input(5100, &frame(&Message::Enable), false);
        assert_eq!(drain(&mut e, 5100), vec![fault]);
        assert_eq!(e.state(), DeviceState::Fault(FaultCode::OVERCURRENT));
        e.on_input(5200, &frame(&Message::HelloRequest), false);
        assert_eq!(e.state(), DeviceState::Disabled);
        e.step(6000);
        assert_eq!(
            e.state(),
            DeviceState::Disabled,
            "the injected fault fires once"
        );
        e.on_input(6100, &frame(&Message::Enable), false);
        assert_eq!(e.state(), DeviceState::Enabled);
    }

    #[test]
    fn the_pendulum_is_held_until_enabled_and_a_hello_request_puts_it_back() {
        let mut e = Engine::new(&presets::table1(), config());
        let x0 = e.plant_state();
        e.on_input(0, &frame(&Message::HelloRequest), true);
        for t in 0..500u64 {
            e.step(t * 1000);
        }
        assert_eq!(
            e.plant_state(),
            x0,
            "held while disabled before the first enable"
        );
        e.on_input(500_000, &frame(&Message::Enable), false);
        for t in 500..600u64 {
            e.on_input(
                t * 1000,
                &frame(&Message::Heartbeat(Heartbeat { seq: 0 })),
                false,
            );
            e.step(t * 1000);
        }
        // Released with zero torque, the upright start falls: link 1 drops.
        assert!(e.plant_state()[0] < x0[0] - 0.01, "{:?}", e.plant_state());
        e.on_input(600_000, &frame(&Message::Disable), false);
        e.step(601_000);
        assert_ne!(e.plant_state(), x0, "disable does not reset the physics");
        e.on_input(602_000, &frame(&Message::HelloRequest), false);
        e.step(603_000);
        assert_eq!(e.plant_state(), x0);
    }

    #[test]
    fn measurements_are_quantized_relative_encoder_counts() {
        let mut e = Engine::new(&presets::table1(), config());
        e.on_input(0, &frame(&Message::HelloRequest), true);
        e.step(0);
        let Some(Message::Measurement(m)) = drain(&mut e, 0).pop() else {
            panic!()
        };
        // Table 1 starts at θ1 = π/4, θ2 = π/2: 512 counts, and link 2 is π/4 beyond link 1.
        assert_eq!(m.counts, [512, 512]);
        // A coarse encoder rounds to its step: 16 counts per turn, 22.5° each.
        let mut coarse = Engine::new(
            &presets::table1(),
            EngineConfig {
                counts_per_rev: [16, 10],
                ..config()
            },
        );
        coarse.on_input(0, &frame(&Message::HelloRequest), true);
        coarse.step(0);
        let Some(Message::Measurement(m)) = drain(&mut coarse, 0).pop() else {
            panic!()
        };
        // π/4 → 2 of 16; π/4 → 1.25 of 10 → 1.
        assert_eq!(m.counts, [2, 1]);
    }

    #[test]
    fn noise_is_seeded_and_in_counts_of_the_configured_sigma() {
        let run = |seed| {
            let mut e = Engine::new(
                &presets::table1(),
                EngineConfig {
                    noise_std_rad: 0.01,
                    seed,
                    ..config()
                },
            );
            e.on_input(0, &frame(&Message::HelloRequest), true);
            drain(&mut e, 0);
            (0..200)
                .map(|_| {
                    // The state the step is about to measure (it integrates after).
                    let x = e.plant_state();
                    e.step(0);
                    let Some(Message::Measurement(m)) = drain(&mut e, 0).pop() else {
                        panic!()
                    };
                    f64::from(m.counts[0]) - x[0] * 4096.0 / TAU
                })
                .collect::<Vec<f64>>()
        };
        let a = run(5);
        assert_eq!(a, run(5), "a seed names the noise");
        assert_ne!(a, run(6));
        let sd = (a.iter().map(|d| d * d).sum::<f64>() / a.len() as f64).sqrt();
        // 0.01 rad is 6.5 counts of 4096; quantization adds 0.29.
        assert!((4.5..9.0).contains(&sd), "{sd}");
    }

    #[test]
    fn injected_drops_delays_and_stops_are_seeded() {
        let faults = FaultInjection {
            drop_pct: 30.0,
            delay_us: 2000,
            jitter_us: 3000,
            stop_after_us: Some(100_000),
            ..FaultInjection::default()
        };
        let run = || {
            let mut e = Engine::new(
                &presets::table1(),
                EngineConfig {
                    faults: faults.clone(),
                    ..config()
                },
            );
            let mut got = Vec::new();
            for t in (0..200_000u64).step_by(1000) {
                e.on_input(t, &frame(&Message::Heartbeat(Heartbeat { seq: 0 })), t == 0);
                e.step(t);
                while let Some((f, n)) = e.poll_output(t) {
                    got.push((t, f[..n].to_vec()));
                }
            }
            (got, e.stats())
        };
        let (a, stats) = run();
        assert_eq!(a, run().0, "same seed, same frames at the same times");
        // ~200 frames offered in the first 100 ms (heartbeat echo + measurement per ms),
        // 30 % dropped each way, none sent after the stop but the delayed tail (5 ms).
        assert!((80..170).contains(&a.len()), "{}", a.len());
        assert!(a.iter().all(|(t, _)| *t < 105_000));
        assert!(a[0].0 >= 2000, "nothing leaves before its 2 ms delay");
        assert!(stats.dropped > 30, "{stats:?}");
        let ms: Vec<u32> = a
            .iter()
            .filter_map(|(_, f)| match decode(f) {
                Ok(Message::Measurement(m)) => Some(m.seq),
                _ => None,
            })
            .collect();
        assert!(
            ms.windows(2).any(|w| w[1] < w[0]),
            "jitter reorders some frames"
        );
    }

    #[test]
    fn corruption_flips_bits_the_host_detects() {
        let mut e = Engine::new(
            &presets::table1(),
            EngineConfig {
                faults: FaultInjection {
                    corrupt_pct: 100.0,
                    ..FaultInjection::default()
                },
                ..config()
            },
        );
        e.on_input(0, &frame(&Message::HelloRequest), true);
        for t in 0..50 {
            e.step(t);
        }
        let mut n = 0;
        while let Some((f, len)) = e.poll_output(100) {
            assert!(decode(&f[..len]).is_err());
            n += 1;
        }
        assert_eq!(n, 51);
        assert_eq!(e.stats().corrupted, 51);
    }
}
