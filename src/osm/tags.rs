//! Road classes, their default traffic weights, and the tags that decide whether and in which
//! directions vehicles drive a way.
//!
//! # Drivable ways
//!
//! A way is a road when its `highway` value is one of [`RoadClass`] (the `_link` variants
//! count as their parent class) and it is not excluded by `area=yes` (a pedestrian square or a
//! parking lot outline) or by `access=no`, `vehicle=no`, `motor_vehicle=no` or `motorcar=no`.
//! `highway=footway`, `cycleway`, `path`, `steps`, `pedestrian`, `track`, `bus_stop`,
//! `construction`, `proposed` and every other value are not roads. `access=private`
//! (driveways) is kept: vehicles do drive there, and `service` already carries little weight.
//!
//! # Directions of travel
//!
//! `oneway=yes|true|1` adds the way's own direction, `oneway=-1|reverse` the reverse,
//! `oneway=no|false|0` both. Without a `oneway` tag, `highway=motorway` and
//! `junction=roundabout|circular` imply `oneway=yes` (the OSM conventions); every other way is
//! two-way. Other values (`reversible`, `alternating`, typos) are counted and read as two-way.
//!
//! # Weights
//!
//! Each direction of travel of a segment of length `L` adds `q · L` to its heading bin, where
//! `q` is the expected daily vehicles in that direction: the class's daily vehicles per lane
//! times the lanes in that direction. So a histogram holds **vehicle-metres per day** by
//! heading, and its total feeds the presence model ([`super::build`]). Per-lane volumes
//! ([`ClassWeights::default`]) are the urban vehicle-kilometres travelled per lane-kilometre in
//! 1998 by functional class, from the U.S. Bureau of Transportation Statistics, *National
//! Transportation Statistics 2000*, table 1-30M, divided by 365: Interstate 5 140 000 → 14 082,
//! other arterials 1 899 000 → 5 203, collectors 698 000 → 1 912, locals 191 000 → 523 vehicles
//! per lane per day. The mapping of OSM classes onto functional classes is the usual US one
//! (motorway = Interstate/freeway; trunk, primary and secondary = arterials; tertiary =
//! collector; the rest = local). `service` has no functional class; it is given a quarter of a
//! local street (an assumption: driveways and parking aisles carry little through traffic).
//!
//! Lanes per direction: `lanes/2` on a two-way way and `lanes` on a one-way way when `lanes` is
//! an integer in 1..=20; otherwise the class default (2 on motorway, trunk and primary, 1
//! elsewhere). `lanes:forward`/`lanes:backward` are not read.
//!
//! # Half-width
//!
//! Where `width` (metres: `7`, `7.5`, `7 m`; feet: `24'`) is tagged, the lane width is
//! `width / lanes` (total lanes, tagged or the class default for both directions) and the
//! half-width is half of it, accepted when the lane width lies in 2..=6 m (otherwise counted as
//! implausible). Everything else gets the paper's `w = 2 m`.

use serde::Serialize;

/// The paper's lane half-width, metres (section 5).
pub const DEFAULT_HALF_WIDTH_M: f64 = crate::traffic::predict::DEFAULT_HALF_WIDTH_M;

/// A drivable OSM road class (`highway=*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadClass {
    Motorway,
    Trunk,
    Primary,
    Secondary,
    Tertiary,
    Unclassified,
    Residential,
    LivingStreet,
    Road,
    Service,
}

/// Number of road classes.
pub const CLASS_COUNT: usize = 10;

/// Every class, in index order.
pub const CLASSES: [RoadClass; CLASS_COUNT] = [
    RoadClass::Motorway,
    RoadClass::Trunk,
    RoadClass::Primary,
    RoadClass::Secondary,
    RoadClass::Tertiary,
    RoadClass::Unclassified,
    RoadClass::Residential,
    RoadClass::LivingStreet,
    RoadClass::Road,
    RoadClass::Service,
];

impl RoadClass {
    /// The class of a `highway` value (`*_link` maps to its parent), or `None`.
    pub fn from_highway(value: &str) -> Option<RoadClass> {
        let base = value.strip_suffix("_link").unwrap_or(value);
        Some(match base {
            "motorway" => RoadClass::Motorway,
            "trunk" => RoadClass::Trunk,
            "primary" => RoadClass::Primary,
            "secondary" => RoadClass::Secondary,
            "tertiary" => RoadClass::Tertiary,
            "unclassified" if base == value => RoadClass::Unclassified,
            "residential" if base == value => RoadClass::Residential,
            "living_street" if base == value => RoadClass::LivingStreet,
            "road" if base == value => RoadClass::Road,
            "service" if base == value => RoadClass::Service,
            _ => return None,
        })
    }

