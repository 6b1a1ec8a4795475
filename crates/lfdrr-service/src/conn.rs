//! Connections that cannot hold the service: a client that sends nothing (before its first
//! request or between requests) is dropped after the read timeout, and one that does not take
//! its response (a write blocked, e.g. a reader at one byte per second) after the write
//! timeout; either way its connection closes and its response buffer is freed.
//!
//! The read timer runs only while the connection waits for a request: from its opening, and
//! from each flushed response until the next byte arrives; never while a request is being
//! handled, however long that takes (the request timeout bounds that).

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

/// A listener whose connections are [`TimedIo`]s.
pub struct TimedListener {
    pub inner: TcpListener,
    pub read_timeout: Duration,
    pub write_timeout: Duration,
}

impl axum::serve::Listener for TimedListener {
    type Io = TimedIo;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        let (io, addr) = axum::serve::Listener::accept(&mut self.inner).await;
        (
            TimedIo::new(io, self.read_timeout, self.write_timeout),
            addr,
        )
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        self.inner.local_addr()
    }
}
