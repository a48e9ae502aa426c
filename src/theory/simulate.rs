//! Seeded simulation of the CMM error through the real estimator, with heavy-tail summaries.
//!
//! For draw `k` (seed `sample_seed(seed, k, 0)`), the road normals are drawn from the model and
//! each vehicle gets an independent composite non-common error `X̃_i ~ N(0, σ²)` along its
//! normal; the common error is 0 without loss of generality, so the CMM error is
//! `e = −x̂^C` (paper eq. 8). Per draw:
//!
//! - **linearised**: paper eq. 24 with exact geometry, `|e₀|² + σ² Σ|J_i|²`, from
//!   [`crate::estimator::linearized_error`] (noise-free polygon Ω₀, no noise drawn). Defined
//!   when Ω₀ is bounded.
//! - **exact**: `|x̂^C|²` from [`crate::estimator::estimate_centroid`] on vehicles with
//!   `fix = X̃_i n_i`, `lane_point = 0`, one-sided lanes of half-width w. Defined when Ω is
//!   bounded and non-empty ("observable").
//! - optionally the paper's MC-integration centroid ([`super::mc_integration`]) on the same
//!   vehicles, with its own stream `sample_seed(seed, k, 1)`.
//!
//! **How each mean is formed**: the plain arithmetic mean over the draws where the quantity is
//! defined, with no cap and no trimming; `stderr` = sample standard deviation / √count. Draws
//! where it is undefined are counted in the unobservable fractions instead. For random road
//! angles the population mean of e² over observable draws is infinite at every finite N
//! (the largest normal gap α has a positive density at α = π and e₀² grows like (π − α)⁻²),
//! so the sample mean and its stderr are dominated by rare draws at small N: read them next to
//! the median and p95, which are finite and stable.

use nalgebra::Vector2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::exact::{corrected_noise_term, orthogonal_counts, orthogonal_expected_square_error};
use super::mc_integration::mc_centroid;
use super::{paper, sample_seed, RoadModel, TheoryError};
use crate::cancel::{CancelToken, Cancelled};
use crate::estimator::weighted::{estimate_weighted_with, WeightedParams};
use crate::estimator::{
    estimate_centroid, linearized_error, Status, Vehicle, VehicleLimits, VehicleReport,
};

/// Default largest number of samples per request.
pub const DEFAULT_MAX_SAMPLES: usize = 100_000;
/// Default largest number of vehicles per draw.
pub const DEFAULT_MAX_N: usize = 10_000;
/// Default largest `samples × n` per request (bounds the compute time, ~1 s per 10⁷ at -O).
pub const DEFAULT_MAX_VEHICLE_DRAWS: usize = 20_000_000;
/// Largest accepted σ and w, metres.
pub const MAX_LENGTH_M: f64 = 1e4;

/// Caps on one computation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimulationLimits {
    pub max_samples: usize,
    pub max_n: usize,
    pub max_vehicle_draws: usize,
}

impl Default for SimulationLimits {
    fn default() -> Self {
        Self {
            max_samples: DEFAULT_MAX_SAMPLES,
            max_n: DEFAULT_MAX_N,
            max_vehicle_draws: DEFAULT_MAX_VEHICLE_DRAWS,
        }
    }
}

/// One expected-error computation.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpectedErrorRequest {
    pub roads: RoadModel,
    /// Vehicles per draw (for `Angles`, the number of angles).
    pub n: usize,
    /// Standard deviation of each composite non-common error along its normal, metres.
    pub sigma: f64,
    /// Lane half-width w, metres.
    pub half_width: f64,
    pub samples: usize,
    pub seed: u64,
}

impl ExpectedErrorRequest {
    /// Checks the request against `limits`, with stable error codes.
    pub fn validate(&self, limits: &SimulationLimits) -> Result<(), TheoryError> {
        self.roads.validate()?;
        if let RoadModel::Angles { normals_rad } = &self.roads {
            if normals_rad.len() != self.n {
                return Err(TheoryError::InvalidN {
                    value: self.n,
                    min: normals_rad.len(),
                    max: normals_rad.len(),
                });
            }
        }
        let min_n = if matches!(self.roads, RoadModel::Orthogonal) {
            4
        } else {
            1
        };
        if self.n < min_n || self.n > limits.max_n {
            return Err(TheoryError::InvalidN {
                value: self.n,
                min: min_n,
                max: limits.max_n,
            });
        }
        let max_samples = limits
            .max_samples
            .min(limits.max_vehicle_draws / self.n.max(1))
            .max(1);
        if self.samples == 0 || self.samples > max_samples {
            return Err(TheoryError::TooManySamples {
                value: self.samples,
                max: max_samples,
            });
        }
        if !(self.sigma.is_finite() && (0.0..=MAX_LENGTH_M).contains(&self.sigma)) {
            return Err(TheoryError::InvalidSigma {
                value: self.sigma,
                max: MAX_LENGTH_M,
            });
        }
        if !(self.half_width.is_finite()
            && self.half_width > 0.0
            && self.half_width <= MAX_LENGTH_M)
        {
            return Err(TheoryError::InvalidHalfWidth {
                value: self.half_width,
                max: MAX_LENGTH_M,
            });
        }
        Ok(())
    }
}

