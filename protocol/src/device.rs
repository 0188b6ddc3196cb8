//! The device wire protocol: the small binary link between the lab and a pendulum rig (or
//! the CLI's emulator), over UDP or a serial port. `protocol/DEVICE.md` is the spec a
//! firmware author follows; this module is its reference implementation.
//!
//! A frame on the wire is `0x00, COBS(payload ‖ CRC-32), 0x00`, where the payload is
//! `[version u8][type u8][fields, little-endian]` and the CRC is CRC-32/ISO-HDLC (the
//! zlib/Ethernet CRC: poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF, check value
//! 0xCBF43926) over the payload, appended little-endian. The leading `0x00` makes a
//! receiver drop whatever partial frame it held (a reset mid-frame, line noise) before the
//! frame starts, so garbage costs only itself, never the next frame.
//!
//! No I/O, no allocation: [`encode`] writes into a caller's buffer, [`decode`] reads one
//! frame, and [`FrameDecoder`] turns a byte stream into messages with a fixed buffer.

use std::fmt;

/// The protocol version carried in every frame's first payload byte.
pub const PROTOCOL_VERSION: u8 = 1;

/// Bytes of CRC after the payload.
pub const CRC_LEN: usize = 4;

/// Longest payload (version, type and fields) a receiver accepts (bytes). The largest
/// message today (`Hello`) is 24; the rest is room for later versions.
pub const MAX_PAYLOAD_LEN: usize = 60;

/// Longest COBS-encoded body (payload and CRC), without delimiters (bytes).
pub const MAX_ENCODED_LEN: usize = cobs::max_encoding_length(MAX_PAYLOAD_LEN + CRC_LEN);

/// Longest frame on the wire, with its two `0x00` delimiters (bytes). A run of more
/// non-zero bytes than [`MAX_ENCODED_LEN`] is an [`DeviceCodecError::Oversize`] frame.
pub const MAX_FRAME_LEN: usize = MAX_ENCODED_LEN + 2;

/// Shortest payload: version and type.
const HEADER_LEN: usize = 2;

/// The range a device's watchdog timeout must lie in (ms). The lower bound is twice
/// [`HOST_FEED_INTERVAL_MS`], so a host that keeps to its interval never trips a device
/// whose timeout it cannot read (version 1's `Hello` does not carry it).
pub const WATCHDOG_TIMEOUT_MS: std::ops::RangeInclusive<u32> = 20..=250;

/// The watchdog timeout a device uses unless its builder chose another in
/// [`WATCHDOG_TIMEOUT_MS`] (ms).
pub const WATCHDOG_DEFAULT_MS: u32 = 50;

/// The longest a host may leave an enabled device without a `Command` or `Heartbeat`
/// (ms); idle hosts send a `Heartbeat` at this interval.
pub const HOST_FEED_INTERVAL_MS: u32 = 10;

/// A device streams measurements while it has received a valid frame within this long
/// (ms).
pub const HOST_TIMEOUT_MS: u32 = 1000;

/// A device in fault sends its `Fault` again at this interval (ms), so a host that lost
/// the first one still learns the code.
pub const FAULT_REPEAT_MS: u32 = 100;

/// CRC-32/ISO-HDLC, the zlib/Ethernet CRC (check value 0xCBF43926).
const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The message type byte (payload offset 1).
pub mod msg_type {
    /// Host → device: "who are you?"; the device answers [`HELLO`] and goes to disabled.
    pub const HELLO_REQUEST: u8 = 0x01;
    /// Device → host: identity and limits.
    pub const HELLO: u8 = 0x02;
    /// Device → host: encoder counts and status, every period.
    pub const MEASUREMENT: u8 = 0x10;
    /// Host → device: the torque to hold until the next command.
    pub const COMMAND: u8 = 0x20;
    /// Both ways: keeps the watchdog fed; the device echoes the host's.
    pub const HEARTBEAT: u8 = 0x30;
    /// Host → device: arm the motor (disabled → enabled).
    pub const ENABLE: u8 = 0x40;
    /// Host → device: torque to zero (any state → disabled).
    pub const DISABLE: u8 = 0x41;
    /// Device → host: the device tripped (watchdog, overcurrent, …).
    pub const FAULT: u8 = 0x50;
}

