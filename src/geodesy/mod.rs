//! WGS84 geodetic coordinates ↔ Earth-centred Earth-fixed (ECEF) ↔ a local east/north/up
//! (ENU) tangent plane, with the exact ellipsoid formulas (no spherical approximation, no
//! series truncation).
//!
//! Units and frames:
//! - geodetic: latitude and longitude in degrees (WGS84 ellipsoid, north and east positive),
//!   ellipsoidal height in metres;
//! - ECEF: metres, x towards (0°, 0°), z towards the north pole;
//! - ENU: metres east, north and up in the tangent plane at an origin.
//!
//! Geodetic → ECEF is closed form. ECEF → geodetic uses Vermeille's closed-form solution
//! (H. Vermeille, *Direct transformation from geocentric coordinates to geodetic
//! coordinates*, J. Geodesy 76, 2002), which is exact up to rounding for every point outside
//! a small region around the Earth's centre.

pub mod hints;

use nalgebra::{Matrix3, Vector3};

/// WGS84 semi-major axis `a`, metres.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening `f`.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS84 first eccentricity squared `e² = f (2 − f)`.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// WGS84 semi-minor axis `b = a (1 − f)`, metres.
pub const WGS84_B: f64 = WGS84_A * (1.0 - WGS84_F);

/// Largest accepted |ellipsoidal height|, metres: far above aircraft altitudes, far below
/// the distance at which the tangent plane would be meaningless.
pub const MAX_ABS_HEIGHT_M: f64 = 1.0e5;

/// Invalid geodetic input. Each variant has a stable [`GeodesyError::code`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeodesyError {
    #[error("{what}: latitude must be a finite number of degrees in [-90, 90], got {value}")]
    InvalidLatitude { what: String, value: f64 },
    #[error("{what}: longitude must be a finite number of degrees in [-180, 180], got {value}")]
    InvalidLongitude { what: String, value: f64 },
    #[error(
        "{what}: height must be a finite number of metres with |h| <= {MAX_ABS_HEIGHT_M:e}, got {value}"
    )]
    InvalidHeight { what: String, value: f64 },
}

impl GeodesyError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            GeodesyError::InvalidLatitude { .. } => "invalid_latitude",
            GeodesyError::InvalidLongitude { .. } => "invalid_longitude",
            GeodesyError::InvalidHeight { .. } => "invalid_height",
        }
    }
}

/// A WGS84 geodetic position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    /// Latitude, degrees north, in [-90, 90].
    pub lat_deg: f64,
    /// Longitude, degrees east, in [-180, 180].
    pub lon_deg: f64,
    /// Height above the ellipsoid, metres.
    pub height_m: f64,
}

impl Geodetic {
    /// Validates a position. `what` names it in error messages (e.g. `"vehicle 3 fix"`).
    pub fn new(
        lat_deg: f64,
        lon_deg: f64,
        height_m: f64,
        what: &str,
    ) -> Result<Self, GeodesyError> {
        if !(lat_deg.is_finite() && (-90.0..=90.0).contains(&lat_deg)) {
            return Err(GeodesyError::InvalidLatitude {
                what: what.to_string(),
                value: lat_deg,
            });
        }
        if !(lon_deg.is_finite() && (-180.0..=180.0).contains(&lon_deg)) {
            return Err(GeodesyError::InvalidLongitude {
                what: what.to_string(),
                value: lon_deg,
            });
        }
        if !(height_m.is_finite() && height_m.abs() <= MAX_ABS_HEIGHT_M) {
            return Err(GeodesyError::InvalidHeight {
                what: what.to_string(),
                value: height_m,
            });
        }
        Ok(Self {
            lat_deg,
            lon_deg,
            height_m,
        })
    }
}

/// Prime-vertical radius of curvature `N(φ) = a / sqrt(1 − e² sin²φ)`, metres.
pub fn prime_vertical_radius_m(lat_rad: f64) -> f64 {
    let s = lat_rad.sin();
    WGS84_A / (1.0 - WGS84_E2 * s * s).sqrt()
}

/// Geodetic → ECEF, metres:
/// `x = (N + h) cosφ cosλ`, `y = (N + h) cosφ sinλ`, `z = (N (1 − e²) + h) sinφ`.
pub fn geodetic_to_ecef(position: &Geodetic) -> Vector3<f64> {
    let lat = position.lat_deg.to_radians();
    let lon = position.lon_deg.to_radians();
    let n = prime_vertical_radius_m(lat);
    let h = position.height_m;
    Vector3::new(
        (n + h) * lat.cos() * lon.cos(),
        (n + h) * lat.cos() * lon.sin(),
        (n * (1.0 - WGS84_E2) + h) * lat.sin(),
    )
}

