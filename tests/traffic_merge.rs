//! `merge`: shards of one file, split by time, merge to the distribution of the whole file
//! (the same payload bytes), whatever the split; inputs that cannot be merged are refused.

use cmm_accuracy::traffic::bsmp1::IngestConfig;
use cmm_accuracy::traffic::distribution::{file::file_seal, TrafficDistribution};
use cmm_accuracy::traffic::merge::{merge, MergeError, MergeInput};
use cmm_accuracy::traffic::synthetic::ann_arbor_v1;

mod traffic_support;
use traffic_support::{
    fleet_rows, gentime, ingest, ingest_config, payload_bytes, row_gentime, shared_data,
    split_file, write_temp,
};

/// The rows of `lines` with Gentime below / at or above `cut` (file order kept).
fn split_at(lines: &[String], cut: u64) -> (Vec<String>, Vec<String>) {
    lines.iter().cloned().partition(|l| {
        l.split(',')
            .nth(3)
            .and_then(|t| t.parse::<u64>().ok())
            .is_some_and(|t| t < cut)
    })
}

/// Reads a distribution back from its bytes, as `merge` does, keeping the checksum.
fn input(label: &str, d: &TrafficDistribution) -> MergeInput {
    let bytes = d.to_bytes().unwrap();
    MergeInput {
        label: label.into(),
        distribution: TrafficDistribution::from_bytes(&bytes).unwrap(),
        file_fnv1a64: file_seal(&bytes).map(|(h, _)| h),
    }
}

/// Ingest of `lines` split at `cut`, merged both ways round, against the whole ingest.
fn assert_halves_merge_to_whole(name: &str, lines: &[String], cut: u64) {
    let whole_path = write_temp(&format!("{name}-whole.csv"), lines);
    let (a, b) = split_at(lines, cut);
    assert!(!a.is_empty() && !b.is_empty(), "both halves hold rows");
    let (a_path, b_path) = (
        write_temp(&format!("{name}-a.csv"), &a),
        write_temp(&format!("{name}-b.csv"), &b),
    );
    let whole = ingest(&whole_path, 2);
    let (ia, ib) = (ingest(&a_path, 2), ingest(&b_path, 1));
    let ab = merge(
        &[
            input("a.ctd", &ia.distribution),
            input("b.ctd", &ib.distribution),
        ],
        "m",
    )
    .unwrap();
    let ba = merge(
        &[
            input("b.ctd", &ib.distribution),
            input("a.ctd", &ia.distribution),
        ],
        "m",
    )
    .unwrap();
    let whole_bytes = whole.distribution.to_bytes().unwrap();
    for (order, merged) in [("a, b", &ab), ("b, a", &ba)] {
        let merged_bytes = merged.to_bytes().unwrap();
        assert!(
            payload_bytes(&merged_bytes) == payload_bytes(&whole_bytes),
            "{name}: merged payload ({order}) differs from the whole file's"
        );
        assert_eq!(merged.observation, whole.distribution.observation, "{name}");
        let (m, w) = (
            split_file(&merged_bytes).header,
            split_file(&whole_bytes).header,
        );
        assert_eq!(m["days_observed"], w["days_observed"]);
        assert_eq!(m["observed_utc_hours"], w["observed_utc_hours"]);
        assert_eq!(
            m["build"]["counts"], w["build"]["counts"],
            "{name}: summed counts"
        );
        assert_eq!(m["grid_nx"], w["grid_nx"]);
        // And the merged file loads.
        TrafficDistribution::from_bytes(&merged_bytes).unwrap();
    }
    for p in [whole_path, a_path, b_path] {
        std::fs::remove_file(p).ok();
    }
}

#[test]
fn halves_split_by_utc_day_merge_to_the_whole() {
    // 12 days across the spring DST change (2013-03-10), cut at 2013-03-09T00:00Z, which is
    // 19:00 EST on the 8th: both halves observe the local date 2013-03-08, which must count
    // once, and the counts of its hours add.
    let lines = fleet_rows((2013, 3, 4), 12, 45);
    assert_halves_merge_to_whole("utc-day", &lines, gentime(2013, 3, 9, 0, 0, 0));
    let whole = ingest(&write_temp("utc-day-check.csv", &lines), 1);
    assert_eq!(whole.days_observed, 13, "12 UTC days touch 13 local dates");
}

#[test]
fn halves_split_by_local_day_and_mid_day_merge_to_the_whole() {
    let lines = fleet_rows((2013, 3, 4), 12, 45);
    // Local midnight of 2013-03-11 (EDT, UTC−4) and an hour boundary at 13:00Z.
    assert_halves_merge_to_whole("local-day", &lines, gentime(2013, 3, 11, 4, 0, 0));
    assert_halves_merge_to_whole("mid-day", &lines, gentime(2013, 3, 7, 13, 0, 0));
}

#[test]
fn real_trip_starts_halves_merge_to_the_whole() {
    let Some(dir) = shared_data("real_trip_starts_halves_merge_to_the_whole") else {
        return;
    };
    let text = std::fs::read_to_string(dir.join("bsmp1-trip-starts-2013-04.csv")).unwrap();
    let lines: Vec<String> = text.lines().map(str::to_string).collect();
    assert_halves_merge_to_whole("trip-starts", &lines, gentime(2013, 4, 16, 0, 0, 0));
}

