//! Every `curl` command in README.md's ```` ```sh ```` blocks is run through the router, so the
//! README cannot drift from the service.
//!
//! A comment line `# expect: STATUS [path=value ...]` before a curl command sets the expected
//! HTTP status and top-level (dotted-path) JSON values of its response; without one the status
//! must be 2xx. Commands must target `http://127.0.0.1:8080` (the default `serve` address).

mod http_support;

use std::path::Path;

use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use serde_json::Value;

#[derive(Debug, Default)]
struct Expectation {
    status: Option<u16>,
    fields: Vec<(String, String)>,
}

#[derive(Debug)]
struct CurlCommand {
    line: usize,
    method: Method,
    path: String,
    headers: Vec<(String, String)>,
    body: Option<String>,
    expect: Expectation,
}

/// Splits a shell command into words: single quotes are literal, double quotes allow `\"` and
/// `\\`, a backslash outside quotes escapes the next character (a backslash-newline is a
/// continuation), and a bare `|` ends the command.
fn shell_words(command: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut chars = command.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                in_word = true;
                for q in chars.by_ref() {
                    if q == '\'' {
                        break;
                    }
                    word.push(q);
                }
            }
            '"' => {
                in_word = true;
                while let Some(q) = chars.next() {
                    match q {
                        '"' => break,
                        '\\' if matches!(chars.peek(), Some('"') | Some('\\')) => {
                            word.push(chars.next().unwrap())
                        }
                        _ => word.push(q),
                    }
                }
            }
            '\\' => match chars.next() {
                Some('\n') | None => {}
                Some(next) => {
                    in_word = true;
                    word.push(next);
                }
            },
            c if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            '|' if !in_word => break,
            c => {
                in_word = true;
                word.push(c);
            }
        }
    }
    if in_word {
        words.push(word);
    }
    words
}

/// Whether a command is complete: no open quote and no trailing backslash continuation.
fn is_complete(text: &str) -> bool {
    let mut quote = None;
    let mut escaped = false;
    for c in text.chars() {
        match (quote, c) {
            (_, _) if escaped => escaped = false,
            (None | Some('"'), '\\') => escaped = true,
            (None, '\'' | '"') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            _ => {}
        }
    }
    quote.is_none() && !text.ends_with('\\')
}

fn parse_expectation(comment: &str) -> Expectation {
    let mut parts = comment.split_whitespace();
    let status = parts.next().map(|s| {
        s.parse()
            .unwrap_or_else(|_| panic!("bad expect status in {comment:?}"))
    });
    let fields = parts
        .map(|kv| {
            let (k, v) = kv
                .split_once('=')
                .unwrap_or_else(|| panic!("bad expect field {kv:?}"));
            (k.to_string(), v.to_string())
        })
        .collect();
    Expectation { status, fields }
}

fn parse_curl(words: &[String], line: usize, expect: Expectation) -> CurlCommand {
    let mut method = None;
    let mut url = None;
    let mut headers = Vec::new();
    let mut body = None;
    let mut i = 1;
    while i < words.len() {
        let w = words[i].as_str();
        let mut value = || {
            i += 1;
            words
                .get(i)
                .cloned()
                .unwrap_or_else(|| panic!("README line {line}: {w} needs a value"))
        };
        match w {
            "-s" | "-S" | "-sS" | "-i" | "--silent" | "--show-error" | "--fail-with-body" => {}
            "-X" | "--request" => method = Some(value()),
            "-H" | "--header" => {
                let h = value();
                let (k, v) = h.split_once(':').expect("header has a colon");
                headers.push((k.trim().to_string(), v.trim().to_string()));
            }
            "-d" | "--data" | "--data-raw" | "--data-binary" => body = Some(value()),
            // Where the body goes and what curl prints after it: local output only.
            "-o" | "--output" | "-w" | "--write-out" => {
                value();
            }
            w if w.starts_with("http://") => url = Some(w.to_string()),
            other => panic!("README line {line}: unsupported curl argument {other:?}"),
        }
        i += 1;
    }
    let url = url.unwrap_or_else(|| panic!("README line {line}: curl without URL"));
    let path = url
        .strip_prefix("http://127.0.0.1:8080")
        .unwrap_or_else(|| panic!("README line {line}: use http://127.0.0.1:8080, got {url}"))
        .to_string();
    let method = match method {
        Some(m) => m.parse().expect("HTTP method"),
        None if body.is_some() => Method::POST,
        None => Method::GET,
    };
    CurlCommand {
        line,
        method,
        path,
        headers,
        body,
        expect,
    }
}

