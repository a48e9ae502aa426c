//! The JSON of `POST /cmm/estimate`: request and response types with their OpenAPI
//! schemas, and the serde helpers they use.

use super::*;

/// Estimator selection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimateMethod {
    /// Centroid of the feasible set Ω (paper eq. 7), with its exact linearised covariance.
    Centroid,
    /// Posterior mean under a Gaussian prior with per-vehicle outlier probabilities (issue 4).
    Weighted,
    /// The paper's particle baseline (section 4.2): seeded uniform particles in a box, weighted
    /// by their lane-constraint violations.
    Particle,
}

/// Coordinate frame of positions in the request and of `corrected` in the response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CoordinateFrame {
    /// `[east, north]` in metres in a local east/north frame of the caller's choice.
    Enu,
    /// `[latitude, longitude]` in degrees (WGS84), mapped to the east/north tangent plane at
    /// `origin`.
    Wgs84,
}

/// One coordinate of a position, |value| ≤ 10⁷: metres in the local east/north frame
/// (`enu`), or degrees (`wgs84`: latitude, longitude).
pub struct CoordinateM;

impl utoipa::PartialSchema for CoordinateM {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        let limit = VehicleLimits::default().max_abs_coordinate_m;
        utoipa::openapi::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::Number)
            .format(Some(utoipa::openapi::SchemaFormat::KnownFormat(
                utoipa::openapi::KnownFormat::Double,
            )))
            .minimum(Some(-limit))
            .maximum(Some(limit))
            .description(Some(
                "Metres in the local east/north frame (`enu`), or degrees (`wgs84`)",
            ))
            .into()
    }
}

impl ToSchema for CoordinateM {}

/// Outcome of the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimateStatus {
    /// An estimate was computed.
    Ok,
    /// Centroid rule: all normals lie in a closed half-circle, Ω has infinite area.
    Unbounded,
    /// Centroid rule: Ω is empty (or only touching constraints, zero area).
    Infeasible,
}

impl From<Status> for EstimateStatus {
    fn from(status: Status) -> Self {
        match status {
            Status::Ok => EstimateStatus::Ok,
            Status::Unbounded => EstimateStatus::Unbounded,
            Status::Infeasible => EstimateStatus::Infeasible,
        }
    }
}

/// Request body of `POST /cmm/estimate`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
// The README's crossroads: four vehicles whose Ω is a bounded rectangle (status `ok`).
#[schema(example = json!({
    "method": "centroid",
    "vehicles": [
        {"id": "east-1", "fix": [1.9, 0.4], "lane_point": [0.0, 0.0], "normal": [1.0, 0.0],
         "half_width": 1.75, "sigma": 0.3},
        {"id": "west-1", "fix": [-1.2, 30.0], "lane_point": [-3.5, 0.0], "normal": [-1.0, 0.0],
         "half_width": 1.75, "sigma": 0.3},
        {"id": "north-1", "fix": [-40.0, 2.2], "lane_point": [0.0, 0.0], "normal": [0.0, 1.0],
         "half_width": 1.75},
        {"id": "south-1", "fix": [25.0, -4.6], "lane_point": [0.0, -3.5], "normal": [0.0, -1.0],
         "half_width": 1.75, "two_sided": true}
    ]
}))]
pub struct EstimateRequest {
    /// Estimator: `centroid` (default), `weighted` or `particle`. Anything else is
    /// `unknown_method`.
    #[schema(value_type = Option<EstimateMethod>, default = "centroid")]
    pub method: Option<String>,
    /// Frame of `fix` and `lane_point` (and of `corrected` in the response): `enu` (default,
    /// `[east, north]` metres) or `wgs84` (`[latitude, longitude]` degrees; needs `origin`).
    #[schema(value_type = Option<CoordinateFrame>, default = "enu")]
    pub frame: Option<String>,
    /// Origin of the east/north tangent plane. Required when `frame` is `wgs84`, rejected
    /// otherwise.
    pub origin: Option<Origin>,
    /// The reporting vehicles, 1 to the configured maximum (default 100 000).
    #[schema(min_items = 1, max_items = 100000)]
    pub vehicles: Vec<VehicleReport>,
    /// `weighted` only: Gaussian prior on the common error (default mean `[0, 0]`, `std_m` 10).
    pub prior: Option<PriorInput>,
    /// `weighted` only: request-wide outlier probability ε in [0, 1) (default 0.01).
    #[schema(minimum = 0, exclusive_maximum = 1)]
    pub outlier_probability: Option<f64>,
    /// `particle` only: the particle settings (defaults: 1000 particles, box centre `[0, 0]`,
    /// box half-width 10 m, seed 0).
    pub particle: Option<ParticleInput>,
}

