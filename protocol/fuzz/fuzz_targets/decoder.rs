//! Fuzzes the device protocol's decoders with arbitrary bytes in arbitrary chunks.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pendulab_protocol::device::{decode, encode_array, FrameDecoder, MAX_ENCODED_LEN};

fuzz_target!(|data: &[u8]| {
    // The first byte picks the chunk size, so splits inside frames are explored too.
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk).max(1);
    let mut decoder = FrameDecoder::new();
    let mut frames = 0u64;
    for piece in bytes.chunks(chunk) {
        for result in decoder.feed(piece) {
            if let Ok(msg) = result {
                frames += 1;
                // Whatever decodes re-encodes to a frame that decodes to the same bytes.
                let (buf, n) = encode_array(&msg);
                let again = decode(&buf[..n]).expect("a re-encoded frame decodes");
                assert_eq!(encode_array(&again).0[..n], buf[..n]);
            }
        }
        assert!(decoder.pending() <= MAX_ENCODED_LEN);
    }
    let stats = decoder.stats();
    assert_eq!(stats.frames, frames);
    assert_eq!(stats.bytes, bytes.len() as u64);
    // One-shot decoding never panics, whatever the input.
    let _ = decode(bytes);
});
