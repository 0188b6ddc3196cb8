//! The accept loop: every connection is counted against a cap, has its request headers
//! read within a deadline, and is served by hyper with upgrades (WebSockets); accept errors
//! such as `EMFILE` back off and the loop keeps serving.
//!
//! `axum::serve` has none of the first two: a client that opens connections and never
//! finishes a request head (slowloris), or thousands of idle keep-alive sockets, would hold
//! file descriptors until `/healthz` itself could not be accepted.
//!
//! - Over the cap, a connection is answered at once with a `503` problem document
//!   (`Retry-After: 1`, `Connection: close`) and closed, never left hanging.
//! - hyper's `header_read_timeout` runs whenever the server waits for a request head: on a
//!   new connection, and between requests on a kept-alive one, so it is the idle timeout
//!   too. A WebSocket, once upgraded, is out of hyper's hands and keeps its own ping/pong
//!   deadline (`ws::PONG_TIMEOUT`); it still holds its place under the cap until it closes.
//! - Under TLS the handshake runs in the connection's own task, within the same deadline as
//!   a request head, so a client that stalls mid-handshake holds one place for at most that
//!   long and never holds up the accept loop. A failed handshake (an untrusted or missing
//!   client certificate, plain HTTP to the TLS port) closes the connection.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::Body;
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto::Builder;
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt as _, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};
use tower::ServiceExt as _;

/// How the accept loop treats connections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ListenOptions {
    /// Connections open at once (the rest are refused with 503).
    pub max_connections: usize,
    /// Longest wait for a whole request head, and between requests on a kept-alive
    /// connection.
    pub header_timeout: Duration,
}

/// The accept loop's counters (for `/metrics`).
#[derive(Debug, Default)]
pub struct ConnStats {
    /// Connections accepted and served.
    pub accepted: AtomicU64,
    /// Connections refused because the cap was reached.
    pub refused: AtomicU64,
    /// Accept errors (out of file descriptors, …), each followed by a back-off.
    pub accept_errors: AtomicU64,
    /// TLS handshakes that failed or did not finish within the header timeout.
    pub tls_refused: AtomicU64,
}

/// How long the loop waits after an accept error before accepting again.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);
/// How long connections get to finish after shutdown begins.
const DRAIN: Duration = Duration::from_secs(5);