/// Device → host: who the device is and what it can do. Sent in answer to a
/// [`Message::HelloRequest`] (and by the emulator on the first packet of a host).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hello {
    /// Firmware version, packed `major << 16 | minor << 8 | patch`.
    pub firmware_version: u32,
    /// The device's own identifier (serial number), stable across resets.
    pub device_id: u32,
    /// Encoder counts per revolution of joint O (θ1) and joint A (θ2).
    pub counts_per_rev: [u32; 2],
    /// Largest torque the device applies (N·m); it clamps commands to ±this.
    pub torque_limit_nm: f32,
    /// The rate the device measures at (Hz, ≥ 1): one [`Measurement`] per period of
    /// 1/this, a rate the device chooses and keeps from power-up on.
    pub max_rate_hz: u16,
}

/// Bits of [`Measurement::status`].
pub mod status {
    /// The motor is armed: the last command's torque is applied.
    pub const ENABLED: u16 = 1 << 0;
    /// The device is in fault: torque is zero until a `HelloRequest` or `Disable`.
    pub const FAULT: u16 = 1 << 1;
    /// Enabled, and the torque held when the encoders were latched (the latest command's)
    /// was clamped to the device's limit.
    pub const CLAMPED: u16 = 1 << 2;
    /// Enabled, and no command arrived since the previous measurement was latched: the
    /// torque held is older than one period (zero, right after `Enable`).
    pub const STALE: u16 = 1 << 3;
}

/// Device → host, every period: what the encoders read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Measurement {
    /// 0 at power-up, then one more per measurement (wraps); a gap is a lost frame. Only
    /// power-up resets it, never a `HelloRequest`.
    pub seq: u32,
    /// The device's monotonic clock when the encoders were latched (µs since power-up;
    /// never reset otherwise).
    pub device_time_us: u64,
    /// Raw encoder counts of joint O (θ1) and joint A (θ2), multi-turn, signed.
    pub counts: [i32; 2],
    /// [`status`] bits.
    pub status: u16,
}

/// Host → device: the torque to apply and hold until the next command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Increments by one per command (wraps).
    pub seq: u32,
    /// The control step k this torque answers (the host's period index).
    pub k: u64,
    /// Motor torque (N·m); the device clamps it to its limit and treats a non-finite value
    /// as zero.
    pub torque_nm: f32,
    /// Reserved: send 0; devices ignore bits they do not know.
    pub flags: u16,
}

/// Both ways: proof of life. The device answers each host heartbeat with the same `seq`,
/// so the host can measure the round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    /// The sender's heartbeat counter (echoed by the device).
    pub seq: u32,
}

/// Why a device faulted. Codes the host does not know are kept as numbers, so a newer
/// firmware's codes still decode; they display as `code N`.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct FaultCode(pub u16);

impl FaultCode {
    /// No command or heartbeat arrived within the device's watchdog timeout.
    pub const WATCHDOG: FaultCode = FaultCode(1);
    /// The motor driver measured too much current.
    pub const OVERCURRENT: FaultCode = FaultCode(2);
    /// A joint reached its travel limit (end stop, cable wrap).
    pub const LIMIT: FaultCode = FaultCode(3);
    /// A firmware error (bad state, failed self-test).
    pub const INTERNAL: FaultCode = FaultCode(4);

    /// Every named code, in code order.
    pub const NAMED: [FaultCode; 4] = [
        FaultCode::WATCHDOG,
        FaultCode::OVERCURRENT,
        FaultCode::LIMIT,
        FaultCode::INTERNAL,
    ];

    /// The code's name (`watchdog`, `overcurrent`, `limit`, `internal`), if it has one.
    pub fn name(self) -> Option<&'static str> {
        Some(match self {
            FaultCode::WATCHDOG => "watchdog",
            FaultCode::OVERCURRENT => "overcurrent",
            FaultCode::LIMIT => "limit",
            FaultCode::INTERNAL => "internal",
            _ => return None,
        })
    }

    /// The code with this name, as [`FaultCode::name`] spells it.
    pub fn from_name(name: &str) -> Option<FaultCode> {
        FaultCode::NAMED
            .into_iter()
            .find(|c| c.name() == Some(name))
    }

    /// A code as a person writes it: a name (`overcurrent`), a number (`7`), or the
    /// [`Display`](fmt::Display) form of an unnamed one (`code 7`). Code 0 is not a fault.
    pub fn parse(text: &str) -> Option<FaultCode> {
        let text = text.trim();
        if let Some(code) = FaultCode::from_name(text) {
            return Some(code);
        }
        let number = text.strip_prefix("code ").unwrap_or(text);
        number
            .parse::<u16>()
            .ok()
            .filter(|&n| n != 0)
            .map(FaultCode)
    }
}

