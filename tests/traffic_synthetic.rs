//! The embedded default: coverage, naming, speed of generation, and its hour-of-week shape
//! against the real trip-start counts of April 2013 (skipped when the data is absent).

use std::io::{BufRead, Write};
use std::path::Path;

use chrono::{Datelike, TimeZone, Timelike, Utc};
use cmm_accuracy::traffic::synthetic::{ann_arbor_v1, hour_of_week_shape, NAME};

#[test]
fn covers_the_paper_box_in_detroit_time() {
    let d = ann_arbor_v1().unwrap();
    assert_eq!(d.metadata.name, NAME);
    assert_eq!(d.metadata.time_zone, "America/Detroit");
    let c = d.metadata.coverage;
    assert_eq!(
        (c.min_lat, c.max_lat, c.min_lon, c.max_lon),
        (42.2197, 42.3279, -83.8074, -83.6701)
    );
    // Downtown is the densest place at the evening peak.
    let bin = &d.hour_of_week[16];
    let densest = bin
        .cells
        .iter()
        .max_by(|a, b| a.mean_vehicles.total_cmp(&b.mean_vehicles))
        .unwrap();
    let (e, n) = d.grid.cell_centre(densest.cx, densest.cy);
    let (lat, lon) = d.grid.to_geodetic(e, n);
    assert!(
        (lat - 42.2808).abs() < 0.01 && (lon + 83.743).abs() < 0.01,
        "{lat} {lon}"
    );
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn hour_of_week_shape_matches_real_trip_starts() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/spmd/bsmp1-trip-starts-2013-04.csv");
    if !path.exists() {
        // Straight to stderr: `eprintln!` is captured by the harness and shown only on failure.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: hour_of_week_shape_matches_real_trip_starts: {} is absent",
            path.display()
        );
        return;
    }
    // Independent count: rows per local hour of week, divided by the number of those
    // weekdays in the local dates seen.
    let tz = chrono_tz::America::Detroit;
    let mut rows = [0.0f64; 168];
    let mut dates = std::collections::HashSet::new();
    let file = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
    for line in file.lines() {
        let line = line.unwrap();
        let fields: Vec<&str> = line.split(',').collect();
        let Some(Ok(gentime)) = fields.get(3).map(|f| f.parse::<i64>()) else {
            continue;
        };
        let Some(Ok(lat)) = fields.get(7).map(|f| f.parse::<f64>()) else {
            continue;
        };
        if lat < -89.0 {
            continue;
        }
        let unix = 1_072_915_200 + gentime / 1_000_000;
        let local = Utc.timestamp_opt(unix, 0).unwrap().with_timezone(&tz);
        let bin = local.weekday().num_days_from_monday() as usize * 24 + local.hour() as usize;
        rows[bin] += 1.0;
        dates.insert(local.date_naive());
    }
    let mut per_weekday = [0.0f64; 7];
    for d in &dates {
        per_weekday[d.weekday().num_days_from_monday() as usize] += 1.0;
    }
    let real: Vec<f64> = (0..168).map(|b| rows[b] / per_weekday[b / 24]).collect();
    let synthetic: Vec<f64> = (0..168).map(hour_of_week_shape).collect();
    let r = pearson(&real, &synthetic);
    eprintln!("Pearson correlation, synthetic shape vs trip starts per hour of week: {r:.3}");
    assert!(r > 0.85, "correlation {r}");
}
