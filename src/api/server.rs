//! The HTTP/1.1 server: our own accept loop around hyper's connection builder, because
//! `axum::serve` has no header-read timeout, no idle timeout and no connection cap.
//!
//! - **Header-read timeout** (`--header-read-timeout-ms`, default 10 s): a new connection must
//!   deliver a complete request head within this time of being accepted, and a kept-alive
//!   connection within this time of the first byte of its next request. A slowloris client
//!   (one header byte every few seconds) is closed at the deadline.
//! - **Idle timeout** (`--idle-timeout-ms`, default 60 s): a kept-alive connection with no
//!   request in flight and no byte written for this long is closed. This also bounds a client
//!   that stops reading a response.
//! - **Connection cap** (`--max-connections`, default 10 000, lowered to the open-file limit
//!   minus 256 when that is smaller): at the cap, the oldest connection without a request in
//!   flight (idle, or still sending its head) is closed to make room; when every connection
//!   has a request in flight the new one gets 503 `too_many_connections` and is closed. File
//!   descriptors never run out, and a normal client is served even while the cap is full of
//!   slow ones.
//! - **hyper's own error replies** (400 for an unparseable request line or header, 414, 431
//!   for a head over [`MAX_HEADER_BYTES`] or more than 100 headers) have an empty body; they
//!   are rewritten on the way out into the service's JSON error shape
//!   (`malformed_request`, `uri_too_long`, `header_too_large`). hyper writes such a reply only
//!   when it could not parse a request, so the service never produced it.
//! - **Shutdown**: on the signal the listener closes, idle connections close, busy ones
//!   finish their request and close; `/readyz` answers 503 `shutting_down`. At the end of the
//!   grace period every request still in flight is answered 503 `shutting_down` (JSON, with
//!   `Connection: close`) and its pool work is cancelled; [`serve`] returns at most
//!   [`FLUSH_AFTER_CUT`] later.

use std::collections::VecDeque;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Notify};

use super::state::AppState;
use super::stats::{bump, Counters};

/// Largest request head (request line plus headers), bytes; larger gets 431. hyper checks
/// it between reads, so a head that arrives in one read may exceed it by up to one read.
pub const MAX_HEADER_BYTES: usize = 64 * 1024;
/// After the cut at the end of the grace period, how long connections get to write their
/// 503 before [`serve`] returns.
pub const FLUSH_AFTER_CUT: Duration = Duration::from_millis(500);
/// File descriptors kept free below the open-file limit (listener, logs, distribution file,
/// blocking pool).
pub const RESERVED_FDS: u64 = 256;

/// Connection limits and timeouts (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerConfig {
    pub header_read_timeout: Duration,
    pub idle_timeout: Duration,
    pub max_connections: usize,
    pub shutdown_grace: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            header_read_timeout: Duration::from_secs(10),
            idle_timeout: Duration::from_secs(60),
            max_connections: 10_000,
            shutdown_grace: Duration::from_secs(10),
        }
    }
}

/// The soft limit on open files of this process (`None` where it cannot be read).
pub fn open_files_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut limit = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit only writes the struct it is given, which lives on this stack.
        let rc = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) };
        #[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every unix
        (rc == 0).then_some(limit.rlim_cur as u64)
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// `wanted`, lowered so that every connection has a file descriptor to spare.
pub fn effective_max_connections(wanted: usize, open_files: Option<u64>) -> usize {
    match open_files {
        Some(limit) => wanted.min(limit.saturating_sub(RESERVED_FDS).max(1) as usize),
        None => wanted,
    }
    .max(1)
}

const NONE: u64 = u64::MAX;