/// ECEF (metres) → geodetic, by Vermeille's closed form. Accurate to rounding (≈1e-9 m) for points within a few hundred kilometres of
/// the ellipsoid surface.
pub fn ecef_to_geodetic(ecef: &Vector3<f64>) -> Geodetic {
    let (x, y, z) = (ecef.x, ecef.y, ecef.z);
    let a2 = WGS84_A * WGS84_A;
    let e4 = WGS84_E2 * WGS84_E2;
    let rho = x.hypot(y);
    let p = rho * rho / a2;
    let q = (1.0 - WGS84_E2) / a2 * z * z;
    let r = (p + q - e4) / 6.0;
    let s = e4 * p * q / (4.0 * r * r * r);
    let t = (1.0 + s + (s * (2.0 + s)).sqrt()).cbrt();
    let u = r * (1.0 + t + 1.0 / t);
    let v = (u * u + e4 * q).sqrt();
    let w = WGS84_E2 * (u + v - q) / (2.0 * v);
    let k = (u + v + w * w).sqrt() - w;
    let d = k * rho / (k + WGS84_E2);
    let lat = 2.0 * z.atan2(d + d.hypot(z));
    let lon = y.atan2(x);
    let (sin_lat, cos_lat) = lat.sin_cos();
    let n = prime_vertical_radius_m(lat);
    // h from whichever of ρ and z is better conditioned at this latitude.
    let height = if cos_lat.abs() > 0.5 {
        rho / cos_lat - n
    } else {
        z / sin_lat - n * (1.0 - WGS84_E2)
    };
    Geodetic {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        height_m: height,
    }
}

/// The local east/north/up tangent plane at an origin on the WGS84 ellipsoid.
///
/// `enu = R (ecef − ecef(origin))` with rows
/// `east = (−sinλ, cosλ, 0)`, `north = (−sinφ cosλ, −sinφ sinλ, cosφ)`,
/// `up = (cosφ cosλ, cosφ sinλ, sinφ)`, where φ, λ are the origin's latitude and longitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalTangentPlane {
    origin: Geodetic,
    origin_ecef: Vector3<f64>,
    /// Rows: east, north, up unit vectors in ECEF.
    ecef_to_enu: Matrix3<f64>,
}

impl LocalTangentPlane {
    /// The tangent plane at `origin`.
    pub fn new(origin: Geodetic) -> Self {
        let (sin_lat, cos_lat) = origin.lat_deg.to_radians().sin_cos();
        let (sin_lon, cos_lon) = origin.lon_deg.to_radians().sin_cos();
        let ecef_to_enu = Matrix3::new(
            -sin_lon,
            cos_lon,
            0.0,
            -sin_lat * cos_lon,
            -sin_lat * sin_lon,
            cos_lat,
            cos_lat * cos_lon,
            cos_lat * sin_lon,
            sin_lat,
        );
        Self {
            origin,
            origin_ecef: geodetic_to_ecef(&origin),
            ecef_to_enu,
        }
    }

    /// The origin of the plane.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// ECEF (metres) → ENU (metres east, north, up).
    pub fn ecef_to_enu(&self, ecef: &Vector3<f64>) -> Vector3<f64> {
        self.ecef_to_enu * (ecef - self.origin_ecef)
    }

    /// ENU (metres) → ECEF (metres). The rotation is orthonormal, so its inverse is its
    /// transpose.
    pub fn enu_to_ecef(&self, enu: &Vector3<f64>) -> Vector3<f64> {
        self.ecef_to_enu.transpose() * enu + self.origin_ecef
    }

    /// Geodetic → ENU, metres.
    pub fn to_enu(&self, position: &Geodetic) -> Vector3<f64> {
        self.ecef_to_enu(&geodetic_to_ecef(position))
    }

