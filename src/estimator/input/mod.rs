//! The input of an estimate, validated once, by construction.
//!
//! [`EstimateInput::parse`] takes a [`RawEstimate`] (what a caller sent, field by field, with
//! nothing checked) and returns either an [`EstimateInput`], which every estimator accepts as
//! it is, or the first problem found as an [`InputError`] naming the field
//! (`vehicles[3].half_width`). This module owns the input limits; a [`Vehicle`] validates
//! itself in [`Vehicle::from_report`], and the estimators check only their own bounds (the
//! weighted posterior's prior, ε and smallest half-width).
//!
//! Checks run in a fixed order, so equal inputs fail with equal errors: method, frame,
//! vehicle count, the method's settings (and fields given for another method), the origin,
//! then each vehicle in order (its positions, then [`Vehicle::from_report`]), and last, for
//! `weighted`, the posterior's smallest half-width
//! ([`crate::estimator::weighted::MIN_HALF_WIDTH_M`]).

mod error;
mod frame;
mod params;

pub use error::{FieldPath, InputError};
pub use frame::{Frame, InputWarning};

use crate::estimator::particle::ParticleParams;
use crate::estimator::weighted::{WeightedParams, MIN_HALF_WIDTH_M};
use crate::estimator::{EstimatorError, Vehicle, VehicleLimits, VehicleReport};
use frame::FrameName;

/// Default `sigma`, metres: σ² = 0.5 m², the non-common error variance of the paper's
/// accuracy maps (section 4), so σ = √0.5 ≈ 0.7071 m.
pub const DEFAULT_SIGMA_M: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Most particles accepted for method `particle`.
pub const MAX_PARTICLES: usize = 100_000;
/// Most particle-vehicle weight evaluations (particles × vehicles) in one estimate.
pub const MAX_PARTICLE_EVALUATIONS: usize = 50_000_000;

/// Largest accepted distance of a WGS84 position from the origin, metres. The tangent plane
/// is a local approximation; V2V groups span a few kilometres.
pub const MAX_WGS84_DISTANCE_M: f64 = 100_000.0;

/// The method names, in the order error messages list them; `None` is `centroid`.
pub const METHOD_NAMES: [&str; 3] = ["centroid", "weighted", "particle"];

/// The methods a request may name, in [`METHOD_NAMES`] order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MethodName {
    Centroid,
    Weighted,
    Particle,
}

impl MethodName {
    /// `None` is `centroid`.
    fn parse(name: Option<&str>) -> Result<Self, InputError> {
        let all = [
            MethodName::Centroid,
            MethodName::Weighted,
            MethodName::Particle,
        ];
        let name = name.unwrap_or(METHOD_NAMES[0]);
        METHOD_NAMES
            .iter()
            .zip(all)
            .find(|(n, _)| **n == name)
            .map(|(_, kind)| kind)
            .ok_or_else(|| InputError::UnknownMethod {
                name: name.to_string(),
            })
    }
}

/// An estimate as sent: every field optional where the caller may omit it, nothing checked.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RawEstimate {
    /// One of [`METHOD_NAMES`]; `None` is `centroid`.
    pub method: Option<String>,
    /// `enu` or `wgs84`; `None` is `enu`.
    pub frame: Option<String>,
    /// Origin of the tangent plane; required for `wgs84`, refused otherwise.
    pub origin: Option<RawOrigin>,
    pub vehicles: Vec<RawVehicle>,
    /// `weighted` only.
    pub prior: Option<RawPrior>,
    /// `weighted` only: the request-wide ε.
    pub outlier_probability: Option<f64>,
    /// `particle` only.
    pub particle: Option<RawParticle>,
}

/// One vehicle as sent, in the request's frame (`enu` metres or `wgs84` `[lat, lon]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawVehicle {
    pub fix: [f64; 2],
    pub lane_point: [f64; 2],
    /// Outward normal, `[east, north]` components in every frame.
    pub normal: [f64; 2],
    /// Metres.
    pub half_width: f64,
    /// Metres; `None` is [`DEFAULT_SIGMA_M`].
    pub sigma: Option<f64>,
    /// `None` is one-sided (paper eq. 2).
    pub two_sided: Option<bool>,
    /// `weighted` only: this vehicle's ε.
    pub outlier_probability: Option<f64>,
}

/// The WGS84 origin of the tangent plane as sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawOrigin {
    pub lat: f64,
    pub lon: f64,
    /// Ellipsoidal height, metres; `None` is 0.
    pub height_m: Option<f64>,
}

/// The weighted posterior's prior as sent; `None` fields keep [`WeightedParams`]' defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawPrior {
    pub mean: Option<[f64; 2]>,
    pub std_m: Option<f64>,
}

/// The particle baseline's settings as sent; `None` fields keep [`ParticleParams`]' defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawParticle {
    pub particles: Option<usize>,
    pub center: Option<[f64; 2]>,
    pub half_width_m: Option<f64>,
    pub seed: Option<u64>,
}

/// The estimator to run, with its validated settings.
#[derive(Debug, Clone, PartialEq)]
pub enum Method {
    /// Centroid of Ω (paper eq. 7).
    Centroid,
    /// The weighted posterior mean.
    Weighted(WeightedParams),
    /// The paper's particle baseline (section 4.2).
    Particle(ParticleParams),
}

