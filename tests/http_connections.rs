//! The server over real loopback sockets (issue 10, items 3, 4 and 9): header-read and idle
//! timeouts, the connection cap, hyper's own error replies as JSON, and the bounded
//! shutdown. The server runs in this process (`api::server::serve`); the real binary's
//! shutdown is tested in `http_serve_shutdown.rs`.

mod http_support;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use cmm_accuracy::api::server::{serve, ServerConfig, FLUSH_AFTER_CUT};
use cmm_accuracy::api::state::AppState;
use http_support::budgeted_state;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

struct TestServer {
    addr: SocketAddr,
    state: AppState,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

fn test_state(request_timeout_ms: u64, max_cost: u64) -> AppState {
    budgeted_state(request_timeout_ms, 1024 * 1024, 4, max_cost)
}

async fn start(config: ServerConfig, state: AppState) -> TestServer {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let app = cmm_accuracy::api::router(state.clone());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(serve(listener, app, state.clone(), config, async {
        let _ = stopped.await;
    }));
    TestServer {
        addr,
        state,
        stop: Some(stop),
        task,
    }
}

fn config(header_ms: u64, idle_ms: u64, max_connections: usize) -> ServerConfig {
    ServerConfig {
        header_read_timeout: Duration::from_millis(header_ms),
        idle_timeout: Duration::from_millis(idle_ms),
        max_connections,
        shutdown_grace: Duration::from_secs(2),
    }
}

/// Reads until the server closes the connection (or 5 s pass); returns the bytes and when
/// the close came.
async fn read_to_close(stream: &mut TcpStream) -> (String, Instant) {
    let mut bytes = Vec::new();
    let mut buf = [0u8; 16 * 1024];
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, stream.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break,
            Ok(Ok(n)) => bytes.extend_from_slice(&buf[..n]),
            Err(_) => panic!(
                "the server did not close the connection; got {:?}",
                String::from_utf8_lossy(&bytes)
            ),
        }
    }
    (String::from_utf8_lossy(&bytes).into_owned(), Instant::now())
}

/// One complete keep-alive request; returns the response head and body.
async fn request(stream: &mut TcpStream, path: &str) -> (String, String) {
    stream
        .write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut bytes = Vec::new();
    let mut buf = [0u8; 8192];
    loop {
        let n = tokio::time::timeout(Duration::from_secs(10), stream.read(&mut buf))
            .await
            .expect("response in time")
            .unwrap();
        assert!(n > 0, "closed early: {:?}", String::from_utf8_lossy(&bytes));
        bytes.extend_from_slice(&buf[..n]);
        let text = String::from_utf8_lossy(&bytes).into_owned();
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let length: usize = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length: "))
                .and_then(|v| v.trim().parse().ok())
                .unwrap_or(0);
            if body.len() >= length {
                return (head.to_string(), body.to_string());
            }
        }
    }
}

async fn connect(addr: SocketAddr) -> TcpStream {
    TcpStream::connect(addr).await.unwrap()
}

/// A normal client, on a new connection, gets `/healthz` in under 1 s.
async fn assert_normal_client_served(addr: SocketAddr) -> Duration {
    let started = Instant::now();
    let mut stream = connect(addr).await;
    let (head, body) = request(&mut stream, "/healthz").await;
    let took = started.elapsed();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(body.contains("ok"), "{body}");
    assert!(took < Duration::from_secs(1), "normal client took {took:?}");
    took
}

/// Before: axum's server had no header-read timeout, so a slowloris connection was held for
/// ever.
#[tokio::test]
async fn a_slow_head_is_closed_at_the_header_read_timeout() {
    let server = start(config(300, 60_000, 100), test_state(30_000, u64::MAX)).await;
    let mut slow = connect(server.addr).await;
    let opened = Instant::now();
    slow.write_all(b"GET /healthz HTTP/1.1\r\nHo")
        .await
        .unwrap();
    let (bytes, closed) = read_to_close(&mut slow).await;
    let held = closed - opened;
    assert!(bytes.is_empty(), "{bytes}");
    assert!(
        held >= Duration::from_millis(250) && held < Duration::from_secs(2),
        "{held:?}"
    );
    // A connection that sends nothing is held no longer.
    let mut silent = connect(server.addr).await;
    let opened = Instant::now();
    let (_, closed) = read_to_close(&mut silent).await;
    assert!(closed - opened < Duration::from_secs(2));
    assert_eq!(server.state.counters.snapshot().header_timeouts, 2);
    assert_normal_client_served(server.addr).await;
}

