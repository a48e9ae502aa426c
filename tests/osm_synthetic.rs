//! OSM ingest on generated maps with known answers: exact road lengths per cell, directions of
//! travel, XML and PBF giving the same file, thread-count independence, hostile input, and
//! `/accuracy` on a perfect Manhattan grid (the orthogonal-road value of eq. 24) and on a
//! radial city (the uniform-road value, from `theory::simulate` on the same estimator).

mod osm_support;

use std::path::PathBuf;

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::osm::{ingest, ClassWeights, OsmIngestConfig, OsmIngestOutcome, Presence};
use cmm_accuracy::theory::simulate::simulate_draws;
use cmm_accuracy::theory::{expected_error, ExpectedErrorRequest, RoadModel, SimulationLimits};
use cmm_accuracy::traffic::predict::{neighbourhood, PredictParams, WithinBin};
use cmm_accuracy::traffic::realised::Estimator;
use cmm_accuracy::traffic::{AccuracyQuery, AccuracyService};
use osm_support::{manhattan, metres_per_degree, radial, tags, OsmMap};

const LOCAL_PER_LANE: f64 = 191_000.0 / 365.0;
/// A Monday 08:30 in Ann Arbor.
const MONDAY_0830: &str = "2013-04-15T08:30:00-04:00";

