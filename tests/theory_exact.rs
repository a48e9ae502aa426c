//! Exact theory checks against independently computed values: closed forms, a brute-force
//! polygon clipper, an independent sampler, and seeded reproducibility.

use std::f64::consts::PI;

use cmm_accuracy::estimator::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};
use cmm_accuracy::theory::exact::{
    orthogonal_counts, orthogonal_expected_square_error, uniform_unbounded_probability,
};
use cmm_accuracy::theory::mc_integration::mc_centroid;
use cmm_accuracy::theory::paper::eq12_orthogonal_square_error;
use cmm_accuracy::theory::simulate::{simulate_draws, McOptions, SimulationLimits};
use cmm_accuracy::theory::{expected_error, ExpectedErrorRequest, RoadModel};
use nalgebra::Vector2;
use proptest::prelude::*;

mod proptest_support;
use proptest_support::deterministic;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::{Distribution, StandardNormal};

/// Brute-force Ω: clip a 1e4 m square by each half-plane −n_i·τ < w − d_i
/// (Sutherland–Hodgman), then the shoelace centroid. Independent of `crate::geometry`.
fn clipped_centroid(vehicles: &[Vehicle]) -> Option<Vector2<f64>> {
    let big = 1e4;
    let mut poly = vec![
        Vector2::new(-big, -big),
        Vector2::new(big, -big),
        Vector2::new(big, big),
        Vector2::new(-big, big),
    ];
    for v in vehicles {
        let (a, c) = (-v.normal(), v.half_width() - v.offset());
        let inside = |p: &Vector2<f64>| a.dot(p) - c;
        let mut next = Vec::new();
        for k in 0..poly.len() {
            let (p, q) = (poly[k], poly[(k + 1) % poly.len()]);
            let (fp, fq) = (inside(&p), inside(&q));
            if fp <= 0.0 {
                next.push(p);
            }
            if (fp < 0.0) != (fq < 0.0) && fp != fq {
                next.push(p + (q - p) * (fp / (fp - fq)));
            }
        }
        poly = next;
        if poly.len() < 3 {
            return None;
        }
    }
    let (mut area2, mut m) = (0.0, Vector2::zeros());
    for k in 0..poly.len() {
        let (p, q) = (poly[k], poly[(k + 1) % poly.len()]);
        let cross = p.x * q.y - p.y * q.x;
        area2 += cross;
        m += (p + q) * cross;
    }
    // Reject polygons touching the clipping square: Ω is then (numerically) unbounded.
    if poly
        .iter()
        .any(|p| p.x.abs() > 0.5 * big || p.y.abs() > 0.5 * big)
    {
        return None;
    }
    (area2 > 0.0).then(|| m / (3.0 * area2))
}

fn gauss(rng: &mut ChaCha20Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn vehicles_from(normal_angles: &[f64], noise: &[f64], w: f64) -> Vec<Vehicle> {
    normal_angles
        .iter()
        .zip(noise)
        .map(|(&a, &x)| {
            let report = VehicleReport {
                fix: [a.sin() * x, a.cos() * x],
                lane_point: [0.0, 0.0],
                normal: [a.sin(), a.cos()],
                half_width: w,
                sigma: 0.3,
                two_sided: false,
            };
            Vehicle::from_report(0, &report, &VehicleLimits::default()).unwrap()
        })
        .collect()
}

#[test]
fn estimator_centroid_matches_brute_force_clipping() {
    let mut rng = ChaCha20Rng::seed_from_u64(11);
    let mut checked = 0;
    for _ in 0..300 {
        let n = rng.random_range(3..40);
        let angles: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 2.0 * PI).collect();
        let noise: Vec<f64> = (0..n).map(|_| 0.3 * gauss(&mut rng)).collect();
        let vehicles = vehicles_from(&angles, &noise, 2.0);
        let estimate = estimate_centroid(&vehicles);
        match (estimate.status, clipped_centroid(&vehicles)) {
            (Status::Ok, Some(c)) => {
                let got = estimate.common_error.unwrap();
                assert!((got - c).norm() < 1e-7 * (1.0 + c.norm()), "{got} vs {c}");
                checked += 1;
            }
            (Status::Ok, None) => panic!("estimator bounded, clipper not"),
            _ => {}
        }
    }
    assert!(checked > 150, "only {checked} bounded draws");
}

