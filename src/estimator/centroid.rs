//! The simple CMM rule: the common-error estimate is the centroid of Ω (paper eq. 7), with its
//! exact linearised uncertainty (paper eqs. 18–24 with exact geometry).

use nalgebra::{Matrix2, Vector2};

use super::{Status, Vehicle, VehicleLimits, VehicleReport};

use crate::geometry::{
    intersect_half_planes, intersect_indexed, intersect_noise_free, intersect_with_noise_free,
    HalfPlane, Intersection, NoiseFree,
};

/// Smallest area of Ω that counts as feasible, m² (a 1 µm × 1 µm square). Below it Ω is
/// numerically meaningless (far below any GNSS or lane-geometry precision; at 5e-324 m
/// half-widths the area underflows to 0) and the status is [`Status::Infeasible`].
pub const MIN_AREA_M2: f64 = 1e-12;

/// Result of [`estimate_centroid`]. Fields other than `status` are `None` unless `Ok`
/// (`predicted_rms_m` depends only on the noise-free geometry Ω₀ and may exist regardless).
#[derive(Debug, Clone, PartialEq)]
pub struct CentroidEstimate {
    pub status: Status,
    /// Estimated common error `x̂^C`, metres east/north.
    pub common_error: Option<Vector2<f64>>,
    /// `Σ σ_i² J_i J_iᵀ`, m², with `J_i = ∂x̂^C/∂d_i`.
    pub covariance: Option<Matrix2<f64>>,
    /// Area of Ω, m².
    pub area_m2: Option<f64>,
    /// `sqrt(|c(Ω₀)|² + Σ σ_i² |J_i(Ω₀)|²)`, metres: paper eq. 24 with exact geometry.
    pub predicted_rms_m: Option<f64>,
    /// `J_i = ∂x̂^C/∂d_i` per vehicle (zero for vehicles whose constraint is inactive), in the
    /// order given; empty unless `Ok`.
    pub jacobians: Vec<Vector2<f64>>,
}

/// Paper eq. 24 evaluated exactly on Ω₀: the CMM error to first order in the non-common error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearizedError {
    /// `e₀ = c(Ω₀)`, metres: the error with zero non-common error.
    pub bias: Vector2<f64>,
    /// `Σ σ_i² |J_i(Ω₀)|²`, m²: the noise term `tr(LᵀCᵀCL)/S₀²`.
    pub noise_variance_m2: f64,
    /// Area `S₀` of Ω₀, m².
    pub area_m2: f64,
}

impl LinearizedError {
    /// `E_X[e²] = |e₀|² + Σ σ_i² |J_i|²`, m² (paper eq. 24).
    pub fn mean_square_m2(&self) -> f64 {
        self.bias.norm_squared() + self.noise_variance_m2
    }
}

/// The vehicles' half-planes in τ: `−n_i·τ < w_i − d_i` (tag `2i`) and, for two-sided lanes,
/// `n_i·τ < w_i + d_i` (tag `2i + 1`). With `noise_free` every `d_i` is taken as 0: the
/// half-planes of Ω₀ (fixes and lane points ignored).
fn half_planes(vehicles: &[Vehicle], noise_free: bool) -> Vec<HalfPlane> {
    let mut planes = Vec::with_capacity(vehicles.len() * 2);
    for (i, v) in vehicles.iter().enumerate() {
        let d = if noise_free { 0.0 } else { v.offset() };
        planes.push(HalfPlane {
            normal: -v.normal(),
            offset: v.half_width() - d,
            tag: 2 * i,
        });
        if v.two_sided() {
            planes.push(HalfPlane {
                normal: v.normal(),
                offset: v.half_width() + d,
                tag: 2 * i + 1,
            });
        }
    }
    planes
}

/// The half-planes of Ω (paper eq. 4), as [`half_planes`] writes them.
fn feasible_set_half_planes(vehicles: &[Vehicle]) -> Vec<HalfPlane> {
    half_planes(vehicles, false)
}

