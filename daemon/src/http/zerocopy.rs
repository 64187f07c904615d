//! The connections' socket wrapper: writes that include file-backed frame buffers
//! ([`crate::circbuf::sendable`]) send those without copying them.
//!
//! hyper hands a response to the socket as one vectored write (its header buffer, then the
//! body's `Bytes`). Here each run of ordinary slices goes out with one `sendmsg` (`MSG_MORE`
//! when file data follows, so the headers and the image leave in full segments even with
//! `TCP_NODELAY`), and each file-backed slice as page references:
//! - a whole buffer with a tee source is `tee`d into the connection's own pipe and spliced from
//!   there to the socket. `tee` only takes references to the pages the source pipe already
//!   holds, where `sendfile` looks up and locks each page in the file: at 64 clients that
//!   look-up was ≈ 9 % of camd's CPU samples (docs/images.md);
//! - what the pipe still holds after a partial send goes first in the next write;
//! - any other file-backed slice (a part of a buffer, no tee source, no pipe to be had) goes
//!   with one `sendfile`.
//!
//! Partial writes are reported as such, as any socket would, and hyper continues from there:
//! bytes left in the pipe do not count as written. Everything else (reads, flush, shutdown) is
//! the plain tokio stream.

use std::io::{self, IoSlice};
use std::os::fd::{AsFd, AsRawFd, BorrowedFd, OwnedFd};
use std::pin::Pin;
use std::task::{Context, Poll, ready};

use nix::fcntl::{FcntlArg, SpliceFFlags, fcntl, splice, tee};
use nix::sys::socket::{MsgFlags, sendmsg};
use tokio::io::{AsyncRead, AsyncWrite, Interest, ReadBuf};
use tokio::net::TcpStream;

use crate::circbuf::sendable::{FileSlice, Quota, file_range, pipe_for};

/// Slices shorter than this are copied even if file-backed: their copy costs less than a
/// `sendfile` call, and skipping the registry look-up (a lock shared by all connections) for
/// the header, Exif and table pieces of every response saves more than the copy.
pub const SENDFILE_MIN_BYTES: usize = 4096;

/// A TCP connection whose writes send frame buffers without a copy.
pub struct ZeroCopyStream {
    inner: TcpStream,
    /// The connection's own pipe for `tee`, made at its first frame buffer.
    pipe: Option<TeePipe>,
}

impl ZeroCopyStream {
    pub fn new(inner: TcpStream) -> Self {
        ZeroCopyStream { inner, pipe: None }
    }
}

