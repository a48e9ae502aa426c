//! Accuracy prediction from a traffic distribution (paper section 6), through the estimator
//! the caller names.
//!
//! For a location `x` and a time bin:
//!
//! 1. **Vehicles in range.** `E = Σ mean_vehicles` over the cells whose centres lie within
//!    `radius_m` of `x` (local plane of the distribution's grid). Unless `n` is given, the
//!    number of connected vehicles is `N = round(E / penetration)` (the paper: the recorded
//!    fleet is 3 % of all vehicles).
//! 2. **Road angles.** The heading density within range is the mixture
//!    `p(b) = Σ_c m_c h_c(b) / Σ_b' h_c(b')` of the cells' 10° histograms weighted by their
//!    vehicle counts `m_c`. A heading is drawn by picking a bin from `p` and a uniform angle
//!    inside it ([`WithinBin::Uniform`], the default). When no heading was recorded within
//!    range the city-wide histogram of the same bin is used, then a uniform one.
//! 3. **Normals.** A vehicle with heading θ (degrees clockwise from north) drives on a lane
//!    whose outward normal points to the right of travel (right-hand traffic; the lane's outer
//!    edge is the road's right edge): bearing θ + 90°, i.e. `n = (sin(θ+90°), cos(θ+90°))`
//!    in (east, north). Lanes are one-sided, as in the paper's eq. 4: `n_i·t < w`.
//! 4. **Error of one draw**, by [`Estimator`] (see [`super::realised`]): a realised run of
//!    the weighted posterior (default) or of the exact centroid, `e_k = |τ̂ − τ|`; or the
//!    paper's eq. 24 evaluated exactly, `e_k² = |c(Ω₀)|² + σ² Σ|J_i|²` (`linearized`),
//!    with half-width `w` (paper: w = 2 m) and `σ² = sigma2_m2` (paper: 0.5 m²).
//! 5. **Unobservable draws.** A draw is *unobservable* when N < 3, when Ω (Ω₀ for
//!    `linearized`) is unbounded, when the estimator reports an empty Ω (`centroid` only:
//!    the weighted posterior always answers), when the estimator fails, or when
//!    `e_k > cap_m` (default 3 m, the paper's map clip); each kind is counted in
//!    [`Unobservable`]. `rms_m = sqrt(mean e_k²)` over observable draws; `std_m`, `p50_m`
//!    and `p95_m` are the standard deviation and quantiles (nearest rank) of `e_k` over
//!    observable draws; `rms_stderr_m = sd(e_k²) / (2 rms_m sqrt(m))` is the delta-method
//!    standard error of `rms_m` over `m` observable draws.
//! 6. **Adaptive K.** Draws run in batches of [`BATCH_DRAWS`]. After each batch, once at least
//!    [`min_observable_for_stop`]`(K)` draws are observable (half of K, at least 32 and at most
//!    64) and `rms_stderr_m ≤ target_rel_stderr · rms_m`, no more batches run; `k` is the most
//!    draws. `target_rel_stderr = 0` runs all K. The decision depends only on whole batches in
//!    draw order, so it is deterministic.
//!
//! Draw `k` uses its own generator `ChaCha8Rng::seed_from_u64(mix(seed, k))`, so the result
//! does not depend on how draws are split over threads.

use serde::Serialize;

use super::distribution::{TimeBin, TrafficDistribution, HEADING_BINS};
use super::realised::{heading_cdf, one_draw, Estimator, Outcome};
use super::QueryError;
use crate::cancel::{CancelToken, Cancelled};

