//! Fuzz target: the control protocol's request parser (`parse_request`, and the HTTP body
//! parser that shares its checks) on arbitrary bytes. Besides not crashing, what it accepts
//! must respect the protocol's bounds.
#![no_main]

use camd::api::protocol::{MAX_LINE_BYTES, Op, parse_request, parse_set_body};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match parse_request(data) {
        Ok(request) => {
            assert!(data.len() <= MAX_LINE_BYTES);
            if let Op::Set(set) = &request.op {
                assert!(!set.params.is_empty() && set.params.len() <= camd::framepars::MAX_WRITES);
                assert!(!set.ports.is_empty());
                assert!(
                    set.ports.windows(2).all(|w| w[0] < w[1]),
                    "ports sorted, distinct"
                );
            }
            // The id is echoed in the answer: it must serialize.
            assert!(serde_json::to_string(&request.id).is_ok());
        }
        Err(error) => {
            assert!(!error.code.is_empty() && !error.message.is_empty());
        }
    }
    if let Ok(set) = parse_set_body(0, data) {
        assert_eq!(set.ports, [0]);
    }
});