/// Distribution summary of one per-draw quantity over the draws where it is defined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Arithmetic mean, uncapped; `None` when no draw is defined.
    pub mean: Option<f64>,
    /// Sample standard deviation / √count (0 for one draw).
    pub stderr: Option<f64>,
    pub median: Option<f64>,
    /// 95th percentile (linear interpolation between order statistics).
    pub p95: Option<f64>,
    /// Number of draws where the quantity is defined.
    pub count: usize,
}

/// Linear-interpolation quantile (type 7) of sorted data.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    Some(sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo]))
}

impl Summary {
    /// Summarises the defined values (in draw order, so the result is deterministic).
    pub fn of(values: impl Iterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.collect();
        let count = v.len();
        if count == 0 {
            return Self {
                mean: None,
                stderr: None,
                median: None,
                p95: None,
                count,
            };
        }
        let mean = v.iter().sum::<f64>() / count as f64;
        let var = if count > 1 {
            v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (count - 1) as f64
        } else {
            0.0
        };
        v.sort_by(f64::total_cmp);
        Self {
            mean: Some(mean),
            stderr: Some((var / count as f64).sqrt()),
            median: quantile_sorted(&v, 0.5),
            p95: quantile_sorted(&v, 0.95),
            count,
        }
    }
}

/// Per-draw results.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Draw {
    /// Eq. 24 with exact geometry, m² (`None`: Ω₀ unbounded).
    pub linearized_m2: Option<f64>,
    /// Its bias part `|e₀|²`, m².
    pub linearized_bias_m2: Option<f64>,
    /// Exact `|e|²` of the nonlinear centroid rule, m² (`None`: Ω unbounded or empty).
    pub exact_m2: Option<f64>,
    /// Exact CMM error vector, metres.
    pub exact_error: Option<Vector2<f64>>,
    /// `|e|²` by the paper's MC integration, m² (when requested and some point was accepted).
    pub mc_m2: Option<f64>,
    /// `|ê_MC − e_exact|²`, m²: the MC-integration error on this draw.
    pub mc_error_m2: Option<f64>,
    /// `|τ̂_W|²` of the weighted posterior mean (`POST /cmm/estimate` defaults: prior
    /// N(0, (10 m)² I), ε = 0.01) on the same vehicles, m² (when requested; the true common
    /// error is 0).
    pub weighted_m2: Option<f64>,
}

/// Most `samples × n` of a request that also runs the weighted posterior. One weighted draw
/// costs up to its adaptive cubature's whole budget, 49 × 20 000 posterior evaluations of N
/// vehicles: measured 3.8 s per draw at N = 8 606, σ = 10 m, and over 15 s at N = 10 000,
/// σ = 0.05 m (release build, loaded machine), against 25 ms at N = 2 000, σ = 1 m. The limit
/// keeps the worst case of an admitted request inside the request timeout.
pub const MAX_WEIGHTED_VEHICLE_DRAWS: usize = 2_000;

/// Options for the MC-integration baseline: points per draw and box half-width in units of w.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McOptions {
    pub points: usize,
    pub box_half_width_in_w: f64,
}

/// Builds the vehicles of one draw: `fix = X̃_i n_i`, `lane_point = 0` (common error 0), on
/// unit normals. `None` only for values [`ExpectedErrorRequest::validate`] refuses (or a
/// normal that is not unit).
pub fn draw_vehicles(
    normals: &[Vector2<f64>],
    sigma: f64,
    half_width: f64,
    rng: &mut ChaCha8Rng,
) -> Option<Vec<Vehicle>> {
    let report = VehicleReport {
        fix: [0.0, 0.0],
        lane_point: [0.0, 0.0],
        normal: [1.0, 0.0],
        half_width,
        sigma,
        two_sided: false,
    };
    let lane = Vehicle::from_report(0, &report, &VehicleLimits::default()).ok()?;
    let mut vehicles = Vec::with_capacity(normals.len());
    for n in normals {
        let noise: f64 = StandardNormal.sample(rng);
        vehicles.push(lane.with_normal(*n)?.with_fix(n * (sigma * noise))?);
    }
    Some(vehicles)
}

