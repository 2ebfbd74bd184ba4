//! Modbus RTU decoding on arbitrary bytes, both directions, and the simulated sensor fed
//! arbitrary host bytes: never panics; whatever decodes re-encodes to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teslacharge::drivers::ft::codec::{
    Decoded, SLAVE_ADDRESS, decode_request, decode_response, encode_request, encode_response,
    function,
};
use teslacharge::simstation::ft150::{Ft150, Ft150Config};

fuzz_target!(|data: &[u8]| {
    for start in 0..data.len().min(64) {
        let bytes = &data[start..];
        if let Ok(Decoded::Message { message, len }) = decode_request(SLAVE_ADDRESS, bytes) {
            assert_eq!(encode_request(SLAVE_ADDRESS, &message), &bytes[..len]);
        }
        for f in [function::READ_HOLDING, function::WRITE_MULTIPLE] {
            if let Ok(Decoded::Message { message, len }) = decode_response(SLAVE_ADDRESS, f, bytes)
            {
                assert_eq!(encode_response(SLAVE_ADDRESS, &message), &bytes[..len]);
            }
        }
    }
    let mut dev = Ft150::new(Ft150Config::default());
    for c in data.chunks(7) {
        let _ = dev.on_bytes_from_host(c);
        if c.first() == Some(&0) {
            dev.on_line_quiet();
        }
    }
});
