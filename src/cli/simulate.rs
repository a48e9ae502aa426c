//! `cmm-accuracy simulate`: regenerates the figures of the paper's section 4 (and the
//! optimality check of section 5) as CSV plus SVG, each with the paper's formula, the exact
//! result and the paper's MC-integration baseline side by side. Progress goes to stderr.
//!
//! Outputs in `--out`: `fig3_orthogonal.{csv,svg}`, `fig3_large_n.csv` (quadrature only),
//! `fig4_uniform.{csv,svg}`, `fig5_weighted.{csv,svg}`, `fig6_histogram.csv`,
//! `fig6_summary.csv`, `fig6_histogram.svg`, `optimality_von_mises.{csv,svg}`. The charts are
//! drawn by [`crate::render::chart`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::CliError;
use crate::estimator::study::{fig5, Fig5Config, RoadLayout};
use crate::render::chart::{self, Axis, LegendPosition, LineChart, Series, Vertical};
use crate::theory::exact::{
    corrected_noise_term, orthogonal_counts, orthogonal_expected_square_error,
};
use crate::theory::mc_integration::{DEFAULT_BOX_HALF_WIDTH_IN_W, PAPER_POINTS_PER_SAMPLE};
use crate::theory::simulate::{
    default_threads, simulate_draws, summarise, Draw, McOptions, Summary,
};
use crate::theory::{paper, ExpectedErrorRequest, RoadModel};

/// Which figure(s) to regenerate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Figure {
    #[value(name = "3")]
    Fig3,
    #[value(name = "4")]
    Fig4,
    /// Fig. 5: the weighted posterior (`method: "weighted"`) at σ = 1 m.
    #[value(name = "5")]
    Fig5,
    #[value(name = "6")]
    Fig6,
    Optimality,
    /// eq. 24 beside the realised centroid and weighted posterior, N = 10 to 2 000
    /// (`estimators.{md,csv}`; not part of `all`).
    Estimators,
    All,
}

/// Arguments of `cmm-accuracy simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Draws per point for the exact and linearised results (the paper used 5000).
    #[arg(long, default_value_t = 5000)]
    pub samples: usize,
    /// Draws per point for the paper's MC-integration baseline (costly: each draw integrates
    /// with --mc-points points).
    #[arg(long, default_value_t = 500)]
    pub mc_samples: usize,
    /// Points per MC integration (the paper used 10 000).
    #[arg(long, default_value_t = PAPER_POINTS_PER_SAMPLE)]
    pub mc_points: usize,
    /// Seed; every draw's seed is derived from (seed, draw index).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Figure to regenerate.
    #[arg(long, value_enum, default_value_t = Figure::All)]
    pub figure: Figure,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Trials per point for Fig. 5 (the weighted posterior costs ~1 ms per trial).
    #[arg(long, default_value_t = 200)]
    pub weighted_trials: usize,
    /// Draws per cell of `--figure estimators` (the weighted posterior costs up to ~20 ms
    /// per draw at small N).
    #[arg(long, default_value_t = 400)]
    pub estimator_draws: u32,
}

fn failed(e: impl std::fmt::Display) -> CliError {
    CliError::Failed(e.to_string())
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| format!("{x:.6e}"))
}

struct Runner {
    args: SimulateArgs,
    threads: usize,
    started: Instant,
}

/// Result of one figure point: all draws, and the MC-baseline draws (a prefix of the same draws).
struct Point {
    request: ExpectedErrorRequest,
    draws: Vec<Draw>,
    mc_draws: Vec<Draw>,
}

impl Runner {
    fn point(&self, label: &str, roads: RoadModel, n: usize, sigma: f64, w: f64) -> Point {
        let request = ExpectedErrorRequest {
            roads,
            n,
            sigma,
            half_width: w,
            samples: self.args.samples.max(1),
            seed: self.args.seed,
        };
        let draws = simulate_draws(&request, None, self.threads);
        let mc_draws = if self.args.mc_samples > 0 {
            let mc_request = ExpectedErrorRequest {
                samples: self.args.mc_samples,
                ..request.clone()
            };
            let options = McOptions {
                points: self.args.mc_points,
                box_half_width_in_w: DEFAULT_BOX_HALF_WIDTH_IN_W,
            };
            simulate_draws(&mc_request, Some(options), self.threads)
        } else {
            Vec::new()
        };
        eprintln!(
            "[simulate {:>7.1} s] {label} N = {n}: {} draws, {} with MC integration",
            self.started.elapsed().as_secs_f64(),
            draws.len(),
            mc_draws.len()
        );
        Point {
            request,
            draws,
            mc_draws,
        }
    }
}

