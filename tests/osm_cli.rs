//! `cmm-accuracy ingest --format osm` through the binary: the README's two commands for a city
//! from its OSM extract alone (run as written, into a temp dir, then the README's curl through
//! the router over the written file), `--presence-from`, and argument errors.

mod osm_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use cmm_accuracy::api::state::{AppState, Limits};
use cmm_accuracy::traffic::{AccuracyService, TrafficDistribution};
use http_body_util::BodyExt;
use tower::ServiceExt;

const SECTION: &str = "### Any city from its OpenStreetMap extract";

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cmm-osm-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn cmm(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .expect("run cmm-accuracy")
}

fn words(s: &str) -> Vec<String> {
    s.split_whitespace().map(str::to_string).collect()
}

async fn get(service: AccuracyService, path: &str) -> (StatusCode, serde_json::Value) {
    let app =
        cmm_accuracy::api::router(AppState::new(Limits::default(), 4, Some(Arc::new(service))));
    let response = app
        .oneshot(Request::get(path).body(Body::empty()).unwrap())
        .await
        .unwrap();
    let status = response.status();
    let body = response.into_body().collect().await.unwrap().to_bytes();
    (
        status,
        serde_json::from_slice(&body).unwrap_or(serde_json::Value::Null),
    )
}

#[tokio::test]
async fn readme_two_commands_predict_accuracy_from_osm_alone() {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let section = &readme[readme.find(SECTION).expect("README section")..];
    let line = |prefix: &str| -> String {
        section
            .lines()
            .find(|l| l.trim_start().starts_with(prefix))
            .unwrap_or_else(|| panic!("no `{prefix}` line in the README section"))
            .trim()
            .to_string()
    };
    let ingest = line("cargo run --release -- ingest");
    let serve = line("cargo run --release -- serve");
    let curl = line("curl ");
    let osm =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/osm/ann-arbor-downtown.osm");
    if !osm.is_file() {
        eprintln!("SKIPPED: {} is absent", osm.display());
        return;
    }
    // The ingest as written, with its --out moved into a temp dir (same file name).
    let mut args = words(ingest.trim_start_matches("cargo run --release --"));
    let out_at = args.iter().position(|a| a == "--out").unwrap() + 1;
    let file_name = args[out_at].clone();
    let out = temp_dir("readme").join(&file_name);
    args[out_at] = out.display().to_string();
    let run = cmm(&args);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary = String::from_utf8_lossy(&run.stdout);
    assert!(summary.contains("roads              726"), "{summary}");
    let serve_words = words(&serve);
    let traffic = &serve_words[serve_words.iter().position(|a| a == "--traffic").unwrap() + 1];
    assert_eq!(
        traffic, &file_name,
        "serve loads the file that ingest wrote"
    );
    let path = curl
        .split('\'')
        .nth(1)
        .and_then(|u| u.strip_prefix("http://127.0.0.1:8080"))
        .expect("curl URL in single quotes")
        .to_string();
    let (status, json) = get(AccuracyService::load(&out).unwrap(), &path).await;
    assert_eq!(status, StatusCode::OK, "{json}");
    let stem = file_name.trim_end_matches(".ctd");
    assert_eq!(json["distribution"], stem);
    assert_eq!(json["time_bin"]["weekday"], "Monday");
    assert!(json["rms_m"].as_f64().unwrap() > 0.0, "{json}");
    // The header names the sources and the build parameters.
    let d = TrafficDistribution::read(&out).unwrap();
    assert!(d
        .metadata
        .source
        .contains("OpenStreetMap ann-arbor-downtown.osm"));
    assert_eq!(d.metadata.build["presence"]["penetration"], 0.03);
    assert!(d.metadata.build["osm"]["class_weights"]["residential"].is_object());
}

#[test]
fn presence_from_keeps_the_bsm_presence_and_grid() {
    let dir = temp_dir("presence");
    // A presence file: the synthetic default, written out.
    let presence = dir.join("synthetic.ctd");
    cmm_accuracy::traffic::synthetic::ann_arbor_v1()
        .unwrap()
        .write(&presence)
        .unwrap();
    let map = osm_support::manhattan(42.28, -83.745, 6, 100.0, 50.0);
    let osm = dir.join("grid.osm.pbf");
    std::fs::write(&osm, map.to_pbf(6)).unwrap();
    let out = dir.join("grid-headings.ctd");
    let run = cmm(&words(&format!(
        "ingest --format osm --quiet --presence-from {} --out {} {}",
        presence.display(),
        out.display(),
        osm.display()
    )));
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let source = TrafficDistribution::read(&presence).unwrap();
    let built = TrafficDistribution::read(&out).unwrap();
    assert_eq!(built.metadata.coverage, source.metadata.coverage);
    assert_eq!(built.grid, source.grid);
    assert_eq!(built.metadata.name, "grid-headings");
    assert!(built.metadata.source.contains("synthetic-ann-arbor-v1"));
    let mut with_roads = 0;
    for (a, b) in source.hour_of_week.iter().zip(&built.hour_of_week) {
        assert_eq!(a.days_observed, b.days_observed);
        assert_eq!(a.cells.len(), b.cells.len());
        for (x, y) in a.cells.iter().zip(&b.cells) {
            assert_eq!((x.cx, x.cy, x.mean_vehicles), (y.cx, y.cy, y.mean_vehicles));
            let profile = &built.heading_profiles[y.heading_profile as usize];
            if profile.iter().sum::<f64>() > 0.0 {
                with_roads += 1;
                // Only the grid's four directions.
                assert!(profile
                    .iter()
                    .enumerate()
                    .all(|(b, w)| b % 9 == 0 || *w == 0.0));
            }
        }
    }
    assert!(with_roads > 0);
}

#[test]
fn argument_errors_are_reported() {
    let dir = temp_dir("errors");
    let osm = dir.join("grid.osm");
    std::fs::write(
        &osm,
        osm_support::manhattan(42.28, -83.745, 3, 100.0, 50.0).to_xml(),
    )
    .unwrap();
    let out = dir.join("x.ctd").display().to_string();
    let osm = osm.display().to_string();
    for (args, message) in [
        (
            format!("ingest --format osm --out {out} {osm} {osm}"),
            "reads one extract",
        ),
        (
            format!("ingest --format bsmp1 --presence-from {out} --out {out} {osm}"),
            "--format osm only",
        ),
        (
            format!("ingest --format osm --presence-from {osm}.missing --out {out} {osm}"),
            "missing",
        ),
        (
            format!("ingest --format osm --bbox 1,2,3 --out {out} {osm}"),
            "bbox",
        ),
    ] {
        let run = cmm(&words(&args));
        assert!(!run.status.success(), "{args}");
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(stderr.contains(message), "{args}: {stderr}");
    }
}
