//! OSM against the real Safety Pilot data (`../shared/data`; skipped, with a message, when
//! absent). Run with `cargo test --test osm_reality -- --nocapture` to see the tables that the
//! README quotes.
//!
//! - **Headings.** BSM distributions are built with `cmm-accuracy ingest` from the 1 Hz
//!   State/Huron traces (plus the one-vehicle FHWA trace) and, separately, from the April trip
//!   starts; the OSM extract is segmented on the same grid. Per downtown cell with enough BSM
//!   headings: Pearson correlation, Jensen–Shannon divergence and histogram overlap of the
//!   36-bin histograms, the share of cells that agree, a chance baseline (OSM of another cell),
//!   and the features of the cells that disagree.
//! - **Accuracy.** `/accuracy` from OSM headings + BSM presence (`ingest --format osm
//!   --presence-from`) against `/accuracy` from the BSM distribution alone, at several hours,
//!   as paired differences over seeds with their standard errors.

use std::path::{Path, PathBuf};
use std::process::Command;

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::osm::raster::{dominant_class, rasterise, CellRoads};
use cmm_accuracy::osm::{read_network, ClassWeights, RoadClass};
use cmm_accuracy::traffic::predict::{neighbourhood, PredictParams};
use cmm_accuracy::traffic::realised::Estimator;
use cmm_accuracy::traffic::{AccuracyQuery, AccuracyService, TrafficDistribution};

const BINS: usize = 36;

struct Data {
    spmd: PathBuf,
    osm: PathBuf,
    out: PathBuf,
}

fn shared_data() -> Option<Data> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let spmd = root.join("spmd");
    let osm = root.join("osm/ann-arbor-downtown.osm");
    if !spmd.is_dir() || !osm.is_file() {
        eprintln!("SKIPPED: {} or {} is absent", spmd.display(), osm.display());
        return None;
    }
    let out = std::env::temp_dir().join(format!("cmm-osm-reality-{}", std::process::id()));
    std::fs::create_dir_all(&out).unwrap();
    Some(Data { spmd, osm, out })
}

/// Runs `cmm-accuracy ARGS…`, panicking with its output on failure.
fn cli(args: &[&str]) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_cmm-accuracy"))
        .args(args)
        .output()
        .expect("run cmm-accuracy");
    let text = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "cmm-accuracy {args:?} failed:\n{text}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    text
}

fn bsm(data: &Data, name: &str, files: &[&str]) -> (PathBuf, TrafficDistribution) {
    let out = data.out.join(format!("{name}.ctd"));
    let mut args = vec!["ingest", "--format", "bsmp1", "--quiet", "--out"];
    let out_s = out.to_str().unwrap().to_string();
    args.push(&out_s);
    let inputs: Vec<String> = files
        .iter()
        .map(|f| data.spmd.join(f).to_str().unwrap().to_string())
        .collect();
    args.extend(inputs.iter().map(String::as_str));
    cli(&args);
    let d = TrafficDistribution::read(&out).unwrap();
    (out, d)
}

/// BSM heading record counts per cell, summed over the hour-of-week bins.
fn bsm_cell_histograms(
    d: &TrafficDistribution,
) -> std::collections::BTreeMap<(u16, u16), [f64; BINS]> {
    let mut cells = std::collections::BTreeMap::new();
    for bin in &d.hour_of_week {
        for c in &bin.cells {
            let h: &mut [f64; BINS] = cells.entry((c.cx, c.cy)).or_insert([0.0; BINS]);
            for (a, w) in h
                .iter_mut()
                .zip(&d.heading_profiles[c.heading_profile as usize])
            {
                *a += w;
            }
        }
    }
    cells
}

fn normalised(h: &[f64]) -> [f64; BINS] {
    let total: f64 = h.iter().sum();
    let mut p = [0.0; BINS];
    p.iter_mut().zip(h).for_each(|(p, w)| *p = w / total);
    p
}