    /// The OSM `highway` value.
    pub fn name(self) -> &'static str {
        match self {
            RoadClass::Motorway => "motorway",
            RoadClass::Trunk => "trunk",
            RoadClass::Primary => "primary",
            RoadClass::Secondary => "secondary",
            RoadClass::Tertiary => "tertiary",
            RoadClass::Unclassified => "unclassified",
            RoadClass::Residential => "residential",
            RoadClass::LivingStreet => "living_street",
            RoadClass::Road => "road",
            RoadClass::Service => "service",
        }
    }

    /// Position in [`CLASSES`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Per-class traffic weights (see the module documentation for their source).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassWeights {
    /// Expected vehicles per lane per day, by [`RoadClass::index`].
    pub per_lane_daily: [f64; CLASS_COUNT],
    /// Lanes per direction where `lanes` is not tagged.
    pub default_lanes_per_direction: [f64; CLASS_COUNT],
}

impl Default for ClassWeights {
    /// BTS National Transportation Statistics 2000, table 1-30M (urban, 1998), per lane per
    /// day; `service` = a quarter of a local street (assumption).
    fn default() -> Self {
        let interstate = 5_140_000.0 / 365.0;
        let arterial = 1_899_000.0 / 365.0;
        let collector = 698_000.0 / 365.0;
        let local = 191_000.0 / 365.0;
        Self {
            per_lane_daily: [
                interstate,
                arterial,
                arterial,
                arterial,
                collector,
                local,
                local,
                local,
                local,
                local / 4.0,
            ],
            default_lanes_per_direction: [2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        }
    }
}

impl ClassWeights {
    /// The weights as JSON for the file header: `{class: {per_lane_daily, default_lanes}}`.
    pub fn to_json(&self) -> serde_json::Value {
        let map: serde_json::Map<String, serde_json::Value> = CLASSES
            .iter()
            .map(|c| {
                (
                    c.name().to_string(),
                    serde_json::json!({
                        "vehicles_per_lane_per_day": self.per_lane_daily[c.index()],
                        "default_lanes_per_direction": self.default_lanes_per_direction[c.index()],
                    }),
                )
            })
            .collect();
        serde_json::Value::Object(map)
    }
}

/// Which directions of a way vehicles drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Travel {
    /// Along the way's node order only.
    Forward,
    /// Against the node order only (`oneway=-1`).
    Backward,
    /// Both.
    Both,
}

/// The values of the tags that matter, as read from one way (raw, not unescaped: every value
/// that is used is a keyword or a number).
#[derive(Debug, Clone, Copy, Default)]
pub struct WayTags<'a> {
    pub highway: Option<&'a str>,
    pub oneway: Option<&'a str>,
    pub junction: Option<&'a str>,
    pub lanes: Option<&'a str>,
    pub width: Option<&'a str>,
    pub area: Option<&'a str>,
    pub access: Option<&'a str>,
    pub vehicle: Option<&'a str>,
    pub motor_vehicle: Option<&'a str>,
    pub motorcar: Option<&'a str>,
}

/// The tag keys [`WayTags`] reads, in field order.
pub const TAG_KEYS: [&str; 10] = [
    "highway",
    "oneway",
    "junction",
    "lanes",
    "width",
    "area",
    "access",
    "vehicle",
    "motor_vehicle",
    "motorcar",
];

impl<'a> WayTags<'a> {
    /// Stores `value` under the key with index `key` in [`TAG_KEYS`].
    pub fn set(&mut self, key: usize, value: &'a str) {
        let slot = match key {
            0 => &mut self.highway,
            1 => &mut self.oneway,
            2 => &mut self.junction,
            3 => &mut self.lanes,
            4 => &mut self.width,
            5 => &mut self.area,
            6 => &mut self.access,
            7 => &mut self.vehicle,
            8 => &mut self.motor_vehicle,
            _ => &mut self.motorcar,
        };
        *slot = Some(value);
    }

    /// Index of a key in [`TAG_KEYS`].
    pub fn key_index(key: &[u8]) -> Option<usize> {
        TAG_KEYS.iter().position(|k| k.as_bytes() == key)
    }
}

