//! Random road configurations shared by the centroid benches (`estimate`, `centroid_scipy`).
//!
//! N one-sided lanes with uniformly random directions and positions (±800 m), w = 2 m,
//! σ = 0.3 m. Every fix is its lane point plus the common error [`TRUE_COMMON_ERROR`] plus an
//! offset along the normal drawn uniformly in ±1.5 m, so the true common error is strictly
//! feasible with a margin of at least 0.5 m from every constraint.

use std::f64::consts::PI;

use cmm_accuracy::estimator::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The common error τ every fix carries, metres east/north.
pub const TRUE_COMMON_ERROR: [f64; 2] = [1.2, -0.7];
/// Lane half-width, metres.
pub const HALF_WIDTH_M: f64 = 2.0;

/// One configuration of `n` vehicles from the ChaCha8 stream `seed`.
pub fn vehicles(n: usize, seed: u64) -> Vec<Vehicle> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let a: f64 = rng.random_range(0.0..2.0 * PI);
            let lane = [
                rng.random_range(-800.0..800.0),
                rng.random_range(-800.0..800.0),
            ];
            let offset = rng.random_range(-1.5..1.5);
            let fix = [
                lane[0] + TRUE_COMMON_ERROR[0] + offset * a.cos(),
                lane[1] + TRUE_COMMON_ERROR[1] + offset * a.sin(),
            ];
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix,
                    lane_point: lane,
                    normal: [a.cos(), a.sin()],
                    half_width: HALF_WIDTH_M,
                    sigma: 0.3,
                    two_sided: false,
                },
                &VehicleLimits::default(),
            )
            .expect("valid vehicle")
        })
        .collect()
}

/// The first configuration at or after stream `first_seed` whose Ω is bounded (small N need
/// resampling), with the seed it came from. Bounded by 10 000 tries.
pub fn bounded_vehicles(n: usize, first_seed: u64) -> (u64, Vec<Vehicle>) {
    (first_seed..first_seed + 10_000)
        .map(|seed| (seed, vehicles(n, seed)))
        .find(|(_, v)| estimate_centroid(v).status == Status::Ok)
        .expect("a bounded configuration within 10 000 seeds")
}
