//! `estimate_weighted_mean_with` (the realised `/accuracy` draws) skips the outlier
//! responsibilities only: its mean, covariance and diagnostics equal those of
//! `estimate_weighted_with`, bit for bit, on every quadrature path.

use std::collections::BTreeSet;

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::estimator::weighted::{
    estimate_weighted_mean_with, estimate_weighted_with, QuadratureRule, WeightedParams,
};
use cmm_accuracy::traffic::predict::PredictParams;
use cmm_accuracy::traffic::realised::{draw_normals, draw_vehicles};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn the_mean_only_estimate_equals_the_full_one_bit_for_bit() {
    let cdf: [f64; 36] = std::array::from_fn(|i| (i + 1) as f64 / 36.0);
    let mut rules = BTreeSet::new();
    let mut normals = Vec::new();
    for (sigma2, eps) in [(0.5, 0.01), (0.5, 0.0), (0.09, 0.01)] {
        let params = PredictParams {
            sigma2_m2: sigma2,
            ..PredictParams::default()
        };
        let weighted = WeightedParams {
            outlier_probability: eps,
            ..WeightedParams::default()
        };
        for (seed, n) in [
            (1, 3),
            (2, 8),
            (3, 12),
            (4, 50),
            (5, 150),
            (6, 300),
            (7, 2000),
        ] {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            draw_normals(&mut rng, &cdf, n, params.within_bin, &mut normals);
            let (vehicles, _) = draw_vehicles(&mut rng, &normals, &params, 10.0).unwrap();
            let never = CancelToken::never();
            let full = estimate_weighted_with(&vehicles, &weighted, &never).unwrap();
            let mean_only = estimate_weighted_mean_with(&vehicles, &weighted, &never).unwrap();
            let name = format!("N = {n}, σ² = {sigma2}, ε = {eps}");
            assert_eq!(full.common_error, mean_only.common_error, "{name}");
            assert_eq!(full.covariance, mean_only.covariance, "{name}");
            assert_eq!(full.diagnostics, mean_only.diagnostics, "{name}");
            assert_eq!(full.feasible, mean_only.feasible, "{name}");
            assert_eq!(full.outlier_probability.len(), n, "{name}");
            assert!(mean_only.outlier_probability.is_empty(), "{name}");
            rules.insert(match full.diagnostics.rule {
                QuadratureRule::Expansion { .. } => "expansion",
                QuadratureRule::GaussHermite { .. } => "gauss-hermite",
                QuadratureRule::Adaptive { .. } => "adaptive",
            });
        }
    }
    // Every path was compared.
    assert_eq!(rules.len(), 3, "{rules:?}");
}
