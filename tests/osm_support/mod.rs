//! Synthetic OpenStreetMap data for the OSM tests and the ingest bench: an in-memory map with
//! writers for OSM XML and for OSM PBF (protocol buffers encoded by hand, zlib by flate2), and
//! generators for a Manhattan grid, a radial city and a city-sized street grid with buildings.
//!
//! PBF layout written (the OSM wiki's PBF Format, proto files `fileformat.proto` and
//! `osmformat.proto`): a `BlobHeader` length (4 bytes, big-endian), the `BlobHeader`
//! (`type`, `datasize`) and the `Blob` (`raw_size`, `zlib_data`). The first blob is an
//! `OSMHeader` (bbox, required features `OsmSchema-V0.6` and `DenseNodes`), then `OSMData`
//! blocks of at most 8 000 entities: nodes as `DenseNodes` with `DenseInfo`, then ways with
//! `Info`, as osmium writes them. Granularity 100 (1e-7°), no offsets.

#![allow(dead_code)]

use std::io::Write;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Metres per degree of latitude and of longitude near `lat` (WGS84 radii of curvature).
pub fn metres_per_degree(lat: f64) -> (f64, f64) {
    let a = 6_378_137.0;
    let e2 = 6.694_379_990_14e-3;
    let phi = lat.to_radians();
    let s2 = phi.sin().powi(2);
    let n = a / (1.0 - e2 * s2).sqrt();
    let m = a * (1.0 - e2) / (1.0 - e2 * s2).powf(1.5);
    (m.to_radians(), (n * phi.cos()).to_radians())
}

/// Tags of an element.
pub type Tags = Vec<(String, String)>;
/// A node: id, latitude, longitude, tags.
pub type Node = (i64, f64, f64, Tags);
/// A way: id, node refs, tags.
pub type Way = (i64, Vec<i64>, Tags);

/// A map: nodes (id, lat, lon, tags) and ways (id, node refs, tags).
#[derive(Debug, Default, Clone)]
pub struct OsmMap {
    pub nodes: Vec<Node>,
    pub ways: Vec<Way>,
    /// min_lat, min_lon, max_lat, max_lon.
    pub bounds: Option<[f64; 4]>,
    /// Required features written after `OsmSchema-V0.6` and `DenseNodes`.
    pub required_features: Vec<String>,
    /// Node ids grow by 1 + (a pseudo-random number below this); 0 or 1: consecutive ids.
    /// Real extracts hold a sparse subset of the planet's ids, which makes their PBF larger.
    pub id_spread: u64,
    pub last_node_id: i64,
    /// Relations: id and tags (no members; readers only count them).
    pub relations: Vec<(i64, Tags)>,
    /// How the PBF writer stores coordinates and nodes.
    pub encoding: PbfEncoding,
}

/// PBF writer options beyond the defaults (dense nodes, granularity 100, no offsets).
#[derive(Debug, Default, Clone, Copy)]
pub struct PbfEncoding {
    /// Write plain `Node` messages instead of `DenseNodes`.
    pub plain_nodes: bool,
    /// `PrimitiveBlock.granularity` in nanodegrees (0: not written, the default 100).
    pub granularity: i64,
    /// `lat_offset` and `lon_offset`, nanodegrees.
    pub offset_nano: (i64, i64),
}

