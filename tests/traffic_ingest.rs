//! BsmP1 ingest: generated files with known counts (every invalid kind), DST boundaries in
//! America/Detroit, thread-count independence, and the real shared files (skipped if absent).

use std::io::Write;
use std::path::Path;

use cmm_accuracy::traffic::bsmp1::{ingest_files, IngestConfig};
use cmm_accuracy::traffic::distribution::{TimeBin, TrafficDistribution, HEADING_BINS};

mod traffic_support;
use traffic_support::{gentime, ingest, row, shared_data, write_temp, DOWNTOWN};

fn ingest_with(
    path: &Path,
    threads: usize,
    memory_map: bool,
) -> cmm_accuracy::traffic::bsmp1::IngestOutcome {
    let config = IngestConfig {
        threads,
        memory_map,
        ..IngestConfig::default()
    };
    ingest_files(&[path.to_path_buf()], &config, |_, _| {}).unwrap()
}

/// (cx, cy, mean, profile) of every cell of a bin, sorted, for content comparison.
fn resolved(d: &TrafficDistribution, bin: &TimeBin) -> Vec<(u16, u16, f64, Vec<f64>)> {
    let mut v: Vec<_> = bin
        .cells
        .iter()
        .map(|c| {
            (
                c.cx,
                c.cy,
                c.mean_vehicles,
                d.heading_profiles[c.heading_profile as usize].clone(),
            )
        })
        .collect();
    v.sort_by_key(|c| (c.0, c.1));
    v
}

#[test]
fn generated_file_counts_every_kind() {
    let (lat, lon) = DOWNTOWN;
    // Monday 2013-04-15 08:10 EDT = 12:10 UTC.
    let t0 = gentime(2013, 4, 15, 12, 10, 0);
    let full = row(9, 90, t0, lat, lon, 10.0, 90.0);
    let lines = vec![
        "RxDevice,FileId,TxDevice,Gentime,TxRandom,MsgCount,DSecond,Latitude,Longitude,Elevation,Speed,Heading,Ax,Ay,Az,Yawrate,PathCount,RadiusOfCurve,Confidence".to_string(),
        row(1, 10, t0, lat, lon, 10.0, 90.0),
        row(1, 10, t0 + 1_000_000, lat, lon, 10.0, 90.0) + "\r",
        row(1, 10, t0 + 2_000_000, lat, lon, 10.0, 90.0),
        row(2, 20, t0 + 600_000_000, lat, lon, 10.0, 0.0),
        row(2, 20, t0 + 600_000_000, lat, lon, 10.0, 0.0), // duplicate
        row(3, 30, t0, lat, lon, 0.1, 45.0),               // standstill: heading dropped
        row(4, 40, t0, -89.999992, -180.0, 10.0, 90.0),    // sentinel
        row(5, 50, t0, 42.5, lon, 10.0, 90.0),             // outside coverage
        row(6, 60, t0, lat, lon, 10.0, 400.0),             // bad heading
        full[..full.len() / 2].to_string(),                // truncated
        String::new(),                                     // blank
        "Zq\u{7f}#x,,\u{1}9".to_string(),                   // random bytes: malformed
        full.replace("42.2808", "42.28O8"),                // a letter in Latitude: malformed
    ];
    let path = write_temp("kinds.csv", &lines);
    let out = ingest(&path, 1);
    let c = &out.counts;
    assert_eq!(c.lines, 14);
    assert_eq!(c.header_lines, 1);
    assert_eq!(c.blank_lines, 1);
    assert_eq!(c.accepted, 5);
    assert_eq!(c.heading_at_standstill, 1);
    assert_eq!(c.duplicate, 1);
    assert_eq!(c.invalid_position, 1);
    assert_eq!(c.outside_coverage, 1);
    assert_eq!(c.bad_heading, 1);
    assert_eq!(c.truncated, 1);
    assert_eq!(c.malformed, 2);
    assert_eq!(c.skipped(), 7);
    assert_eq!(out.distinct_vehicles, 3);
    assert_eq!(out.days_observed, 1);

    let d = &out.distribution;
    // Monday 08:00-09:00 local is hour-of-week bin 8; one Monday observed; 3 vehicles.
    let bin = &d.hour_of_week[8];
    assert_eq!(bin.days_observed, 1);
    let cells = resolved(d, bin);
    assert_eq!(cells.len(), 1);
    assert_eq!(cells[0].2, 3.0);
    let mut expected = vec![0.0; HEADING_BINS];
    expected[9] = 3.0; // three records at 90°
    expected[0] = 1.0; // one at 0°
    assert_eq!(cells[0].3, expected);
    assert!(d.hour_of_week[12].cells.is_empty());
    // Tuesdays were never observed.
    assert_eq!(d.hour_of_week[24 + 8].days_observed, 0);
    // April (month 3) 08:00.
    assert_eq!(d.month_hour[3 * 24 + 8].days_observed, 1);
    assert_eq!(resolved(d, &d.month_hour[3 * 24 + 8])[0].2, 3.0);
    std::fs::remove_file(path).ok();
}