    /// ENU (metres) → geodetic.
    pub fn to_geodetic(&self, enu: &Vector3<f64>) -> Geodetic {
        ecef_to_geodetic(&self.enu_to_ecef(enu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn geo(lat: f64, lon: f64, h: f64) -> Geodetic {
        Geodetic::new(lat, lon, h, "test").unwrap()
    }

    fn assert_close(got: Vector3<f64>, expected: Vector3<f64>, tol: f64) {
        assert!(
            (got - expected).norm() <= tol,
            "got {got:?}, expected {expected:?}, |diff| = {}",
            (got - expected).norm()
        );
    }

    /// Points whose ECEF coordinates follow from the ellipsoid's definition alone.
    #[test]
    fn ecef_of_points_on_the_axes() {
        assert_close(
            geodetic_to_ecef(&geo(0.0, 0.0, 0.0)),
            Vector3::new(WGS84_A, 0.0, 0.0),
            1e-9,
        );
        assert_close(
            geodetic_to_ecef(&geo(0.0, 90.0, 0.0)),
            Vector3::new(0.0, WGS84_A, 0.0),
            1e-9,
        );
        assert_close(
            geodetic_to_ecef(&geo(0.0, 180.0, 100.0)),
            Vector3::new(-WGS84_A - 100.0, 0.0, 0.0),
            1e-8,
        );
        assert_close(
            geodetic_to_ecef(&geo(90.0, 0.0, 0.0)),
            Vector3::new(0.0, 0.0, 6_356_752.314_245_179),
            1e-6,
        );
        assert_close(
            geodetic_to_ecef(&geo(-90.0, 45.0, 10.0)),
            Vector3::new(0.0, 0.0, -6_356_762.314_245_179),
            1e-6,
        );
    }

    /// At latitude 45° the surface point satisfies the ellipse equation x²/a² + z²/b² = 1 and
    /// the surface normal there makes 45° with the equator: the ellipse normal at (x, z) is
    /// (x/a², z/b²), so z/x = b²/a² = 1 − e² at φ = 45°.
    #[test]
    fn surface_point_at_45_degrees_lies_on_the_ellipse_with_a_45_degree_normal() {
        let p = geodetic_to_ecef(&geo(45.0, 0.0, 0.0));
        let ellipse = (p.x / WGS84_A).powi(2) + (p.z / WGS84_B).powi(2);
        assert!((ellipse - 1.0).abs() < 1e-15, "x²/a² + z²/b² = {ellipse}");
        let normal_slope = (p.z / (WGS84_B * WGS84_B)) / (p.x / (WGS84_A * WGS84_A));
        assert!((normal_slope - 1.0).abs() < 1e-13, "slope {normal_slope}");
        assert!(p.y.abs() < 1e-9);
    }

    /// A height h moves the point by h along the ellipsoid normal (the ENU up vector).
    #[test]
    fn height_moves_along_the_up_vector() {
        let base = geo(42.28, -83.74, 0.0);
        let plane = LocalTangentPlane::new(base);
        let raised = plane.to_enu(&geo(42.28, -83.74, 250.0));
        assert_close(raised, Vector3::new(0.0, 0.0, 250.0), 1e-8);
    }

    /// For small offsets the ENU coordinates are the arc lengths along the meridian
    /// (radius M = a(1 − e²)/(1 − e² sin²φ)^{3/2}) and the parallel (radius N cosφ); the
    /// chord-vs-arc and curvature differences are below (10 m)²/R ≈ 2e-5 m.
    #[test]
    fn small_offsets_match_the_radii_of_curvature() {
        let (lat, lon) = (42.2808_f64, -83.7430_f64);
        let plane = LocalTangentPlane::new(geo(lat, lon, 0.0));
        let phi = lat.to_radians();
        let m = WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * phi.sin().powi(2)).powf(1.5);
        let n = prime_vertical_radius_m(phi);
        let dlat_deg = (10.0 / m).to_degrees();
        let dlon_deg = (10.0 / (n * phi.cos())).to_degrees();
        let north = plane.to_enu(&geo(lat + dlat_deg, lon, 0.0));
        assert!(
            (north.y - 10.0).abs() < 2e-5 && north.x.abs() < 2e-5,
            "{north:?}"
        );
        let east = plane.to_enu(&geo(lat, lon + dlon_deg, 0.0));
        assert!(
            (east.x - 10.0).abs() < 2e-5 && east.y.abs() < 2e-5,
            "{east:?}"
        );
    }

    /// Independent inverse: fixed-point iteration φ ← atan((z + e² N(φ) sinφ) / ρ), run to
    /// convergence (the textbook method, unrelated to Vermeille's closed form).
    fn iterative_geodetic(ecef: &Vector3<f64>) -> (f64, f64, f64) {
        let rho = ecef.x.hypot(ecef.y);
        let mut phi = ecef.z.atan2(rho * (1.0 - WGS84_E2));
        for _ in 0..100 {
            let n = prime_vertical_radius_m(phi);
            phi = (ecef.z + WGS84_E2 * n * phi.sin()).atan2(rho);
        }
        let n = prime_vertical_radius_m(phi);
        let h = if phi.cos().abs() > 0.5 {
            rho / phi.cos() - n
        } else {
            ecef.z / phi.sin() - n * (1.0 - WGS84_E2)
        };
        (phi.to_degrees(), ecef.y.atan2(ecef.x).to_degrees(), h)
    }

    #[test]
    fn inverse_matches_the_fixed_point_iteration() {
        for &(lat, lon, h) in &[
            (42.2808, -83.743, 260.0),
            (0.0, 0.0, 0.0),
            (-33.8688, 151.2093, 58.0),
            (89.9999, 10.0, -30.0),
            (-89.5, -170.0, 5000.0),
            (60.0, 179.9999, 1.0),
        ] {
            let ecef = geodetic_to_ecef(&geo(lat, lon, h));
            let got = ecef_to_geodetic(&ecef);
            let (lat_ref, lon_ref, h_ref) = iterative_geodetic(&ecef);
            assert!(
                (got.lat_deg - lat_ref).abs() < 1e-11,
                "{got:?} vs {lat_ref}"
            );
            assert!(
                (got.lon_deg - lon_ref).abs() < 1e-11,
                "{got:?} vs {lon_ref}"
            );
            assert!((got.height_m - h_ref).abs() < 1e-6, "{got:?} vs {h_ref}");
        }
    }

    #[test]
    fn poles_and_equator_invert_exactly() {
        let north_pole = ecef_to_geodetic(&Vector3::new(0.0, 0.0, WGS84_B + 12.0));
        assert!((north_pole.lat_deg - 90.0).abs() < 1e-12);
        assert!((north_pole.height_m - 12.0).abs() < 1e-6);
        let south_pole = ecef_to_geodetic(&Vector3::new(0.0, 0.0, -WGS84_B));
        assert!((south_pole.lat_deg + 90.0).abs() < 1e-12);
        assert!(south_pole.height_m.abs() < 1e-6);
        let equator = ecef_to_geodetic(&Vector3::new(0.0, -WGS84_A - 3.0, 0.0));
        assert!(equator.lat_deg.abs() < 1e-12);
        assert!((equator.lon_deg + 90.0).abs() < 1e-12);
        assert!((equator.height_m - 3.0).abs() < 1e-6);
    }

    #[test]
    fn invalid_positions_are_rejected_with_stable_codes() {
        let bad = [
            (90.0001, 0.0, 0.0, "invalid_latitude"),
            (f64::NAN, 0.0, 0.0, "invalid_latitude"),
            (0.0, -180.5, 0.0, "invalid_longitude"),
            (0.0, f64::INFINITY, 0.0, "invalid_longitude"),
            (0.0, 0.0, 2e5, "invalid_height"),
        ];
        for (lat, lon, h, code) in bad {
            let err = Geodetic::new(lat, lon, h, "p").unwrap_err();
            assert_eq!(err.code(), code, "{err}");
        }
    }

    /// The SPMD sentinel position (-89.999992, -180.0) is a valid coordinate and converts.
    #[test]
    fn sentinel_like_extremes_convert_without_nan() {
        let plane = LocalTangentPlane::new(geo(42.28, -83.74, 0.0));
        let enu = plane.to_enu(&geo(-89.999992, -180.0, 0.0));
        assert!(enu.iter().all(|v| v.is_finite()));
    }

    /// Real data: one SPMD vehicle at 10 Hz. Over 1 s windows at speed, the ENU displacement
    /// between fixes must match the CAN speed × elapsed time (distance) and the reported
    /// heading (degrees clockwise from north, i.e. atan2(east, north)). An independent check
    /// of the gross scale (not of ellipsoid-level precision, which the exact tests above
    /// cover) and of the east/north orientation of the tangent plane; tolerances allow for
    /// the 1e-6° position rounding (≈ 0.1 m), GNSS noise and the curvature of the path.
    #[test]
    fn spmd_displacements_match_speed_and_heading() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/spmd/bsmp1-fhwa-one-vehicle-2013-04-01.csv");
        let Ok(text) = std::fs::read_to_string(&path) else {
            eprintln!("skipping: {} is absent", path.display());
            return;
        };
        // (time s, lat, lon, speed m/s, heading deg)
        let rows: Vec<(f64, f64, f64, f64, f64)> = text
            .lines()
            .skip(1)
            .filter_map(|line| {
                let f: Vec<&str> = line.split(',').collect();
                let num = |i: usize| f.get(i)?.trim().parse::<f64>().ok();
                Some((num(3)? * 1e-6, num(7)?, num(8)?, num(10)?, num(11)?))
            })
            .filter(|r| (-90.0..=90.0).contains(&r.1) && r.1 > -89.0 && r.2 > -180.0)
            .collect();
        assert!(rows.len() > 1000, "{} rows", rows.len());
        let mut distance_errors = Vec::new();
        let mut heading_errors = Vec::new();
        for pair in rows.windows(11) {
            let (a, b) = (pair[0], pair[10]);
            let dt = b.0 - a.0;
            let speeds = pair.iter().map(|r| r.3);
            let (min_speed, max_speed) =
                speeds.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let headings_steady = pair.iter().all(|r| {
                let d = (r.4 - a.4 + 540.0).rem_euclid(360.0) - 180.0;
                d.abs() < 2.0
            });
            if !(0.9..1.1).contains(&dt)
                || min_speed < 8.0
                || max_speed - min_speed > 1.0
                || !headings_steady
            {
                continue;
            }
            let plane = LocalTangentPlane::new(geo(a.1, a.2, 0.0));
            let enu = plane.to_enu(&geo(b.1, b.2, 0.0));
            let mean_speed = pair.iter().map(|r| r.3).sum::<f64>() / pair.len() as f64;
            let expected = mean_speed * dt;
            distance_errors.push((enu.x.hypot(enu.y) - expected).abs() / expected);
            let bearing = enu.x.atan2(enu.y).to_degrees();
            heading_errors.push(((bearing - a.4 + 540.0).rem_euclid(360.0) - 180.0).abs());
        }
        assert!(
            distance_errors.len() > 100,
            "{} windows",
            distance_errors.len()
        );
        let median = |v: &mut Vec<f64>| {
            v.sort_by(|x, y| x.total_cmp(y));
            v[v.len() / 2]
        };
        let distance = median(&mut distance_errors);
        let heading = median(&mut heading_errors);
        eprintln!(
            "{} windows: median relative distance error {distance:.4}, median heading error {heading:.2} deg",
            distance_errors.len()
        );
        assert!(distance < 0.03, "median relative distance error {distance}");
        assert!(heading < 2.0, "median heading error {heading} deg");
    }

    proptest! {
        // Deterministic: fixed seed, and no regression file is written.
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(25),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]
        #[test]
        fn geodetic_ecef_round_trip(
            lat in -90.0f64..=90.0, lon in -180.0f64..180.0, h in -500.0f64..10_000.0
        ) {
            let back = ecef_to_geodetic(&geodetic_to_ecef(&geo(lat, lon, h)));
            prop_assert!((back.lat_deg - lat).abs() < 1e-9, "{back:?}");
            // Longitude is undefined at the poles.
            if lat.abs() < 89.999 {
                let dlon = (back.lon_deg - lon + 540.0).rem_euclid(360.0) - 180.0;
                prop_assert!(dlon.abs() < 1e-9, "{back:?}");
            }
            prop_assert!((back.height_m - h).abs() < 1e-6, "{back:?}");
        }

        #[test]
        fn enu_round_trip_and_isometry(
            lat0 in -80.0f64..80.0, lon0 in -179.0f64..179.0,
            dlat in -0.05f64..0.05, dlon in -0.05f64..0.05, h in -100.0f64..3000.0
        ) {
            let plane = LocalTangentPlane::new(geo(lat0, lon0, 0.0));
            let point = geo(lat0 + dlat, lon0 + dlon, h);
            let enu = plane.to_enu(&point);
            let back = plane.to_geodetic(&enu);
            prop_assert!((back.lat_deg - point.lat_deg).abs() < 1e-9);
            prop_assert!((back.lon_deg - point.lon_deg).abs() < 1e-9);
            prop_assert!((back.height_m - point.height_m).abs() < 1e-6);
            // The rotation preserves distances: |enu| equals the ECEF chord length.
            let chord = (geodetic_to_ecef(&point) - geodetic_to_ecef(&plane.origin())).norm();
            prop_assert!((enu.norm() - chord).abs() < 1e-6);
        }
    }
}
