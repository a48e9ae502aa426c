//! `cmm-accuracy report [--traffic FILE] --out DIR`: the paper's appendix table (hour 1–24,
//! Monday–Sunday, January–December; mean and std of the area-averaged RMS) as markdown, CSV
//! and SVG plots, next to the paper's values, and PNG maps of the coverage box at Monday
//! 03:00 and 08:00 local time. Definitions in [`crate::traffic::report`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::CliError;
use crate::render::chart::{self, LineChart, Series};
use crate::render::png::{map_png, MapPngOptions};
use crate::render::ColourScale;
use crate::traffic::map::{compute_map, AccuracyMap, DEFAULT_MAP_CELL_M};
use crate::traffic::predict::PredictParams;
use crate::traffic::realised::Estimator;
use crate::traffic::report::{appendix_table, ReportConfig, Row};
use crate::traffic::service::WEEKDAYS;
use crate::traffic::AccuracyService;
use crate::traffic::TimeBinInfo;

/// Arguments of `cmm-accuracy report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Distribution file (default: the embedded `synthetic-ann-arbor-v1`).
    #[arg(long)]
    pub traffic: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Spacing of the evaluation grid, metres.
    #[arg(long, default_value_t = 1000.0)]
    pub spacing_m: f64,
    /// Draws per evaluation point.
    #[arg(long, default_value_t = 64)]
    pub k: u32,
    /// Seed of the draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Estimator of the main table (`weighted`, `centroid` or `linearized`, the paper's eq. 24).
    /// Unless it is `linearized`, the eq. 24 table is written beside it (`report_eq24.*`).
    /// A realised estimator runs once per draw per point: the weighted posterior at the
    /// defaults takes hours on 2 cores; `--spacing-m 4000 --k 32` takes minutes.
    #[arg(long, default_value = "weighted", value_parser = parse_estimator)]
    pub estimator: Estimator,
    /// Threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Cell side of the two maps (Monday 03:00 and 08:00 local, as in the paper's Fig. 9),
    /// metres; 0 writes no maps.
    #[arg(long, default_value_t = DEFAULT_MAP_CELL_M)]
    pub map_cell_m: f64,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
}

/// The hour-of-week bins drawn as maps: night and morning rush of a Monday.
const MAP_BINS: [(u16, &str); 2] = [(3, "map_monday_03.png"), (8, "map_monday_08.png")];

/// Writes the [`MAP_BINS`] maps of the coverage box with one colour scale (automatic over
/// both maps, so night and day compare); returns the file names.
fn write_maps(
    service: &AccuracyService,
    config: &ReportConfig,
    cell_m: f64,
    out: &Path,
) -> Result<Vec<&'static str>, CliError> {
    let d = service.distribution();
    let mut maps = Vec::new();
    for (bin, name) in MAP_BINS {
        let info = TimeBinInfo {
            hour_of_week: bin,
            weekday: WEEKDAYS[usize::from(bin / 24)].to_string(),
            local_hour: (bin % 24) as u8,
            time_zone: d.metadata.time_zone.clone(),
        };
        let map = compute_map(
            service,
            &d.hour_of_week[usize::from(bin)],
            Some(info),
            &d.metadata.coverage,
            cell_m,
            &config.params,
            config.threads,
            &crate::cancel::CancelToken::never(),
        )?;
        maps.push((map, name));
    }
    let all: Vec<&AccuracyMap> = maps.iter().map(|(m, _)| m).collect();
    let scale = ColourScale::auto_over(&all);
    for (map, name) in &maps {
        let options = MapPngOptions {
            px_per_cell: None,
            scale,
            estimator: Some(config.params.estimator.name().to_string()),
        };
        let png = map_png(map, &options).map_err(|e| CliError::Failed(e.to_string()))?;
        std::fs::write(out.join(name), png)?;
    }
    Ok(maps.into_iter().map(|(_, name)| name).collect())
}

fn fmt(value: Option<f64>) -> String {
    value.map_or_else(|| "n/a".into(), |v| format!("{v:.3}"))
}

/// Markdown tables: ours beside the paper's.
pub fn markdown(rows: &[Row], title: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "### {title}\n");
    for (table, heading) in [("hour", "Hour"), ("weekday", "Weekday"), ("month", "Month")] {
        let _ = writeln!(
            out,
            "| {heading} | mean (m) | std (m) | observable share | mean N | paper mean (m) | paper std (m) |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|---|---|");
        for r in rows.iter().filter(|r| r.table == table) {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {:.2} | {:.0} | {:.3} | {:.3} |",
                r.label,
                fmt(r.mean_m),
                fmt(r.std_m),
                r.observable_share,
                r.mean_n,
                r.paper_mean_m,
                r.paper_std_m
            );
        }
        out.push('\n');
    }
    out
}

/// CSV: `table,label,mean_m,std_m,observable_share,mean_n,paper_mean_m,paper_std_m`.
pub fn csv(rows: &[Row]) -> String {
    let mut out =
        String::from("table,label,mean_m,std_m,observable_share,mean_n,paper_mean_m,paper_std_m\n");
    let opt = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v:.6}"));
    for r in rows {
        let _ = writeln!(
            out,
            "{},{},{},{},{:.4},{:.2},{},{}",
            r.table,
            r.label,
            opt(r.mean_m),
            opt(r.std_m),
            r.observable_share,
            r.mean_n,
            r.paper_mean_m,
            r.paper_std_m
        );
    }
    out
}

