#![no_main]
//! The header, schedule block and message decoders on arbitrary bytes: no panic, and what
//! parses re-emits to the same bytes.

use covis_protocol::message;
use covis_protocol::wire::{Header, ScheduleBlock, HEADER_LEN};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(h) = Header::parse(data) {
        let mut out = [0u8; HEADER_LEN];
        h.emit(&mut out).unwrap();
        assert_eq!(&out[..], &data[..HEADER_LEN]);
    }
    let mut block = ScheduleBlock::default();
    if let Ok(len) = ScheduleBlock::parse_into(data, &mut block) {
        let mut out = vec![0u8; len];
        assert_eq!(block.emit(&mut out), Some(len));
        assert_eq!(&out[..], &data[..len]);
    }
    if let Ok(e) = message::decode(data) {
        let mut out = vec![0u8; e.encoded_len()];
        message::encode(&e, &mut out).unwrap();
        assert_eq!(&out[..], &data[..out.len()]);
    }
});
