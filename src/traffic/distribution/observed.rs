//! What a distribution was observed over: the UTC hours with at least one accepted record,
//! and the local dates and per-bin day counts that follow from them.
//!
//! The per-bin `days_observed` of an observed distribution is a function of its hours and
//! time zone ([`DaysObserved::of_hours`]); the loader recomputes it and refuses a file whose
//! bins disagree, and `merge` recombines shards through the union of their hours.

use chrono::{DateTime, Datelike, TimeZone, Utc};
use serde::{Deserialize, Serialize};

use super::{hour_of_week_bin, month_hour_bin, HOURS_PER_WEEK, MONTH_HOUR_BINS};

/// Days from 0001-01-01 (chrono's `num_days_from_ce` day 1) to 1970-01-01: subtracted from
/// `num_days_from_ce()` it gives days since the Unix epoch.
pub const UNIX_EPOCH_DAYS_FROM_CE: i32 = 719_163;

/// First UTC hour an observed distribution may hold: 2004-01-01T00:00Z, the BsmP1 epoch
/// (hours since 1970-01-01T00:00Z).
pub const FIRST_OBSERVABLE_HOUR: i64 = 1_072_915_200 / 3600;
/// End (exclusive) of the observable UTC hours: 2100-01-01T00:00Z.
pub const END_OBSERVABLE_HOUR: i64 = 4_102_444_800 / 3600;

/// The local bins and date of one UTC hour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LocalHour {
    /// Hour-of-week bin (0 = Monday 00:00–01:00 local).
    pub hour_of_week: u16,
    /// Month-hour bin (0 = January 00:00–01:00 local).
    pub month_hour: u16,
    /// Local calendar date, days since 1970-01-01.
    pub local_day: i32,
}

/// The local bins of the UTC hour starting at `utc_hour × 3600` s after the Unix epoch.
/// Rows are binned by the local time of the start of their UTC hour (for zones whose offset
/// is not a whole number of hours, rows late in a UTC hour can be a local hour off).
pub fn local_hour(utc_hour: i64, tz: &chrono_tz::Tz) -> Option<LocalHour> {
    let utc: DateTime<Utc> = Utc.timestamp_opt(utc_hour.checked_mul(3600)?, 0).single()?;
    let local = utc.with_timezone(tz);
    Some(LocalHour {
        hour_of_week: hour_of_week_bin(&local) as u16,
        month_hour: month_hour_bin(&local) as u16,
        local_day: local.date_naive().num_days_from_ce() - UNIX_EPOCH_DAYS_FROM_CE,
    })
}

/// `days_observed` of every bin, from a set of observed local dates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DaysObserved {
    /// Distinct local dates.
    pub days: u32,
    /// Per hour-of-week bin: the observed dates of that weekday (the same for its 24 hours).
    pub hour_of_week: [u32; HOURS_PER_WEEK],
    /// Per month-hour bin: the observed dates of that month.
    pub month_hour: [u32; MONTH_HOUR_BINS],
}

impl DaysObserved {
    /// From distinct local dates (days since 1970-01-01); `None` if one is out of chrono's
    /// range.
    pub fn of_local_days(days: impl IntoIterator<Item = i32>) -> Option<Self> {
        let mut out = DaysObserved {
            days: 0,
            hour_of_week: [0; HOURS_PER_WEEK],
            month_hour: [0; MONTH_HOUR_BINS],
        };
        for day in days {
            let date = chrono::NaiveDate::from_num_days_from_ce_opt(
                day.checked_add(UNIX_EPOCH_DAYS_FROM_CE)?,
            )?;
            let weekday = date.weekday().num_days_from_monday() as usize;
            let month = date.month0() as usize;
            out.days += 1;
            for hour in 0..24 {
                out.hour_of_week[weekday * 24 + hour] += 1;
                out.month_hour[month * 24 + hour] += 1;
            }
        }
        Some(out)
    }

    /// From observed UTC hours in a time zone.
    pub fn of_hours(hours: &HourRanges, tz: &chrono_tz::Tz) -> Option<Self> {
        let mut days: Vec<i32> = Vec::new();
        for hour in hours.hours() {
            let day = local_hour(hour, tz)?.local_day;
            // Hours ascend, and so do their dates except across a backward change of
            // offset; a sort and dedup below makes the set exact either way.
            if days.last() != Some(&day) {
                days.push(day);
            }
        }
        days.sort_unstable();
        days.dedup();
        Self::of_local_days(days)
    }
}