/// The paper's radio range: 1 mile, metres.
pub const DEFAULT_RADIUS_M: f64 = 1609.344;
/// The paper's non-common error variance, m².
pub const DEFAULT_SIGMA2_M2: f64 = 0.5;
/// The paper's lane half-width (section 5 simulations), metres.
pub const DEFAULT_HALF_WIDTH_M: f64 = 2.0;
/// The paper's penetration rate of the recorded fleet.
pub const DEFAULT_PENETRATION: f64 = 0.03;
/// Default number of draws.
pub const DEFAULT_K: u32 = 200;
/// The paper's clip for its maps, metres RMS.
pub const DEFAULT_CAP_M: f64 = 3.0;
/// Default relative standard error of `rms_m` at which the draws stop (adaptive K).
pub const DEFAULT_TARGET_REL_STDERR: f64 = 0.05;
/// Draws per batch of the adaptive K.
pub const BATCH_DRAWS: usize = 32;
/// Most observable draws the adaptive K waits for before it may stop.
pub const MAX_OBSERVABLE_FOR_STOP: usize = 64;

/// Observable draws needed before the adaptive K may stop, for at most `k` draws: half of K,
/// clamped to [`BATCH_DRAWS`, `MAX_OBSERVABLE_FOR_STOP`]. The default `GET /accuracy`
/// (K = 200) waits for 64; a map (K = 64) may stop after its first batch of 32, where a
/// Rayleigh-like error already has a relative standard error of about `1/(2√32) ≈ 0.09`,
/// under the map's target of 0.1. With a fixed 64 a map's K = 64 could never stop early.
pub fn min_observable_for_stop(k: u32) -> usize {
    (k as usize / 2).clamp(BATCH_DRAWS, MAX_OBSERVABLE_FOR_STOP)
}
/// Largest accepted `lateral_std_m`, metres.
pub const MAX_LATERAL_STD_M: f64 = 100.0;

/// How a heading is placed inside its 10° bin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WithinBin {
    /// Uniform over the bin (default).
    Uniform,
    /// At the bin centre (used by tests with closed forms).
    Centre,
}

/// Prediction parameters (echoed in responses).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PredictParams {
    /// Radio range, metres.
    pub radius_m: f64,
    /// Non-common error variance σ², m².
    pub sigma2_m2: f64,
    /// Lane half-width w, metres.
    pub half_width_m: f64,
    /// Share of all vehicles that the distribution's fleet represents.
    pub penetration: f64,
    /// Most draws K (fewer run when `target_rel_stderr` is met first).
    pub k: u32,
    /// A draw with e_k above this, metres, counts as unobservable.
    pub cap_m: f64,
    pub seed: u64,
    /// The estimator the prediction describes (default `weighted`).
    pub estimator: Estimator,
    /// Standard deviation of each vehicle's lateral offset from its lane centre, metres
    /// (truncated to the lane; default 0: vehicles on their lane centres). Realised
    /// estimators only.
    pub lateral_std_m: f64,
    /// Stop drawing once `rms_stderr_m ≤ target_rel_stderr · rms_m` (0 = run all K).
    pub target_rel_stderr: f64,
    #[serde(skip)]
    pub within_bin: WithinBin,
}

impl Default for PredictParams {
    fn default() -> Self {
        Self {
            radius_m: DEFAULT_RADIUS_M,
            sigma2_m2: DEFAULT_SIGMA2_M2,
            half_width_m: DEFAULT_HALF_WIDTH_M,
            penetration: DEFAULT_PENETRATION,
            k: DEFAULT_K,
            cap_m: DEFAULT_CAP_M,
            seed: 0,
            estimator: Estimator::default(),
            lateral_std_m: 0.0,
            target_rel_stderr: DEFAULT_TARGET_REL_STDERR,
            within_bin: WithinBin::Uniform,
        }
    }
}

/// Limits on request sizes. Each is configurable through `serve` (see `serve --help`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictLimits {
    /// Largest N (given or derived from the distribution, which is capped to it).
    pub max_n: u64,
    /// Largest number of draws K per prediction.
    pub max_k: u64,
    /// Most queries in one `POST /accuracy` batch.
    pub max_batch: usize,
    /// Most cells in one `/accuracy/map`.
    pub max_map_cells: u64,
    /// Admission budget of one request, vehicle-draws (see [`super::cost`]).
    pub max_cost: u64,
}

