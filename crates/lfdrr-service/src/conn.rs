//! Connections that cannot hold the service: a client that sends nothing (before its first
//! request or between requests) is dropped after the read timeout, and one that does not take
//! its response (a write blocked, e.g. a reader at one byte per second) after the write
//! timeout; either way its connection closes and its response buffer is freed.
//!
//! The read timer runs only while the connection waits for a request: from its opening, and
//! from each flushed response until the next byte arrives; never while a request is being
//! handled, however long that takes (the request timeout bounds that).
//!
//! HTTP/1.1 reads nothing while a request is handled, so a client that closes its connection
//! then would go unnoticed until the answer is written. Each connection has a watcher on a
//! duplicate of its socket that peeks (reads nothing away) for the client's end of stream and
//! cancels the connection's [`Peer::closed`] token: a registration checks it between
//! evaluations.

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;

/// A TCP stream with the idle timeouts above.
pub struct TimedIo {
    io: TcpStream,
    /// Dropped with the connection: ends its watcher.
    _watched: Option<tokio::sync::oneshot::Sender<()>>,
    read_timeout: Duration,
    write_timeout: Duration,
    /// Whether the connection is waiting for a request (the read timer applies).
    waiting: bool,
    /// Whether bytes were written since the last flush or request (a flush of them sends a
    /// response, or part of one; a flush of nothing while a request is handled does not).
    wrote: bool,
    read_timer: Option<Pin<Box<Sleep>>>,
    write_timer: Option<Pin<Box<Sleep>>>,
}

/// `Ready(Err(TimedOut))` once `timer` (started now if absent) has run out; `Pending` before.
fn expired(
    timer: &mut Option<Pin<Box<Sleep>>>,
    after: Duration,
    cx: &mut Context<'_>,
    what: &str,
) -> Poll<io::Result<()>> {
    let t = timer.get_or_insert_with(|| Box::pin(tokio::time::sleep(after)));
    match t.as_mut().poll(cx) {
        Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
            io::ErrorKind::TimedOut,
            format!("{what} timeout ({:.1} s)", after.as_secs_f64()),
        ))),
        Poll::Pending => Poll::Pending,
    }
}

impl TimedIo {
    pub fn new(io: TcpStream, read_timeout: Duration, write_timeout: Duration) -> Self {
        TimedIo {
            io,
            _watched: None,
            read_timeout,
            write_timeout,
            waiting: true,
            wrote: false,
            read_timer: None,
            write_timer: None,
        }
    }

    /// What a write returned, with the timers kept: progress restarts the idle clocks, a
    /// pending write runs the write timer.
    fn after_write(
        &mut self,
        r: Poll<io::Result<usize>>,
        cx: &mut Context<'_>,
    ) -> Poll<io::Result<usize>> {
        match r {
            Poll::Ready(r) => {
                self.write_timer = None;
                if r.as_ref().is_ok_and(|n| *n > 0) {
                    self.wrote = true;
                    self.read_timer = None;
                }
                Poll::Ready(r)
            }
            Poll::Pending => self.blocked_write(cx),
        }
    }

    /// A write (or flush) that is pending: `Err` past the write timeout.
    fn blocked_write<T>(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<T>> {
        match expired(&mut self.write_timer, self.write_timeout, cx, "write") {
            Poll::Ready(Err(e)) => {
                tracing::debug!("closing a connection: {e}");
                Poll::Ready(Err(e))
            }
            _ => Poll::Pending,
        }
    }
}

impl AsyncRead for TimedIo {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    self.waiting = false;
                    self.wrote = false;
                }
                self.read_timer = None;
                Poll::Ready(r)
            }
            Poll::Pending if self.waiting => {
                let after = self.read_timeout;
                let r = expired(&mut self.read_timer, after, cx, "read");
                if let Poll::Ready(Err(e)) = &r {
                    tracing::debug!("closing an idle connection: {e}");
                }
                r
            }
            Poll::Pending => {
                self.read_timer = None;
                Poll::Pending
            }
        }
    }
}