/// Simulates draw `index` of a (validated) request.
pub fn simulate_draw(request: &ExpectedErrorRequest, index: u64, mc: Option<McOptions>) -> Draw {
    simulate_draw_with(request, index, mc, false, &CancelToken::never())
}

/// [`simulate_draw`], also running the weighted posterior on the draw's vehicles when
/// `weighted` (the same vehicles and noise: the extra estimator does not change the others).
/// `cancel` reaches the weighted posterior's integration.
pub fn simulate_draw_with(
    request: &ExpectedErrorRequest,
    index: u64,
    mc: Option<McOptions>,
    weighted: bool,
    cancel: &CancelToken,
) -> Draw {
    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed(request.seed, index, 0));
    let normals = request.roads.draw_normals(request.n, &mut rng);
    let linear = linearized_error(&normals, request.half_width, request.sigma, false);
    // MAX_LENGTH_M bounds σ and w as VehicleLimits does, and the road models' normals are
    // (sin a, cos a) or axis vectors.
    let vehicles = draw_vehicles(&normals, request.sigma, request.half_width, &mut rng)
        .expect("a validated request gives valid vehicles");
    let estimate = estimate_centroid(&vehicles);
    let exact_error = match estimate.status {
        Status::Ok => estimate.common_error.map(|c| -c),
        Status::Unbounded | Status::Infeasible => None,
    };
    let mut draw = Draw {
        linearized_m2: linear.map(|l| l.mean_square_m2()),
        linearized_bias_m2: linear.map(|l| l.bias.norm_squared()),
        exact_m2: exact_error.map(|e| e.norm_squared()),
        exact_error,
        ..Draw::default()
    };
    if let Some(options) = mc {
        let mut mc_rng = ChaCha8Rng::seed_from_u64(sample_seed(request.seed, index, 1));
        let box_half_width = options.box_half_width_in_w * request.half_width;
        if let Some(c) = mc_centroid(&vehicles, box_half_width, options.points, &mut mc_rng) {
            draw.mc_m2 = Some(c.norm_squared());
            draw.mc_error_m2 = exact_error.map(|e| (-c - e).norm_squared());
        }
    }
    if weighted {
        draw.weighted_m2 = estimate_weighted_with(&vehicles, &WeightedParams::default(), cancel)
            .ok()
            .map(|w| w.common_error.norm_squared())
            .filter(|e| e.is_finite());
    }
    draw
}

/// Simulates all draws of a (validated) request on `threads` threads. The result is in draw
/// order and does not depend on `threads`.
pub fn simulate_draws(
    request: &ExpectedErrorRequest,
    mc: Option<McOptions>,
    threads: usize,
) -> Vec<Draw> {
    match simulate_draws_with(request, mc, threads, &CancelToken::never()) {
        Ok(draws) => draws,
        Err(Cancelled) => unreachable!("a token that is never cancelled"),
    }
}

/// [`simulate_draws`], checking `cancel` before every draw: once it is cancelled the draws
/// stop and the result is `Err(Cancelled)`.
pub fn simulate_draws_with(
    request: &ExpectedErrorRequest,
    mc: Option<McOptions>,
    threads: usize,
    cancel: &CancelToken,
) -> Result<Vec<Draw>, Cancelled> {
    simulate_draws_full(request, mc, false, threads, cancel)
}

