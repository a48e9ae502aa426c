//! The coordinate frame of an estimate's positions: local east/north metres as given, or
//! WGS84 degrees mapped to the east/north tangent plane at an origin and back.

use std::fmt;

use nalgebra::{Vector2, Vector3};

use super::{FieldPath, InputError, RawOrigin, RawVehicle, MAX_WGS84_DISTANCE_M};
use crate::geodesy::hints::{looks_like_degrees, swap_hint, DEGREE_SPREAD};
use crate::geodesy::{Geodetic, LocalTangentPlane};

/// The frame names a request may give.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum FrameName {
    Enu,
    Wgs84,
}

impl FrameName {
    /// `None` is `enu`.
    pub(super) fn parse(name: Option<&str>) -> Result<Self, InputError> {
        match name {
            None | Some("enu") => Ok(FrameName::Enu),
            Some("wgs84") => Ok(FrameName::Wgs84),
            Some(other) => Err(InputError::UnknownFrame {
                name: other.to_string(),
            }),
        }
    }
}

/// The validated frame of an estimate.
#[derive(Debug, Clone)]
pub enum Frame {
    /// `[east, north]` metres in a local frame of the caller's choice.
    Enu,
    /// `[latitude, longitude]` degrees, mapped to the tangent plane at the origin. Each fix's
    /// up coordinate in the plane is kept, so that corrected fixes map back to the input's
    /// height: a zero correction round-trips exactly.
    Wgs84 {
        plane: LocalTangentPlane,
        fix_up_m: Vec<f64>,
    },
}

/// The tangent plane of `frame`, checking that `origin` is given exactly when the frame is
/// `wgs84`.
pub(super) fn plane(
    frame: FrameName,
    origin: Option<RawOrigin>,
) -> Result<Option<LocalTangentPlane>, InputError> {
    match (frame, origin) {
        (FrameName::Enu, None) => Ok(None),
        (FrameName::Enu, Some(_)) => Err(InputError::NotApplicable {
            path: FieldPath::root("origin"),
            when: "with \"frame\": \"wgs84\"",
        }),
        (FrameName::Wgs84, None) => Err(InputError::MissingOrigin),
        (FrameName::Wgs84, Some(origin)) => {
            let height_m = origin.height_m.unwrap_or(0.0);
            let origin =
                Geodetic::new(origin.lat, origin.lon, height_m, "origin").map_err(|source| {
                    InputError::Position {
                        path: FieldPath::root("origin"),
                        source,
                        hint: String::new(),
                    }
                })?;
            Ok(Some(LocalTangentPlane::new(origin)))
        }
    }
}

/// `[lat, lon]` at the origin's height → ENU metres, at most [`MAX_WGS84_DISTANCE_M`] from
/// the origin (the tangent plane is a local approximation; V2V groups span a few km).
pub(super) fn to_plane(
    plane: &LocalTangentPlane,
    lat_lon: [f64; 2],
    path: FieldPath,
) -> Result<Vector3<f64>, InputError> {
    let origin = plane.origin();
    let hint = || match swap_hint(&origin, lat_lon, MAX_WGS84_DISTANCE_M) {
        Some(distance_m) => format!(
            "; read as [longitude, latitude] it would be {distance_m:.0} m from origin, so \
             latitude and longitude look exchanged in it or in the origin: positions are \
             [latitude, longitude], the origin is {{\"lat\", \"lon\"}}"
        ),
        None => String::new(),
    };
    let position = Geodetic::new(lat_lon[0], lat_lon[1], origin.height_m, path.as_str()).map_err(
        |source| InputError::Position {
            path: path.clone(),
            source,
            hint: hint(),
        },
    )?;
    let enu = plane.to_enu(&position);
    let distance_m = enu.norm();
    if distance_m.is_nan() || distance_m > MAX_WGS84_DISTANCE_M {
        let advice = match hint() {
            h if h.is_empty() => "; give an origin near the vehicles".to_string(),
            h => h,
        };
        return Err(InputError::TooFarFromOrigin {
            path,
            distance_m,
            advice,
        });
    }
    Ok(enu)
}

impl Frame {
    /// `x_i − τ` for every fix (local east/north metres), in this frame: `[east, north]`
    /// metres, or `[latitude, longitude]` degrees at the fix's own height.
    pub fn corrected(&self, fixes: &[Vector2<f64>], tau: Vector2<f64>) -> Vec<Vector2<f64>> {
        match self {
            Frame::Enu => fixes.iter().map(|fix| fix - tau).collect(),
            Frame::Wgs84 { plane, fix_up_m } => fixes
                .iter()
                .zip(fix_up_m)
                .map(|(fix, up)| {
                    let enu = Vector3::new(fix.x - tau.x, fix.y - tau.y, *up);
                    let geo = plane.to_geodetic(&enu);
                    Vector2::new(geo.lat_deg, geo.lon_deg)
                })
                .collect(),
        }
    }
}

/// A likely mistake in an input that was estimated anyway.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputWarning {
    /// Every fix and lane point looks like `[latitude, longitude]` degrees, but the frame is
    /// `enu` (see [`crate::geodesy::hints::looks_like_degrees`]).
    LooksLikeWgs84,
}

impl InputWarning {
    /// Stable machine-readable code.
    pub fn code(&self) -> &'static str {
        match self {
            InputWarning::LooksLikeWgs84 => "looks_like_wgs84",
        }
    }
}

impl fmt::Display for InputWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputWarning::LooksLikeWgs84 => write!(
                f,
                "every fix and lane_point looks like [latitude, longitude] in degrees, but the \
                 frame is enu (metres, the default when \"frame\" is absent), so the vehicles \
                 were taken to lie within {DEGREE_SPREAD} m of each other; for WGS84 positions \
                 send \"frame\": \"wgs84\" and an \"origin\""
            ),
        }
    }
}

/// [`InputWarning::LooksLikeWgs84`] for at least two `enu` vehicles that look like degrees.
pub(super) fn degrees_warning(vehicles: &[RawVehicle]) -> Option<InputWarning> {
    let points: Vec<[f64; 2]> = vehicles
        .iter()
        .flat_map(|v| [v.fix, v.lane_point])
        .collect();
    (vehicles.len() >= 2 && looks_like_degrees(&points)).then_some(InputWarning::LooksLikeWgs84)
}
