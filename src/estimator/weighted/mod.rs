//! The weighted CMM posterior (`method: "weighted"`, issue 4): an exact, robust version of the
//! "weighted road map" idea the paper uses for large non-common error (section 4.2).
//!
//! # Model
//! Common error `τ` (metres east/north) with prior `N(μ₀, s₀² I)`. Vehicle *i* has
//! `d_i(τ) = (x_i − τ − p_i)·n_i` and its true position lies inside its lane, so with a
//! Gaussian non-common error of standard deviation `σ_i` along `n_i` its likelihood is
//!
//! - one-sided lane: `L_i(τ) = Φ((w_i − d_i)/σ_i)`,
//! - two-sided lane: `L_i(τ) = Φ((w_i − d_i)/σ_i) − Φ((−w_i − d_i)/σ_i)`,
//!
//! the paper's constraint (eq. 4) smoothed by the noise. An outlier probability `ε_i` mixes in
//! a broad component: `M_i(τ) = (1 − ε_i) L_i(τ) + ε_i c_i` with the constant
//! `c_i = min(1, 2 w_i / B)`, `B =` [`BROAD_CORRIDOR_M`]: the probability that a vehicle whose
//! lane is unknown, uniformly placed in a `B`-wide corridor, lies inside a lane of width
//! `2 w_i`. With `ε = 0` each `L_i` is log-concave in `τ` (a Gaussian CDF or the Gaussian
//! measure of an interval of an affine function), so the posterior
//! `p(τ) ∝ N(τ; μ₀, s₀²I) Π M_i(τ)` is log-concave with a unique mode. With `ε > 0`, `M_i` is
//! bounded below by `ε_i c_i`, so one vehicle can change `log p` by at most
//! `log((1 − ε_i + ε_i c_i)/(ε_i c_i))` anywhere: its influence is bounded.
//!
//! Every `σ_i` below [`SIGMA_FLOOR_M`] = 1 cm (in particular `σ_i = 0`, a hard constraint) is
//! raised to it, so the integrand stays smooth enough to integrate adaptively. The mean moves
//! by O(σ²) under this smoothing (measured 0.16 m⁻¹ × σ² on a 4 m pentagon, i.e. 2e-5 m at 1 cm;
//! `tests/weighted_limit.rs`).
//!
//! # Numerics and error bound
//! 1. The mode is found by damped Newton with Armijo backtracking on `−log p`, started at the
//!    centroid of Ω if bounded, else at the prior mean. For `ε > 0` it starts from the centroid
//!    if bounded, else from the `ε = 0` mode, and, if some vehicle is there more likely an
//!    outlier than not (a conflict that can make the posterior multimodal), also from the prior
//!    mean, the centroid and, for the 32 likeliest outliers, the point nearest the prior mean on
//!    each one's lane centre (with steps capped at `w_i/4`, to climb the local mode there). The
//!    best is kept; the other local modes within the integration level join the integration
//!    box. Gradient and Hessian are analytic, with a stable `log Φ`
//!    ([`log_ndtr`]: erfc for `x ≥ −5`, the Laplace continued fraction of the Mills ratio
//!    below, so no underflow for any finite `x`).
//! 2. In the Laplace-whitened frame `τ = τ̂ + L z` (`L Lᵀ = H⁻¹`, `H = −∇² log p(τ̂)`) the
//!    moments `∫ (1, z, z zᵀ) p` are computed by tensor Gauss–Hermite rules of orders
//!    4, 6, 10, 14, 20. The first pair of consecutive orders whose means differ by less than
//!    [`MEAN_TOLERANCE_M`] (0.05 mm) and whose covariances and masses differ by less than
//!    [`RELATIVE_TOLERANCE`] (0.1 %, Frobenius) is accepted; the higher order is returned.
//!    A rule whose nodes all lie on the flat side of a constraint that departs from 1 within
//!    6 whitened units of the mode is blind to it and is never accepted (two blind rules
//!    agree with each other: a lane 3.9 prior σ away once left the mean 1.9 mm off).
//! 3. If no pair agrees (sharp constraints, truncated or multimodal posteriors), or if with
//!    `ε > 0` some vehicle is more likely an outlier than not at the mode (a conflict, which
//!    can leave distant light modes that a rule centred on the main mode cannot see), the
//!    fallback finds a box holding the posterior (the `log p ≥ log p(τ̂) − 36` level set found along 16
//!    rays, widened by 25 %, then pushed out until no point of 65 per box edge is above that
//!    level, which for a convex level set means it lies inside; cells holding a local mode are
//!    first split down to that mode's narrowest scale) and integrates adaptively with
//!    tensor Gauss–Kronrod (3, 7) cells (49 points). The cell with the largest moment difference
//!    `|K⊗K − G⊗K| + |K⊗K − K⊗G|` is split, across the axis that carries the error (so cells
//!    along a sharp constraint become strips; the frame's axes are the Hessian's eigenvectors,
//!    which at a mode pressed against a constraint run along it), until the summed differences
//!    are below `1e-6 ×` mass (box-normalised units) or [`MAX_ADAPTIVE_CELLS`] cells are used.
//!    A sharp constraint (σ_i ≪ cell) that clips a cell only outside the box of its nodes (the
//!    outer 4 % band of each side, an edge or corner clip) is invisible to both rules; such a
//!    cell gets an error bound of `0.3 × area × max(f at the clipped corner, f at the nodes)`
//!    so it is split. Without it the cell grid's orientation decided whether a constraint was
//!    seen: two rotated copies of one scene were 5 mm apart while each claimed 0.08 mm.
//!
//! These tolerances are [`Tolerances::ESTIMATE`]; the realised draws of `/accuracy`, which need
//! the mean only, use the looser [`Tolerances::PREDICTION`] (1 mm, 1 %, 1e-4 of the mass).
//!
//! The returned [`WeightedDiagnostics`] give the rule used and its a-posteriori error estimate
//! (difference between the two accepted rules, or the summed Kronrod–Gauss difference). The
//! estimate is conservative: against brute-force fine-grid integration (`tests/
//! weighted_accuracy.rs`: few/many vehicles, one- and two-sided, sharp, infeasible, outliers)
//! the mean is within 6e-7 m and the covariance within 1.2e-5 (relative) where 1 mm and 1 %
//! are required. Known limit: with `ε > 0`, light modes far from the main one (a posterior
//! weight ~1e-5 tens of metres away) can be under-resolved or missed if no start and no ray
//! finds them; in an adversarial property-test case two rotated copies of one scene agreed
//! to 0.6 mm only.

