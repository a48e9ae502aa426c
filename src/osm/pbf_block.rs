//! Hand-written decoding of the two OSM PBF block messages (`osmformat.proto` of the OSM wiki's
//! "PBF Format"), reading only what the road network needs:
//!
//! - `HeaderBlock`: `bbox` (1: `left`, `right`, `top`, `bottom`, nanodegrees) and
//!   `required_features` (4).
//! - `PrimitiveBlock`: `stringtable` (1), `primitivegroup` (2), `granularity` (17, default 100),
//!   `lat_offset` (19) and `lon_offset` (20). Per group: `DenseNodes` (2: `id` 1, `lat` 8,
//!   `lon` 9, delta-coded `sint64`), plain `Node`s (1: `id` 1, `lat` 8, `lon` 9), `Way`s
//!   (3: `id` 1, `keys` 2, `vals` 3, delta-coded `refs` 8) and the number of `Relation`s (4).
//!
//! Everything else (`DenseInfo`, `Info`, node tags, relation members, changesets) is skipped
//! without being decoded. A coordinate is `offset + granularity · value` nanodegrees, stored
//! as `⌊nano / 100⌋` (rounded toward zero) in 1e-7 degree; out of range it is counted as an
//! invalid node. A way's tags are looked up by string-table index: a slot per string, computed
//! once per block; only ways with a `highway` tag have their refs decoded.
//!
//! Within a group, dense nodes come before plain nodes and then ways, whatever the field order
//! (the order in which the `osmpbf` crate reports them, so the node order and thus the
//! duplicate handling are the same). The packed arrays must be packed (as the proto declares
//! them and every writer emits them); a group with two `DenseNodes`, arrays of different
//! lengths, a string that is not UTF-8 where one is needed and every wire-level defect
//! ([`super::protobuf`]) are errors.

use super::pbf::BlobPart;
use super::protobuf::{delta_decode, zigzag, Fields, Packed, Value, WireError};
use super::tags::{interpret, ClassWeights, WayTags};
use crate::traffic::BoundingBox;

/// What a header block says.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeaderInfo {
    pub bounds: Option<BoundingBox>,
    pub required_features: Vec<String>,
}

/// Decodes a `HeaderBlock`.
pub fn decode_header(raw: &[u8]) -> Result<HeaderInfo, WireError> {
    let mut info = HeaderInfo::default();
    let mut fields = Fields::new(raw);
    while let Some((field, value)) = fields.next_field()? {
        match field {
            1 => {
                let mut side = [None; 4];
                let mut bbox = Fields::new(value.bytes("HeaderBlock.bbox is not a message")?);
                while let Some((f, v)) = bbox.next_field()? {
                    if (1..=4).contains(&f) {
                        let v = v.varint("a HeaderBBox side is not a varint")?;
                        side[f as usize - 1] = Some(zigzag(v) as f64 * 1.0e-9);
                    }
                }
                let [Some(left), Some(right), Some(top), Some(bottom)] = side else {
                    return Err("HeaderBBox lacks one of left, right, top, bottom");
                };
                info.bounds = Some(BoundingBox {
                    min_lat: top.min(bottom),
                    max_lat: top.max(bottom),
                    min_lon: left.min(right),
                    max_lon: left.max(right),
                });
            }
            4 => {
                let text = value.bytes("a required feature is not a string")?;
                let text =
                    std::str::from_utf8(text).map_err(|_| "a required feature is not UTF-8")?;
                info.required_features.push(text.to_string());
            }
            _ => {}
        }
    }
    Ok(info)
}

/// Coordinate scale of a block.
#[derive(Debug, Clone, Copy)]
struct Scale {
    granularity: i64,
    lat_offset: i64,
    lon_offset: i64,
}

impl Scale {
    /// 1e-7 degree of a stored value, if in `±limit`.
    #[inline]
    fn e7(self, offset: i64, value: i64, limit: i64) -> Option<i32> {
        let e7 = offset.wrapping_add(self.granularity.wrapping_mul(value)) / 100;
        (-limit..=limit).contains(&e7).then_some(e7 as i32)
    }

    #[inline]
    fn push(self, part: &mut BlobPart, id: i64, lat: i64, lon: i64) {
        part.counts.nodes += 1;
        match (
            self.e7(self.lat_offset, lat, 900_000_000),
            self.e7(self.lon_offset, lon, 1_800_000_000),
        ) {
            (Some(lat), Some(lon)) => {
                part.ids.push(id);
                part.lat_e7.push(lat);
                part.lon_e7.push(lon);
            }
            _ => part.counts.invalid_nodes += 1,
        }
    }
}