/// A set of UTC hours (hours since 1970-01-01T00:00Z) as sorted, disjoint, non-adjacent
/// half-open ranges `[start, end)`: one canonical form per set, so equal sets serialise to
/// equal bytes. On disk: `[[start, end], ...]`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "Vec<[i64; 2]>", into = "Vec<[i64; 2]>")]
pub struct HourRanges(Vec<[i64; 2]>);

impl HourRanges {
    /// From hours in any order, with repeats.
    pub fn from_hours(hours: impl IntoIterator<Item = i64>) -> Self {
        let mut sorted: Vec<i64> = hours.into_iter().collect();
        sorted.sort_unstable();
        sorted.dedup();
        let mut ranges: Vec<[i64; 2]> = Vec::new();
        for h in sorted {
            match ranges.last_mut() {
                Some(last) if last[1] == h => last[1] = h + 1,
                _ => ranges.push([h, h + 1]),
            }
        }
        Self(ranges)
    }

    /// The ranges, ascending.
    pub fn ranges(&self) -> &[[i64; 2]] {
        &self.0
    }

    /// Every hour, ascending.
    pub fn hours(&self) -> impl Iterator<Item = i64> + '_ {
        self.0.iter().flat_map(|&[a, b]| a..b)
    }

    /// Number of hours.
    pub fn len(&self) -> u64 {
        self.0.iter().map(|&[a, b]| (b - a) as u64).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// First and last hour (inclusive), if any.
    pub fn span(&self) -> Option<(i64, i64)> {
        Some((self.0.first()?[0], self.0.last()?[1] - 1))
    }

    /// The union of two sets.
    pub fn union(&self, other: &HourRanges) -> HourRanges {
        let mut all: Vec<[i64; 2]> = self.0.iter().chain(&other.0).copied().collect();
        all.sort_unstable();
        let mut ranges: Vec<[i64; 2]> = Vec::new();
        for [a, b] in all {
            match ranges.last_mut() {
                Some(last) if a <= last[1] => last[1] = last[1].max(b),
                _ => ranges.push([a, b]),
            }
        }
        HourRanges(ranges)
    }

    /// The first hour in both sets, if any.
    pub fn first_common_hour(&self, other: &HourRanges) -> Option<i64> {
        let (mut i, mut j) = (0, 0);
        while i < self.0.len() && j < other.0.len() {
            let ([a0, a1], [b0, b1]) = (self.0[i], other.0[j]);
            let (lo, hi) = (a0.max(b0), a1.min(b1));
            if lo < hi {
                return Some(lo);
            }
            if a1 <= b1 {
                i += 1;
            } else {
                j += 1;
            }
        }
        None
    }
}

impl TryFrom<Vec<[i64; 2]>> for HourRanges {
    type Error = String;

    /// Accepts only the canonical form, within 2004..2100.
    fn try_from(ranges: Vec<[i64; 2]>) -> Result<Self, String> {
        let mut previous_end: Option<i64> = None;
        for (i, &[a, b]) in ranges.iter().enumerate() {
            if a >= b {
                return Err(format!("range {i} [{a}, {b}] is empty or reversed"));
            }
            if a < FIRST_OBSERVABLE_HOUR || b > END_OBSERVABLE_HOUR {
                return Err(format!(
                    "range {i} [{a}, {b}] lies outside 2004..2100 (hours {FIRST_OBSERVABLE_HOUR}..{END_OBSERVABLE_HOUR} since 1970)"
                ));
            }
            if previous_end.is_some_and(|end| a <= end) {
                return Err(format!(
                    "range {i} [{a}, {b}] overlaps or touches the one before (ranges must ascend with gaps)"
                ));
            }
            previous_end = Some(b);
        }
        Ok(Self(ranges))
    }
}

impl From<HourRanges> for Vec<[i64; 2]> {
    fn from(r: HourRanges) -> Self {
        r.0
    }
}