proptest! {
    #![proptest_config(deterministic(256, 24))]
    #[test]
    fn eq12_is_exact_for_orthogonal_roads(
        per_dir in 1usize..6,
        noise in proptest::collection::vec(-0.8f64..0.8, 24),
    ) {
        // Normals east, north, west, south: angles 90°, 0°, 270°, 180° clockwise from north.
        let dirs = [PI / 2.0, 0.0, 1.5 * PI, PI];
        let mut angles = Vec::new();
        let mut xs = Vec::new();
        let mut maxima = [f64::MIN; 4];
        for (j, d) in dirs.iter().enumerate() {
            for k in 0..per_dir {
                let x = noise[j * 6 + k];
                angles.push(*d);
                xs.push(x);
                maxima[j] = maxima[j].max(x);
            }
        }
        let estimate = estimate_centroid(&vehicles_from(&angles, &xs, 2.0));
        prop_assert_eq!(estimate.status, Status::Ok);
        // e = x^C − x̂^C = −x̂^C; Ω' is the rectangle (X₃ − w, w − X₁) × (X₄ − w, w − X₂).
        let e = -estimate.common_error.unwrap();
        prop_assert!((e.x - (maxima[2] - maxima[0]) / 2.0).abs() < 1e-12);
        prop_assert!((e.y - (maxima[3] - maxima[1]) / 2.0).abs() < 1e-12);
        let e2 = e.norm_squared();
        prop_assert!((e2 - eq12_orthogonal_square_error(maxima)).abs() < 1e-12);
    }
}

#[test]
fn orthogonal_simulation_agrees_with_quadrature_and_independent_sampler() {
    let (n, sigma, samples) = (24, 0.3, 6000);
    let request = ExpectedErrorRequest {
        roads: RoadModel::Orthogonal,
        n,
        sigma,
        half_width: 2.0,
        samples,
        seed: 5,
    };
    let result = expected_error(&request, &SimulationLimits::default(), 2).unwrap();
    let exact = result.exact_m2;
    let (mean, se) = (exact.mean.unwrap(), exact.stderr.unwrap());
    let quad = orthogonal_expected_square_error(sigma, orthogonal_counts(n));
    assert!(
        (mean - quad).abs() < 4.0 * se,
        "sim {mean} ± {se} vs quadrature {quad}"
    );
    assert_eq!(result.quadrature_m2, Some(quad));
    // Independent sampler: draw the four maxima directly, apply eq. 12.
    let mut rng = ChaCha20Rng::seed_from_u64(99);
    let values: Vec<f64> = (0..samples)
        .map(|_| {
            let mut maxima = [f64::MIN; 4];
            for m in maxima.iter_mut() {
                for _ in 0..n / 4 {
                    *m = m.max(sigma * gauss(&mut rng));
                }
            }
            eq12_orthogonal_square_error(maxima)
        })
        .collect();
    let m2 = values.iter().sum::<f64>() / samples as f64;
    let var2 = values.iter().map(|v| (v - m2).powi(2)).sum::<f64>() / (samples - 1) as f64;
    let se2 = (var2 / samples as f64).sqrt();
    assert!(
        (mean - m2).abs() < 4.0 * (se * se + se2 * se2).sqrt(),
        "{mean} vs {m2}"
    );
    assert!((quad - m2).abs() < 4.0 * se2);
}

#[test]
fn uniform_exact_m2_agrees_with_independent_clipping_simulation() {
    let (n, sigma, w, samples) = (20, 0.3, 2.0, 1500);
    let request = ExpectedErrorRequest {
        roads: RoadModel::Uniform,
        n,
        sigma,
        half_width: w,
        samples,
        seed: 21,
    };
    let result = expected_error(&request, &SimulationLimits::default(), 2).unwrap();
    let (mean, se) = (
        result.exact_m2.mean.unwrap(),
        result.exact_m2.stderr.unwrap(),
    );
    let mut rng = ChaCha20Rng::seed_from_u64(1234);
    let mut values = Vec::new();
    let mut unobservable = 0;
    for _ in 0..samples {
        let angles: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 2.0 * PI).collect();
        let noise: Vec<f64> = (0..n).map(|_| sigma * gauss(&mut rng)).collect();
        match clipped_centroid(&vehicles_from(&angles, &noise, w)) {
            Some(c) => values.push(c.norm_squared()),
            None => unobservable += 1,
        }
    }
    let m2 = values.iter().sum::<f64>() / values.len() as f64;
    let var2 = values.iter().map(|v| (v - m2).powi(2)).sum::<f64>() / (values.len() - 1) as f64;
    let se2 = (var2 / values.len() as f64).sqrt();
    assert!(
        (mean - m2).abs() < 4.0 * (se * se + se2 * se2).sqrt(),
        "estimator {mean} ± {se} vs clipping {m2} ± {se2}"
    );
    let p_unobs = unobservable as f64 / samples as f64;
    assert!((result.unobservable_fraction - p_unobs).abs() < 0.02);
}