impl fmt::Display for FaultCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => f.write_str(n),
            None => write!(f, "code {}", self.0),
        }
    }
}

impl fmt::Debug for FaultCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "FaultCode({self})")
    }
}

/// Device → host: the device tripped; torque is zero and it stays in fault until a
/// `HelloRequest` or `Disable`, sending this again every [`FAULT_REPEAT_MS`] meanwhile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    /// Why.
    pub code: FaultCode,
}

/// Every message of the device protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// Host → device: asks for a [`Hello`] and resets the device to disabled.
    HelloRequest,
    /// Device → host: identity and limits.
    Hello(Hello),
    /// Device → host: encoder counts, every period.
    Measurement(Measurement),
    /// Host → device: torque.
    Command(Command),
    /// Both ways: proof of life.
    Heartbeat(Heartbeat),
    /// Host → device: arm the motor.
    Enable,
    /// Host → device: torque to zero, disarm.
    Disable,
    /// Device → host: the device tripped.
    Fault(Fault),
}

impl Message {
    /// The type byte.
    pub fn type_byte(&self) -> u8 {
        match self {
            Message::HelloRequest => msg_type::HELLO_REQUEST,
            Message::Hello(_) => msg_type::HELLO,
            Message::Measurement(_) => msg_type::MEASUREMENT,
            Message::Command(_) => msg_type::COMMAND,
            Message::Heartbeat(_) => msg_type::HEARTBEAT,
            Message::Enable => msg_type::ENABLE,
            Message::Disable => msg_type::DISABLE,
            Message::Fault(_) => msg_type::FAULT,
        }
    }

    /// A short name for logs (`hello`, `measurement`, …).
    pub fn name(&self) -> &'static str {
        type_name(self.type_byte()).unwrap_or("unknown")
    }
}

/// The name of a type byte, if the protocol defines it.
fn type_name(t: u8) -> Option<&'static str> {
    Some(match t {
        msg_type::HELLO_REQUEST => "hello_request",
        msg_type::HELLO => "hello",
        msg_type::MEASUREMENT => "measurement",
        msg_type::COMMAND => "command",
        msg_type::HEARTBEAT => "heartbeat",
        msg_type::ENABLE => "enable",
        msg_type::DISABLE => "disable",
        msg_type::FAULT => "fault",
        _ => return None,
    })
}

/// The payload length (version, type and fields) of each message type: the one table the
/// encoder, the decoder and DEVICE.md's layouts agree on.
pub fn payload_len(t: u8) -> Option<usize> {
    Some(
        HEADER_LEN
            + match t {
                msg_type::HELLO_REQUEST | msg_type::ENABLE | msg_type::DISABLE => 0,
                msg_type::HELLO => 4 + 4 + 4 + 4 + 4 + 2,
                msg_type::MEASUREMENT => 4 + 8 + 4 + 4 + 2,
                msg_type::COMMAND => 4 + 8 + 4 + 2,
                msg_type::HEARTBEAT => 4,
                msg_type::FAULT => 2,
                _ => return None,
            },
    )
}

/// Why a frame could not be encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DeviceCodecError {
    /// The CRC over the payload does not match the frame's: the frame was corrupted.
    #[error("bad CRC: frame says {expected:#010x}, payload gives {actual:#010x}")]
    BadCrc {
        /// The CRC carried by the frame.
        expected: u32,
        /// The CRC computed over the received payload.
        actual: u32,
    },
    /// The bytes between two delimiters are not valid COBS.
    #[error("bad COBS encoding")]
    BadCobs,
    /// The type byte is not one this protocol version defines.
    #[error("unknown message type {0:#04x}")]
    UnknownType(u8),
    /// The frame's protocol version is not [`PROTOCOL_VERSION`].
    #[error("protocol version {0}, expected {PROTOCOL_VERSION}")]
    BadVersion(u8),
    /// The payload is too short for a header and CRC, or not its type's length.
    #[error("wrong length for {name}: {actual} payload bytes, expected {expected}")]
    WrongLength {
        /// The message type's name, or `frame` when the frame is shorter than a header.
        name: &'static str,
        /// The payload bytes the type needs.
        expected: usize,
        /// The payload bytes received.
        actual: usize,
    },
    /// More bytes between delimiters than [`MAX_ENCODED_LEN`]; they were discarded.
    #[error("oversize frame: more than {max} bytes before a delimiter")]
    Oversize {
        /// The limit ([`MAX_ENCODED_LEN`]).
        max: usize,
    },
    /// The output buffer cannot hold the encoded frame.
    #[error("buffer too small: {needed} bytes needed, {available} available")]
    BufferTooSmall {
        /// The frame's length.
        needed: usize,
        /// The buffer's length.
        available: usize,
    },
}

