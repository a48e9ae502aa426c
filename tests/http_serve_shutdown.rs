//! The real binary's shutdown bound (issue 10, item 3): after SIGTERM and
//! `--shutdown-grace-ms`, requests still in flight get a JSON 503 and the process exits
//! within grace + 1 s, even when a pool thread runs work that never checks its token.

#![cfg(unix)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const GRACE_MS: u64 = 500;

/// Starts `serve` on a free port with a long request timeout and no admission budget;
/// returns the child and its address.
fn start() -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--shutdown-grace-ms",
            &GRACE_MS.to_string(),
            "--request-timeout-ms",
            "600000",
            "--accuracy-max-cost",
            &u64::MAX.to_string(),
            "--log-format",
            "json",
        ])
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the server");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let line = lines.next().expect("server exited").unwrap();
        let entry: serde_json::Value = serde_json::from_str(&line).unwrap();
        if entry["message"] == "listening" {
            break entry["addr"].as_str().unwrap().to_string();
        }
    };
    // Keep draining the logs so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, addr)
}

/// Sends `request` and reads the reply until the server closes the connection.
fn exchange(addr: String, request: String) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut stream = TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(30)))
            .unwrap();
        stream.write_all(request.as_bytes()).unwrap();
        let mut reply = String::new();
        let _ = stream.read_to_string(&mut reply);
        reply
    })
}

/// SIGTERM, then the time until the process has exited.
fn terminate(child: &mut Child) -> Duration {
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let signalled = Instant::now();
    loop {
        if let Some(exit) = child.try_wait().unwrap() {
            assert!(exit.success(), "{exit:?}");
            return signalled.elapsed();
        }
        if signalled.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("the server did not exit after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Before: a long pool job kept the process alive past the grace period (or for ever), and
/// the cut request got an empty reply.
#[test]
fn a_long_map_is_cut_with_json_and_the_process_exits_in_time() {
    let (mut child, addr) = start();
    let client = exchange(
        addr,
        "GET /accuracy/map?penetration=1e-12&time=2013-04-15T08:30:00Z&cell_m=100&k=5000&format=geojson \
         HTTP/1.1\r\nHost: x\r\n\r\n"
            .into(),
    );
    std::thread::sleep(Duration::from_millis(400));
    let took = terminate(&mut child);
    assert!(
        took < Duration::from_millis(GRACE_MS + 1000),
        "exited {took:?} after SIGTERM"
    );
    let reply = client.join().unwrap();
    assert!(reply.starts_with("HTTP/1.1 503"), "{reply:?}");
    assert!(reply.contains("application/json"), "{reply}");
    assert!(reply.contains("\"shutting_down\""), "{reply}");
}

/// Work that never checks its token (issue 10's weighted-posterior loop, while it exists;
/// once it is fixed the request simply finishes) does not keep the process alive.
#[test]
fn work_that_ignores_cancellation_does_not_keep_the_process_alive() {
    let (mut child, addr) = start();
    let body = r#"{"method":"weighted","prior":{"std_m":1e-200},"vehicles":[{"fix":[0,0],"lane_point":[0,0],"normal":[1,0],"half_width":1.75}]}"#;
    let client = exchange(
        addr,
        format!(
            "POST /cmm/estimate HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n\
             content-length: {}\r\n\r\n{body}",
            body.len()
        ),
    );
    std::thread::sleep(Duration::from_millis(400));
    let took = terminate(&mut child);
    assert!(
        took < Duration::from_millis(GRACE_MS + 1000),
        "exited {took:?} after SIGTERM"
    );
    let reply = client.join().unwrap();
    // A JSON reply either way: the estimate (fixed estimator) or the cut (stuck one).
    assert!(reply.starts_with("HTTP/1.1 "), "{reply:?}");
    assert!(reply.contains("application/json"), "{reply}");
}