mod adaptive;
mod expansion;
mod gaussian;
mod posterior;
mod quadrature;
mod table;
mod taylor;
mod validate;

use nalgebra::{Matrix2, SymmetricEigen, Vector2};

use crate::cancel::CancelToken;
use adaptive::{adaptive, outlier_expectation_cells};
use expansion::estimate_by_expansion;
pub use expansion::{LOWEST_EXPANDED_U, MIN_EXPANDED_GAP, SMOOTH_SPAN};
pub use gaussian::{log_ndtr, log_ndtr_interval};
use posterior::{newton, newton_mode, Posterior};
use quadrature::{gauss_hermite, hermite_blind, relative_difference, Frame, Summary};
use validate::validate;
pub use validate::{
    MAX_COORDINATE_M, MAX_LENGTH_M, MAX_PRIOR_STD_M, MIN_HALF_WIDTH_M, MIN_PRIOR_STD_M,
};

use super::{centroid_of_omega, EstimatorError, Status, Vehicle};

/// Width `B` of the corridor of the broad (outlier) component, metres: `c_i = min(1, 2w_i/B)`.
pub const BROAD_CORRIDOR_M: f64 = 40.0;
/// Noise floor: smaller σ_i (including 0) are raised to it, metres.
pub const SIGMA_FLOOR_M: f64 = 1e-2;
/// Accepted difference between the means of two quadrature rules, metres.
pub const MEAN_TOLERANCE_M: f64 = 5e-5;
/// Accepted relative difference of covariance (Frobenius) and mass between two rules.
pub const RELATIVE_TOLERANCE: f64 = 1e-3;
/// Cell budget of the adaptive fallback (each cell costs 49 posterior evaluations).
pub const MAX_ADAPTIVE_CELLS: usize = 20_000;
/// Iteration budget of the adaptive refinement loop (each iteration splits one cell or retires
/// it, so [`MAX_ADAPTIVE_CELLS`] is reached first unless cells are retired).
pub const MAX_ADAPTIVE_ITERATIONS: usize = 2 * MAX_ADAPTIVE_CELLS;
/// Gauss–Hermite orders tried, in order.
pub(super) const HERMITE_ORDERS: [usize; 5] = [4, 6, 10, 14, 20];
/// Level (nats below the mode) that bounds the integration box of the adaptive fallback.
pub(super) const LEVEL_SET_DROP: f64 = 36.0;
/// Adaptive fallback: stop when the summed Kronrod–Gauss differences are below this × mass.
pub const ADAPTIVE_RELATIVE_TOLERANCE: f64 = 1e-6;