/// A kept-alive connection serves several requests, then closes after the idle timeout.
#[tokio::test]
async fn an_idle_keep_alive_connection_is_closed_after_the_idle_timeout() {
    let server = start(config(5_000, 400, 100), test_state(30_000, u64::MAX)).await;
    let mut stream = connect(server.addr).await;
    for i in 0..3 {
        if i > 0 {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let (head, _) = request(&mut stream, "/healthz").await;
        assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    }
    // The idle time counts from the last byte written, just before the response was read.
    let idle_from = Instant::now();
    let (bytes, closed) = read_to_close(&mut stream).await;
    assert!(bytes.is_empty(), "{bytes}");
    let idle = closed - idle_from;
    assert!(
        idle >= Duration::from_millis(350) && idle < Duration::from_secs(3),
        "{idle:?}"
    );
    assert_eq!(server.state.counters.snapshot().idle_closed, 1);
}

/// A bounded number of slow connections (the README's run uses 2 000 with the release
/// build): a normal client is still served in under 1 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_normal_client_is_served_while_slow_connections_are_open() {
    let server = start(ServerConfig::default(), test_state(30_000, u64::MAX)).await;
    let mut slow = Vec::new();
    for _ in 0..300 {
        let mut stream = connect(server.addr).await;
        stream
            .write_all(b"GET /healthz HTTP/1.1\r\nX-a: ")
            .await
            .unwrap();
        slow.push(stream);
    }
    for _ in 0..5 {
        assert_normal_client_served(server.addr).await;
    }
    let open = server.state.counters.snapshot().connections_open;
    assert!(open >= 300, "{open}");
    drop(slow);
}

/// Before: there was no connection cap (20 000 half-open sockets exhausted the file
/// descriptors). At the cap, the oldest connection without a request in flight makes room.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_the_cap_idle_connections_make_room_and_descriptors_stay_bounded() {
    let cap = 50;
    let server = start(config(10_000, 60_000, cap), test_state(30_000, u64::MAX)).await;
    let mut slow = Vec::new();
    for _ in 0..150 {
        let mut stream = connect(server.addr).await;
        let _ = stream.write_all(b"GET /healthz HTTP/1.1\r\n").await;
        slow.push(stream);
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let counters = server.state.counters.snapshot();
    assert!(counters.connections_open <= cap as u64, "{counters:?}");
    assert!(counters.connections_evicted >= 100, "{counters:?}");
    assert_normal_client_served(server.addr).await;
    // The oldest slow connections were closed without a reply.
    let (bytes, _) = read_to_close(&mut slow[0]).await;
    assert!(bytes.is_empty(), "{bytes}");
}

/// When every connection at the cap has a request in flight, a new one is refused with a
/// JSON 503 instead of waiting in the backlog.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cap_full_of_busy_connections_refuses_with_json() {
    let server = start(config(10_000, 60_000, 2), test_state(30_000, u64::MAX)).await;
    let mut uploads = Vec::new();
    for _ in 0..2 {
        let mut stream = connect(server.addr).await;
        // A request whose body is still arriving: in flight until it completes.
        stream
            .write_all(
                b"POST /cmm/estimate HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n\
                  content-length: 100\r\n\r\n{\"vehi",
            )
            .await
            .unwrap();
        uploads.push(stream);
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut refused = connect(server.addr).await;
    let (bytes, _) = read_to_close(&mut refused).await;
    assert!(bytes.starts_with("HTTP/1.1 503"), "{bytes}");
    assert!(bytes.contains("\"too_many_connections\""), "{bytes}");
    assert!(
        bytes.to_ascii_lowercase().contains("retry-after: 1"),
        "{bytes}"
    );
    assert_eq!(server.state.counters.snapshot().connections_refused, 1);
}