/// RFC 3339 text of the start of a UTC hour, e.g. `2013-04-15T12:00:00Z`.
pub fn hour_text(utc_hour: i64) -> String {
    Utc.timestamp_opt(utc_hour.saturating_mul(3600), 0)
        .single()
        .map_or_else(
            || format!("hour {utc_hour}"),
            |t| t.format("%Y-%m-%dT%H:%M:%SZ").to_string(),
        )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    #[test]
    fn epoch_constant_is_1970() {
        let epoch = chrono::NaiveDate::from_ymd_opt(1970, 1, 1).unwrap();
        assert_eq!(epoch.num_days_from_ce(), UNIX_EPOCH_DAYS_FROM_CE);
        assert_eq!(hour_text(FIRST_OBSERVABLE_HOUR), "2004-01-01T00:00:00Z");
        assert_eq!(hour_text(END_OBSERVABLE_HOUR), "2100-01-01T00:00:00Z");
    }

    proptest::proptest! {
        // Fixed seed, no regression file: the same cases on every run.
        #![proptest_config(proptest::test_runner::Config { rng_seed: proptest::test_runner::RngSeed::Fixed(12), failure_persistence: None, ..proptest::test_runner::Config::default() })]
        /// Ranges hold exactly the hours given; union and intersection agree with sets.
        #[test]
        fn ranges_are_sets(a in proptest::collection::vec(0i64..200, 0..80), b in proptest::collection::vec(0i64..200, 0..80)) {
            let base = FIRST_OBSERVABLE_HOUR;
            let (ra, rb) = (HourRanges::from_hours(a.iter().map(|h| h + base)), HourRanges::from_hours(b.iter().map(|h| h + base)));
            let (sa, sb): (BTreeSet<i64>, BTreeSet<i64>) = (a.iter().map(|h| h + base).collect(), b.iter().map(|h| h + base).collect());
            proptest::prop_assert_eq!(ra.hours().collect::<Vec<_>>(), sa.iter().copied().collect::<Vec<_>>());
            proptest::prop_assert_eq!(ra.len(), sa.len() as u64);
            let union: Vec<i64> = sa.union(&sb).copied().collect();
            proptest::prop_assert_eq!(ra.union(&rb).hours().collect::<Vec<_>>(), union.clone());
            proptest::prop_assert_eq!(&ra.union(&rb), &HourRanges::from_hours(union));
            proptest::prop_assert_eq!(ra.first_common_hour(&rb), sa.intersection(&sb).next().copied());
            // The canonical form survives the on-disk check.
            proptest::prop_assert_eq!(HourRanges::try_from(Vec::from(ra.clone())), Ok(ra));
        }
    }

    #[test]
    fn non_canonical_ranges_are_refused() {
        let h = FIRST_OBSERVABLE_HOUR;
        for bad in [
            vec![[h + 5, h + 5]],
            vec![[h + 5, h + 3]],
            vec![[h, h + 3], [h + 3, h + 4]],
            vec![[h + 4, h + 6], [h, h + 2]],
            vec![[h - 1, h + 2]],
            vec![[END_OBSERVABLE_HOUR - 1, END_OBSERVABLE_HOUR + 1]],
        ] {
            assert!(HourRanges::try_from(bad.clone()).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn days_follow_local_dates_across_dst() {
        // 2013-11-03 in Detroit: the 01:00 local hour happens twice (05Z and 06Z); 04Z is
        // 00:00 EDT of the 3rd, 03Z still the 2nd.
        let tz = chrono_tz::America::Detroit;
        let at = |d: u32, h: u32| {
            Utc.with_ymd_and_hms(2013, 11, d, h, 0, 0)
                .unwrap()
                .timestamp()
                / 3600
        };
        let hours = HourRanges::from_hours([at(3, 3), at(3, 5), at(3, 6)]);
        let d = DaysObserved::of_hours(&hours, &tz).unwrap();
        assert_eq!(d.days, 2);
        // Saturday the 2nd and Sunday the 3rd, both in November.
        assert_eq!(d.hour_of_week[5 * 24 + 7], 1);
        assert_eq!(d.hour_of_week[6 * 24], 1);
        assert_eq!(d.hour_of_week[0], 0);
        assert_eq!(d.month_hour[10 * 24 + 13], 2);
    }
}