#[test]
fn regular_polygon_linearised_error_is_4_sigma2_over_n() {
    // N equally spaced normals: Ω₀ is the regular N-gon circumscribing the circle of radius w,
    // e₀ = 0 and |J_i| = L (w)/S = 2/N, so eq. 24 gives exactly 4σ²/N.
    let (n, sigma) = (12, 0.4);
    let angles: Vec<f64> = (0..n).map(|k| 2.0 * PI * k as f64 / n as f64).collect();
    let request = ExpectedErrorRequest {
        roads: RoadModel::Angles {
            normals_rad: angles,
        },
        n,
        sigma,
        half_width: 2.0,
        samples: 3,
        seed: 0,
    };
    let result = expected_error(&request, &SimulationLimits::default(), 1).unwrap();
    let lin = result.linearized_m2;
    let expected = 4.0 * sigma * sigma / n as f64;
    assert!(
        (lin.mean.unwrap() - expected).abs() < 1e-12,
        "{:?}",
        lin.mean
    );
    assert!(result.linearized_bias_m2.mean.unwrap() < 1e-24);
    assert!(result.paper_asymptotic_m2.is_none());
}

#[test]
fn same_seed_same_answer_whatever_the_thread_count() {
    let request = ExpectedErrorRequest {
        roads: RoadModel::VonMises {
            mean_rad: 0.3,
            kappa: 0.7,
        },
        n: 30,
        sigma: 0.3,
        half_width: 2.0,
        samples: 301,
        seed: 77,
    };
    let limits = SimulationLimits::default();
    let one = expected_error(&request, &limits, 1).unwrap();
    let three = expected_error(&request, &limits, 3).unwrap();
    let eight = expected_error(&request, &limits, 8).unwrap();
    assert_eq!(one, three);
    assert_eq!(one, eight);
    let other = expected_error(
        &ExpectedErrorRequest {
            seed: 78,
            ..request
        },
        &limits,
        1,
    )
    .unwrap();
    assert_ne!(one.exact_m2.mean, other.exact_m2.mean);
}

#[test]
fn mc_integration_error_matches_its_sampling_variance() {
    // On the same draws, the MC centroid differs from the exact one by sampling error only
    // (box 2w holds these N = 30 polygons): RMS ≈ sqrt(tr Cov_Ω / accepted) ≈ sqrt(2/(10⁴·π/16)).
    let request = ExpectedErrorRequest {
        roads: RoadModel::Uniform,
        n: 30,
        sigma: 0.3,
        half_width: 2.0,
        samples: 40,
        seed: 3,
    };
    let options = McOptions {
        points: 10_000,
        box_half_width_in_w: 2.0,
    };
    let draws = simulate_draws(&request, Some(options), 2);
    let errors: Vec<f64> = draws.iter().filter_map(|d| d.mc_error_m2).collect();
    assert!(errors.len() >= 38);
    let rms = (errors.iter().sum::<f64>() / errors.len() as f64).sqrt();
    let predicted = (2.0f64 / (10_000.0 * PI / 16.0)).sqrt();
    assert!(
        rms > 0.5 * predicted && rms < 2.0 * predicted,
        "rms {rms} vs {predicted}"
    );
    // And mc_centroid itself on an exact square.
    let v = vehicles_from(&[PI / 2.0, 0.0, 1.5 * PI, PI], &[0.0; 4], 1.0);
    let c = mc_centroid(&v, 2.0, 10_000, &mut ChaCha20Rng::seed_from_u64(0)).unwrap();
    assert!(c.norm() < 0.05);
}

#[test]
fn bad_requests_give_stable_codes() {
    let limits = SimulationLimits::default();
    let base = ExpectedErrorRequest {
        roads: RoadModel::Uniform,
        n: 10,
        sigma: 0.3,
        half_width: 2.0,
        samples: 10,
        seed: 0,
    };
    let code = |r: ExpectedErrorRequest| expected_error(&r, &limits, 1).unwrap_err().code();
    assert_eq!(
        code(ExpectedErrorRequest {
            n: 0,
            ..base.clone()
        }),
        "invalid_n"
    );
    assert_eq!(
        code(ExpectedErrorRequest {
            samples: 10_000_000,
            ..base.clone()
        }),
        "too_many_samples"
    );
    assert_eq!(
        code(ExpectedErrorRequest {
            sigma: f64::NAN,
            ..base.clone()
        }),
        "invalid_sigma"
    );
    assert_eq!(
        code(ExpectedErrorRequest {
            half_width: 0.0,
            ..base.clone()
        }),
        "invalid_half_width"
    );
    let roads = RoadModel::VonMises {
        mean_rad: 0.0,
        kappa: -1.0,
    };
    assert_eq!(
        code(ExpectedErrorRequest {
            roads,
            ..base.clone()
        }),
        "invalid_roads"
    );
    let roads = RoadModel::Orthogonal;
    assert_eq!(
        code(ExpectedErrorRequest {
            roads,
            n: 3,
            ..base
        }),
        "invalid_n"
    );
}

