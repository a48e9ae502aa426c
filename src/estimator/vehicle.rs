//! A validated vehicle report.

use nalgebra::Vector2;

use super::EstimatorError;

/// Bounds on input values. Beyond them coordinates are taken as absurd rather than computed
/// with, since f64 geometry loses all metre-level precision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleLimits {
    /// Largest accepted |coordinate| of `fix` and `lane_point`, in metres (default 1e7 m,
    /// beyond any local tangent plane on Earth).
    pub max_abs_coordinate_m: f64,
    /// Largest accepted half-width and sigma, in metres (default 1e4 m).
    pub max_length_m: f64,
}

impl Default for VehicleLimits {
    fn default() -> Self {
        Self {
            max_abs_coordinate_m: 1e7,
            max_length_m: 1e4,
        }
    }
}

/// One vehicle's report, validated: the only way to build one is [`Vehicle::from_report`]
/// (or a method of an existing `Vehicle` that keeps its invariants), so every `Vehicle` has
/// finite `fix`, `lane_point`, `half_width` and `sigma`, a unit `normal` (`||n|² − 1| <=`
/// [`UNIT_NORMAL_TOLERANCE`]), `half_width > 0` and `sigma >= 0`. The range bounds of
/// [`VehicleLimits`] hold for the limits it was built with (not for a widened or moved copy).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// GNSS fix `x_i`, metres, local east/north.
    fix: Vector2<f64>,
    /// A point `p_i` on the lane centre line, metres, local east/north.
    lane_point: Vector2<f64>,
    /// The lane's outward unit normal `n_i` (normalised from the input).
    normal: Vector2<f64>,
    /// Lane half-width `w_i`, metres.
    half_width: f64,
    /// Standard deviation of the composite non-common error projected on `n_i`, metres.
    sigma: f64,
    /// When true the lane is a strip: both `±(x_i − τ − p_i)·n_i < w_i` hold.
    two_sided: bool,
}

/// How far `|n|²` may be from 1 for [`Vehicle::with_normal`]: 1e-12, far above the rounding
/// of a computed unit vector (a few 1e-16) and far below any real lack of normalisation.
pub const UNIT_NORMAL_TOLERANCE: f64 = 1e-12;

/// One vehicle's report before validation, in the local east/north frame (metres): the
/// argument of [`Vehicle::from_report`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleReport {
    /// GNSS fix `x_i`, metres.
    pub fix: [f64; 2],
    /// A point `p_i` on the lane centre line, metres.
    pub lane_point: [f64; 2],
    /// The lane's outward normal `n_i`, any non-zero length.
    pub normal: [f64; 2],
    /// Lane half-width `w_i`, metres, > 0.
    pub half_width: f64,
    /// Standard deviation of the non-common error along `n_i`, metres, >= 0.
    pub sigma: f64,
    /// When true the lane is a strip: both `±(x_i − τ − p_i)·n_i < w_i` hold.
    pub two_sided: bool,
}