/// Jensen–Shannon divergence, bits (0 = identical, 1 = disjoint).
fn jsd(p: &[f64; BINS], q: &[f64; BINS]) -> f64 {
    let kl = |a: &[f64; BINS], m: &[f64; BINS]| -> f64 {
        a.iter()
            .zip(m)
            .filter(|(x, _)| **x > 0.0)
            .map(|(x, y)| x * (x / y).log2())
            .sum()
    };
    let mut m = [0.0; BINS];
    for b in 0..BINS {
        m[b] = 0.5 * (p[b] + q[b]);
    }
    0.5 * kl(p, &m) + 0.5 * kl(q, &m)
}

/// BSM share in bins where OSM has no road within ±10°.
fn off_road(p: &[f64; BINS], q: &[f64; BINS]) -> f64 {
    0.0 + (0..BINS)
        .filter(|&b| (0..3).all(|d| p[(b + BINS - 1 + d) % BINS] == 0.0))
        .map(|b| q[b])
        .sum::<f64>()
}

/// The axial histogram: heading b and b + 180° pooled (the road's line, not its direction),
/// repeated so that it stays a 36-bin pmf.
fn axial(p: &[f64; BINS]) -> [f64; BINS] {
    let mut a = [0.0; BINS];
    for b in 0..BINS {
        a[b] = 0.5 * (p[b] + p[(b + BINS / 2) % BINS]);
    }
    a
}

struct CellComparison {
    cell: (u16, u16),
    records: f64,
    r: f64,
    jsd: f64,
    /// JSD of the axial histograms: what is left when travel direction is ignored.
    axial_jsd: f64,
    off_road: f64,
    service_share: f64,
    class: RoadClass,
    /// Centre of the fullest 10° bin, OSM and BSM.
    peaks: (f64, f64),
}

fn peak(p: &[f64; BINS]) -> f64 {
    let b = (0..BINS).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap();
    10.0 * b as f64 + 5.0
}

/// "Agree": JSD below half a bit (the midpoint of its range).
const AGREE_JSD_BITS: f64 = 0.5;
/// Cells with fewer BSM heading records are not compared.
const MIN_RECORDS: f64 = 50.0;

