//! The accuracy map ([`AccuracyMap`]) as a GeoJSON FeatureCollection (RFC 7946): one
//! polygon per cell, `[longitude, latitude]` in degrees WGS84, with its statistics.

use super::{ColourScale, ScaleSource};
use crate::traffic::map::AccuracyMap;

/// The FeatureCollection of `map`. `properties` carries the map's metadata and the colour
/// scale a PNG of the same request would use (`scale_m` is its top, in metres).
pub fn feature_collection(map: &AccuracyMap, scale: &ColourScale) -> serde_json::Value {
    let features: Vec<serde_json::Value> = map
        .cells
        .iter()
        .map(|c| {
            serde_json::json!({
                "type": "Feature",
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[
                        [c.min_lon, c.min_lat], [c.max_lon, c.min_lat],
                        [c.max_lon, c.max_lat], [c.min_lon, c.max_lat],
                        [c.min_lon, c.min_lat]
                    ]]
                },
                "properties": {
                    "rms_m": c.rms_m,
                    "unobservable_fraction": c.unobservable_fraction,
                    "n_vehicles": c.n_vehicles,
                    "observable": c.observable,
                }
            })
        })
        .collect();
    serde_json::json!({
        "type": "FeatureCollection",
        "features": features,
        "properties": {
            "distribution": map.distribution,
            "time_bin": map.time_bin.as_ref().map(|t| serde_json::json!({
                "hour_of_week": t.hour_of_week,
                "weekday": t.weekday,
                "local_hour": t.local_hour,
                "time_zone": t.time_zone,
            })),
            "cell_m": map.cell_m,
            "cap_m": map.cap_m,
            "scale_m": scale.max_m,
            "colour_scale": {
                "min_m": scale.min_m,
                "max_m": scale.max_m,
                "source": match scale.source {
                    ScaleSource::Auto => "auto",
                    ScaleSource::Fixed => "scale_m",
                },
            },
            "cols": map.cols,
            "rows": map.rows,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::tests::map_with;

    #[test]
    fn one_closed_polygon_per_cell_in_lon_lat_order() {
        let map = map_with(3, 2, |col, _| (col > 0).then_some(0.5));
        let v = feature_collection(&map, &ColourScale::auto(&map));
        let features = v["features"].as_array().unwrap();
        assert_eq!(features.len(), 6);
        let ring = features[4]["geometry"]["coordinates"][0]
            .as_array()
            .unwrap();
        assert_eq!(ring.len(), 5);
        assert_eq!(ring[0], ring[4]);
        // Cell (col 1, row 1): west edge −83.99°, south edge 42.01°.
        assert_eq!(ring[0][0].as_f64().unwrap(), -84.0 + 0.01);
        assert_eq!(ring[0][1].as_f64().unwrap(), 42.0 + 0.01);
        assert_eq!(features[0]["properties"]["observable"], false);
        assert_eq!(v["properties"]["colour_scale"]["source"], "auto");
    }
}