#[test]
fn unbounded_fraction_matches_wendel() {
    // P(N uniform normals in a closed half-circle) = N/2^{N−1} (Wendel): 10/512 for N = 10.
    let (n, samples) = (10, 20_000);
    let request = ExpectedErrorRequest {
        roads: RoadModel::Uniform,
        n,
        sigma: 0.3,
        half_width: 2.0,
        samples,
        seed: 8,
    };
    let result = expected_error(&request, &SimulationLimits::default(), 2).unwrap();
    let p = uniform_unbounded_probability(n);
    let se = (p * (1.0 - p) / samples as f64).sqrt();
    let got = result.linearized_unbounded_fraction;
    assert!((got - p).abs() < 4.0 * se, "{got} vs {p} ± {se}");
    // Ω can only be more often unobservable than Ω₀ (same normals, plus possible emptiness).
    assert!(result.unobservable_fraction >= got);
}

fn von_mises_result(kappa: f64, samples: usize) -> cmm_accuracy::theory::ExpectedError {
    let request = ExpectedErrorRequest {
        roads: RoadModel::VonMises {
            mean_rad: 0.0,
            kappa,
        },
        n: 50,
        sigma: 0.3,
        half_width: 2.0,
        samples,
        seed: 2024,
    };
    expected_error(&request, &SimulationLimits::default(), 2).unwrap()
}

#[test]
fn uniform_roads_minimise_the_exact_error_in_a_von_mises_family() {
    // The section-5 claim, checked on the exact estimator (not the paper's functional).
    let uniform = von_mises_result(0.0, 1500);
    for kappa in [0.5, 1.0] {
        let other = von_mises_result(kappa, 1500);
        let (u, o) = (uniform.exact_m2, other.exact_m2);
        let gap = o.mean.unwrap() - u.mean.unwrap();
        let se = (u.stderr.unwrap().powi(2) + o.stderr.unwrap().powi(2)).sqrt();
        assert!(gap > 2.0 * se, "kappa {kappa}: gap {gap} se {se}");
        assert!(o.median.unwrap() > u.median.unwrap());
    }
}

/// Long run: `cargo test --test theory_exact -- --ignored optimality_fine_grid`.
#[test]
#[ignore]
fn optimality_fine_grid() {
    let uniform = von_mises_result(0.0, 40_000);
    for kappa in [0.1, 0.25, 0.5] {
        let other = von_mises_result(kappa, 40_000);
        let (u, o) = (uniform.exact_m2, other.exact_m2);
        assert!(o.median.unwrap() > u.median.unwrap(), "kappa {kappa}");
        assert!(o.mean.unwrap() > u.mean.unwrap(), "kappa {kappa}");
    }
}

#[test]
fn linearised_error_follows_6_sigma2_over_n_not_eqs_25_26() {
    // Corrected leading order 6σ²/N (exact spacing law, bias O(N⁻⁵)) against eq. 24 with exact
    // geometry, at N = 50 where the heavy tail is negligible (P(unbounded) = 50/2⁴⁹).
    let (n, sigma, w) = (50, 0.3, 2.0);
    let request = ExpectedErrorRequest {
        roads: RoadModel::Uniform,
        n,
        sigma,
        half_width: w,
        samples: 2000,
        seed: 4,
    };
    let result = expected_error(&request, &SimulationLimits::default(), 2).unwrap();
    let lin = result.linearized_m2.mean.unwrap();
    let corrected = 6.0 * sigma * sigma / n as f64;
    assert!((lin / corrected - 1.0).abs() < 0.05, "{lin} vs {corrected}");
    assert_eq!(
        result
            .corrected_asymptotic_m2
            .map(|c| (c / corrected - 1.0).abs() < 1e-12),
        Some(true)
    );
    // The bias term is two orders of magnitude below eq. 25's 2w²/(9N).
    let bias = result.linearized_bias_m2.mean.unwrap();
    assert!(bias < 0.01 * 2.0 * w * w / (9.0 * n as f64), "{bias}");
    let paper = result.paper_asymptotic_m2.unwrap();
    assert!(paper / lin > 1.5);
}
