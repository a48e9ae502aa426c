//! Accuracy prediction from a traffic distribution (paper section 6, eq. 24 with exact
//! geometry).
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
//! 4. **Error of one draw.** With N normals drawn, `e_k² = E_X[e²] = |c(Ω₀)|² + σ² Σ|J_i|²`
//!    (eq. 24 evaluated exactly by [`crate::estimator::linearized_error`]), half-width `w`
//!    (paper: w = 2 m) and `σ² = sigma2_m2` (paper: 0.5 m²).
//! 5. **Heavy tails.** Nearly unbounded polygons give huge `e_k`; a draw is *unobservable*
//!    when N < 3, when Ω₀ is unbounded or empty, or when `e_k > cap_m` (default 3 m, the
//!    paper's map clip). `rms_m = sqrt(mean e_k²)` over observable draws only, which is stable
//!    across seeds (tested); `unobservable_fraction` reports what was dropped. `std_m`,
//!    `p50_m` and `p95_m` are the standard deviation and quantiles (nearest rank) of `e_k`
//!    over observable draws.
//!
//! Draw `k` uses its own generator `ChaCha8Rng::seed_from_u64(mix(seed, k))`, so the result
//! does not depend on how draws are split over threads.

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::distribution::{TimeBin, TrafficDistribution, HEADING_BINS};
use super::TrafficError;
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PredictParams {
    /// Radio range, metres.
    pub radius_m: f64,
    /// Non-common error variance σ², m².
    pub sigma2_m2: f64,
    /// Lane half-width w, metres.
    pub half_width_m: f64,
    /// Share of all vehicles that the distribution's fleet represents.
    pub penetration: f64,
    /// Number of draws K.
    pub k: u32,
    /// A draw with e_k above this, metres, counts as unobservable.
    pub cap_m: f64,
    pub seed: u64,
    #[serde(skip)]
    #[schema(ignore)]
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
    pub fn validate(&self, limits: &PredictLimits) -> Result<(), TrafficError> {
        let bad = |name: &'static str, message: String| {
            Err(TrafficError::InvalidParameter { name, message })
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
        if self.k == 0 {
            return bad("k", "must be at least 1".into());
        }
        if u64::from(self.k) > limits.max_k {
            return Err(TrafficError::KTooLarge {
                k: u64::from(self.k),
                limit: limits.max_k,
            });
        }
        Ok(())
    }
}

/// Statistics over K draws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DrawStats {
    /// `sqrt(mean e_k²)` over observable draws; `None` when none is observable.
    pub rms_m: Option<f64>,
    pub std_m: Option<f64>,
    pub p50_m: Option<f64>,
    pub p95_m: Option<f64>,
    pub unobservable_fraction: f64,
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

/// SplitMix64 finaliser: decorrelates (seed, index) pairs.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of draw `k`.
pub fn draw_seed(seed: u64, k: u64) -> u64 {
    mix(mix(seed) ^ k)
}

/// `e_k` of one draw: `Some(sqrt(E_X[e²]))`, or `None` when Ω₀ is unbounded or empty.
fn one_draw(
    cdf: &[f64; HEADING_BINS],
    n: usize,
    params: &PredictParams,
    seed: u64,
    normals: &mut Vec<Vector2<f64>>,
) -> Option<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    normals.clear();
    let bin_width = 360.0 / HEADING_BINS as f64;
    for _ in 0..n {
        let u: f64 = rng.random();
        let bin = cdf.partition_point(|&c| c <= u).min(HEADING_BINS - 1);
        let within = match params.within_bin {
            WithinBin::Uniform => rng.random::<f64>(),
            WithinBin::Centre => 0.5,
        };
        let heading = (bin as f64 + within) * bin_width;
        let normal_bearing = (heading + 90.0).to_radians();
        normals.push(Vector2::new(normal_bearing.sin(), normal_bearing.cos()));
    }
    crate::estimator::linearized_error(normals, params.half_width_m, params.sigma2_m2.sqrt(), false)
        .map(|e| e.mean_square_m2().sqrt())
        .filter(|e| e.is_finite())
}

