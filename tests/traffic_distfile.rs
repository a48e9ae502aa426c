//! The distribution file (format 2) refuses tampered and corrupted files: the edits named in
//! issue 10 (coverage box, days observed, name), every single-byte change, every truncation,
//! seeded random corruptions, and, sealed again with a valid checksum, every internal
//! inconsistency the loader checks. Each refusal says what is wrong.

use cmm_accuracy::traffic::distribution::TrafficDistribution;
use cmm_accuracy::traffic::{AccuracyService, DistributionError};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

mod traffic_support;
use traffic_support::{fleet_rows, header_end, ingest, seal, split_file, write_temp, FileParts};

/// A small real ingest: 3 days, 6 vehicles.
fn sample_bytes() -> Vec<u8> {
    let path = write_temp("distfile-sample.csv", &fleet_rows((2013, 4, 15), 3, 6));
    let out = ingest(&path, 1);
    std::fs::remove_file(path).ok();
    out.distribution.to_bytes().unwrap()
}

fn load(bytes: &[u8]) -> Result<TrafficDistribution, DistributionError> {
    TrafficDistribution::from_bytes(bytes)
}

fn replace_once(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    let text = String::from_utf8(bytes.to_vec()).unwrap();
    assert_eq!(text.matches(from).count(), 1, "{from:?} occurs once");
    text.replacen(from, to, 1).into_bytes()
}

#[test]
fn the_issue_tamperings_are_refused() {
    let bytes = sample_bytes();
    assert!(load(&bytes).is_ok());
    // Each edit keeps the file's length and its JSON valid.
    let days = split_file(&bytes).header["days_observed"].as_u64().unwrap();
    // 3 UTC days from midnight UTC touch 4 local dates (UTC midnight is 20:00 EDT).
    assert_eq!(days, 4);
    for (from, to) in [
        ("\"max_lat\":42.3279", "\"max_lat\":42.9279"),
        (
            "\"days_observed\":4,\"observed_utc_hours\"",
            "\"days_observed\":5,\"observed_utc_hours\"",
        ),
        ("\"name\":\"bsmp1\"", "\"name\":\"bsmp2\""),
    ] {
        let edited = replace_once(&bytes, from, to);
        assert_eq!(edited.len(), bytes.len());
        match load(&edited) {
            Err(e @ DistributionError::ChecksumMismatch { .. }) => {
                assert_eq!(e.code(), "checksum_mismatch");
                assert!(e.to_string().contains("checksum mismatch"), "{e}");
            }
            other => panic!("{to}: {other:?}"),
        }
    }
    // The service refuses the file too, so /accuracy can never answer from it.
    let path = std::env::temp_dir().join(format!("cmm-distfile-{}.ctd", std::process::id()));
    std::fs::write(
        &path,
        replace_once(&bytes, "\"max_lat\":42.3279", "\"max_lat\":42.9279"),
    )
    .unwrap();
    assert!(matches!(
        AccuracyService::load(&path),
        Err(DistributionError::ChecksumMismatch { .. })
    ));
    std::fs::remove_file(path).ok();
}

#[test]
fn every_single_byte_change_and_every_truncation_is_refused() {
    let bytes = sample_bytes();
    // Every byte of the magic line, the header and the checksum line, three ways; every 7th
    // byte of the payload one way (each load hashes the whole file, so all of them would
    // take minutes in a debug build; FNV-1a changes on any single-byte change anyway).
    let header_end = header_end(&bytes);
    let seal_start = bytes.len() - 25;
    for pos in 0..bytes.len() {
        let flips: &[u8] = if pos <= header_end || pos >= seal_start {
            &[0x01, 0x20, 0x80]
        } else if pos % 7 == 0 {
            &[0x01]
        } else {
            &[]
        };
        for &flip in flips {
            let mut bad = bytes.clone();
            bad[pos] ^= flip;
            assert!(load(&bad).is_err(), "byte {pos} ^ {flip:#x} was accepted");
        }
    }
    for len in 0..bytes.len() {
        assert!(
            load(&bytes[..len]).is_err(),
            "cut to {len} bytes was accepted"
        );
    }
    let mut longer = bytes.clone();
    longer.extend_from_slice(b"\n");
    assert!(load(&longer).is_err(), "a trailing byte was accepted");
}