/// Accuracy targets of the quadrature: when two rules count as agreeing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Accepted difference between the means of two Gauss–Hermite (or expansion) rules, metres.
    pub mean_m: f64,
    /// Accepted relative difference of covariance (Frobenius) and mass between two rules.
    pub relative: f64,
    /// The adaptive fallback stops when its summed Kronrod–Gauss differences are below this
    /// fraction of the mass (box-normalised units, so the mean's error estimate is about this
    /// times the box's half-size).
    pub adaptive_relative: f64,
}

impl Tolerances {
    /// Those of `POST /cmm/estimate` ([`MEAN_TOLERANCE_M`], [`RELATIVE_TOLERANCE`],
    /// [`ADAPTIVE_RELATIVE_TOLERANCE`]).
    pub const ESTIMATE: Tolerances = Tolerances {
        mean_m: MEAN_TOLERANCE_M,
        relative: RELATIVE_TOLERANCE,
        adaptive_relative: ADAPTIVE_RELATIVE_TOLERANCE,
    };
    /// Those of the realised draws of `/accuracy` (`traffic::realised`): 1 mm between the
    /// means of two rules, 1 % in covariance and mass, and an adaptive stop at 1e-4 of the
    /// mass. A draw needs the mean only, and only to far below the statistical error of the
    /// prediction it feeds (`rms_stderr_m`, about 9 % of the RMS after 64 draws: centimetres
    /// at the least). Measured on 64 seeded draws each at N = 3 to 300 (σ² = 0.5 m², w = 2 m,
    /// ε = 0.01; README "Speed of a prediction"): the means move by at most 4.5 mm (N = 8)
    /// from those of [`Tolerances::ESTIMATE`], with 3× (N = 3) to 9× (N = 50) fewer posterior
    /// evaluations; `tests/weighted_accuracy.rs` checks such draws against brute force to 1 cm.
    pub const PREDICTION: Tolerances = Tolerances {
        mean_m: 1e-3,
        relative: 1e-2,
        adaptive_relative: 1e-4,
    };
}

/// Gaussian prior N(mean, std_m² I) on the common error, metres east/north.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub mean: Vector2<f64>,
    pub std_m: f64,
}

/// Parameters of the weighted posterior. `Default` gives the documented defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedParams {
    pub prior: Prior,
    /// Request-wide outlier probability ε in [0, 1).
    pub outlier_probability: f64,
    /// Per-vehicle overrides of ε, in vehicle order (`None` = request-wide value). May be empty.
    pub vehicle_outlier_probability: Vec<Option<f64>>,
}

impl Default for WeightedParams {
    /// Prior N(0, (10 m)² I) (a loose bound on the common GNSS error) and ε = 0.01.
    fn default() -> Self {
        Self {
            prior: Prior {
                mean: Vector2::zeros(),
                std_m: 10.0,
            },
            outlier_probability: 0.01,
            vehicle_outlier_probability: Vec::new(),
        }
    }
}

/// How the posterior moments were integrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuadratureRule {
    /// The expansion fast path (`expansion.rs`): tensor Gauss–Hermite of this order over the
    /// Taylor-collapsed posterior, with `sharp` vehicles evaluated exactly at every node.
    Expansion { order: usize, sharp: usize },
    /// Tensor Gauss–Hermite of this order per axis in the Laplace frame.
    GaussHermite { order: usize },
    /// Adaptive tensor Gauss–Kronrod (3, 7) cells.
    Adaptive { cells: usize },
}

