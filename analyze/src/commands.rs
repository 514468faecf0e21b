//! The subcommands of `analyze`. Each returns whether its input was cut off
//! (exit code 3: finished with data loss).

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use nonaped_analyze::figures::{self, Footprint, Gaits, Progress};
use nonaped_analyze::table::{self, Format};
use nonaped_analyze::{EvaluationMetrics, RecordAnalysis, analyze_record};
use nonaped_schemas::recording::ReadOptions;
use nonaped_schemas::{Completion, Recording, proto, urdf};
use rayon::prelude::*;

use crate::cli::{
    DynamicFractionArgs, ExportArgs, FigureArgs, FootprintArgs, GaitsArgs, Selection, SummaryArgs,
    UrdfArgs, ViewArgs,
};

/// Whether some input was cut off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Complete,
    DataLoss,
}

/// Reads and analyses records in parallel, in the order given; warns of
/// each record whose writer never finished it.
fn load(files: &[PathBuf]) -> anyhow::Result<(Vec<RecordAnalysis>, Outcome)> {
    let analyses: Vec<RecordAnalysis> = files
        .par_iter()
        .map(|path| analyze_record(path))
        .collect::<Result<_, _>>()?;
    let mut outcome = Outcome::Complete;
    for analysis in &analyses {
        if analysis.completion == Completion::Truncated {
            outcome = Outcome::DataLoss;
            eprintln!(
                "warning: {} was not finished by its writer; analysed the {} evaluations before the cut",
                analysis.path.display(),
                analysis.evaluations.len()
            );
        }
    }
    Ok((analyses, outcome))
}

fn by_fitness(mut rows: Vec<&EvaluationMetrics>) -> Vec<&EvaluationMetrics> {
    rows.sort_by(|a, b| {
        b.fitness
            .total_cmp(&a.fitness)
            .then(a.evaluation_id.cmp(&b.evaluation_id))
    });
    rows
}

/// The rows of one record that `selection` keeps, in record order.
fn select<'a>(
    analysis: &'a RecordAnalysis,
    selection: &Selection,
) -> anyhow::Result<Vec<&'a EvaluationMetrics>> {
    let known: BTreeSet<u64> = analysis
        .evaluations
        .iter()
        .map(|e| e.evaluation_id)
        .collect();
    if let Some(missing) = selection.evaluation.iter().find(|id| !known.contains(id)) {
        anyhow::bail!("{} has no evaluation {missing}", analysis.path.display());
    }
    let mut rows: Vec<&EvaluationMetrics> = analysis
        .evaluations
        .iter()
        .filter(|e| selection.generation.is_empty() || selection.generation.contains(&e.generation))
        .filter(|e| {
            selection.evaluation.is_empty() || selection.evaluation.contains(&e.evaluation_id)
        })
        .collect();
    if let Some(k) = selection.best {
        let keep: BTreeSet<u64> = by_fitness(rows.iter().copied().filter(|e| e.ok).collect())
            .into_iter()
            .take(k)
            .map(|e| e.evaluation_id)
            .collect();
        rows.retain(|e| keep.contains(&e.evaluation_id));
    }
    Ok(rows)
}

fn output(path: &Option<PathBuf>) -> anyhow::Result<Box<dyn Write>> {
    Ok(match path {
        Some(path) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => Box::new(std::io::stdout().lock()),
    })
}

pub fn dynamic_fraction(args: DynamicFractionArgs) -> anyhow::Result<Outcome> {
    if args.format == Format::Parquet && args.output.is_none() {
        anyhow::bail!("--format parquet needs -o PATH (Parquet is binary)");
    }
    let (analyses, outcome) = load(&args.files)?;
    let mut rows = Vec::new();
    for analysis in &analyses {
        rows.extend(select(analysis, &args.selection)?);
    }
    let mut frame = table::dynamic_fraction_frame(&rows)?;
    let mut out = output(&args.output)?;
    table::write_frame(&mut frame, args.format, &mut out)?;
    out.flush()?;
    Ok(outcome)
}

