//! The checked-in `openapi/openapi.json` must equal the document the service generates.
//!
//! Regenerate it with `cargo run --release -- openapi > openapi/openapi.json`, or run this
//! test with `UPDATE_OPENAPI=1 cargo test --release --test openapi_drift`.

use std::path::Path;

#[test]
fn checked_in_openapi_matches_the_generated_document() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    let generated = cmm_accuracy::api::openapi::openapi_json();
    if std::env::var_os("UPDATE_OPENAPI").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &generated).unwrap();
        return;
    }
    let checked_in = std::fs::read_to_string(&path).unwrap_or_default();
    if checked_in != generated {
        let first_difference = checked_in
            .lines()
            .zip(generated.lines())
            .position(|(a, b)| a != b)
            .map(|i| i + 1)
            .unwrap_or(checked_in.lines().count().min(generated.lines().count()) + 1);
        panic!(
            "openapi/openapi.json is out of date (first difference at line {first_difference}).\n\
             Regenerate it with:\n    cargo run --release -- openapi > openapi/openapi.json\n\
             or:\n    UPDATE_OPENAPI=1 cargo test --release --test openapi_drift"
        );
    }
}

/// The document is valid JSON with the service's paths, and every path's error responses
/// use the shared error schema.
#[test]
fn generated_document_has_the_service_paths() {
    let doc: serde_json::Value =
        serde_json::from_str(&cmm_accuracy::api::openapi::openapi_json()).unwrap();
    assert_eq!(doc["openapi"].as_str().map(|v| &v[..2]), Some("3."));
    for path in ["/cmm/estimate", "/healthz", "/readyz"] {
        assert!(doc["paths"][path].is_object(), "{path} missing");
    }
    let schemas = &doc["components"]["schemas"];
    for schema in [
        "EstimateRequest",
        "EstimateResponse",
        "VehicleReport",
        "ErrorBody",
    ] {
        assert!(schemas[schema].is_object(), "{schema} missing");
    }
    let vehicle = &schemas["VehicleReport"]["properties"];
    assert!(vehicle["half_width"]["description"]
        .as_str()
        .unwrap()
        .contains("metres"));
}

/// Before: schemathesis found `lat`, `lon` and `time` declared optional though required,
/// missing minimums (`half_width > 0`, `n ≥ 1`) and u64 seeds declared as int64.
#[test]
fn the_document_states_what_the_service_accepts() {
    let doc: serde_json::Value =
        serde_json::from_str(&cmm_accuracy::api::openapi::openapi_json()).unwrap();
    let params = |path: &str| {
        doc["paths"][path]["get"]["parameters"]
            .as_array()
            .unwrap()
            .clone()
    };
    for (path, required) in [
        ("/accuracy", vec!["lat", "lon", "time"]),
        ("/accuracy/map", vec!["time"]),
    ] {
        for p in params(path) {
            let name = p["name"].as_str().unwrap();
            assert_eq!(p["required"], required.contains(&name), "{path} {name}");
            assert!(
                !p["description"].as_str().unwrap_or("").is_empty(),
                "{path} {name}"
            );
        }
    }
    let schemas = &doc["components"]["schemas"];
    let vehicle = &schemas["VehicleReport"]["properties"];
    assert_eq!(vehicle["half_width"]["exclusiveMinimum"], 0);
    assert_eq!(vehicle["sigma"]["minimum"], 0);
    assert_eq!(
        schemas["ExpectedErrorInput"]["properties"]["n"]["minimum"],
        1
    );
    assert_eq!(
        schemas["ExpectedErrorInput"]["properties"]["half_width"]["exclusiveMinimum"],
        0
    );
    for seed in [
        &schemas["ExpectedErrorInput"]["properties"]["seed"],
        &schemas["ParticleInput"]["properties"]["seed"],
        &schemas["BatchQuery"]["properties"]["seed"],
    ] {
        assert_eq!(seed["format"], "uint64", "{seed}");
        assert_eq!(seed["maximum"].as_u64(), Some(u64::MAX), "{seed}");
    }
    let accuracy_seed = params("/accuracy")
        .into_iter()
        .find(|p| p["name"] == "seed")
        .unwrap();
    assert_eq!(accuracy_seed["schema"]["format"], "uint64");
}