/// Settings of `method: "particle"`.
#[derive(Debug, Clone, Copy, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ParticleInput {
    /// Number of particles, 1 to 100 000 (default 1000; particles × vehicles at most 5e7).
    #[serde(default, deserialize_with = "crate::api::json::optional_integer")]
    #[schema(minimum = 1, maximum = 100000)]
    pub particles: Option<usize>,
    /// Centre of the square sampling box of the common error, `[east, north]` metres
    /// (default `[0, 0]`).
    #[serde(default, deserialize_with = "optional_pair")]
    #[schema(min_items = 2, max_items = 2, value_type = Option<[CoordinateM; 2]>, example = json!([0.0, 0.0]))]
    pub center: Option<[f64; 2]>,
    /// Half-width of the sampling box, metres, in (0, 10⁴] (default 10).
    #[schema(exclusive_minimum = 0, maximum = 10000)]
    pub half_width_m: Option<f64>,
    /// Seed of the ChaCha8 generator, 0 to 2⁶⁴ − 1 (default 0): equal requests give equal
    /// answers.
    #[serde(default, deserialize_with = "crate::api::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub seed: Option<u64>,
}

/// Origin of the local tangent plane (WGS84).
#[derive(Debug, Clone, Copy, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Origin {
    /// Latitude, degrees north (WGS84), in [-90, 90].
    #[schema(minimum = -90, maximum = 90)]
    pub lat: f64,
    /// Longitude, degrees east (WGS84), in [-180, 180].
    #[schema(minimum = -180, maximum = 180)]
    pub lon: f64,
    /// Ellipsoidal height above the WGS84 ellipsoid, metres, |height| ≤ 10⁵ (default 0).
    /// Vehicle positions are taken at this height.
    #[schema(minimum = -100000, maximum = 100000)]
    pub height_m: Option<f64>,
}

/// One vehicle's report.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct VehicleReport {
    /// Optional identifier, echoed back in `per_vehicle`.
    pub id: Option<String>,
    /// GNSS fix `x_i`: `[east, north]` metres (frame `enu`) or `[latitude, longitude]` degrees
    /// (frame `wgs84`).
    #[serde(deserialize_with = "pair")]
    #[schema(min_items = 2, max_items = 2, value_type = [CoordinateM; 2], example = json!([1.9, 0.4]))]
    pub fix: [f64; 2],
    /// A point `p_i` on the lane centre line, in the same frame as `fix`.
    #[serde(deserialize_with = "pair")]
    #[schema(min_items = 2, max_items = 2, value_type = [CoordinateM; 2], example = json!([0.0, 0.0]))]
    pub lane_point: [f64; 2],
    /// The lane's outward normal `n_i` as `[east, north]` components (always in the local
    /// east/north plane, also for `wgs84`). Any non-zero length; it is normalised.
    #[serde(deserialize_with = "pair")]
    #[schema(min_items = 2, max_items = 2, example = json!([1.0, 0.0]))]
    pub normal: [f64; 2],
    /// Lane half-width `w_i`, metres, in (0, 10⁴]; for method `weighted` at least 10⁻⁶ m
    /// (`invalid_half_width` otherwise).
    #[schema(exclusive_minimum = 0, maximum = 10000)]
    pub half_width: f64,
    /// Standard deviation of the non-common error along the normal, metres, >= 0
    /// (default √0.5 ≈ 0.7071: the paper's σ² = 0.5 m²).
    #[schema(default = json!(DEFAULT_SIGMA_M), minimum = 0, maximum = 10000)]
    pub sigma: Option<f64>,
    /// When true the lane is a strip: both `±(x_i − τ − p_i)·n_i < w_i` (default false: only
    /// the outer boundary, paper eq. 2).
    #[schema(default = false)]
    pub two_sided: Option<bool>,
    /// `weighted` only: this vehicle's outlier probability ε_i in [0, 1), overriding the
    /// request-wide value.
    #[schema(minimum = 0, exclusive_maximum = 1)]
    pub outlier_probability: Option<f64>,
}

/// Gaussian prior N(mean, std_m² I) on the common error (`weighted` only).
#[derive(Debug, Clone, Copy, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PriorInput {
    /// Prior mean `[east, north]`, metres, local east/north frame (default `[0, 0]`).
    #[serde(default, deserialize_with = "optional_pair")]
    #[schema(min_items = 2, max_items = 2, value_type = Option<[CoordinateM; 2]>, example = json!([0.0, 0.0]))]
    pub mean: Option<[f64; 2]>,
    /// Prior standard deviation per axis, metres, in [10⁻³, 10⁴] (default 10): the range the
    /// weighted posterior's numerics support.
    #[schema(minimum = 0.001, maximum = 10000)]
    pub std_m: Option<f64>,
}