fn write_figure(path: &Path, figure: &impl figures::Figure) -> anyhow::Result<()> {
    figures::render(path, figure)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

pub fn footprint(args: FootprintArgs) -> anyhow::Result<Outcome> {
    let (analyses, outcome) = load(std::slice::from_ref(&args.file))?;
    let analysis = &analyses[0];
    let gaits: Vec<&EvaluationMetrics> = match args.best {
        Some(k) => {
            // Fig. 8: improvement goes from top to bottom.
            let mut best: Vec<&EvaluationMetrics> =
                by_fitness(analysis.evaluations.iter().filter(|e| e.ok).collect())
                    .into_iter()
                    .take(k)
                    .collect();
            best.reverse();
            best
        }
        None => {
            let selection = Selection {
                generation: Vec::new(),
                evaluation: args.evaluation.clone(),
                best: None,
            };
            let chosen = select(analysis, &selection)?;
            args.evaluation
                .iter()
                .filter_map(|id| chosen.iter().copied().find(|e| e.evaluation_id == *id))
                .collect()
        }
    };
    if gaits.iter().all(|g| g.contacts.is_empty()) {
        anyhow::bail!(
            "{}: the chosen evaluations have no gait samples to draw",
            args.file.display()
        );
    }
    let figure = Footprint {
        gaits: gaits
            .into_iter()
            .map(|g| {
                (
                    format!("evaluation {} ({:.2} m)", g.evaluation_id, g.fitness),
                    g,
                )
            })
            .collect(),
    };
    write_figure(&args.output, &figure)?;
    Ok(outcome)
}

pub fn progress(args: FigureArgs) -> anyhow::Result<Outcome> {
    let (analyses, outcome) = load(std::slice::from_ref(&args.file))?;
    let analysis = &analyses[0];
    if analysis.evaluations.is_empty() {
        anyhow::bail!("{} holds no evaluation", args.file.display());
    }
    let figure = Progress {
        evaluations: analysis.evaluations.iter().collect(),
        title: format!(
            "Progress of {} (seed {})",
            args.file.display(),
            analysis.run.seed
        ),
    };
    write_figure(&args.output, &figure)?;
    Ok(outcome)
}

pub fn gaits(args: GaitsArgs) -> anyhow::Result<Outcome> {
    let (analyses, outcome) = load(&args.files)?;
    if analyses.iter().all(|a| a.evaluations.is_empty()) {
        anyhow::bail!("the records hold no evaluation");
    }
    let figure = Gaits {
        runs: analyses
            .iter()
            .map(|a| a.evaluations.iter().collect())
            .collect(),
    };
    write_figure(&args.output, &figure)?;
    Ok(outcome)
}

pub fn summary(args: SummaryArgs) -> anyhow::Result<Outcome> {
    let (analyses, outcome) = load(std::slice::from_ref(&args.file))?;
    let analysis = &analyses[0];
    let run = &analysis.run;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "record:       {} ({} bytes)",
        args.file.display(),
        analysis.bytes_read
    )?;
    writeln!(
        out,
        "state:        {}",
        match analysis.completion {
            Completion::Finished => "finished",
            Completion::Truncated => "recovered (the writer never finished it; read up to the cut)",
        }
    )?;
    writeln!(
        out,
        "run:          {} on {:?}, seed {}, software {}, schema {}",
        run.mode,
        run.robot_kind(),
        run.seed,
        run.software_version,
        run.schema_version
    )?;
    if let Some(ga) = &run.ga {
        writeln!(
            out,
            "GA:           population {}, {} pairs a generation, top {} shielded, crossover {}, {}..={} mutations, {} generations",
            ga.population_size,
            ga.pairs_per_generation,
            ga.shielded,
            ga.crossover_probability,
            ga.min_mutations,
            ga.max_mutations,
            ga.generations
        )?;
    }
    writeln!(
        out,
        "trial:        {} + {} steps of {} ms",
        run.init_steps,
        run.gait_steps,
        run.control_step_ns / 1_000_000
    )?;
    writeln!(out, "generations:  {} recorded", analysis.generations.len())?;
    writeln!(out, "evaluations:  {}", analysis.evaluations.len())?;
    writeln!(out, "channels:")?;
    for (topic, count) in &analysis.message_counts {
        writeln!(out, "  {topic:<20} {count:>10}")?;
    }
    if let Some(best) = by_fitness(analysis.evaluations.iter().filter(|e| e.ok).collect()).first() {
        writeln!(
            out,
            "best:         evaluation {} (generation {}, genome {}): fitness {:.4} m, cycle period {}, dynamic fraction {}",
            best.evaluation_id,
            best.generation,
            best.genome_id,
            best.fitness,
            best.cycle_period.map_or("-".to_owned(), |c| c.to_string()),
            best.dynamic_fraction
                .map_or("-".to_owned(), |d| format!("{d:.3}"))
        )?;
        if let Some(genome) = analysis.genomes.get(&best.genome_id) {
            writeln!(out, "best genome:  {}", genome_json(genome))?;
        }
    }
    Ok(outcome)
}

