//! Fuzzes the RTDE codec with arbitrary bytes from the network, in both directions and
//! both protocol versions, and the simulated controller's session on the same bytes.
//! Properties: nothing panics; the decoder stays within its capacity; whatever parses
//! re-encodes to bytes that parse and re-encode to the same bytes.

#![no_main]

use libfuzzer_sys::fuzz_target;
use teslacharge::devices::ControllerKind;
use teslacharge::drivers::ur::rtde::codec::{
    FrameDecoder, ProtocolVersion, RawPackage, Recipe, Reply, Request,
};
use teslacharge::drivers::ur::rtde::value::ValueType;
use teslacharge::simstation::rtde_server::{
    ControllerSnapshot, RegisterStore, ServerConfig, Session,
};

fn idempotent_request(req: &Request, p: ProtocolVersion) {
    let mut once = Vec::new();
    if req.encode(p, &mut once).is_err() {
        return;
    }
    let mut raws = Vec::new();
    FrameDecoder::new().decode(&once, &mut raws).expect("own encoding frames");
    assert_eq!(raws.len(), 1);
    let again = Request::parse(&raws[0], p).expect("own encoding parses");
    let mut twice = Vec::new();
    again.encode(p, &mut twice).expect("re-encodes");
    assert_eq!(once, twice);
}

fn idempotent_reply(rep: &Reply, p: ProtocolVersion) {
    let mut once = Vec::new();
    if rep.encode(p, &mut once).is_err() {
        return;
    }
    let mut raws = Vec::new();
    FrameDecoder::new().decode(&once, &mut raws).expect("own encoding frames");
    assert_eq!(raws.len(), 1);
    let again = Reply::parse(&raws[0], p).expect("own encoding parses");
    let mut twice = Vec::new();
    again.encode(p, &mut twice).expect("re-encodes");
    assert_eq!(once, twice);
}

fuzz_target!(|data: &[u8]| {
    let Some((&chunk, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(chunk).max(1);
    let mut decoder = FrameDecoder::with_max_package_len(1024);
    let mut raws: Vec<RawPackage> = Vec::new();
    for c in bytes.chunks(chunk) {
        if decoder.decode(c, &mut raws).is_err() {
            break;
        }
        assert!(decoder.buffered() <= decoder.capacity());
    }
    let recipe = Recipe::new(
        1,
        vec!["a".into(), "b".into(), "c".into()],
        vec![ValueType::Vector6d, ValueType::Int32, ValueType::Bool],
    )
    .expect("a recipe");
    for raw in &raws {
        for p in [ProtocolVersion::V1, ProtocolVersion::V2] {
            if let Ok(req) = Request::parse(raw, p) {
                idempotent_request(&req, p);
            }
            if let Ok(rep) = Reply::parse(raw, p) {
                if let Reply::Data { payload, .. } = &rep {
                    let _ = recipe.decode(payload);
                }
                idempotent_reply(&rep, p);
            }
        }
    }
    // The controller side on the same bytes.
    let registers = RegisterStore::new();
    let mut session = Session::new(1, ServerConfig::new(ControllerKind::ESeries));
    let mut out = Vec::new();
    let _ = session.on_bytes(bytes, &registers, &mut out);
    let snapshot = ControllerSnapshot::default();
    let _ = session.on_cycle(&snapshot, 1, &registers, &mut out);
});
