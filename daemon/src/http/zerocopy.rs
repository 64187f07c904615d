//! The connections' socket wrapper: writes that include file-backed frame buffers
//! ([`crate::circbuf::sendable`]) send those with `sendfile(2)` instead of copying them.
//!
//! hyper hands a response to the socket as one vectored write (its header buffer, then the
//! body's `Bytes`). Here each run of ordinary slices goes out with one `sendmsg` (`MSG_MORE`
//! when file data follows, so the headers and the image leave in full segments even with
//! `TCP_NODELAY`), and each file-backed slice with one `sendfile`. Partial writes are reported
//! as such, as any socket would, and hyper continues from there. Everything else (reads, flush,
//! shutdown) is the plain tokio stream.

use std::io::{self, IoSlice};
use std::os::fd::{AsFd, AsRawFd};
use std::pin::Pin;
use std::task::{Context, Poll, ready};

use nix::sys::socket::{MsgFlags, sendmsg};
use tokio::io::{AsyncRead, AsyncWrite, Interest, ReadBuf};
use tokio::net::TcpStream;

use crate::circbuf::sendable::file_range;

/// Slices shorter than this are copied even if file-backed: their copy costs less than a
/// `sendfile` call, and skipping the registry look-up (a lock shared by all connections) for
/// the header, Exif and table pieces of every response saves more than the copy.
pub const SENDFILE_MIN_BYTES: usize = 4096;

/// A TCP connection whose writes send frame buffers without a copy.
pub struct ZeroCopyStream {
    inner: TcpStream,
}

impl ZeroCopyStream {
    pub fn new(inner: TcpStream) -> Self {
        ZeroCopyStream { inner }
    }