#[test]
fn dst_boundaries_in_detroit() {
    let (lat, lon) = DOWNTOWN;
    let lines = vec![
        // Spring forward, Sunday 2013-03-10: 06:30Z = 01:30 EST, 07:30Z = 03:30 EDT.
        row(7, 1, gentime(2013, 3, 10, 6, 30, 0), lat, lon, 10.0, 90.0),
        row(7, 1, gentime(2013, 3, 10, 7, 30, 0), lat, lon, 10.0, 90.0),
        // Fall back, Sunday 2013-11-03: 05:30Z = 01:30 EDT, 06:30Z = 01:30 EST.
        row(7, 2, gentime(2013, 11, 3, 5, 30, 0), lat, lon, 10.0, 90.0),
        row(7, 2, gentime(2013, 11, 3, 6, 30, 0), lat, lon, 10.0, 90.0),
    ];
    let path = write_temp("dst.csv", &lines);
    let out = ingest(&path, 1);
    assert_eq!(out.counts.accepted, 4);
    assert_eq!(out.days_observed, 2);
    let d = &out.distribution;
    let sunday = |h: usize| 6 * 24 + h;
    let mean = |bin: &TimeBin| bin.cells.iter().map(|c| c.mean_vehicles).sum::<f64>();
    assert_eq!(d.hour_of_week[sunday(1)].days_observed, 2);
    // Sunday 01:xx: March once plus the repeated November hour twice, over 2 Sundays.
    assert_eq!(mean(&d.hour_of_week[sunday(1)]), 1.5);
    // 02:xx does not exist on the spring day; 03:xx does.
    assert_eq!(mean(&d.hour_of_week[sunday(2)]), 0.0);
    assert_eq!(mean(&d.hour_of_week[sunday(3)]), 0.5);
    // In UTC the rows would fall in hours 5, 6, 7: nothing may land there.
    for h in [5, 6, 7] {
        assert_eq!(mean(&d.hour_of_week[sunday(h)]), 0.0, "hour {h}");
    }
    assert_eq!(mean(&d.month_hour[2 * 24 + 1]), 1.0);
    assert_eq!(mean(&d.month_hour[2 * 24 + 3]), 1.0);
    assert_eq!(mean(&d.month_hour[10 * 24 + 1]), 2.0);
    std::fs::remove_file(path).ok();
}