/// Every curl command of every ```` ```sh ```` block, with its expectation.
fn readme_curl_commands(readme: &str) -> Vec<CurlCommand> {
    let mut commands = Vec::new();
    let mut in_sh = false;
    let mut pending_expect = None;
    let mut current: Option<(usize, String)> = None;
    for (index, raw) in readme.lines().enumerate() {
        let line_no = index + 1;
        let trimmed = raw.trim();
        if !in_sh {
            in_sh = trimmed == "```sh";
            continue;
        }
        if let Some((start, mut text)) = current.take() {
            text.push('\n');
            text.push_str(raw);
            if !is_complete(&text) {
                current = Some((start, text));
            } else {
                let words = shell_words(&text);
                commands.push(parse_curl(
                    &words,
                    start,
                    pending_expect.take().unwrap_or_default(),
                ));
            }
            continue;
        }
        if trimmed == "```" {
            in_sh = false;
            pending_expect = None;
        } else if let Some(rest) = trimmed.strip_prefix("# expect:") {
            pending_expect = Some(parse_expectation(rest.trim()));
        } else if trimmed.starts_with("curl ") {
            if !is_complete(raw) {
                current = Some((line_no, raw.to_string()));
            } else {
                commands.push(parse_curl(
                    &shell_words(raw),
                    line_no,
                    pending_expect.take().unwrap_or_default(),
                ));
            }
        }
    }
    commands
}

fn lookup<'a>(value: &'a Value, path: &str) -> &'a Value {
    path.split('.')
        .fold(value, |v, key| match key.parse::<usize>() {
            Ok(i) => &v[i],
            Err(_) => &v[key],
        })
}

/// README.md and every page under docs/, each with its curl commands.
fn documents() -> Vec<(String, Vec<CurlCommand>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut paths = vec![root.join("README.md")];
    let mut pages: Vec<_> = std::fs::read_dir(root.join("docs"))
        .map(|dir| {
            dir.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "md"))
                .collect()
        })
        .unwrap_or_default();
    pages.sort();
    paths.extend(pages);
    paths
        .into_iter()
        .map(|path| {
            let text = std::fs::read_to_string(&path).expect("readable page");
            let name = path.strip_prefix(root).unwrap().display().to_string();
            (name, readme_curl_commands(&text))
        })
        .collect()
}

#[tokio::test]
async fn every_readme_curl_example_works() {
    let documents = documents();
    let commands: Vec<(&str, &CurlCommand)> = documents
        .iter()
        .flat_map(|(name, commands)| commands.iter().map(move |c| (name.as_str(), c)))
        .collect();
    assert!(
        documents[0].1.len() >= 6,
        "expected the README's curl examples, found {}",
        documents[0].1.len()
    );
    let app = http_support::app();
    for (page, command) in commands {
        let mut request = Request::builder()
            .method(command.method.clone())
            .uri(&command.path);
        for (k, v) in &command.headers {
            request = request.header(k, v);
        }
        let body = command.body.clone().map(Body::from).unwrap_or_default();
        let reply = http_support::send_request(&app, request.body(body).unwrap()).await;
        let context = format!(
            "{page} line {}: {} {}",
            command.line, command.method, command.path
        );
        match command.expect.status {
            Some(status) => assert_eq!(
                reply.status,
                StatusCode::from_u16(status).unwrap(),
                "{context}: {}",
                reply.text
            ),
            None => assert!(
                reply.status.is_success(),
                "{context}: {} {}",
                reply.status,
                reply.text
            ),
        }
        for (path, expected) in &command.expect.fields {
            let got = lookup(&reply.json, path);
            let got = got
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| got.to_string());
            assert_eq!(&got, expected, "{context}: {path} in {}", reply.text);
        }
    }
}

#[test]
fn shell_words_follow_quoting_rules() {
    assert_eq!(
        shell_words("curl -s -H 'a: b' -d \"{\\\"x\\\": 1}\" \\\n http://h | jq ."),
        ["curl", "-s", "-H", "a: b", "-d", "{\"x\": 1}", "http://h"]
    );
}
