//! `cmm-accuracy report [--traffic FILE] --out DIR`: the paper's appendix table (hour 1–24,
//! Monday–Sunday, January–December; mean and std of the area-averaged RMS) as markdown, CSV
//! and SVG plots, next to the paper's values. Definitions in [`crate::traffic::report`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use plotters::prelude::*;

use super::CliError;
use crate::traffic::predict::PredictParams;
use crate::traffic::report::{appendix_table, ReportConfig, Row};
use crate::traffic::AccuracyService;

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
    /// Threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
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

/// One SVG plot: ours (blue, ±1σ bars) and the paper's (red, ±1σ bars).
fn plot(rows: &[Row], table: &str, title: &str, path: &Path) -> Result<(), CliError> {
    let rows: Vec<&Row> = rows.iter().filter(|r| r.table == table).collect();
    let failed = |e: String| CliError::Failed(format!("plot {}: {e}", path.display()));
    let ymax = rows
        .iter()
        .flat_map(|r| {
            [
                r.mean_m.unwrap_or(0.0) + r.std_m.unwrap_or(0.0),
                r.paper_mean_m + r.paper_std_m,
            ]
        })
        .fold(0.0f64, f64::max)
        * 1.15;
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| failed(e.to_string()))?;
    let n = rows.len() as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0.5f64..n + 0.5, 0.0f64..ymax.max(0.1))
        .map_err(|e| failed(e.to_string()))?;
    let labels: Vec<String> = rows.iter().map(|r| r.label.clone()).collect();
    chart
        .configure_mesh()
        .x_labels(rows.len())
        .x_label_formatter(&|x| {
            let i = x.round() as usize;
            if (x - x.round()).abs() < 1e-6 && i >= 1 && i <= labels.len() {
                labels[i - 1].clone()
            } else {
                String::new()
            }
        })
        .y_desc("area-averaged RMS (m)")
        .draw()
        .map_err(|e| failed(e.to_string()))?;
    let ours: Vec<(f64, f64)> = rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.mean_m.map(|m| (i as f64 + 1.0, m)))
        .collect();
    let paper: Vec<(f64, f64)> = rows
        .iter()
        .enumerate()
        .map(|(i, r)| (i as f64 + 1.0, r.paper_mean_m))
        .collect();
    chart
        .draw_series(LineSeries::new(ours.clone(), BLUE.stroke_width(2)))
        .map_err(|e| failed(e.to_string()))?
        .label("this distribution")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    chart
        .draw_series(LineSeries::new(paper, RED.stroke_width(2)))
        .map_err(|e| failed(e.to_string()))?
        .label("paper (appendix)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    for (i, r) in rows.iter().enumerate() {
        let x = i as f64 + 1.0;
        if let (Some(m), Some(s)) = (r.mean_m, r.std_m) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x - 0.08, m - s), (x - 0.08, m + s)],
                    BLUE,
                )))
                .map_err(|e| failed(e.to_string()))?;
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![
                    (x + 0.08, r.paper_mean_m - r.paper_std_m),
                    (x + 0.08, r.paper_mean_m + r.paper_std_m),
                ],
                RED,
            )))
            .map_err(|e| failed(e.to_string()))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| failed(e.to_string()))?;
    root.present().map_err(|e| failed(e.to_string()))?;
    Ok(())
}

/// Runs `cmm-accuracy report`.
pub fn run(args: ReportArgs) -> Result<(), CliError> {
    let service = match &args.traffic {
        Some(path) => AccuracyService::load(path)?,
        None => AccuracyService::embedded_default()?,
    };
    std::fs::create_dir_all(&args.out)?;
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.threads
    };
    let config = ReportConfig {
        spacing_m: args.spacing_m,
        params: PredictParams {
            k: args.k,
            seed: args.seed,
            ..PredictParams::default()
        },
        threads,
    };
    config.params.validate(service.limits())?;
    let started = Instant::now();
    let quiet = args.quiet;
    let rows = appendix_table(&service, &config, |done, total| {
        if !quiet {
            eprint!("\rreport: {done}/{total} time bins");
        }
    })?;
    if !quiet {
        eprintln!(" ({:.1} s)", started.elapsed().as_secs_f64());
    }
    let name = &service.distribution().metadata.name;
    let title = format!(
        "Root mean square CMM error (m), distribution `{name}` (radius {} m, σ² {} m², w {} m, \
         penetration {}, K {}, grid {} m)",
        config.params.radius_m,
        config.params.sigma2_m2,
        config.params.half_width_m,
        config.params.penetration,
        config.params.k,
        config.spacing_m
    );
    let md = markdown(&rows, &title);
    std::fs::write(args.out.join("report.md"), &md)?;
    std::fs::write(args.out.join("report.csv"), csv(&rows))?;
    plot(
        &rows,
        "hour",
        &format!("{name}: RMS by hour of day"),
        &args.out.join("hour.svg"),
    )?;
    plot(
        &rows,
        "weekday",
        &format!("{name}: RMS by weekday"),
        &args.out.join("weekday.svg"),
    )?;
    plot(
        &rows,
        "month",
        &format!("{name}: RMS by month"),
        &args.out.join("month.svg"),
    )?;
    print!("{md}");
    println!(
        "wrote report.md, report.csv, hour.svg, weekday.svg, month.svg to {}",
        args.out.display()
    );
    Ok(())
}
