//! `analyze compare A.mcap B.mcap`: the gap between two records of the
//! same genomes, per genome and overall.

use std::io::Write;

use nonaped_analyze::compare::{CompareRecord, Gap};
use nonaped_analyze::figures::FitnessPairs;
use nonaped_analyze::table::{self, Format};
use nonaped_schemas::contract::FOOT_NAMES;
use serde_json::json;

use super::{Outcome, output, write_figure};
use crate::cli::CompareArgs;

pub fn run(args: CompareArgs) -> anyhow::Result<Outcome> {
    if args.format == Format::Parquet && args.output.is_none() {
        anyhow::bail!("--format parquet needs -o PATH (Parquet is binary)");
    }
    if let Some(path) = &args.figure {
        nonaped_analyze::figures::check_path(path)?;
    }
    let (a, b) = rayon::join(
        || CompareRecord::read(&args.first),
        || CompareRecord::read(&args.second),
    );
    let (a, b) = (a?, b?);
    let outcome = Outcome::of(&a.path, &a.completion, "compared", a.trials.len()).and(Outcome::of(
        &b.path,
        &b.completion,
        "compared",
        b.trials.len(),
    ));
    let gap = Gap::of(&a, &b)?;
    let rows = gap.table()?;
    let mut out = output(&args.output)?;
    match args.format {
        Format::Json => {
            let mut buffer = Vec::new();
            table::write_table(&rows, Format::Json, &mut buffer)?;
            let rows: serde_json::Value = serde_json::from_slice(&buffer)?;
            let overall = overall_json(&args, &gap);
            let mut whole = overall;
            whole["genomes"] = rows;
            writeln!(out, "{}", serde_json::to_string_pretty(&whole)?)?;
        }
        Format::Table => {
            table::write_table(&rows, Format::Table, &mut out)?;
            writeln!(out)?;
            write_overall(&args, &gap, &mut out)?;
        }
        format => table::write_table(&rows, format, &mut out)?,
    }
    out.flush()?;
    if let Some(path) = &args.figure {
        let pairs: Vec<(f64, f64)> = gap
            .genomes
            .iter()
            .map(|g| (g.fitness_a, g.fitness_b))
            .collect();
        write_figure(
            path,
            &FitnessPairs {
                pairs: &pairs,
                label_a: format!("{} fitness ({})", args.first.display(), gap.unit_a),
                label_b: format!("{} fitness ({})", args.second.display(), gap.unit_b),
                rank_correlation: gap.rank_correlation(),
            },
        )?;
    }
    Ok(outcome)
}

fn number(value: Option<f64>) -> serde_json::Value {
    value.map_or(serde_json::Value::Null, |v| json!(v))
}

fn overall_json(args: &CompareArgs, gap: &Gap) -> serde_json::Value {
    let by_foot: serde_json::Map<String, serde_json::Value> = FOOT_NAMES
        .iter()
        .zip(gap.contact_agreement_by_foot())
        .map(|(name, v)| ((*name).to_owned(), number(v)))
        .collect();
    json!({
        "first": args.first.display().to_string(),
        "second": args.second.display().to_string(),
        "measure": gap.measure.name(),
        "compared": gap.genomes.len(),
        "only_first": gap.only_a,
        "only_second": gap.only_b,
        "fitness_unit_first": gap.unit_a,
        "fitness_unit_second": gap.unit_b,
        "rank_correlation": number(gap.rank_correlation()),
        "distance_rank_correlation": number(gap.distance_rank_correlation()),
        "mean_displacement_error_m": number(gap.mean_displacement_error_m()),
        "mean_distance_difference_m": number(gap.mean_distance_difference_m()),
        "mean_direction_error_deg": number(gap.mean_direction_error_deg()),
        "mean_track_error_m": number(gap.mean_track_error_m()),
        "mean_contact_agreement": number(gap.mean_contact_agreement()),
        "contact_agreement_by_foot": by_foot,
        "mean_dynamic_fraction_difference": number(gap.mean_dynamic_fraction_difference()),
    })
}

fn write_overall(args: &CompareArgs, gap: &Gap, out: &mut dyn Write) -> std::io::Result<()> {
    let show =
        |v: Option<f64>, digits: usize| v.map_or("-".to_owned(), |v| format!("{v:.digits$}"));
    writeln!(
        out,
        "compared:               {} genomes ({} only in {}, {} only in {}); displacement measured {}",
        gap.genomes.len(),
        gap.only_a,
        args.first.display(),
        gap.only_b,
        args.second.display(),
        gap.measure.name()
    )?;
    writeln!(
        out,
        "displacement error:     {} m mean (distance, second less first: {} m; direction {} deg)",
        show(gap.mean_displacement_error_m(), 4),
        show(gap.mean_distance_difference_m(), 4),
        show(gap.mean_direction_error_deg(), 1)
    )?;
    if let Some(track) = gap.mean_track_error_m() {
        writeln!(
            out,
            "track error:            {track:.4} m mean (the distances from the start during the trial, RMS)"
        )?;
    }
    let by_foot: Vec<String> = FOOT_NAMES
        .iter()
        .zip(gap.contact_agreement_by_foot())
        .filter_map(|(name, v)| Some(format!("{name} {:.3}", v?)))
        .collect();
    writeln!(
        out,
        "contact agreement:      {} ({})",
        show(gap.mean_contact_agreement(), 3),
        by_foot.join(", ")
    )?;
    writeln!(
        out,
        "dynamic fraction:       {} mean difference",
        show(gap.mean_dynamic_fraction_difference(), 4)
    )?;
    writeln!(
        out,
        "fitness rank corr.:     {} (Spearman; {} against {}); of the distances moved {}",
        show(gap.rank_correlation(), 3),
        gap.unit_a,
        gap.unit_b,
        show(gap.distance_rank_correlation(), 3)
    )
}