impl Vehicle {
    /// Validates and normalises one report: every value finite, `|fix|` and `|lane_point|`
    /// components within [`VehicleLimits::max_abs_coordinate_m`], `0 < half_width` and
    /// `0 <= sigma`, both within [`VehicleLimits::max_length_m`], and a normal of non-zero
    /// finite length (divided by it). The checks run in that order and the first failure is
    /// returned; `index` is used in error messages only.
    pub fn from_report(
        index: usize,
        report: &VehicleReport,
        limits: &VehicleLimits,
    ) -> Result<Self, EstimatorError> {
        let VehicleReport {
            fix,
            lane_point,
            normal,
            half_width,
            sigma,
            two_sided,
        } = *report;
        let finite = |field: &'static str, values: &[f64]| {
            if values.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(EstimatorError::NonFinite { index, field })
            }
        };
        finite("fix", &fix)?;
        finite("lane_point", &lane_point)?;
        finite("normal", &normal)?;
        finite("half_width", &[half_width])?;
        finite("sigma", &[sigma])?;
        for (field, values) in [("fix", fix), ("lane_point", lane_point)] {
            for value in values {
                if value.abs() > limits.max_abs_coordinate_m {
                    return Err(EstimatorError::OutOfRange {
                        index,
                        field,
                        value,
                        limit: limits.max_abs_coordinate_m,
                    });
                }
            }
        }
        if half_width <= 0.0 {
            return Err(EstimatorError::NonPositiveHalfWidth {
                index,
                value: half_width,
            });
        }
        if sigma < 0.0 {
            return Err(EstimatorError::NegativeSigma {
                index,
                value: sigma,
            });
        }
        for (field, value) in [("half_width", half_width), ("sigma", sigma)] {
            if value > limits.max_length_m {
                return Err(EstimatorError::OutOfRange {
                    index,
                    field,
                    value,
                    limit: limits.max_length_m,
                });
            }
        }
        let raw = Vector2::new(normal[0], normal[1]);
        // hypot-style norm: no overflow for huge components, no underflow for tiny ones.
        let length = normal[0].hypot(normal[1]);
        if !(length > 0.0) || !length.is_finite() {
            return Err(EstimatorError::ZeroNormal { index });
        }
        Ok(Self {
            fix: Vector2::new(fix[0], fix[1]),
            lane_point: Vector2::new(lane_point[0], lane_point[1]),
            normal: raw / length,
            half_width,
            sigma,
            two_sided,
        })
    }

    /// The report this vehicle was built from, with the normal as normalised: change a field
    /// and pass it to [`Vehicle::from_report`] again for a moved or rotated copy.
    pub fn to_report(&self) -> VehicleReport {
        VehicleReport {
            fix: [self.fix.x, self.fix.y],
            lane_point: [self.lane_point.x, self.lane_point.y],
            normal: [self.normal.x, self.normal.y],
            half_width: self.half_width,
            sigma: self.sigma,
            two_sided: self.two_sided,
        }
    }

    /// This vehicle with its lane widened by `extra_half_width_m` on each side:
    /// `w_i + extra`. `None` unless `extra` is finite and `>= 0` and the sum is finite, so the
    /// result keeps every invariant of a `Vehicle` (not the [`VehicleLimits`] bounds: a widened
    /// lane may be wider than `max_length_m`).
    pub fn widened(&self, extra_half_width_m: f64) -> Option<Self> {
        let half_width = self.half_width + extra_half_width_m;
        (extra_half_width_m >= 0.0 && half_width.is_finite()).then_some(Self {
            half_width,
            ..*self
        })
    }

    /// This vehicle on a lane with the unit normal `normal` instead. `None` unless `normal`
    /// is finite with `||n|² − 1| <=` [`UNIT_NORMAL_TOLERANCE`]. It is used as given, not
    /// normalised again, so a normal computed as `(sin a, cos a)` costs no square root. A loop
    /// over many normals builds each vehicle this way from one validated vehicle.
    #[inline]
    pub fn with_normal(&self, normal: Vector2<f64>) -> Option<Self> {
        ((normal.norm_squared() - 1.0).abs() <= UNIT_NORMAL_TOLERANCE)
            .then_some(Self { normal, ..*self })
    }

    /// This vehicle with its fix at `fix` (metres, local east/north). `None` unless both
    /// components are finite. The [`VehicleLimits`] range is not checked again.
    #[inline]
    pub fn with_fix(&self, fix: Vector2<f64>) -> Option<Self> {
        (fix.x.is_finite() && fix.y.is_finite()).then_some(Self { fix, ..*self })
    }

    /// GNSS fix `x_i`, metres, local east/north.
    #[inline]
    pub fn fix(&self) -> Vector2<f64> {
        self.fix
    }

    /// A point `p_i` on the lane centre line, metres, local east/north.
    #[inline]
    pub fn lane_point(&self) -> Vector2<f64> {
        self.lane_point
    }

    /// The lane's outward unit normal `n_i`.
    #[inline]
    pub fn normal(&self) -> Vector2<f64> {
        self.normal
    }

    /// Lane half-width `w_i`, metres, > 0.
    #[inline]
    pub fn half_width(&self) -> f64 {
        self.half_width
    }

    /// Standard deviation `σ_i` of the composite non-common error projected on `n_i`, metres,
    /// >= 0.
    #[inline]
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// True when the lane is a strip: both `±(x_i − τ − p_i)·n_i < w_i` hold.
    #[inline]
    pub fn two_sided(&self) -> bool {
        self.two_sided
    }

    /// Signed offset of the fix from the lane centre along the normal, `d_i = (x_i − p_i)·n_i`.
    #[inline]
    pub fn offset(&self) -> f64 {
        (self.fix - self.lane_point).dot(&self.normal)
    }
}