impl Default for PredictLimits {
    fn default() -> Self {
        Self {
            max_n: 20_000,
            max_k: 5_000,
            max_batch: 10_000,
            max_map_cells: 20_000,
            max_cost: super::cost::DEFAULT_MAX_COST,
        }
    }
}

impl PredictParams {
    /// Checks ranges; `limits` bound K.
    pub fn validate(&self, limits: &PredictLimits) -> Result<(), QueryError> {
        let bad = |name: &'static str, message: String| {
            Err(QueryError::InvalidParameter { name, message })
        };
        if !(self.radius_m.is_finite() && self.radius_m > 0.0 && self.radius_m <= 20_000.0) {
            return bad(
                "radius_m",
                format!("must be in (0, 20000] m, got {}", self.radius_m),
            );
        }
        if !(self.sigma2_m2.is_finite() && self.sigma2_m2 >= 0.0 && self.sigma2_m2 <= 1e4) {
            return bad(
                "sigma2_m2",
                format!("must be in [0, 1e4] m², got {}", self.sigma2_m2),
            );
        }
        if !(self.half_width_m.is_finite() && self.half_width_m > 0.0 && self.half_width_m <= 100.0)
        {
            return bad(
                "half_width_m",
                format!("must be in (0, 100] m, got {}", self.half_width_m),
            );
        }
        if !(self.penetration.is_finite() && self.penetration > 0.0 && self.penetration <= 1.0) {
            return bad(
                "penetration",
                format!("must be in (0, 1], got {}", self.penetration),
            );
        }
        if !(self.cap_m.is_finite() && self.cap_m > 0.0) {
            return bad("cap_m", format!("must be > 0 m, got {}", self.cap_m));
        }
        if !(self.lateral_std_m.is_finite()
            && self.lateral_std_m >= 0.0
            && self.lateral_std_m <= MAX_LATERAL_STD_M)
        {
            return bad(
                "lateral_std_m",
                format!(
                    "must be in [0, {MAX_LATERAL_STD_M}] m, got {}",
                    self.lateral_std_m
                ),
            );
        }
        if !(self.target_rel_stderr.is_finite()
            && self.target_rel_stderr >= 0.0
            && self.target_rel_stderr <= 1.0)
        {
            return bad(
                "target_rel_stderr",
                format!("must be in [0, 1], got {}", self.target_rel_stderr),
            );
        }
        if self.k == 0 {
            return bad("k", "must be at least 1".into());
        }
        if u64::from(self.k) > limits.max_k {
            return Err(QueryError::KTooLarge {
                k: u64::from(self.k),
                limit: limits.max_k,
            });
        }
        Ok(())
    }
}

/// Shares of the draws that gave no error, by cause (they sum to `unobservable_fraction`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Unobservable {
    /// N < 3: every draw.
    pub under_three_vehicles: f64,
    /// Ω (Ω₀ for `linearized`) had infinite area.
    pub unbounded: f64,
    /// The estimator reported an empty Ω (`centroid` only).
    pub infeasible: f64,
    /// The estimator failed (never expected).
    pub failed: f64,
    /// `e_k > cap_m`.
    pub above_cap: f64,
}

/// Statistics over the draws that ran.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DrawStats {
    /// `sqrt(mean e_k²)` over observable draws; `None` when none is observable.
    pub rms_m: Option<f64>,
    /// Mean of `e_k` over observable draws, metres.
    pub mean_m: Option<f64>,
    pub std_m: Option<f64>,
    pub p50_m: Option<f64>,
    pub p95_m: Option<f64>,
    /// Delta-method standard error of `rms_m`, metres (module documentation).
    pub rms_stderr_m: Option<f64>,
    pub unobservable_fraction: f64,
    /// Share of draws where the estimator reported an empty Ω.
    pub infeasible_fraction: f64,
    pub unobservable: Unobservable,
    /// Draws that ran (at most K; fewer when the adaptive K stopped early).
    pub draws: u32,
    pub observable_draws: u32,
}