/// The half-plane of one-sided vehicle `i`: `−n_i·τ < w_i − d_i`, tag `2i` (`d_i = 0` for Ω₀).
fn one_sided_half_plane(vehicles: &[Vehicle], i: usize, noise_free: bool) -> HalfPlane {
    let v = &vehicles[i];
    let d = if noise_free { 0.0 } else { v.offset() };
    HalfPlane {
        normal: -v.normal(),
        offset: v.half_width() - d,
        tag: 2 * i,
    }
}

/// Ω (or Ω₀) of the vehicles. One-sided lanes are generated on the fly; two-sided lanes go
/// through a vector of half-planes.
fn intersect_feasible_set(vehicles: &[Vehicle], noise_free: bool) -> Intersection {
    if vehicles.iter().any(|v| v.two_sided()) {
        let planes = if noise_free {
            half_planes(vehicles, true)
        } else {
            feasible_set_half_planes(vehicles)
        };
        return intersect_half_planes(&planes);
    }
    intersect_indexed(vehicles.len(), |i| {
        one_sided_half_plane(vehicles, i, noise_free)
    })
}

/// Ω and Ω₀ of the vehicles, and their common σ if they share one (looked for only when Ω₀
/// is a polygon: its moments need no σ). For one-sided lanes both come from one pass over the
/// vehicles (same normals, so one pseudo-angle each), and Ω₀ with equal half-widths as its
/// moments only.
fn omega_and_omega0(vehicles: &[Vehicle]) -> (Intersection, NoiseFree, Option<f64>) {
    let first_sigma = vehicles.first().map_or(0.0, |v| v.sigma());
    let common = || {
        vehicles
            .iter()
            .all(|v| v.sigma() == first_sigma)
            .then_some(first_sigma)
    };
    // One-sided lanes (all of them, else `None` at the first two-sided one).
    let one_sided = intersect_with_noise_free(vehicles.len(), |i| {
        let v = &vehicles[i];
        (!v.two_sided()).then(|| {
            let h = one_sided_half_plane(vehicles, i, false);
            (h, v.half_width(), v.sigma())
        })
    });
    let Some((omega, omega0)) = one_sided else {
        return (
            intersect_feasible_set(vehicles, false),
            NoiseFree::Polygon(intersect_feasible_set(vehicles, true)),
            common(),
        );
    };
    let common_sigma = match omega0 {
        NoiseFree::Tangent(_) => None,
        NoiseFree::Polygon(_) => common(),
    };
    (omega, omega0, common_sigma)
}

/// Adds one half-plane's `∂c/∂b` to its vehicle's `∂c/∂d_i`: `b = w − d` for the outer side
/// (even tag) and `b = w + d` for the inner side (odd tag), so
/// `∂c/∂d_i = −∂c/∂b_{2i} + ∂c/∂b_{2i+1}`.
fn add_to_vehicle(jacobians: &mut [Vector2<f64>], tag: usize, d_centroid_d_offset: Vector2<f64>) {
    let Some(j) = jacobians.get_mut(tag / 2) else {
        return;
    };
    if tag % 2 == 0 {
        *j -= d_centroid_d_offset;
    } else {
        *j += d_centroid_d_offset;
    }
}

/// `Σ σ_i² J_i J_iᵀ`, m², over the vehicles `touched` (the only ones with `J_i ≠ 0`).
fn covariance(vehicles: &[Vehicle], jacobians: &[Vector2<f64>], touched: &[usize]) -> Matrix2<f64> {
    touched
        .iter()
        .map(|&i| {
            let (v, j) = (&vehicles[i], jacobians[i]);
            j * j.transpose() * (v.sigma() * v.sigma())
        })
        .sum()
}

