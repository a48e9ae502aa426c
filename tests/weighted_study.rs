//! The Fig. 5, outlier and particle-gap studies at their default sizes. Long: run with
//! `cargo test --release --test weighted_study -- --ignored --nocapture`.

use cmm_accuracy::estimator::particle::ParticleParams;
use cmm_accuracy::estimator::study::{
    fig5, outlier_study, particle_gap, Fig5Config, OutlierConfig, ParticleGapConfig, RoadLayout,
};

#[test]
#[ignore = "long: cargo test --release --test weighted_study -- --ignored --nocapture"]
fn fig5_uniform_roads_decay_faster() {
    let result = fig5(&Fig5Config::default());
    println!("| N | orthogonal MSE (m²) | uniform MSE (m²) |\n|---|---|---|");
    for row in result
        .rows
        .iter()
        .filter(|r| r.layout == RoadLayout::Orthogonal)
    {
        let uniform = result
            .rows
            .iter()
            .find(|r| r.layout == RoadLayout::Uniform && r.vehicles == row.vehicles)
            .unwrap();
        println!(
            "| {} | {:.4} ± {:.4} | {:.4} ± {:.4} |",
            row.vehicles,
            row.mse_m2,
            row.mse_standard_error_m2,
            uniform.mse_m2,
            uniform.mse_standard_error_m2
        );
    }
    println!(
        "log-log slopes: orthogonal {:.3}, uniform {:.3}",
        result.orthogonal_slope, result.uniform_slope
    );
    println!(
        "log-log slopes over N >= 16: orthogonal {:.3}, uniform {:.3}",
        result.orthogonal_slope_large_n, result.uniform_slope_large_n
    );
    assert!(result.uniform_slope < result.orthogonal_slope);
    assert!(result.uniform_slope_large_n < result.orthogonal_slope_large_n);
}

#[test]
#[ignore = "long: cargo test --release --test weighted_study -- --ignored --nocapture"]
fn outlier_table() {
    let config = OutlierConfig::default();
    let rows = outlier_study(&config);
    println!(
        "| wrong lane | centroid RMS (m) [ok/infeasible/unbounded] | weighted ε=0 RMS (m) | weighted ε={} RMS (m) | P(outlier) wrong / correct |\n|---|---|---|---|---|",
        config.outlier_probability
    );
    for r in &rows {
        println!(
            "| {:.0}% | {:.3} [{}/{}/{}] | {:.3} | {:.3} | {:.2} / {:.3} |",
            100.0 * r.wrong_lane_fraction,
            r.centroid_rms_m,
            r.centroid_ok,
            r.centroid_infeasible,
            r.centroid_unbounded,
            r.weighted_rms_eps0_m,
            r.weighted_rms_eps_m,
            r.mean_outlier_probability_wrong,
            r.mean_outlier_probability_correct
        );
    }
    let last = rows.last().unwrap();
    assert!(last.weighted_rms_eps_m < last.weighted_rms_eps0_m);
}

#[test]
#[ignore = "long: cargo test --release --test weighted_study -- --ignored --nocapture"]
fn particle_gap_table() {
    let rows = particle_gap(&ParticleGapConfig::default());
    println!("| N | RMS |particle − exact| (m) | particle RMS error (m) | exact RMS error (m) | mean ESS |\n|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.0} |",
            r.vehicles,
            r.rms_difference_m,
            r.particle_rms_error_m,
            r.weighted_rms_error_m,
            r.mean_effective_sample_size
        );
    }
    let particles = ParticleParams::default().particles as f64;
    assert_eq!(rows.len(), ParticleGapConfig::default().counts.len());
    for r in &rows {
        // Minkowski's inequality for the RMS over trials, from the per-trial triangle
        // inequality |p − t| ≤ |p − e| + |e − t|: each RMS error is within the gap of the other.
        let slack = 1e-9 * (1.0 + r.particle_rms_error_m + r.weighted_rms_error_m);
        assert!(
            r.particle_rms_error_m <= r.rms_difference_m + r.weighted_rms_error_m + slack,
            "{r:?}"
        );
        assert!(
            r.weighted_rms_error_m <= r.rms_difference_m + r.particle_rms_error_m + slack,
            "{r:?}"
        );
        // Kish's effective sample size (Σw)²/Σw² lies in [1, particles].
        assert!(
            (1.0..=particles).contains(&r.mean_effective_sample_size),
            "{r:?}"
        );
        assert!(r.rms_difference_m.is_finite() && r.rms_difference_m >= 0.0);
    }
}