/// [`simulate_draws_with`], also running the weighted posterior when `weighted`.
pub fn simulate_draws_full(
    request: &ExpectedErrorRequest,
    mc: Option<McOptions>,
    weighted: bool,
    threads: usize,
    cancel: &CancelToken,
) -> Result<Vec<Draw>, Cancelled> {
    let samples = request.samples;
    let threads = threads.clamp(1, samples.max(1));
    let chunk = samples.div_ceil(threads);
    let draws: Vec<Draw> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let range = (t * chunk)..((t + 1) * chunk).min(samples);
                scope.spawn(move || {
                    range
                        .map_while(|k| {
                            (!cancel.is_cancelled()).then(|| {
                                simulate_draw_with(request, k as u64, mc, weighted, cancel)
                            })
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    cancel.check()?;
    Ok(draws)
}

/// Threads to use by default: the machine's available parallelism.
pub fn default_threads() -> usize {
    crate::parallelism::available()
}

/// The paper's asymptotic mean square error (m²) for a model, where it has one:
/// orthogonal → eq. 17 (needs ≥ 2 vehicles per direction); uniform → eqs. 25 + 26;
/// von Mises → the theorem eq. 34–35 as printed for `e₀²` plus eq. 26 for the noise (the
/// paper's only noise formula); explicit angles → `None`.
pub fn paper_asymptotic_m2(
    roads: &RoadModel,
    n: usize,
    sigma: f64,
    half_width: f64,
) -> Option<f64> {
    match roads {
        RoadModel::Orthogonal => paper::eq17_orthogonal_leading(sigma, orthogonal_counts(n)),
        RoadModel::Uniform => Some(paper::eq25_26_uniform_total(half_width, sigma, n)),
        RoadModel::VonMises { .. } => {
            let f = roads.functionals()?;
            Some(
                paper::eq34_35_theorem(half_width, n, f.integral_inv_p2)
                    + paper::eq26_uniform_noise(sigma, n),
            )
        }
        RoadModel::Angles { .. } => None,
    }
}

/// The result of [`expected_error`].
#[derive(Debug, Clone, PartialEq)]
pub struct ExpectedError {
    /// See [`paper_asymptotic_m2`].
    pub paper_asymptotic_m2: Option<f64>,
    /// Corrected leading order of the linearised error for random angles,
    /// [`corrected_noise_term`]; `None` for fixed normals.
    pub corrected_asymptotic_m2: Option<f64>,
    /// Orthogonal roads only: exact `E[e²]` of eq. 12 by quadrature, no sampling.
    pub quadrature_m2: Option<f64>,
    pub linearized_m2: Summary,
    /// The bias part `|e₀|²` of `linearized_m2`.
    pub linearized_bias_m2: Summary,
    pub exact_m2: Summary,
    /// The weighted posterior's `|τ̂_W − τ|²` on the same draws (when requested).
    pub weighted_m2: Option<Summary>,
    /// Fraction of draws where Ω is unbounded or empty (no exact estimate).
    pub unobservable_fraction: f64,
    /// Fraction of draws where the noise-free Ω₀ is unbounded (no linearised value).
    pub linearized_unbounded_fraction: f64,
    pub samples: usize,
}

/// Summarises simulated draws.
pub fn summarise(request: &ExpectedErrorRequest, draws: &[Draw]) -> ExpectedError {
    let total = draws.len().max(1) as f64;
    let exact_m2 = Summary::of(draws.iter().filter_map(|d| d.exact_m2));
    let linearized_m2 = Summary::of(draws.iter().filter_map(|d| d.linearized_m2));
    ExpectedError {
        paper_asymptotic_m2: paper_asymptotic_m2(
            &request.roads,
            request.n,
            request.sigma,
            request.half_width,
        ),
        corrected_asymptotic_m2: request
            .roads
            .functionals()
            .map(|f| corrected_noise_term(request.sigma, request.n, f.integral_inv_p)),
        quadrature_m2: matches!(request.roads, RoadModel::Orthogonal)
            .then(|| orthogonal_expected_square_error(request.sigma, orthogonal_counts(request.n))),
        unobservable_fraction: (draws.len() - exact_m2.count) as f64 / total,
        linearized_unbounded_fraction: (draws.len() - linearized_m2.count) as f64 / total,
        linearized_bias_m2: Summary::of(draws.iter().filter_map(|d| d.linearized_bias_m2)),
        linearized_m2,
        exact_m2,
        weighted_m2: draws
            .iter()
            .any(|d| d.weighted_m2.is_some())
            .then(|| Summary::of(draws.iter().filter_map(|d| d.weighted_m2))),
        samples: draws.len(),
    }
}

/// Validates and computes the expected CMM error of a request on `threads` threads.
pub fn expected_error(
    request: &ExpectedErrorRequest,
    limits: &SimulationLimits,
    threads: usize,
) -> Result<ExpectedError, TheoryError> {
    expected_error_with(request, limits, threads, &CancelToken::never())
}

/// [`expected_error`], checking `cancel` between draws ([`TheoryError::Cancelled`]).
pub fn expected_error_with(
    request: &ExpectedErrorRequest,
    limits: &SimulationLimits,
    threads: usize,
    cancel: &CancelToken,
) -> Result<ExpectedError, TheoryError> {
    expected_error_full(request, false, limits, threads, cancel)
}

/// [`expected_error_with`], also running the weighted posterior on every draw when
/// `weighted` (then `samples × n` at most [`MAX_WEIGHTED_VEHICLE_DRAWS`]).
pub fn expected_error_full(
    request: &ExpectedErrorRequest,
    weighted: bool,
    limits: &SimulationLimits,
    threads: usize,
    cancel: &CancelToken,
) -> Result<ExpectedError, TheoryError> {
    request.validate(limits)?;
    let max_weighted = (MAX_WEIGHTED_VEHICLE_DRAWS / request.n.max(1)).max(1);
    if weighted && request.samples > max_weighted {
        return Err(TheoryError::TooManySamples {
            value: request.samples,
            max: max_weighted,
        });
    }
    let draws = simulate_draws_full(request, None, weighted, threads, cancel)?;
    Ok(summarise(request, &draws))
}
