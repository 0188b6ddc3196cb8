// Tests: a failed unwrap is a failed test, with its message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use proptest::prelude::*;

use super::*;

/// Finite f32s of every sign and magnitude (NaN is not equal to itself, so a round trip of
/// a NaN is checked bit for bit in its own test).
fn finite_f32() -> impl Strategy<Value = f32> {
    use proptest::num::f32;
    f32::POSITIVE | f32::NEGATIVE | f32::NORMAL | f32::SUBNORMAL | f32::ZERO
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        Just(Message::HelloRequest),
        (
            any::<u32>(),
            any::<u32>(),
            any::<[u32; 2]>(),
            finite_f32(),
            any::<u16>()
        )
            .prop_map(|(fw, id, cpr, lim, hz)| Message::Hello(Hello {
                firmware_version: fw,
                device_id: id,
                counts_per_rev: cpr,
                torque_limit_nm: lim,
                max_rate_hz: hz,
            })),
        (any::<u32>(), any::<u64>(), any::<[i32; 2]>(), any::<u16>()).prop_map(
            |(seq, t, counts, status)| Message::Measurement(Measurement {
                seq,
                device_time_us: t,
                counts,
                status,
            })
        ),
        (any::<u32>(), any::<u64>(), finite_f32(), any::<u16>()).prop_map(
            |(seq, k, torque_nm, flags)| Message::Command(Command {
                seq,
                k,
                torque_nm,
                flags,
            })
        ),
        any::<u32>().prop_map(|seq| Message::Heartbeat(Heartbeat { seq })),
        Just(Message::Enable),
        Just(Message::Disable),
        any::<u16>().prop_map(|c| Message::Fault(Fault { code: FaultCode(c) })),
    ]
}

fn frame(msg: &Message) -> Vec<u8> {
    let (buf, n) = encode_array(msg);
    buf[..n].to_vec()
}

/// Every Ok message a fresh decoder yields for `bytes` fed in one chunk.
fn decode_stream(bytes: &[u8]) -> (Vec<Message>, DecoderStats) {
    let mut d = FrameDecoder::new();
    let msgs = d.feed(bytes).filter_map(Result::ok).collect();
    (msgs, d.stats())
}

