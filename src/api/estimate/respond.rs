//! The translation of `POST /cmm/estimate`: the JSON request into the domain's
//! [`RawEstimate`] (validated by [`EstimateInput::parse`]), and the estimators' results
//! into the JSON response. No domain rule lives here.

use super::*;

impl EstimateRequest {
    /// The request as the domain's unvalidated input, and the vehicles' `id`s (echoed back,
    /// never validated).
    pub fn into_raw(self) -> (RawEstimate, Vec<Option<String>>) {
        let (vehicles, ids) = self
            .vehicles
            .into_iter()
            .map(|v| {
                let raw = RawVehicle {
                    fix: v.fix,
                    lane_point: v.lane_point,
                    normal: v.normal,
                    half_width: v.half_width,
                    sigma: v.sigma,
                    two_sided: v.two_sided,
                    outlier_probability: v.outlier_probability,
                };
                (raw, v.id)
            })
            .unzip();
        let raw = RawEstimate {
            method: self.method,
            frame: self.frame,
            origin: self.origin.map(|o| RawOrigin {
                lat: o.lat,
                lon: o.lon,
                height_m: o.height_m,
            }),
            vehicles,
            prior: self.prior.map(|p| RawPrior {
                mean: p.mean,
                std_m: p.std_m,
            }),
            outlier_probability: self.outlier_probability,
            particle: self.particle.map(|p| RawParticle {
                particles: p.particles,
                center: p.center,
                half_width_m: p.half_width_m,
                seed: p.seed,
            }),
        };
        (raw, ids)
    }
}

/// A validated request: the domain input and the vehicles' `id`s.
pub struct ValidatedRequest {
    input: EstimateInput,
    ids: Vec<Option<String>>,
}

impl ValidatedRequest {
    /// Translates and validates `request`; the first problem found is returned.
    pub fn new(request: EstimateRequest, limits: &Limits) -> Result<Self, ApiError> {
        let (raw, ids) = request.into_raw();
        let input = EstimateInput::parse(raw, limits.max_vehicles)?;
        Ok(Self { input, ids })
    }

    /// Runs the selected estimator and builds the response.
    pub fn estimate(self) -> Result<EstimateResponse, ApiError> {
        self.estimate_with(&CancelToken::never())
    }

    /// [`ValidatedRequest::estimate`] with the request's cancellation token, for the
    /// estimators whose cost is not bounded by the input size alone (the weighted
    /// posterior's adaptive cells).
    pub fn estimate_with(self, cancel: &CancelToken) -> Result<EstimateResponse, ApiError> {
        let vehicles = self.input.vehicles();
        match self.input.method() {
            Method::Centroid => Ok(self.centroid()),
            Method::Weighted(params) => {
                let estimate = estimate_weighted_with(vehicles, params, cancel)?;
                Ok(self.point_estimate(
                    EstimateMethod::Weighted,
                    estimate.common_error,
                    estimate.covariance,
                    estimate.feasible,
                    Some(&estimate.outlier_probability),
                    None,
                ))
            }
            Method::Particle(params) => {
                let estimate = estimate_particle(vehicles, params)?;
                let feasible = estimate_centroid(vehicles).status != Status::Infeasible;
                Ok(self.point_estimate(
                    EstimateMethod::Particle,
                    estimate.common_error,
                    estimate.covariance,
                    feasible,
                    None,
                    Some(estimate.effective_sample_size),
                ))
            }
        }
    }

    fn centroid(self) -> EstimateResponse {
        let estimate = estimate_centroid(self.input.vehicles());
        let corrected = estimate.common_error.map(|tau| self.corrected(tau));
        let ok = estimate.status == Status::Ok;
        let per_vehicle = self
            .ids
            .into_iter()
            .enumerate()
            .map(|(index, id)| {
                let jacobian = if ok {
                    estimate.jacobians.get(index)
                } else {
                    None
                };
                VehicleEstimate {
                    index,
                    id,
                    jacobian: jacobian.and_then(|j| finite_pair(*j)),
                    active: jacobian.map(|j| j.x != 0.0 || j.y != 0.0),
                    outlier_probability: None,
                }
            })
            .collect();
        EstimateResponse {
            status: estimate.status.into(),
            method: EstimateMethod::Centroid,
            frame: frame_name(self.input.frame()),
            vehicles: self.input.vehicles().len(),
            feasible: estimate.status != Status::Infeasible,
            common_error: estimate.common_error.and_then(finite_pair),
            covariance: estimate.covariance.and_then(finite_matrix),
            area_m2: estimate.area_m2.and_then(finite),
            predicted_rms_m: estimate.predicted_rms_m.and_then(finite),
            corrected,
            effective_sample_size: None,
            per_vehicle,
            warnings: warnings(self.input.warnings()),
        }
    }

    /// The response of an estimator that always gives a point estimate and a covariance
    /// (`weighted`, `particle`).
    fn point_estimate(
        &self,
        method: EstimateMethod,
        common_error: Vector2<f64>,
        covariance: Matrix2<f64>,
        feasible: bool,
        outlier_probability: Option<&[f64]>,
        effective_sample_size: Option<f64>,
    ) -> EstimateResponse {
        let per_vehicle = self
            .ids
            .iter()
            .enumerate()
            .map(|(index, id)| VehicleEstimate {
                index,
                id: id.clone(),
                jacobian: None,
                active: None,
                outlier_probability: outlier_probability
                    .and_then(|p| p.get(index))
                    .copied()
                    .and_then(finite),
            })
            .collect();
        EstimateResponse {
            status: EstimateStatus::Ok,
            method,
            frame: frame_name(self.input.frame()),
            vehicles: self.input.vehicles().len(),
            feasible,
            common_error: finite_pair(common_error),
            covariance: finite_matrix(covariance),
            area_m2: None,
            predicted_rms_m: None,
            corrected: Some(self.corrected(common_error)),
            effective_sample_size: effective_sample_size.and_then(finite),
            per_vehicle,
            warnings: warnings(self.input.warnings()),
        }
    }

    /// `x_i − τ` for every vehicle, in the request's frame; non-finite pairs are `null`.
    fn corrected(&self, tau: Vector2<f64>) -> Vec<Option<[f64; 2]>> {
        self.input
            .corrected(tau)
            .into_iter()
            .map(finite_pair)
            .collect()
    }
}

fn frame_name(frame: &Frame) -> CoordinateFrame {
    match frame {
        Frame::Enu => CoordinateFrame::Enu,
        Frame::Wgs84 { .. } => CoordinateFrame::Wgs84,
    }
}

fn warnings(warnings: &[InputWarning]) -> Vec<Warning> {
    warnings
        .iter()
        .map(|w| Warning {
            code: w.code(),
            message: w.to_string(),
        })
        .collect()
}

fn finite(value: f64) -> Option<f64> {
    value.is_finite().then_some(value)
}

fn finite_pair(v: Vector2<f64>) -> Option<[f64; 2]> {
    (v.x.is_finite() && v.y.is_finite()).then_some([v.x, v.y])
}

fn finite_matrix(m: Matrix2<f64>) -> Option<[[f64; 2]; 2]> {
    m.iter()
        .all(|v| v.is_finite())
        .then(|| [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]])
}