pub fn tags(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

impl OsmMap {
    pub fn node(&mut self, lat: f64, lon: f64) -> i64 {
        self.tagged_node(lat, lon, Vec::new())
    }

    pub fn tagged_node(&mut self, lat: f64, lon: f64, t: Vec<(String, String)>) -> i64 {
        let step = if self.id_spread > 1 {
            // SplitMix64 of the index: a reproducible gap.
            let mut z = (self.nodes.len() as u64).wrapping_add(0x9e37_79b9_7f4a_7c15);
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            1 + ((z ^ (z >> 31)) % self.id_spread) as i64
        } else {
            1
        };
        self.last_node_id = self.last_node_id.max(999) + step;
        let id = self.last_node_id;
        self.nodes.push((id, lat, lon, t));
        id
    }

    pub fn way(&mut self, refs: Vec<i64>, t: Vec<(String, String)>) -> i64 {
        let id = 500_000 + self.ways.len() as i64;
        self.ways.push((id, refs, t));
        id
    }

    /// OSM XML, nodes first, as the API writes it.
    pub fn to_xml(&self) -> String {
        let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<osm version=\"0.6\" generator=\"cmm-accuracy tests\">\n");
        if let Some([a, b, c, d]) = self.bounds {
            s += &format!(
                " <bounds minlat=\"{a:.7}\" minlon=\"{b:.7}\" maxlat=\"{c:.7}\" maxlon=\"{d:.7}\"/>\n"
            );
        }
        for (id, lat, lon, t) in &self.nodes {
            if t.is_empty() {
                s += &format!(
                    " <node id=\"{id}\" version=\"1\" lat=\"{lat:.7}\" lon=\"{lon:.7}\"/>\n"
                );
            } else {
                s += &format!(
                    " <node id=\"{id}\" version=\"1\" lat=\"{lat:.7}\" lon=\"{lon:.7}\">\n"
                );
                for (k, v) in t {
                    s += &format!("  <tag k=\"{k}\" v=\"{v}\"/>\n");
                }
                s += " </node>\n";
            }
        }
        for (id, refs, t) in &self.ways {
            s += &format!(" <way id=\"{id}\" version=\"1\">\n");
            for r in refs {
                s += &format!("  <nd ref=\"{r}\"/>\n");
            }
            for (k, v) in t {
                s += &format!("  <tag k=\"{k}\" v=\"{v}\"/>\n");
            }
            s += " </way>\n";
        }
        s += "</osm>\n";
        s
    }

    /// OSM PBF (see the module documentation), zlib level `level`.
    pub fn to_pbf(&self, level: u32) -> Vec<u8> {
        let mut out = Vec::new();
        let mut header = Vec::new();
        if let Some([a, b, c, d]) = self.bounds {
            let mut bbox = Vec::new();
            let nano = |x: f64| (x * 1e9).round() as i64;
            sint_field(&mut bbox, 1, nano(b));
            sint_field(&mut bbox, 2, nano(d));
            sint_field(&mut bbox, 3, nano(c));
            sint_field(&mut bbox, 4, nano(a));
            bytes_field(&mut header, 1, &bbox);
        }
        bytes_field(&mut header, 4, b"OsmSchema-V0.6");
        bytes_field(&mut header, 4, b"DenseNodes");
        for f in &self.required_features {
            bytes_field(&mut header, 4, f.as_bytes());
        }
        bytes_field(&mut header, 16, b"cmm-accuracy tests");
        write_blob(&mut out, "OSMHeader", &header, level);
        let e = self.encoding;
        for chunk in self.nodes.chunks(8000) {
            let block = if e.plain_nodes {
                node_block(chunk, e)
            } else {
                dense_block(chunk, e)
            };
            write_blob(&mut out, "OSMData", &block, level);
        }
        for chunk in self.ways.chunks(8000) {
            write_blob(&mut out, "OSMData", &way_block(chunk, e), level);
        }
        for chunk in self.relations.chunks(8000) {
            write_blob(&mut out, "OSMData", &relation_block(chunk, e), level);
        }
        out
    }
}

pub fn varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

pub fn key(buf: &mut Vec<u8>, field: u32, wire: u8) {
    varint(buf, (u64::from(field) << 3) | u64::from(wire));
}

pub fn uint_field(buf: &mut Vec<u8>, field: u32, v: u64) {
    key(buf, field, 0);
    varint(buf, v);
}

pub fn sint_field(buf: &mut Vec<u8>, field: u32, v: i64) {
    uint_field(buf, field, zigzag(v));
}

pub fn bytes_field(buf: &mut Vec<u8>, field: u32, data: &[u8]) {
    key(buf, field, 2);
    varint(buf, data.len() as u64);
    buf.extend_from_slice(data);
}

pub fn packed(buf: &mut Vec<u8>, field: u32, values: impl Iterator<Item = u64>) {
    let mut body = Vec::new();
    for v in values {
        varint(&mut body, v);
    }
    bytes_field(buf, field, &body);
}

fn deltas(values: impl Iterator<Item = i64>) -> Vec<u64> {
    let mut last = 0;
    values
        .map(|v| {
            let d = v - last;
            last = v;
            zigzag(d)
        })
        .collect()
}