/// MC-baseline summary over the MC draws: `|e|²` by MC integration, and the RMS of the MC
/// centroid error against the exact centroid on the same draws.
fn mc_columns(point: &Point) -> (Summary, Option<f64>) {
    let summary = Summary::of(point.mc_draws.iter().filter_map(|d| d.mc_m2));
    let errors = Summary::of(point.mc_draws.iter().filter_map(|d| d.mc_error_m2));
    (summary, errors.mean.map(f64::sqrt))
}

/// Appends `(x, y)` to a plot series when `y` is defined.
fn push_point(series: &mut Vec<(f64, f64)>, x: f64, y: Option<f64>) {
    if let Some(y) = y {
        series.push((x, y));
    }
}

/// CSV header columns `{prefix}_mean_m2,…_stderr_m2,…_median_m2,…_p95_m2,…_count`.
fn summary_header(prefix: &str) -> String {
    format!("{prefix}_mean_m2,{prefix}_stderr_m2,{prefix}_median_m2,{prefix}_p95_m2,{prefix}_count")
}

/// CSV columns of a [`Summary`], in the order of [`summary_header`].
fn summary_cols(s: &Summary) -> String {
    format!(
        "{},{},{},{},{}",
        opt(s.mean),
        opt(s.stderr),
        opt(s.median),
        opt(s.p95),
        s.count
    )
}

fn write(path: &Path, text: &str) -> Result<(), CliError> {
    std::fs::write(path, text)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// Writes a chart of `series` (N or κ on x, a mean square error on a log y axis).
fn log_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: Vec<Series>,
) -> Result<(), CliError> {
    let mut chart = LineChart::new(title, x_label, y_label);
    chart.y_axis = Axis::Log;
    chart.series = series;
    write_chart(path, &chart)
}