/// The answer to a connection over the cap.
fn refusal(max: usize) -> Vec<u8> {
    let body = format!(
        "{{\"type\":\"https://pendulab.invalid/problems/limit\",\"title\":\"Limit reached\",\
         \"status\":503,\"detail\":\"the server holds {max} connections, its limit; retry\"}}"
    );
    format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/problem+json\r\n\
         retry-after: 1\r\nconnection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// A connection (plain TCP or TLS over it) that holds its place under the cap until it is
/// dropped (after an upgrade, the WebSocket owns it), and whose bodiless automatic error
/// answers get a problem body.
struct Counted<S> {
    io: S,
    _place: OwnedSemaphorePermit,
    /// A problem answer replacing hyper's, still being written: (bytes, written so far,
    /// the length of hyper's head to report once done).
    rewrite: Option<(Vec<u8>, usize, usize)>,
}

impl<S: AsyncWrite + Unpin> Counted<S> {
    fn new(io: S, place: OwnedSemaphorePermit) -> Counted<S> {
        Counted {
            io,
            _place: place,
            rewrite: None,
        }
    }

    /// Writes the pending replacement; `Ready(Ok(n))` with hyper's length once it is out.
    fn drain_rewrite(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<usize>> {
        while let Some((bytes, done, reported)) = self.rewrite.as_mut() {
            if *done >= bytes.len() {
                let n = *reported;
                self.rewrite = None;
                return Poll::Ready(Ok(n));
            }
            match Pin::new(&mut self.io).poll_write(cx, &bytes[*done..]) {
                Poll::Ready(Ok(0)) => return Poll::Ready(Err(io::ErrorKind::WriteZero.into())),
                Poll::Ready(Ok(n)) => *done += n,
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => return Poll::Pending,
            }
        }
        Poll::Ready(Ok(0))
    }

    /// If `head` is one of hyper's own answers to a request it could not parse, starts
    /// writing a problem document in its place.
    fn intercept(&mut self, head: &[u8]) -> bool {
        match problem_for_auto_error(head) {
            Some(bytes) => {
                self.rewrite = Some((bytes, 0, head.len()));
                true
            }
            None => false,
        }
    }
}

/// hyper answers a request head it cannot parse by itself, before any service runs, with
/// an empty body: `400` (malformed), `414` (target over 64 KiB) or `431` (head over its
/// read buffer). Those heads are exactly a status line, `content-length: 0` and `date`
/// (and `connection: close`),
/// which no answer of ours is (ours all carry a content type). Returns the problem
/// document answer that replaces such a head, with `connection: close` as hyper closes.
fn problem_for_auto_error(head: &[u8]) -> Option<Vec<u8>> {
    if head.len() > 160 || !head.starts_with(b"HTTP/1.1 4") || !head.ends_with(b"\r\n\r\n") {
        return None;
    }
    let text = std::str::from_utf8(head).ok()?;
    let mut lines = text.split("\r\n");
    let status_line = lines.next()?;
    // hyper adds `connection: close` when it closes after the answer (it always does here).
    let mut rest: Vec<&str> = lines
        .filter(|l| !l.is_empty() && *l != "connection: close")
        .collect();
    rest.sort_unstable();
    let only_length_and_date =
        rest.len() == 2 && rest[0] == "content-length: 0" && rest[1].starts_with("date: ");
    if !only_length_and_date {
        return None;
    }
    let (status, title, kind, detail) = match status_line {
        "HTTP/1.1 400 Bad Request" => (
            400,
            "Bad request",
            "bad-request",
            "the request head is not valid HTTP/1.1 (request line, a header name or value)",
        ),
        "HTTP/1.1 414 URI Too Long" => (
            414,
            "URI too long",
            "uri-too-long",
            "the request target is longer than 65534 bytes",
        ),
        "HTTP/1.1 431 Request Header Fields Too Large" => (
            431,
            "Request header fields too large",
            "header-too-large",
            "the request head is larger than the server reads (about 400 KiB) or has too many headers",
        ),
        _ => return None,
    };
    let reason = &status_line["HTTP/1.1 400 ".len()..];
    let body = format!(
        "{{\"type\":\"https://pendulab.invalid/problems/{kind}\",\"title\":\"{title}\",\
         \"status\":{status},\"detail\":\"{detail}\"}}"
    );
    Some(
        format!(
            "HTTP/1.1 {status} {reason}\r\ncontent-type: application/problem+json\r\n\
             connection: close\r\ncontent-length: {}\r\n\r\n{body}",
            body.len()
        )
        .into_bytes(),
    )
}

impl<S: AsyncRead + Unpin> AsyncRead for Counted<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Counted<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        if self.rewrite.is_some() || self.intercept(buf) {
            return self.drain_rewrite(cx);
        }
        Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        if self.rewrite.is_some() {
            return self.drain_rewrite(cx);
        }
        // An automatic error answer is a lone short head: look only at such writes.
        let total: usize = bufs.iter().map(|b| b.len()).sum();
        if total <= 160 {
            let head: Vec<u8> = bufs.iter().flat_map(|b| b.iter().copied()).collect();
            if self.intercept(&head) {
                return self.drain_rewrite(cx);
            }
        }
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

/// Whether an accept error is the process or system running out of something (back off
/// and retry) rather than one connection failing (just go on).
fn is_resource_error(e: &io::Error) -> bool {
    // EMFILE 24, ENFILE 23, ENOBUFS 105, ENOMEM 12 on Linux.
    matches!(e.raw_os_error(), Some(24 | 23 | 105 | 12))
}

/// Serves `app` on `listener` until `shutdown` resolves, then lets open connections finish
/// (bounded by a drain time). `tune` sets each accepted socket's options; with `tls`, every
/// connection is TLS (HTTPS, WSS).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    opts: ListenOptions,
    stats: Arc<ConnStats>,
    tune: fn(&mut TcpStream),
    tls: Option<Arc<rustls::ServerConfig>>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    let tls = tls.map(tokio_rustls::TlsAcceptor::from);
    let places = Arc::new(Semaphore::new(opts.max_connections.max(1)));
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut shutdown = std::pin::pin!(shutdown);
    let mut tasks = tokio::task::JoinSet::new();
    let mut last_warn: Option<tokio::time::Instant> = None;
    loop {
        let accepted = tokio::select! {
            () = &mut shutdown => break,
            a = listener.accept() => a,
            // Reap finished connection tasks as they end, so the set stays small.
            Some(_) = tasks.join_next(), if !tasks.is_empty() => continue,
        };
        let (mut tcp, _peer) = match accepted {
            Ok(c) => c,
            Err(e) if is_resource_error(&e) => {
                stats.accept_errors.fetch_add(1, Ordering::Relaxed);
                let now = tokio::time::Instant::now();
                if last_warn.is_none_or(|t| now.duration_since(t) > Duration::from_secs(5)) {
                    tracing::warn!(error = %e, "accept failed (out of descriptors?); backing off and serving on");
                    last_warn = Some(now);
                }
                tokio::time::sleep(ACCEPT_BACKOFF).await;
                continue;
            }
            Err(e) => {
                tracing::debug!(error = %e, "accept failed");
                continue;
            }
        };
        let Ok(place) = places.clone().try_acquire_owned() else {
            stats.refused.fetch_add(1, Ordering::Relaxed);
            let answer = refusal(opts.max_connections);
            tasks.spawn(async move {
                let _ = tokio::time::timeout(Duration::from_secs(1), tcp.write_all(&answer)).await;
                let _ = tcp.shutdown().await;
            });
            continue;
        };
        stats.accepted.fetch_add(1, Ordering::Relaxed);
        tune(&mut tcp);
        let app = app.clone();
        let stop = stop_rx.clone();
        let header_timeout = opts.header_timeout;
        match &tls {
            None => {
                tasks.spawn(serve_connection(
                    Counted::new(tcp, place),
                    app,
                    header_timeout,
                    stop,
                ));
            }
            Some(acceptor) => {
                let handshake = acceptor.accept(tcp);
                let stats = stats.clone();
                tasks.spawn(async move {
                    let stream = match tokio::time::timeout(header_timeout, handshake).await {
                        Ok(Ok(s)) => s,
                        Ok(Err(e)) => {
                            stats.tls_refused.fetch_add(1, Ordering::Relaxed);
                            tracing::debug!(error = %e, "TLS handshake failed");
                            return;
                        }
                        Err(_) => {
                            stats.tls_refused.fetch_add(1, Ordering::Relaxed);
                            tracing::debug!("TLS handshake not finished within the header timeout");
                            return;
                        }
                    };
                    serve_connection(Counted::new(stream, place), app, header_timeout, stop).await;
                });
            }
        }
    }
    drop(listener);
    let _ = stop_tx.send(true);
    let drained =
        tokio::time::timeout(DRAIN, async { while tasks.join_next().await.is_some() {} }).await;
    if drained.is_err() {
        tracing::warn!(
            open = tasks.len(),
            "connections still open after the drain time; closing them"
        );
        tasks.abort_all();
    }
    Ok(())
}

/// Serves one connection with hyper (upgrades on) until it ends, or gracefully once `stop`
/// turns true.
async fn serve_connection<S>(
    io: Counted<S>,
    app: Router,
    header_timeout: Duration,
    mut stop: watch::Receiver<bool>,
) where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let service = TowerToHyperService::new(
        app.map_request(|req: hyper::Request<Incoming>| req.map(Body::new)),
    );
    let mut builder = Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(header_timeout);
    let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
    let mut conn = std::pin::pin!(conn);
    tokio::select! {
        r = conn.as_mut() => {
            if let Err(e) = r {
                tracing::trace!(error = %e, "connection ended with an error");
            }
            return;
        }
        _ = stop.wait_for(|s| *s) => conn.as_mut().graceful_shutdown(),
    }
    if let Err(e) = conn.await {
        tracing::trace!(error = %e, "connection ended with an error");
    }
}