/// One attempt at writing `bufs`: the bytes written, or `WouldBlock` if none could be. Each
/// large slice is looked up once; runs of plain slices between file-backed ones go out
/// together.
fn write_once(
    socket: BorrowedFd<'_>,
    pipe: &mut Option<TeePipe>,
    bufs: &[IoSlice<'_>],
) -> io::Result<usize> {
    let mut written = Written::default();
    let mut run_start = 0;
    for (j, buf) in bufs.iter().enumerate() {
        if buf.len() < SENDFILE_MIN_BYTES {
            continue;
        }
        let Some(slice) = file_range(buf) else {
            continue;
        };
        let run = &bufs[run_start..j];
        run_start = j + 1;
        if !run.is_empty() && !written.add(send_plain(socket, run, true), run)? {
            return Ok(written.total);
        }
        let more = j + 1 < bufs.len();
        let sent = send_file(socket, pipe, &slice, buf, more);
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

/// A file-backed slice: from the connection's pipe if it holds the slice's start; else `tee`d
/// into it if the slice is a whole buffer with a tee source; else with `sendfile`.
fn send_file(
    socket: BorrowedFd<'_>,
    pipe: &mut Option<TeePipe>,
    slice: &FileSlice<'_>,
    buf: &[u8],
    more: bool,
) -> io::Result<usize> {
    let at = buf.as_ptr() as usize;
    if pipe
        .as_ref()
        .is_some_and(|p| !p.holds_start_of(at, buf.len()))
    {
        // Left over from a response that did not finish: hyper writes nothing else after a
        // failed write, so this does not happen, but if it did the bytes are not ours to send.
        *pipe = None;
    }
    let whole_buffer = slice.offset == 0 && buf.len() == slice.buffer_len;
    if let Some(source) = slice.tee_source.filter(|_| whole_buffer) {
        if pipe.as_ref().is_none_or(|p| p.held == 0) {
            if pipe.is_none() {
                *pipe = TeePipe::new(buf.len());
            }
            if pipe
                .as_mut()
                .is_some_and(|p| !p.fill(source, at, buf.len()))
            {
                *pipe = None;
            }
        }
    }
    match pipe.as_mut() {
        Some(p) if p.held > 0 => p.send(socket, more || p.held < buf.len()),
        _ => {
            let mut offset = slice.offset as nix::libc::off_t;
            nix::sys::sendfile::sendfile(socket, slice.file, Some(&mut offset), buf.len())
                .map_err(io::Error::from)
        }
    }
}

/// Connection pipes alive at once (two descriptors each); beyond, connections use `sendfile`.
/// With the listeners' connection limits (512 + 4 × 128) this bound is never the one that bites.
pub const MAX_CONNECTION_PIPES: usize = 1024;

static CONNECTION_PIPES: Quota = Quota::new(MAX_CONNECTION_PIPES);

/// A connection's pipe between a buffer's tee source and the socket, and which bytes it holds.
struct TeePipe {
    read_end: OwnedFd,
    write_end: OwnedFd,
    capacity: usize,
    /// Address (in the buffer's mapping) of the first byte held, and how many are held.
    next: usize,
    held: usize,
}

impl TeePipe {
    /// A pipe that holds `len` bytes, if the quota and the kernel allow.
    fn new(len: usize) -> Option<Self> {
        if !CONNECTION_PIPES.take() {
            return None;
        }
        let Some((read_end, write_end)) = pipe_for(len) else {
            CONNECTION_PIPES.release();
            return None;
        };
        Some(TeePipe {
            read_end,
            write_end,
            capacity: len,
            next: 0,
            held: 0,
        })
    }

    /// True if the pipe is empty or holds the start of the slice at `at` (`len` bytes long).
    fn holds_start_of(&self, at: usize, len: usize) -> bool {
        self.held == 0 || (self.next == at && self.held <= len)
    }

    /// Takes references to the `len` bytes `source` holds (the buffer mapped at `at`), growing
    /// the pipe first if it is smaller; false if it could not.
    fn fill(&mut self, source: BorrowedFd<'_>, at: usize, len: usize) -> bool {
        if self.capacity < len {
            match i32::try_from(len).map(|l| fcntl(&self.write_end, FcntlArg::F_SETPIPE_SZ(l))) {
                Ok(Ok(granted)) if granted as usize >= len => self.capacity = granted as usize,
                _ => return false,
            }
        }
        match tee(
            source,
            &self.write_end,
            len,
            SpliceFFlags::SPLICE_F_NONBLOCK,
        ) {
            Ok(n) if n > 0 => {
                self.next = at;
                self.held = n;
                true
            }
            _ => false,
        }
    }

    /// Sends what the pipe holds, as much as the socket takes.
    fn send(&mut self, socket: BorrowedFd<'_>, more: bool) -> io::Result<usize> {
        let mut flags = SpliceFFlags::SPLICE_F_NONBLOCK;
        if more {
            flags |= SpliceFFlags::SPLICE_F_MORE;
        }
        let n = splice(&self.read_end, None, socket, None, self.held, flags)?;
        self.next += n;
        self.held -= n;
        Ok(n)
    }
}

impl Drop for TeePipe {
    fn drop(&mut self) {
        CONNECTION_PIPES.release();
    }
}

/// Plain slices with one `sendmsg`; `more`: file data follows (`MSG_MORE`).
fn send_plain(socket: BorrowedFd<'_>, run: &[IoSlice<'_>], more: bool) -> io::Result<usize> {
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
        let ZeroCopyStream { inner, pipe } = self.get_mut();
        loop {
            ready!(inner.poll_write_ready(cx))?;
            match inner.try_io(Interest::WRITABLE, || write_once(inner.as_fd(), pipe, bufs)) {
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
            // Whole buffers (through the connection's pipe), a part of one (sendfile), a tiny
            // one (copied) and plain bytes between them.
            let mut pieces: Vec<Bytes> = vec![
                Bytes::from_static(b"HTTP/1.1 200 OK\r\n\r\n"),
                file_piece(1, 300_000),
                Bytes::from(vec![7u8; 1000]),
                Bytes::from(vec![8u8; 3]),
                file_piece(2, 5),
                file_piece(3, 1_000_000).slice(123..900_000),
                file_piece(4, 70_000),
                Bytes::from_static(b"\r\n"),
            ];
            let tee_source = |piece: &Bytes| file_range(piece).and_then(|s| s.tee_source).is_some();
            assert!(tee_source(&pieces[1]) && tee_source(&pieces[6]));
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
            assert!(stream.pipe.is_some(), "whole buffers go through the pipe");
        });
    }

    /// A buffer's bytes left in the connection's pipe by a write that did not finish are never
    /// sent as part of the next buffer: what arrives is the first buffer's written prefix,
    /// then the whole second one.
    #[test]
    fn bytes_left_in_the_pipe_never_go_out_with_another_buffer() {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async {
            let listen = tokio::net::TcpSocket::new_v4().unwrap();
            listen.set_recv_buffer_size(16 * 1024).unwrap();
            listen.bind("127.0.0.1:0".parse().unwrap()).unwrap();
            let listener = listen.listen(1).unwrap();
            let connect = tokio::net::TcpSocket::new_v4().unwrap();
            connect.set_send_buffer_size(16 * 1024).unwrap();
            let socket = connect
                .connect(listener.local_addr().unwrap())
                .await
                .unwrap();
            let (mut receiver, _) = listener.accept().await.unwrap();
            let buffer = |seed: u8| {
                crate::circbuf::sendable::filled(400_000, |b| {
                    b.iter_mut()
                        .enumerate()
                        .for_each(|(i, x)| *x = seed.wrapping_add((i % 251) as u8));
                    Ok::<_, ()>(())
                })
                .unwrap()
            };
            let (first, second) = (buffer(1), buffer(100));
            let mut stream = ZeroCopyStream::new(socket);
            // Nobody reads yet: the first write stops when the socket buffers are full.
            let prefix = stream.write(&first).await.unwrap();
            assert!(prefix < first.len());
            assert!(stream.pipe.as_ref().is_some_and(|p| p.held > 0));
            let reader = tokio::spawn(async move {
                let mut got = Vec::new();
                receiver.read_to_end(&mut got).await.unwrap();
                got
            });
            stream.write_all(&second).await.unwrap();
            stream.shutdown().await.unwrap();
            let got = reader.await.unwrap();
            assert_eq!(got.len(), prefix + second.len());
            assert!(got[..prefix] == first[..prefix], "first buffer's prefix");
            assert!(
                got[prefix..] == second[..],
                "second buffer, nothing of the first"
            );
        });
    }
}
