//! OSM PBF (`.osm.pbf`) through the `osmpbf` crate, decoded in parallel: one reader hands out
//! blobs in file order, worker threads decompress and decode them, and the per-blob results
//! are joined in blob order, so the network does not depend on the thread count.
//!
//! Per data blob: every node (dense or plain) gives its id and coordinates; every way with a
//! `highway` tag is interpreted ([`super::tags::interpret`]); drivable ones keep their node
//! references. Tag keys are matched by string-table index, so a way costs one small array
//! lookup per tag. The header block's bbox becomes the network's bounds. A file whose header
//! requires a feature other than `OsmSchema-V0.6`, `DenseNodes` or `HistoricalInformation` is
//! refused (`unsupported_pbf_feature`).

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use osmpbf::{Blob, BlobReader, BlobType, PrimitiveBlock};

use super::network::{NodeTable, OsmFormat, ReadCounts, RoadNetwork, RoadWay};
use super::tags::{interpret, ClassWeights, WayTags};
use super::OsmError;
use crate::cancel::CancelToken;
use crate::traffic::BoundingBox;

/// Header-block features this reader understands.
pub const SUPPORTED_FEATURES: [&str; 3] = ["OsmSchema-V0.6", "DenseNodes", "HistoricalInformation"];

/// What one blob contributes.
#[derive(Debug, Default)]
struct BlobPart {
    ids: Vec<i64>,
    lat_e7: Vec<i32>,
    lon_e7: Vec<i32>,
    ways: Vec<RoadWay>,
    refs: Vec<i64>,
    counts: ReadCounts,
    bounds: Option<BoundingBox>,
    required_features: Vec<String>,
    is_header: bool,
}

fn pbf_error(path: &str, e: impl std::fmt::Display) -> OsmError {
    OsmError::Pbf {
        path: path.to_string(),
        message: e.to_string(),
    }
}

fn push_node(part: &mut BlobPart, id: i64, lat: i32, lon: i32) {
    part.counts.nodes += 1;
    if (-900_000_000..=900_000_000).contains(&lat)
        && (-1_800_000_000..=1_800_000_000).contains(&lon)
    {
        part.ids.push(id);
        part.lat_e7.push(lat);
        part.lon_e7.push(lon);
    } else {
        part.counts.invalid_nodes += 1;
    }
}

fn decode_data(block: &PrimitiveBlock, weights: &ClassWeights, part: &mut BlobPart) {
    let table = block.raw_stringtable();
    // Key slot (index into TAG_KEYS) of each string, u8::MAX when uninteresting.
    let slots: Vec<u8> = table
        .iter()
        .map(|s| WayTags::key_index(s).map_or(u8::MAX, |k| k as u8))
        .collect();
    let text = |i: u32| {
        table
            .get(i as usize)
            .and_then(|s| std::str::from_utf8(s).ok())
    };
    for group in block.groups() {
        for node in group.dense_nodes() {
            push_node(part, node.id(), node.decimicro_lat(), node.decimicro_lon());
        }
        for node in group.nodes() {
            push_node(part, node.id(), node.decimicro_lat(), node.decimicro_lon());
        }
        for way in group.ways() {
            part.counts.ways += 1;
            let mut tags = WayTags::default();
            for (k, v) in way.raw_tags() {
                let slot = slots.get(k as usize).copied().unwrap_or(u8::MAX);
                if slot != u8::MAX {
                    if let Some(value) = text(v) {
                        tags.set(usize::from(slot), value);
                    }
                }
            }
            if tags.highway.is_none() {
                continue;
            }
            if let Some(attrs) = interpret(&tags, weights, &mut part.counts.tags) {
                let start = part.refs.len();
                part.refs.extend(way.refs());
                part.ways.push(RoadWay {
                    id: way.id(),
                    attrs,
                    refs: start..part.refs.len(),
                });
            }
        }
        part.counts.relations += group.relations().len() as u64;
    }
}

