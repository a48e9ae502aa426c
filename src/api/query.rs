//! Query strings whose every rejection is an [`ApiError`] with a stable code.
//!
//! axum's `Query` silently ignores unknown parameters (so `sigma=5&samples=10` answered 200
//! with the defaults) and reports a repeated one as a plain-text 400. [`ApiQuery`] instead:
//!
//! | problem | status | code |
//! | --- | --- | --- |
//! | a parameter the endpoint does not know (the message lists the valid ones) | 400 | `unknown_parameter` |
//! | a parameter given more than once | 400 | `duplicate_parameter` |
//!
//! The valid names are the parameters of the endpoint's OpenAPI description (its
//! `IntoParams` structs), so the document and the check cannot disagree. Values arrive as
//! text (`Option<String>` fields) and are parsed by the handler with stable codes.

use std::collections::HashMap;

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;
use utoipa::IntoParams;

use super::error::ApiError;

/// The query string deserialised into `T` (a pair of `IntoParams` structs).
#[derive(Debug, Clone)]
pub struct ApiQuery<T>(pub T);

/// Query parameter sets that [`ApiQuery`] can extract.
pub trait QueryParams: Sized {
    /// Every accepted parameter name, in documentation order.
    fn names() -> Vec<String>;
    /// Builds the value from `name → text` (names already checked).
    fn from_pairs(pairs: &serde_json::Map<String, serde_json::Value>) -> Result<Self, String>;
}

fn param_names<T: IntoParams>() -> Vec<String> {
    T::into_params(|| None)
        .into_iter()
        .map(|p| p.name)
        .collect()
}

fn from_map<T: DeserializeOwned>(
    pairs: &serde_json::Map<String, serde_json::Value>,
) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::Object(pairs.clone())).map_err(|e| e.to_string())
}

impl<A, B> QueryParams for (A, B)
where
    A: DeserializeOwned + IntoParams,
    B: DeserializeOwned + IntoParams,
{
    fn names() -> Vec<String> {
        let mut names = param_names::<A>();
        names.extend(param_names::<B>());
        names
    }

    fn from_pairs(pairs: &serde_json::Map<String, serde_json::Value>) -> Result<Self, String> {
        Ok((from_map(pairs)?, from_map(pairs)?))
    }
}

/// Parses a raw query string (without `?`) for `T`; see the module docs for the errors.
pub fn parse_query<T: QueryParams>(query: &str) -> Result<T, ApiError> {
    let names = T::names();
    let mut pairs = serde_json::Map::new();
    let mut counts: HashMap<String, usize> = HashMap::new();
    for (name, value) in form_urlencoded::parse(query.as_bytes()) {
        if name.is_empty() && value.is_empty() {
            continue; // `a=1&&b=2`, or a trailing `&`
        }
        if !names.iter().any(|n| *n == name) {
            return Err(ApiError::bad_request(
                "unknown_parameter",
                format!(
                    "unknown query parameter {name:?}; the valid parameters are: {}",
                    names.join(", ")
                ),
            ));
        }
        *counts.entry(name.to_string()).or_default() += 1;
        pairs.insert(
            name.into_owned(),
            serde_json::Value::String(value.into_owned()),
        );
    }
    if let Some((name, count)) = counts.iter().find(|(_, &count)| count > 1) {
        return Err(ApiError::bad_request(
            "duplicate_parameter",
            format!("query parameter {name:?} is given {count} times; give it once"),
        ));
    }
    T::from_pairs(&pairs).map_err(|message| ApiError::bad_request("invalid_parameter", message))
}

impl<S: Send + Sync, T: QueryParams> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        parse_query(parts.uri.query().unwrap_or("")).map(ApiQuery)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, IntoParams)]
    struct Place {
        lat: Option<String>,
        lon: Option<String>,
    }

    #[derive(Debug, Deserialize, IntoParams)]
    struct Extra {
        k: Option<String>,
    }

    #[test]
    fn known_parameters_are_read_as_text() {
        let (place, extra): (Place, Extra) = parse_query("lat=42.1&lon=&k=%2B5").unwrap();
        assert_eq!(place.lat.as_deref(), Some("42.1"));
        assert_eq!(place.lon.as_deref(), Some(""));
        assert_eq!(extra.k.as_deref(), Some("+5"));
        let (place, extra): (Place, Extra) = parse_query("").unwrap();
        assert!(place.lat.is_none() && extra.k.is_none());
    }

    #[test]
    fn unknown_and_repeated_parameters_are_refused() {
        let err = parse_query::<(Place, Extra)>("lat=1&sigma=5").unwrap_err();
        assert_eq!((err.status.as_u16(), err.code), (400, "unknown_parameter"));
        assert!(err.message.contains("\"sigma\""), "{}", err.message);
        assert!(err.message.contains("lat, lon, k"), "{}", err.message);
        let err = parse_query::<(Place, Extra)>("lat=1&lat=2").unwrap_err();
        assert_eq!(
            (err.status.as_u16(), err.code),
            (400, "duplicate_parameter")
        );
        assert!(err.message.contains("2 times"), "{}", err.message);
    }
}