/// What a road carries, from its tags.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RoadAttrs {
    pub class: RoadClass,
    pub travel: Travel,
    /// Expected vehicles per day in each direction of travel.
    pub daily_per_direction: f64,
    /// Lane half-width, metres.
    pub half_width_m: f64,
    /// Whether `half_width_m` comes from a `width` tag.
    pub width_tagged: bool,
}

/// Tag-reading counts (see [`interpret`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TagCounts {
    /// Ways with a `highway` tag.
    pub highway_ways: u64,
    /// `highway` values that are not drivable classes (footway, cycleway, ...).
    pub not_drivable: u64,
    pub excluded_area: u64,
    pub excluded_access: u64,
    /// Drivable ways kept.
    pub roads: u64,
    pub oneway_forward: u64,
    pub oneway_backward: u64,
    pub two_way: u64,
    /// `oneway` values other than yes/true/1/-1/reverse/no/false/0, read as two-way.
    pub oneway_other: u64,
    pub lanes_tagged: u64,
    pub lanes_invalid: u64,
    pub width_tagged: u64,
    /// `width` tags that did not parse or gave a lane width outside 2..=6 m.
    pub width_invalid: u64,
}

impl TagCounts {
    /// Adds another set of counts.
    pub fn add(&mut self, o: &TagCounts) {
        self.highway_ways += o.highway_ways;
        self.not_drivable += o.not_drivable;
        self.excluded_area += o.excluded_area;
        self.excluded_access += o.excluded_access;
        self.roads += o.roads;
        self.oneway_forward += o.oneway_forward;
        self.oneway_backward += o.oneway_backward;
        self.two_way += o.two_way;
        self.oneway_other += o.oneway_other;
        self.lanes_tagged += o.lanes_tagged;
        self.lanes_invalid += o.lanes_invalid;
        self.width_tagged += o.width_tagged;
        self.width_invalid += o.width_invalid;
    }
}

/// Parses an OSM `width`: metres (`7`, `7.5`, `7 m`, `7m`) or feet (`24'`, `24 ft`).
pub fn parse_width_m(text: &str) -> Option<f64> {
    let t = text.trim();
    let (number, scale) = if let Some(n) = t.strip_suffix('\'') {
        (n, 0.3048)
    } else if let Some(n) = t.strip_suffix("ft") {
        (n, 0.3048)
    } else if let Some(n) = t.strip_suffix('m') {
        (n, 1.0)
    } else {
        (t, 1.0)
    };
    let value: f64 = number.trim().parse().ok()?;
    (value.is_finite() && value > 0.0).then_some(value * scale)
}