/// What the distribution says about a place and bin.
#[derive(Debug, Clone, PartialEq)]
pub struct Neighbourhood {
    /// Expected equipped vehicles within range.
    pub equipped_in_range: f64,
    /// Normalised heading pmf over [`HEADING_BINS`] bins.
    pub heading_pmf: [f64; HEADING_BINS],
}

fn normalise(weights: &mut [f64; HEADING_BINS]) -> bool {
    let total: f64 = weights.iter().sum();
    if total > 0.0 && total.is_finite() {
        weights.iter_mut().for_each(|w| *w /= total);
        true
    } else {
        false
    }
}

/// Equipped count and heading pmf within `radius_m` of local point (east, north) in `bin`.
pub fn neighbourhood(
    distribution: &TrafficDistribution,
    bin: &TimeBin,
    east: f64,
    north: f64,
    radius_m: f64,
) -> Neighbourhood {
    let r2 = radius_m * radius_m;
    let mut equipped = 0.0;
    let mut local = [0.0; HEADING_BINS];
    let mut city = [0.0; HEADING_BINS];
    for cell in &bin.cells {
        let profile = &distribution.heading_profiles[cell.heading_profile as usize];
        let total: f64 = profile.iter().sum();
        let (cx, cy) = distribution.grid.cell_centre(cell.cx, cell.cy);
        let inside = (cx - east).powi(2) + (cy - north).powi(2) <= r2;
        if inside {
            equipped += cell.mean_vehicles;
        }
        if total > 0.0 {
            let scale = cell.mean_vehicles / total;
            for (b, w) in profile.iter().enumerate() {
                city[b] += w * scale;
                if inside {
                    local[b] += w * scale;
                }
            }
        }
    }
    let heading_pmf = if normalise(&mut local) {
        local
    } else if normalise(&mut city) {
        city
    } else {
        [1.0 / HEADING_BINS as f64; HEADING_BINS]
    };
    Neighbourhood {
        equipped_in_range: equipped,
        heading_pmf,
    }
}

/// The seed of draw `k`: SplitMix64 ([`crate::seed::splitmix64`]) of `mix(seed) ^ k`.
pub fn draw_seed(seed: u64, k: u64) -> u64 {
    use crate::seed::splitmix64 as mix;
    mix(mix(seed) ^ k)
}

/// Evaluates up to K draws of N road angles from `heading_pmf` with `params.estimator`, in
/// batches of [`BATCH_DRAWS`] on up to `threads` threads, stopping early per the adaptive K
/// (module documentation). `cancel` is checked before every draw; once it is cancelled the
/// draws stop and the result is `Err(Cancelled)`.
pub fn draw_errors(
    heading_pmf: &[f64; HEADING_BINS],
    n: usize,
    params: &PredictParams,
    threads: usize,
    cancel: &CancelToken,
) -> Result<DrawStats, Cancelled> {
    let k = params.k as usize;
    if n < 3 {
        let mut stats = summarise(&[], params.cap_m);
        stats.unobservable_fraction = 1.0;
        stats.unobservable.under_three_vehicles = 1.0;
        return Ok(stats);
    }
    let cdf = heading_cdf(heading_pmf);
    // Threads pay off only for enough work per batch.
    let threads = if n * BATCH_DRAWS.min(k) > 20_000 || params.estimator != Estimator::Linearized {
        threads.clamp(1, BATCH_DRAWS)
    } else {
        1
    };
    let mut outcomes: Vec<Outcome> = Vec::with_capacity(k);
    // Draws `first..first + slice.len()`, stopping at the first cancelled check.
    let run = |first: usize, slice: &mut [Outcome]| {
        let mut normals = Vec::with_capacity(n);
        for (j, e) in slice.iter_mut().enumerate() {
            if cancel.is_cancelled() {
                return;
            }
            let seed = draw_seed(params.seed, (first + j) as u64);
            *e = one_draw(&cdf, n, params, seed, &mut normals, cancel);
        }
    };
    while outcomes.len() < k {
        let first = outcomes.len();
        let batch = BATCH_DRAWS.min(k - first);
        let mut slice = vec![Outcome::Failed; batch];
        if threads <= 1 {
            run(first, &mut slice);
        } else {
            let chunk = batch.div_ceil(threads);
            std::thread::scope(|scope| {
                for (c, part) in slice.chunks_mut(chunk).enumerate() {
                    let run = &run;
                    scope.spawn(move || run(first + c * chunk, part));
                }
            });
        }
        cancel.check()?;
        outcomes.extend(slice);
        if params.target_rel_stderr > 0.0 && outcomes.len() < k {
            let stats = summarise(&outcomes, params.cap_m);
            if let (Some(rms), Some(se)) = (stats.rms_m, stats.rms_stderr_m) {
                if stats.observable_draws as usize >= min_observable_for_stop(params.k)
                    && se <= params.target_rel_stderr * rms
                {
                    break;
                }
            }
        }
    }
    Ok(summarise(&outcomes, params.cap_m))
}