/// Evaluates K draws of N road angles from `heading_pmf`, on up to `threads` threads.
/// `cancel` is checked before every draw; once it is cancelled the draws stop and the result
/// is `Err(Cancelled)`.
pub fn draw_errors(
    heading_pmf: &[f64; HEADING_BINS],
    n: usize,
    params: &PredictParams,
    threads: usize,
    cancel: &CancelToken,
) -> Result<DrawStats, Cancelled> {
    let k = params.k as usize;
    if n < 3 {
        return Ok(DrawStats {
            rms_m: None,
            std_m: None,
            p50_m: None,
            p95_m: None,
            unobservable_fraction: 1.0,
            observable_draws: 0,
        });
    }
    let mut cdf = [0.0; HEADING_BINS];
    let mut acc = 0.0;
    for (c, p) in cdf.iter_mut().zip(heading_pmf) {
        acc += p;
        *c = acc;
    }
    cdf.iter_mut().for_each(|c| *c /= acc);
    cdf[HEADING_BINS - 1] = 1.0;
    let threads = threads
        .clamp(1, k.max(1))
        .min(if n * k > 20_000 { threads } else { 1 });
    let mut errors: Vec<Option<f64>> = vec![None; k];
    // Draws `first..` of `slice`, stopping at the first cancelled check.
    let run = |first: usize, slice: &mut [Option<f64>]| {
        let mut normals = Vec::with_capacity(n);
        for (j, e) in slice.iter_mut().enumerate() {
            if cancel.is_cancelled() {
                return;
            }
            let seed = draw_seed(params.seed, (first + j) as u64);
            *e = one_draw(&cdf, n, params, seed, &mut normals);
        }
    };
    if threads <= 1 {
        run(0, &mut errors);
    } else {
        let chunk = k.div_ceil(threads);
        std::thread::scope(|scope| {
            for (c, slice) in errors.chunks_mut(chunk).enumerate() {
                let run = &run;
                scope.spawn(move || run(c * chunk, slice));
            }
        });
    }
    cancel.check()?;
    Ok(summarise(&errors, params.cap_m))
}

/// Statistics of per-draw errors; `None` or above `cap_m` is unobservable.
pub fn summarise(errors: &[Option<f64>], cap_m: f64) -> DrawStats {
    let mut observable: Vec<f64> = errors
        .iter()
        .filter_map(|e| *e)
        .filter(|e| *e <= cap_m)
        .collect();
    let total = errors.len().max(1) as f64;
    let unobservable_fraction = 1.0 - observable.len() as f64 / total;
    if observable.is_empty() {
        return DrawStats {
            rms_m: None,
            std_m: None,
            p50_m: None,
            p95_m: None,
            unobservable_fraction,
            observable_draws: 0,
        };
    }
    observable.sort_by(f64::total_cmp);
    let m = observable.len() as f64;
    let mean_sq = observable.iter().map(|e| e * e).sum::<f64>() / m;
    let mean = observable.iter().sum::<f64>() / m;
    let var = observable.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / m;
    let rank = |q: f64| observable[((q * m).ceil() as usize).clamp(1, observable.len()) - 1];
    DrawStats {
        rms_m: Some(mean_sq.sqrt()),
        std_m: Some(var.sqrt()),
        p50_m: Some(rank(0.5)),
        p95_m: Some(rank(0.95)),
        unobservable_fraction,
        observable_draws: observable.len() as u32,
    }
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
        let errors: Vec<Option<f64>> = (1..=20).map(|i| Some(f64::from(i) * 0.1)).collect();
        let s = summarise(&errors, 1.5);
        assert_eq!(s.observable_draws, 15);
        assert!((s.unobservable_fraction - 0.25).abs() < 1e-12);
        assert!((s.p50_m.unwrap() - 0.8).abs() < 1e-12);
        assert!((s.p95_m.unwrap() - 1.5).abs() < 1e-12);
    }
}
