//! Hard-constraint limit (issue 4): as every σ_i → 0 with a flat prior the posterior mean
//! converges to the centroid of Ω (computed exactly by `estimate_centroid`), and the
//! covariance to that of the uniform distribution on Ω.

use cmm_accuracy::estimator::weighted::{estimate_weighted, Prior, WeightedParams};
use cmm_accuracy::estimator::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};
use nalgebra::Vector2;

/// A pentagon-like Ω from five one-sided roads with uneven offsets.
fn vehicles(sigma: f64) -> Vec<Vehicle> {
    let limits = VehicleLimits::default();
    let normals: [[f64; 2]; 5] = [
        [1.0, 0.2],
        [0.1, 1.0],
        [-1.0, 0.4],
        [-0.3, -1.0],
        [0.8, -0.9],
    ];
    let offsets = [0.5, -0.7, 1.1, 0.0, -0.4];
    normals
        .iter()
        .zip(offsets)
        .enumerate()
        .map(|(i, (n, d))| {
            let length = f64::hypot(n[0], n[1]);
            let fix = [n[0] / length * d, n[1] / length * d];
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix,
                    lane_point: [0.0, 0.0],
                    normal: *n,
                    half_width: 2.0,
                    sigma,
                    two_sided: false,
                },
                &limits,
            )
            .unwrap()
        })
        .collect()
}

fn flat() -> WeightedParams {
    WeightedParams {
        prior: Prior {
            mean: Vector2::zeros(),
            std_m: 1e3,
        },
        outlier_probability: 0.0,
        vehicle_outlier_probability: Vec::new(),
    }
}

#[test]
fn posterior_mean_converges_to_the_centroid() {
    let centroid = estimate_centroid(&vehicles(0.0));
    assert_eq!(centroid.status, Status::Ok);
    let target = centroid.common_error.unwrap();
    let mut previous = f64::INFINITY;
    for sigma in [0.3, 0.1, 0.03, 0.01] {
        let estimate = estimate_weighted(&vehicles(sigma), &flat()).unwrap();
        let distance = (estimate.common_error - target).norm();
        println!("sigma {sigma} m: |mean − centroid| = {distance:.2e} m");
        assert!(estimate.feasible);
        // Measured: the shift is ≈ 0.16 σ² here (second order: the smoothing moves mass
        // symmetrically across each straight edge, only the corners contribute).
        assert!(distance < 0.3 * sigma * sigma, "sigma {sigma}: {distance}");
        assert!(distance < previous);
        previous = distance;
    }
    // σ = 0 is computed with the 1 cm floor (shift ≈ 0.16 × 1e-4 m).
    let hard = estimate_weighted(&vehicles(0.0), &flat()).unwrap();
    assert!((hard.common_error - target).norm() < 1e-3);
}

/// Exact second moments of Ω by triangle fan: covariance of the uniform density on Ω.
#[test]
fn hard_limit_covariance_is_the_uniform_polygon_covariance() {
    let hard = estimate_weighted(&vehicles(0.0), &flat()).unwrap();
    // Brute-force uniform covariance on Ω by a fine membership grid (independent of the
    // quadrature): 2 000² points over [−6, 6]².
    let vs = vehicles(0.0);
    let n = 2000;
    let h = 12.0 / n as f64;
    let (mut mass, mut first, mut second) = (0.0, Vector2::zeros(), nalgebra::Matrix2::zeros());
    for i in 0..n {
        for j in 0..n {
            let tau = Vector2::new(-6.0 + (i as f64 + 0.5) * h, -6.0 + (j as f64 + 0.5) * h);
            if vs
                .iter()
                .all(|v| (v.fix() - tau - v.lane_point()).dot(&v.normal()) < v.half_width())
            {
                mass += 1.0;
                first += tau;
                second += tau * tau.transpose();
            }
        }
    }
    let mean = first / mass;
    let covariance = second / mass - mean * mean.transpose();
    let error = (hard.covariance - covariance).norm() / covariance.norm();
    println!("hard covariance relative error {error:.2e}");
    assert!(error < 0.01, "{:?} vs {:?}", hard.covariance, covariance);
}
