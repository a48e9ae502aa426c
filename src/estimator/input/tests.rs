//! Each check of [`EstimateInput::parse`] names the field it is about; the expected codes
//! and paths are written out by hand, from the request's shape.

use super::*;
use crate::estimator::weighted::estimate_weighted;

fn vehicle(fix: [f64; 2], normal: [f64; 2]) -> RawVehicle {
    RawVehicle {
        fix,
        lane_point: [0.0, 0.0],
        normal,
        half_width: 1.75,
        sigma: Some(0.3),
        two_sided: None,
        outlier_probability: None,
    }
}

/// Four lanes around the origin: Ω is a bounded rectangle.
fn crossroads(method: &str) -> RawEstimate {
    RawEstimate {
        method: Some(method.to_string()),
        vehicles: vec![
            vehicle([0.5, 0.0], [1.0, 0.0]),
            vehicle([-0.5, 0.0], [-1.0, 0.0]),
            vehicle([0.0, 0.5], [0.0, 1.0]),
            vehicle([0.0, -0.5], [0.0, -1.0]),
        ],
        ..RawEstimate::default()
    }
}

fn fails(raw: RawEstimate) -> (String, &'static str) {
    let err = EstimateInput::parse(raw, 10).expect_err("the input is invalid");
    (err.path().to_string(), err.code())
}

#[test]
fn a_valid_input_keeps_the_vehicles_and_the_defaults() {
    let mut raw = crossroads("centroid");
    raw.vehicles[2].sigma = None;
    let input = EstimateInput::parse(raw, 10).expect("valid");
    assert_eq!(input.method(), &Method::Centroid);
    assert_eq!(input.vehicles().len(), 4);
    assert_eq!(input.vehicles()[2].sigma(), 0.5f64.sqrt());
    assert_eq!(
        input.vehicles()[1].normal(),
        nalgebra::Vector2::new(-1.0, 0.0)
    );
    assert!(input.warnings().is_empty());
}

#[test]
fn vehicle_errors_name_the_vehicle_and_its_field() {
    type Spoil = fn(&mut RawVehicle);
    let cases: [(Spoil, &str, &str); 5] = [
        (
            |v| v.half_width = 0.0,
            "vehicles[3].half_width",
            "invalid_half_width",
        ),
        (
            |v| v.sigma = Some(-1.0),
            "vehicles[3].sigma",
            "invalid_sigma",
        ),
        (
            |v| v.normal = [0.0, 0.0],
            "vehicles[3].normal",
            "zero_normal",
        ),
        (|v| v.fix = [f64::NAN, 0.0], "vehicles[3].fix", "non_finite"),
        (
            |v| v.lane_point = [2e7, 0.0],
            "vehicles[3].lane_point",
            "out_of_range",
        ),
    ];
    for (spoil, path, code) in cases {
        let mut raw = crossroads("centroid");
        spoil(&mut raw.vehicles[3]);
        assert_eq!(fails(raw), (path.to_string(), code));
    }
}

#[test]
fn request_errors_name_their_field() {
    let mut raw = crossroads("nearest");
    assert_eq!(fails(raw.clone()), ("method".into(), "unknown_method"));
    raw.method = None;
    raw.frame = Some("utm".into());
    assert_eq!(fails(raw.clone()), ("frame".into(), "unknown_frame"));
    raw.frame = Some("wgs84".into());
    assert_eq!(fails(raw.clone()), ("origin".into(), "missing_origin"));
    raw.frame = None;
    raw.vehicles[1].outlier_probability = Some(0.1);
    assert_eq!(
        fails(raw.clone()),
        (
            "vehicles[1].outlier_probability".into(),
            "field_not_applicable"
        )
    );
    raw.method = Some("weighted".into());
    raw.vehicles[1].outlier_probability = Some(1.0);
    assert_eq!(
        fails(raw.clone()),
        (
            "vehicles[1].outlier_probability".into(),
            "invalid_outlier_probability"
        )
    );
    raw.vehicles[1].outlier_probability = None;
    raw.prior = Some(RawPrior {
        mean: None,
        std_m: Some(0.0),
    });
    assert_eq!(fails(raw.clone()), ("prior.std_m".into(), "invalid_prior"));
    raw.vehicles = Vec::new();
    assert_eq!(fails(raw.clone()), ("vehicles".into(), "no_vehicles"));
    raw.vehicles = vec![vehicle([0.0, 0.0], [1.0, 0.0]); 11];
    assert_eq!(fails(raw), ("vehicles".into(), "too_many_vehicles"));
}