proptest! {
    #[test]
    fn every_message_round_trips_through_one_frame(msg in message()) {
        let f = frame(&msg);
        prop_assert!(f.len() <= MAX_FRAME_LEN);
        prop_assert_eq!(f[0], 0);
        prop_assert_eq!(f[f.len() - 1], 0);
        prop_assert!(!f[1..f.len() - 1].contains(&0), "COBS leaves no zero inside");
        prop_assert_eq!(decode(&f), Ok(msg));
        // Without delimiters too.
        prop_assert_eq!(decode(&f[1..f.len() - 1]), Ok(msg));
        // The payload length is the table's.
        let mut body = [0u8; MAX_PAYLOAD_LEN + CRC_LEN];
        let n = payload_with_crc(&msg, &mut body).unwrap();
        prop_assert_eq!(Some(n - CRC_LEN), payload_len(msg.type_byte()));
    }

    #[test]
    fn a_stream_split_anywhere_yields_every_message_in_order(
        msgs in prop::collection::vec(message(), 1..20),
        cuts in prop::collection::vec(any::<prop::sample::Index>(), 0..8),
    ) {
        let stream: Vec<u8> = msgs.iter().flat_map(frame).collect();
        let mut cuts: Vec<usize> = cuts.iter().map(|i| i.index(stream.len())).collect();
        cuts.sort_unstable();
        let mut d = FrameDecoder::new();
        let mut got = Vec::new();
        let mut from = 0;
        for at in cuts.into_iter().chain([stream.len()]) {
            got.extend(d.feed(&stream[from..at]));
            from = at;
        }
        prop_assert_eq!(got, msgs.iter().copied().map(Ok).collect::<Vec<_>>());
        prop_assert_eq!(d.stats().frames, msgs.len() as u64);
        prop_assert_eq!(d.stats().errors(), 0);
        prop_assert_eq!(d.pending(), 0);
    }

    #[test]
    fn every_single_bit_flip_is_detected_and_the_next_frame_survives(
        msg in message(),
        next in message(),
    ) {
        let f = frame(&msg);
        let good = frame(&next);
        for bit in 0..f.len() * 8 {
            let mut bad = f.clone();
            bad[bit / 8] ^= 1 << (bit % 8);
            // Alone: never a message, neither the original nor another one.
            prop_assert!(decode(&bad).is_err(), "bit {} of {:?} decoded", bit, msg);
            // In a stream: the corrupted frame yields no message and the next one decodes.
            let mut stream = bad.clone();
            stream.extend_from_slice(&good);
            let (got, stats) = decode_stream(&stream);
            prop_assert_eq!(&got, &vec![next], "bit {} of {:?}", bit, msg);
            // Flipping a delimiter's bit leaves the body intact behind a junk byte, so
            // every flip costs at least one counted error.
            prop_assert!(stats.errors() >= 1, "bit {}: {:?}", bit, stats);
        }
    }

    #[test]
    fn every_truncation_is_an_error_and_the_next_frame_survives(
        msg in message(),
        next in message(),
    ) {
        let f = frame(&msg);
        // Cut after the leading delimiter and before the trailing one (a reset mid-frame).
        for cut in 2..f.len() - 1 {
            prop_assert!(decode(&f[..cut]).is_err(), "cut at {}", cut);
            let mut stream = f[..cut].to_vec();
            stream.extend_from_slice(&frame(&next));
            let (got, stats) = decode_stream(&stream);
            prop_assert_eq!(got, vec![next]);
            prop_assert_eq!(stats.errors(), 1, "cut at {}", cut);
        }
    }

    #[test]
    fn garbage_between_frames_costs_no_valid_frame(
        msgs in prop::collection::vec(message(), 1..10),
        garbage in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..100), 10),
    ) {
        let mut stream = Vec::new();
        for (m, g) in msgs.iter().zip(&garbage) {
            stream.extend_from_slice(g);
            stream.extend_from_slice(&frame(m));
        }
        stream.extend_from_slice(&garbage[9]);
        let (got, _) = decode_stream(&stream);
        prop_assert_eq!(got, msgs);
    }

    #[test]
    fn oversize_runs_are_reported_once_and_decoding_recovers(
        extra in 1usize..1000,
        fill in 1u8..=255,
        next in message(),
    ) {
        let mut stream = vec![0u8];
        stream.extend(std::iter::repeat_n(fill, MAX_ENCODED_LEN + extra));
        stream.extend_from_slice(&frame(&next));
        let mut d = FrameDecoder::new();
        let got: Vec<_> = d.feed(&stream).collect();
        prop_assert_eq!(
            got,
            vec![Err(DeviceCodecError::Oversize { max: MAX_ENCODED_LEN }), Ok(next)]
        );
        prop_assert!(d.pending() <= MAX_ENCODED_LEN);
        prop_assert!(decode(&stream[..MAX_ENCODED_LEN + 2]).is_err());
    }
}

#[test]
fn the_largest_frame_fits_and_oversize_starts_one_byte_later() {
    let hello = Message::Hello(Hello {
        firmware_version: u32::MAX,
        device_id: u32::MAX,
        counts_per_rev: [u32::MAX; 2],
        torque_limit_nm: f32::MAX,
        max_rate_hz: u16::MAX,
    });
    assert_eq!(payload_len(msg_type::HELLO), Some(24));
    assert!(frame(&hello).len() <= MAX_FRAME_LEN);
    // A body of exactly MAX_ENCODED_LEN bytes is decoded (here: a COBS-valid body with a
    // wrong CRC); one byte more is oversize.
    let exact = vec![1u8; MAX_ENCODED_LEN];
    assert!(matches!(
        decode(&exact),
        Err(DeviceCodecError::WrongLength { .. } | DeviceCodecError::BadCrc { .. })
    ));
    let over = vec![1u8; MAX_ENCODED_LEN + 1];
    assert_eq!(
        decode(&over),
        Err(DeviceCodecError::Oversize {
            max: MAX_ENCODED_LEN
        })
    );
    let mut small = [0u8; 8];
    assert_eq!(
        encode(&hello, &mut small),
        Err(DeviceCodecError::BufferTooSmall {
            needed: frame(&hello).len(),
            available: 8
        })
    );
}