/// Numerical diagnostics of [`estimate_weighted`].
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedDiagnostics {
    /// Posterior mode, metres east/north.
    pub mode: Vector2<f64>,
    pub rule: QuadratureRule,
    /// A-posteriori error estimate of the mean, metres.
    pub mean_error_estimate_m: f64,
    /// A-posteriori relative (Frobenius) error estimate of the covariance.
    pub covariance_relative_error_estimate: f64,
    /// Whether the error estimates met the tolerances (false only if a budget ran out).
    pub converged: bool,
    /// Number of posterior evaluations in the quadrature (each costs O(N)).
    pub evaluations: usize,
}

/// Posterior summary.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedEstimate {
    /// Posterior mean of the common error, metres east/north.
    pub common_error: Vector2<f64>,
    /// Posterior covariance, m².
    pub covariance: Matrix2<f64>,
    /// Whether the hard feasible set Ω is non-empty.
    pub feasible: bool,
    /// Posterior probability that each vehicle is an outlier, in vehicle order
    /// (`E[ε_i c_i / M_i(τ)]`; 0 where ε_i = 0).
    pub outlier_probability: Vec<f64>,
    /// `(w_i − d_i(τ̄))/σ_i` at the posterior mean, per vehicle: the distance inside the lane
    /// boundary (nearer boundary for two-sided lanes) in units of σ_i. Negative = violated.
    pub constraint_margin_sigma: Vec<f64>,
    pub diagnostics: WeightedDiagnostics,
}

// ---------------------------------------------------------------------------------------------

/// Posterior mean and covariance of the common error under the weighted model (module docs).
///
/// [`estimate_weighted_with`] with a token that is never cancelled.
pub fn estimate_weighted(
    vehicles: &[Vehicle],
    params: &WeightedParams,
) -> Result<WeightedEstimate, EstimatorError> {
    estimate_weighted_with(vehicles, params, &CancelToken::never())
}

/// [`estimate_weighted`], checking `cancel` between units of work: every Newton step and
/// backtracking trial, every row of a Gauss–Hermite rule, every level-set ray and every
/// adaptive cell (49 posterior evaluations, about 3 ms at N = 2 000 in a release build).
///
/// Errors, each with a stable [`EstimatorError::code`]:
/// - `no_vehicles`;
/// - `invalid_prior`: `std_m` not finite or outside [[`MIN_PRIOR_STD_M`], [`MAX_PRIOR_STD_M`]],
///   or a mean component not finite or beyond [`MAX_COORDINATE_M`];
/// - `invalid_half_width`: a half-width below [`MIN_HALF_WIDTH_M`];
/// - `out_of_range`: a coordinate beyond [`MAX_COORDINATE_M`] or a half-width or σ beyond
///   [`MAX_LENGTH_M`] (only for a [`Vehicle`] built with looser limits than the default
///   [`crate::estimator::VehicleLimits`]; every other property of a vehicle is guaranteed by
///   [`Vehicle::from_report`]);
/// - `invalid_outlier_probability`: ε outside [0, 1), or more overrides than vehicles;
/// - `not_converged`: the quadrature produced no usable result (no positive finite mass, or a
///   non-finite or non-positive mean or covariance). A finite result whose adaptive budget ran
///   out is still returned, with `diagnostics.converged == false` and its error estimate;
/// - `request_timeout` ([`EstimatorError::Cancelled`]): the token was cancelled.
///
/// Every loop is bounded (Newton: 200 steps × 60 halvings; level set: 140 bisection steps per
/// ray, 12 box widenings; adaptive: [`MAX_ADAPTIVE_CELLS`] cells and as many iterations), so
/// the call ends even with a token that is never cancelled.
pub fn estimate_weighted_with(
    vehicles: &[Vehicle],
    params: &WeightedParams,
    cancel: &CancelToken,
) -> Result<WeightedEstimate, EstimatorError> {
    estimate(vehicles, params, &Tolerances::ESTIMATE, cancel, true)
}