/// The [`WayTags`] slot of `highway`.
const HIGHWAY_SLOT: u8 = 0;

/// Buffers a thread reuses from block to block.
#[derive(Debug, Default)]
pub struct Scratch {
    /// The [`WayTags`] slot of each string of the block (`u8::MAX`: a key the reader does not
    /// use).
    slots: Vec<u8>,
}

/// Decodes a `PrimitiveBlock` into `part`.
pub fn decode_primitive(
    raw: &[u8],
    weights: &ClassWeights,
    part: &mut BlobPart,
    scratch: &mut Scratch,
) -> Result<(), WireError> {
    let mut strings: Vec<&[u8]> = Vec::new();
    let mut groups = Vec::new();
    let mut scale = Scale {
        granularity: 100,
        lat_offset: 0,
        lon_offset: 0,
    };
    let mut fields = Fields::new(raw);
    while let Some((field, value)) = fields.next_field()? {
        match field {
            1 => {
                let mut table = Fields::new(value.bytes("the string table is not a message")?);
                while let Some((f, v)) = table.next_field()? {
                    if f == 1 {
                        strings.push(v.bytes("a string is not length-delimited")?);
                    }
                }
            }
            2 => groups.push(value.bytes("a PrimitiveGroup is not a message")?),
            // int32 granularity: the low 32 bits, as protobuf's int32 decoding takes them.
            17 => {
                scale.granularity = i64::from(value.varint("granularity is not a varint")? as i32)
            }
            19 => scale.lat_offset = value.varint("lat_offset is not a varint")? as i64,
            20 => scale.lon_offset = value.varint("lon_offset is not a varint")? as i64,
            _ => {}
        }
    }
    scratch.slots.clear();
    scratch.slots.extend(
        strings
            .iter()
            .map(|s| WayTags::key_index(s).map_or(u8::MAX, |k| k as u8)),
    );
    for group in groups {
        decode_group(group, &strings, scale, weights, part, scratch)?;
    }
    Ok(())
}

fn decode_group(
    group: &[u8],
    strings: &[&[u8]],
    scale: Scale,
    weights: &ClassWeights,
    part: &mut BlobPart,
    scratch: &mut Scratch,
) -> Result<(), WireError> {
    let mut dense_seen = false;
    let mut fields = Fields::new(group);
    while let Some((field, value)) = fields.next_field()? {
        if field == 2 {
            if dense_seen {
                return Err("a PrimitiveGroup holds two DenseNodes");
            }
            dense_seen = true;
            decode_dense(value.bytes("DenseNodes is not a message")?, scale, part)?;
        }
    }
    let mut fields = Fields::new(group);
    while let Some((field, value)) = fields.next_field()? {
        if field == 1 {
            decode_node(value.bytes("a Node is not a message")?, scale, part)?;
        }
    }
    let mut fields = Fields::new(group);
    while let Some((field, value)) = fields.next_field()? {
        match field {
            3 => decode_way(
                value.bytes("a Way is not a message")?,
                strings,
                &scratch.slots,
                weights,
                part,
            )?,
            4 => part.counts.relations += 1,
            _ => {}
        }
    }
    Ok(())
}

/// The bytes of a packed field, refusing a second occurrence.
fn packed_once<'a>(
    slot: &mut Option<&'a [u8]>,
    value: Value<'a>,
    what: WireError,
) -> Result<(), WireError> {
    if slot.is_some() {
        return Err(what);
    }
    *slot = Some(value.bytes(what)?);
    Ok(())
}

