//! OSM PBF (`.osm.pbf`), decoded in parallel: one reader at a time frames the next blob
//! (under a lock), worker threads inflate and decode blobs, and the per-blob results are
//! joined in blob order, so the network does not depend on the thread count.
//!
//! **Framing** (the OSM wiki's "PBF Format", `fileformat.proto`): a 4-byte big-endian length,
//! a `BlobHeader` (`type` 1, `datasize` 3) of that length and a `Blob` of `datasize` bytes
//! (`raw` 1, `raw_size` 2, `zlib_data` 3). Sizes are capped as the specification requires of
//! every file: a `BlobHeader` under [`MAX_BLOB_HEADER_BYTES`], a `Blob` and its inflated
//! content at most [`MAX_BLOB_BYTES`], so that a hostile size never allocates more; zlib data
//! must inflate to exactly its `raw_size` (libdeflate inflates into a buffer of that size, so
//! a zip bomb stops there). LZMA, LZ4 and ZSTD blobs are refused (`unsupported_pbf_feature`).
//!
//! **Decoding** ([`super::pbf_block`], over [`super::protobuf`]): a hand-written scan of only
//! the ids, coordinates, way tags and refs. Per data blob, every node (dense or plain) gives
//! its id and coordinates; every way with a `highway` tag is interpreted
//! ([`super::tags::interpret`]); drivable ones keep their node references. The header block's
//! bbox becomes the network's bounds. A file whose header requires a feature other than
//! `OsmSchema-V0.6`, `DenseNodes` or `HistoricalInformation` is refused
//! (`unsupported_pbf_feature`).
//!
//! [`read_pbf_osmpbf`] reads the same files through the `osmpbf` crate (rust-protobuf
//! messages); it is kept as the reference that the tests compare [`read_pbf`] with, and for the
//! bench.

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use super::network::{NodeTable, OsmFormat, ReadCounts, RoadNetwork, RoadWay};
use super::pbf_block::{decode_header, decode_primitive, Scratch};
use super::protobuf::{Fields, Value};
use super::tags::ClassWeights;
use super::OsmError;
use crate::cancel::CancelToken;
use crate::traffic::BoundingBox;

pub use super::pbf_osmpbf::read_pbf_osmpbf;

/// Header-block features this reader understands.
pub const SUPPORTED_FEATURES: [&str; 3] = ["OsmSchema-V0.6", "DenseNodes", "HistoricalInformation"];
/// A `BlobHeader` must be shorter than this (64 KiB, the specification's hard limit).
pub const MAX_BLOB_HEADER_BYTES: usize = 64 * 1024;
/// Largest `Blob` and largest inflated block (32 MiB, the specification's hard limit).
pub const MAX_BLOB_BYTES: usize = 32 * 1024 * 1024;

/// What one blob contributes.
#[derive(Debug, Default)]
pub(super) struct BlobPart {
    pub ids: Vec<i64>,
    pub lat_e7: Vec<i32>,
    pub lon_e7: Vec<i32>,
    pub ways: Vec<RoadWay>,
    pub refs: Vec<i64>,
    pub counts: ReadCounts,
    pub bounds: Option<BoundingBox>,
    pub required_features: Vec<String>,
    pub is_header: bool,
}

pub(super) fn pbf_error(path: &str, e: impl std::fmt::Display) -> OsmError {
    OsmError::Pbf {
        path: path.to_string(),
        message: e.to_string(),
    }
}

/// The kind of a blob, from its `BlobHeader.type`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BlobKind {
    Header,
    Data,
    /// Any other type: skipped, as the specification says.
    Other,
}

/// Reads the next blob's frame: `Ok(None)` at a clean end of file, else its kind and its
/// `Blob` message in `data`. `index` numbers the blob in messages.
fn read_frame<R: Read>(
    input: &mut R,
    index: usize,
    data: &mut Vec<u8>,
) -> Result<Option<BlobKind>, String> {
    let mut length = [0u8; 4];
    let mut got = 0;
    while got < 4 {
        match input.read(&mut length[got..]) {
            Ok(0) if got == 0 => return Ok(None),
            Ok(0) => return Err(format!("blob {index}: the file ends inside a frame length")),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("blob {index}: {e}")),
        }
    }
    let header_len = u32::from_be_bytes(length) as usize;
    if header_len >= MAX_BLOB_HEADER_BYTES {
        return Err(format!(
            "blob {index}: the BlobHeader declares {header_len} bytes, the limit is {MAX_BLOB_HEADER_BYTES}"
        ));
    }
    let mut header = vec![0u8; header_len];
    input
        .read_exact(&mut header)
        .map_err(|e| format!("blob {index}: the file ends inside a BlobHeader ({e})"))?;
    let (mut kind, mut size) = (None, None);
    let mut fields = Fields::new(&header);
    let context = |e: &str| format!("blob {index}: BlobHeader: {e}");
    while let Some((field, value)) = fields.next_field().map_err(context)? {
        match (field, value) {
            (1, Value::Bytes(b)) => {
                kind = Some(match b {
                    b"OSMHeader" => BlobKind::Header,
                    b"OSMData" => BlobKind::Data,
                    _ => BlobKind::Other,
                })
            }
            (3, Value::Varint(v)) => size = Some(v),
            (1 | 3, _) => return Err(context("type or datasize has the wrong wire type")),
            _ => {}
        }
    }
    let (Some(kind), Some(size)) = (kind, size) else {
        return Err(context("type or datasize is missing"));
    };
    if size > MAX_BLOB_BYTES as u64 {
        return Err(format!(
            "blob {index}: the BlobHeader declares a Blob of {size} bytes, the limit is {MAX_BLOB_BYTES}"
        ));
    }
    data.clear();
    let read = input
        .take(size)
        .read_to_end(data)
        .map_err(|e| format!("blob {index}: {e}"))?;
    if read as u64 != size {
        return Err(format!(
            "blob {index}: the file ends inside a Blob ({read} of {size} bytes)"
        ));
    }
    Ok(Some(kind))
}