/// What the accept loop, the connection task, its I/O and its service share about one
/// connection. Times are milliseconds since the server's epoch.
#[derive(Debug)]
struct Conn {
    epoch: Instant,
    in_flight: AtomicUsize,
    /// Last write, the end of the last request, or the accept.
    last_active_ms: AtomicU64,
    /// When the head of the next request started to arrive (`NONE`: not reading a head).
    head_started_ms: AtomicU64,
    /// Wakes the connection task: a head started (new deadline) or the connection is evicted.
    wake: Notify,
    evicted: std::sync::atomic::AtomicBool,
}

enum Expiry {
    Header,
    Idle,
}

impl Conn {
    fn new(epoch: Instant) -> Self {
        let now = epoch.elapsed().as_millis() as u64;
        Self {
            epoch,
            in_flight: AtomicUsize::new(0),
            last_active_ms: AtomicU64::new(now),
            // A new connection must send its first head in time, like any other head.
            head_started_ms: AtomicU64::new(now),
            wake: Notify::new(),
            evicted: std::sync::atomic::AtomicBool::new(false),
        }
    }

    fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    fn busy(&self) -> bool {
        self.in_flight.load(Ordering::Relaxed) > 0
    }

    /// When the connection expires unless something happens, and why.
    fn deadline(&self, config: &ServerConfig) -> (u64, Option<Expiry>) {
        let ms = |d: Duration| d.as_millis() as u64;
        if self.busy() {
            // The request timeout bounds the request; look again one idle period later.
            return (self.now_ms() + ms(config.idle_timeout), None);
        }
        match self.head_started_ms.load(Ordering::Relaxed) {
            NONE => (
                self.last_active_ms.load(Ordering::Relaxed) + ms(config.idle_timeout),
                Some(Expiry::Idle),
            ),
            started => (
                started + ms(config.header_read_timeout),
                Some(Expiry::Header),
            ),
        }
    }

    fn request_started(&self) {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        self.head_started_ms.store(NONE, Ordering::Relaxed);
    }

    fn request_finished(&self) {
        self.last_active_ms.store(self.now_ms(), Ordering::Relaxed);
        self.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Ends the request's in-flight mark when the service future completes or is dropped.
struct InFlight(Arc<Conn>);

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.request_finished();
    }
}

/// The live connections, oldest first, for eviction at the cap.
#[derive(Debug, Default)]
struct Registry {
    count: AtomicUsize,
    order: Mutex<VecDeque<Weak<Conn>>>,
}