/// Frames a payload with a correct CRC, as a firmware of another version or with a bug
/// would: the decoder must name the problem, not just fail the CRC.
fn frame_raw(payload: &[u8]) -> Vec<u8> {
    let mut body = payload.to_vec();
    body.extend_from_slice(&CRC32.checksum(payload).to_le_bytes());
    let mut out = vec![0u8; cobs::max_encoding_length(body.len())];
    let n = cobs::encode(&body, &mut out);
    out.truncate(n);
    out
}

#[test]
fn well_formed_frames_with_bad_contents_name_the_problem() {
    assert_eq!(
        decode(&frame_raw(&[2, msg_type::ENABLE])),
        Err(DeviceCodecError::BadVersion(2))
    );
    assert_eq!(
        decode(&frame_raw(&[PROTOCOL_VERSION, 0x7f])),
        Err(DeviceCodecError::UnknownType(0x7f))
    );
    assert_eq!(
        decode(&frame_raw(&[
            PROTOCOL_VERSION,
            msg_type::HEARTBEAT,
            1,
            2,
            3
        ])),
        Err(DeviceCodecError::WrongLength {
            name: "heartbeat",
            expected: 6,
            actual: 5
        })
    );
    assert!(matches!(
        decode(&frame_raw(&[PROTOCOL_VERSION])),
        Err(DeviceCodecError::WrongLength { name: "frame", .. })
    ));
    // COBS that points past its end.
    assert_eq!(decode(&[5, 1, 2]), Err(DeviceCodecError::BadCobs));
    let mut d = FrameDecoder::new();
    let mut stream = frame_raw(&[2, msg_type::ENABLE]);
    stream.push(0);
    stream.extend_from_slice(&[5, 1, 2, 0]);
    assert_eq!(d.feed(&stream).count(), 2);
    assert_eq!(d.stats().bad_version, 1);
    assert_eq!(d.stats().bad_cobs, 1);
    assert_eq!(d.stats().frames, 0);
}

#[test]
fn a_nan_torque_round_trips_bit_for_bit() {
    let nan = f32::from_bits(0x7fc0_1234);
    let cmd = Message::Command(Command {
        seq: 1,
        k: 2,
        torque_nm: nan,
        flags: 0,
    });
    let Ok(Message::Command(c)) = decode(&frame(&cmd)) else {
        panic!("not a command")
    };
    assert_eq!(c.torque_nm.to_bits(), nan.to_bits());
}

#[test]
fn fault_codes_have_names_both_ways_and_unknown_codes_survive() {
    for code in FaultCode::NAMED {
        let name = code.name().unwrap();
        assert_eq!(FaultCode::from_name(name), Some(code));
    }
    assert_eq!(FaultCode::WATCHDOG.to_string(), "watchdog");
    assert_eq!(FaultCode(77).to_string(), "code 77");
    assert_eq!(FaultCode::from_name("melted"), None);
    let f = Message::Fault(Fault {
        code: FaultCode(77),
    });
    assert_eq!(decode(&frame(&f)), Ok(f));
}

#[test]
fn the_crc_is_crc32_iso_hdlc() {
    // The catalogue's check value: CRC of ASCII "123456789".
    assert_eq!(CRC32.checksum(b"123456789"), 0xCBF4_3926);
}

/// DEVICE.md's worked examples: each is a fenced block tagged `frame-example NAME` with
/// lines `payload: …`, `crc: …`, `frame: …` of hex bytes.
const DEVICE_MD: &str = include_str!("../../DEVICE.md");

fn example(name: &str) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let tag = format!("```frame-example {name}\n");
    let start = DEVICE_MD
        .find(&tag)
        .unwrap_or_else(|| panic!("DEVICE.md has no {tag:?}"))
        + tag.len();
    let block = &DEVICE_MD[start..start + DEVICE_MD[start..].find("```").unwrap()];
    let line = |key: &str| -> Vec<u8> {
        let l = block
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{key}:")))
            .unwrap_or_else(|| panic!("example {name} has no {key}: line"));
        l.split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    };
    (line("payload"), line("crc"), line("frame"))
}

