//! Validation of a `POST /cmm/estimate` request into the estimators' input types, and the
//! estimate's response.

use super::*;

/// The request after validation, in the local east/north frame.
pub struct ValidatedRequest {
    method: EstimateMethod,
    frame: ValidatedFrame,
    vehicles: Vec<Vehicle>,
    ids: Vec<Option<String>>,
    weighted: Option<WeightedParams>,
    particle: Option<ParticleParams>,
    warnings: Vec<Warning>,
}

enum ValidatedFrame {
    Enu,
    /// The tangent plane and each fix's up coordinate in it (kept so that the corrected
    /// fixes map back to the input's height: a zero correction round-trips exactly).
    Wgs84 {
        plane: LocalTangentPlane,
        fix_up_m: Vec<f64>,
    },
}

fn not_applicable(field: &str, when: &str) -> ApiError {
    ApiError::unprocessable(
        "field_not_applicable",
        format!("`{field}` applies only {when}; remove it"),
    )
}

fn check_outlier_probability(value: f64, what: &str) -> Result<f64, ApiError> {
    if value.is_finite() && (0.0..1.0).contains(&value) {
        Ok(value)
    } else {
        Err(ApiError::unprocessable(
            "invalid_outlier_probability",
            format!("{what} must be in [0, 1), got {value}"),
        ))
    }
}

fn weighted_params(request: &EstimateRequest) -> Result<WeightedParams, ApiError> {
    let mut params = WeightedParams::default();
    if let Some(prior) = request.prior {
        let mean = prior
            .mean
            .unwrap_or([params.prior.mean.x, params.prior.mean.y]);
        let std_m = prior.std_m.unwrap_or(params.prior.std_m);
        let limit = VehicleLimits::default().max_abs_coordinate_m;
        if !mean.iter().all(|v| v.is_finite() && v.abs() <= limit) {
            return Err(ApiError::unprocessable(
                "invalid_prior",
                format!("prior.mean must be finite with |component| <= {limit:e} m"),
            ));
        }
        if !(std_m.is_finite() && (MIN_PRIOR_STD_M..=MAX_PRIOR_STD_M).contains(&std_m)) {
            return Err(ApiError::unprocessable(
                "invalid_prior",
                format!(
                    "prior.std_m must be finite and in [{MIN_PRIOR_STD_M:e}, {MAX_PRIOR_STD_M:e}] m, got {std_m}"
                ),
            ));
        }
        params.prior = Prior {
            mean: Vector2::new(mean[0], mean[1]),
            std_m,
        };
    }
    if let Some(eps) = request.outlier_probability {
        params.outlier_probability = check_outlier_probability(eps, "outlier_probability")?;
    }
    params.vehicle_outlier_probability = request
        .vehicles
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.outlier_probability
                .map(|eps| {
                    check_outlier_probability(eps, &format!("vehicles[{i}].outlier_probability"))
                })
                .transpose()
        })
        .collect::<Result<_, _>>()?;
    Ok(params)
}

fn invalid_particle(message: String) -> ApiError {
    ApiError::unprocessable("invalid_particle_settings", message)
}

fn particle_params(
    input: Option<ParticleInput>,
    vehicles: usize,
) -> Result<ParticleParams, ApiError> {
    let mut params = ParticleParams::default();
    let Some(input) = input else {
        return Ok(params);
    };
    if let Some(particles) = input.particles {
        if particles == 0 || particles > MAX_PARTICLES {
            return Err(invalid_particle(format!(
                "particle.particles must be in 1..={MAX_PARTICLES}, got {particles}"
            )));
        }
        params.particles = particles;
    }
    if params.particles.saturating_mul(vehicles) > MAX_PARTICLE_EVALUATIONS {
        return Err(invalid_particle(format!(
            "particles x vehicles = {} exceeds {MAX_PARTICLE_EVALUATIONS}; use fewer particles",
            params.particles.saturating_mul(vehicles)
        )));
    }
    let limits = VehicleLimits::default();
    if let Some(center) = input.center {
        if !center
            .iter()
            .all(|c| c.is_finite() && c.abs() <= limits.max_abs_coordinate_m)
        {
            return Err(invalid_particle(format!(
                "particle.center must be finite with |component| <= {:e} m",
                limits.max_abs_coordinate_m
            )));
        }
        params.center = Vector2::new(center[0], center[1]);
    }
    if let Some(h) = input.half_width_m {
        if !(h.is_finite() && h > 0.0 && h <= limits.max_length_m) {
            return Err(invalid_particle(format!(
                "particle.half_width_m must be finite, > 0 and <= {:e} m, got {h}",
                limits.max_length_m
            )));
        }
        params.half_width_m = h;
    }
    if let Some(seed) = input.seed {
        params.seed = seed;
    }
    Ok(params)
}