/// Before: hyper's own 431 (and 400) came back with an empty, non-JSON body.
#[tokio::test]
async fn hyper_error_replies_are_json() {
    let server = start(ServerConfig::default(), test_state(30_000, u64::MAX)).await;
    let mut stream = connect(server.addr).await;
    let big = "a".repeat(1024 * 1024);
    stream
        .write_all(format!("GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: {big}\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let (reply, _) = read_to_close(&mut stream).await;
    let (head, body) = reply.split_once("\r\n\r\n").expect(&reply);
    assert!(head.starts_with("HTTP/1.1 431"), "{head}");
    assert!(head.contains("content-type: application/json"), "{head}");
    let json: serde_json::Value = serde_json::from_str(body).unwrap();
    assert_eq!(json["error"]["code"], "header_too_large");
    let mut stream = connect(server.addr).await;
    stream.write_all(b"NOT HTTP AT ALL\r\n\r\n").await.unwrap();
    let (reply, _) = read_to_close(&mut stream).await;
    let (head, body) = reply.split_once("\r\n\r\n").expect(&reply);
    assert!(head.starts_with("HTTP/1.1 400"), "{head}");
    let json: serde_json::Value = serde_json::from_str(body).unwrap();
    assert_eq!(json["error"]["code"], "malformed_request");
    assert_normal_client_served(server.addr).await;
}

/// Before: an early 413 closed the connection without `Connection: close`.
#[tokio::test]
async fn an_early_413_says_connection_close_and_closes() {
    let server = start(ServerConfig::default(), test_state(30_000, u64::MAX)).await;
    let mut stream = connect(server.addr).await;
    stream
        .write_all(
            b"POST /cmm/estimate HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n\
              content-length: 10000000\r\n\r\n{\"vehicles\": [",
        )
        .await
        .unwrap();
    let (reply, _) = read_to_close(&mut stream).await;
    assert!(reply.starts_with("HTTP/1.1 413"), "{reply}");
    assert!(reply.contains("connection: close"), "{reply}");
    assert!(reply.contains("\"payload_too_large\""), "{reply}");
}

/// Before: requests cut at the deadline got an empty reply and the process outlived the
/// grace period. Now the cut request gets a JSON 503 and `serve` returns right after.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_cuts_long_work_with_json_and_returns_in_time() {
    let mut server_config = config(10_000, 60_000, 100);
    server_config.shutdown_grace = Duration::from_millis(300);
    let mut server = start(server_config, test_state(600_000, u64::MAX)).await;
    let addr = server.addr;
    let client = tokio::spawn(async move {
        let mut stream = connect(addr).await;
        stream
            .write_all(
                b"GET /accuracy/map?penetration=1e-12&time=2013-04-15T08:30:00Z&cell_m=100&k=5000&format=geojson HTTP/1.1\r\nHost: x\r\n\r\n",
            )
            .await
            .unwrap();
        read_to_close(&mut stream).await
    });
    // An idle kept-alive connection is closed at once by the signal.
    let mut idle = connect(addr).await;
    let (head, _) = request(&mut idle, "/healthz").await;
    assert!(head.starts_with("HTTP/1.1 200"));
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(server.state.pool.snapshot(Duration::ZERO).running, 1);
    let signalled = Instant::now();
    server.stop.take().unwrap().send(()).unwrap();
    let (bytes, _) = read_to_close(&mut idle).await;
    assert!(bytes.is_empty());
    assert!(signalled.elapsed() < Duration::from_millis(200));
    assert!(server.state.shutdown.is_draining());
    let returned = tokio::time::timeout(Duration::from_secs(5), &mut server.task)
        .await
        .expect("serve returned")
        .unwrap();
    returned.unwrap();
    let took = signalled.elapsed();
    assert!(
        took < Duration::from_millis(300) + FLUSH_AFTER_CUT + Duration::from_millis(200),
        "{took:?}"
    );
    let (reply, _) = client.await.unwrap();
    assert!(reply.starts_with("HTTP/1.1 503"), "{reply}");
    assert!(reply.contains("\"shutting_down\""), "{reply}");
    assert!(reply.contains("connection: close"), "{reply}");
    // The cut work was cancelled and gave its permit back.
    let freed = Instant::now();
    while server.state.pool.available() < 4 {
        assert!(
            freed.elapsed() < Duration::from_secs(2),
            "permit held after shutdown"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert_eq!(server.state.counters.snapshot().cut_at_shutdown, 1);
}