impl Registry {
    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<Weak<Conn>>> {
        self.order.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn add(&self, conn: &Arc<Conn>) {
        self.count.fetch_add(1, Ordering::Relaxed);
        let mut order = self.lock();
        // Ended connections leave dead entries; prune when they are half of the queue.
        if order.len() > 64 && order.len() > 2 * self.count.load(Ordering::Relaxed) {
            order.retain(|w| w.strong_count() > 0);
        }
        order.push_back(Arc::downgrade(conn));
    }

    /// Closes the oldest connection without a request in flight; false when there is none.
    fn evict_one(&self) -> bool {
        let mut order = self.lock();
        for _ in 0..order.len() {
            let Some(weak) = order.pop_front() else { break };
            let Some(conn) = weak.upgrade() else { continue };
            if conn.busy() || conn.evicted.load(Ordering::Relaxed) {
                order.push_back(weak);
                continue;
            }
            conn.evicted.store(true, Ordering::Relaxed);
            conn.wake.notify_one();
            return true;
        }
        false
    }
}

/// Decrements the live count when a connection task ends.
struct Live(Arc<Registry>, Arc<Counters>);

impl Drop for Live {
    fn drop(&mut self) {
        self.0.count.fetch_sub(1, Ordering::Relaxed);
        self.1.connections_open.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The reply to a connection refused at the cap.
static REFUSED: std::sync::LazyLock<Vec<u8>> = std::sync::LazyLock::new(|| {
    json_reply(
        "503 Service Unavailable",
        "retry-after: 1\r\n",
        "too_many_connections",
        "the server is at its connection cap (serve --max-connections); retry",
    )
});

/// A complete `Connection: close` reply with the JSON error body.
fn json_reply(status: &str, extra_headers: &str, code: &str, message: &str) -> Vec<u8> {
    let body = format!(r#"{{"error":{{"code":"{code}","message":"{message}"}}}}"#);
    format!(
        "HTTP/1.1 {status}\r\ncontent-type: application/json\r\n{extra_headers}\
         connection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// Serves `app` on `listener` until `signal` resolves, then shuts down as the module docs
/// say. `state` must be the router's state (its counters and shutdown sequence are used).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    state: AppState,
    config: ServerConfig,
    signal: impl Future<Output = ()>,
) -> io::Result<()> {
    let epoch = Instant::now();
    let registry = Arc::new(Registry::default());
    let (drain_tx, drain_rx) = watch::channel(false);
    let counters = Arc::clone(&state.counters);
    tokio::pin!(signal);
    loop {
        let accepted = tokio::select! {
            accepted = listener.accept() => accepted,
            () = &mut signal => break,
        };
        let stream = match accepted {
            Ok((stream, _peer)) => stream,
            Err(err) => {
                // EMFILE and friends: back off instead of spinning; logged at a limited rate.
                if !is_per_connection_error(&err) {
                    counters.connections_refused.note();
                    tracing::debug!(error = %err, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                continue;
            }
        };
        bump(&counters.connections_accepted);
        if registry.count.load(Ordering::Relaxed) >= config.max_connections {
            if registry.evict_one() {
                counters.connections_evicted.note();
            } else {
                counters.connections_refused.note();
                let _ = stream.try_write(&REFUSED);
                continue;
            }
        }
        let _ = stream.set_nodelay(true);
        let conn = Arc::new(Conn::new(epoch));
        registry.add(&conn);
        counters.connections_open.fetch_add(1, Ordering::Relaxed);
        let live = Live(Arc::clone(&registry), Arc::clone(&counters));
        tokio::spawn(run_connection(
            stream,
            app.clone(),
            conn,
            config,
            Arc::clone(&counters),
            drain_rx.clone(),
            live,
        ));
    }
    drop(listener);
    tracing::info!("shutdown signal received; draining requests in flight");
    state.shutdown.start_draining();
    let _ = drain_tx.send(true);
    let all_closed = wait_until_closed(&registry, config.shutdown_grace).await;
    if !all_closed {
        tracing::warn!(
            grace_ms = config.shutdown_grace.as_millis() as u64,
            connections = registry.count.load(Ordering::Relaxed),
            "grace period over; cutting requests in flight with 503 shutting_down"
        );
        state.shutdown.cut();
        state.pool.close();
        wait_until_closed(&registry, FLUSH_AFTER_CUT).await;
    }
    Ok(())
}

async fn wait_until_closed(registry: &Registry, limit: Duration) -> bool {
    let deadline = tokio::time::Instant::now() + limit;
    while registry.count.load(Ordering::Relaxed) > 0 {
        if tokio::time::Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    true
}

/// Errors of one accepted connection that say nothing about the listener.
fn is_per_connection_error(err: &io::Error) -> bool {
    matches!(
        err.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
    )
}

async fn run_connection(
    stream: TcpStream,
    app: Router,
    conn: Arc<Conn>,
    config: ServerConfig,
    counters: Arc<Counters>,
    mut drain: watch::Receiver<bool>,
    _live: Live,
) {
    let io = TokioIo::new(TrackedIo {
        inner: stream,
        conn: Arc::clone(&conn),
        replacement: None,
        replaced: false,
    });
    let service_conn = Arc::clone(&conn);
    let service = hyper::service::service_fn(move |request: hyper::Request<Incoming>| {
        service_conn.request_started();
        let in_flight = InFlight(Arc::clone(&service_conn));
        let app = app.clone();
        async move {
            let _in_flight = in_flight;
            let mut app = app;
            // `Router` is always ready (its error type is `Infallible`); polling it first
            // keeps to the `Service` contract.
            use tower_service::Service;
            std::future::poll_fn(|cx| {
                Service::<hyper::Request<Incoming>>::poll_ready(&mut app, cx)
            })
            .await?;
            app.call(request).await
        }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        // Our own deadlines (module docs) replace hyper's, which cannot tell a head in
        // progress from an idle keep-alive connection.
        .header_read_timeout(None)
        .max_buf_size(MAX_HEADER_BYTES);
    let connection = builder.serve_connection(io, service);
    tokio::pin!(connection);
    let mut draining = *drain.borrow();
    if draining {
        return;
    }
    loop {
        let (deadline_ms, _) = conn.deadline(&config);
        let wake_at =
            tokio::time::Instant::from_std(conn.epoch + Duration::from_millis(deadline_ms));
        tokio::select! {
            result = connection.as_mut() => {
                if let Err(err) = result {
                    tracing::debug!(error = %err, "connection ended with an error");
                }
                return;
            }
            () = tokio::time::sleep_until(wake_at) => {
                // Something may have happened meanwhile: look again.
                let (deadline_ms, expiry) = conn.deadline(&config);
                if conn.now_ms() < deadline_ms {
                    continue;
                }
                match expiry {
                    Some(Expiry::Header) => { counters.header_timeouts.note(); return; }
                    Some(Expiry::Idle) => { bump(&counters.idle_closed); return; }
                    None => continue,
                }
            }
            () = conn.wake.notified() => {
                if conn.evicted.load(Ordering::Relaxed) {
                    return;
                }
            }
            changed = drain.changed(), if !draining => {
                draining = true;
                if changed.is_err() || !conn.busy() {
                    return;
                }
                connection.as_mut().graceful_shutdown();
            }
        }
    }
}

/// The connection's socket, recording activity for the deadlines and rewriting hyper's own
/// error replies into JSON (see the module docs).
struct TrackedIo {
    inner: TcpStream,
    conn: Arc<Conn>,
    /// A rewritten reply still being written, and how much of it is written.
    replacement: Option<(Vec<u8>, usize)>,
    /// Whether a reply was rewritten (the connection then ends).
    replaced: bool,
}

impl TrackedIo {
    fn poll_replacement(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while let Some((bytes, written)) = &mut self.replacement {
            if *written == bytes.len() {
                self.replacement = None;
                break;
            }
            match Pin::new(&mut self.inner).poll_write(cx, &bytes[*written..]) {
                Poll::Ready(Ok(0)) => return Poll::Ready(Err(io::ErrorKind::WriteZero.into())),
                Poll::Ready(Ok(n)) => *written += n,
                Poll::Ready(Err(err)) => return Poll::Ready(Err(err)),
                Poll::Pending => return Poll::Pending,
            }
        }
        Poll::Ready(Ok(()))
    }
}

impl AsyncRead for TrackedIo {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let polled = Pin::new(&mut self.inner).poll_read(cx, buf);
        if buf.filled().len() > before
            && !self.conn.busy()
            && self.conn.head_started_ms.load(Ordering::Relaxed) == NONE
        {
            // The first byte of the next request head: its deadline starts now.
            let now = self.conn.now_ms();
            self.conn.head_started_ms.store(now, Ordering::Relaxed);
            self.conn.wake.notify_one();
        }
        polled
    }
}

impl AsyncWrite for TrackedIo {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        if let Poll::Ready(Err(err)) = self.poll_replacement(cx) {
            return Poll::Ready(Err(err));
        }
        if self.replacement.is_none() && !self.conn.busy() {
            if let Some(reply) = json_for_hyper_error(buf) {
                // Taken whole; written by poll_replacement (here, on flush and on shutdown).
                self.replacement = Some((reply, 0));
                self.replaced = true;
                return match self.poll_replacement(cx) {
                    Poll::Ready(Err(err)) => Poll::Ready(Err(err)),
                    _ => Poll::Ready(Ok(buf.len())),
                };
            }
        }
        if self.replacement.is_some() {
            return Poll::Pending;
        }
        let polled = Pin::new(&mut self.inner).poll_write(cx, buf);
        if let Poll::Ready(Ok(n)) = polled {
            if n > 0 {
                let now = self.conn.now_ms();
                self.conn.last_active_ms.store(now, Ordering::Relaxed);
            }
        }
        polled
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        std::task::ready!(self.poll_replacement(cx))?;
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        std::task::ready!(self.poll_replacement(cx))?;
        if self.replaced {
            // Discard what the client already sent (the rest of an oversized head), so that
            // closing sends FIN rather than RST, which could destroy the reply in flight.
            let mut scratch = [0u8; 16 * 1024];
            let mut budget = 1 << 20;
            while budget > 0 {
                match self.inner.try_read(&mut scratch) {
                    Ok(n) if n > 0 => budget -= n.min(budget),
                    _ => break,
                }
            }
        }
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// A JSON reply for one of hyper's own error replies (an empty-bodied 400, 414 or 431 head,
/// written only when hyper could not parse a request), or `None` for anything else.
fn json_for_hyper_error(buf: &[u8]) -> Option<Vec<u8>> {
    let head = std::str::from_utf8(buf).ok()?;
    let status_line = head.split("\r\n").next()?;
    let status = status_line
        .strip_prefix("HTTP/1.1 ")
        .or_else(|| status_line.strip_prefix("HTTP/1.0 "))?
        .get(..3)?;
    let lower = head.to_ascii_lowercase();
    if !head.ends_with("\r\n\r\n")
        || !lower.contains("\r\ncontent-length: 0\r\n")
        || lower.contains("\r\ncontent-type:")
    {
        return None;
    }
    let (status, code, message) = match status {
        "400" => (
            "400 Bad Request",
            "malformed_request",
            "the request line or a header is not valid HTTP/1.1",
        ),
        "414" => (
            "414 URI Too Long",
            "uri_too_long",
            "the request target is too long",
        ),
        "431" => (
            "431 Request Header Fields Too Large",
            "header_too_large",
            "the request head is too large (the limit is about 64 KiB) or has more than 100 headers",
        ),
        _ => return None,
    };
    Some(json_reply(status, "", code, message))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hyper_error_heads_become_json_and_nothing_else_does() {
        let hyper_431 = b"HTTP/1.1 431 Request Header Fields Too Large\r\nconnection: close\r\n\
content-length: 0\r\ndate: Mon, 15 Apr 2013 12:00:00 GMT\r\n\r\n";
        let reply = String::from_utf8(json_for_hyper_error(hyper_431).unwrap()).unwrap();
        let (head, body) = reply.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 431 "), "{head}");
        assert!(
            head.contains(&format!("content-length: {}", body.len())),
            "{head}"
        );
        let json: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(json["error"]["code"], "header_too_large");
        // Our own responses have a content type and a body: left alone.
        let ours = b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\n\
content-length: 10\r\n\r\n";
        assert!(json_for_hyper_error(ours).is_none());
        assert!(json_for_hyper_error(b"{\"rms_m\": 1}").is_none());
        assert!(json_for_hyper_error(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n").is_none());
    }

    #[test]
    fn the_refusal_is_a_well_formed_json_reply() {
        let text = std::str::from_utf8(&REFUSED).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(
            head.contains(&format!("content-length: {}", body.len())),
            "{head}"
        );
        let json: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(json["error"]["code"], "too_many_connections");
    }

    #[test]
    fn the_cap_respects_the_open_file_limit() {
        assert_eq!(effective_max_connections(10_000, Some(20_000)), 10_000);
        assert_eq!(effective_max_connections(10_000, Some(1_024)), 768);
        assert_eq!(effective_max_connections(10_000, Some(10)), 1);
        assert_eq!(effective_max_connections(500, None), 500);
    }
}
