#![no_main]
//! The local API's framing (`covis_contract::frame`) on arbitrary bytes, as a daemon reads
//! a client's stream: no panic, never more memory than the limits (a frame that parses
//! has a header of at most `MAX_HEADER` bytes and a payload of at most `MAX_PAYLOAD`, and a
//! prefix over them is refused before anything is allocated), and a frame re-encodes to
//! one that parses back the same (or, lengthened past the header limit, is refused).

use covis_contract::frame::{self, FrameError, MAX_HEADER, MAX_PAYLOAD, PREFIX_LEN};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Some(prefix) = data.get(..PREFIX_LEN) {
        let prefix: [u8; PREFIX_LEN] = prefix.try_into().expect("eight bytes");
        match frame::lengths(prefix) {
            Ok((h, p)) => assert!(h <= MAX_HEADER && p <= MAX_PAYLOAD),
            Err(e) => assert!(matches!(e, FrameError::TooLarge { .. })),
        }
    }
    let mut rest = data;
    while let Ok(Some(f)) = frame::read_blocking(&mut rest) {
        assert!(f.payload.len() <= MAX_PAYLOAD);
        let again = frame::encode(&f.header, &f.payload);
        // Re-encoding may lengthen the header (`1e5` is written `100000.0`): past the
        // limit it is refused, as it should be.
        match frame::read_blocking(&mut &again[..]) {
            Ok(back) => assert_eq!(back, Some(f)),
            Err(e) => assert!(matches!(e, FrameError::TooLarge { .. }), "{e}"),
        }
    }
});
