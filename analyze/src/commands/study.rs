//! `analyze study DIR`: the study's table of runs, Fig. 5 over all of its
//! gaits and the paper's findings as numbers.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Context;
use arrow::array::RecordBatch;
use nonaped_analyze::figures::Gaits;
use nonaped_analyze::findings::{FitRule, RunRow, StudyError, findings, runs_table, study_runs};
use nonaped_analyze::metrics::{RecordAnalysis, analyze_record};
use nonaped_analyze::table::{self, Format};
use nonaped_schemas::study_dir::is_partial;
use nonaped_schemas::{Completion, ReadError};
use rayon::prelude::*;

use super::{Outcome, output, write_figure};
use crate::cli::StudyArgs;

pub fn run(args: StudyArgs) -> anyhow::Result<Outcome> {
    if args.format == Format::Parquet && args.output.is_none() {
        anyhow::bail!("--format parquet needs -o PATH (Parquet is binary)");
    }
    if !(args.fit_share > 0.0 && args.fit_share <= 1.0) {
        anyhow::bail!("--fit-share must be in (0, 1], not {}", args.fit_share);
    }
    let runs = study_runs(&args.dir)?;
    let finished: Vec<(u64, &Path)> = runs
        .iter()
        .filter_map(|r| Some((r.seed, r.record(args.unfinished)?)))
        .collect();
    let not_finished: Vec<_> = runs
        .iter()
        .filter(|r| r.record(args.unfinished).is_none())
        .collect();
    if finished.is_empty() {
        return Err(StudyError::NothingFinished {
            dir: args.dir.clone(),
            runs: runs.len(),
        }
        .into());
    }
    if !not_finished.is_empty() {
        eprintln!(
            "note: {} of {} runs are not finished and are left out (evolve study status {} lists them; --unfinished reads those started as far as they are written)",
            not_finished.len(),
            runs.len(),
            args.dir.display()
        );
    }
    let analyses = read_all(&finished)?;
    let outcome = outcome(&analyses);
    let rows: Vec<RunRow> = analyses
        .iter()
        .map(|(seed, a)| RunRow::of(*seed, a))
        .collect();
    let rule = match args.fit_threshold {
        Some(value) => FitRule::AtLeast(value),
        None => FitRule::ShareOfBest(args.fit_share),
    };
    let found = findings(
        &analyses,
        runs.len(),
        not_finished.iter().map(|r| r.seed).collect(),
        rule,
    );

    let runs_table = runs_table(&rows)?;
    let mut out = output(&args.output)?;
    table::write_table(&runs_table, args.format, &mut out)?;
    if args.format == Format::Table && args.output.is_none() {
        writeln!(out)?;
        write!(out, "{found}")?;
    } else {
        eprint!("{found}");
    }
    out.flush()?;

    if let Some(dir) = &args.out {
        write_all(dir, &runs_table, &analyses, &found)?;
    }
    Ok(outcome)
}

/// The records, in parallel (a record a worker at a time; each streams),
/// with a line as each is read.
fn read_all(records: &[(u64, &Path)]) -> Result<Vec<(u64, RecordAnalysis)>, ReadError> {
    let read = AtomicUsize::new(0);
    records
        .par_iter()
        .map(|&(seed, path)| {
            let analysis = analyze_record(path)?;
            let n = read.fetch_add(1, Ordering::SeqCst) + 1;
            eprintln!(
                "read {n}/{}: {} ({} evaluations)",
                records.len(),
                path.display(),
                analysis.evaluations.len()
            );
            Ok((seed, analysis))
        })
        .collect()
}

/// Whether anything was lost: a partial record is cut where its writer has
/// got to (expected, not a loss); damage is a loss wherever it is.
fn outcome(analyses: &[(u64, RecordAnalysis)]) -> Outcome {
    analyses.iter().fold(Outcome::Complete, |outcome, (_, a)| {
        if is_partial(&a.path) && matches!(a.completion, Completion::Truncated { .. }) {
            return outcome;
        }
        outcome.and(Outcome::of(
            &a.path,
            &a.completion,
            "analysed",
            a.evaluations.len(),
        ))
    })
}

/// Every output in `dir`; `runs` is the table of runs.
fn write_all(
    dir: &Path,
    runs: &RecordBatch,
    analyses: &[(u64, RecordAnalysis)],
    found: &nonaped_analyze::findings::Findings,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (name, format) in [
        ("runs.csv", Format::Csv),
        ("runs.json", Format::Json),
        ("runs.parquet", Format::Parquet),
    ] {
        let mut file = output(&Some(dir.join(name)))?;
        table::write_table(runs, format, &mut file)?;
        file.flush()?;
    }
    let gaits: Vec<_> = analyses
        .iter()
        .flat_map(|(_, a)| a.evaluations.iter())
        .collect();
    let mut file = output(&Some(dir.join("gaits.parquet")))?;
    table::write_table(
        &table::dynamic_fraction_table(&gaits)?,
        Format::Parquet,
        &mut file,
    )?;
    file.flush()?;
    let path = dir.join("findings.json");
    std::fs::write(&path, serde_json::to_string_pretty(found)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    let figure = Gaits {
        runs: analyses
            .iter()
            .map(|(_, a)| a.evaluations.iter().collect())
            .collect(),
    };
    write_figure(&dir.join("fig5.png"), &figure)?;
    eprintln!(
        "wrote runs.csv, runs.json, runs.parquet, gaits.parquet and findings.json in {}",
        dir.display()
    );
    Ok(())
}