    /// One attempt at writing `bufs`: the bytes written, or `WouldBlock` if none could be.
    /// Each large slice is looked up once; runs of plain slices between file-backed ones go out
    /// together.
    fn write_once(&self, bufs: &[IoSlice<'_>]) -> io::Result<usize> {
        let socket = self.inner.as_fd();
        let mut written = Written::default();
        let mut run_start = 0;
        for (j, buf) in bufs.iter().enumerate() {
            if buf.len() < SENDFILE_MIN_BYTES {
                continue;
            }
            let Some((file, offset)) = file_range(buf) else {
                continue;
            };
            let run = &bufs[run_start..j];
            run_start = j + 1;
            if !run.is_empty() && !written.add(send_plain(socket, run, true), run)? {
                return Ok(written.total);
            }
            let mut offset = offset as nix::libc::off_t;
            let sent = nix::sys::sendfile::sendfile(socket, file, Some(&mut offset), buf.len())
                .map_err(io::Error::from);
            if !written.add(sent, std::slice::from_ref(buf))? {
                return Ok(written.total);
            }
        }
        let run = &bufs[run_start..];
        if !run.is_empty() {
            written.add(send_plain(socket, run, false), run)?;
        }
        Ok(written.total)
    }
}

/// Plain slices with one `sendmsg`; `more`: file data follows (`MSG_MORE`).
fn send_plain(
    socket: std::os::fd::BorrowedFd<'_>,
    run: &[IoSlice<'_>],
    more: bool,
) -> io::Result<usize> {
    let mut flags = MsgFlags::MSG_NOSIGNAL;
    if more {
        flags |= MsgFlags::from_bits_retain(nix::libc::MSG_MORE);
    }
    sendmsg::<()>(socket.as_raw_fd(), run, &[], flags, None).map_err(io::Error::from)
}

/// Bytes written so far by one [`ZeroCopyStream::write_once`].
#[derive(Default)]
struct Written {
    total: usize,
}

impl Written {
    /// Counts one step; `Ok(true)` if it wrote all of `slices` (go on). An error after some
    /// bytes went out ends the write with those bytes (the error shows again next time).
    fn add(&mut self, step: io::Result<usize>, slices: &[IoSlice<'_>]) -> io::Result<bool> {
        match step {
            Ok(n) => {
                self.total += n;
                Ok(n == slices.iter().map(|s| s.len()).sum::<usize>())
            }
            Err(_) if self.total > 0 => Ok(false),
            Err(e) => Err(e),
        }
    }
}

impl AsyncRead for ZeroCopyStream {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl AsyncWrite for ZeroCopyStream {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        self.poll_write_vectored(cx, &[IoSlice::new(buf)])
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        if bufs.iter().all(|b| b.is_empty()) {
            return Poll::Ready(Ok(0));
        }
        loop {
            ready!(self.inner.poll_write_ready(cx))?;
            match self
                .inner
                .try_io(Interest::WRITABLE, || self.write_once(bufs))
            {
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => continue,
                result => return Poll::Ready(result),
            }
        }
    }

    fn is_write_vectored(&self) -> bool {
        true
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytes::{Buf, Bytes};
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// A mix of plain and file-backed pieces arrives byte-exact, through partial writes and
    /// full socket buffers (the reader starts late and reads slowly).
    #[test]
    fn mixed_writes_arrive_intact_through_partial_sends() {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async {
            // Small socket buffers on both sides, so the writes cannot all fit at once.
            let listen = tokio::net::TcpSocket::new_v4().unwrap();
            listen.set_recv_buffer_size(16 * 1024).unwrap();
            listen.bind("127.0.0.1:0".parse().unwrap()).unwrap();
            let listener = listen.listen(1).unwrap();
            let addr = listener.local_addr().unwrap();
            let file_piece = |seed: u8, len: usize| {
                crate::circbuf::sendable::filled(len, |b| {
                    b.iter_mut()
                        .enumerate()
                        .for_each(|(i, x)| *x = seed.wrapping_add((i % 253) as u8));
                    Ok::<_, ()>(())
                })
                .unwrap()
            };
            let mut pieces: Vec<Bytes> = vec![
                Bytes::from_static(b"HTTP/1.1 200 OK\r\n\r\n"),
                file_piece(1, 300_000),
                Bytes::from(vec![7u8; 1000]),
                Bytes::from(vec![8u8; 3]),
                file_piece(2, 5),
                file_piece(3, 1_000_000).slice(123..900_000),
                Bytes::from_static(b"\r\n"),
            ];
            assert!(crate::circbuf::sendable::file_range(&pieces[1]).is_some());
            let expected: Vec<u8> = pieces.iter().flat_map(|p| p.iter().copied()).collect();
            let reader = tokio::spawn(async move {
                let (mut socket, _) = listener.accept().await.unwrap();
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                let mut got = Vec::new();
                let mut chunk = vec![0u8; 7000];
                loop {
                    let n = socket.read(&mut chunk).await.unwrap();
                    if n == 0 {
                        return got;
                    }
                    got.extend_from_slice(&chunk[..n]);
                }
            });
            let connect = tokio::net::TcpSocket::new_v4().unwrap();
            connect.set_send_buffer_size(16 * 1024).unwrap();
            let socket = connect.connect(addr).await.unwrap();
            let mut stream = ZeroCopyStream::new(socket);
            let mut writes = 0;
            while !pieces.is_empty() {
                let slices: Vec<IoSlice<'_>> = pieces.iter().map(|p| IoSlice::new(p)).collect();
                let mut n = stream.write_vectored(&slices).await.unwrap();
                writes += 1;
                while n > 0 {
                    let take = n.min(pieces[0].len());
                    pieces[0].advance(take);
                    n -= take;
                    if pieces[0].is_empty() {
                        pieces.remove(0);
                    }
                }
            }
            stream.shutdown().await.unwrap();
            let got = reader.await.unwrap();
            assert_eq!(got.len(), expected.len());
            assert!(got == expected, "bytes differ");
            assert!(
                writes > 1,
                "the socket buffer should have forced partial writes"
            );
        });
    }
}