/// Statistics of per-draw outcomes; an error above `cap_m` is unobservable.
pub fn summarise(outcomes: &[Outcome], cap_m: f64) -> DrawStats {
    let mut observable: Vec<f64> = Vec::with_capacity(outcomes.len());
    let mut counts = [0usize; 4];
    for outcome in outcomes {
        match *outcome {
            Outcome::Error(e) if e <= cap_m => observable.push(e),
            Outcome::Error(_) => counts[3] += 1,
            Outcome::Unbounded => counts[0] += 1,
            Outcome::Infeasible => counts[1] += 1,
            Outcome::Failed => counts[2] += 1,
        }
    }
    let total = outcomes.len().max(1) as f64;
    let share = |c: usize| c as f64 / total;
    let unobservable = Unobservable {
        under_three_vehicles: 0.0,
        unbounded: share(counts[0]),
        infeasible: share(counts[1]),
        failed: share(counts[2]),
        above_cap: share(counts[3]),
    };
    let mut stats = DrawStats {
        rms_m: None,
        mean_m: None,
        std_m: None,
        p50_m: None,
        p95_m: None,
        rms_stderr_m: None,
        unobservable_fraction: if outcomes.is_empty() {
            0.0
        } else {
            1.0 - observable.len() as f64 / total
        },
        infeasible_fraction: unobservable.infeasible,
        unobservable,
        draws: outcomes.len() as u32,
        observable_draws: observable.len() as u32,
    };
    if observable.is_empty() {
        return stats;
    }
    observable.sort_by(f64::total_cmp);
    let m = observable.len() as f64;
    let mean_sq = observable.iter().map(|e| e * e).sum::<f64>() / m;
    let mean = observable.iter().sum::<f64>() / m;
    let var = observable.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / m;
    let var_sq = observable
        .iter()
        .map(|e| (e * e - mean_sq).powi(2))
        .sum::<f64>()
        / m;
    let rms = mean_sq.sqrt();
    let rank = |q: f64| observable[((q * m).ceil() as usize).clamp(1, observable.len()) - 1];
    stats.rms_m = Some(rms);
    stats.mean_m = Some(mean);
    stats.std_m = Some(var.sqrt());
    stats.p50_m = Some(rank(0.5));
    stats.p95_m = Some(rank(0.95));
    stats.rms_stderr_m = Some(if rms > 0.0 {
        var_sq.sqrt() / (2.0 * rms * m.sqrt())
    } else {
        0.0
    });
    stats
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pmf(weights: &[(usize, f64)]) -> [f64; HEADING_BINS] {
        let mut p = [0.0; HEADING_BINS];
        for &(b, w) in weights {
            p[b] = w;
        }
        p
    }

    /// P(every one of the directions appears among n multinomial draws), by inclusion–exclusion.
    fn all_present(probs: &[f64], n: i32) -> f64 {
        let m = probs.len();
        (0u32..1 << m)
            .map(|s| {
                let missing: f64 = (0..m).filter(|j| s >> j & 1 == 1).map(|j| probs[j]).sum();
                let sign = if s.count_ones() % 2 == 0 { 1.0 } else { -1.0 };
                sign * (1.0 - missing).powi(n)
            })
            .sum()
    }

    #[test]
    fn orthogonal_roads_match_closed_form() {
        // Bins 0, 9, 18, 27 at their centres: four orthogonal directions. With all four present
        // Ω₀ is the square |t|∞ < w, centroid 0 and one active side per direction with
        // |J| = 1/2, so e² = 4·σ²/4 = σ² exactly; otherwise Ω₀ is unbounded.
        let probs = [0.4, 0.3, 0.2, 0.1];
        let p = pmf(&[(0, 0.4), (9, 0.3), (18, 0.2), (27, 0.1)]);
        let params = PredictParams {
            estimator: Estimator::Linearized,
            target_rel_stderr: 0.0,
            k: 4000,
            seed: 7,
            within_bin: WithinBin::Centre,
            ..Default::default()
        };
        let n = 12;
        let stats = draw_errors(&p, n, &params, 2, &CancelToken::never()).unwrap();
        let expected_unobs = 1.0 - all_present(&probs, n as i32);
        let se = (expected_unobs * (1.0 - expected_unobs) / 4000.0).sqrt();
        assert!(
            (stats.unobservable_fraction - expected_unobs).abs() < 4.0 * se,
            "{} vs {expected_unobs}",
            stats.unobservable_fraction
        );
        let sigma = DEFAULT_SIGMA2_M2.sqrt();
        assert!((stats.rms_m.unwrap() - sigma).abs() < 1e-9);
        assert!(stats.std_m.unwrap() < 1e-9);
    }

    #[test]
    fn three_roads_at_120_degrees_give_equilateral_triangle() {
        // Bins 0, 12, 24: normals 120° apart, Ω₀ an equilateral triangle with inradius w whose
        // centroid is the origin. Shifting one side by δ scales the triangle about the opposite
        // vertex, moving the centroid by 2δ/3: e² = 3·σ²·(2/3)² = 4σ²/3.
        let p = pmf(&[(0, 1.0), (12, 1.0), (24, 1.0)]);
        let params = PredictParams {
            estimator: Estimator::Linearized,
            target_rel_stderr: 0.0,
            k: 300,
            within_bin: WithinBin::Centre,
            sigma2_m2: 0.8,
            ..Default::default()
        };
        let stats = draw_errors(&p, 9, &params, 1, &CancelToken::never()).unwrap();
        let expected_unobs = 1.0 - all_present(&[1.0 / 3.0; 3], 9);
        assert!((stats.unobservable_fraction - expected_unobs).abs() < 0.1);
        assert!((stats.rms_m.unwrap() - (4.0 * 0.8f64 / 3.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn draws_do_not_depend_on_thread_count() {
        let p = [1.0 / HEADING_BINS as f64; HEADING_BINS];
        let params = PredictParams {
            estimator: Estimator::Linearized,
            target_rel_stderr: 0.0,
            k: 64,
            seed: 42,
            ..Default::default()
        };
        assert_eq!(
            draw_errors(&p, 400, &params, 1, &CancelToken::never()).unwrap(),
            draw_errors(&p, 400, &params, 2, &CancelToken::never()).unwrap()
        );
    }

    #[test]
    fn uniform_headings_are_stable_across_seeds_and_decay_with_n() {
        let p = [1.0 / HEADING_BINS as f64; HEADING_BINS];
        let rms = |seed, n| {
            let params = PredictParams {
                estimator: Estimator::Linearized,
                target_rel_stderr: 0.0,
                k: 400,
                seed,
                ..Default::default()
            };
            draw_errors(&p, n, &params, 2, &CancelToken::never())
                .unwrap()
                .rms_m
                .unwrap()
        };
        let at_50: Vec<f64> = (1..=4).map(|s| rms(s, 50)).collect();
        let mean = at_50.iter().sum::<f64>() / 4.0;
        for r in &at_50 {
            assert!((r / mean - 1.0).abs() < 0.05, "{at_50:?}");
        }
        assert!(rms(1, 400) < 0.8 * mean);
    }

    #[test]
    fn fewer_than_three_vehicles_is_unobservable() {
        let p = [1.0 / HEADING_BINS as f64; HEADING_BINS];
        let s = draw_errors(&p, 2, &PredictParams::default(), 1, &CancelToken::never()).unwrap();
        assert_eq!(s.unobservable_fraction, 1.0);
        assert_eq!(s.rms_m, None);
    }

    #[test]
    fn summary_quantiles_by_nearest_rank() {
        let errors: Vec<Outcome> = (1..=20)
            .map(|i| Outcome::Error(f64::from(i) * 0.1))
            .collect();
        let s = summarise(&errors, 1.5);
        assert_eq!(s.observable_draws, 15);
        assert!((s.unobservable_fraction - 0.25).abs() < 1e-12);
        assert!((s.p50_m.unwrap() - 0.8).abs() < 1e-12);
        assert!((s.p95_m.unwrap() - 1.5).abs() < 1e-12);
    }

    #[test]
    fn rms_standard_error_is_the_delta_method_value_and_kinds_are_counted() {
        // e ∈ {1, 3} alternately: e² ∈ {1, 9}, mean 5, sd(e²) = 4, so
        // se(rms) = 4 / (2 √5 √m) with m = 40 observable draws.
        let mut outcomes: Vec<Outcome> = (0..40)
            .map(|i| Outcome::Error(if i % 2 == 0 { 1.0 } else { 3.0 }))
            .collect();
        outcomes.extend([Outcome::Unbounded; 5]);
        outcomes.extend([Outcome::Infeasible; 3]);
        outcomes.push(Outcome::Failed);
        outcomes.push(Outcome::Error(10.0));
        let s = summarise(&outcomes, 3.0);
        let expected = 4.0 / (2.0 * 5f64.sqrt() * 40f64.sqrt());
        assert!((s.rms_stderr_m.unwrap() - expected).abs() < 1e-12);
        assert!((s.rms_m.unwrap() - 5f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.draws, 50);
        let u = s.unobservable;
        assert!((u.unbounded - 0.1).abs() < 1e-12 && (u.infeasible - 0.06).abs() < 1e-12);
        assert!((u.failed - 0.02).abs() < 1e-12 && (u.above_cap - 0.02).abs() < 1e-12);
        assert!((s.infeasible_fraction - 0.06).abs() < 1e-12);
        let sum = u.unbounded + u.infeasible + u.failed + u.above_cap + u.under_three_vehicles;
        assert!((s.unobservable_fraction - sum).abs() < 1e-12);
    }

    #[test]
    fn adaptive_k_stops_at_the_target_and_is_deterministic_across_threads() {
        let p = [1.0 / HEADING_BINS as f64; HEADING_BINS];
        for estimator in Estimator::ALL {
            let params = PredictParams {
                k: 2000,
                seed: 5,
                estimator,
                target_rel_stderr: 0.05,
                ..Default::default()
            };
            let one = draw_errors(&p, 40, &params, 1, &CancelToken::never()).unwrap();
            let two = draw_errors(&p, 40, &params, 2, &CancelToken::never()).unwrap();
            assert_eq!(one, two, "{estimator:?}");
            assert!(
                one.draws < 2000 && one.draws as usize % BATCH_DRAWS == 0,
                "{one:?}"
            );
            assert!(one.rms_stderr_m.unwrap() <= 0.05 * one.rms_m.unwrap());
            // One batch fewer would not have met the target (or not had enough draws).
            let fewer = PredictParams {
                k: one.draws - BATCH_DRAWS as u32,
                target_rel_stderr: 0.0,
                ..params
            };
            let before = draw_errors(&p, 40, &fewer, 1, &CancelToken::never()).unwrap();
            assert!(
                (before.observable_draws as usize) < min_observable_for_stop(params.k)
                    || before.rms_stderr_m.unwrap() > 0.05 * before.rms_m.unwrap()
            );
        }
    }
}
