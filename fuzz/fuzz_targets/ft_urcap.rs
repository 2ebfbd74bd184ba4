//! The URCap's ASCII parsers on arbitrary bytes: never panic, stay bounded, and every
//! reading they yield is six finite numbers.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teslacharge::drivers::ft::urcap::{
    CommandParser, LineParser, StreamParser, UrcapCommand, parse_reply,
};

fuzz_target!(|data: &[u8]| {
    let mut stream = StreamParser::new();
    let mut lines = LineParser::new();
    let mut commands = CommandParser::new();
    for c in data.chunks(13) {
        for r in stream.feed(c) {
            assert!(r.iter().all(|v| v.is_finite()));
        }
        assert!(stream.buffered() <= StreamParser::MAX_READING_LEN);
        let _ = commands.feed(c);
        for line in lines.feed(c) {
            assert!(line.len() <= 4 * LineParser::MAX_LINE_LEN);
            for cmd in UrcapCommand::ALL {
                let _ = parse_reply(cmd, &line);
            }
        }
    }
});
