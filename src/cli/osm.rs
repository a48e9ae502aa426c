//! `cmm-accuracy ingest --format osm --out FILE [--presence-from BSM.ctd] EXTRACT`: a traffic
//! distribution from an OpenStreetMap extract (see [`crate::osm`]).
//!
//! Without `--presence-from`, the grid covers `--bbox`, else the file's bounds, else the
//! roads' extent, with `--cell-m` cells in `--time-zone`, and presence comes from the
//! road-class model. With it, the grid, coverage and time zone are those of the presence file.

use std::io::Write;
use std::time::Instant;

use super::ingest::IngestArgs;
use super::CliError;
use crate::cancel::CancelToken;
use crate::osm::{ingest, ClassWeights, OsmIngestConfig, OsmIngestOutcome, Presence, RoadClass};
use crate::traffic::map::parse_bbox;
use crate::traffic::TrafficDistribution;

/// Human-readable summary of an OSM ingest.
pub fn summary(outcome: &OsmIngestOutcome, seconds: f64) -> String {
    let r = &outcome.read_counts;
    let t = &r.tags;
    let s = &outcome.roads.counts;
    let g = &outcome.roads.grid;
    let km: Vec<String> = crate::osm::tags::CLASSES
        .iter()
        .filter(|c| s.length_in_grid_mm[c.index()] > 0)
        .map(|c: &RoadClass| {
            format!(
                "{} {:.1}",
                c.name(),
                s.length_in_grid_mm[c.index()] as f64 / 1e6
            )
        })
        .collect();
    let mb = outcome.bytes as f64 / 1e6;
    format!(
        "ingested {mb:.1} MB of OSM {:?} in {seconds:.2} s ({:.0} MB/s; read {:.2} s, segment {:.2} s, build {:.2} s)\n\
         nodes              {} ({} invalid, {} duplicate)\n\
         ways               {} ({} with highway=*, {} relations skipped)\n\
         roads              {} ({} two-way, {} oneway, {} oneway=-1, {} other oneway values read as two-way)\n\
         \x20 not drivable     {}\n\
         \x20 area=yes         {}\n\
         \x20 access=no        {}\n\
         \x20 lanes tagged     {} ({} invalid)\n\
         \x20 width tagged     {} ({} invalid or implausible)\n\
         segments           {} ({} zero-length, {} over 20 km, {} with a missing node)\n\
         road km in grid    {}\n\
         road km outside    {:.1}\n\
         grid               {} x {} cells of {} m, {} with roads\n\
         mean half-width    {} (default {} m; /accuracy uses the query's half_width_m)\n",
        outcome.format,
        mb / seconds.max(1e-9),
        outcome.phases.read_s,
        outcome.phases.segment_s,
        outcome.phases.build_s,
        r.nodes,
        r.invalid_nodes,
        r.duplicate_nodes,
        r.ways,
        t.highway_ways,
        r.relations,
        t.roads,
        t.two_way,
        t.oneway_forward,
        t.oneway_backward,
        t.oneway_other,
        t.not_drivable,
        t.excluded_area,
        t.excluded_access,
        t.lanes_tagged,
        t.lanes_invalid,
        t.width_tagged,
        t.width_invalid,
        s.segments,
        s.zero_length,
        s.too_long,
        s.missing_node,
        km.join(", "),
        s.length_outside_mm as f64 / 1e6,
        g.nx,
        g.ny,
        g.cell_size_m,
        outcome.roads.cells.len(),
        s.mean_half_width_m()
            .map_or_else(|| "-".into(), |w| format!("{w:.3} m")),
        crate::osm::tags::DEFAULT_HALF_WIDTH_M,
    )
}

/// Runs `ingest --format osm`.
pub fn run(args: &IngestArgs) -> Result<(), CliError> {
    let [input] = args.inputs.as_slice() else {
        return Err(CliError::Failed(format!(
            "--format osm reads one extract, got {} inputs",
            args.inputs.len()
        )));
    };
    args.time_zone
        .parse::<chrono_tz::Tz>()
        .map_err(|_| CliError::Failed(format!("unknown time zone {:?}", args.time_zone)))?;
    let coverage = args.bbox.as_deref().map(parse_bbox).transpose()?;
    let name = args.output_name("osm");
    let config = OsmIngestConfig {
        name,
        coverage,
        time_zone: args.time_zone.clone(),
        cell_size_m: args.cell_m,
        threads: args.threads,
        weights: ClassWeights::default(),
    };
    let presence_file = args
        .presence_from
        .as_ref()
        .map(|p| TrafficDistribution::read(p))
        .transpose()?;
    let label = args
        .presence_from
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let presence = match &presence_file {
        Some(distribution) => {
            if coverage.is_some() {
                return Err(CliError::Failed(
                    "--bbox cannot be combined with --presence-from: the presence file's grid is used"
                        .into(),
                ));
            }
            Presence::From {
                distribution,
                label: &label,
            }
        }
        None => Presence::Model {
            penetration: args.penetration,
        },
    };
    let started = Instant::now();
    if !args.quiet {
        eprintln!("ingest: reading {}", input.display());
    }
    let outcome = ingest(input, &config, presence, &CancelToken::new())?;
    outcome.write(&args.out)?;
    let mut stdout = std::io::stdout().lock();
    write!(
        stdout,
        "{}",
        summary(&outcome, started.elapsed().as_secs_f64())
    )?;
    if let Some(d) = &presence_file {
        writeln!(
            stdout,
            "presence           from {label} ({}), on its grid",
            d.metadata.name
        )?;
    } else {
        writeln!(
            stdout,
            "presence           road-class model, penetration {}",
            args.penetration
        )?;
    }
    writeln!(stdout, "wrote {}", args.out.display())?;
    Ok(())
}
