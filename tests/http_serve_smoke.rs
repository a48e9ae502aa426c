//! Real-socket smoke test of `cmm-accuracy serve`: start on a free port, answer /healthz and
//! /cmm/estimate over TCP, log JSON lines with request ids, stop cleanly on SIGTERM.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn http(addr: &str, request: &str) -> String {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    response
}

/// Starts the binary with `args` and `env` (plus `RUST_LOG=info`), stdout piped; returns the
/// child and its stdout lines.
fn spawn_serve(
    args: &[&str],
    env: &[(&str, &str)],
) -> (
    std::process::Child,
    std::io::Lines<BufReader<std::process::ChildStdout>>,
) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .args(args)
        .envs(env.iter().copied())
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the server");
    let lines = BufReader::new(child.stdout.take().unwrap()).lines();
    (child, lines)
}

#[cfg(unix)]
#[test]
fn serve_starts_answers_and_stops_on_sigterm() {
    // Address and log format by environment variable, the rest by flag.
    let (mut child, mut lines) = spawn_serve(
        &["serve", "--pool-threads", "1"],
        &[("CMM_ADDR", "127.0.0.1:0"), ("CMM_LOG_FORMAT", "json")],
    );
    let addr = loop {
        let line = lines
            .next()
            .expect("server exited before listening")
            .unwrap();
        let entry: serde_json::Value = serde_json::from_str(&line)
            .unwrap_or_else(|err| panic!("log line is not JSON ({err}): {line}"));
        if entry["message"] == "listening" {
            break entry["addr"].as_str().unwrap().to_string();
        }
    };
    let health = http(
        &addr,
        "GET /healthz HTTP/1.1\r\nHost: x\r\nx-request-id: smoke-1\r\nConnection: close\r\n\r\n",
    );
    assert!(health.starts_with("HTTP/1.1 200"), "{health}");
    assert!(health.contains("x-request-id: smoke-1"), "{health}");
    let body = r#"{"vehicles":[{"fix":[0.5,0],"lane_point":[0,0],"normal":[1,0],"half_width":1},{"fix":[0,0],"lane_point":[0,0],"normal":[-1,0],"half_width":1},{"fix":[0,0],"lane_point":[0,0],"normal":[0,1],"half_width":1},{"fix":[0,0],"lane_point":[0,0],"normal":[0,-1],"half_width":1}]}"#;
    let estimate = http(
        &addr,
        &format!(
            "POST /cmm/estimate HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        ),
    );
    assert!(estimate.starts_with("HTTP/1.1 200"), "{estimate}");
    assert!(
        estimate.contains(r#""common_error":[0.25,0.0]"#),
        "{estimate}"
    );
    // The request log line carries the request id.
    let logged = lines
        .by_ref()
        .take(20)
        .map_while(Result::ok)
        .any(|line| line.contains("smoke-1") && line.contains("finished processing request"));
    assert!(logged, "no request log line with the request id");
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let started = Instant::now();
    let exit = loop {
        if let Some(exit) = child.try_wait().unwrap() {
            break exit;
        }
        if started.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("server did not stop after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(exit.success(), "exit status {exit:?}");
}

/// A traffic file that cannot be loaded stops `serve` at start-up with an error, before it
/// listens.
#[test]
fn serve_refuses_to_start_with_a_missing_traffic_file() {
    let output = Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--traffic",
            "/nonexistent/traffic.json",
        ])
        .env("RUST_LOG", "info")
        .output()
        .expect("run the binary");
    assert!(!output.status.success());
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(!stdout.contains("listening"), "{stdout}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.starts_with("error:"), "{stderr}");
}

/// Bad flag values are rejected by the argument parser with a usage error.
#[test]
fn serve_rejects_bad_flag_values() {
    let output = Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .args(["serve", "--max-vehicles", "many"])
        .output()
        .expect("run the binary");
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--max-vehicles"));
}

/// Text logs written to a pipe or a file carry no ANSI colour codes (colour is for
/// terminals only).
#[test]
fn text_logs_to_a_pipe_have_no_colour_codes() {
    let (mut child, mut lines) = spawn_serve(
        &["serve", "--addr", "127.0.0.1:0", "--log-format", "text"],
        &[],
    );
    let first = lines.next().expect("a log line").unwrap();
    let _ = child.kill();
    let _ = child.wait();
    assert!(first.contains("listening"), "{first}");
    assert!(!first.contains('\u{1b}'), "ANSI escape in {first:?}");
}
