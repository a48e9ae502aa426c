//! Issue 9: `/accuracy` predicts what the estimators of `POST /cmm/estimate` really achieve.
//!
//! For hand-made distributions (uniform road headings, orthogonal road headings) and N = 12,
//! 50, 300 and 2 000, the service's prediction is compared with a realised simulation that
//! shares no code with the prediction: its own generator and drawing order, its own vehicles
//! built through `Vehicle::from_report`, and the estimator functions that `POST /cmm/estimate` calls
//! (`estimate_centroid`, `estimate_weighted` with the endpoint's defaults).
//!
//! - `p50_m`: the share of simulated errors below the predicted median is 1/2 within
//!   4·sqrt(1/(4K_sim) + 1/(4K_pred)) (the predicted median's own CDF position has standard
//!   error 1/(2 sqrt(K_pred)));
//! - `infeasible_fraction`: within 4 binomial standard errors of the two samples;
//! - stability across seeds: three seeds' medians agree within the same bound.

use std::f64::consts::PI;
use std::sync::Arc;

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::estimator::weighted::{estimate_weighted, WeightedParams};
use cmm_accuracy::estimator::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};
use cmm_accuracy::traffic::predict::PredictParams;
use cmm_accuracy::traffic::realised::Estimator;
use cmm_accuracy::traffic::{synthetic, AccuracyQuery, AccuracyResult, AccuracyService};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::StandardNormal;

const K: u32 = 400;
const SIGMA2: f64 = 0.5;
const W: f64 = 2.0;

/// Road headings of a hand-made distribution, as 10° bins.
#[derive(Debug, Clone, Copy)]
enum Roads {
    Uniform,
    /// Bins 0, 9, 18 and 27 (0–10°, 90–100°, ...): four orthogonal directions, each spread
    /// uniformly over its 10° bin as the prediction does.
    Orthogonal,
}

impl Roads {
    fn profile(self) -> Vec<f64> {
        (0..36)
            .map(|b| match self {
                Roads::Uniform => 1.0,
                Roads::Orthogonal => f64::from(u8::from(b % 9 == 0)),
            })
            .collect()
    }

    /// A heading, degrees clockwise from north.
    fn heading(self, rng: &mut ChaCha20Rng) -> f64 {
        match self {
            Roads::Uniform => 360.0 * rng.random::<f64>(),
            Roads::Orthogonal => {
                90.0 * f64::from(rng.random_range(0..4u8)) + 10.0 * rng.random::<f64>()
            }
        }
    }
}

fn service(roads: Roads) -> Arc<AccuracyService> {
    let mut d = synthetic::ann_arbor_v1().unwrap();
    d.heading_profiles = vec![roads.profile()];
    for bin in d.hour_of_week.iter_mut().chain(d.month_hour.iter_mut()) {
        for cell in &mut bin.cells {
            cell.heading_profile = 0;
        }
    }
    Arc::new(AccuracyService::new(d).with_threads(2))
}

fn predict(service: &AccuracyService, estimator: Estimator, n: u64, seed: u64) -> AccuracyResult {
    let query = AccuracyQuery {
        lat: 42.2808,
        lon: -83.7430,
        time: "2013-04-15T08:30:00-04:00".into(),
        n: Some(n),
        params: PredictParams {
            k: K,
            seed,
            estimator,
            target_rel_stderr: 0.0,
            ..PredictParams::default()
        },
    };
    service
        .predict(&query, &CancelToken::never())
        .unwrap()
        .as_ref()
        .clone()
}

/// Realised errors through the estimator API, and the share of empty-Ω draws.
struct Realised {
    errors: Vec<f64>,
    infeasible: f64,
}

/// The simulation of the issue: τ from the weighted prior, vehicles on their lane centres
/// (placed along a line so the lane points differ), noise of variance σ² along each normal.
fn realise(roads: Roads, estimator: Estimator, n: usize, seed: u64) -> Realised {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let limits = VehicleLimits::default();
    let params = WeightedParams::default();
    let sigma = SIGMA2.sqrt();
    let mut errors = Vec::new();
    let mut infeasible = 0;
    for _ in 0..K {
        let tau = Vector2::new(
            params.prior.std_m * rng.sample::<f64, _>(StandardNormal),
            params.prior.std_m * rng.sample::<f64, _>(StandardNormal),
        );
        let vehicles: Vec<Vehicle> = (0..n)
            .map(|i| {
                let bearing = (roads.heading(&mut rng) + 90.0) * PI / 180.0;
                let normal = Vector2::new(bearing.sin(), bearing.cos());
                let lane = Vector2::new(15.0 * i as f64, -7.0 * i as f64);
                let fix = lane + tau + normal * (sigma * rng.sample::<f64, _>(StandardNormal));
                Vehicle::from_report(
                    i,
                    &VehicleReport {
                        fix: [fix.x, fix.y],
                        lane_point: [lane.x, lane.y],
                        normal: [normal.x, normal.y],
                        half_width: W,
                        sigma,
                        two_sided: false,
                    },
                    &limits,
                )
                .unwrap()
            })
            .collect();
        let estimate = match estimator {
            Estimator::Centroid => {
                let c = estimate_centroid(&vehicles);
                if c.status == Status::Infeasible {
                    infeasible += 1;
                }
                c.common_error
            }
            Estimator::Weighted => {
                Some(estimate_weighted(&vehicles, &params).unwrap().common_error)
            }
            Estimator::Linearized => unreachable!("not a realised estimator"),
        };
        if let Some(t) = estimate {
            errors.push((t - tau).norm());
        }
    }
    Realised {
        errors,
        infeasible: f64::from(infeasible) / f64::from(K),
    }
}