fn compare(roads: &CellRoads, bsm: &TrafficDistribution, bounds: &[f64; 4]) -> Vec<CellComparison> {
    let mut out = Vec::new();
    for ((cx, cy), h) in bsm_cell_histograms(bsm) {
        let records: f64 = h.iter().sum();
        let (e, n) = roads.grid.cell_centre(cx, cy);
        let (lat, lon) = roads.grid.to_geodetic(e, n);
        let inside = lat >= bounds[0] && lat <= bounds[2] && lon >= bounds[1] && lon <= bounds[3];
        let Some(road) = roads.get(cx, cy) else {
            continue;
        };
        if records < MIN_RECORDS || !inside {
            continue;
        }
        let p = normalised(&road.heading_weights());
        let q = normalised(&h);
        let length: u64 = road.length_mm.iter().sum();
        out.push(CellComparison {
            cell: (cx, cy),
            records,
            r: pearson(&p, &q),
            jsd: jsd(&p, &q),
            axial_jsd: jsd(&axial(&p), &axial(&q)),
            off_road: off_road(&p, &q),
            service_share: road.length_mm[RoadClass::Service.index()] as f64 / length as f64,
            class: dominant_class(road),
            peaks: (peak(&p), peak(&q)),
        });
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn summarise(
    label: &str,
    cells: &[CellComparison],
    roads: &CellRoads,
    bsm: &TrafficDistribution,
) -> (f64, f64, f64) {
    let agree = cells.iter().filter(|c| c.jsd < AGREE_JSD_BITS).count() as f64 / cells.len() as f64;
    let r = median(cells.iter().map(|c| c.r).collect());
    let j = median(cells.iter().map(|c| c.jsd).collect());
    // Chance baseline: each BSM cell against the OSM histogram of the next compared cell.
    let hist = bsm_cell_histograms(bsm);
    let shifted: Vec<f64> = (0..cells.len())
        .map(|i| {
            let other = &cells[(i + cells.len() / 2) % cells.len()];
            let p = normalised(
                &roads
                    .get(other.cell.0, other.cell.1)
                    .unwrap()
                    .heading_weights(),
            );
            jsd(&p, &normalised(&hist[&cells[i].cell]))
        })
        .collect();
    let chance_agree =
        shifted.iter().filter(|&&j| j < AGREE_JSD_BITS).count() as f64 / cells.len() as f64;
    println!(
        "{label}: {} cells with ≥ {MIN_RECORDS} BSM headings; median r {r:.2}, median JSD {j:.2} bit; agree (JSD < {AGREE_JSD_BITS}) {:.0} %; chance (another cell's OSM) median JSD {:.2}, agree {:.0} %",
        cells.len(),
        100.0 * agree,
        median(shifted.clone()),
        100.0 * chance_agree
    );
    (agree, chance_agree, r)
}

#[test]
fn osm_and_bsm_heading_histograms_agree_downtown() {
    let Some(data) = shared_data() else { return };
    let (_, traces) = bsm(
        &data,
        "bsm-traces",
        &[
            "bsmp1-state-huron-2013-04-1hz.csv",
            "bsmp1-fhwa-one-vehicle-2013-04-01.csv",
        ],
    );
    let (_, starts) = bsm(&data, "bsm-starts", &["bsmp1-trip-starts-2013-04.csv"]);
    let network =
        read_network(&data.osm, &ClassWeights::default(), 2, &CancelToken::new()).unwrap();
    let b = network.bounds.unwrap();
    let bounds = [b.min_lat, b.min_lon, b.max_lat, b.max_lon];
    let roads = rasterise(&network, &traces.grid, 2);
    assert_eq!(traces.grid, starts.grid);
    let trace_cells = compare(&roads, &traces, &bounds);
    let start_cells = compare(&roads, &starts, &bounds);
    let (agree_traces, chance_traces, r_traces) =
        summarise("traces", &trace_cells, &roads, &traces);
    let (agree_starts, chance_starts, _) = summarise("trip starts", &start_cells, &roads, &starts);
    for (label, cells) in [("traces", &trace_cells), ("trip starts", &start_cells)] {
        let (good, bad): (Vec<&CellComparison>, Vec<&CellComparison>) =
            cells.iter().partition(|c| c.jsd < AGREE_JSD_BITS);
        let mean = |v: &[&CellComparison], f: fn(&CellComparison) -> f64| {
            v.iter().map(|c| f(c)).sum::<f64>() / v.len().max(1) as f64
        };
        println!(
            "{label}: agreeing cells: BSM share off OSM roads (±10°) {:.2}, service-road share {:.2}, mean records {:.0}; disagreeing ({}): {:.2}, {:.2}, {:.0}, of which {} agree once direction is ignored (axial JSD < {AGREE_JSD_BITS})",
            mean(&good, |c| c.off_road),
            mean(&good, |c| c.service_share),
            mean(&good, |c| c.records),
            bad.len(),
            mean(&bad, |c| c.off_road),
            mean(&bad, |c| c.service_share),
            mean(&bad, |c| c.records),
            bad.iter().filter(|c| c.axial_jsd < AGREE_JSD_BITS).count(),
        );
        let mut worst: Vec<&CellComparison> = bad.clone();
        worst.sort_by(|a, b| b.jsd.total_cmp(&a.jsd));
        for c in worst.iter().take(6) {
            let (e, n) = roads.grid.cell_centre(c.cell.0, c.cell.1);
            let (lat, lon) = roads.grid.to_geodetic(e, n);
            println!(
                "  {label} disagrees at ({lat:.4}, {lon:.4}): {} records, r {:.2}, JSD {:.2} (axial {:.2}), off-road {:.2}, service {:.2}, mostly {}; peak OSM {}°, BSM {}°",
                c.records, c.r, c.jsd, c.axial_jsd, c.off_road, c.service_share, c.class.name(), c.peaks.0, c.peaks.1
            );
        }
    }
    assert!(trace_cells.len() >= 20, "{} cells", trace_cells.len());
    assert!(r_traces > 0.5, "median correlation {r_traces}");
    assert!(
        agree_traces > chance_traces + 0.2,
        "{agree_traces} vs chance {chance_traces}"
    );
    assert!(
        agree_starts > chance_starts,
        "{agree_starts} vs chance {chance_starts}"
    );
}

/// Pearson correlation of two equally long series.
fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

/// Paired difference over seeds: mean and standard error.
fn paired(a: &[f64], b: &[f64]) -> (f64, f64) {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let m = d.iter().sum::<f64>() / d.len() as f64;
    let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (d.len() - 1) as f64;
    (m, (var / d.len() as f64).sqrt())
}

/// The paper's defaults, stated explicitly (headings uniform inside their bins: the default),
/// with whatever estimator `/accuracy` uses by default: both sides of each comparison use the
/// same parameters.
fn params(seed: u64) -> PredictParams {
    PredictParams {
        radius_m: 1609.344,
        sigma2_m2: 0.5,
        half_width_m: 2.0,
        penetration: 0.03,
        k: 200,
        cap_m: 3.0,
        seed,
        // The comparison is of road configurations, not estimators: eq. 24 over all draws.
        estimator: Estimator::Linearized,
        target_rel_stderr: 0.0,
        ..PredictParams::default()
    }
}

#[test]
fn accuracy_from_osm_headings_against_bsm_alone() {
    let Some(data) = shared_data() else { return };
    let (bsm_path, bsm_all) = bsm(
        &data,
        "bsm-april",
        &[
            "bsmp1-trip-starts-2013-04.csv",
            "bsmp1-state-huron-2013-04-1hz.csv",
            "bsmp1-fhwa-one-vehicle-2013-04-01.csv",
        ],
    );
    let osm_path = data.out.join("osm-headings-bsm-presence.ctd");
    let summary = cli(&[
        "ingest",
        "--format",
        "osm",
        "--quiet",
        "--presence-from",
        bsm_path.to_str().unwrap(),
        "--out",
        osm_path.to_str().unwrap(),
        data.osm.to_str().unwrap(),
    ]);
    assert!(summary.contains("presence           from"), "{summary}");
    let osm = AccuracyService::new(TrafficDistribution::read(&osm_path).unwrap()).with_threads(2);
    // OSM alone: the README's command, presence from the road-class model.
    let model_path = data.out.join("osm-ann-arbor-downtown.ctd");
    cli(&[
        "ingest",
        "--format",
        "osm",
        "--quiet",
        "--out",
        model_path.to_str().unwrap(),
        data.osm.to_str().unwrap(),
    ]);
    let model =
        AccuracyService::new(TrafficDistribution::read(&model_path).unwrap()).with_threads(2);
    let bsm = AccuracyService::new(bsm_all).with_threads(2);
    assert_eq!(
        osm.distribution().metadata.name,
        "osm-headings-bsm-presence"
    );
    // Presence in range by hour of week: the model against BSM.
    let in_range = |service: &AccuracyService, h: usize| {
        let d = service.distribution();
        let (e, n) = d.grid.to_local(42.2808, -83.7430);
        neighbourhood(d, &d.hour_of_week[h], e, n, 1609.344).equipped_in_range
    };
    let m: Vec<f64> = (0..168).map(|h| in_range(&model, h)).collect();
    let o: Vec<f64> = (0..168).map(|h| in_range(&bsm, h)).collect();
    let ratio: Vec<f64> = m
        .iter()
        .zip(&o)
        .filter(|(_, b)| **b > 0.0)
        .map(|(a, b)| a / b)
        .collect();
    let r = pearson(&m, &o);
    let share = cmm_accuracy::osm::build::hourly_share();
    println!(
        "presence within 1 mile of downtown by hour of week: model vs BSM Pearson {r:.2}; model / BSM median {:.0}; the model's busiest hour carries {:.1} % of a day's traffic",
        median(ratio),
        100.0 * share.iter().fold(0.0f64, |a, b| a.max(*b))
    );
    assert!(r > 0.6, "{r}");
    let seeds: Vec<u64> = (1..=5).collect();
    println!("| time (local) | N | BSM rms (m) | OSM headings rms (m) | OSM − BSM (m) | unobservable BSM / OSM | OSM alone: N, rms (m) |");
    println!("|---|---|---|---|---|---|---|");
    for (label, time) in [
        ("Mon 03:00", "2013-04-15T03:30:00-04:00"),
        ("Mon 08:00", "2013-04-15T08:30:00-04:00"),
        ("Mon 12:00", "2013-04-15T12:30:00-04:00"),
        ("Mon 17:00", "2013-04-15T17:30:00-04:00"),
        ("Sat 14:00", "2013-04-13T14:30:00-04:00"),
    ] {
        let run = |service: &AccuracyService| -> Vec<cmm_accuracy::traffic::AccuracyResult> {
            seeds
                .iter()
                .map(|&s| {
                    service
                        .predict(
                            &AccuracyQuery {
                                lat: 42.2808,
                                lon: -83.7430,
                                time: time.into(),
                                n: None,
                                params: params(s),
                            },
                            &cmm_accuracy::cancel::CancelToken::never(),
                        )
                        .unwrap()
                        .as_ref()
                        .clone()
                })
                .collect()
        };
        let (a, b) = (run(&bsm), run(&osm));
        // OSM alone has N in the thousands: one seed of 50 draws is enough to show it.
        let c = [model
            .predict(
                &AccuracyQuery {
                    lat: 42.2808,
                    lon: -83.7430,
                    time: time.into(),
                    n: None,
                    params: PredictParams { k: 50, ..params(1) },
                },
                &cmm_accuracy::cancel::CancelToken::never(),
            )
            .unwrap()
            .as_ref()
            .clone()];
        assert_eq!(a[0].n_vehicles, b[0].n_vehicles, "same presence, same N");
        assert!((a[0].equipped_in_range - b[0].equipped_in_range).abs() < 1e-9);
        let rms = |r: &[cmm_accuracy::traffic::AccuracyResult]| -> Option<Vec<f64>> {
            r.iter().map(|x| x.rms_m).collect()
        };
        let unobs = |r: &[cmm_accuracy::traffic::AccuracyResult]| {
            r.iter().map(|x| x.unobservable_fraction).sum::<f64>() / r.len() as f64
        };
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let show = |v: &Option<Vec<f64>>| {
            v.as_ref()
                .map_or("–".to_string(), |v| format!("{:.4}", mean(v)))
        };
        let (x, y) = (rms(&a), rms(&b));
        let difference = match (&x, &y) {
            (Some(x), Some(y)) => {
                let (d, se) = paired(y, x);
                format!("{d:+.4} ± {se:.4}")
            }
            _ => "–".into(),
        };
        println!(
            "| {label} | {} | {} | {} | {difference} | {:.2} / {:.2} | {}{}, {} |",
            a[0].n_vehicles,
            show(&x),
            show(&y),
            unobs(&a),
            unobs(&b),
            c[0].n_vehicles,
            if c[0].n_source == "distribution_capped" {
                format!(" (capped; model {:.0})", c[0].equipped_in_range / 0.03)
            } else {
                String::new()
            },
            show(&rms(&c)),
        );
    }
}
