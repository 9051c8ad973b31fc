//! The server's accept loop, bounded: at most `max_connections` open at
//! once (and never more than the process's file-descriptor limit leaves
//! room for, so job files, checkpoints and the store can always be
//! opened), a connection that has not sent its first bytes (the HTTP/2
//! preface, or a TLS ClientHello) within [`FIRST_BYTES_WITHIN`] is closed,
//! TCP keepalive finds peers that vanished without a FIN, and an accept
//! error (out of descriptors) waits instead of spinning or ending the server.
//!
//! Past the handshake, HTTP/2 pings (the server's heartbeat) close what
//! stops answering.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::server::{Connected, TcpConnectInfo};
use tracing::warn;

/// How long a new connection has to send its first bytes.
pub(crate) const FIRST_BYTES_WITHIN: Duration = Duration::from_secs(10);

/// Bytes a connection must have sent by then: the HTTP/2 client preface is
/// 24 bytes, a TLS ClientHello more.
const FIRST_BYTES: usize = 24;

/// File descriptors kept out of the connection limit, for what the server
/// opens itself (the store, job files, checkpoints, libtorch's threads).
const RESERVED_DESCRIPTORS: u64 = 128;

/// How long to wait after an accept error (out of descriptors) before
/// accepting again.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// TCP keepalive: probes after this idle time, then every interval.
const TCP_KEEPALIVE: Duration = Duration::from_secs(30);
const TCP_KEEPALIVE_INTERVAL: Duration = Duration::from_secs(10);

/// The connection limit this process can hold: `wanted`, lowered to what
/// the file-descriptor limit leaves beyond [`RESERVED_DESCRIPTORS`].
pub(crate) fn connection_limit(wanted: usize) -> usize {
    let descriptors = descriptor_limit().unwrap_or(u64::MAX);
    (wanted as u64).min(descriptors.saturating_sub(RESERVED_DESCRIPTORS).max(1)) as usize
}

/// The soft RLIMIT_NOFILE, from /proc/self/limits (Linux).
fn descriptor_limit() -> Option<u64> {
    let limits = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = limits.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// Accepted connections as tonic takes them, bounded as this module says.
pub(crate) fn incoming(listener: TcpListener, max_connections: usize) -> ReceiverStream<io::Result<Bounded>> {
    incoming_within(listener, max_connections, FIRST_BYTES_WITHIN)
}

fn incoming_within(listener: TcpListener, max_connections: usize, first_bytes_within: Duration) -> ReceiverStream<io::Result<Bounded>> {
    let (tx, rx) = mpsc::channel(16);
    tokio::spawn(accept_loop(listener, Arc::new(Semaphore::new(max_connections)), first_bytes_within, tx));
    ReceiverStream::new(rx)
}

async fn accept_loop(listener: TcpListener, slots: Arc<Semaphore>, first_bytes_within: Duration, tx: mpsc::Sender<io::Result<Bounded>>) {
    loop {
        // At the limit, new connections wait in the kernel's backlog.
        let Ok(permit) = slots.clone().acquire_owned().await else { return };
        let stream = tokio::select! {
            _ = tx.closed() => return,
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    warn!(error = %e, "cannot accept a connection; retrying shortly");
                    tokio::time::sleep(ACCEPT_BACKOFF).await;
                    continue;
                }
            },
        };
        let _ = stream.set_nodelay(true);
        let keepalive = socket2::TcpKeepalive::new().with_time(TCP_KEEPALIVE).with_interval(TCP_KEEPALIVE_INTERVAL);
        let _ = socket2::SockRef::from(&stream).set_tcp_keepalive(&keepalive);
        let bounded = Bounded { stream, read: 0, first_bytes_due: Box::pin(tokio::time::sleep(first_bytes_within)), _permit: permit };
        if tx.send(Ok(bounded)).await.is_err() {
            return;
        }
    }
}

/// An accepted connection holding one of the connection slots, whose reads
/// fail once [`FIRST_BYTES_WITHIN`] has passed without [`FIRST_BYTES`].
pub(crate) struct Bounded {
    stream: TcpStream,
    read: usize,
    first_bytes_due: Pin<Box<tokio::time::Sleep>>,
    _permit: OwnedSemaphorePermit,
}

impl AsyncRead for Bounded {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if this.read < FIRST_BYTES && this.first_bytes_due.as_mut().poll(cx).is_ready() {
            return Poll::Ready(Err(io::Error::new(io::ErrorKind::TimedOut, "no handshake within the first-bytes deadline")));
        }
        let before = buf.filled().len();
        let polled = Pin::new(&mut this.stream).poll_read(cx, buf);
        this.read = this.read.saturating_add(buf.filled().len() - before);
        polled
    }
}

impl AsyncWrite for Bounded {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(mut self: Pin<&mut Self>, cx: &mut Context<'_>, bufs: &[io::IoSlice<'_>]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

/// The TCP stream's own connect info, so tonic's `remote_addr` and (under
/// TLS) `peer_certs` find it where they look.
impl Connected for Bounded {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[test]
    fn the_limit_leaves_room_below_the_descriptor_limit() {
        let descriptors = descriptor_limit().expect("Linux has /proc/self/limits");
        assert!(connection_limit(usize::MAX) as u64 <= descriptors.saturating_sub(RESERVED_DESCRIPTORS).max(1));
        assert_eq!(connection_limit(3), 3);
    }

    #[tokio::test]
    async fn a_connection_that_sends_nothing_is_closed_and_its_slot_freed() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut accepted = incoming_within(listener, 1, Duration::from_millis(300));
        use tokio_stream::StreamExt;
        let _idle = TcpStream::connect(addr).await.unwrap();
        let mut idle_side = accepted.next().await.unwrap().unwrap();
        // The one slot is taken: a second connection waits to be accepted.
        let mut talker = TcpStream::connect(addr).await.unwrap();
        talker.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n").await.unwrap();
        let mut buf = [0u8; 64];
        let read = idle_side.read(&mut buf).await;
        assert_eq!(read.unwrap_err().kind(), io::ErrorKind::TimedOut, "the idle connection's read fails at its deadline");
        drop(idle_side);
        let mut talker_side = accepted.next().await.unwrap().unwrap();
        let n = talker_side.read(&mut buf).await.unwrap();
        assert_eq!(&buf[..n], b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n");
    }
}