/// Little-endian field writer over a fixed payload buffer.
struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) {
        self.buf[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
    }
}

/// Little-endian field reader; the caller has checked the length, so reads are in bounds.
struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

/// Writes the payload (version, type, fields) of `msg` and returns its length.
fn write_payload(msg: &Message, buf: &mut [u8; MAX_PAYLOAD_LEN]) -> usize {
    let mut w = Writer { buf, at: 0 };
    w.put(&[PROTOCOL_VERSION, msg.type_byte()]);
    match msg {
        Message::HelloRequest | Message::Enable | Message::Disable => {}
        Message::Hello(h) => {
            w.put(&h.firmware_version.to_le_bytes());
            w.put(&h.device_id.to_le_bytes());
            w.put(&h.counts_per_rev[0].to_le_bytes());
            w.put(&h.counts_per_rev[1].to_le_bytes());
            w.put(&h.torque_limit_nm.to_le_bytes());
            w.put(&h.max_rate_hz.to_le_bytes());
        }
        Message::Measurement(m) => {
            w.put(&m.seq.to_le_bytes());
            w.put(&m.device_time_us.to_le_bytes());
            w.put(&m.counts[0].to_le_bytes());
            w.put(&m.counts[1].to_le_bytes());
            w.put(&m.status.to_le_bytes());
        }
        Message::Command(c) => {
            w.put(&c.seq.to_le_bytes());
            w.put(&c.k.to_le_bytes());
            w.put(&c.torque_nm.to_le_bytes());
            w.put(&c.flags.to_le_bytes());
        }
        Message::Heartbeat(h) => w.put(&h.seq.to_le_bytes()),
        Message::Fault(f) => w.put(&f.code.0.to_le_bytes()),
    }
    w.at
}

/// Reads a payload (version, type, fields; CRC already checked and removed).
fn read_payload(payload: &[u8]) -> Result<Message, DeviceCodecError> {
    let &[version, t, ..] = payload else {
        return Err(DeviceCodecError::WrongLength {
            name: "frame",
            expected: HEADER_LEN,
            actual: payload.len(),
        });
    };
    if version != PROTOCOL_VERSION {
        return Err(DeviceCodecError::BadVersion(version));
    }
    let (Some(expected), Some(name)) = (payload_len(t), type_name(t)) else {
        return Err(DeviceCodecError::UnknownType(t));
    };
    if payload.len() != expected {
        return Err(DeviceCodecError::WrongLength {
            name,
            expected,
            actual: payload.len(),
        });
    }
    let mut r = Reader {
        buf: payload,
        at: HEADER_LEN,
    };
    Ok(match t {
        msg_type::HELLO_REQUEST => Message::HelloRequest,
        msg_type::ENABLE => Message::Enable,
        msg_type::DISABLE => Message::Disable,
        msg_type::HELLO => Message::Hello(Hello {
            firmware_version: r.u32(),
            device_id: r.u32(),
            counts_per_rev: [r.u32(), r.u32()],
            torque_limit_nm: r.f32(),
            max_rate_hz: r.u16(),
        }),
        msg_type::MEASUREMENT => Message::Measurement(Measurement {
            seq: r.u32(),
            device_time_us: r.u64(),
            counts: [r.i32(), r.i32()],
            status: r.u16(),
        }),
        msg_type::COMMAND => Message::Command(Command {
            seq: r.u32(),
            k: r.u64(),
            torque_nm: r.f32(),
            flags: r.u16(),
        }),
        msg_type::HEARTBEAT => Message::Heartbeat(Heartbeat { seq: r.u32() }),
        msg_type::FAULT => Message::Fault(Fault {
            code: FaultCode(r.u16()),
        }),
        // payload_len() answered, so t is one of the types above.
        other => return Err(DeviceCodecError::UnknownType(other)),
    })
}

