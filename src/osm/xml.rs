//! OSM XML (`.osm`) through `quick-xml`'s streaming reader: one pass, nodes and ways in any
//! order, relations skipped.
//!
//! Read: `<bounds minlat minlon maxlat maxlon>`, `<node id lat lon>`, and per `<way id>` its
//! `<nd ref>` children and the `<tag k v>` children named in [`super::tags::TAG_KEYS`]. Values
//! are used raw (not entity-unescaped): every value that is interpreted is a keyword or a
//! number. A node whose `lat`/`lon` is missing or out of range is counted and skipped; so is a
//! `nd` whose `ref` does not parse. Malformed XML stops the read with its byte position.

use std::io::BufRead;

use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;

use super::network::{to_e7, NodeTable, OsmFormat, ReadCounts, RoadNetwork, RoadWay};
use super::tags::{interpret, ClassWeights, WayTags, TAG_KEYS};
use super::OsmError;
use crate::cancel::CancelToken;
use crate::traffic::BoundingBox;

/// Value of attribute `name` of an element, raw.
fn attribute(e: &BytesStart<'_>, name: &str) -> Option<String> {
    e.attributes()
        .flatten()
        .find(|a| a.key.as_ref() == name)
        .map(|a| a.value.into_owned())
}

fn number<T: std::str::FromStr>(e: &BytesStart<'_>, name: &str) -> Option<T> {
    attribute(e, name)?.trim().parse().ok()
}

/// Reads an OSM XML stream. `path` names it in errors; `cancel` is checked every 65 536
/// elements.
pub fn read_xml<R: BufRead>(
    input: R,
    path: &str,
    weights: &ClassWeights,
    cancel: &CancelToken,
) -> Result<RoadNetwork, OsmError> {
    let mut reader = Reader::from_reader(input);
    let mut buf = Vec::with_capacity(4096);
    let (mut ids, mut lats, mut lons) = (Vec::new(), Vec::new(), Vec::new());
    let mut counts = ReadCounts::default();
    let mut bounds = None;
    let mut ways = Vec::new();
    let mut refs: Vec<i64> = Vec::new();
    // The way being read: id, start of its refs, and the interesting tag values.
    let mut current: Option<(i64, usize, [Option<String>; TAG_KEYS.len()])> = None;
    let mut elements: u64 = 0;
    loop {
        let event = reader
            .read_event_into(&mut buf)
            .map_err(|e| OsmError::Xml {
                path: path.to_string(),
                position: reader.error_position(),
                message: e.to_string(),
            })?;
        elements += 1;
        if elements & 0xFFFF == 0 {
            cancel.check()?;
        }
        match event {
            Event::Eof => break,
            Event::Start(ref e) | Event::Empty(ref e) => {
                let is_empty = matches!(event, Event::Empty(_));
                match e.name().as_ref() {
                    "node" => {
                        counts.nodes += 1;
                        let id = number::<i64>(e, "id");
                        let lat = number::<f64>(e, "lat");
                        let lon = number::<f64>(e, "lon");
                        match (id, lat.zip(lon).and_then(|(a, o)| to_e7(a, o))) {
                            (Some(id), Some((la, lo))) => {
                                ids.push(id);
                                lats.push(la);
                                lons.push(lo);
                            }
                            _ => counts.invalid_nodes += 1,
                        }
                    }
                    "way" => {
                        counts.ways += 1;
                        // A self-closing way has no nodes: nothing to read.
                        current = number::<i64>(e, "id")
                            .filter(|_| !is_empty)
                            .map(|id| (id, refs.len(), Default::default()));
                    }
                    "nd" if current.is_some() => match number::<i64>(e, "ref") {
                        Some(r) => refs.push(r),
                        None => counts.invalid_refs += 1,
                    },
                    "tag" => {
                        if let Some((_, _, tags)) = current.as_mut() {
                            let key = attribute(e, "k").unwrap_or_default();
                            if let Some(k) = WayTags::key_index(key.as_bytes()) {
                                tags[k] = attribute(e, "v");
                            }
                        }
                    }
                    "relation" => {
                        counts.relations += 1;
                        current = None;
                    }
                    "bounds" => {
                        let v: Option<Vec<f64>> = ["minlat", "minlon", "maxlat", "maxlon"]
                            .iter()
                            .map(|k| number::<f64>(e, k))
                            .collect();
                        if let Some([min_lat, min_lon, max_lat, max_lon]) = v.as_deref() {
                            bounds = Some(BoundingBox {
                                min_lat: *min_lat,
                                min_lon: *min_lon,
                                max_lat: *max_lat,
                                max_lon: *max_lon,
                            });
                        }
                    }
                    _ => {}
                }
            }
            Event::End(e) if e.name().as_ref() == "way" => {
                if let Some((id, start, values)) = current.take() {
                    let mut tags = WayTags::default();
                    for (k, v) in values.iter().enumerate() {
                        if let Some(v) = v {
                            tags.set(k, v);
                        }
                    }
                    match interpret(&tags, weights, &mut counts.tags) {
                        Some(attrs) => ways.push(RoadWay {
                            id,
                            attrs,
                            refs: start..refs.len(),
                        }),
                        None => refs.truncate(start),
                    }
                }
            }
            _ => {}
        }
        buf.clear();
    }
    if let Some((_, start, _)) = current {
        // An unterminated way at the end of a well-formed stream cannot happen; be safe.
        refs.truncate(start);
    }
    let (nodes, duplicates) = NodeTable::new(ids, lats, lons);
    counts.duplicate_nodes = duplicates;
    Ok(RoadNetwork {
        format: OsmFormat::Xml,
        nodes,
        ways,
        refs,
        bounds,
        counts,
    })
}