/// [`estimate_weighted_with`] without the outlier probabilities (`outlier_probability` is
/// empty): the quadratures skip each vehicle's responsibility `ε_i c_i / M_i` at every node,
/// which the moments of τ do not use, so the mean, the covariance and the diagnostics are
/// the same, bit for bit (`tests/weighted_properties.rs`). Used by the realised `/accuracy`
/// draws, which need the mean only.
pub fn estimate_weighted_mean_with(
    vehicles: &[Vehicle],
    params: &WeightedParams,
    cancel: &CancelToken,
) -> Result<WeightedEstimate, EstimatorError> {
    estimate_weighted_mean_to(vehicles, params, &Tolerances::ESTIMATE, cancel)
}

/// [`estimate_weighted_mean_with`] to the given quadrature tolerances.
pub fn estimate_weighted_mean_to(
    vehicles: &[Vehicle],
    params: &WeightedParams,
    tolerances: &Tolerances,
    cancel: &CancelToken,
) -> Result<WeightedEstimate, EstimatorError> {
    let mut estimate = estimate(vehicles, params, tolerances, cancel, false)?;
    estimate.outlier_probability.clear();
    Ok(estimate)
}

/// The weighted posterior (module docs); `report_outliers` selects whether the outlier
/// probabilities are integrated too.
fn estimate(
    vehicles: &[Vehicle],
    params: &WeightedParams,
    tolerances: &Tolerances,
    cancel: &CancelToken,
    report_outliers: bool,
) -> Result<WeightedEstimate, EstimatorError> {
    let epsilon = validate(vehicles, params)?;
    cancel.check()?;
    let (status, centroid) = centroid_of_omega(vehicles);
    let feasible = status != Status::Infeasible;
    let mut posterior = Posterior::new(vehicles, &params.prior, &epsilon);
    posterior.report_outliers &= report_outliers;

    // Mode. With ε = 0 the posterior is log-concave: one start (the centroid of Ω when it
    // exists, else that of Ω widened by 3σ_i per lane, else the prior mean). With ε > 0 start
    // from that centroid or else the ε = 0 mode; on a conflict also from the prior mean, the
    // centroid and the suspects' lanes, and keep the best.
    let consistent = centroid.or_else(|| widened_centroid(vehicles));
    let first_start = consistent.unwrap_or(params.prior.mean);
    let mut conflict = false;
    let mut local_modes: Vec<(Vector2<f64>, f64)> = Vec::new();
    let best = if posterior.any_outlier {
        // The centroid of Ω (or of the widened Ω, where every lane is within 3σ_i), when it
        // exists, is already a consistent start; otherwise the unique ε = 0 mode is.
        let start = match consistent {
            Some(c) => c,
            None => {
                let zeros = vec![0.0; vehicles.len()];
                let log_concave = Posterior::new(vehicles, &params.prior, &zeros);
                newton(&log_concave, first_start, cancel)?.tau
            }
        };
        let mut best = newton(&posterior, start, cancel)?;
        // Other modes need a conflict: some vehicle more likely an outlier than not here.
        conflict = (0..posterior.len()).any(|i| {
            posterior
                .log_mixture(i, posterior.standardized(i, &best.tau))
                .1
                > 0.5
        });
        if conflict {
            // Starts: the prior mean, the centroid, and for the (at most 32) vehicles most
            // likely to be outliers the point nearest the prior mean on their lane centre
            // (`n_i·τ = d_i`), where a mode that trusts that vehicle would lie.
            let mut starts = vec![params.prior.mean];
            starts.extend(centroid);
            let mut suspects: Vec<(f64, usize)> = (0..posterior.len())
                .map(|i| {
                    (
                        posterior
                            .log_mixture(i, posterior.standardized(i, &best.tau))
                            .1,
                        i,
                    )
                })
                .collect();
            suspects.sort_by(|a, b| b.0.total_cmp(&a.0));
            let mut caps = vec![f64::INFINITY; starts.len()];
            for &(_, i) in suspects.iter().take(32) {
                let v = &vehicles[i];
                let mu = params.prior.mean;
                starts.push(mu + v.normal() * (v.offset() - v.normal().dot(&mu)));
                caps.push(0.25 * v.half_width());
            }
            for (start, cap) in starts.into_iter().zip(caps) {
                let candidate = newton_mode(&posterior, start, cap, cancel)?;
                local_modes.push((candidate.tau, candidate.value));
                if candidate.value < best.value {
                    best = candidate;
                }
            }
        }
        best
    } else {
        newton(&posterior, first_start, cancel)?
    };
    // Newton's last evaluation gives ln p and the Hessian at the mode: no new O(N) pass.
    let mode = best.tau;
    let reference = -best.value;
    let hessian = best.hessian;
    let eigen_floor = (hessian.norm() * 1e-12).max(posterior.prior_precision * 1e-6);
    // Whitening root along the Hessian's eigenvectors, `L = V Λ^{-1/2}`: at a mode pressed
    // against a sharp constraint the axes of the frame (and the adaptive cells) then run along
    // and across that constraint.
    let eigen = SymmetricEigen::new(hessian);
    let scales = eigen.eigenvalues.map(|v| {
        let v = if v.is_finite() {
            v.max(eigen_floor)
        } else {
            eigen_floor
        };
        1.0 / v.sqrt()
    });
    let root = eigen.eigenvectors * Matrix2::from_diagonal(&scales);
    let root = if root.iter().all(|v| v.is_finite()) && root.determinant().abs() > 0.0 {
        root
    } else {
        Matrix2::identity() * params.prior.std_m
    };
    let laplace = Frame {
        origin: mode,
        map: root,
    };

    // The expansion fast path, where the posterior is near-Gaussian on every smooth
    // factor's scale (many vehicles); `None` where it does not apply.
    if !conflict {
        if let Some(fast) = estimate_by_expansion(&posterior, &laplace, tolerances, cancel)? {
            let diagnostics = WeightedDiagnostics {
                mode,
                rule: QuadratureRule::Expansion {
                    order: fast.order,
                    sharp: fast.sharp,
                },
                mean_error_estimate_m: fast.mean_error_m,
                covariance_relative_error_estimate: fast.covariance_error,
                converged: true,
                evaluations: fast.nodes,
            };
            return finish(
                vehicles,
                feasible,
                fast.summary.mean,
                fast.summary.covariance,
                fast.outliers,
                diagnostics,
            );
        }
    }

    // Gauss–Hermite ladder.
    let mut evaluations = 0;
    let mut previous: Option<(Summary, Vec<f64>)> = None;
    let mut accepted = None;
    // A conflict (ε > 0) may leave far, light modes that a Gauss–Hermite rule centred on the
    // main mode cannot see; such posteriors go straight to the adaptive box search.
    let hermite_orders: &[usize] = if conflict { &[] } else { &HERMITE_ORDERS };
    // A pair is accepted only if neither rule is blind to a constraint (`hermite_blind`).
    let mut previous_blind = true;
    for &order in hermite_orders {
        evaluations += order * order;
        let blind = hermite_blind(&posterior, &laplace, order);
        let current = gauss_hermite(&posterior, &laplace, order, reference, cancel)?;
        if let (Some((p, _)), Some((c, _))) = (&previous, &current) {
            let mean_difference = (c.mean - p.mean).norm();
            let covariance_difference = relative_difference(&p.covariance, &c.covariance);
            let positive = c.covariance.determinant() > 0.0 && c.covariance[(0, 0)] > 0.0;
            if positive
                && !blind
                && !previous_blind
                && mean_difference <= tolerances.mean_m
                && covariance_difference <= tolerances.relative
            {
                accepted = Some((order, mean_difference, covariance_difference));
            }
        }
        previous_blind = blind;
        if accepted.is_some() {
            previous = current;
            break;
        }
        previous = current;
    }

    let epsilon_positive = posterior.report_outliers;
    let (mean, covariance, diagnostics, outlier_probability) =
        if let (Some((order, mean_error, cov_error)), Some((summary, outliers))) =
            (accepted, previous)
        {
            (
                summary.mean,
                summary.covariance,
                WeightedDiagnostics {
                    mode,
                    rule: QuadratureRule::GaussHermite { order },
                    mean_error_estimate_m: mean_error,
                    covariance_relative_error_estimate: cov_error,
                    converged: true,
                    evaluations,
                },
                outliers,
            )
        } else {
            // Other local modes within the level, each with its narrowest scale
            // 1/√λ_max(H); the main mode's scale comes from its Laplace frame.
            let main_scale = laplace
                .map
                .column_iter()
                .map(|c| c.norm())
                .fold(f64::INFINITY, f64::min);
            let other_modes: Vec<(Vector2<f64>, f64)> = std::iter::once((mode, main_scale))
                .chain(
                    local_modes
                        .iter()
                        .filter(|(_, value)| -value >= reference - LEVEL_SET_DROP)
                        .map(|(tau, _)| {
                            let h = posterior.objective(tau).2;
                            let top = SymmetricEigen::new(h).eigenvalues.max();
                            let scale = if top > 0.0 {
                                1.0 / top.sqrt()
                            } else {
                                f64::INFINITY
                            };
                            (*tau, scale)
                        }),
                )
                .collect();
            let result = adaptive(
                &posterior,
                &laplace,
                reference,
                &other_modes,
                tolerances.adaptive_relative,
                cancel,
            )?;
            let cells = result.cells.len();
            evaluations += 49 * cells + 16 * 200;
            let (mean, covariance) = match &result.summary {
                Some(s) => (s.mean, s.covariance),
                // No positive finite mass (a degenerate input that slipped through the range
                // checks): refuse rather than report the Laplace guess as the posterior.
                None => {
                    return Err(EstimatorError::NotConverged {
                        detail: format!(
                            "no positive finite posterior mass in {} adaptive cells",
                            result.cells.len()
                        ),
                    })
                }
            };
            let outliers = if epsilon_positive {
                outlier_expectation_cells(&posterior, &result, cancel)?
            } else {
                vec![0.0; vehicles.len()]
            };
            (
                mean,
                covariance,
                WeightedDiagnostics {
                    mode,
                    rule: QuadratureRule::Adaptive { cells },
                    mean_error_estimate_m: result.mean_error_m,
                    covariance_relative_error_estimate: result.covariance_error,
                    converged: result.converged,
                    evaluations,
                },
                outliers,
            )
        };

    finish(
        vehicles,
        feasible,
        mean,
        covariance,
        outlier_probability,
        diagnostics,
    )
}