/// The centroid rule on Ω = ∩ᵢ {τ : (x_i − τ − p_i)·n_i < w_i} (paper eqs. 4 and 7).
///
/// Exact polygon geometry, near-linear in N (see [`crate::geometry::intersect_half_planes`]).
/// An empty slice gives `Unbounded` (Ω is the plane).
/// A bounded Ω with area below [`MIN_AREA_M2`] is `Infeasible`.
///
/// ```
/// use cmm_accuracy::estimator::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};
///
/// // Two perpendicular two-sided lanes: Ω is a 4 m × 4 m square centred on each fix's
/// // offset from its lane centre, so the common error is (0.5, −0.25).
/// let limits = VehicleLimits::default();
/// let lane = |fix, lane_point, normal| VehicleReport {
///     fix,
///     lane_point,
///     normal,
///     half_width: 2.0,
///     sigma: 0.3,
///     two_sided: true,
/// };
/// let east = Vehicle::from_report(0, &lane([10.5, 3.0], [10.0, 0.0], [1.0, 0.0]), &limits)?;
/// let north = Vehicle::from_report(1, &lane([-7.0, 4.75], [0.0, 5.0], [0.0, 1.0]), &limits)?;
/// let estimate = estimate_centroid(&[east, north]);
/// assert_eq!(estimate.status, Status::Ok);
/// let c = estimate.common_error.unwrap();
/// assert!((c.x - 0.5).abs() < 1e-12 && (c.y + 0.25).abs() < 1e-12);
/// assert!((estimate.area_m2.unwrap() - 16.0).abs() < 1e-9);
/// # Ok::<(), cmm_accuracy::estimator::EstimatorError>(())
/// ```
pub fn estimate_centroid(vehicles: &[Vehicle]) -> CentroidEstimate {
    let (omega, omega0, common_sigma) = omega_and_omega0(vehicles);
    let predicted_rms_m =
        linearized_error_of(vehicles, omega0, common_sigma).map(|e| e.mean_square_m2().sqrt());
    let mut result = CentroidEstimate {
        status: Status::Infeasible,
        common_error: None,
        covariance: None,
        area_m2: None,
        predicted_rms_m,
        jacobians: Vec::new(),
    };
    match omega {
        Intersection::Empty => result.status = Status::Infeasible,
        Intersection::Unbounded => result.status = Status::Unbounded,
        Intersection::Bounded(polygon) => {
            let (area, centroid, edges) = polygon.moments_and_offset_jacobian();
            // A polygon of (near) zero area in metres is no feasible set: f64 scale-free
            // geometry can find a clean square of side 1e-323 m (half-widths of 5e-324 m),
            // whose area underflows to 0. Such an Ω is infeasible, as the README defines it.
            if area >= MIN_AREA_M2 {
                let mut jacobians = vec![Vector2::zeros(); vehicles.len()];
                // The vehicles with an edge on Ω: the rest have J_i = 0.
                let mut touched: Vec<usize> = Vec::with_capacity(polygon.len());
                for (tag, g) in edges {
                    add_to_vehicle(&mut jacobians, tag, g);
                    if tag / 2 < vehicles.len() {
                        touched.push(tag / 2);
                    }
                }
                touched.sort_unstable();
                touched.dedup();
                result.status = Status::Ok;
                result.common_error = Some(centroid);
                result.covariance = Some(covariance(vehicles, &jacobians, &touched));
                result.area_m2 = Some(area);
                result.jacobians = jacobians;
            }
        }
    }
    result
}

/// Eq. 24 on the noise-free geometry Ω₀ = ∩ᵢ {t : n_i·t < w_i} of the given vehicles (their
/// fixes and lane points are ignored). `None` when Ω₀ is unbounded.
pub fn linearized_error_for(vehicles: &[Vehicle]) -> Option<LinearizedError> {
    let omega0 = if vehicles.iter().any(|v| v.two_sided()) {
        NoiseFree::Polygon(intersect_feasible_set(vehicles, true))
    } else {
        intersect_noise_free(vehicles.len(), |i| {
            (one_sided_half_plane(vehicles, i, true), vehicles[i].sigma())
        })
    };
    linearized_error_of(vehicles, omega0, None)
}