#[test]
fn result_does_not_depend_on_thread_count() {
    // 3000 rows of 40 vehicles over a week, positions on a lattice inside the box; some CRLF.
    let mut lines = Vec::new();
    let t0 = gentime(2013, 4, 14, 4, 0, 0);
    for v in 0..40u32 {
        for i in 0..75u64 {
            let t = t0 + (u64::from(v) * 7_919 + i * 4_001) % 600_000 * 1_000_000;
            let lat = 42.225 + 0.1 * ((u64::from(v) * 13 + i * 7) % 97) as f64 / 97.0;
            let lon = -83.80 + 0.12 * ((u64::from(v) * 29 + i * 3) % 89) as f64 / 89.0;
            let heading = ((v as u64 * 37 + i * 11) % 360) as f64;
            let mut l = row(v, u64::from(v) * 100 + i / 25, t, lat, lon, 8.0, heading);
            if i % 5 == 0 {
                l.push('\r');
            }
            lines.push(l);
        }
    }
    let path = write_temp("threads.csv", &lines);
    let one = ingest(&path, 1);
    assert_eq!(one.counts.accepted, 3000);
    let one_bytes = one.distribution.to_bytes().expect("serialises");
    for (threads, memory_map) in [(2, true), (3, true), (7, true), (1, false), (3, false)] {
        let many = ingest_with(&path, threads, memory_map);
        assert_eq!(many.counts, one.counts, "threads {threads}");
        // The written file itself is the same, byte for byte, mapped or read.
        assert!(
            many.distribution.to_bytes().expect("serialises") == one_bytes,
            "file bytes differ at {threads} threads (memory map: {memory_map})"
        );
        for (a, b) in one
            .distribution
            .hour_of_week
            .iter()
            .zip(&many.distribution.hour_of_week)
        {
            assert_eq!(
                resolved(&one.distribution, a),
                resolved(&many.distribution, b)
            );
        }
    }
    std::fs::remove_file(path).ok();
}

/// A FIFO (as `/dev/stdin` or `<(zcat …)` would be) is streamed by one thread and gives the
/// same distribution as the regular file.
#[cfg(unix)]
#[test]
fn a_fifo_is_streamed_like_a_file() {
    let mut lines = vec!["RxDevice,FileId,TxDevice,Gentime,TxRandom,MsgCount,DSecond,Latitude,Longitude,Elevation,Speed,Heading,Ax,Ay,Az,Yawrate,PathCount,RadiusOfCurve,Confidence".to_string()];
    let t0 = gentime(2013, 4, 15, 12, 0, 0);
    for i in 0..4_000u64 {
        let lat = 42.23 + (i * 37 % 1000) as f64 * 9e-5;
        let lon = -83.80 + (i * 53 % 1000) as f64 * 1.2e-4;
        let t = t0 + i * 7_000_000;
        lines.push(row(
            (i % 30) as u32,
            i / 40,
            t,
            lat,
            lon,
            7.5,
            (i * 7 % 360) as f64,
        ));
    }
    let file = write_temp("fifo-source.csv", &lines);
    let fifo = std::env::temp_dir().join(format!("cmm-ingest-fifo-{}", std::process::id()));
    std::fs::remove_file(&fifo).ok();
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        // Straight to stderr: `eprintln!` is captured by the harness and shown only on failure.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: a_fifo_is_streamed_like_a_file: mkfifo is not available"
        );
        return;
    }
    let writer = {
        let (file, fifo) = (file.clone(), fifo.clone());
        std::thread::spawn(move || {
            let bytes = std::fs::read(&file).unwrap();
            std::fs::write(&fifo, bytes).unwrap();
        })
    };
    let streamed = ingest(&fifo, 2);
    writer.join().unwrap();
    let regular = ingest(&file, 2);
    assert_eq!(streamed.counts, regular.counts);
    assert_eq!(streamed.counts.accepted, 4_000);
    assert_eq!(streamed.bytes, regular.bytes);
    // The same payload; only the source name in the header (and so the checksum line at the
    // end, 25 bytes) differs.
    let payload = |o: &cmm_accuracy::traffic::bsmp1::IngestOutcome| {
        let bytes = o.distribution.to_bytes().unwrap();
        let second_newline = bytes
            .iter()
            .enumerate()
            .filter(|(_, &b)| b == b'\n')
            .nth(1)
            .map(|(i, _)| i)
            .unwrap();
        bytes[second_newline..bytes.len() - 25].to_vec()
    };
    assert!(payload(&streamed) == payload(&regular));
    std::fs::remove_file(&fifo).ok();
    std::fs::remove_file(&file).ok();
}

