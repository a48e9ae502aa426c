//! `simulate --figure estimators`: the paper's eq. 24 beside the realised centroid and the
//! realised weighted posterior, for uniform road directions (README "Which estimator does
//! eq. 24 describe?", issue 9).
//!
//! Every row runs [`crate::traffic::predict::draw_errors`], the code behind `/accuracy`, with
//! a uniform heading distribution, `n` fixed, `w` = 2 m, all K draws (no adaptive stop) and
//! no cap (`cap_m` = 10⁶ m, so the means are not truncated; unbounded draws are still
//! excluded and counted).

use std::path::Path;

use crate::cancel::CancelToken;
use crate::cli::CliError;
use crate::traffic::distribution::HEADING_BINS;
use crate::traffic::predict::{draw_errors, DrawStats, PredictParams};
use crate::traffic::realised::Estimator;

/// N of the table.
pub const NS: [usize; 9] = [10, 20, 50, 100, 200, 300, 500, 1000, 2000];
/// σ² of the table, m²: the paper's 0.5 m² and σ = 0.3 m.
pub const SIGMA2S: [f64; 2] = [0.5, 0.09];

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_string(), |x| format!("{x:.3}"))
}

/// One row's statistics for each estimator, in [`Estimator::ALL`] order.
pub fn row(n: usize, sigma2_m2: f64, draws: u32, seed: u64, threads: usize) -> Vec<DrawStats> {
    let pmf = [1.0 / HEADING_BINS as f64; HEADING_BINS];
    Estimator::ALL
        .iter()
        .map(|&estimator| {
            let params = PredictParams {
                sigma2_m2,
                k: draws,
                seed,
                estimator,
                target_rel_stderr: 0.0,
                cap_m: 1e6,
                ..PredictParams::default()
            };
            match draw_errors(&pmf, n, &params, threads, &CancelToken::never()) {
                Ok(stats) => stats,
                Err(_) => unreachable!("a token that is never cancelled"),
            }
        })
        .collect()
}

/// Writes `estimators.md` and `estimators.csv` to `out`.
pub fn write(out: &Path, draws: u32, seed: u64, threads: usize) -> Result<(), CliError> {
    let mut md = String::new();
    let mut csv = String::from(
        "sigma2_m2,n,estimator,mean_m,p50_m,rms_m,infeasible_fraction,unobservable_fraction,draws\n",
    );
    for sigma2 in SIGMA2S {
        md.push_str(&format!(
            "\n**σ² = {sigma2} m² (σ = {:.2} m), w = 2 m, uniform road directions, {draws} draws per cell**\n\n",
            sigma2.sqrt()
        ));
        md.push_str("| N | eq. 24 mean | eq. 24 median | centroid mean | centroid median | centroid infeasible | weighted mean | weighted median | weighted RMS |\n");
        md.push_str("|---|---|---|---|---|---|---|---|---|\n");
        for n in NS {
            let stats = row(n, sigma2, draws, seed, threads);
            for (e, s) in Estimator::ALL.iter().zip(&stats) {
                csv.push_str(&format!(
                    "{sigma2},{n},{},{},{},{},{},{},{}\n",
                    e.name(),
                    s.mean_m.map_or(String::new(), |x| x.to_string()),
                    s.p50_m.map_or(String::new(), |x| x.to_string()),
                    s.rms_m.map_or(String::new(), |x| x.to_string()),
                    s.infeasible_fraction,
                    s.unobservable_fraction,
                    s.draws
                ));
            }
            let (w, c, l) = (&stats[0], &stats[1], &stats[2]);
            md.push_str(&format!(
                "| {n} | {} | {} | {} | {} | {:.1} % | {} | {} | {} |\n",
                cell(l.mean_m),
                cell(l.p50_m),
                cell(c.mean_m),
                cell(c.p50_m),
                100.0 * c.infeasible_fraction,
                cell(w.mean_m),
                cell(w.p50_m),
                cell(w.rms_m)
            ));
            eprintln!("estimators: σ² {sigma2} N {n} done");
        }
    }
    std::fs::write(out.join("estimators.md"), &md)?;
    std::fs::write(out.join("estimators.csv"), csv)?;
    print!("{md}");
    Ok(())
}