#[test]
fn seeded_random_corruptions_are_refused() {
    let bytes = sample_bytes();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(105);
    for case in 0..2_000 {
        let mut bad = bytes.clone();
        match case % 4 {
            // Overwrite 1 to 8 random bytes with random values.
            0 | 1 => {
                for _ in 0..rng.random_range(1..=8) {
                    let i = rng.random_range(0..bad.len());
                    bad[i] = rng.random();
                }
            }
            // Swap two bytes.
            2 => {
                let (i, j) = (
                    rng.random_range(0..bad.len()),
                    rng.random_range(0..bad.len()),
                );
                bad.swap(i, j);
            }
            // Delete a random span.
            _ => {
                let i = rng.random_range(0..bad.len());
                let n = rng.random_range(1..=32).min(bad.len() - i);
                bad.drain(i..i + n);
            }
        }
        if bad != bytes {
            assert!(load(&bad).is_err(), "corruption {case} was accepted");
        }
    }
}

/// Applies `edit` to the parsed file, seals it again with a valid checksum and returns the
/// error message of the load.
fn resealed_error(bytes: &[u8], what: &str, edit: impl FnOnce(&mut FileParts)) -> String {
    let mut parts = split_file(bytes);
    edit(&mut parts);
    match load(&seal(&parts)) {
        Ok(_) => panic!("{what}: the resealed edit was accepted"),
        Err(e) => e.to_string(),
    }
}

/// The first cell of the first non-empty hour-of-week bin: (bin index, cell).
fn first_cell(parts: &FileParts) -> (usize, Value) {
    let bins = parts.payload["hour_of_week"].as_array().unwrap();
    let b = bins
        .iter()
        .position(|b| !b["cells"].as_array().unwrap().is_empty())
        .unwrap();
    (b, bins[b]["cells"][0].clone())
}