/// The payload of `msg` followed by its CRC (little-endian), and the total length.
fn body(msg: &Message) -> ([u8; MAX_PAYLOAD_LEN + CRC_LEN], usize) {
    let mut payload = [0u8; MAX_PAYLOAD_LEN];
    let n = write_payload(msg, &mut payload);
    let mut body = [0u8; MAX_PAYLOAD_LEN + CRC_LEN];
    body[..n].copy_from_slice(&payload[..n]);
    body[n..n + CRC_LEN].copy_from_slice(&CRC32.checksum(&payload[..n]).to_le_bytes());
    (body, n + CRC_LEN)
}

/// Encodes `msg` as one frame (`0x00`, COBS body, `0x00`) into `out` and returns the
/// frame's length; [`MAX_FRAME_LEN`] bytes always suffice.
pub fn encode(msg: &Message, out: &mut [u8]) -> Result<usize, DeviceCodecError> {
    let (body, n) = body(msg);
    let mut encoded = [0u8; MAX_ENCODED_LEN];
    let len = cobs::encode(&body[..n], &mut encoded);
    let needed = len + 2;
    if out.len() < needed {
        return Err(DeviceCodecError::BufferTooSmall {
            needed,
            available: out.len(),
        });
    }
    out[0] = 0;
    out[1..=len].copy_from_slice(&encoded[..len]);
    out[len + 1] = 0;
    Ok(needed)
}

/// Encodes `msg` into a fixed array (no buffer to size): the frame is `buf[..len]`.
pub fn encode_array(msg: &Message) -> ([u8; MAX_FRAME_LEN], usize) {
    let mut buf = [0u8; MAX_FRAME_LEN];
    // MAX_FRAME_LEN bytes hold every message's frame, so this cannot fail; the fallback
    // length 0 is an empty frame, which receivers ignore.
    let len = encode(msg, &mut buf).unwrap_or(0);
    (buf, len)
}

/// The payload and CRC of `msg` before COBS: what DEVICE.md's worked example shows.
pub fn payload_with_crc(msg: &Message, out: &mut [u8]) -> Result<usize, DeviceCodecError> {
    let (body, n) = body(msg);
    let Some(dst) = out.get_mut(..n) else {
        return Err(DeviceCodecError::BufferTooSmall {
            needed: n,
            available: out.len(),
        });
    };
    dst.copy_from_slice(&body[..n]);
    Ok(n)
}

/// Decodes the COBS body in `buf` in place and checks it: COBS, CRC, version, type,
/// length, fields.
fn decode_in_place(buf: &mut [u8]) -> Result<Message, DeviceCodecError> {
    let report = cobs::decode_in_place_report(buf).map_err(|_| DeviceCodecError::BadCobs)?;
    let body = &buf[..report.frame_size()];
    if body.len() < HEADER_LEN + CRC_LEN {
        return Err(DeviceCodecError::WrongLength {
            name: "frame",
            expected: HEADER_LEN,
            actual: body.len().saturating_sub(CRC_LEN),
        });
    }
    let (payload, crc) = body.split_at(body.len() - CRC_LEN);
    let mut crc_bytes = [0u8; CRC_LEN];
    crc_bytes.copy_from_slice(crc);
    let expected = u32::from_le_bytes(crc_bytes);
    let actual = CRC32.checksum(payload);
    if expected != actual {
        return Err(DeviceCodecError::BadCrc { expected, actual });
    }
    read_payload(payload)
}

/// Decodes exactly one frame: its COBS bytes, with or without the surrounding `0x00`
/// delimiters (one each side at most). Use [`FrameDecoder`] for a stream.
pub fn decode(frame: &[u8]) -> Result<Message, DeviceCodecError> {
    let frame = frame.strip_prefix(&[0]).unwrap_or(frame);
    let frame = frame.strip_suffix(&[0]).unwrap_or(frame);
    if frame.len() > MAX_ENCODED_LEN {
        return Err(DeviceCodecError::Oversize {
            max: MAX_ENCODED_LEN,
        });
    }
    if frame.contains(&0) {
        // A delimiter inside: more than one frame, or a frame that is not COBS.
        return Err(DeviceCodecError::BadCobs);
    }
    let mut buf = [0u8; MAX_ENCODED_LEN];
    buf[..frame.len()].copy_from_slice(frame);
    decode_in_place(&mut buf[..frame.len()])
}