fn genome_json(genome: &proto::Genome) -> String {
    serde_json::json!({"init": genome.init, "switch_a": genome.switch_a, "switch_b": genome.switch_b}).to_string()
}

pub fn export(args: ExportArgs) -> anyhow::Result<Outcome> {
    let recording = Recording::read(&args.file, ReadOptions::with_steps())?;
    let outcome = if recording.completion.is_finished() {
        Outcome::Complete
    } else {
        eprintln!(
            "warning: {} was not finished by its writer; exported the {} evaluations before the cut",
            args.file.display(),
            recording.evaluations.len()
        );
        Outcome::DataLoss
    };
    let exported = nonaped_analyze::export::export_parquet(&recording, &args.parquet)?;
    for (path, rows) in exported.tables {
        println!("{path}: {rows} rows");
    }
    Ok(outcome)
}

pub fn urdf(args: UrdfArgs) -> anyhow::Result<Outcome> {
    let recording = Recording::read(&args.file, ReadOptions::default())?;
    let Some(robot) = &recording.robot else {
        anyhow::bail!("{} has no /robot description", args.file.display());
    };
    let mut out = output(&args.output)?;
    out.write_all(urdf::urdf(robot).as_bytes())?;
    out.flush()?;
    Ok(if recording.completion.is_finished() {
        Outcome::Complete
    } else {
        Outcome::DataLoss
    })
}

pub fn view(args: ViewArgs) -> anyhow::Result<Outcome> {
    use nonaped_analyze::view::{self, Destination};

    let (analyses, outcome) = load(std::slice::from_ref(&args.file))?;
    let analysis = &analyses[0];
    if analysis.robot.is_none() {
        anyhow::bail!("{} has no /robot description to draw", args.file.display());
    }
    let selection = Selection {
        generation: args.generation,
        evaluation: args.evaluation,
        best: args.best,
    };
    let chosen: BTreeSet<u64> = select(analysis, &selection)?
        .into_iter()
        .map(|e| e.evaluation_id)
        .collect();
    if chosen.is_empty() {
        anyhow::bail!("{}: no evaluation to show", args.file.display());
    }
    let destination = match (args.save, args.connect) {
        (Some(path), _) => Destination::Save(path),
        (None, Some(url)) => Destination::Connect(url),
        (None, None) => Destination::Spawn,
    };
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        anyhow::bail!("--timeout must be a positive number of seconds");
    }
    let timeout = std::time::Duration::from_secs_f64(args.timeout);
    let total = chosen.len();
    let mut last_report = std::time::Instant::now();
    let report = view::view(analysis, &chosen, &destination, timeout, |done| {
        if done == total || last_report.elapsed() >= std::time::Duration::from_secs(2) {
            eprintln!("sent {done}/{total} evaluations");
            last_report = std::time::Instant::now();
        }
    })
    .map_err(|err| match (&destination, err) {
        (Destination::Spawn, view::ViewError::Rerun(err)) => anyhow::anyhow!(
            "cannot start the Rerun viewer ({err}); install it with `pip install rerun-sdk==0.36.3`, or write a file with --save out.rrd"
        ),
        (Destination::Connect(url), view::ViewError::Rerun(err)) => anyhow::anyhow!(
            "cannot stream to {url} ({err}); a viewer's address looks like rerun+http://127.0.0.1:9876/proxy"
        ),
        (_, err) => err.into(),
    })?;
    match &destination {
        Destination::Save(path) => eprintln!(
            "wrote {} ({} evaluations, {} steps); open it with `rerun {}`",
            path.display(),
            report.evaluations,
            report.steps,
            path.display()
        ),
        Destination::Spawn => eprintln!(
            "sent {} evaluations ({} steps) to the viewer",
            report.evaluations, report.steps
        ),
        Destination::Connect(url) => eprintln!(
            "sent {} evaluations ({} steps) to {url}",
            report.evaluations, report.steps
        ),
    }
    Ok(outcome)
}