#[test]
fn particle_settings_are_bounded() {
    let mut raw = crossroads("particle");
    raw.particle = Some(RawParticle {
        particles: Some(MAX_PARTICLES + 1),
        center: None,
        half_width_m: None,
        seed: None,
    });
    assert_eq!(
        fails(raw.clone()),
        ("particle.particles".into(), "invalid_particle_settings")
    );
    raw.particle = None;
    raw.prior = Some(RawPrior {
        mean: None,
        std_m: None,
    });
    assert_eq!(fails(raw.clone()), ("prior".into(), "field_not_applicable"));
    raw.prior = None;
    raw.particle = Some(RawParticle {
        particles: Some(7),
        center: Some([1.0, 2.0]),
        half_width_m: Some(3.0),
        seed: Some(9),
    });
    let input = EstimateInput::parse(raw, 10).expect("valid");
    let Method::Particle(params) = input.method() else {
        panic!("particle settings expected");
    };
    assert_eq!(
        (params.particles, params.center.x, params.center.y),
        (7, 1.0, 2.0)
    );
    assert_eq!((params.half_width_m, params.seed), (3.0, 9));
}

/// A weighted input is checked against the posterior's own lower bound on the half-width
/// when it is built, so the estimator accepts every input that parses.
#[test]
fn a_parsed_weighted_input_is_accepted_by_the_estimator() {
    let mut raw = crossroads("weighted");
    raw.vehicles[2].half_width = 1e-7;
    assert_eq!(
        fails(raw.clone()),
        ("vehicles[2].half_width".into(), "invalid_half_width")
    );
    raw.vehicles[2].half_width = 1.75;
    let input = EstimateInput::parse(raw, 10).expect("valid");
    let Method::Weighted(params) = input.method() else {
        panic!("weighted settings expected");
    };
    let estimate = estimate_weighted(input.vehicles(), params).expect("accepted");
    // The rectangle is symmetric about the origin and so is the prior: the mean is 0.
    assert!(estimate.common_error.norm() < 1e-3, "{estimate:?}");
}

/// At 48° N the meridian's radius of curvature is a(1 − e²)/(1 − e² sin²φ)^1.5 ≈ 6 370.7 km,
/// so 0.001° of latitude is about 111.2 m; a fix 1° north of the origin is out of range, and one with latitude and longitude exchanged gets the hint.
#[test]
fn wgs84_positions_are_mapped_and_bounded() {
    let mut raw = crossroads("centroid");
    raw.frame = Some("wgs84".into());
    raw.origin = Some(RawOrigin {
        lat: 48.0,
        lon: 11.0,
        height_m: None,
    });
    for v in &mut raw.vehicles {
        v.fix = [48.001, 11.0];
        v.lane_point = [48.0, 11.0];
    }
    let input = EstimateInput::parse(raw.clone(), 10).expect("valid");
    let north = input.vehicles()[0].fix().y;
    assert!((north - 111.2).abs() < 1.0, "{north}");
    let back = input.corrected(nalgebra::Vector2::zeros());
    assert!((back[0].x - 48.001).abs() < 1e-9 && (back[0].y - 11.0).abs() < 1e-9);
    raw.vehicles[1].fix = [49.0, 11.0];
    assert_eq!(
        fails(raw.clone()),
        ("vehicles[1].fix".into(), "too_far_from_origin")
    );
    raw.vehicles[1].fix = [11.0, 48.0];
    let err = EstimateInput::parse(raw, 10).expect_err("swapped");
    assert!(err.to_string().contains("look exchanged"), "{err}");
}
