//! Shared by the traffic tests: BsmP1 rows, temporary files, the shared-data folder with a
//! visible SKIP, and the distribution file's layout (written out independently of the
//! crate, from the format's documentation, to edit files and seal them again).
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};

use chrono::{TimeZone, Utc};
use cmm_accuracy::traffic::bsmp1::{ingest_files, IngestConfig, IngestOutcome};
use cmm_accuracy::traffic::distribution::fnv1a64;

/// State St / Liberty St, Ann Arbor.
pub const DOWNTOWN: (f64, f64) = (42.2808, -83.7430);
/// Unix time of the BsmP1 epoch, 2004-01-01T00:00:00Z (written out, not the crate's const).
const EPOCH_2004: i64 = 1_072_915_200;

/// BsmP1 Gentime (µs since 2004-01-01T00:00:00Z) of a UTC time.
pub fn gentime(y: i32, mo: u32, d: u32, h: u32, mi: u32, s: u32) -> u64 {
    let unix = Utc
        .with_ymd_and_hms(y, mo, d, h, mi, s)
        .unwrap()
        .timestamp();
    ((unix - EPOCH_2004) * 1_000_000) as u64
}

/// A 19-field BsmP1 row.
pub fn row(rx: u32, file: u64, t: u64, lat: f64, lon: f64, speed: f64, heading: f64) -> String {
    format!(
        "{rx},{file},{rx},{t},123,7,3500,{lat},{lon},250.1,{speed},{heading},0.1,0.2,0.0,0.3,5.0,3276.7,50"
    )
}

/// Writes `lines` to a file in the temp dir, unique to this call: tests of one binary run in
/// parallel threads of one process, and two of them may ask for the same `name` (one would
/// remove or rewrite the file while the other reads it).
pub fn write_temp(name: &str, lines: &[String]) -> PathBuf {
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path =
        std::env::temp_dir().join(format!("cmm-traffic-{}-{call}-{name}", std::process::id()));
    let mut f = std::fs::File::create(&path).unwrap();
    for l in lines {
        f.write_all(l.as_bytes()).unwrap();
        f.write_all(b"\n").unwrap();
    }
    path
}

/// Ingests one file with the default configuration and `threads` threads.
pub fn ingest(path: &Path, threads: usize) -> IngestOutcome {
    ingest_config(
        path,
        &IngestConfig {
            threads,
            ..IngestConfig::default()
        },
    )
}

pub fn ingest_config(path: &Path, config: &IngestConfig) -> IngestOutcome {
    ingest_files(&[path.to_path_buf()], config, |_, _| {}).unwrap()
}

/// The shared BsmP1 folder, or `None` after a SKIP line written straight to the process's
/// stderr (not through `eprintln!`, which the test harness captures and shows only on
/// failure), so that `cargo test` shows the skip.
pub fn shared_data(test: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/spmd");
    if dir.is_dir() {
        Some(dir)
    } else {
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: {test}: {} is absent (see /work/shared/data/README.md)",
            dir.display()
        );
        None
    }
}

/// A distribution file cut into its four parts: magic line, header, payload, checksum line.
pub struct FileParts {
    pub header: serde_json::Value,
    pub payload: serde_json::Value,
}

/// Splits a version-2 file: `MAGIC\n`, header line, payload line, `fnv1a64 <hex>\n`.
pub fn split_file(bytes: &[u8]) -> FileParts {
    let text = std::str::from_utf8(bytes).unwrap();
    let lines: Vec<&str> = text.split_terminator('\n').collect();
    assert_eq!(lines.len(), 4, "magic, header, payload, checksum");
    assert_eq!(lines[0], "CMM-TRAFFIC-DISTRIBUTION");
    assert!(lines[3].starts_with("fnv1a64 "));
    FileParts {
        header: serde_json::from_str(lines[1]).unwrap(),
        payload: serde_json::from_str(lines[2]).unwrap(),
    }
}

/// Position of the header line's newline (the file's second).
pub fn header_end(bytes: &[u8]) -> usize {
    bytes
        .iter()
        .enumerate()
        .filter(|(_, &b)| b == b'\n')
        .nth(1)
        .unwrap()
        .0
}

/// The bytes between the header line and the checksum line: the payload and its newline.
pub fn payload_bytes(bytes: &[u8]) -> &[u8] {
    &bytes[header_end(bytes) + 1..bytes.len() - 25]
}

/// Writes the parts back as a well-sealed file (`payload_bytes` updated), as a careful
/// forger would: the loader's consistency checks must then catch what the checksum cannot.
pub fn seal(parts: &FileParts) -> Vec<u8> {
    let payload = serde_json::to_vec(&parts.payload).unwrap();
    let mut header = parts.header.clone();
    header["payload_bytes"] = payload.len().into();
    let mut out = b"CMM-TRAFFIC-DISTRIBUTION\n".to_vec();
    out.extend_from_slice(&serde_json::to_vec(&header).unwrap());
    out.push(b'\n');
    out.extend_from_slice(&payload);
    out.push(b'\n');
    let hash = fnv1a64(&out);
    out.extend_from_slice(format!("fnv1a64 {hash:016x}\n").as_bytes());
    out
}

/// Rows of `vehicles` vehicles over `days` days from `start` (UTC midnight), each day's
/// trips in file order by vehicle, every trip's rows contiguous and in time order: 1 Hz-ish
/// traces that move through cells, with standstill rows and a sentinel now and then.
pub fn fleet_rows(start: (i32, u32, u32), days: u32, vehicles: u32) -> Vec<String> {
    let mut lines = Vec::new();
    let t0 = gentime(start.0, start.1, start.2, 0, 0, 0);
    for day in 0..u64::from(days) {
        for v in 0..vehicles {
            // Vehicles drive on some days only, at a vehicle-dependent hour.
            if (u64::from(v) * 7 + day * 3) % 5 == 0 {
                continue;
            }
            let v64 = u64::from(v);
            let trip = 1_000 * v64 + day;
            let start_s = day * 86_400 + ((v64 * 5_077 + day * 13_001) % 86_000);
            for i in 0..40u64 {
                let t = t0 + (start_s + i * 45) * 1_000_000;
                let lat = 42.225 + 0.1 * ((v64 * 13 + day * 5 + i) % 97) as f64 / 97.0;
                let lon = -83.80 + 0.12 * ((v64 * 29 + i * 2) % 89) as f64 / 89.0;
                let speed = if i % 9 == 0 { 0.2 } else { 11.0 };
                let heading = ((v64 * 37 + i * 11) % 360) as f64;
                if i == 17 && v % 4 == 0 {
                    lines.push(row(v, trip, t, -89.999992, -180.0, speed, heading));
                } else {
                    lines.push(row(v, trip, t, lat, lon, speed, heading));
                }
            }
        }
    }
    lines
}

/// Gentime field (µs since 2004) of a row written by [`row`].
pub fn row_gentime(line: &str) -> u64 {
    line.split(',').nth(3).unwrap().parse().unwrap()
}