/// Buffers one worker thread reuses.
#[derive(Default)]
struct Worker {
    data: Vec<u8>,
    inflated: Vec<u8>,
    scratch: Scratch,
    inflater: Option<libdeflater::Decompressor>,
}

/// The content of a `Blob` message: its raw bytes, or its zlib data inflated into `out`
/// (exactly `raw_size` bytes, at most [`MAX_BLOB_BYTES`]).
fn blob_content<'a>(
    blob: &'a [u8],
    out: &'a mut Vec<u8>,
    inflater: &mut Option<libdeflater::Decompressor>,
) -> Result<&'a [u8], OsmError> {
    let malformed = |m: &str| OsmError::Pbf {
        path: String::new(),
        message: m.to_string(),
    };
    let (mut raw, mut raw_size, mut zlib) = (None, None, None);
    let mut fields = Fields::new(blob);
    while let Some((field, value)) = fields.next_field().map_err(malformed)? {
        match (field, value) {
            (1, Value::Bytes(b)) => raw = Some(b),
            (2, Value::Varint(v)) => raw_size = Some(v),
            (3, Value::Bytes(b)) => zlib = Some(b),
            (4, _) => {
                return Err(OsmError::UnsupportedPbfFeature(
                    "LZMA blob compression".into(),
                ))
            }
            (5, _) => {
                return Err(OsmError::UnsupportedPbfFeature(
                    "bzip2 blob compression".into(),
                ))
            }
            (6, _) => {
                return Err(OsmError::UnsupportedPbfFeature(
                    "LZ4 blob compression".into(),
                ))
            }
            (7, _) => {
                return Err(OsmError::UnsupportedPbfFeature(
                    "ZSTD blob compression".into(),
                ))
            }
            (1..=3, _) => return Err(malformed("a Blob field has the wrong wire type")),
            _ => {}
        }
    }
    match (raw, zlib) {
        (Some(raw), None) => Ok(raw),
        (None, Some(zlib)) => {
            let size = raw_size.ok_or_else(|| malformed("a zlib Blob has no raw_size"))?;
            if size > MAX_BLOB_BYTES as u64 {
                return Err(malformed(&format!(
                    "a Blob declares a raw_size of {size} bytes, the limit is {MAX_BLOB_BYTES}"
                )));
            }
            inflate(zlib, size as usize, out, inflater).map_err(|m| malformed(&m))?;
            Ok(out)
        }
        (None, None) => Err(malformed("a Blob has neither raw nor zlib_data")),
        (Some(_), Some(_)) => Err(malformed("a Blob has both raw and zlib_data")),
    }
}

/// Inflates zlib `data` into `out`, which must then hold exactly `size` bytes. libdeflate
/// inflates whole buffers into an output of fixed size (`size`), so the output never grows
/// past it; the bench (`benches/osm_ingest.rs`) measured it faster than flate2's zlib-rs and
/// miniz_oxide backends on the same blobs.
fn inflate(
    data: &[u8],
    size: usize,
    out: &mut Vec<u8>,
    inflater: &mut Option<libdeflater::Decompressor>,
) -> Result<(), String> {
    // Reuse the buffer: resizing up zero-fills only the new part; every byte is overwritten
    // by a successful inflate, and a short one is an error.
    if out.len() < size {
        out.resize(size, 0);
    } else {
        out.truncate(size);
    }
    let z = inflater.get_or_insert_with(libdeflater::Decompressor::new);
    match z.zlib_decompress(data, out) {
        Ok(n) if n == size => Ok(()),
        Ok(n) => Err(format!(
            "zlib data inflates to {n} bytes, raw_size says {size}"
        )),
        Err(libdeflater::DecompressionError::InsufficientSpace) => Err(format!(
            "zlib data inflates to more than its raw_size of {size} bytes"
        )),
        Err(libdeflater::DecompressionError::BadData) => {
            Err("corrupt or truncated zlib data".to_string())
        }
    }
}

