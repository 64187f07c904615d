//! What a client's bytes mean, without any state: the next message in a connection's input
//! (a request with its CSeq, the client's interleaved RTCP, too little yet, or bytes that cannot
//! be an RTSP message), the port a URL names, the session a request names and the transport a
//! SETUP can get. Pure functions, so the fuzz target (`fuzz/`) drives exactly what a connection
//! runs on its input.

use rtsp_types::headers::{self, Transport, Transports};
use rtsp_types::{Message, ParseError, Request, Url};

/// Largest request (headers and body) a connection buffers.
pub const MAX_REQUEST_BYTES: usize = 16 << 10;
/// An interleaved message from the client: `$`, channel, 16-bit length, data.
pub const MAX_INTERLEAVED_BYTES: usize = 4 + u16::MAX as usize;
/// Longest CSeq camd echoes (a 32-bit decimal number).
const MAX_CSEQ_DIGITS: usize = 10;

/// The next thing at the start of a connection's input.
#[derive(Debug)]
pub enum Input {
    /// A request, `used` bytes long; `cseq` is its CSeq if it has a valid one.
    Request {
        request: Box<Request<Vec<u8>>>,
        cseq: Option<String>,
        used: usize,
    },
    /// Interleaved data from the client (its RTCP on TCP): read and dropped.
    Interleaved { used: usize },
    /// Not a whole message yet.
    Incomplete,
    /// Bytes that cannot be resynchronised: answer 400 and close.
    Invalid(InputError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    #[error("Bad Request: larger than {MAX_REQUEST_BYTES} bytes")]
    TooLarge,
    #[error("Bad Request: not an RTSP message")]
    NotRtsp,
}

/// Parses the message at the start of `input`.
pub fn next_input(input: &[u8]) -> Input {
    match Message::<Vec<u8>>::parse(input) {
        Ok((Message::Request(request), used)) => {
            if used > MAX_REQUEST_BYTES {
                return Input::Invalid(InputError::TooLarge);
            }
            let cseq = request
                .header(&headers::CSEQ)
                .map(|v| v.as_str().trim().to_string())
                .filter(|v| {
                    !v.is_empty()
                        && v.len() <= MAX_CSEQ_DIGITS
                        && v.bytes().all(|b| b.is_ascii_digit())
                });
            Input::Request {
                request: Box::new(request),
                cseq,
                used,
            }
        }
        // A response from the client answers nothing camd asked: dropped like its RTCP.
        Ok((_, used)) => Input::Interleaved { used },
        Err(ParseError::Incomplete(_)) => {
            let limit = if input.first() == Some(&b'$') {
                MAX_INTERLEAVED_BYTES
            } else {
                MAX_REQUEST_BYTES
            };
            if input.len() > limit {
                Input::Invalid(InputError::TooLarge)
            } else {
                Input::Incomplete
            }
        }
        Err(ParseError::Error) => Input::Invalid(InputError::NotRtsp),
    }
}

/// What a request names: a port's presentation, or its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    pub port: usize,
}

/// `/ports/N`, `/ports/N/` or `/ports/N/stream=0`.
pub fn target_of(url: Option<&Url>) -> Option<Target> {
    let path = url?.path();
    let rest = path.strip_prefix("/ports/")?;
    let (number, tail) = rest.split_once('/').unwrap_or((rest, ""));
    if !matches!(tail, "" | "stream=0") || number.is_empty() || number.len() > 2 {
        return None;
    }
    let port = number.parse().ok()?;
    Some(Target { port })
}

/// The session id a request names (`Session: id[;timeout=…]`).
pub fn session_of(request: &Request<Vec<u8>>) -> Option<String> {
    let value = request.header(&headers::SESSION)?.as_str();
    let id = value.split(';').next().unwrap_or("").trim();
    Some(id.to_string())
}

/// The transport a SETUP asked for that camd can give.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wanted {
    /// RTP and RTCP on the connection; the client's RTP channel, if it named one.
    Interleaved(Option<u8>),
    Udp {
        rtp: u16,
        rtcp: u16,
    },
}

/// The first transport of a SETUP's `Transport` header camd offers (unicast RTP/AVP over TCP
/// interleaved or UDP); `None` if the header is missing, malformed or offers nothing camd has.
pub fn wanted_transport(request: &Request<Vec<u8>>) -> Option<Wanted> {
    match request.typed_header::<Transports>() {
        Ok(Some(transports)) => choose_transport(&transports),
        Ok(None) | Err(_) => None,
    }
}

