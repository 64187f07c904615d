//! A minimal MJPEG (multipart/x-mixed-replace over HTTP/1.1 chunked coding) reader for the
//! tests and the latency probe (`daemon/examples/mjpeg_latency.rs` includes this file): strips
//! the chunked coding and reads one part at a time with its headers.
#![allow(dead_code)]

use std::io::{BufRead, Read};

/// Chunked transfer coding wraps the parts: strip it.
pub struct Dechunk<R> {
    inner: R,
    left: usize,
}

impl<R: BufRead> Dechunk<R> {
    /// `inner` positioned just after the response headers.
    pub fn new(inner: R) -> Self {
        Dechunk { inner, left: 0 }
    }
}

impl<R: BufRead> Read for Dechunk<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            let mut line = String::new();
            loop {
                line.clear();
                if self.inner.read_line(&mut line)? == 0 {
                    return Ok(0);
                }
                if !line.trim().is_empty() {
                    break;
                }
            }
            self.left = usize::from_str_radix(line.trim(), 16)
                .map_err(|e| std::io::Error::other(format!("chunk size '{line}': {e}")))?;
            if self.left == 0 {
                return Ok(0);
            }
        }
        let n = buf.len().min(self.left);
        let got = self.inner.read(&mut buf[..n])?;
        self.left -= got;
        Ok(got)
    }
}

/// One multipart part: its headers (names in lower case) and its body.
pub struct Part {
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Part {
    pub fn header<T: std::str::FromStr>(&self, name: &str) -> Option<T> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .and_then(|(_, v)| v.parse().ok())
    }
}

/// Reads the next part (boundary line, headers, `Content-Length` bytes); `None` at the end of
/// the stream or on a malformed part.
pub fn read_part(reader: &mut impl BufRead) -> Option<Part> {
    let mut line = String::new();
    let mut headers = Vec::new();
    let mut length = None;
    loop {
        line.clear();
        if reader.read_line(&mut line).ok()? == 0 {
            return None;
        }
        let l = line.trim_end();
        if l.is_empty() && length.is_some() {
            break;
        }
        if let Some((k, v)) = l.split_once(':') {
            let (k, v) = (k.trim().to_ascii_lowercase(), v.trim().to_string());
            if k == "content-length" {
                length = v.parse::<usize>().ok();
            }
            headers.push((k, v));
        }
    }
    let mut body = vec![0u8; length?];
    reader.read_exact(&mut body).ok()?;
    Some(Part { headers, body })
}
