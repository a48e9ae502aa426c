//! The paper's appendix table: area-averaged RMS CMM error by hour of day, weekday and month.
//!
//! Definitions (our reading of the paper's section 6; the paper does not spell them out):
//!
//! - Evaluation points: centres of a square grid of `spacing_m` over the coverage box.
//! - `A(bin)`, the area-averaged RMS of a time bin: the mean of `rms_m` (see
//!   [`super::predict`]) over the points that have at least one observable draw; the share of
//!   such points is reported beside it (`observable_share`), since the paper blacks out
//!   points with too few vehicles.
//! - Hour `h` (1..24, local hour `h − 1` to `h`): mean and standard deviation of
//!   `A(weekday, h − 1)` over the 7 weekdays (hour-of-week table).
//! - Weekday: mean and standard deviation of `A(weekday, hour)` over its 24 hours.
//! - Month: mean and standard deviation of `A(month, hour)` over 24 hours, from the
//!   month-hour table; months without observed days are reported as missing.

use serde::Serialize;

use super::distribution::TimeBin;
use super::predict::PredictParams;
use super::service::AccuracyService;
use super::QueryError;

/// The paper's appendix table (mean, std in metres), hours 1..24.
pub const PAPER_HOUR: [(f64, f64); 24] = [
    (0.916, 0.187),
    (1.058, 0.369),
    (1.162, 0.539),
    (1.185, 0.464),
    (0.999, 0.288),
    (0.720, 0.103),
    (0.543, 0.010),
    (0.474, 0.010),
    (0.479, 0.010),
    (0.520, 0.010),
    (0.524, 0.010),
    (0.512, 0.010),
    (0.500, 0.010),
    (0.506, 0.010),
    (0.493, 0.010),
    (0.473, 0.010),
    (0.461, 0.010),
    (0.466, 0.010),
    (0.508, 0.010),
    (0.558, 0.015),
    (0.596, 0.027),
    (0.642, 0.034),
    (0.698, 0.051),
    (0.805, 0.116),
];
/// The paper's weekday rows, Monday first.
pub const PAPER_WEEKDAY: [(f64, f64); 7] = [
    (0.527, 0.011),
    (0.522, 0.011),
    (0.527, 0.011),
    (0.524, 0.010),
    (0.524, 0.010),
    (0.581, 0.021),
    (0.600, 0.028),
];
/// The paper's month rows, January first.
pub const PAPER_MONTH: [(f64, f64); 12] = [
    (0.602, 0.018),
    (0.596, 0.024),
    (0.590, 0.023),
    (0.575, 0.016),
    (0.559, 0.013),
    (0.618, 0.024),
    (0.632, 0.028),
    (0.614, 0.019),
    (0.589, 0.019),
    (0.579, 0.015),
    (0.573, 0.017),
    (0.564, 0.015),
];

/// Area average of one time bin.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BinAverage {
    /// Mean `rms_m` over observable points, metres.
    pub mean_rms_m: Option<f64>,
    /// Share of points with an observable `rms_m`.
    pub observable_share: f64,
    /// Mean N over all points.
    pub mean_n: f64,
}

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub table: &'static str,
    pub label: String,
    pub mean_m: Option<f64>,
    pub std_m: Option<f64>,
    pub observable_share: f64,
    pub mean_n: f64,
    pub paper_mean_m: f64,
    pub paper_std_m: f64,
}

/// Report settings.
#[derive(Debug, Clone)]
pub struct ReportConfig {
    pub spacing_m: f64,
    pub params: PredictParams,
    pub threads: usize,
}

