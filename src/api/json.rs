//! JSON request bodies whose every rejection is an [`ApiError`] with a stable code.
//!
//! axum's own `Json` extractor answers bad bodies with plain-text messages; these extractors
//! give the service's `{"error": {"code", "message"}}` shape instead:
//!
//! | problem | status | code |
//! | --- | --- | --- |
//! | `Content-Type` missing or not `application/json` (or `application/*+json`) | 415 | `unsupported_media_type` |
//! | body larger than the configured limit | 413 | `payload_too_large` |
//! | body could not be read | 400 | `body_read_failed` |
//! | not valid JSON (syntax, truncated, trailing characters) | 400 | `malformed_json` |
//! | a number beyond the f64 range, e.g. `1e999` (JSON has no NaN or infinity) | 422 | `non_finite` |
//! | an unknown field | 422 | `unknown_field` |
//! | a required field missing | 422 | `missing_field` |
//! | a value of the wrong type or length | 422 | `invalid_type` |
//! | any other schema mismatch | 422 | `invalid_request` |
//!
//! Messages include the JSON path of the problem (e.g. `vehicles[2].fix`).
//!
//! Use [`ApiJson`] in handlers that parse on the async runtime, or [`JsonBytes`] plus
//! [`parse_json`] to move the parsing of large bodies onto the compute pool.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderMap, StatusCode};
use serde::de::DeserializeOwned;

use super::error::ApiError;

/// A JSON body deserialised into `T`; rejections are [`ApiError`]s (see the module docs).
#[derive(Debug, Clone)]
pub struct ApiJson<T>(pub T);

/// The raw bytes of a request body whose `Content-Type` is JSON, read within the body limit.
#[derive(Debug, Clone)]
pub struct JsonBytes(pub Bytes);

/// True for `application/json` and `application/<anything>+json`, with any parameters.
pub fn is_json_content_type(headers: &HeaderMap) -> bool {
    let Some(value) = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    let essence = value
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match essence.split_once('/') {
        Some((kind, subtype)) => {
            kind == "application" && (subtype == "json" || subtype.ends_with("+json"))
        }
        None => false,
    }
}

impl<S: Send + Sync> FromRequest<S> for JsonBytes {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !is_json_content_type(req.headers()) {
            let got = req
                .headers()
                .get(header::CONTENT_TYPE)
                .map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned());
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                match got {
                    Some(got) => format!("expected Content-Type: application/json, got {got:?}"),
                    None => "expected Content-Type: application/json, got none".to_string(),
                },
            ));
        }
        match Bytes::from_request(req, state).await {
            Ok(bytes) => Ok(JsonBytes(bytes)),
            Err(rejection) if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                Err(payload_too_large())
            }
            Err(rejection) => Err(ApiError::bad_request(
                "body_read_failed",
                format!("could not read the request body: {}", rejection.body_text()),
            )),
        }
    }
}

/// 413 `payload_too_large`.
pub fn payload_too_large() -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
        "the request body exceeds the configured limit (serve --max-body-bytes)",
    )
}

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let JsonBytes(bytes) = JsonBytes::from_request(req, state).await?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// `serde_json::to_vec` for a response body. A failure is a bug: it is logged and answered
/// as a generic 500 ([`ApiError::internal`]), never as an empty 200 body.
pub fn encode<T: serde::Serialize>(value: &T) -> Result<Vec<u8>, ApiError> {
    serde_json::to_vec(value)
        .map_err(|e| ApiError::internal(format!("could not serialise the response: {e}")))
}

/// Deserialises a JSON body, mapping every failure to an [`ApiError`] (see the module docs).
///
/// The fast path parses without tracking the JSON path; only a failed body is parsed again
/// with path tracking, to name the offending field in the message.
///
/// Every request body of this service is a JSON object. serde would also build a struct from
/// an array of its fields in order (`[[]]` was accepted as `{"queries": []}`, found by
/// schemathesis), so a well-formed body that is not an object is refused with 422
/// `invalid_type`.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    if first.is_some_and(|&b| b != b'{')
        && serde_json::from_slice::<serde::de::IgnoredAny>(bytes).is_ok()
    {
        return Err(ApiError::unprocessable(
            "invalid_type",
            "the request body must be a JSON object ({...}), got another JSON value",
        ));
    }
    match serde_json::from_slice(bytes) {
        Ok(value) => Ok(value),
        Err(plain) => Err(parse_with_path::<T>(bytes)
            .err()
            .unwrap_or_else(|| classify(String::new(), plain))),
    }
}

fn parse_with_path<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut deserializer = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut deserializer)
        .map_err(|err| classify(err.path().to_string(), err.into_inner()))?;
    deserializer
        .end()
        .map_err(|err| classify(String::new(), err))?;
    Ok(value)
}