impl ValidatedRequest {
    /// Validates every field; the first problem found is returned.
    pub fn new(request: EstimateRequest, limits: &Limits) -> Result<Self, ApiError> {
        let method = EstimateMethod::parse(request.method.as_deref())?;
        let frame = CoordinateFrame::parse(request.frame.as_deref())?;
        let count = request.vehicles.len();
        if count == 0 {
            return Err(EstimatorError::NoVehicles.into());
        }
        if count > limits.max_vehicles {
            return Err(EstimatorError::TooManyVehicles {
                count,
                limit: limits.max_vehicles,
            }
            .into());
        }
        if method != EstimateMethod::Particle && request.particle.is_some() {
            return Err(not_applicable("particle", "to method \"particle\""));
        }
        let particle = match method {
            EstimateMethod::Particle => Some(particle_params(request.particle, count)?),
            _ => None,
        };
        let weighted = match method {
            EstimateMethod::Weighted => Some(weighted_params(&request)?),
            EstimateMethod::Centroid | EstimateMethod::Particle => {
                if request.prior.is_some() {
                    return Err(not_applicable("prior", "to method \"weighted\""));
                }
                if request.outlier_probability.is_some() {
                    return Err(not_applicable(
                        "outlier_probability",
                        "to method \"weighted\"",
                    ));
                }
                if let Some(i) = request
                    .vehicles
                    .iter()
                    .position(|v| v.outlier_probability.is_some())
                {
                    return Err(not_applicable(
                        &format!("vehicles[{i}].outlier_probability"),
                        "to method \"weighted\"",
                    ));
                }
                None
            }
        };
        let plane = match (frame, request.origin) {
            (CoordinateFrame::Enu, None) => None,
            (CoordinateFrame::Enu, Some(_)) => {
                return Err(not_applicable("origin", "with \"frame\": \"wgs84\""))
            }
            (CoordinateFrame::Wgs84, None) => {
                return Err(ApiError::unprocessable(
                    "missing_origin",
                    "\"frame\": \"wgs84\" needs \"origin\": {\"lat\": .., \"lon\": ..}",
                ))
            }
            (CoordinateFrame::Wgs84, Some(origin)) => Some(LocalTangentPlane::new(
                Geodetic::new(
                    origin.lat,
                    origin.lon,
                    origin.height_m.unwrap_or(0.0),
                    "origin",
                )
                .map_err(ApiError::from)?,
            )),
        };
        let warnings: Vec<Warning> = match frame {
            CoordinateFrame::Enu => degrees_warning(&request.vehicles).into_iter().collect(),
            CoordinateFrame::Wgs84 => Vec::new(),
        };
        let vehicle_limits = VehicleLimits::default();
        let mut vehicles = Vec::with_capacity(count);
        let mut ids = Vec::with_capacity(count);
        let mut fix_up_m = Vec::new();
        for (index, report) in request.vehicles.into_iter().enumerate() {
            let (fix, lane_point) = match &plane {
                None => (report.fix, report.lane_point),
                Some(plane) => {
                    let fix = to_plane(plane, report.fix, &format!("vehicles[{index}].fix"))?;
                    let lane = to_plane(
                        plane,
                        report.lane_point,
                        &format!("vehicles[{index}].lane_point"),
                    )?;
                    fix_up_m.push(fix.z);
                    ([fix.x, fix.y], [lane.x, lane.y])
                }
            };
            vehicles.push(Vehicle::new(
                index,
                fix,
                lane_point,
                report.normal,
                report.half_width,
                report.sigma.unwrap_or(DEFAULT_SIGMA_M),
                report.two_sided.unwrap_or(false),
                &vehicle_limits,
            )?);
            ids.push(report.id);
        }
        let frame = match plane {
            None => ValidatedFrame::Enu,
            Some(plane) => ValidatedFrame::Wgs84 { plane, fix_up_m },
        };
        Ok(Self {
            method,
            frame,
            vehicles,
            ids,
            weighted,
            particle,
            warnings,
        })
    }

    /// Runs the selected estimator and builds the response.
    pub fn estimate(self) -> Result<EstimateResponse, ApiError> {
        self.estimate_with(&CancelToken::never())
    }

    /// [`ValidatedRequest::estimate`] with the request's cancellation token, for the
    /// estimators whose cost is not bounded by the input size alone (the weighted
    /// posterior's adaptive cells).
    pub fn estimate_with(self, cancel: &CancelToken) -> Result<EstimateResponse, ApiError> {
        match self.method {
            EstimateMethod::Centroid => Ok(self.centroid()),
            EstimateMethod::Weighted => self.weighted(cancel),
            EstimateMethod::Particle => self.particle(),
        }
    }

