//! Shared proptest settings for the integration tests.

use proptest::prelude::ProptestConfig;

/// Deterministic proptest settings: a fixed seed (`PROPTEST_RNG_SEED=<u64>` overrides it for
/// exploratory runs) and no failure persistence, so a test run never writes
/// `tests/*.proptest-regressions`.
pub fn deterministic(cases: u32, seed: u64) -> ProptestConfig {
    let seed = std::env::var("PROPTEST_RNG_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(seed);
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(seed),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}