/// A valid estimate input: 1 to the configured number of validated vehicles in the local
/// east/north frame, the method's settings, and the frame to answer in.
#[derive(Debug, Clone)]
pub struct EstimateInput {
    method: Method,
    frame: Frame,
    vehicles: Vec<Vehicle>,
    warnings: Vec<InputWarning>,
}

impl EstimateInput {
    /// Validates every field of `raw`; the first problem found is returned. `max_vehicles`
    /// is the configured largest group.
    pub fn parse(raw: RawEstimate, max_vehicles: usize) -> Result<Self, InputError> {
        let kind = MethodName::parse(raw.method.as_deref())?;
        let frame = FrameName::parse(raw.frame.as_deref())?;
        let count = raw.vehicles.len();
        let vehicles_path = || FieldPath::root("vehicles");
        if count == 0 {
            return Err(InputError::Estimator {
                path: vehicles_path(),
                source: EstimatorError::NoVehicles,
            });
        }
        if count > max_vehicles {
            return Err(InputError::Estimator {
                path: vehicles_path(),
                source: EstimatorError::TooManyVehicles {
                    count,
                    limit: max_vehicles,
                },
            });
        }
        let method = Self::settings(kind, &raw)?;
        let plane = frame::plane(frame, raw.origin)?;
        let warnings = match frame {
            FrameName::Enu => frame::degrees_warning(&raw.vehicles).into_iter().collect(),
            FrameName::Wgs84 => Vec::new(),
        };
        let limits = VehicleLimits::default();
        let mut vehicles = Vec::with_capacity(count);
        let mut fix_up_m = Vec::new();
        for (index, report) in raw.vehicles.iter().enumerate() {
            let (fix, lane_point) = match &plane {
                None => (report.fix, report.lane_point),
                Some(plane) => {
                    let fix = frame::to_plane(plane, report.fix, FieldPath::vehicle(index, "fix"))?;
                    let lane = frame::to_plane(
                        plane,
                        report.lane_point,
                        FieldPath::vehicle(index, "lane_point"),
                    )?;
                    fix_up_m.push(fix.z);
                    ([fix.x, fix.y], [lane.x, lane.y])
                }
            };
            let report = VehicleReport {
                fix,
                lane_point,
                normal: report.normal,
                half_width: report.half_width,
                sigma: report.sigma.unwrap_or(DEFAULT_SIGMA_M),
                two_sided: report.two_sided.unwrap_or(false),
            };
            let vehicle = Vehicle::from_report(index, &report, &limits)
                .map_err(|source| InputError::vehicle(index, source))?;
            vehicles.push(vehicle);
        }
        if matches!(method, Method::Weighted(_)) {
            if let Some(index) = vehicles
                .iter()
                .position(|v| v.half_width() < MIN_HALF_WIDTH_M)
            {
                let value = vehicles[index].half_width();
                let source = EstimatorError::HalfWidthTooSmall {
                    index,
                    value,
                    min: MIN_HALF_WIDTH_M,
                };
                return Err(InputError::vehicle(index, source));
            }
        }
        let frame = match plane {
            None => Frame::Enu,
            Some(plane) => Frame::Wgs84 { plane, fix_up_m },
        };
        Ok(Self {
            method,
            frame,
            vehicles,
            warnings,
        })
    }

    /// The settings of method `kind`, refusing the fields of the other methods.
    fn settings(kind: MethodName, raw: &RawEstimate) -> Result<Method, InputError> {
        let not_applicable =
            |path: FieldPath, when: &'static str| Err(InputError::NotApplicable { path, when });
        if kind != MethodName::Particle && raw.particle.is_some() {
            return not_applicable(FieldPath::root("particle"), "to method \"particle\"");
        }
        // The particle settings are checked before the weighted-only fields are refused.
        let particle = match kind {
            MethodName::Particle => Some(params::particle(raw.particle, raw.vehicles.len())?),
            MethodName::Weighted => {
                let params = params::weighted(raw.prior, raw.outlier_probability, &raw.vehicles)?;
                return Ok(Method::Weighted(params));
            }
            MethodName::Centroid => None,
        };
        let weighted_only = "to method \"weighted\"";
        if raw.prior.is_some() {
            return not_applicable(FieldPath::root("prior"), weighted_only);
        }
        if raw.outlier_probability.is_some() {
            return not_applicable(FieldPath::root("outlier_probability"), weighted_only);
        }
        if let Some(i) = raw
            .vehicles
            .iter()
            .position(|v| v.outlier_probability.is_some())
        {
            return not_applicable(FieldPath::vehicle(i, "outlier_probability"), weighted_only);
        }
        Ok(particle.map_or(Method::Centroid, Method::Particle))
    }

    /// The estimator to run and its settings.
    pub fn method(&self) -> &Method {
        &self.method
    }

    /// The frame to answer in.
    pub fn frame(&self) -> &Frame {
        &self.frame
    }

    /// The validated vehicles, in input order, local east/north metres.
    pub fn vehicles(&self) -> &[Vehicle] {
        &self.vehicles
    }

    /// Likely mistakes that did not stop the estimate.
    pub fn warnings(&self) -> &[InputWarning] {
        &self.warnings
    }

    /// `x_i − τ` for every vehicle, in the input's frame (see [`Frame::corrected`]).
    pub fn corrected(&self, tau: nalgebra::Vector2<f64>) -> Vec<nalgebra::Vector2<f64>> {
        let fixes: Vec<_> = self.vehicles.iter().map(|v| v.fix()).collect();
        self.frame.corrected(&fixes, tau)
    }
}

#[cfg(test)]
mod tests;