fn write_chart(path: &Path, chart: &LineChart) -> Result<(), CliError> {
    chart::write_svg(path, chart).map_err(failed)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

const FIG_SIGMA: f64 = 0.3;
const FIG_HALF_WIDTH: f64 = 2.0;

fn figure3(r: &Runner) -> Result<(), CliError> {
    let mut csv = format!(
        "n,paper_eq17_m2,paper_eq16_m2,quadrature_exact_m2,{},unobservable_fraction,{},mc_centroid_rms_error_m,ratio_eq17_over_quadrature\n",
        summary_header("exact"),
        summary_header("mc"),
    );
    let mut series: [Vec<(f64, f64)>; 4] = Default::default();
    for n in (12..=48).step_by(4) {
        let p = r.point(
            "fig3 orthogonal",
            RoadModel::Orthogonal,
            n,
            FIG_SIGMA,
            FIG_HALF_WIDTH,
        );
        let s = summarise(&p.request, &p.draws);
        let counts = orthogonal_counts(n);
        let eq17 = paper::eq17_orthogonal_leading(FIG_SIGMA, counts);
        let eq16 = paper::eq16_orthogonal_gumbel(FIG_SIGMA, counts);
        let quad = orthogonal_expected_square_error(FIG_SIGMA, counts);
        let (mc, mc_rms) = mc_columns(&p);
        writeln!(
            csv,
            "{n},{},{},{quad:.6e},{},{:.6},{},{},{}",
            opt(eq17),
            opt(eq16),
            summary_cols(&s.exact_m2),
            s.unobservable_fraction,
            summary_cols(&mc),
            opt(mc_rms),
            opt(eq17.map(|e| e / quad)),
        )
        .map_err(failed)?;
        let x = n as f64;
        push_point(&mut series[0], x, eq17);
        series[1].push((x, quad));
        push_point(&mut series[2], x, s.exact_m2.mean);
        push_point(&mut series[3], x, mc.mean);
    }
    let out = &r.args.out;
    write(&out.join("fig3_orthogonal.csv"), &csv)?;
    write(&out.join("fig3_large_n.csv"), &orthogonal_large_n_table()?)?;
    let [a, b, c, d] = series;
    log_chart(
        &out.join("fig3_orthogonal.svg"),
        "Fig. 3: orthogonal roads, σ = 0.3 m",
        "N (vehicles)",
        "E[e²] (m²)",
        vec![
            Series::from_points("paper eq. 17", 3, &a),
            Series::from_points("exact (quadrature of eq. 12)", 0, &b),
            Series::from_points("exact estimator (simulation)", 2, &c).dashed(),
            Series::from_points("paper's MC integration", 1, &d),
        ],
    )
}

/// Sampling-free table for orthogonal roads up to N = 4·10⁶ (σ = 0.3 m): eq. 17 and eq. 16
/// against the quadrature of eq. 12, and the Gumbel constants of eq. 15 (per direction, σ = 1)
/// against the exact mean and variance of the maximum.
fn orthogonal_large_n_table() -> Result<String, CliError> {
    let mut csv = String::from(
        "n,paper_eq17_m2,paper_eq16_m2,quadrature_exact_m2,ratio_eq17_over_quadrature,max_mean_exact_over_sigma,max_mean_eq15_mu_plus_gamma_beta,max_var_exact_over_sigma2,max_var_gumbel_pi2_beta2_over_6\n",
    );
    for n in [12usize, 48, 400, 4_000, 40_000, 400_000, 4_000_000] {
        let counts = orthogonal_counts(n);
        let quad = orthogonal_expected_square_error(FIG_SIGMA, counts);
        let eq17 = paper::eq17_orthogonal_leading(FIG_SIGMA, counts);
        let (m1, m2) = crate::theory::exact::gaussian_max_moments(counts[0], 1.0);
        let mu = paper::eq15_gumbel_location(1.0, counts[0]);
        let beta = paper::eq15_gumbel_scale(1.0, counts[0]);
        writeln!(
            csv,
            "{n},{},{},{quad:.6e},{},{m1:.6},{},{:.6},{}",
            opt(eq17),
            opt(paper::eq16_orthogonal_gumbel(FIG_SIGMA, counts)),
            opt(eq17.map(|e| e / quad)),
            opt(mu.zip(beta).map(|(m, b)| m + paper::EULER_GAMMA * b)),
            m2 - m1 * m1,
            opt(beta.map(|b| std::f64::consts::PI.powi(2) * b * b / 6.0)),
        )
        .map_err(failed)?;
    }
    Ok(csv)
}

fn figure4(r: &Runner) -> Result<(), CliError> {
    let mut csv = format!(
        "n,paper_eq25_26_m2,paper_eq25_bias_m2,corrected_6sigma2_over_n_m2,{},{},{},unobservable_fraction,linearized_unbounded_fraction,{},mc_centroid_rms_error_m,ratio_paper_over_linearized_mean,ratio_paper_over_exact_mean,ratio_paper_over_exact_median\n",
        summary_header("linearized"),
        summary_header("linearized_bias"),
        summary_header("exact"),
        summary_header("mc"),
    );
    let mut series: [Vec<(f64, f64)>; 7] = Default::default();
    for n in (10..=50).step_by(5) {
        let p = r.point(
            "fig4 uniform",
            RoadModel::Uniform,
            n,
            FIG_SIGMA,
            FIG_HALF_WIDTH,
        );
        let s = summarise(&p.request, &p.draws);
        let paper_total = paper::eq25_26_uniform_total(FIG_HALF_WIDTH, FIG_SIGMA, n);
        let corrected = corrected_noise_term(FIG_SIGMA, n, 4.0 * std::f64::consts::PI.powi(2));
        let (mc, mc_rms) = mc_columns(&p);
        writeln!(
            csv,
            "{n},{paper_total:.6e},{:.6e},{corrected:.6e},{},{},{},{:.6},{:.6},{},{},{},{},{}",
            paper::eq25_uniform_bias(FIG_HALF_WIDTH, n),
            summary_cols(&s.linearized_m2),
            summary_cols(&s.linearized_bias_m2),
            summary_cols(&s.exact_m2),
            s.unobservable_fraction,
            s.linearized_unbounded_fraction,
            summary_cols(&mc),
            opt(mc_rms),
            opt(s.linearized_m2.mean.map(|m| paper_total / m)),
            opt(s.exact_m2.mean.map(|m| paper_total / m)),
            opt(s.exact_m2.median.map(|m| paper_total / m)),
        )
        .map_err(failed)?;
        let x = n as f64;
        series[0].push((x, paper_total));
        series[1].push((x, corrected));
        push_point(&mut series[2], x, s.linearized_m2.median);
        push_point(&mut series[3], x, s.exact_m2.median);
        push_point(&mut series[4], x, mc.median);
        push_point(&mut series[5], x, s.exact_m2.mean);
        push_point(&mut series[6], x, mc.mean);
    }
    let out = &r.args.out;
    write(&out.join("fig4_uniform.csv"), &csv)?;
    let [a, b, c, d, e, f, g] = series;
    // Medians solid, means dashed in the same colour as their median.
    log_chart(
        &out.join("fig4_uniform.svg"),
        "Fig. 4: uniform roads, σ = 0.3 m, w = 2 m",
        "N (vehicles)",
        "e² (m²)",
        vec![
            Series::from_points("paper eqs. 25+26", 3, &a),
            Series::from_points("corrected 6σ²/N", 7, &b),
            Series::from_points("eq. 24 exact geometry (median)", 2, &c),
            Series::from_points("exact estimator (median)", 0, &d),
            Series::from_points("paper's MC integration (median)", 1, &e),
            Series::from_points("exact estimator (mean, uncapped)", 0, &f).dashed(),
            Series::from_points("paper's MC integration (mean)", 1, &g).dashed(),
        ],
    )
}

/// Log-spaced histogram bin edges from 1e-4 to 1e2 m², 10 per decade.
fn log_bins() -> Vec<f64> {
    (0..=60)
        .map(|k| 10f64.powf(-4.0 + k as f64 / 10.0))
        .collect()
}

fn figure6(r: &Runner) -> Result<(), CliError> {
    let sigma = 0.5f64.sqrt();
    let edges = log_bins();
    let mut hist = String::from("n,quantity,bin_lo_m2,bin_hi_m2,count\n");
    let mut summary = String::from(
        "n,quantity,mean_m2,stderr_m2,median_m2,p95_m2,count,samples,paper_eq25_26_m2\n",
    );
    let mut series = Vec::new();
    for n in 10..=20 {
        let p = r.point(
            "fig6 histogram",
            RoadModel::Uniform,
            n,
            sigma,
            FIG_HALF_WIDTH,
        );
        let paper_total = paper::eq25_26_uniform_total(FIG_HALF_WIDTH, sigma, n);
        let columns: [(&str, Vec<f64>); 3] = [
            (
                "linearized_eq24",
                p.draws.iter().filter_map(|d| d.linearized_m2).collect(),
            ),
            (
                "exact_estimator",
                p.draws.iter().filter_map(|d| d.exact_m2).collect(),
            ),
            (
                "mc_integration",
                p.mc_draws.iter().filter_map(|d| d.mc_m2).collect(),
            ),
        ];
        for (name, values) in &columns {
            let s = Summary::of(values.iter().copied());
            writeln!(
                summary,
                "{n},{name},{},{},{},{},{},{},{paper_total:.6e}",
                opt(s.mean),
                opt(s.stderr),
                opt(s.median),
                opt(s.p95),
                s.count,
                if *name == "mc_integration" {
                    p.mc_draws.len()
                } else {
                    p.draws.len()
                },
            )
            .map_err(failed)?;
            let mut counts = vec![0usize; edges.len() - 1];
            for &v in values {
                if let Some(k) = edges.windows(2).position(|e| v >= e[0] && v < e[1]) {
                    counts[k] += 1;
                }
            }
            for (k, c) in counts.iter().enumerate() {
                writeln!(hist, "{n},{name},{:.6e},{:.6e},{c}", edges[k], edges[k + 1])
                    .map_err(failed)?;
            }
            if *name == "linearized_eq24" && n % 5 == 0 {
                let total = values.len().max(1) as f64;
                let density: Vec<(f64, f64)> = counts
                    .iter()
                    .enumerate()
                    .map(|(k, &c)| ((edges[k] * edges[k + 1]).sqrt(), c as f64 / total))
                    .collect();
                series.push((n, density));
            }
        }
    }
    let out = &r.args.out;
    write(&out.join("fig6_histogram.csv"), &hist)?;
    write(&out.join("fig6_summary.csv"), &summary)?;
    // Plot: fraction of draws per log bin of the eq.-24 mean square error (log x axis), with
    // the paper's mean as a dashed line in the colour of its N.
    let mut chart = LineChart::new(
        "Fig. 6: per-draw mean square error (eq. 24, exact geometry), uniform roads, σ² = 0.5 m²",
        "E_X[e²] per road draw (m²)",
        "fraction of draws per bin (10 bins per decade)",
    );
    chart.x_axis = Axis::Log;
    chart.y_from_zero = true;
    // Only the bins from the first to the last non-empty one (of any N), plus one each side.
    let occupied = |k: usize| series.iter().any(|(_, d)| d[k].1 > 0.0);
    let bins = edges.len() - 1;
    let first = (0..bins)
        .find(|&k| occupied(k))
        .unwrap_or(0)
        .saturating_sub(1);
    let last = (0..bins).rev().find(|&k| occupied(k)).unwrap_or(bins - 1);
    let last = (last + 1).min(bins - 1);
    for (k, (n, density)) in series.into_iter().enumerate() {
        let density = &density[first..=last];
        chart
            .series
            .push(Series::from_points(format!("N = {n}"), k, density));
        chart.verticals.push(Vertical {
            name: format!("paper eqs. 25+26, N = {n}"),
            x: paper::eq25_26_uniform_total(FIG_HALF_WIDTH, sigma, n),
            colour: k,
        });
    }
    write_chart(&out.join("fig6_histogram.svg"), &chart)
}

/// κ values of the von Mises family checked by the optimality figure.
pub const OPTIMALITY_KAPPAS: [f64; 8] = [0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0];
/// Vehicles per draw in the optimality check.
pub const OPTIMALITY_N: usize = 50;

fn optimality(r: &Runner) -> Result<(), CliError> {
    let n = OPTIMALITY_N;
    let mut csv = format!(
        "kappa,paper_theorem_e0_m2,paper_theorem_plus_eq26_m2,corrected_m2,{},{},unobservable_fraction,linearized_unbounded_fraction,{}\n",
        summary_header("linearized"),
        summary_header("exact"),
        summary_header("mc"),
    );
    let mut series: [Vec<(f64, f64)>; 5] = Default::default();
    for kappa in OPTIMALITY_KAPPAS {
        let roads = RoadModel::VonMises {
            mean_rad: 0.0,
            kappa,
        };
        let functionals = roads
            .functionals()
            .ok_or_else(|| failed("no functionals"))?;
        let p = r.point(
            &format!("optimality kappa = {kappa}"),
            roads,
            n,
            FIG_SIGMA,
            FIG_HALF_WIDTH,
        );
        let s = summarise(&p.request, &p.draws);
        let theorem = paper::eq34_35_theorem(FIG_HALF_WIDTH, n, functionals.integral_inv_p2);
        let paper_total = s.paper_asymptotic_m2;
        let corrected = corrected_noise_term(FIG_SIGMA, n, functionals.integral_inv_p);
        let (mc, _) = mc_columns(&p);
        writeln!(
            csv,
            "{kappa},{theorem:.6e},{},{corrected:.6e},{},{},{:.6},{:.6},{}",
            opt(paper_total),
            summary_cols(&s.linearized_m2),
            summary_cols(&s.exact_m2),
            s.unobservable_fraction,
            s.linearized_unbounded_fraction,
            summary_cols(&mc),
        )
        .map_err(failed)?;
        push_point(&mut series[0], kappa, paper_total);
        series[1].push((kappa, corrected));
        push_point(&mut series[2], kappa, s.linearized_m2.mean);
        push_point(&mut series[3], kappa, s.exact_m2.mean);
        push_point(&mut series[4], kappa, mc.mean);
    }
    let out = &r.args.out;
    write(&out.join("optimality_von_mises.csv"), &csv)?;
    let [a, b, c, d, e] = series;
    let mut chart = LineChart::new(
        "Optimality: von Mises road normals, N = 50, σ = 0.3 m, w = 2 m",
        "κ (0 = uniform)",
        "mean e² over observable draws (m²)",
    );
    chart.y_axis = Axis::Log;
    chart.legend = LegendPosition::UpperLeft;
    chart.series = vec![
        Series::from_points("paper theorem eq. 35 + eq. 26", 3, &a),
        Series::from_points("corrected (3σ²/(2π²N)) ∫1/p", 7, &b),
        Series::from_points("eq. 24 exact geometry (mean)", 2, &c),
        Series::from_points("exact estimator (mean)", 0, &d),
        Series::from_points("paper's MC integration (mean)", 1, &e),
    ];
    write_chart(&out.join("optimality_von_mises.svg"), &chart)
}

/// Fig. 5: mean square error of the weighted posterior (`estimator::study::fig5`)
/// against N for orthogonal and uniformly random roads, σ = 1 m, w = 2 m, with fitted
/// log-log slopes. Trials run sequentially with per-trial seeds from (seed, layout, N, trial).
fn figure5(r: &Runner) -> Result<(), CliError> {
    let config = Fig5Config {
        trials: r.args.weighted_trials.max(2),
        seed: r.args.seed,
        ..Fig5Config::default()
    };
    eprintln!(
        "fig5 weighted: {} trials x {} N x 2 layouts (sigma = {} m)",
        config.trials,
        config.counts.len(),
        config.sigma_m
    );
    let result = fig5(&config);
    let mut csv = String::from("layout,n,trials,mse_m2,mse_stderr_m2\n");
    let mut series: [Vec<(f64, f64)>; 2] = Default::default();
    for row in &result.rows {
        let (name, slot) = match row.layout {
            RoadLayout::Orthogonal => ("orthogonal", 0),
            RoadLayout::Uniform => ("uniform", 1),
        };
        writeln!(
            csv,
            "{name},{},{},{:.6e},{:.6e}",
            row.vehicles, row.trials, row.mse_m2, row.mse_standard_error_m2
        )
        .map_err(failed)?;
        series[slot].push((row.vehicles as f64, row.mse_m2));
    }
    writeln!(
        csv,
        "# log-log slope of MSE against N: orthogonal {:.3}, uniform {:.3}",
        result.orthogonal_slope, result.uniform_slope
    )
    .map_err(failed)?;
    let out = &r.args.out;
    write(&out.join("fig5_weighted.csv"), &csv)?;
    let [orthogonal, uniform] = series;
    let mut chart = LineChart::new(
        "Fig. 5: weighted posterior, σ = 1 m, w = 2 m",
        "N (vehicles)",
        "mean square error (m²)",
    );
    chart.x_axis = Axis::Log;
    chart.y_axis = Axis::Log;
    chart.series = vec![
        Series::from_points(
            format!("orthogonal roads (slope {:.2})", result.orthogonal_slope),
            0,
            &orthogonal,
        ),
        Series::from_points(
            format!("uniform roads (slope {:.2})", result.uniform_slope),
            1,
            &uniform,
        ),
    ];
    write_chart(&out.join("fig5_weighted.svg"), &chart)
}

/// Runs `cmm-accuracy simulate`.
pub fn run(args: SimulateArgs) -> Result<(), CliError> {
    if args.samples == 0 {
        return Err(failed("--samples must be at least 1"));
    }
    std::fs::create_dir_all(&args.out)?;
    let threads = args.threads.unwrap_or_else(default_threads).max(1);
    let figure = args.figure;
    let runner = Runner {
        args,
        threads,
        started: Instant::now(),
    };
    let all = figure == Figure::All;
    if all || figure == Figure::Fig3 {
        figure3(&runner)?;
    }
    if all || figure == Figure::Fig4 {
        figure4(&runner)?;
    }
    if all || figure == Figure::Fig5 {
        figure5(&runner)?;
    }
    if all || figure == Figure::Fig6 {
        figure6(&runner)?;
    }
    if all || figure == Figure::Optimality {
        optimality(&runner)?;
    }
    if figure == Figure::Estimators {
        super::estimators_table::write(
            &runner.args.out,
            runner.args.estimator_draws.max(1),
            runner.args.seed,
            threads,
        )?;
    }
    eprintln!(
        "simulate finished in {:.1} s on {threads} threads",
        runner.started.elapsed().as_secs_f64()
    );
    Ok(())
}