#[test]
fn resealed_inconsistencies_are_refused_with_their_reason() {
    let bytes = sample_bytes();
    // Resealed unchanged, the file loads: the edits below are what the loader refuses.
    assert!(load(&seal(&split_file(&bytes))).is_ok());
    type Edit = Box<dyn FnOnce(&mut FileParts)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "coverage edited (issue 10)",
            Box::new(|p| p.header["coverage"]["max_lat"] = json!(42.9279)),
            "57 × 61 grid, but its coverage box",
        ),
        (
            "grid size",
            Box::new(|p| p.header["grid_nx"] = json!(58)),
            "58 × 61 grid",
        ),
        (
            "header days_observed",
            Box::new(|p| p.header["days_observed"] = json!(5)),
            "says 5 days observed",
        ),
        (
            "a bin's days_observed",
            Box::new(|p| {
                let bins = p.payload["hour_of_week"].as_array_mut().unwrap();
                for bin in bins.iter_mut().take(24) {
                    let d = bin["days_observed"].as_u64().unwrap();
                    bin["days_observed"] = json!(d + 1);
                }
            }),
            "days observed, but the observed hours fall on",
        ),
        (
            "one hour's days_observed",
            Box::new(|p| p.payload["hour_of_week"][5]["days_observed"] = json!(9)),
            "of the same day has",
        ),
        (
            "observed hours moved",
            Box::new(|p| {
                let h = p.header["observed_utc_hours"][0][0].as_i64().unwrap();
                p.header["observed_utc_hours"][0][0] = json!(h - 24 * 3);
            }),
            "local dates",
        ),
        (
            "observed hours before 2004",
            Box::new(|p| p.header["observed_utc_hours"] = json!([[10, 20]])),
            "outside 2004..2100",
        ),
        (
            "observed hours overlapping",
            Box::new(|p| {
                let r = p.header["observed_utc_hours"][0].clone();
                p.header["observed_utc_hours"]
                    .as_array_mut()
                    .unwrap()
                    .insert(0, r);
            }),
            "overlaps or touches",
        ),
        (
            "cell off the grid",
            Box::new(|p| {
                let (b, _) = first_cell(p);
                p.payload["hour_of_week"][b]["cells"][0]["cx"] = json!(57);
            }),
            "off the 57 × 61 grid",
        ),
        (
            "cell repeated",
            Box::new(|p| {
                let (b, cell) = first_cell(p);
                p.payload["hour_of_week"][b]["cells"]
                    .as_array_mut()
                    .unwrap()
                    .insert(0, cell);
            }),
            "repeated or out of row-major order",
        ),
        (
            "count not whole",
            Box::new(|p| {
                let (b, _) = first_cell(p);
                p.payload["hour_of_week"][b]["cells"][0]["mean_vehicles"] = json!(0.123);
            }),
            "not a whole number of vehicles",
        ),
        (
            "negative mean",
            Box::new(|p| {
                let (b, _) = first_cell(p);
                p.payload["hour_of_week"][b]["cells"][0]["mean_vehicles"] = json!(-1.0);
            }),
            "negative or non-finite mean",
        ),
        (
            "profile missing",
            Box::new(|p| {
                let (b, _) = first_cell(p);
                p.payload["hour_of_week"][b]["cells"][0]["heading_profile"] = json!(1_000_000);
            }),
            "heading profile 1000000 does not exist",
        ),
        (
            "profile unused",
            Box::new(|p| {
                p.payload["heading_profiles"]
                    .as_array_mut()
                    .unwrap()
                    .push(json!(vec![1.0; 36]))
            }),
            "is not used by any cell",
        ),
        (
            "profile too short",
            Box::new(|p| {
                p.payload["heading_profiles"][0]
                    .as_array_mut()
                    .unwrap()
                    .pop();
            }),
            "35 bins, expected 36",
        ),
        (
            "profile weight not whole",
            Box::new(|p| p.payload["heading_profiles"][0][0] = json!(0.5)),
            "not a whole record count",
        ),
        (
            "profile weight negative",
            Box::new(|p| p.payload["heading_profiles"][0][0] = json!(-2.0)),
            "negative or non-finite weight",
        ),
        (
            "bins missing",
            Box::new(|p| {
                p.payload["month_hour"].as_array_mut().unwrap().pop();
            }),
            "month_hour has 287 bins",
        ),
        (
            "unknown time zone",
            Box::new(|p| p.header["time_zone"] = json!("Mars/Olympus")),
            "unknown time zone",
        ),
        (
            "reversed box",
            Box::new(|p| p.header["coverage"]["min_lat"] = json!(43.0)),
            "invalid coverage box",
        ),
        (
            "name with a newline",
            Box::new(|p| p.header["name"] = json!("a\nb")),
            "without control characters",
        ),
        (
            "empty name",
            Box::new(|p| p.header["name"] = json!("")),
            "1 to 200 characters",
        ),
        (
            "heading bins",
            Box::new(|p| p.header["heading_bins"] = json!(72)),
            "72 heading bins",
        ),
        (
            "unknown header field",
            Box::new(|p| p.header["colour"] = json!("red")),
            "unknown field `colour`",
        ),
        (
            "missing header field",
            Box::new(|p| {
                p.header.as_object_mut().unwrap().remove("source");
            }),
            "missing field `source`",
        ),
        (
            "wrong type",
            Box::new(|p| p.header["cell_size_m"] = json!("200")),
            "header field `cell_size_m`",
        ),
        (
            "payload field",
            Box::new(|p| p.payload["hour_of_week"][3]["days_observed"] = json!(-1)),
            "payload field `hour_of_week[3].days_observed`",
        ),
        (
            "hours without days",
            Box::new(|p| p.header["days_observed"] = Value::Null),
            "both given or both null",
        ),
        (
            "format_version as a string (item 9)",
            Box::new(|p| p.header["format_version"] = json!("2")),
            "format_version must be a non-negative integer, got the string \"2\"",
        ),
        (
            "format_version missing",
            Box::new(|p| {
                p.header.as_object_mut().unwrap().remove("format_version");
            }),
            "the header has no format_version field",
        ),
        (
            "format_version fractional",
            Box::new(|p| p.header["format_version"] = json!(2.5)),
            "got 2.5",
        ),
        (
            "version 1",
            Box::new(|p| p.header["format_version"] = json!(1)),
            "Rebuild it from its sources with `cmm-accuracy ingest`",
        ),
        (
            "version 4",
            Box::new(|p| p.header["format_version"] = json!(4)),
            "written by a newer cmm-accuracy",
        ),
    ];
    let count = cases.len();
    for (what, edit, expected) in cases {
        let message = resealed_error(&bytes, what, edit);
        assert!(
            message.contains(expected),
            "{what}: {message:?} lacks {expected:?}"
        );
    }
    assert!(count >= 26, "at least the reporter's 26 kinds");
}

#[test]
fn a_version_1_file_is_refused_with_a_rebuild_hint() {
    // Version 1 as it was written: magic, header with a payload checksum, payload, no
    // checksum line.
    let parts = split_file(&sample_bytes());
    let payload = serde_json::to_vec(&parts.payload).unwrap();
    let mut header = parts.header.clone();
    header["format_version"] = json!(1);
    let mut v1 = b"CMM-TRAFFIC-DISTRIBUTION\n".to_vec();
    v1.extend_from_slice(&serde_json::to_vec(&header).unwrap());
    v1.push(b'\n');
    v1.extend_from_slice(&payload);
    let e = load(&v1).unwrap_err();
    assert_eq!(e.code(), "unsupported_version");
    assert!(
        e.to_string().contains("version 1 is not supported") && e.to_string().contains("Rebuild"),
        "{e}"
    );
    // A version-2 header without its checksum line: cut short.
    let unsealed = String::from_utf8(v1)
        .unwrap()
        .replacen("\"format_version\":1", "\"format_version\":2", 1)
        .into_bytes();
    assert!(matches!(
        load(&unsealed),
        Err(DistributionError::Truncated { .. })
    ));
}
