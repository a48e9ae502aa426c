//! Format version 3 (the presence model's product of cell volumes and hour shares): the file
//! of a city-sized ingest loads back to the very distribution that was written (compared
//! through its version-2 bytes, which serialise every entry), is a small fraction of the
//! version-2 file, still loads as version 2, and is refused when corrupt or inconsistent.

mod osm_support;

use std::sync::atomic::{AtomicUsize, Ordering};

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::osm::{ingest, ClassWeights, OsmIngestConfig, OsmIngestOutcome, Presence};
use cmm_accuracy::traffic::distribution::fnv1a64;
use cmm_accuracy::traffic::TrafficDistribution;
use serde_json::{json, Value};

/// Ingests a synthetic city from a PBF file of its own: the tests run in parallel in one
/// process, so each call writes a distinct file (a shared name let one test read the file
/// while another was rewriting it, and fail with `EmptyInput`).
fn city_outcome() -> OsmIngestOutcome {
    static CALLS: AtomicUsize = AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, Ordering::Relaxed);
    let map = osm_support::city(42.2, -83.9, 3.0, 2, 5);
    let dir = std::env::temp_dir().join(format!("cmm-osm-product-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("city-{call}.osm.pbf"));
    std::fs::write(&path, map.to_pbf(6)).unwrap();
    let config = OsmIngestConfig {
        name: "product-city".into(),
        coverage: None,
        time_zone: "America/Detroit".into(),
        cell_size_m: 200.0,
        threads: 2,
        weights: ClassWeights::default(),
    };
    let outcome = ingest(
        &path,
        &config,
        Presence::Model { penetration: 0.03 },
        &CancelToken::new(),
    )
    .unwrap();
    std::fs::remove_file(&path).ok();
    outcome
}

/// The version-2 payload line of a distribution (every profile and every entry, each float
/// in its shortest exact decimal) and the header's grid, name and time zone.
fn tables(d: &TrafficDistribution) -> (Vec<u8>, String) {
    let bytes = d.to_bytes().unwrap();
    let (header, _) = split(&bytes);
    let payload = bytes.split(|&b| b == b'\n').nth(2).unwrap().to_vec();
    let key = format!(
        "{} {} {} {} {}",
        header["name"],
        header["time_zone"],
        header["coverage"],
        header["grid_nx"],
        header["grid_ny"]
    );
    (payload, key)
}

/// Header and payload of a file as JSON, and the file rebuilt from them with a fresh seal.
fn split(bytes: &[u8]) -> (Value, Value) {
    let text = std::str::from_utf8(bytes).unwrap();
    let lines: Vec<&str> = text.split('\n').collect();
    (
        serde_json::from_str(lines[1]).unwrap(),
        serde_json::from_str(lines[2]).unwrap(),
    )
}

fn reseal(header: &Value, payload: &Value) -> Vec<u8> {
    let payload = serde_json::to_vec(payload).unwrap();
    let mut header = header.clone();
    header["payload_bytes"] = json!(payload.len());
    let mut out = b"CMM-TRAFFIC-DISTRIBUTION\n".to_vec();
    out.extend_from_slice(&serde_json::to_vec(&header).unwrap());
    out.push(b'\n');
    out.extend_from_slice(&payload);
    out.push(b'\n');
    let seal = fnv1a64(&out);
    out.extend_from_slice(format!("fnv1a64 {seal:016x}\n").as_bytes());
    out
}

#[test]
fn the_product_file_round_trips_exactly_and_is_small() {
    let outcome = city_outcome();
    let product = outcome.product.as_ref().expect("the model gives a product");
    let v3 = outcome.to_bytes().unwrap();
    let v2 = outcome.distribution.to_bytes().unwrap();
    let (header, payload) = split(&v3);
    assert_eq!(header["format_version"], json!(3));
    assert_eq!(split(&v2).0["format_version"], json!(2));
    let loaded = TrafficDistribution::from_bytes(&v3).unwrap();
    assert!(
        tables(&loaded) == tables(&outcome.distribution),
        "the product file loads to another distribution"
    );
    // The version-2 file of the same distribution still loads, to the same distribution up
    // to serde_json's float parsing (not always correctly rounded: within 1e-15 relative).
    let old = TrafficDistribution::from_bytes(&v2).unwrap();
    let entries = |d: &TrafficDistribution| -> Vec<f64> {
        d.hour_of_week
            .iter()
            .chain(&d.month_hour)
            .flat_map(|b| b.cells.iter().map(|c| c.mean_vehicles))
            .collect()
    };
    let (a, b) = (entries(&old), entries(&outcome.distribution));
    assert_eq!(a.len(), b.len());
    assert!(a
        .iter()
        .zip(&b)
        .all(|(x, y)| (x - y).abs() <= 1e-15 * y.abs()));
    // 15 × 15 cells with roads: the table has 456 entries per cell, the product one volume.
    let cells = outcome.distribution.hour_of_week[0].cells.len();
    assert_eq!(payload["cells"].as_array().unwrap().len(), cells);
    assert!(
        v3.len() * 20 < v2.len(),
        "{} vs {} bytes",
        v3.len(),
        v2.len()
    );
    // Every entry is the product, written as exact decimals: check one against the formula.
    let volume: f64 = payload["volume"][7].as_str().unwrap().parse().unwrap();
    let share: f64 = payload["hour_of_week"][16][1]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(volume.to_bits(), product.volume[7].to_bits());
    assert_eq!(
        loaded.hour_of_week[16].cells[7].mean_vehicles.to_bits(),
        (volume * share).to_bits()
    );
    // Written through the outcome, read through the file API.
    let path = std::env::temp_dir().join(format!("cmm-osm-product-{}.ctd", std::process::id()));
    outcome.write(&path).unwrap();
    assert!(tables(&TrafficDistribution::read(&path).unwrap()) == tables(&outcome.distribution));
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn inconsistent_or_corrupt_product_files_are_refused() {
    let outcome = city_outcome();
    let v3 = outcome.to_bytes().unwrap();
    // Factors that are not those of the distribution.
    let mut wrong = outcome.product.clone().unwrap();
    wrong.volume[3] *= 1.0 + 1e-15;
    let e = outcome.distribution.to_bytes_product(&wrong).unwrap_err();
    assert!(
        e.to_string().contains("time bin 0 is not the product"),
        "{e}"
    );
    wrong.volume.pop();
    assert!(outcome.distribution.to_bytes_product(&wrong).is_err());
    // One byte changed: the checksum.
    let mut flipped = v3.clone();
    let middle = flipped.len() / 2;
    flipped[middle] ^= 0x01;
    assert_eq!(
        TrafficDistribution::from_bytes(&flipped)
            .unwrap_err()
            .code(),
        "checksum_mismatch"
    );
    // Resealed edits.
    let (header, payload) = split(&v3);
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "a volume fewer",
            Box::new(|p| {
                p["volume"].as_array_mut().unwrap().pop();
            }),
            "volumes",
        ),
        (
            "a bin fewer",
            Box::new(|p| {
                p["hour_of_week"].as_array_mut().unwrap().pop();
            }),
            "167 hour-of-week",
        ),
        (
            "a share that is not a number",
            Box::new(|p| p["month_hour"][5][1] = json!("lots")),
            "month_hour bin 5 share",
        ),
        (
            "a negative volume",
            Box::new(|p| p["volume"][0] = json!("-1.0")),
            "mean",
        ),
        (
            "an unknown key",
            Box::new(|p| p["rounding"] = json!(6)),
            "unknown field",
        ),
        (
            "a table payload",
            Box::new(|p| p["hour_of_week"] = json!([])),
            "0 hour-of-week",
        ),
    ];
    for (what, edit, expected) in cases {
        let mut p = payload.clone();
        edit(&mut p);
        let e = TrafficDistribution::from_bytes(&reseal(&header, &p)).unwrap_err();
        assert_eq!(e.code(), "malformed_distribution", "{what}: {e}");
        assert!(e.to_string().contains(expected), "{what}: {e}");
    }
    assert!(TrafficDistribution::from_bytes(&reseal(&header, &payload)).is_ok());
}