fn classify(path: String, err: serde_json::Error) -> ApiError {
    let message = err.to_string();
    let at = if path.is_empty() || path == "." {
        String::new()
    } else {
        format!(" at `{path}`")
    };
    if message.starts_with("number out of range") {
        return ApiError::unprocessable(
            "non_finite",
            format!(
                "a number{at} is beyond the range of a 64-bit float ({message}); \
                 every number must be finite"
            ),
        );
    }
    match err.classify() {
        serde_json::error::Category::Data => {
            let code = if message.starts_with("unknown field") {
                "unknown_field"
            } else if message.starts_with("missing field") {
                "missing_field"
            } else if message.starts_with("invalid type") || message.starts_with("invalid length") {
                "invalid_type"
            } else {
                "invalid_request"
            };
            ApiError::unprocessable(code, format!("{message}{at}"))
        }
        _ => ApiError::bad_request(
            "malformed_json",
            format!("the body is not valid JSON: {message}"),
        ),
    }
}

/// `#[serde(default, deserialize_with = "json::optional_integer")]` for `Option<integer>`
/// fields: accepts JSON integers and numbers with a zero fraction (`4338.0`), which JSON
/// Schema's `integer` type includes; anything else (a fraction, out of the type's range) is
/// an `invalid_type` error.
pub fn optional_integer<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<i128>,
{
    struct Integer<T>(std::marker::PhantomData<T>);
    impl<'de, T: TryFrom<i128>> serde::de::Visitor<'de> for Integer<T> {
        type Value = Option<T>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an integer in range")
        }
        fn visit_none<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_unit<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D2: serde::Deserializer<'de>>(self, d: D2) -> Result<Self::Value, D2::Error> {
            d.deserialize_any(self)
        }
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
            self.visit_i128(i128::from(v))
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
            self.visit_i128(i128::from(v))
        }
        fn visit_i128<E: serde::de::Error>(self, v: i128) -> Result<Self::Value, E> {
            T::try_from(v).map(Some).map_err(|_| {
                E::invalid_value(
                    serde::de::Unexpected::Other("an out-of-range integer"),
                    &self,
                )
            })
        }
        fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Self::Value, E> {
            // 2^127 bounds i128; the type's own range is checked by try_from.
            if v.is_finite() && v.fract() == 0.0 && v.abs() < 1.7e38 {
                self.visit_i128(v as i128)
            } else {
                Err(E::invalid_type(serde::de::Unexpected::Float(v), &self))
            }
        }
    }
    deserializer.deserialize_option(Integer(std::marker::PhantomData))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Before: a failed serialisation became an empty 200 body (`unwrap_or_default`).
    #[test]
    fn a_failed_serialisation_is_a_generic_500_not_an_empty_body() {
        // JSON object keys must be strings: a map keyed by pairs cannot be serialised.
        let unserialisable: std::collections::BTreeMap<(u8, u8), u8> = [((1, 2), 3)].into();
        let err = encode(&unserialisable).unwrap_err();
        assert_eq!(
            (err.status, err.code),
            (StatusCode::INTERNAL_SERVER_ERROR, "internal")
        );
        assert_eq!(err.message, super::super::error::INTERNAL_MESSAGE);
        assert_eq!(encode(&[1, 2]).unwrap(), b"[1,2]");
    }

    #[derive(Debug, serde::Deserialize)]
    struct Seeded {
        #[serde(default, deserialize_with = "optional_integer")]
        seed: Option<u64>,
    }

    #[test]
    fn integers_may_have_a_zero_fraction() {
        let parse = |text: &str| serde_json::from_str::<Seeded>(text).map(|s| s.seed);
        assert_eq!(parse(r#"{"seed": 4338}"#).unwrap(), Some(4338));
        assert_eq!(parse(r#"{"seed": 4338.0}"#).unwrap(), Some(4338));
        assert_eq!(
            parse(r#"{"seed": 18446744073709551615}"#).unwrap(),
            Some(u64::MAX)
        );
        assert_eq!(parse(r#"{"seed": null}"#).unwrap(), None);
        assert_eq!(parse("{}").unwrap(), None);
        assert!(parse(r#"{"seed": 1.5}"#).is_err());
        assert!(parse(r#"{"seed": -1}"#).is_err());
        assert!(parse(r#"{"seed": "7"}"#).is_err());
        let err = parse_json::<Seeded>(br#"{"seed": 0.5}"#).unwrap_err();
        assert_eq!(err.code, "invalid_type");
        // A struct from an array of its fields: refused (serde alone accepts it).
        let err = parse_json::<Seeded>(b" [7]").unwrap_err();
        assert_eq!(err.code, "invalid_type");
        assert!(serde_json::from_slice::<Seeded>(b"[7]").is_ok());
        // Not JSON at all is still malformed.
        assert_eq!(
            parse_json::<Seeded>(b"[7").unwrap_err().code,
            "malformed_json"
        );
    }
}
