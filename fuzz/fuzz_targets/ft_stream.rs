//! The binary stream decoder on arbitrary bytes in arbitrary chunks: never panics, keeps its
//! buffer bounded, and every frame it yields re-encodes to a frame that decodes to itself.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teslacharge::drivers::ft::codec::{FRAME_LEN, StreamDecoder, decode_frame, encode_frame};

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk).max(1);
    let mut dec = StreamDecoder::new();
    let mut frames = Vec::new();
    for c in bytes.chunks(chunk) {
        dec.feed_into(c, &mut frames);
        assert!(dec.buffered() < FRAME_LEN);
    }
    assert_eq!(dec.stats().frames, frames.len() as u64);
    for raw in &frames {
        assert_eq!(decode_frame(&encode_frame(raw)), Ok(*raw));
    }
    // Chunking does not change what is found.
    let mut whole = StreamDecoder::new();
    assert_eq!(whole.feed(bytes), frames);
});