fn check_example(name: &str, msg: &Message) {
    let (payload, crc, frame_hex) = example(name);
    let mut body = [0u8; MAX_PAYLOAD_LEN + CRC_LEN];
    let n = payload_with_crc(msg, &mut body).unwrap();
    assert_eq!(&body[..n - CRC_LEN], &payload[..], "{name}: payload");
    assert_eq!(&body[n - CRC_LEN..n], &crc[..], "{name}: crc");
    assert_eq!(frame(msg), frame_hex, "{name}: frame");
    assert_eq!(decode(&frame_hex), Ok(*msg));
}

#[test]
fn device_md_examples_are_exactly_what_the_encoder_produces() {
    check_example(
        "command",
        &Message::Command(Command {
            seq: 1,
            k: 1000,
            torque_nm: 0.5,
            flags: 0,
        }),
    );
    check_example(
        "measurement",
        &Message::Measurement(Measurement {
            seq: 7,
            device_time_us: 1_000_000,
            counts: [512, -1024],
            status: status::ENABLED,
        }),
    );
    check_example("enable", &Message::Enable);
    check_example("fault", &Message::Fault(Fault { code: FaultCode(7) }));
}

#[test]
fn device_md_states_the_timing_rules_the_code_keeps() {
    let (lo, hi) = (WATCHDOG_TIMEOUT_MS.start(), WATCHDOG_TIMEOUT_MS.end());
    // The shortest timeout leaves a host that keeps to its feed interval one late feed.
    assert_eq!(*lo, 2 * HOST_FEED_INTERVAL_MS);
    assert!(WATCHDOG_TIMEOUT_MS.contains(&WATCHDOG_DEFAULT_MS));
    for needle in [
        format!("MUST be within **{lo}–{hi} ms**"),
        format!("**{WATCHDOG_DEFAULT_MS} ms** unless its builder chose otherwise"),
        format!("as short as\n  {lo} ms"),
        format!("host feed interval,\n  {HOST_FEED_INTERVAL_MS} ms**"),
        format!("within the\n  last **{HOST_TIMEOUT_MS} ms**"),
        format!("**again every {FAULT_REPEAT_MS} ms while it stays in fault**"),
        format!("whenever\n**{FAULT_REPEAT_MS} ms** have passed"),
    ] {
        assert!(
            DEVICE_MD.contains(&needle),
            "DEVICE.md should say {needle:?}"
        );
    }
}

#[test]
fn fault_codes_parse_from_names_numbers_and_their_display() {
    for code in FaultCode::NAMED
        .into_iter()
        .chain([FaultCode(7), FaultCode(u16::MAX)])
    {
        assert_eq!(FaultCode::parse(&code.to_string()), Some(code), "{code}");
    }
    assert_eq!(FaultCode::parse("2"), Some(FaultCode::OVERCURRENT));
    assert_eq!(FaultCode::parse(" 7 "), Some(FaultCode(7)));
    for bad in ["0", "code 0", "65536", "-1", "melted", ""] {
        assert_eq!(FaultCode::parse(bad), None, "{bad:?}");
    }
}

#[test]
fn device_md_sizes_and_type_table_match_the_code() {
    // "| `0x10` | Measurement | device → host | 24 |": every type the spec lists has the
    // code's payload length, and every type the code knows is listed.
    let mut listed = Vec::new();
    for line in DEVICE_MD.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let [_, t, _, _, len, _] = cells[..] else {
            continue;
        };
        let Some(hex) = t.strip_prefix("`0x").and_then(|t| t.strip_suffix('`')) else {
            continue;
        };
        let t = u8::from_str_radix(hex, 16).unwrap();
        assert_eq!(payload_len(t), Some(len.parse().unwrap()), "type {t:#04x}");
        listed.push(t);
    }
    let known: Vec<u8> = (0..=255u8).filter(|&t| payload_len(t).is_some()).collect();
    listed.sort_unstable();
    assert_eq!(listed, known);
    for needle in [
        format!(
            "a COBS body\n  is at most {MAX_ENCODED_LEN} bytes and a frame at most {MAX_FRAME_LEN}"
        ),
        format!("more than {MAX_ENCODED_LEN} non-zero"),
        format!("a payload is at most {MAX_PAYLOAD_LEN} bytes"),
    ] {
        assert!(
            DEVICE_MD.contains(&needle),
            "DEVICE.md should say {needle:?}"
        );
    }
}