pub fn choose_transport(transports: &Transports) -> Option<Wanted> {
    transports.iter().find_map(|t| {
        let Transport::Rtp(rtp) = t else { return None };
        if rtp.profile != headers::RtpProfile::Avp || rtp.params.multicast {
            return None;
        }
        match rtp.lower_transport {
            Some(headers::RtpLowerTransport::Tcp) => match rtp.params.interleaved {
                Some((channel, _)) if channel < u8::MAX => Some(Wanted::Interleaved(Some(channel))),
                Some(_) => None,
                None => Some(Wanted::Interleaved(None)),
            },
            Some(headers::RtpLowerTransport::Udp) | None => {
                let (rtp_port, rtcp_port) = rtp.params.client_port?;
                if rtp_port == 0 {
                    return None;
                }
                let rtcp = rtcp_port.unwrap_or(rtp_port.checked_add(1)?);
                Some(Wanted::Udp {
                    rtp: rtp_port,
                    rtcp,
                })
            }
            Some(_) => None,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn url(s: &str) -> Url {
        Url::parse(s).unwrap()
    }

    #[test]
    fn presentation_urls_name_a_port() {
        for (u, port) in [
            ("rtsp://h:8554/ports/0", Some(0)),
            ("rtsp://h:8554/ports/3/", Some(3)),
            ("rtsp://h:8554/ports/2/stream=0", Some(2)),
            ("rtsp://h:8554/ports/2/stream=1", None),
            ("rtsp://h:8554/ports/", None),
            ("rtsp://h:8554/ports/x", None),
            ("rtsp://h:8554/ports/123", None),
            ("rtsp://h:8554/other/0", None),
        ] {
            assert_eq!(target_of(Some(&url(u))).map(|t| t.port), port, "{u}");
        }
        assert_eq!(target_of(None), None);
    }

    #[test]
    fn transports_are_chosen_as_offered() {
        use rtsp_types::{Method, Version};
        let parse = |s: &str| -> Transports {
            let request = Request::builder(Method::Setup, Version::V1_0)
                .header(headers::TRANSPORT, s)
                .empty();
            request.typed_header::<Transports>().unwrap().unwrap()
        };
        assert_eq!(
            choose_transport(&parse("RTP/AVP/TCP;unicast;interleaved=4-5")),
            Some(Wanted::Interleaved(Some(4)))
        );
        assert_eq!(
            choose_transport(&parse("RTP/AVP;unicast;client_port=5000-5001")),
            Some(Wanted::Udp {
                rtp: 5000,
                rtcp: 5001
            })
        );
        // Multicast is not offered; the next choice is taken.
        assert_eq!(
            choose_transport(&parse(
                "RTP/AVP;multicast;port=5000-5001,RTP/AVP/TCP;interleaved=0-1"
            )),
            Some(Wanted::Interleaved(Some(0)))
        );
        assert!(choose_transport(&parse("RTP/AVP;unicast")).is_none());
        assert!(choose_transport(&parse("RTP/SAVP;unicast;client_port=5000-5001")).is_none());
    }

    #[test]
    fn inputs_are_requests_interleaved_data_or_errors() {
        let request = b"OPTIONS rtsp://h/ports/0 RTSP/1.0\r\nCSeq: 7\r\n\r\n";
        match next_input(request) {
            Input::Request { cseq, used, .. } => {
                assert_eq!(cseq.as_deref(), Some("7"));
                assert_eq!(used, request.len());
            }
            other => panic!("{other:?}"),
        }
        let no_cseq = b"OPTIONS rtsp://h/ports/0 RTSP/1.0\r\nCSeq: 12345678901\r\n\r\n";
        assert!(matches!(
            next_input(no_cseq),
            Input::Request { cseq: None, .. }
        ));
        assert!(matches!(
            next_input(b"$\x01\x00\x02ab"),
            Input::Interleaved { used: 6 }
        ));
        assert!(matches!(
            next_input(b"OPTIONS rtsp://h/"),
            Input::Incomplete
        ));
        assert!(matches!(
            next_input(b"\x00\x01garbage\r\n\r\n"),
            Input::Invalid(InputError::NotRtsp)
        ));
        let mut huge = b"OPTIONS rtsp://h/ports/0 RTSP/1.0\r\nX: ".to_vec();
        huge.resize(MAX_REQUEST_BYTES + 10, b'a');
        assert!(matches!(
            next_input(&huge),
            Input::Invalid(InputError::TooLarge)
        ));
    }
}