    fn centroid(self) -> EstimateResponse {
        let estimate = estimate_centroid(&self.vehicles);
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
            frame: self.frame.name(),
            vehicles: self.vehicles.len(),
            feasible: estimate.status != Status::Infeasible,
            common_error: estimate.common_error.and_then(finite_pair),
            covariance: estimate.covariance.and_then(finite_matrix),
            area_m2: estimate.area_m2.and_then(finite),
            predicted_rms_m: estimate.predicted_rms_m.and_then(finite),
            corrected,
            effective_sample_size: None,
            per_vehicle,
            warnings: self.warnings,
        }
    }

    fn weighted(self, cancel: &CancelToken) -> Result<EstimateResponse, ApiError> {
        let params = self.weighted.clone().unwrap_or_default();
        let estimate = estimate_weighted_with(&self.vehicles, &params, cancel)?;
        Ok(self.point_estimate(
            EstimateMethod::Weighted,
            estimate.common_error,
            estimate.covariance,
            estimate.feasible,
            Some(&estimate.outlier_probability),
            None,
        ))
    }

    fn particle(self) -> Result<EstimateResponse, ApiError> {
        let params = self.particle.unwrap_or_default();
        let estimate = estimate_particle(&self.vehicles, &params)?;
        let feasible = estimate_centroid(&self.vehicles).status != Status::Infeasible;
        Ok(self.point_estimate(
            EstimateMethod::Particle,
            estimate.common_error,
            estimate.covariance,
            feasible,
            None,
            Some(estimate.effective_sample_size),
        ))
    }

    /// The response of an estimator that always gives a point estimate and a covariance
    /// (`weighted`, `particle`).
    fn point_estimate(
        self,
        method: EstimateMethod,
        common_error: Vector2<f64>,
        covariance: Matrix2<f64>,
        feasible: bool,
        outlier_probability: Option<&[f64]>,
        effective_sample_size: Option<f64>,
    ) -> EstimateResponse {
        let corrected = Some(self.corrected(common_error));
        let vehicles = self.vehicles.len();
        let frame = self.frame.name();
        let per_vehicle = self
            .ids
            .into_iter()
            .enumerate()
            .map(|(index, id)| VehicleEstimate {
                index,
                id,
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
            frame,
            vehicles,
            feasible,
            common_error: finite_pair(common_error),
            covariance: finite_matrix(covariance),
            area_m2: None,
            predicted_rms_m: None,
            corrected,
            effective_sample_size: effective_sample_size.and_then(finite),
            per_vehicle,
            warnings: self.warnings,
        }
    }

    /// `x_i − τ` for every vehicle, in the request's frame.
    fn corrected(&self, tau: Vector2<f64>) -> Vec<Option<[f64; 2]>> {
        match &self.frame {
            ValidatedFrame::Enu => self
                .vehicles
                .iter()
                .map(|v| finite_pair(v.fix - tau))
                .collect(),
            ValidatedFrame::Wgs84 { plane, fix_up_m } => self
                .vehicles
                .iter()
                .zip(fix_up_m)
                .map(|(v, up)| {
                    let enu = Vector3::new(v.fix.x - tau.x, v.fix.y - tau.y, *up);
                    let geo = plane.to_geodetic(&enu);
                    finite_pair(Vector2::new(geo.lat_deg, geo.lon_deg))
                })
                .collect(),
        }
    }
}

impl ValidatedFrame {
    fn name(&self) -> CoordinateFrame {
        match self {
            ValidatedFrame::Enu => CoordinateFrame::Enu,
            ValidatedFrame::Wgs84 { .. } => CoordinateFrame::Wgs84,
        }
    }
}

/// `[lat, lon]` at the origin's height → ENU metres, checked against
/// [`MAX_WGS84_DISTANCE_M`].
fn to_plane(
    plane: &LocalTangentPlane,
    lat_lon: [f64; 2],
    what: &str,
) -> Result<Vector3<f64>, ApiError> {
    let origin = plane.origin();
    let hint = || match swap_hint(&origin, lat_lon, MAX_WGS84_DISTANCE_M) {
        Some(distance_m) => format!(
            "; read as [longitude, latitude] it would be {distance_m:.0} m from origin, so \
             latitude and longitude look exchanged in it or in the origin: positions are \
             [latitude, longitude], the origin is {{\"lat\", \"lon\"}}"
        ),
        None => String::new(),
    };
    let position = Geodetic::new(lat_lon[0], lat_lon[1], origin.height_m, what).map_err(|e| {
        let api = ApiError::from(e);
        ApiError::unprocessable(api.code, format!("{}{}", api.message, hint()))
    })?;
    let enu = plane.to_enu(&position);
    let distance = enu.norm();
    if distance.is_nan() || distance > MAX_WGS84_DISTANCE_M {
        let advice = match hint() {
            h if h.is_empty() => "; give an origin near the vehicles".to_string(),
            h => h,
        };
        return Err(ApiError::unprocessable(
            "too_far_from_origin",
            format!(
                "{what} is {distance:.0} m from origin, more than {MAX_WGS84_DISTANCE_M} m{advice}"
            ),
        ));
    }
    Ok(enu)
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