/// Lanes widened by this many σ_i on each side for a start when Ω is empty.
const START_WIDENING_SIGMAS: f64 = 3.0;

/// The centroid of Ω with every half-width widened by [`START_WIDENING_SIGMAS`]·σ_i: when the
/// noise has emptied Ω (most draws at N = 2 000, σ² = 0.5 m²) this is still the centre of the
/// region every lane finds plausible, a Newton start near the mode that saves about half of
/// Newton's evaluations against a start at the prior mean. `None` if that set is empty too.
fn widened_centroid(vehicles: &[Vehicle]) -> Option<Vector2<f64>> {
    let mut widened = Vec::with_capacity(vehicles.len());
    for v in vehicles {
        widened.push(v.widened(START_WIDENING_SIGMAS * v.sigma().max(SIGMA_FLOOR_M))?);
    }
    centroid_of_omega(&widened).1
}

/// The per-vehicle margins at the mean and the final sanity check of a result.
fn finish(
    vehicles: &[Vehicle],
    feasible: bool,
    mean: Vector2<f64>,
    covariance: Matrix2<f64>,
    outlier_probability: Vec<f64>,
    diagnostics: WeightedDiagnostics,
) -> Result<WeightedEstimate, EstimatorError> {
    let constraint_margin_sigma = vehicles
        .iter()
        .map(|v| {
            let sigma = v.sigma().max(SIGMA_FLOOR_M);
            let d = v.offset() - v.normal().dot(&mean);
            let margin = if v.two_sided() {
                v.half_width() - d.abs()
            } else {
                v.half_width() - d
            };
            margin / sigma
        })
        .collect();
    let positive = covariance[(0, 0)] > 0.0 && covariance[(1, 1)] > 0.0;
    let finite = mean.iter().chain(covariance.iter()).all(|v| v.is_finite());
    if !(finite && positive) {
        return Err(EstimatorError::NotConverged {
            detail: format!(
                "{:?} gave a non-finite or non-positive mean or covariance",
                diagnostics.rule
            ),
        });
    }
    Ok(WeightedEstimate {
        common_error: mean,
        covariance,
        feasible,
        outlier_probability,
        constraint_margin_sigma,
        diagnostics,
    })
}
