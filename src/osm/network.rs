//! The road network read from an OSM file: node coordinates and the drivable ways.

use serde::Serialize;

use super::tags::{RoadAttrs, TagCounts};
use crate::traffic::BoundingBox;

/// Node coordinates sorted by id, in units of 1e-7 degree (OSM's own precision).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeTable {
    ids: Vec<i64>,
    lat_e7: Vec<i32>,
    lon_e7: Vec<i32>,
}

/// Converts degrees to 1e-7 degree, if in range.
pub fn to_e7(lat: f64, lon: f64) -> Option<(i32, i32)> {
    ((-90.0..=90.0).contains(&lat) && (-180.0..=180.0).contains(&lon))
        .then(|| ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32))
}

impl NodeTable {
    /// Builds the table from parallel vectors in any order. Returns it and the number of
    /// duplicate ids dropped (the first occurrence is kept).
    pub fn new(ids: Vec<i64>, lat_e7: Vec<i32>, lon_e7: Vec<i32>) -> (Self, u64) {
        let sorted = ids.windows(2).all(|w| w[0] < w[1]);
        if sorted {
            return (
                Self {
                    ids,
                    lat_e7,
                    lon_e7,
                },
                0,
            );
        }
        let mut order: Vec<u32> = (0..ids.len() as u32).collect();
        // Stable: among equal ids the first read stays first.
        order.sort_by_key(|&i| ids[i as usize]);
        let mut table = Self {
            ids: Vec::with_capacity(ids.len()),
            lat_e7: Vec::with_capacity(ids.len()),
            lon_e7: Vec::with_capacity(ids.len()),
        };
        let mut duplicates = 0;
        for i in order {
            let i = i as usize;
            if table.ids.last() == Some(&ids[i]) {
                duplicates += 1;
                continue;
            }
            table.ids.push(ids[i]);
            table.lat_e7.push(lat_e7[i]);
            table.lon_e7.push(lon_e7[i]);
        }
        (table, duplicates)
    }

    /// (lat, lon) in degrees of a node.
    pub fn get(&self, id: i64) -> Option<(f64, f64)> {
        let i = self.ids.binary_search(&id).ok()?;
        Some((
            f64::from(self.lat_e7[i]) * 1e-7,
            f64::from(self.lon_e7[i]) * 1e-7,
        ))
    }

    /// (lat, lon) in degrees of a node and its index, searching outward from `hint` (the
    /// index of a node with a nearby id, as consecutive nodes of a way usually are): an
    /// exponential search, `O(log |index − hint|)` steps instead of `O(log n)` cache misses.
    pub fn get_near(&self, id: i64, hint: usize) -> Option<((f64, f64), usize)> {
        let ids = &self.ids;
        let h = hint.min(ids.len().checked_sub(1)?);
        let found = if ids[h] == id {
            Some(h)
        } else if ids[h] < id {
            // Bounds h + bound/2 .. h + bound, doubling (at most 64 times).
            let mut bound = 1usize;
            while h + bound < ids.len() && ids[h + bound] < id {
                bound *= 2;
            }
            let (lo, hi) = (h + bound / 2 + 1, (h + bound + 1).min(ids.len()));
            ids[lo..hi].binary_search(&id).ok().map(|i| lo + i)
        } else {
            let mut bound = 1usize;
            while bound <= h && ids[h - bound] > id {
                bound *= 2;
            }
            let (lo, hi) = (h.saturating_sub(bound), h - bound / 2);
            ids[lo..hi].binary_search(&id).ok().map(|i| lo + i)
        }?;
        Some((
            (
                f64::from(self.lat_e7[found]) * 1e-7,
                f64::from(self.lon_e7[found]) * 1e-7,
            ),
            found,
        ))
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }
}

/// One drivable way: its attributes and its node references.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadWay {
    pub id: i64,
    pub attrs: RoadAttrs,
    /// Range into [`RoadNetwork::refs`].
    pub refs: std::ops::Range<usize>,
}

/// Counts of a read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ReadCounts {
    pub nodes: u64,
    /// Nodes with a missing or out-of-range coordinate.
    pub invalid_nodes: u64,
    pub duplicate_nodes: u64,
    pub ways: u64,
    /// Way node references that did not parse (XML only).
    pub invalid_refs: u64,
    pub relations: u64,
    pub tags: TagCounts,
}

impl ReadCounts {
    /// Adds another set of counts.
    pub fn add(&mut self, o: &ReadCounts) {
        self.nodes += o.nodes;
        self.invalid_nodes += o.invalid_nodes;
        self.duplicate_nodes += o.duplicate_nodes;
        self.ways += o.ways;
        self.invalid_refs += o.invalid_refs;
        self.relations += o.relations;
        self.tags.add(&o.tags);
    }
}

/// Which file format was read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OsmFormat {
    /// OSM XML (`.osm`).
    Xml,
    /// OSM protocol-buffer binary format (`.osm.pbf`).
    Pbf,
}

/// The drivable road network of an OSM file.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadNetwork {
    pub format: OsmFormat,
    pub nodes: NodeTable,
    pub ways: Vec<RoadWay>,
    pub refs: Vec<i64>,
    /// The file's own bounds (`<bounds>` in XML, the header block's bbox in PBF).
    pub bounds: Option<BoundingBox>,
    pub counts: ReadCounts,
}

impl RoadNetwork {
    /// The node ids of a way.
    pub fn way_refs(&self, way: &RoadWay) -> &[i64] {
        &self.refs[way.refs.clone()]
    }

    /// The box around every node that a road references.
    pub fn road_extent(&self) -> Option<BoundingBox> {
        let mut b: Option<BoundingBox> = None;
        for &id in &self.refs {
            if let Some((lat, lon)) = self.nodes.get(id) {
                let e = b.get_or_insert(BoundingBox {
                    min_lat: lat,
                    min_lon: lon,
                    max_lat: lat,
                    max_lon: lon,
                });
                e.min_lat = e.min_lat.min(lat);
                e.max_lat = e.max_lat.max(lat);
                e.min_lon = e.min_lon.min(lon);
                e.max_lon = e.max_lon.max(lon);
            }
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsorted_nodes_are_sorted_and_deduplicated() {
        let (t, dup) = NodeTable::new(vec![5, 2, 5, 9], vec![50, 20, 51, 90], vec![1, 2, 3, 4]);
        assert_eq!(dup, 1);
        assert_eq!(t.len(), 3);
        // The first of the two id-5 nodes is kept.
        let e7 = |v: i32| f64::from(v) * 1e-7;
        assert_eq!(t.get(5), Some((e7(50), e7(1))));
        assert_eq!(t.get(2), Some((e7(20), e7(2))));
        assert_eq!(t.get(3), None);
    }

    #[test]
    fn the_search_near_a_hint_finds_what_binary_search_finds() {
        // Ids 0, 3, 6, ..., 2997; every id in -5..3005 from every hint in a spread.
        let ids: Vec<i64> = (0..1000).map(|i| 3 * i).collect();
        let (t, _) = NodeTable::new(ids.clone(), vec![0; 1000], (0..1000).collect());
        for id in -5..3005 {
            let expected = ids.binary_search(&id).ok();
            for hint in [0, 1, 2, 17, 333, 500, 998, 999, 5000] {
                let got = t.get_near(id, hint).map(|(p, i)| {
                    assert_eq!(p, t.get(id).unwrap());
                    i
                });
                assert_eq!(got, expected, "id {id} hint {hint}");
            }
        }
        assert_eq!(NodeTable::default().get_near(1, 0), None);
    }
}