/// zlib of `raw` at `level`.
pub fn zlib(raw: &[u8], level: u32) -> Vec<u8> {
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::new(level));
    z.write_all(raw).unwrap();
    z.finish().unwrap()
}

/// One frame: a `Blob` of `raw` zlib-compressed at `level`, with its `raw_size`.
pub fn write_blob(out: &mut Vec<u8>, kind: &str, raw: &[u8], level: u32) {
    let mut blob = Vec::new();
    uint_field(&mut blob, 2, raw.len() as u64);
    bytes_field(&mut blob, 3, &zlib(raw, level));
    write_frame(out, kind, &blob);
}

/// One frame around an already encoded `Blob` message.
pub fn write_frame(out: &mut Vec<u8>, kind: &str, blob: &[u8]) {
    let mut header = Vec::new();
    bytes_field(&mut header, 1, kind.as_bytes());
    uint_field(&mut header, 3, blob.len() as u64);
    out.extend_from_slice(&(header.len() as u32).to_be_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(blob);
}

/// A block's string table: index 0 is the empty string.
#[derive(Default)]
struct Strings {
    list: Vec<String>,
    index: std::collections::HashMap<String, u64>,
}

impl Strings {
    fn new() -> Self {
        let mut s = Self::default();
        s.get("");
        s
    }
    fn get(&mut self, text: &str) -> u64 {
        if let Some(&i) = self.index.get(text) {
            return i;
        }
        let i = self.list.len() as u64;
        self.list.push(text.to_string());
        self.index.insert(text.to_string(), i);
        i
    }
    fn encode(&self) -> Vec<u8> {
        let mut t = Vec::new();
        for s in &self.list {
            bytes_field(&mut t, 1, s.as_bytes());
        }
        t
    }
}

fn block(strings: &Strings, group: &[u8], e: PbfEncoding) -> Vec<u8> {
    let mut b = Vec::new();
    bytes_field(&mut b, 1, &strings.encode());
    bytes_field(&mut b, 2, group);
    if e.granularity != 0 {
        uint_field(&mut b, 17, e.granularity as u64);
    }
    if e.offset_nano != (0, 0) {
        uint_field(&mut b, 19, e.offset_nano.0 as u64);
        uint_field(&mut b, 20, e.offset_nano.1 as u64);
    }
    b
}

/// A coordinate in the block's units: `(nano − offset) / granularity`, rounded (by default
/// `round(x · 1e7)`, as the XML writer's 7 decimals).
fn stored(x: f64, offset: i64, e: PbfEncoding) -> i64 {
    if e.granularity == 0 && offset == 0 {
        return (x * 1e7).round() as i64;
    }
    let g = if e.granularity == 0 {
        100
    } else {
        e.granularity
    };
    ((x * 1e9 - offset as f64) / g as f64).round() as i64
}

/// Plain `Node` messages with their tags.
fn node_block(nodes: &[Node], e: PbfEncoding) -> Vec<u8> {
    let mut strings = Strings::new();
    let mut group = Vec::new();
    for (id, lat, lon, t) in nodes {
        let mut n = Vec::new();
        sint_field(&mut n, 1, *id);
        if !t.is_empty() {
            packed(
                &mut n,
                2,
                t.iter()
                    .map(|(k, _)| strings.get(k))
                    .collect::<Vec<_>>()
                    .into_iter(),
            );
            packed(
                &mut n,
                3,
                t.iter()
                    .map(|(_, v)| strings.get(v))
                    .collect::<Vec<_>>()
                    .into_iter(),
            );
        }
        sint_field(&mut n, 8, stored(*lat, e.offset_nano.0, e));
        sint_field(&mut n, 9, stored(*lon, e.offset_nano.1, e));
        bytes_field(&mut group, 1, &n);
    }
    block(&strings, &group, e)
}

/// Relations with tags and no members.
fn relation_block(relations: &[(i64, Tags)], e: PbfEncoding) -> Vec<u8> {
    let mut strings = Strings::new();
    let mut group = Vec::new();
    for (id, t) in relations {
        let mut r = Vec::new();
        uint_field(&mut r, 1, *id as u64);
        packed(
            &mut r,
            2,
            t.iter()
                .map(|(k, _)| strings.get(k))
                .collect::<Vec<_>>()
                .into_iter(),
        );
        packed(
            &mut r,
            3,
            t.iter()
                .map(|(_, v)| strings.get(v))
                .collect::<Vec<_>>()
                .into_iter(),
        );
        bytes_field(&mut group, 4, &r);
    }
    block(&strings, &group, e)
}

fn dense_block(nodes: &[Node], e: PbfEncoding) -> Vec<u8> {
    let mut strings = Strings::new();
    let mut keys_vals = Vec::new();
    for (_, _, _, t) in nodes {
        for (k, v) in t {
            keys_vals.push(strings.get(k));
            keys_vals.push(strings.get(v));
        }
        keys_vals.push(0);
    }
    let mut dense = Vec::new();
    packed(&mut dense, 1, deltas(nodes.iter().map(|n| n.0)).into_iter());
    let mut info = Vec::new();
    packed(&mut info, 1, nodes.iter().map(|_| 1));
    packed(
        &mut info,
        2,
        deltas(nodes.iter().map(|n| 1_400_000_000 + (n.0 % 97) * 3_600)).into_iter(),
    );
    packed(
        &mut info,
        3,
        deltas(nodes.iter().map(|n| 20_000_000 + n.0 / 50)).into_iter(),
    );
    bytes_field(&mut dense, 5, &info);
    packed(
        &mut dense,
        8,
        deltas(nodes.iter().map(|n| stored(n.1, e.offset_nano.0, e))).into_iter(),
    );
    packed(
        &mut dense,
        9,
        deltas(nodes.iter().map(|n| stored(n.2, e.offset_nano.1, e))).into_iter(),
    );
    if keys_vals.iter().any(|&k| k != 0) {
        packed(&mut dense, 10, keys_vals.into_iter());
    }
    let mut group = Vec::new();
    bytes_field(&mut group, 2, &dense);
    block(&strings, &group, e)
}

fn way_block(ways: &[Way], e: PbfEncoding) -> Vec<u8> {
    let mut strings = Strings::new();
    let mut group = Vec::new();
    for (id, refs, t) in ways {
        let mut w = Vec::new();
        uint_field(&mut w, 1, *id as u64);
        let keys: Vec<u64> = t.iter().map(|(k, _)| strings.get(k)).collect();
        let vals: Vec<u64> = t.iter().map(|(_, v)| strings.get(v)).collect();
        if !keys.is_empty() {
            packed(&mut w, 2, keys.into_iter());
            packed(&mut w, 3, vals.into_iter());
        }
        let mut info = Vec::new();
        uint_field(&mut info, 1, 2);
        uint_field(&mut info, 2, 1_400_000_000 + (*id as u64 % 89) * 7_200);
        uint_field(&mut info, 3, 20_000_000 + *id as u64 / 40);
        bytes_field(&mut w, 4, &info);
        packed(&mut w, 8, deltas(refs.iter().copied()).into_iter());
        bytes_field(&mut group, 3, &w);
    }
    block(&strings, &group, e)
}

/// A perfect Manhattan grid of two-way residential streets: `streets` north–south and
/// `streets` east–west, `spacing_m` apart, starting `offset_m` east and north of
/// (`lat0`, `lon0`), each `(streets − 1) · spacing_m + 2 · offset_m` long, with a node at every
/// crossing. Bounds: the square from (lat0, lon0) of that side.
pub fn manhattan(lat0: f64, lon0: f64, streets: usize, spacing_m: f64, offset_m: f64) -> OsmMap {
    let (m_lat, m_lon) = metres_per_degree(lat0);
    let side = (streets - 1) as f64 * spacing_m + 2.0 * offset_m;
    let lat = |north: f64| lat0 + north / m_lat;
    let lon = |east: f64| lon0 + east / m_lon;
    let mut map = OsmMap {
        bounds: Some([lat0, lon0, lat(side), lon(side)]),
        ..OsmMap::default()
    };
    // Node (i, j) at east offset_m + i·spacing, north offset_m + j·spacing, plus the ends.
    let stops: Vec<f64> = std::iter::once(0.0)
        .chain((0..streets).map(|i| offset_m + i as f64 * spacing_m))
        .chain(std::iter::once(side))
        .collect();
    let mut ids = std::collections::HashMap::new();
    for (a, &e) in stops.iter().enumerate() {
        for (b, &n) in stops.iter().enumerate() {
            let on_street = (1..=streets).contains(&a) || (1..=streets).contains(&b);
            if on_street {
                ids.insert((a, b), map.node(lat(n), lon(e)));
            }
        }
    }
    let street = tags(&[("highway", "residential"), ("name", "Grid Street")]);
    for i in 1..=streets {
        map.way(
            (0..stops.len()).map(|b| ids[&(i, b)]).collect(),
            street.clone(),
        );
        map.way(
            (0..stops.len()).map(|a| ids[&(a, i)]).collect(),
            street.clone(),
        );
    }
    map
}

/// A radial city: `spokes` two-way residential roads of `length_m` from a centre, at bearings
/// `offset_deg + k · 360/spokes`, each with a node every `step_m`. Bounds: the square of side
/// `2 · length_m + 400 m` around the centre.
pub fn radial(
    lat0: f64,
    lon0: f64,
    spokes: usize,
    length_m: f64,
    step_m: f64,
    offset_deg: f64,
) -> OsmMap {
    let (m_lat, m_lon) = metres_per_degree(lat0);
    let half = length_m + 200.0;
    let mut map = OsmMap {
        bounds: Some([
            lat0 - half / m_lat,
            lon0 - half / m_lon,
            lat0 + half / m_lat,
            lon0 + half / m_lon,
        ]),
        ..OsmMap::default()
    };
    let centre = map.node(lat0, lon0);
    let steps = (length_m / step_m).round() as usize;
    for k in 0..spokes {
        let bearing = (offset_deg + k as f64 * 360.0 / spokes as f64).to_radians();
        let mut refs = vec![centre];
        for s in 1..=steps {
            let r = s as f64 * step_m;
            refs.push(map.node(
                lat0 + r * bearing.cos() / m_lat,
                lon0 + r * bearing.sin() / m_lon,
            ));
        }
        map.way(refs, tags(&[("highway", "residential")]));
    }
    map
}

/// A city-sized synthetic extract: a `side_km` square street grid (100 m blocks; every 8th
/// street primary, every 4th tertiary, the rest residential, every 3rd residential one-way)
/// with a node every 25 m, and `buildings` closed building ways of 4 corners per block, plus
/// address tags and some POI nodes, so that roads are a minority of the content as in real
/// extracts. Coordinates are jittered by a seeded ChaCha8 (up to 1 m); node ids have gaps of
/// up to 2 000, as in a regional extract of the planet.
pub fn city(lat0: f64, lon0: f64, side_km: f64, buildings: usize, seed: u64) -> OsmMap {
    let (m_lat, m_lon) = metres_per_degree(lat0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let side = side_km * 1000.0;
    let mut map = OsmMap {
        bounds: Some([lat0, lon0, lat0 + side / m_lat, lon0 + side / m_lon]),
        id_spread: 2000,
        ..OsmMap::default()
    };
    let streets = (side / 100.0) as usize + 1;
    let class = |i: usize| match i {
        i if i % 8 == 0 => "primary",
        i if i % 4 == 0 => "tertiary",
        _ => "residential",
    };
    let jitter = |rng: &mut ChaCha8Rng| (rng.random::<f64>() - 0.5) * 2.0;
    for i in 0..streets {
        for vertical in [true, false] {
            let mut refs = Vec::new();
            for s in 0..=((side / 25.0) as usize) {
                let (e, n) = if vertical {
                    (i as f64 * 100.0, s as f64 * 25.0)
                } else {
                    (s as f64 * 25.0, i as f64 * 100.0)
                };
                let t = if s % 4 == 0 && i % 8 == 0 {
                    tags(&[("highway", "traffic_signals")])
                } else {
                    Vec::new()
                };
                refs.push(map.tagged_node(
                    lat0 + (n + jitter(&mut rng)) / m_lat,
                    lon0 + (e + jitter(&mut rng)) / m_lon,
                    t,
                ));
            }
            let mut t = tags(&[("highway", class(i)), ("name", &format!("Street {i}"))]);
            if class(i) == "residential" && i % 3 == 0 {
                t.push(("oneway".into(), "yes".into()));
            }
            if class(i) == "primary" {
                t.push(("lanes".into(), "4".into()));
                t.push(("maxspeed".into(), "35 mph".into()));
            }
            map.way(refs, t);
        }
    }
    let blocks = streets - 1;
    for bx in 0..blocks {
        for by in 0..blocks {
            for b in 0..buildings {
                let e = bx as f64 * 100.0 + 10.0 + (b % 4) as f64 * 20.0;
                let n = by as f64 * 100.0 + 10.0 + (b / 4) as f64 * 25.0;
                let corners: Vec<i64> = [(0.0, 0.0), (14.0, 0.0), (14.0, 12.0), (0.0, 12.0)]
                    .iter()
                    .map(|(de, dn)| {
                        map.node(
                            lat0 + (n + dn + jitter(&mut rng) * 0.2) / m_lat,
                            lon0 + (e + de + jitter(&mut rng) * 0.2) / m_lon,
                        )
                    })
                    .collect();
                let mut refs = corners.clone();
                refs.push(corners[0]);
                let number = format!("{}", 100 + b * 2);
                let street = format!("Street {bx}");
                map.way(
                    refs,
                    tags(&[
                        ("building", "yes"),
                        ("addr:housenumber", &number),
                        ("addr:street", &street),
                    ]),
                );
            }
            if (bx + by) % 5 == 0 {
                map.tagged_node(
                    lat0 + (by as f64 * 100.0 + 50.0) / m_lat,
                    lon0 + (bx as f64 * 100.0 + 50.0) / m_lon,
                    tags(&[("amenity", "cafe"), ("name", "Cafe")]),
                );
            }
        }
    }
    map
}

/// Reads OSM XML into a map, keeping ids, tags, relations and the bounds (for writing a real
/// extract as PBF). Nodes without coordinates are dropped.
pub fn from_xml(text: &str) -> OsmMap {
    use quick_xml::events::{BytesStart, Event};
    let attr = |e: &BytesStart<'_>, name: &str| -> Option<String> {
        e.attributes()
            .flatten()
            .find(|a| a.key.as_ref() == name)
            .map(|a| a.value.into_owned())
    };
    let num = |e: &BytesStart<'_>, name: &str| attr(e, name).and_then(|v| v.parse::<f64>().ok());
    let mut map = OsmMap::default();
    let mut reader = quick_xml::Reader::from_str(text);
    // The element being read: 0 none, 1 node, 2 way, 3 relation.
    let mut current = 0;
    loop {
        let (e, empty) = match reader.read_event().expect("XML") {
            Event::Start(e) => (e, false),
            Event::Empty(e) => (e, true),
            Event::End(_) => {
                current = 0;
                continue;
            }
            Event::Eof => break,
            _ => continue,
        };
        let id = || {
            attr(&e, "id")
                .and_then(|v| v.parse::<i64>().ok())
                .unwrap_or(0)
        };
        match e.name().as_ref() {
            "bounds" => {
                let b = ["minlat", "minlon", "maxlat", "maxlon"].map(|k| num(&e, k).unwrap());
                map.bounds = Some(b);
            }
            "node" => {
                if let (Some(lat), Some(lon)) = (num(&e, "lat"), num(&e, "lon")) {
                    map.nodes.push((id(), lat, lon, Vec::new()));
                    current = 1;
                }
            }
            "way" => {
                map.ways.push((id(), Vec::new(), Vec::new()));
                current = 2;
            }
            "relation" => {
                map.relations.push((id(), Vec::new()));
                current = 3;
            }
            "nd" if current == 2 => {
                let r = attr(&e, "ref").and_then(|v| v.parse().ok()).unwrap();
                map.ways.last_mut().unwrap().1.push(r);
            }
            "tag" => {
                let kv = (attr(&e, "k").unwrap(), attr(&e, "v").unwrap());
                match current {
                    1 => map.nodes.last_mut().unwrap().3.push(kv),
                    2 => map.ways.last_mut().unwrap().2.push(kv),
                    3 => map.relations.last_mut().unwrap().1.push(kv),
                    _ => {}
                }
            }
            _ => {}
        }
        if empty && matches!(e.name().as_ref(), "node" | "way" | "relation") {
            current = 0;
        }
    }
    map
}