fn decode_dense(dense: &[u8], scale: Scale, part: &mut BlobPart) -> Result<(), WireError> {
    let (mut ids, mut lats, mut lons) = (None, None, None);
    let mut fields = Fields::new(dense);
    while let Some((field, value)) = fields.next_field()? {
        match field {
            1 => packed_once(&mut ids, value, "DenseNodes.id is not one packed array")?,
            8 => packed_once(&mut lats, value, "DenseNodes.lat is not one packed array")?,
            9 => packed_once(&mut lons, value, "DenseNodes.lon is not one packed array")?,
            _ => {}
        }
    }
    // The three arrays in lockstep: one pass, no intermediate buffers.
    let (mut ids, mut lats, mut lons) = (
        Packed::new(ids.unwrap_or_default()),
        Packed::new(lats.unwrap_or_default()),
        Packed::new(lons.unwrap_or_default()),
    );
    let n = ids.count();
    part.ids.reserve(n);
    part.lat_e7.reserve(n);
    part.lon_e7.reserve(n);
    let (mut id, mut lat, mut lon) = (0i64, 0i64, 0i64);
    loop {
        match (ids.next_value()?, lats.next_value()?, lons.next_value()?) {
            (Some(a), Some(b), Some(c)) => {
                id = id.wrapping_add(zigzag(a));
                lat = lat.wrapping_add(zigzag(b));
                lon = lon.wrapping_add(zigzag(c));
                scale.push(part, id, lat, lon);
            }
            (None, None, None) => return Ok(()),
            _ => return Err("DenseNodes has arrays of different lengths (id, lat, lon)"),
        }
    }
}

fn decode_node(node: &[u8], scale: Scale, part: &mut BlobPart) -> Result<(), WireError> {
    let (mut id, mut lat, mut lon) = (None, None, None);
    let mut fields = Fields::new(node);
    while let Some((field, value)) = fields.next_field()? {
        let target = match field {
            1 => &mut id,
            8 => &mut lat,
            9 => &mut lon,
            _ => continue,
        };
        *target = Some(zigzag(
            value.varint("a Node's id, lat or lon is not a varint")?,
        ));
    }
    let (Some(id), Some(lat), Some(lon)) = (id, lat, lon) else {
        return Err("a Node lacks its id, lat or lon");
    };
    scale.push(part, id, lat, lon);
    Ok(())
}

fn decode_way(
    way: &[u8],
    strings: &[&[u8]],
    slots: &[u8],
    weights: &ClassWeights,
    part: &mut BlobPart,
) -> Result<(), WireError> {
    let (mut id, mut keys, mut vals, mut refs) = (None, None, None, None);
    let mut fields = Fields::new(way);
    while let Some((field, value)) = fields.next_field()? {
        match field {
            1 => id = Some(value.varint("Way.id is not a varint")? as i64),
            2 => packed_once(&mut keys, value, "Way.keys is not one packed array")?,
            3 => packed_once(&mut vals, value, "Way.vals is not one packed array")?,
            8 => packed_once(&mut refs, value, "Way.refs is not one packed array")?,
            _ => {}
        }
    }
    let id = id.ok_or("a Way lacks its id")?;
    part.counts.ways += 1;
    // Most ways (buildings, land use) have no `highway` key (slot 0): skip them on the keys
    // alone.
    let mut keys_only = Packed::new(keys.unwrap_or_default());
    let mut road = false;
    while let Some(k) = keys_only.next_value()? {
        if usize::try_from(k).ok().and_then(|k| slots.get(k)) == Some(&HIGHWAY_SLOT) {
            road = true;
            break;
        }
    }
    if !road {
        return Ok(());
    }
    let mut tags = WayTags::default();
    let (mut keys, mut vals) = (
        Packed::new(keys.unwrap_or_default()),
        Packed::new(vals.unwrap_or_default()),
    );
    loop {
        let (k, v) = match (keys.next_value()?, vals.next_value()?) {
            (Some(k), Some(v)) => (k, v),
            (None, None) => break,
            _ => return Err("a Way has keys and vals of different lengths"),
        };
        let slot = usize::try_from(k)
            .ok()
            .and_then(|k| slots.get(k))
            .copied()
            .unwrap_or(u8::MAX);
        if slot == u8::MAX {
            continue;
        }
        let value = usize::try_from(v)
            .ok()
            .and_then(|v| strings.get(v))
            .and_then(|s| std::str::from_utf8(s).ok());
        if let Some(value) = value {
            tags.set(usize::from(slot), value);
        }
    }
    if tags.highway.is_none() {
        // The value was not UTF-8.
        return Ok(());
    }
    if let Some(attrs) = interpret(&tags, weights, &mut part.counts.tags) {
        let start = part.refs.len();
        delta_decode(refs.unwrap_or_default(), &mut part.refs, |x| x)?;
        part.ways.push(super::network::RoadWay {
            id,
            attrs,
            refs: start..part.refs.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_highway_slot_is_the_highway_key() {
        assert_eq!(
            super::super::tags::TAG_KEYS[usize::from(super::HIGHWAY_SLOT)],
            "highway"
        );
    }
}