/// Response of `POST /cmm/estimate`. Non-finite numbers are never sent: any value that is
/// not finite is `null`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct EstimateResponse {
    /// `ok`, `unbounded` or `infeasible` (the last two only for `centroid`; `weighted` and
    /// `particle` always answer `ok`).
    pub status: EstimateStatus,
    /// The estimator used.
    pub method: EstimateMethod,
    /// Frame of `corrected` (the request's frame).
    pub frame: CoordinateFrame,
    /// Number of vehicles used.
    pub vehicles: usize,
    /// Whether Ω is non-empty (`centroid`: status is not `infeasible`; `weighted`: reported by
    /// the estimator, which still answers when some reports are outliers).
    pub feasible: bool,
    /// Estimated common error `[east, north]`, metres, always in the local east/north frame;
    /// `null` unless `status` is `ok`.
    #[schema(min_items = 2, max_items = 2, example = json!([2.1, 0.55]))]
    pub common_error: Option<[f64; 2]>,
    /// Covariance of `common_error`, `[[ee, en], [ne, nn]]`, m²: `Σ σ_i² J_i J_iᵀ` for
    /// `centroid` (paper eqs. 18–22 with exact geometry), the posterior covariance for
    /// `weighted`; `null` unless `status` is `ok`.
    #[schema(example = json!([[0.045, 0.0], [0.0, 0.25]]))]
    pub covariance: Option<[[f64; 2]; 2]>,
    /// Area of Ω, m² (`centroid` with status `ok`; else `null`).
    pub area_m2: Option<f64>,
    /// Predicted RMS error of the centroid rule, metres: `sqrt(|c(Ω₀)|² + Σ σ_i² |J_i(Ω₀)|²)`
    /// on the noise-free geometry Ω₀ (paper eq. 24, exact). Depends only on normals,
    /// half-widths and sigmas; `null` when Ω₀ is unbounded, and for `weighted`.
    pub predicted_rms_m: Option<f64>,
    /// Each fix minus the common error, in request order and in the request's frame
    /// (`[east, north]` m, or `[latitude, longitude]` deg); `null` unless `status` is `ok`.
    #[schema(example = json!([[-0.2, -0.15], [-3.3, 29.45], [-42.1, 1.65], [22.9, -5.15]]))]
    pub corrected: Option<Vec<Option<[f64; 2]>>>,
    /// `particle` only: Kish effective sample size `(Σw)²/Σw²` of the particle weights.
    pub effective_sample_size: Option<f64>,
    /// Per-vehicle details, in request order.
    pub per_vehicle: Vec<VehicleEstimate>,
    /// Likely mistakes in the request that did not stop the estimate; omitted when there
    /// are none. Codes: `looks_like_wgs84` (positions look like latitude/longitude degrees,
    /// but the frame is `enu`, metres).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<Warning>,
}

/// A likely mistake in a request that was answered anyway.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Warning {
    /// Stable machine-readable code.
    pub code: &'static str,
    /// What looks wrong and how to fix it.
    pub message: String,
}

/// Per-vehicle part of the response.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct VehicleEstimate {
    /// Position in the request, from 0.
    pub index: usize,
    /// The request's `id`, if any.
    pub id: Option<String>,
    /// `centroid`: `J_i = ∂common_error/∂d_i` (metres per metre), where
    /// `d_i = (x_i − p_i)·n_i` is the vehicle's offset along its unit normal; `null` unless
    /// `status` is `ok`, and for `weighted`.
    #[schema(min_items = 2, max_items = 2, example = json!([0.5, 0.0]))]
    pub jacobian: Option<[f64; 2]>,
    /// `centroid`: whether the vehicle's lane boundary is an edge of Ω (J_i ≠ 0); `null`
    /// unless `status` is `ok`, and for `weighted`.
    pub active: Option<bool>,
    /// `weighted`: posterior probability that this report is an outlier; else `null`.
    pub outlier_probability: Option<f64>,
}

/// Wall time of each stage of one request, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimings {
    pub parse_ms: f64,
    pub validate_ms: f64,
    pub estimate_ms: f64,
    pub serialise_ms: f64,
}

impl StageTimings {
    /// The `Server-Timing` header value.
    pub fn header_value(&self) -> String {
        format!(
            "parse;dur={:.3}, validate;dur={:.3}, estimate;dur={:.3}, serialise;dur={:.3}",
            self.parse_ms, self.validate_ms, self.estimate_ms, self.serialise_ms
        )
    }
}

/// Deserialises exactly two numbers, with a clear error for any other length (serde's own
/// `[f64; 2]` reports a longer array as a JSON syntax error).
fn pair<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 2], D::Error> {
    struct PairVisitor;
    impl<'de> serde::de::Visitor<'de> for PairVisitor {
        type Value = [f64; 2];
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an array of exactly two numbers")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 2], A::Error> {
            let mut values = [0.0; 2];
            for (i, slot) in values.iter_mut().enumerate() {
                *slot = seq
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
            }
            let mut extra = 0;
            while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                extra += 1;
            }
            if extra > 0 {
                return Err(serde::de::Error::invalid_length(2 + extra, &self));
            }
            Ok(values)
        }
    }
    deserializer.deserialize_seq(PairVisitor)
}

fn optional_pair<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<[f64; 2]>, D::Error> {
    #[derive(Deserialize)]
    struct Wrapper(#[serde(deserialize_with = "pair")] [f64; 2]);
    Option::<Wrapper>::deserialize(deserializer).map(|w| w.map(|Wrapper(p)| p))
}