#[test]
fn real_trip_starts_file() {
    let Some(dir) = shared_data("real_trip_starts_file") else {
        return;
    };
    let out = ingest(&dir.join("bsmp1-trip-starts-2013-04.csv"), 0);
    let c = &out.counts;
    assert_eq!(c.lines, 164_477);
    assert_eq!(c.header_lines, 0);
    assert_eq!((c.truncated, c.malformed), (0, 0));
    assert_eq!(c.accepted + c.skipped(), c.lines);
    assert!(c.invalid_position > 0, "the file holds sentinel rows");
    assert!(out.distinct_vehicles <= 962 && out.distinct_vehicles > 900);
    // April 2013 in local time spans 31 local dates (UTC midnight of 1 April is 31 March).
    assert!(out.days_observed >= 30 && out.days_observed <= 31);
    let d = &out.distribution;
    let present = |bin: usize| {
        d.hour_of_week[bin]
            .cells
            .iter()
            .map(|c| c.mean_vehicles)
            .sum::<f64>()
    };
    for day in 0..5 {
        let morning = present(day * 24 + 7);
        let night = present(day * 24 + 3);
        assert!(morning > 5.0 * night, "weekday {day}: {morning} vs {night}");
    }
    let saturday_peak = (0..24)
        .max_by(|a, b| present(5 * 24 + a).total_cmp(&present(5 * 24 + b)))
        .unwrap();
    assert!((10..=17).contains(&saturday_peak), "{saturday_peak}");
}

#[test]
fn real_small_files() {
    let Some(dir) = shared_data("real_small_files") else {
        return;
    };
    let one = ingest(&dir.join("bsmp1-fhwa-one-vehicle-2013-04-01.csv"), 0);
    assert_eq!(one.counts.header_lines, 1);
    assert_eq!(one.counts.lines, 8_889);
    assert_eq!(one.counts.accepted + one.counts.skipped(), 8_888);
    assert!(one.distinct_vehicles <= 1);
    let huron = ingest(&dir.join("bsmp1-state-huron-2013-04-1hz.csv"), 0);
    assert_eq!(huron.counts.lines, 47_758);
    assert_eq!(huron.counts.header_lines, 0);
    assert!(huron.counts.accepted > 40_000);
    assert!(huron.distinct_vehicles <= 32);
    // Round trip through the file format.
    let bytes = huron.distribution.to_bytes().unwrap();
    let back = TrafficDistribution::from_bytes(&bytes).unwrap();
    assert_eq!(back.hour_of_week, huron.distribution.hour_of_week);
}

mod garbage {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        // Fixed seed, no regression file: the same cases on every run.
        #![proptest_config(ProptestConfig { cases: 24, rng_seed: proptest::test_runner::RngSeed::Fixed(14), failure_persistence: None, ..ProptestConfig::default() })]
        /// Arbitrary bytes never abort the ingest, and every line is accounted for once.
        #[test]
        fn arbitrary_lines_are_counted_never_fatal(
            lines in proptest::collection::vec(
                prop_oneof![
                    "[0-9,.\\-eE]{0,120}",
                    "[ -~]{0,80}",
                    Just(row(1, 2, 293_255_069_548_232, 42.28, -83.74, 5.0, 90.0)),
                ],
                0..40,
            ),
            threads in 1usize..4,
        ) {
            let path = write_temp(&format!("garbage-{threads}-{}.csv", lines.len()), &lines);
            let out = ingest(&path, threads);
            let c = &out.counts;
            prop_assert_eq!(c.lines, lines.len() as u64);
            prop_assert_eq!(c.accepted + c.skipped() + c.header_lines + c.blank_lines, c.lines);
            // None of these is the header; random text goes under malformed.
            prop_assert_eq!(c.header_lines, 0);
            std::fs::remove_file(path).ok();
        }
    }
}