/// One SVG plot of a table (`hour`, `weekday` or `month`): ours and the paper's, each with
/// ±1 std bars (ours left of the tick, the paper's right of it). A bin without an observable
/// point breaks our line instead of being bridged.
fn plot(rows: &[Row], table: &str, title: &str, path: &Path) -> Result<(), CliError> {
    let rows: Vec<&Row> = rows.iter().filter(|r| r.table == table).collect();
    let x = |i: usize| i as f64 + 1.0;
    let ours = Series::new(
        "this distribution (mean ± std)",
        0,
        rows.iter()
            .enumerate()
            .map(|(i, r)| (x(i), r.mean_m))
            .collect(),
    )
    .with_bars(
        rows.iter()
            .enumerate()
            .filter_map(|(i, r)| Some((x(i) - 0.08, r.mean_m?, r.std_m?)))
            .map(|(x, m, s)| (x, m - s, m + s))
            .collect(),
    );
    let paper = Series::new(
        "paper, appendix (mean ± std)",
        3,
        rows.iter()
            .enumerate()
            .map(|(i, r)| (x(i), Some(r.paper_mean_m)))
            .collect(),
    )
    .with_bars(
        rows.iter()
            .enumerate()
            .map(|(i, r)| {
                (
                    x(i) + 0.08,
                    r.paper_mean_m - r.paper_std_m,
                    r.paper_mean_m + r.paper_std_m,
                )
            })
            .collect(),
    );
    let mut chart = LineChart::new(title, table_axis_label(table), "area-averaged RMS (m)");
    chart.y_from_zero = true;
    chart.x_categories = Some(rows.iter().map(|r| r.label.clone()).collect());
    chart.series = vec![ours, paper];
    chart.size = (900, 440);
    chart::write_svg(path, &chart).map_err(CliError::Failed)
}

fn table_axis_label(table: &str) -> &'static str {
    match table {
        "hour" => "hour h (local time h-1 to h)",
        "weekday" => "weekday",
        _ => "month",
    }
}

fn parse_estimator(text: &str) -> Result<Estimator, String> {
    Estimator::parse(text)
        .ok_or_else(|| format!("unknown estimator {text:?}: give weighted, centroid or linearized"))
}

/// Runs `cmm-accuracy report`.
pub fn run(args: ReportArgs) -> Result<(), CliError> {
    let service = match &args.traffic {
        Some(path) => AccuracyService::load(path)?,
        None => AccuracyService::embedded_default()?,
    };
    std::fs::create_dir_all(&args.out)?;
    let threads = if args.threads == 0 {
        crate::parallelism::available()
    } else {
        args.threads
    };
    let config = ReportConfig {
        spacing_m: args.spacing_m,
        params: PredictParams {
            k: args.k,
            seed: args.seed,
            estimator: args.estimator,
            ..PredictParams::default()
        },
        threads,
    };
    config.params.validate(service.limits())?;
    let main = write_tables(&service, &config, &args, "report")?;
    let mut written = vec!["report.md, report.csv, hour.svg, weekday.svg, month.svg".to_string()];
    if config.params.estimator != Estimator::Linearized {
        let eq24 = ReportConfig {
            params: PredictParams {
                estimator: Estimator::Linearized,
                ..config.params
            },
            ..config.clone()
        };
        write_tables(&service, &eq24, &args, "report_eq24")?;
        written.push("report_eq24.{md,csv,svg}".to_string());
    }
    let md = main;
    let maps = if args.map_cell_m > 0.0 {
        write_maps(&service, &config, args.map_cell_m, &args.out)?
    } else {
        Vec::new()
    };
    print!("{md}");
    println!(
        "wrote {}{} to {}",
        written.join(", "),
        maps.iter().map(|m| format!(", {m}")).collect::<String>(),
        args.out.display()
    );
    Ok(())
}

/// Computes the appendix table of `config` and writes `{stem}.md`, `{stem}.csv` and the three
/// figures (`hour.svg` etc. for the main table, `{stem}_hour.svg` etc. otherwise); returns the
/// markdown.
fn write_tables(
    service: &AccuracyService,
    config: &ReportConfig,
    args: &ReportArgs,
    stem: &str,
) -> Result<String, CliError> {
    let started = Instant::now();
    let quiet = args.quiet;
    let estimator = config.params.estimator.name();
    let rows = appendix_table(service, config, |done, total| {
        if !quiet {
            eprint!("\rreport ({estimator}): {done}/{total} time bins");
        }
    })?;
    if !quiet {
        eprintln!(" ({:.1} s)", started.elapsed().as_secs_f64());
    }
    let name = &service.distribution().metadata.name;
    let title = format!(
        "Root mean square CMM error (m) of the {estimator} estimator, distribution `{name}` \
         (radius {} m, σ² {} m², w {} m, penetration {}, K {}, grid {} m)",
        config.params.radius_m,
        config.params.sigma2_m2,
        config.params.half_width_m,
        config.params.penetration,
        config.params.k,
        config.spacing_m
    );
    let md = markdown(&rows, &title);
    std::fs::write(args.out.join(format!("{stem}.md")), &md)?;
    std::fs::write(args.out.join(format!("{stem}.csv")), csv(&rows))?;
    let prefix = if stem == "report" {
        String::new()
    } else {
        format!("{stem}_")
    };
    for (table, what) in [
        ("hour", "hour of day"),
        ("weekday", "weekday"),
        ("month", "month"),
    ] {
        plot(
            &rows,
            table,
            &format!("{name}: RMS by {what} ({estimator})"),
            &args.out.join(format!("{prefix}{table}.svg")),
        )?;
    }
    Ok(md)
}
