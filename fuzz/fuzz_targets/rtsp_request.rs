//! Feeds arbitrary bytes to the RTSP server's input parsing as a connection does: message after
//! message from the start of its buffer, and for each request the URL, session and transport
//! look-ups. Any panic, hang or sanitizer report is a bug in camd's handling of hostile input.
#![no_main]

use camd::rtsp::wire::{self, Input};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut rest = data;
    loop {
        match wire::next_input(rest) {
            Input::Request { request, cseq, used } => {
                assert!(used > 0 && used <= rest.len());
                if let Some(cseq) = &cseq {
                    assert!(cseq.bytes().all(|b| b.is_ascii_digit()));
                }
                if let Some(target) = wire::target_of(request.request_uri()) {
                    assert!(target.port < 100);
                }
                let _ = wire::session_of(&request);
                let _ = wire::wanted_transport(&request);
                rest = &rest[used..];
            }
            Input::Interleaved { used } => {
                assert!(used > 0 && used <= rest.len());
                rest = &rest[used..];
            }
            Input::Incomplete | Input::Invalid(_) => break,
        }
    }
});
