//! The `ingest` and `merge` subcommands as a user runs them: exit status, what is printed
//! and what is written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use cmm_accuracy::traffic::TrafficDistribution;

mod traffic_support;
use traffic_support::{fleet_rows, gentime, row_gentime, write_temp};

fn cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn temp_out(name: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!("cmm-cli-{}-{name}", std::process::id()));
    std::fs::remove_file(&path).ok();
    path
}

fn text(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn an_ingest_of_garbage_fails_with_its_summary_and_writes_nothing() {
    let garbage: Vec<String> = [
        "Zq\u{7f}#x,,\u{1}9",
        "Lorem ipsum, dolor sit amet",
        "6822,2818576,6822,29325",
        "",
    ]
    .map(String::from)
    .to_vec();
    let input = write_temp("cli-garbage.csv", &garbage);
    let out = temp_out("garbage.ctd");
    let run = cli(&["ingest", "--quiet", "--out", text(&out), text(&input)]);
    assert_eq!(run.status.code(), Some(1), "{run:?}");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stdout.contains("accepted rows      0"), "{stdout}");
    assert!(stdout.contains("malformed           2"), "{stdout}");
    assert!(stdout.contains("truncated           1"), "{stdout}");
    assert!(stdout.contains("header lines       0"), "{stdout}");
    assert!(
        stderr.contains("no row was accepted") && stderr.contains("--allow-empty"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing is written");
    // Asked for explicitly, the empty distribution is written and loads.
    let run = cli(&[
        "ingest",
        "--quiet",
        "--allow-empty",
        "--out",
        text(&out),
        text(&input),
    ]);
    assert!(run.status.success(), "{run:?}");
    let d = TrafficDistribution::read(&out).unwrap();
    assert_eq!(d.days_observed(), Some(0));
    assert!(d.hour_of_week.iter().all(|b| b.cells.is_empty()));
    std::fs::remove_file(out).ok();
    std::fs::remove_file(input).ok();
}

#[test]
fn merge_combines_shards_and_refuses_overlaps() {
    let lines = fleet_rows((2013, 4, 22), 4, 12);
    let cut = gentime(2013, 4, 24, 0, 0, 0);
    let (a, b): (Vec<String>, Vec<String>) =
        lines.iter().cloned().partition(|l| row_gentime(l) < cut);
    let (a_csv, b_csv) = (write_temp("cli-a.csv", &a), write_temp("cli-b.csv", &b));
    let (a_ctd, b_ctd, all) = (temp_out("a.ctd"), temp_out("b.ctd"), temp_out("all.ctd"));
    for (csv, ctd) in [(&a_csv, &a_ctd), (&b_csv, &b_ctd)] {
        let run = cli(&["ingest", "--quiet", "--out", text(ctd), text(csv)]);
        assert!(run.status.success(), "{run:?}");
    }
    let run = cli(&["merge", "--out", text(&all), text(&a_ctd), text(&b_ctd)]);
    assert!(run.status.success(), "{run:?}");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("merged 2 inputs: 5 local days"), "{stdout}");
    let merged = TrafficDistribution::read(&all).unwrap();
    assert_eq!(
        merged.metadata.name,
        all.file_stem().unwrap().to_str().unwrap()
    );
    assert_eq!(merged.provenance.len(), 2);
    // The same shard twice overlaps in every hour: refused, nothing written.
    let again = temp_out("again.ctd");
    let run = cli(&["merge", "--out", text(&again), text(&a_ctd), text(&a_ctd)]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("both hold records of the UTC hour"),
        "{stderr}"
    );
    assert!(!again.exists());
    for p in [a_csv, b_csv, a_ctd, b_ctd, all] {
        std::fs::remove_file(p).ok();
    }
}