fn temp(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cmm-osm-synthetic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

fn config(threads: usize) -> OsmIngestConfig {
    OsmIngestConfig {
        name: "synthetic-osm".into(),
        coverage: None,
        time_zone: "America/Detroit".into(),
        cell_size_m: 200.0,
        threads,
        weights: ClassWeights::default(),
    }
}

fn run(name: &str, bytes: &[u8], threads: usize) -> OsmIngestOutcome {
    run_with(name, bytes, config(threads))
}

fn run_with(name: &str, bytes: &[u8], config: OsmIngestConfig) -> OsmIngestOutcome {
    let path = temp(name, bytes);
    ingest(
        &path,
        &config,
        Presence::Model { penetration: 0.03 },
        &CancelToken::new(),
    )
    .unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn error_code(name: &str, bytes: &[u8]) -> String {
    let path = temp(name, bytes);
    match ingest(
        &path,
        &config(2),
        Presence::Model { penetration: 0.03 },
        &CancelToken::new(),
    ) {
        Ok(_) => panic!("{name}: expected an error"),
        Err(e) => {
            assert!(!e.to_string().is_empty());
            e.code().to_string()
        }
    }
}

/// The prediction parameters of eq. 24 as `/accuracy` evaluates it today, stated explicitly
/// (penetration: the paper's 3 %, the default). The theory compared with describes eq. 24:
/// when `PredictParams` gains an estimator choice, set it here to the eq. 24 (linearised) one.
fn eq24_params(k: u32, seed: u64, within_bin: WithinBin) -> PredictParams {
    PredictParams {
        radius_m: 1609.344,
        sigma2_m2: 0.5,
        half_width_m: 2.0,
        k,
        cap_m: 3.0,
        seed,
        within_bin,
        estimator: Estimator::Linearized,
        target_rel_stderr: 0.0,
        ..PredictParams::default()
    }
}

fn centre_query(map: &OsmMap, n: Option<u64>, params: PredictParams) -> AccuracyQuery {
    let [a, b, c, d] = map.bounds.unwrap();
    AccuracyQuery {
        lat: 0.5 * (a + c),
        lon: 0.5 * (b + d),
        time: MONDAY_0830.into(),
        n,
        params,
    }
}

/// P(each of four equally likely directions appears among n draws), by inclusion–exclusion:
/// 1 − 4 (3/4)ⁿ + 6 (1/2)ⁿ − 4 (1/4)ⁿ.
fn all_four_present(n: i32) -> f64 {
    1.0 - 4.0 * 0.75f64.powi(n) + 6.0 * 0.5f64.powi(n) - 4.0 * 0.25f64.powi(n)
}

#[test]
fn manhattan_cells_hold_exactly_their_street_length() {
    // 11 streets each way, 100 m apart, the first 50 m from the south-west corner: a 1100 m
    // square. Column cx of 200 m cells holds the north–south streets at 50 + 100 i inside
    // [200 cx, 200 cx + 200); each runs the full 1100 m, so a cell of row cy gets the length of
    // [200 cy, 200 cy + 200) ∩ [0, 1100] from each.
    let map = manhattan(42.28, -83.74, 11, 100.0, 50.0);
    let out = run("manhattan.osm", map.to_xml().as_bytes(), 2);
    let g = &out.roads.grid;
    assert_eq!((g.nx, g.ny), (6, 6));
    let streets_in = |c: u32| (0..11).filter(|i| (50 + 100 * i) / 200 == c).count() as f64;
    let overlap =
        |c: u32| (1100.0f64.min(200.0 * f64::from(c + 1)) - 200.0 * f64::from(c)).max(0.0);
    for cy in 0..6u16 {
        for cx in 0..6u16 {
            let cell = out.roads.get(cx, cy).expect("every cell has streets");
            let w = cell.heading_weights();
            let north_south = streets_in(u32::from(cx)) * overlap(u32::from(cy));
            let east_west = streets_in(u32::from(cy)) * overlap(u32::from(cx));
            for (bin, metres) in [
                (0, north_south),
                (18, north_south),
                (9, east_west),
                (27, east_west),
            ] {
                let expected = metres * LOCAL_PER_LANE;
                assert!(
                    (w[bin] - expected).abs() <= 3e-4 * expected + 0.05 * LOCAL_PER_LANE,
                    "cell ({cx}, {cy}) bin {bin}: {} vs {expected}",
                    w[bin]
                );
            }
            let others: f64 = (0..36).filter(|b| b % 9 != 0).map(|b| w[b]).sum();
            assert_eq!(others, 0.0, "cell ({cx}, {cy}): {w:?}");
        }
    }
    let total_km = out.roads.counts.length_in_grid_mm.iter().sum::<u64>() as f64 / 1e6;
    assert!((total_km - 2.0 * 11.0 * 1.1).abs() < 2e-3, "{total_km}");
}

#[test]
fn manhattan_grid_gives_the_orthogonal_road_value() {
    let map = manhattan(42.28, -83.74, 11, 100.0, 50.0);
    let service = AccuracyService::new(run("grid.osm", map.to_xml().as_bytes(), 2).distribution);
    // Headings at bin centres (5°, 95°, 185°, 275°): exactly orthogonal normals. Eq. 24 gives
    // σ² whenever all four directions are present (theory: `RoadModel::Orthogonal`), and Ω₀ is
    // unbounded otherwise, with probability 1 − P(all four among n) at equal shares.
    let theory = expected_error(
        &ExpectedErrorRequest {
            roads: RoadModel::Orthogonal,
            n: 8,
            sigma: 0.5f64.sqrt(),
            half_width: 2.0,
            samples: 10,
            seed: 1,
        },
        &SimulationLimits::default(),
        1,
    )
    .unwrap();
    let orthogonal_m2 = theory.linearized_m2.mean.unwrap();
    assert!((orthogonal_m2 - 0.5).abs() < 1e-12);
    let k = 4000;
    for n in [5u64, 6, 9] {
        let a = service
            .predict(
                &centre_query(&map, Some(n), eq24_params(k, 3, WithinBin::Centre)),
                &cmm_accuracy::cancel::CancelToken::never(),
            )
            .unwrap();
        let r = &*a;
        assert!(
            (r.rms_m.unwrap().powi(2) - orthogonal_m2).abs() < 1e-9,
            "{r:?}"
        );
        let expected = 1.0 - all_four_present(n as i32);
        let se = (expected * (1.0 - expected) / f64::from(k)).sqrt();
        assert!(
            (r.unobservable_fraction - expected).abs() < 4.0 * se,
            "n = {n}: unobservable {} vs {expected} ± {se}",
            r.unobservable_fraction
        );
    }
    // With N from the presence model, every draw sees all four directions.
    let a = service
        .predict(
            &centre_query(&map, None, eq24_params(200, 3, WithinBin::Centre)),
            &cmm_accuracy::cancel::CancelToken::never(),
        )
        .unwrap();
    assert_eq!(a.n_source, "distribution");
    assert!(a.n_vehicles > 100, "{:?}", a);
    assert_eq!(a.unobservable_fraction, 0.0);
    assert!((a.rms_m.unwrap() - 0.5f64.sqrt()).abs() < 1e-9);
    // The service's default places headings uniformly inside their 10° bins, so a perfect grid
    // reads as four 10° fans, which eq. 24 scores differently; print it for the README.
    let fan = service
        .predict(
            &centre_query(&map, Some(40), eq24_params(2000, 3, WithinBin::Uniform)),
            &cmm_accuracy::cancel::CancelToken::never(),
        )
        .unwrap();
    println!(
        "perfect grid, N = 40: rms {:.4} m at bin centres (σ = {:.4}), {:.4} m with uniform placement in 10° bins",
        0.5f64.sqrt(),
        0.5f64.sqrt(),
        fan.rms_m.unwrap()
    );
}

#[test]
fn radial_city_gives_the_uniform_road_value() {
    // 72 spokes at 2.5° + 5°k, two-way: every 10° bin gets four directions of travel of equal
    // length, so the heading density is uniform, and with uniform placement inside the bins the
    // normals are uniform on the circle: the paper's uniform roads (theory `RoadModel::Uniform`).
    let map = radial(42.28, -83.74, 72, 1200.0, 50.0, 2.5);
    let out = run("radial.osm", map.to_xml().as_bytes(), 2);
    let mut bins = [0.0; 36];
    for (_, cell) in &out.roads.cells {
        for (b, w) in cell.heading_weights().iter().enumerate() {
            bins[b] += w;
        }
    }
    let per_bin = 4.0 * 1200.0 * LOCAL_PER_LANE;
    for w in bins {
        assert!((w / per_bin - 1.0).abs() < 1e-3, "{bins:?}");
    }
    let service = AccuracyService::new(out.distribution);
    let q = centre_query(&map, None, eq24_params(1, 0, WithinBin::Uniform));
    let d = service.distribution();
    let (e, n) = d.grid.to_local(q.lat, q.lon);
    let hood = neighbourhood(d, &d.hour_of_week[8], e, n, 1609.344);
    for p in hood.heading_pmf {
        assert!((p * 36.0 - 1.0).abs() < 2e-3, "{:?}", hood.heading_pmf);
    }
    let k = 3000usize;
    for n in [12usize, 30, 80] {
        let a = service
            .predict(
                &centre_query(
                    &map,
                    Some(n as u64),
                    eq24_params(k as u32, 5, WithinBin::Uniform),
                ),
                &cmm_accuracy::cancel::CancelToken::never(),
            )
            .unwrap();
        let r = &*a;
        // The same statistic on the theory's own uniform draws (eq. 24, exact geometry, same
        // cap of 3 m and the same exclusion of unbounded Ω₀).
        let request = ExpectedErrorRequest {
            roads: RoadModel::Uniform,
            n,
            sigma: 0.5f64.sqrt(),
            half_width: 2.0,
            samples: k,
            seed: 99,
        };
        let observable: Vec<f64> = simulate_draws(&request, None, 2)
            .iter()
            .filter_map(|d| d.linearized_m2)
            .filter(|v| v.sqrt() <= 3.0)
            .collect();
        let m = observable.len() as f64;
        let mean = observable.iter().sum::<f64>() / m;
        let var = observable.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0);
        let accuracy_m2 = r.rms_m.unwrap().powi(2);
        let se = (var / m + var / f64::from(r.observable_draws())).sqrt();
        let theory_unobs = 1.0 - m / k as f64;
        let pooled = 0.5 * (theory_unobs + r.unobservable_fraction);
        let se_unobs = (2.0 * pooled * (1.0 - pooled) / k as f64).sqrt().max(1e-3);
        println!(
            "radial city, N = {n}: /accuracy {accuracy_m2:.5} m², theory {mean:.5} ± {se:.5} m²; unobservable {:.4} vs {theory_unobs:.4}",
            r.unobservable_fraction
        );
        assert!((accuracy_m2 - mean).abs() < 4.0 * se, "N = {n}");
        assert!(
            (r.unobservable_fraction - theory_unobs).abs() < 4.0 * se_unobs,
            "N = {n}"
        );
    }
}

trait Observable {
    fn observable_draws(&self) -> u32;
}

impl Observable for cmm_accuracy::traffic::AccuracyResult {
    fn observable_draws(&self) -> u32 {
        ((1.0 - self.unobservable_fraction) * f64::from(self.params.k)).round() as u32
    }
}

#[test]
fn directions_of_travel_follow_oneway_tags() {
    let (m_lat, m_lon) = metres_per_degree(42.0);
    let mut map = OsmMap {
        bounds: Some([42.0, -84.0, 42.0 + 400.0 / m_lat, -84.0 + 400.0 / m_lon]),
        ..OsmMap::default()
    };
    let p = |map: &mut OsmMap, e: f64, n: f64| map.node(42.0 + n / m_lat, -84.0 + e / m_lon);
    // In cell (0, 0): a one-way northbound, a oneway=-1 drawn northbound (so southbound), and a
    // two-way eastbound street, 100 m each; a secondary with 4 lanes in cell (1, 1).
    let (a, b) = (p(&mut map, 20.0, 20.0), p(&mut map, 20.0, 120.0));
    map.way(
        vec![a, b],
        tags(&[("highway", "residential"), ("oneway", "yes")]),
    );
    let (a, b) = (p(&mut map, 60.0, 20.0), p(&mut map, 60.0, 120.0));
    map.way(
        vec![a, b],
        tags(&[("highway", "residential"), ("oneway", "-1")]),
    );
    let (a, b) = (p(&mut map, 20.0, 150.0), p(&mut map, 120.0, 150.0));
    map.way(vec![a, b], tags(&[("highway", "residential")]));
    let (a, b) = (p(&mut map, 250.0, 250.0), p(&mut map, 350.0, 350.0));
    map.way(
        vec![a, b],
        tags(&[("highway", "secondary"), ("lanes", "4")]),
    );
    let (a, b) = (p(&mut map, 250.0, 300.0), p(&mut map, 350.0, 300.0));
    map.way(vec![a, b], tags(&[("highway", "footway")]));
    let out = run("oneway.osm", map.to_xml().as_bytes(), 1);
    let w = out.roads.get(0, 0).unwrap().heading_weights();
    let local = 100.0 * LOCAL_PER_LANE;
    for (bin, expected) in [(0, local), (18, local), (9, local), (27, local)] {
        assert!(
            (w[bin] - expected).abs() < 0.01 * LOCAL_PER_LANE,
            "bin {bin}: {w:?}"
        );
    }
    assert!(w.iter().sum::<f64>() < 4.0 * local + 0.05 * LOCAL_PER_LANE);
    let w = out.roads.get(1, 1).unwrap().heading_weights();
    // North-east at 45°: two lanes each way of an arterial; the footway adds nothing.
    let arterial = 100.0 * 2f64.sqrt() * 2.0 * 1_899_000.0 / 365.0;
    assert!((w[4] - arterial).abs() < 1e-3 * arterial, "{w:?}");
    assert!((w[22] - arterial).abs() < 1e-3 * arterial, "{w:?}");
    assert_eq!(out.read_counts.tags.not_drivable, 1);
    assert_eq!(out.read_counts.tags.oneway_backward, 1);
}

#[test]
fn xml_and_pbf_give_the_same_distribution_at_any_thread_count() {
    let map = osm_support::city(42.25, -83.8, 2.0, 4, 7);
    assert!(
        map.nodes.len() > 8000,
        "several node blocks: {}",
        map.nodes.len()
    );
    // One coverage for both: the files' own bounds differ in their last digit (XML writes
    // 1e-7°, PBF nanodegrees), which would move the cell boundaries by a centimetre.
    let [a, b, c, d] = map.bounds.unwrap();
    let with = |threads| OsmIngestConfig {
        coverage: Some(cmm_accuracy::traffic::BoundingBox {
            min_lat: a,
            min_lon: b,
            max_lat: c,
            max_lon: d,
        }),
        ..config(threads)
    };
    let xml = run_with("city.osm", map.to_xml().as_bytes(), with(2));
    let pbf1 = run_with("city.osm.pbf", &map.to_pbf(6), with(1));
    let pbf3 = run_with("city3.osm.pbf", &map.to_pbf(1), with(3));
    for other in [&pbf1, &pbf3] {
        // Compared without printing: the tables are large.
        assert!(xml.distribution.heading_profiles == other.distribution.heading_profiles);
        assert!(xml.distribution.hour_of_week == other.distribution.hour_of_week);
        assert!(xml.distribution.month_hour == other.distribution.month_hour);
        assert_eq!(xml.roads.counts, other.roads.counts);
    }
    assert_eq!(pbf1.read_counts, pbf3.read_counts);
    assert_eq!(xml.read_counts.nodes, pbf1.read_counts.nodes);
    assert_eq!(xml.read_counts.tags, pbf1.read_counts.tags);
}

#[test]
fn presence_model_follows_the_fitted_profile_and_the_class_volumes() {
    let map = manhattan(42.28, -83.74, 11, 100.0, 50.0);
    let out = run("presence.osm", map.to_xml().as_bytes(), 2);
    let d = &out.distribution;
    let shape: Vec<f64> = (0..168)
        .map(cmm_accuracy::traffic::synthetic::hour_of_week_shape)
        .collect();
    let week: f64 = shape.iter().sum();
    // Total road: 2 · 11 · 1100 m, two directions of one local lane each.
    let vehicle_metres = 2.0 * 11.0 * 1100.0 * 2.0 * LOCAL_PER_LANE;
    for h in [3usize, 8, 16, 24 * 5 + 14] {
        let equipped: f64 = d.hour_of_week[h]
            .cells
            .iter()
            .map(|c| c.mean_vehicles)
            .sum();
        let expected =
            0.03 * vehicle_metres * 7.0 * shape[h] / week / (std::f64::consts::PI * 50.0);
        assert!(
            (equipped / expected - 1.0).abs() < 1e-3,
            "hour {h}: {equipped} vs {expected}"
        );
    }
    // Over a week the model returns 7 days of the class volume.
    let weekly: f64 = d
        .hour_of_week
        .iter()
        .flat_map(|b| &b.cells)
        .map(|c| c.mean_vehicles)
        .sum::<f64>()
        * std::f64::consts::PI
        * 50.0
        / 0.03;
    assert!((weekly / (7.0 * vehicle_metres) - 1.0).abs() < 1e-3);
    assert_eq!(d.hour_of_week[0].days_observed, 52);
    assert_eq!(d.month_hour[24].days_observed, 28);
}

#[test]
fn hostile_input_gets_errors_with_codes() {
    assert_eq!(error_code("empty.osm", b""), "empty_input");
    assert_eq!(error_code("blank.osm", b"   \n"), "empty_input");
    assert_eq!(
        error_code(
            "broken.osm",
            b"<osm><node id=\"1\" lat=\"1\" lon=\"2\"/><way id=\"3\"><nd ref=\"1\"/></node></osm>"
        ),
        "malformed_osm_xml"
    );
    assert_eq!(
        error_code("garbage.osm.pbf", &[0x00, 0x00, 0x00, 0x05, 1, 2, 3]),
        "malformed_osm_pbf"
    );
    let pbf = manhattan(42.28, -83.74, 3, 100.0, 50.0).to_pbf(6);
    assert_eq!(
        error_code("truncated.osm.pbf", &pbf[..pbf.len() - 10]),
        "malformed_osm_pbf"
    );
    let no_roads = b"<osm><bounds minlat=\"42\" minlon=\"-84\" maxlat=\"42.01\" maxlon=\"-83.99\"/><node id=\"1\" lat=\"42.001\" lon=\"-83.999\"/></osm>";
    assert_eq!(error_code("noroads.osm", no_roads), "no_roads");
    let huge = b"<osm><bounds minlat=\"-60\" minlon=\"-170\" maxlat=\"70\" maxlon=\"170\"/></osm>";
    assert_eq!(error_code("huge.osm", huge), "grid_too_large");
    let mut unsupported = manhattan(42.28, -83.74, 3, 100.0, 50.0);
    unsupported.required_features.push("LocationsOnWays".into());
    assert_eq!(
        error_code("feature.osm.pbf", &unsupported.to_pbf(6)),
        "unsupported_pbf_feature"
    );
    // Bad coordinates and references are counted, never fatal.
    let dirty = b"<osm><node id=\"1\" lat=\"42.0\" lon=\"-84.0\"/><node id=\"2\" lat=\"95\" lon=\"-84.0\"/>\
        <node id=\"3\" lat=\"42.001\" lon=\"-84.0\"/><node id=\"4\" lon=\"-84.0\"/>\
        <way id=\"9\"><nd ref=\"1\"/><nd ref=\"x\"/><nd ref=\"3\"/><nd ref=\"2\"/><nd ref=\"3\"/><tag k=\"highway\" v=\"residential\"/></way></osm>";
    let out = run("dirty.osm", dirty, 1);
    assert_eq!(out.read_counts.invalid_nodes, 2);
    assert_eq!(out.read_counts.invalid_refs, 1);
    assert_eq!(out.roads.counts.segments, 3);
    assert_eq!(out.roads.counts.missing_node, 2);
}
