//! Micro-benchmarks of the device codec: `cargo bench -p pendulab-protocol`.
//!
//! A 1 kHz link encodes one command and decodes one measurement per period; both should
//! cost well under a microsecond.

#![allow(missing_docs)]

use divan::{black_box, Bencher};
use pendulab_protocol::device::{
    decode, encode, encode_array, status, Command, FrameDecoder, Measurement, Message,
    MAX_FRAME_LEN,
};

fn main() {
    divan::main();
}

const MEASUREMENT: Message = Message::Measurement(Measurement {
    seq: 123_456,
    device_time_us: 987_654_321,
    counts: [512, -1024],
    status: status::ENABLED,
});

const COMMAND: Message = Message::Command(Command {
    seq: 42,
    k: 1_000_000,
    torque_nm: 1.25,
    flags: 0,
});

#[divan::bench]
fn encode_command(b: Bencher) {
    let mut buf = [0u8; MAX_FRAME_LEN];
    b.bench_local(|| encode(black_box(&COMMAND), &mut buf));
}

#[divan::bench]
fn decode_measurement(b: Bencher) {
    let (frame, n) = encode_array(&MEASUREMENT);
    b.bench_local(|| decode(black_box(&frame[..n])));
}

/// The streaming decoder fed 100 measurement frames in one chunk (per-frame cost: /100).
#[divan::bench]
fn stream_decode_100_measurements(b: Bencher) {
    let (frame, n) = encode_array(&MEASUREMENT);
    let stream: Vec<u8> = (0..100).flat_map(|_| frame[..n].iter().copied()).collect();
    let mut decoder = FrameDecoder::new();
    b.bench_local(|| {
        decoder
            .feed(black_box(&stream))
            .filter(Result::is_ok)
            .count()
    });
}