fn share_below(errors: &[f64], x: f64) -> f64 {
    errors.iter().filter(|&&e| e <= x).count() as f64 / errors.len() as f64
}

/// The predicted median sits at the simulated CDF's 1/2 within 4 standard errors.
fn assert_median_agrees(label: &str, predicted: &AccuracyResult, errors: &[f64]) {
    let p50 = predicted.p50_m.unwrap();
    let k_pred = f64::from(predicted.observable_draws);
    let bound = 4.0 * (0.25 / errors.len() as f64 + 0.25 / k_pred).sqrt();
    let share = share_below(errors, p50);
    assert!(
        (share - 0.5).abs() < bound,
        "{label}: predicted p50 {p50:.4} m sits at {share:.3} of the realised errors (bound ±{bound:.3})"
    );
}

fn check(roads: Roads, estimator: Estimator, n: u64) {
    let label = format!("{roads:?} {} N={n}", estimator.name());
    let service = service(roads);
    let predicted = predict(&service, estimator, n, 11);
    let realised = realise(roads, estimator, n as usize, 1000 + n);
    assert_eq!(predicted.estimator, estimator);
    // Infeasible share: both binomial.
    let (a, b) = (predicted.infeasible_fraction, realised.infeasible);
    let p = 0.5 * (a + b);
    let se = (p * (1.0 - p) * 2.0 / f64::from(K)).sqrt();
    assert!(
        (a - b).abs() <= 4.0 * se + 1.0 / f64::from(K),
        "{label}: infeasible {a:.3} predicted, {b:.3} realised"
    );
    if estimator == Estimator::Weighted {
        assert_eq!(a, 0.0, "{label}: the weighted posterior always answers");
    }
    // Medians: only where both have enough scored draws (the centroid at N = 2 000 is
    // infeasible nearly always).
    if realised.errors.len() >= 40 && predicted.observable_draws >= 40 {
        assert_median_agrees(&label, &predicted, &realised.errors);
    }
    eprintln!(
        "{label}: p50 predicted {:?} (eq. 24 would differ), realised median {:.4}; infeasible {a:.3} / {b:.3}",
        predicted.p50_m,
        {
            let mut e = realised.errors.clone();
            e.sort_by(f64::total_cmp);
            e.get(e.len() / 2).copied().unwrap_or(f64::NAN)
        }
    );
}

#[test]
fn centroid_predictions_come_true() {
    for roads in [Roads::Uniform, Roads::Orthogonal] {
        for n in [12, 50, 300, 2000] {
            check(roads, Estimator::Centroid, n);
        }
    }
}

#[test]
fn weighted_predictions_come_true() {
    for roads in [Roads::Uniform, Roads::Orthogonal] {
        for n in [12, 50, 300, 2000] {
            check(roads, Estimator::Weighted, n);
        }
    }
}

/// The test has power: the paper's eq. 24 (`linearized`) is rejected as a prediction of the
/// realised centroid at N = 300, where it is about 2.5× too optimistic.
#[test]
fn eq24_is_rejected_as_a_prediction_of_the_centroid() {
    let service = service(Roads::Uniform);
    let eq24 = predict(&service, Estimator::Linearized, 300, 11);
    let realised = realise(Roads::Uniform, Estimator::Centroid, 300, 77);
    let share = share_below(&realised.errors, eq24.p50_m.unwrap());
    assert!(
        share < 0.2,
        "eq. 24's median sits at {share:.3} of the realised centroid errors"
    );
}

#[test]
fn answers_are_stable_across_seeds() {
    let service = service(Roads::Uniform);
    for estimator in [Estimator::Centroid, Estimator::Weighted] {
        let reference = realise(Roads::Uniform, estimator, 50, 5);
        for seed in [1, 2, 3] {
            let predicted = predict(&service, estimator, 50, seed);
            assert_median_agrees(
                &format!("seed {seed} {}", estimator.name()),
                &predicted,
                &reference.errors,
            );
        }
    }
}