fn decode_frame(
    kind: BlobKind,
    index: usize,
    path: &str,
    weights: &ClassWeights,
    worker: &mut Worker,
) -> Result<BlobPart, OsmError> {
    let mut part = BlobPart::default();
    if kind == BlobKind::Other {
        return Ok(part);
    }
    let content = blob_content(&worker.data, &mut worker.inflated, &mut worker.inflater).map_err(
        |e| match e {
            OsmError::Pbf { message, .. } => pbf_error(path, format!("blob {index}: {message}")),
            other => other,
        },
    )?;
    let context = |m: &str| pbf_error(path, format!("blob {index}: {m}"));
    if kind == BlobKind::Header {
        let header = decode_header(content).map_err(context)?;
        part.is_header = true;
        part.bounds = header.bounds;
        part.required_features = header.required_features;
    } else {
        decode_primitive(content, weights, &mut part, &mut worker.scratch).map_err(context)?;
    }
    Ok(part)
}

/// Runs `decode` over the items that `next` hands out, on `threads` threads (at least 1), each
/// with its own state `S`; returns the parts in item order. Stops at the first error (the
/// one of the earliest item among those seen) or when `cancel` fires (checked per item).
pub(super) fn decode_in_parallel<I: Send, S: Default>(
    threads: usize,
    cancel: &CancelToken,
    next: impl FnMut(&mut S) -> Option<Result<I, OsmError>> + Send,
    decode: impl Fn(I, usize, &mut S) -> Result<BlobPart, OsmError> + Sync,
) -> Result<Vec<BlobPart>, OsmError> {
    let source = Mutex::new((next, 0usize));
    let parts: Mutex<Vec<(usize, BlobPart)>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<(usize, OsmError)>> = Mutex::new(None);
    let stop = AtomicBool::new(false);
    let fail = |index: usize, e: OsmError| {
        stop.store(true, Ordering::Relaxed);
        let mut slot = failure.lock().unwrap_or_else(|p| p.into_inner());
        if slot.as_ref().is_none_or(|(i, _)| index < *i) {
            *slot = Some((index, e));
        }
    };
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                let mut state = S::default();
                loop {
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    if let Err(e) = cancel.check() {
                        return fail(usize::MAX, e.into());
                    }
                    let item = {
                        let mut guard = source.lock().unwrap_or_else(|p| p.into_inner());
                        let (next, index) = &mut *guard;
                        let item = next(&mut state);
                        *index += 1;
                        item.map(|i| (*index - 1, i))
                    };
                    let Some((index, item)) = item else { return };
                    match item.and_then(|i| decode(i, index, &mut state)) {
                        Ok(part) => parts
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((index, part)),
                        Err(e) => return fail(index, e),
                    }
                }
            });
        }
    });
    if let Some((_, e)) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut parts = parts.into_inner().unwrap_or_else(|p| p.into_inner());
    parts.sort_by_key(|(i, _)| *i);
    Ok(parts.into_iter().map(|(_, p)| p).collect())
}

/// Reads an OSM PBF stream on `threads` threads (at least 1). `cancel` is checked per blob.
pub fn read_pbf<R: Read + Send>(
    input: R,
    path: &str,
    weights: &ClassWeights,
    threads: usize,
    cancel: &CancelToken,
) -> Result<RoadNetwork, OsmError> {
    let mut input = input;
    let mut done = false;
    let mut index = 0;
    let next = move |worker: &mut Worker| {
        if done {
            return None;
        }
        let frame = read_frame(&mut input, index, &mut worker.data);
        index += 1;
        match frame {
            Ok(Some(kind)) => Some(Ok(kind)),
            Ok(None) => {
                done = true;
                None
            }
            Err(m) => {
                done = true;
                Some(Err(pbf_error(path, m)))
            }
        }
    };
    let parts = decode_in_parallel(threads, cancel, next, |kind, index, worker: &mut Worker| {
        decode_frame(kind, index, path, weights, worker)
    })?;
    finish(parts, path)
}

/// Checks the header blob and joins the blob results in order into one network.
pub(super) fn finish(parts: Vec<BlobPart>, path: &str) -> Result<RoadNetwork, OsmError> {
    match parts.first() {
        Some(p) if p.is_header => {}
        _ => {
            return Err(pbf_error(
                path,
                "the file does not start with an OSMHeader blob",
            ))
        }
    }
    if let Some(f) = parts[0]
        .required_features
        .iter()
        .find(|f| !SUPPORTED_FEATURES.contains(&f.as_str()))
    {
        return Err(OsmError::UnsupportedPbfFeature(f.clone()));
    }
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