/// Reads a way's tags: `None` when it is not a road (counted in `counts`).
pub fn interpret(
    tags: &WayTags,
    weights: &ClassWeights,
    counts: &mut TagCounts,
) -> Option<RoadAttrs> {
    let highway = tags.highway?;
    counts.highway_ways += 1;
    let Some(class) = RoadClass::from_highway(highway) else {
        counts.not_drivable += 1;
        return None;
    };
    if tags.area == Some("yes") {
        counts.excluded_area += 1;
        return None;
    }
    if [tags.access, tags.vehicle, tags.motor_vehicle, tags.motorcar].contains(&Some("no")) {
        counts.excluded_access += 1;
        return None;
    }
    let implied_oneway = class == RoadClass::Motorway && !highway.ends_with("_link")
        || matches!(tags.junction, Some("roundabout" | "circular"));
    let travel = match tags.oneway {
        Some("yes" | "true" | "1") => Travel::Forward,
        Some("-1" | "reverse") => Travel::Backward,
        Some("no" | "false" | "0") => Travel::Both,
        Some(_) => {
            counts.oneway_other += 1;
            Travel::Both
        }
        None if implied_oneway => Travel::Forward,
        None => Travel::Both,
    };
    match travel {
        Travel::Forward => counts.oneway_forward += 1,
        Travel::Backward => counts.oneway_backward += 1,
        Travel::Both => counts.two_way += 1,
    }
    let directions = if travel == Travel::Both { 2.0 } else { 1.0 };
    let default_per_direction = weights.default_lanes_per_direction[class.index()];
    let total_lanes = match tags.lanes.map(|l| l.trim().parse::<u32>()) {
        Some(Ok(n)) if (1..=20).contains(&n) => {
            counts.lanes_tagged += 1;
            f64::from(n)
        }
        Some(_) => {
            counts.lanes_invalid += 1;
            default_per_direction * directions
        }
        None => default_per_direction * directions,
    };
    let mut half_width_m = DEFAULT_HALF_WIDTH_M;
    let mut width_tagged = false;
    if let Some(text) = tags.width {
        match parse_width_m(text).map(|w| w / total_lanes) {
            Some(lane) if (2.0..=6.0).contains(&lane) => {
                counts.width_tagged += 1;
                half_width_m = lane / 2.0;
                width_tagged = true;
            }
            _ => counts.width_invalid += 1,
        }
    }
    counts.roads += 1;
    Some(RoadAttrs {
        class,
        travel,
        daily_per_direction: weights.per_lane_daily[class.index()] * total_lanes / directions,
        half_width_m,
        width_tagged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn road(pairs: &[(&str, &'static str)]) -> (Option<RoadAttrs>, TagCounts) {
        let mut tags = WayTags::default();
        for (k, v) in pairs {
            tags.set(WayTags::key_index(k.as_bytes()).unwrap(), v);
        }
        let mut counts = TagCounts::default();
        (
            interpret(&tags, &ClassWeights::default(), &mut counts),
            counts,
        )
    }

    #[test]
    fn classes_directions_and_weights() {
        let local = 191_000.0 / 365.0;
        let (r, _) = road(&[("highway", "residential")]);
        let r = r.unwrap();
        assert_eq!(r.travel, Travel::Both);
        assert!((r.daily_per_direction - local).abs() < 1e-9);
        let (r, _) = road(&[("highway", "residential"), ("oneway", "-1")]);
        assert_eq!(r.unwrap().travel, Travel::Backward);
        // Four tagged lanes on a two-way primary: two per direction.
        let (r, c) = road(&[("highway", "primary"), ("lanes", "4")]);
        assert!((r.unwrap().daily_per_direction - 2.0 * 1_899_000.0 / 365.0).abs() < 1e-9);
        assert_eq!(c.lanes_tagged, 1);
        let (r, _) = road(&[("highway", "motorway")]);
        assert_eq!(r.unwrap().travel, Travel::Forward);
        let (r, _) = road(&[("highway", "motorway_link")]);
        assert_eq!(r.unwrap().travel, Travel::Both);
        let (r, _) = road(&[("highway", "tertiary"), ("junction", "roundabout")]);
        assert_eq!(r.unwrap().travel, Travel::Forward);
        let (r, c) = road(&[("highway", "service"), ("oneway", "reversible")]);
        assert_eq!(r.unwrap().travel, Travel::Both);
        assert_eq!(c.oneway_other, 1);
    }

    #[test]
    fn non_roads_are_counted() {
        for (pairs, field) in [
            (vec![("highway", "footway")], "not_drivable"),
            (vec![("highway", "residential_link")], "not_drivable"),
            (
                vec![("highway", "pedestrian"), ("area", "yes")],
                "not_drivable",
            ),
            (vec![("highway", "service"), ("area", "yes")], "area"),
            (
                vec![("highway", "service"), ("motor_vehicle", "no")],
                "access",
            ),
        ] {
            let (r, c) = road(&pairs);
            assert!(r.is_none(), "{pairs:?}");
            let hit = match field {
                "not_drivable" => c.not_drivable,
                "area" => c.excluded_area,
                _ => c.excluded_access,
            };
            assert_eq!(hit, 1, "{pairs:?}");
        }
        let (r, c) = road(&[]);
        assert!(r.is_none());
        assert_eq!(c.highway_ways, 0);
    }

    #[test]
    fn half_width_from_width_and_lanes() {
        let (r, c) = road(&[("highway", "secondary"), ("width", "14 m"), ("lanes", "4")]);
        assert!((r.unwrap().half_width_m - 1.75).abs() < 1e-12);
        assert_eq!(c.width_tagged, 1);
        // No lanes tag: a two-way secondary has 1 + 1 lanes by default.
        let (r, _) = road(&[("highway", "secondary"), ("width", "24'")]);
        assert!((r.unwrap().half_width_m - 24.0 * 0.3048 / 4.0).abs() < 1e-12);
        let (r, c) = road(&[("highway", "residential"), ("width", "40")]);
        assert_eq!(r.unwrap().half_width_m, DEFAULT_HALF_WIDTH_M);
        assert_eq!(c.width_invalid, 1);
        assert_eq!(parse_width_m("wide"), None);
        assert_eq!(parse_width_m("-3"), None);
    }
}