/// What a [`FrameDecoder`] has seen: frames and errors by kind, since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Bytes fed.
    pub bytes: u64,
    /// Frames decoded into a message.
    pub frames: u64,
    /// [`DeviceCodecError::BadCrc`] frames.
    pub bad_crc: u64,
    /// [`DeviceCodecError::BadCobs`] frames.
    pub bad_cobs: u64,
    /// [`DeviceCodecError::UnknownType`] frames.
    pub unknown_type: u64,
    /// [`DeviceCodecError::BadVersion`] frames.
    pub bad_version: u64,
    /// [`DeviceCodecError::WrongLength`] frames.
    pub wrong_length: u64,
    /// [`DeviceCodecError::Oversize`] runs.
    pub oversize: u64,
}

impl DecoderStats {
    /// Every frame that was not decoded, whatever the reason.
    pub fn errors(&self) -> u64 {
        self.bad_crc
            + self.bad_cobs
            + self.unknown_type
            + self.bad_version
            + self.wrong_length
            + self.oversize
    }

    fn count(&mut self, e: &DeviceCodecError) {
        match e {
            DeviceCodecError::BadCrc { .. } => self.bad_crc += 1,
            DeviceCodecError::BadCobs => self.bad_cobs += 1,
            DeviceCodecError::UnknownType(_) => self.unknown_type += 1,
            DeviceCodecError::BadVersion(_) => self.bad_version += 1,
            DeviceCodecError::WrongLength { .. } => self.wrong_length += 1,
            DeviceCodecError::Oversize { .. } => self.oversize += 1,
            // Never produced by decoding; counted nowhere.
            DeviceCodecError::BufferTooSmall { .. } => {}
        }
    }
}

/// A streaming decoder: feed it byte chunks as they arrive (any split, any garbage) and it
/// yields each frame's message or error. Memory is one fixed frame buffer: an oversize run
/// is discarded up to the next delimiter and reported once, then decoding resumes.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    /// The current frame's COBS bytes so far.
    buf: [u8; MAX_ENCODED_LEN],
    /// How many bytes of `buf` are used.
    len: usize,
    /// The current frame outgrew `buf`: drop bytes until the next delimiter.
    discarding: bool,
    /// Counters, since the decoder was made.
    stats: DecoderStats,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// An empty decoder, waiting for the first delimiter or frame byte.
    pub fn new() -> Self {
        Self {
            buf: [0; MAX_ENCODED_LEN],
            len: 0,
            discarding: false,
            stats: DecoderStats::default(),
        }
    }

    /// Frames and errors so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes of a frame in progress (held until its delimiter arrives).
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Feeds `bytes`; the iterator yields one result per frame completed in them. Bytes
    /// the iterator was not driven over stay unfed: drive it to the end.
    pub fn feed<'a>(&'a mut self, bytes: &'a [u8]) -> Feed<'a> {
        Feed {
            decoder: self,
            input: bytes,
        }
    }

    /// Takes one byte; a result when it completes a frame.
    fn push(&mut self, byte: u8) -> Option<Result<Message, DeviceCodecError>> {
        self.stats.bytes += 1;
        if byte != 0 {
            if self.discarding {
                return None;
            }
            if self.len == MAX_ENCODED_LEN {
                self.discarding = true;
                self.len = 0;
                let e = DeviceCodecError::Oversize {
                    max: MAX_ENCODED_LEN,
                };
                self.stats.count(&e);
                return Some(Err(e));
            }
            self.buf[self.len] = byte;
            self.len += 1;
            return None;
        }
        // A delimiter: the end of an oversize run, an empty frame (leading delimiter,
        // padding), or a frame to decode.
        let len = std::mem::take(&mut self.len);
        if std::mem::take(&mut self.discarding) || len == 0 {
            return None;
        }
        let result = decode_in_place(&mut self.buf[..len]);
        match &result {
            Ok(_) => self.stats.frames += 1,
            Err(e) => self.stats.count(e),
        }
        Some(result)
    }
}

/// The frames completed by one [`FrameDecoder::feed`] chunk.
#[derive(Debug)]
pub struct Feed<'a> {
    decoder: &'a mut FrameDecoder,
    input: &'a [u8],
}

impl Iterator for Feed<'_> {
    type Item = Result<Message, DeviceCodecError>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some((&byte, rest)) = self.input.split_first() {
            self.input = rest;
            if let Some(result) = self.decoder.push(byte) {
                return Some(result);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests;