/// The soft limit on open file descriptors, from `/proc/self/limits` (none when unreadable).
pub fn fd_limit() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// The default connection cap: the descriptor limit less room for the store, zenoh and
/// device links (128), so accepting can never starve the rest of the server; at least 16,
/// at most 16384.
pub fn default_max_connections() -> usize {
    fd_limit()
        .map(|n| n.saturating_sub(128))
        .unwrap_or(1024)
        .clamp(16, 16_384)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_hypers_bodiless_parse_error_answers_are_replaced() {
        let date = "date: Tue, 15 Dec 2026 09:00:00 GMT";
        for (line, status) in [
            ("HTTP/1.1 431 Request Header Fields Too Large", 431),
            ("HTTP/1.1 414 URI Too Long", 414),
            ("HTTP/1.1 400 Bad Request", 400),
        ] {
            for head in [
                format!("{line}\r\ncontent-length: 0\r\n{date}\r\n\r\n"),
                format!("{line}\r\n{date}\r\ncontent-length: 0\r\n\r\n"),
                format!("{line}\r\nconnection: close\r\ncontent-length: 0\r\n{date}\r\n\r\n"),
            ] {
                let out = problem_for_auto_error(head.as_bytes()).unwrap();
                let out = String::from_utf8(out).unwrap();
                let (h, body) = out.split_once("\r\n\r\n").unwrap();
                assert!(h.starts_with(line), "{h}");
                assert!(h.contains("content-type: application/problem+json"));
                assert!(h.contains(&format!("content-length: {}", body.len())));
                let v: serde_json::Value = serde_json::from_str(body).unwrap();
                assert_eq!(v["status"], status);
                assert!(v["detail"].as_str().unwrap().len() > 10);
            }
        }
        // Our own answers carry a type (or are not errors), and are left alone.
        for head in [
            format!("HTTP/1.1 400 Bad Request\r\ncontent-type: application/problem+json\r\ncontent-length: 0\r\n{date}\r\n\r\n"),
            format!("HTTP/1.1 304 Not Modified\r\ncontent-length: 0\r\n{date}\r\n\r\n"),
            format!("HTTP/1.1 404 Not Found\r\ncontent-length: 0\r\n{date}\r\n\r\n"),
            "HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\n\r\n".to_string(),
            format!("HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\n{date}\r\n\r\nx"),
        ] {
            assert!(problem_for_auto_error(head.as_bytes()).is_none(), "{head}");
        }
    }
}