/// Eq. 24 from Ω₀ of the vehicles; `common_sigma`, when all vehicles share it, saves looking
/// each edge's σ up.
fn linearized_error_of(
    vehicles: &[Vehicle],
    omega0: NoiseFree,
    common_sigma: Option<f64>,
) -> Option<LinearizedError> {
    let polygon = match omega0 {
        // One edge per vehicle at most, each weighted by its σ²: Σ σ_i² |J_i|² directly.
        NoiseFree::Tangent(moments) => {
            return Some(LinearizedError {
                bias: -moments.centroid,
                noise_variance_m2: moments.weighted_sensitivity,
                area_m2: moments.area,
            })
        }
        NoiseFree::Polygon(Intersection::Bounded(polygon)) => polygon,
        NoiseFree::Polygon(_) => return None,
    };
    let (area, centroid, edges) = polygon.moments_and_offset_jacobian();
    let noise_variance_m2 = if vehicles.iter().any(|v| v.two_sided()) {
        // Both sides of a strip may be edges: sum per vehicle first.
        let mut jacobians = vec![Vector2::zeros(); vehicles.len()];
        for (tag, g) in edges {
            add_to_vehicle(&mut jacobians, tag, g);
        }
        vehicles
            .iter()
            .zip(&jacobians)
            .map(|(v, j)| v.sigma() * v.sigma() * j.norm_squared())
            .sum()
    } else if let Some(sigma) = common_sigma {
        // One edge per vehicle at most (J_i = −∂c/∂b_{2i}), all with the same σ.
        sigma * sigma * edges.map(|(_, g)| g.norm_squared()).sum::<f64>()
    } else {
        // One edge per vehicle at most: J_i = −∂c/∂b_{2i}.
        edges
            .map(|(tag, g)| {
                vehicles.get(tag / 2).map_or(0.0, |v| v.sigma() * v.sigma()) * g.norm_squared()
            })
            .sum()
    };
    // With τ' = x^C − τ the error is the centroid of {τ' : n_i·τ' < w_i} (eq. 10); in the τ
    // frame used above (d_i = 0) that set is its mirror image, so e₀ = −c.
    Some(LinearizedError {
        bias: -centroid,
        noise_variance_m2,
        area_m2: area,
    })
}

/// Eq. 24 for a road configuration given by unit outward normals, one half-width and one σ
/// for all vehicles. Used by the theory and accuracy modules. `None` also when the lane is
/// not valid ([`Vehicle::from_report`] with the default [`VehicleLimits`]) or a normal is not
/// unit ([`Vehicle::with_normal`]).
pub fn linearized_error(
    normals: &[Vector2<f64>],
    half_width: f64,
    sigma: f64,
    two_sided: bool,
) -> Option<LinearizedError> {
    let lane = Vehicle::from_report(
        0,
        &VehicleReport {
            fix: [0.0, 0.0],
            lane_point: [0.0, 0.0],
            normal: [1.0, 0.0],
            half_width,
            sigma,
            two_sided,
        },
        &VehicleLimits::default(),
    )
    .ok()?;
    let mut vehicles = Vec::with_capacity(normals.len());
    for n in normals {
        vehicles.push(lane.with_normal(*n)?);
    }
    linearized_error_for(&vehicles)
}

/// The status and centroid of Ω alone (paper eq. 7), without the Jacobians, the covariance
/// and eq. 24 on Ω₀ that [`estimate_centroid`] adds: what the weighted posterior's start and
/// the realised centroid draws of `/accuracy` need, at about half the cost. Same status rules
/// as [`estimate_centroid`].
pub fn centroid_of_omega(vehicles: &[Vehicle]) -> (Status, Option<Vector2<f64>>) {
    match intersect_feasible_set(vehicles, false) {
        Intersection::Empty => (Status::Infeasible, None),
        Intersection::Unbounded => (Status::Unbounded, None),
        Intersection::Bounded(polygon) if !(polygon.area() >= MIN_AREA_M2) => {
            (Status::Infeasible, None)
        }
        Intersection::Bounded(polygon) => (Status::Ok, Some(polygon.centroid())),
    }
}