impl AsyncWrite for TimedIo {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let r = Pin::new(&mut self.io).poll_write(cx, buf);
        self.after_write(r, cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let r = Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        self.after_write(r, cx)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match Pin::new(&mut self.io).poll_flush(cx) {
            Poll::Ready(r) => {
                self.write_timer = None;
                // A response went out: the connection waits for its next request (a flush
                // while already waiting keeps the running timer).
                if self.wrote {
                    self.waiting = true;
                    self.wrote = false;
                    // Started and registered here: the connection's task may not read again
                    // until something wakes it, and this timer will.
                    let mut t = Box::pin(tokio::time::sleep(self.read_timeout));
                    let _ = t.as_mut().poll(cx);
                    self.read_timer = Some(t);
                }
                Poll::Ready(r)
            }
            Poll::Pending => self.blocked_write(cx),
        }
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// Who is at the other end of a connection: its address, and a token cancelled once the client
/// has closed its side (axum's connect info: handlers read it as `ConnectInfo<Peer>`).
#[derive(Clone, Debug)]
pub struct Peer {
    pub addr: SocketAddr,
    pub closed: lfdrr::cancel::Cancel,
}

impl axum::extract::connect_info::Connected<axum::serve::IncomingStream<'_, TimedListener>>
    for Peer
{
    fn connect_info(stream: axum::serve::IncomingStream<'_, TimedListener>) -> Self {
        stream.remote_addr().clone()
    }
}

/// Cancels `closed` when the client ends its side of the stream `watch` duplicates (a peek
/// that reads 0 bytes, or an error); returns when `done` fires (the connection is gone).
async fn watch_close(
    watch: TcpStream,
    closed: lfdrr::cancel::Cancel,
    mut done: tokio::sync::oneshot::Receiver<()>,
) {
    let mut byte = [0u8; 1];
    loop {
        tokio::select! {
            _ = &mut done => return,
            r = watch.peek(&mut byte) => match r {
                Ok(0) | Err(_) => {
                    closed.cancel();
                    return;
                }
                // Bytes the connection has not read yet: look again a little later.
                Ok(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            },
        }
    }
}

/// A watcher of `io`'s client end on a duplicate of its socket, and the signal that stops it
/// (none where the socket cannot be duplicated: the connection then works without one).
fn watch(
    io: &TcpStream,
    closed: &lfdrr::cancel::Cancel,
) -> Option<tokio::sync::oneshot::Sender<()>> {
    #[cfg(unix)]
    {
        use std::os::fd::AsFd;
        let fd = io.as_fd().try_clone_to_owned().ok()?;
        let dup = std::net::TcpStream::from(fd);
        dup.set_nonblocking(true).ok()?;
        let dup = TcpStream::from_std(dup).ok()?;
        let (tx, rx) = tokio::sync::oneshot::channel();
        tokio::spawn(watch_close(dup, closed.clone(), rx));
        Some(tx)
    }
    #[cfg(not(unix))]
    {
        let _ = (io, closed);
        None
    }
}

/// A listener whose connections are [`TimedIo`]s.
pub struct TimedListener {
    pub inner: TcpListener,
    pub read_timeout: Duration,
    pub write_timeout: Duration,
}

impl axum::serve::Listener for TimedListener {
    type Io = TimedIo;
    type Addr = Peer;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        let (io, addr) = axum::serve::Listener::accept(&mut self.inner).await;
        let closed = lfdrr::cancel::Cancel::new();
        let watcher = watch(&io, &closed);
        let mut timed = TimedIo::new(io, self.read_timeout, self.write_timeout);
        timed._watched = watcher;
        (timed, Peer { addr, closed })
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        Ok(Peer {
            addr: self.inner.local_addr()?,
            closed: lfdrr::cancel::Cancel::default(),
        })
    }
}