#[test]
fn overlapping_hours_mismatched_grids_and_generated_inputs_are_refused() {
    let lines = fleet_rows((2013, 4, 8), 3, 20);
    let path = write_temp("refusals.csv", &lines);
    let base = ingest(&path, 1).distribution;
    let code = |inputs: &[MergeInput]| {
        merge(inputs, "m")
            .map(|_| ())
            .map_err(|e| (e.code(), e.to_string()))
    };
    // The same shard twice: every hour overlaps.
    let (c, message) = code(&[input("a.ctd", &base), input("again.ctd", &base)]).unwrap_err();
    assert_eq!(c, "overlapping_hours");
    assert!(
        message.contains("a.ctd and again.ctd") && message.contains("2013-04-"),
        "{message}"
    );
    // A shard that overlaps in one hour only: the rows of one hour in both.
    let cut = gentime(2013, 4, 9, 15, 0, 0);
    let (a, b) = split_at(&lines, cut);
    let one_hour: Vec<String> = lines
        .iter()
        .filter(|l| (cut..cut + 3_600_000_000).contains(&row_gentime(l)))
        .cloned()
        .collect();
    assert!(!one_hour.is_empty());
    let a = ingest(&write_temp("refusals-a.csv", &[a, one_hour].concat()), 1).distribution;
    let b = ingest(&write_temp("refusals-b.csv", &b), 1).distribution;
    let (c, message) = code(&[input("a.ctd", &a), input("b.ctd", &b)]).unwrap_err();
    assert_eq!(c, "overlapping_hours");
    assert!(message.contains("2013-04-09T15:00:00Z"), "{message}");
    // Other grids, time zones and generated distributions.
    for (config, what) in [
        (
            IngestConfig {
                cell_size_m: 400.0,
                ..IngestConfig::default()
            },
            "cell size",
        ),
        (
            IngestConfig {
                time_zone: chrono_tz::America::Chicago,
                ..IngestConfig::default()
            },
            "time zone",
        ),
        (
            IngestConfig {
                coverage: cmm_accuracy::traffic::BoundingBox {
                    min_lat: 42.2,
                    ..cmm_accuracy::traffic::bsmp1::ANN_ARBOR
                },
                ..IngestConfig::default()
            },
            "coverage box",
        ),
    ] {
        let other = ingest_config(&write_temp("refusals-b.csv", &b_rows(&lines, cut)), &config)
            .distribution;
        let (c, message) = code(&[
            input("a.ctd", &base_before(&lines, cut)),
            input("other.ctd", &other),
        ])
        .unwrap_err();
        assert_eq!(c, "mismatch", "{what}");
        assert!(
            message.contains(what) && message.contains("other.ctd"),
            "{message}"
        );
    }
    let (c, _) = code(&[
        input("a.ctd", &base),
        input("synthetic.ctd", &ann_arbor_v1().unwrap()),
    ])
    .unwrap_err();
    assert_eq!(c, "not_observed");
    assert!(matches!(merge(&[], "m"), Err(MergeError::NoInputs)));
}

fn b_rows(lines: &[String], cut: u64) -> Vec<String> {
    split_at(lines, cut).1
}

fn base_before(lines: &[String], cut: u64) -> TrafficDistribution {
    ingest(
        &write_temp("refusals-before.csv", &split_at(lines, cut).0),
        1,
    )
    .distribution
}

#[test]
fn provenance_lists_every_ingest_and_survives_nested_merges() {
    let lines = fleet_rows((2013, 5, 6), 6, 25);
    let cuts = [gentime(2013, 5, 8, 0, 0, 0), gentime(2013, 5, 10, 0, 0, 0)];
    let (a, rest) = split_at(&lines, cuts[0]);
    let (b, c) = split_at(&rest, cuts[1]);
    let shards: Vec<_> = [("a", a), ("b", b), ("c", c)]
        .into_iter()
        .map(|(n, rows)| {
            let mut d = ingest(&write_temp(&format!("prov-{n}.csv"), &rows), 1).distribution;
            d.metadata.name = format!("shard-{n}");
            input(&format!("{n}.ctd"), &d)
        })
        .collect();
    let ab = merge(&shards[..2], "ab").unwrap();
    let abc_nested = merge(&[input("ab.ctd", &ab), shards[2].clone()], "abc").unwrap();
    let abc_flat = merge(&shards, "abc").unwrap();
    let names: Vec<&str> = abc_nested
        .provenance
        .iter()
        .map(|p| p.name.as_str())
        .collect();
    assert_eq!(names, ["shard-a", "shard-b", "shard-c"]);
    assert_eq!(abc_nested.provenance, abc_flat.provenance);
    for (p, shard) in abc_flat.provenance.iter().zip(&shards) {
        assert_eq!(
            p.file_fnv1a64,
            shard.file_fnv1a64.map(|h| format!("{h:016x}"))
        );
        assert_eq!(Some(p.days_observed), shard.distribution.days_observed());
        assert!(p.first_hour.as_deref().unwrap() <= p.last_hour.as_deref().unwrap());
    }
    let (nested, flat) = (abc_nested.to_bytes().unwrap(), abc_flat.to_bytes().unwrap());
    assert!(payload_bytes(&nested) == payload_bytes(&flat));
    // The provenance is in the (checksummed) header and reads back.
    let back = TrafficDistribution::from_bytes(&nested).unwrap();
    assert_eq!(back.provenance, abc_flat.provenance);
    let header = split_file(&nested).header;
    assert_eq!(header["provenance"].as_array().unwrap().len(), 3);
    assert_eq!(header["build"]["inputs"][0]["file"], "ab.ctd");
}
