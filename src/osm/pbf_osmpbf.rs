//! The reference PBF reader, through the `osmpbf` crate: its `BlobReader` frames the blobs and
//! rust-protobuf parses each block into messages, which are then read as [`super::pbf`]'s
//! hand-written decoder reads the bytes. Kept so that tests can compare the two readers on the
//! same files, and for the bench; `osm::read_network` uses [`super::pbf::read_pbf`].

use std::io::Read;

use osmpbf::{Blob, BlobReader, BlobType, PrimitiveBlock};

use super::network::{RoadNetwork, RoadWay};
use super::pbf::{decode_in_parallel, finish, pbf_error, BlobPart};
use super::tags::{interpret, ClassWeights, WayTags};
use super::OsmError;
use crate::cancel::CancelToken;
use crate::traffic::BoundingBox;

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

/// Reads an OSM PBF stream through `osmpbf` on `threads` threads (at least 1); the same
/// network as [`super::pbf::read_pbf`] on every valid file.
pub fn read_pbf_osmpbf<R: Read + Send>(
    input: R,
    path: &str,
    weights: &ClassWeights,
    threads: usize,
    cancel: &CancelToken,
) -> Result<RoadNetwork, OsmError> {
    let mut blobs = BlobReader::new(input);
    let next = move |_: &mut ()| blobs.next().map(|b| b.map_err(|e| pbf_error(path, e)));
    let parts = decode_in_parallel(threads, cancel, next, |blob, _, _: &mut ()| {
        decode_blob(&blob, path, weights)
    })?;
    finish(parts, path)
}