fn decode_blob(blob: &Blob, path: &str, weights: &ClassWeights) -> Result<BlobPart, OsmError> {
    let mut part = BlobPart::default();
    match blob.get_type() {
        BlobType::OsmHeader => {
            let header = blob.to_headerblock().map_err(|e| pbf_error(path, e))?;
            part.is_header = true;
            part.required_features = header.required_features().to_vec();
            part.bounds = header.bbox().map(|b| BoundingBox {
                min_lat: b.top.min(b.bottom),
                max_lat: b.top.max(b.bottom),
                min_lon: b.left.min(b.right),
                max_lon: b.left.max(b.right),
            });
        }
        BlobType::OsmData => {
            let block = blob.to_primitiveblock().map_err(|e| pbf_error(path, e))?;
            decode_data(&block, weights, &mut part);
        }
        BlobType::Unknown(_) => {}
    }
    Ok(part)
}

/// Reads an OSM PBF stream on `threads` threads (at least 1). `cancel` is checked per blob.
pub fn read_pbf<R: Read + Send>(
    input: R,
    path: &str,
    weights: &ClassWeights,
    threads: usize,
    cancel: &CancelToken,
) -> Result<RoadNetwork, OsmError> {
    let reader = Mutex::new((BlobReader::new(input), 0usize));
    let parts: Mutex<Vec<(usize, BlobPart)>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<OsmError>> = Mutex::new(None);
    let stop = AtomicBool::new(false);
    let fail = |e: OsmError| {
        stop.store(true, Ordering::Relaxed);
        failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get_or_insert(e);
    };
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                if let Err(e) = cancel.check() {
                    return fail(e.into());
                }
                let next = {
                    let mut guard = reader.lock().unwrap_or_else(|p| p.into_inner());
                    let (blobs, index) = &mut *guard;
                    let blob = blobs.next();
                    *index += 1;
                    blob.map(|b| (*index - 1, b))
                };
                let Some((index, blob)) = next else { return };
                match blob
                    .map_err(|e| pbf_error(path, e))
                    .and_then(|b| decode_blob(&b, path, weights))
                {
                    Ok(part) => parts
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push((index, part)),
                    Err(e) => return fail(e),
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut parts = parts.into_inner().unwrap_or_else(|p| p.into_inner());
    parts.sort_by_key(|(i, _)| *i);
    match parts.first() {
        Some((_, p)) if p.is_header => {}
        _ => {
            return Err(pbf_error(
                path,
                "the file does not start with an OSMHeader blob",
            ))
        }
    }
    if let Some(f) = parts[0]
        .1
        .required_features
        .iter()
        .find(|f| !SUPPORTED_FEATURES.contains(&f.as_str()))
    {
        return Err(OsmError::UnsupportedPbfFeature(f.clone()));
    }
    join(parts.into_iter().map(|(_, p)| p))
}

/// Joins blob results in order into one network.
fn join(parts: impl Iterator<Item = BlobPart>) -> Result<RoadNetwork, OsmError> {
    let parts: Vec<BlobPart> = parts.collect();
    let nodes: usize = parts.iter().map(|p| p.ids.len()).sum();
    let refs_len: usize = parts.iter().map(|p| p.refs.len()).sum();
    let (mut ids, mut lats, mut lons) = (
        Vec::with_capacity(nodes),
        Vec::with_capacity(nodes),
        Vec::with_capacity(nodes),
    );
    let mut refs = Vec::with_capacity(refs_len);
    let mut ways = Vec::new();
    let mut counts = ReadCounts::default();
    let mut bounds = None;
    for part in parts {
        ids.extend_from_slice(&part.ids);
        lats.extend_from_slice(&part.lat_e7);
        lons.extend_from_slice(&part.lon_e7);
        let offset = refs.len();
        refs.extend_from_slice(&part.refs);
        ways.extend(part.ways.into_iter().map(|mut w| {
            w.refs = w.refs.start + offset..w.refs.end + offset;
            w
        }));
        counts.add(&part.counts);
        bounds = bounds.or(part.bounds);
    }
    let (nodes, duplicates) = NodeTable::new(ids, lats, lons);
    counts.duplicate_nodes = duplicates;
    Ok(RoadNetwork {
        format: OsmFormat::Pbf,
        nodes,
        ways,
        refs,
        bounds,
        counts,
    })
}
