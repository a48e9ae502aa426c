//! Recognising two common mistakes with WGS84 positions, so that a response or an error can
//! say what probably went wrong:
//! - latitude/longitude degrees sent in the default metric frame ([`looks_like_degrees`]);
//! - latitude and longitude exchanged between a position and its origin ([`swap_hint`]).
//!
//! Both are heuristics: they only add a hint, they never change how input is read.

use super::{Geodetic, LocalTangentPlane};

/// Largest spread of the positions, in either coordinate, that [`looks_like_degrees`]
/// accepts: 0.1 is 10 cm read as metres (closer than distinct vehicles can be) and up to
/// 11 km read as degrees (one city).
pub const DEGREE_SPREAD: f64 = 0.1;

/// Whether metric `[east, north]` positions look like `[latitude, longitude]` degrees: every
/// point has |first| <= 90 and |second| <= 180, all lie within [`DEGREE_SPREAD`] of each
/// other in both coordinates, and they sit more than 1 from the frame's origin in both (a
/// local frame has its origin near the vehicles; few places have a latitude and a longitude
/// within 1° of zero). Needs at least 3 points, e.g. the fixes and lane points of two
/// vehicles.
pub fn looks_like_degrees(points: &[[f64; 2]]) -> bool {
    if points.len() < 3 {
        return false;
    }
    let in_range = points
        .iter()
        .all(|p| p[0].is_finite() && p[1].is_finite() && p[0].abs() <= 90.0 && p[1].abs() <= 180.0);
    let spread = |i: usize| {
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[i]), hi.max(p[i]))
            });
        hi - lo
    };
    let away = points.iter().all(|p| p[0].abs() > 1.0 && p[1].abs() > 1.0);
    in_range && away && spread(0) <= DEGREE_SPREAD && spread(1) <= DEGREE_SPREAD
}

/// For a position `[lat, lon]` (degrees, at the origin's height) that is not within `max_m`
/// of `origin`, or is not a valid position: its distance from the origin when read as
/// `[lon, lat]`, if that is within `max_m`. The test cannot tell whether the position or the
/// origin was exchanged (both give the same answer), so a hint should name both.
pub fn swap_hint(origin: &Geodetic, lat_lon: [f64; 2], max_m: f64) -> Option<f64> {
    let swapped = Geodetic::new(lat_lon[1], lat_lon[0], origin.height_m, "").ok()?;
    let distance_m = LocalTangentPlane::new(*origin).to_enu(&swapped).norm();
    (distance_m <= max_m).then_some(distance_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ANN_ARBOR: [f64; 2] = [42.2808, -83.7430];

    #[test]
    fn degrees_in_the_metric_frame_are_recognised() {
        let degrees = [
            [42.28080360, -83.74297697],
            [42.2808, -83.7430],
            [42.28107008, -83.74301455],
            [42.2808, -83.74304243],
        ];
        assert!(looks_like_degrees(&degrees));
        // The README's metric crossroads: metres apart, near the frame's origin.
        let metres = [[1.9, 0.4], [0.0, 0.0], [-1.2, 30.0], [-3.5, 0.0]];
        assert!(!looks_like_degrees(&metres));
        // Far from the origin but spread over metres: a plausible local frame.
        let far = [[42.0, -83.0], [44.5, -80.0], [40.0, -85.0]];
        assert!(!looks_like_degrees(&far));
        // Too few points to judge.
        assert!(!looks_like_degrees(&degrees[..2]));
        // Out of the degree ranges.
        assert!(!looks_like_degrees(&[
            [95.0, 10.0],
            [95.01, 10.0],
            [95.0, 10.01]
        ]));
    }

    #[test]
    fn exchanged_positions_and_origins_are_recognised() {
        let origin = Geodetic::new(ANN_ARBOR[0], ANN_ARBOR[1], 0.0, "origin").unwrap();
        // A fix 28.137 m north-east of the origin (meridian and prime-vertical radii, plane
        // approximation good to mm at this distance), sent as [lon, lat]: 11.8e6 m away as given.
        let fix = [42.28098, -83.74276];
        let plane = LocalTangentPlane::new(origin);
        let as_given = Geodetic::new(fix[1], fix[0], 0.0, "").unwrap();
        assert!(plane.to_enu(&as_given).norm() > 1e7);
        let distance_m = swap_hint(&origin, [fix[1], fix[0]], 1e5).unwrap();
        assert!((distance_m - 28.137).abs() < 0.01, "{distance_m}");
        // The origin exchanged instead, positions right: also recognised.
        let swapped = Geodetic::new(ANN_ARBOR[1], ANN_ARBOR[0], 0.0, "origin").unwrap();
        assert!(swap_hint(&swapped, fix, 1e5).is_some_and(|d| d < 100.0));
        // A position that is simply elsewhere gets no hint.
        assert_eq!(swap_hint(&origin, [48.8566, 2.3522], 1e5), None);
        // A longitude sent as latitude is not even a valid position; the exchange fixes it.
        let seattle = Geodetic::new(47.6062, -122.3321, 0.0, "origin").unwrap();
        assert_eq!(swap_hint(&seattle, [-122.3321, 47.6062], 1e5), Some(0.0));
    }
}