/// Area average of one bin over the evaluation grid.
pub fn area_average(
    service: &AccuracyService,
    table: &TimeBin,
    spacing_m: f64,
    params: &PredictParams,
    threads: usize,
) -> Result<BinAverage, QueryError> {
    let d = service.distribution();
    let map = super::map::compute_map(
        service,
        table,
        None,
        &d.metadata.coverage,
        spacing_m,
        params,
        threads,
        &crate::cancel::CancelToken::never(),
    )?;
    let rms: Vec<f64> = map.cells.iter().filter_map(|c| c.rms_m).collect();
    let count = map.cells.len().max(1) as f64;
    Ok(BinAverage {
        mean_rms_m: (!rms.is_empty()).then(|| rms.iter().sum::<f64>() / rms.len() as f64),
        observable_share: rms.len() as f64 / count,
        mean_n: map.cells.iter().map(|c| c.n_vehicles as f64).sum::<f64>() / count,
    })
}

fn mean_std(values: &[BinAverage]) -> (Option<f64>, Option<f64>, f64, f64) {
    let v: Vec<f64> = values.iter().filter_map(|b| b.mean_rms_m).collect();
    let share = values.iter().map(|b| b.observable_share).sum::<f64>() / values.len() as f64;
    let n = values.iter().map(|b| b.mean_n).sum::<f64>() / values.len() as f64;
    if v.is_empty() {
        return (None, None, share, n);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
    (Some(m), Some(var.sqrt()), share, n)
}

/// Computes every row: 24 hours, 7 weekdays, 12 months.
pub fn appendix_table(
    service: &AccuracyService,
    config: &ReportConfig,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<Row>, QueryError> {
    let d = service.distribution();
    let total = d.hour_of_week.len() + d.month_hour.len();
    let mut how = Vec::with_capacity(d.hour_of_week.len());
    for (i, bin) in d.hour_of_week.iter().enumerate() {
        how.push(area_average(
            service,
            bin,
            config.spacing_m,
            &config.params,
            config.threads,
        )?);
        progress(i + 1, total);
    }
    let mut month = Vec::with_capacity(d.month_hour.len());
    for (i, bin) in d.month_hour.iter().enumerate() {
        month.push(if bin.days_observed == 0 {
            None
        } else {
            Some(area_average(
                service,
                bin,
                config.spacing_m,
                &config.params,
                config.threads,
            )?)
        });
        progress(how.len() + i + 1, total);
    }
    let mut rows = Vec::new();
    for h in 0..24 {
        let values: Vec<BinAverage> = (0..7).map(|day| how[day * 24 + h]).collect();
        let (mean_m, std_m, observable_share, mean_n) = mean_std(&values);
        rows.push(Row {
            table: "hour",
            label: (h + 1).to_string(),
            mean_m,
            std_m,
            observable_share,
            mean_n,
            paper_mean_m: PAPER_HOUR[h].0,
            paper_std_m: PAPER_HOUR[h].1,
        });
    }
    for (day, name) in super::service::WEEKDAYS.iter().enumerate() {
        let (mean_m, std_m, observable_share, mean_n) = mean_std(&how[day * 24..day * 24 + 24]);
        rows.push(Row {
            table: "weekday",
            label: name[..3].to_string(),
            mean_m,
            std_m,
            observable_share,
            mean_n,
            paper_mean_m: PAPER_WEEKDAY[day].0,
            paper_std_m: PAPER_WEEKDAY[day].1,
        });
    }
    const MONTHS: [&str; 12] = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ];
    for (m, name) in MONTHS.iter().enumerate() {
        let values: Vec<BinAverage> = month[m * 24..m * 24 + 24]
            .iter()
            .flatten()
            .copied()
            .collect();
        let (mean_m, std_m, observable_share, mean_n) = if values.is_empty() {
            (None, None, 0.0, 0.0)
        } else {
            mean_std(&values)
        };
        rows.push(Row {
            table: "month",
            label: name.to_string(),
            mean_m,
            std_m,
            observable_share,
            mean_n,
            paper_mean_m: PAPER_MONTH[m].0,
            paper_std_m: PAPER_MONTH[m].1,
        });
    }
    Ok(rows)
}
