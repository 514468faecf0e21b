//! `analyze summary`: a record's configuration, channels, state and best
//! evaluation.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use nonaped_analyze::metrics::{EvaluationMetrics, RecordAnalysis, by_fitness};
use nonaped_schemas::contract::{Genome, PoseGrid};
use nonaped_schemas::{Completion, proto};

use super::{Outcome, load_one};
use crate::cli::SummaryArgs;

pub fn run(args: SummaryArgs) -> anyhow::Result<Outcome> {
    let (analysis, outcome) = load_one(&args.file)?;
    let mut out = std::io::stdout().lock();
    write_configuration(&mut out, &args.file, &analysis)?;
    write_loop_and_failures(&mut out, &analysis)?;
    writeln!(out, "channels:")?;
    for (topic, count) in &analysis.message_counts {
        writeln!(out, "  {topic:<20} {count:>10}")?;
    }
    let best = analysis
        .evaluations
        .iter()
        .filter(|e| e.ok)
        .min_by(|a, b| by_fitness(a, b));
    if let Some(best) = best {
        write_best(&mut out, best)?;
        let genome = analysis
            .genomes
            .get(&best.genome_id)
            .and_then(|g| Genome::from_proto(g).ok());
        if let Some(genome) = genome {
            writeln!(out, "best genome:  {}", genome.to_json_string())?;
        }
    }
    Ok(outcome)
}

/// The record's state, run, GA, trial, poses and counts.
fn write_configuration(
    out: &mut dyn Write,
    file: &Path,
    analysis: &RecordAnalysis,
) -> std::io::Result<()> {
    let run = &analysis.run;
    writeln!(
        out,
        "record:       {} ({} bytes)",
        file.display(),
        analysis.bytes_read
    )?;
    writeln!(
        out,
        "state:        {}",
        match &analysis.completion {
            Completion::Finished => "finished".to_owned(),
            Completion::Truncated { offset } => format!(
                "recovered: the writer never finished it; read up to the cut at byte {offset}"
            ),
            Completion::Damaged { offset, what } =>
                format!("recovered: damaged at byte {offset} ({what}); read up to the damage"),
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
    writeln!(out, "poses:        {}", pose_grid(run.pose_grid_bits))?;
    writeln!(out, "generations:  {} recorded", analysis.generations.len())?;
    writeln!(out, "evaluations:  {}", analysis.evaluations.len())
}

/// A hardware record's loop lateness and failed attempts.
fn write_loop_and_failures(out: &mut dyn Write, analysis: &RecordAnalysis) -> std::io::Result<()> {
    if let Some(late) = &analysis.lateness {
        let ms = |ns: i64| ns as f64 / 1e6;
        writeln!(
            out,
            "loop:         {} steps on the robot's clock; lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            late.steps,
            ms(late.p50_ns),
            ms(late.p99_ns),
            ms(late.max_ns)
        )?;
    }
    if analysis.run.robot_kind() != proto::RobotKind::Sim {
        let failed = analysis.evaluations.iter().filter(|e| !e.ok).count();
        writeln!(
            out,
            "failures:     {} failed attempts retried or given up, {failed} evaluations failed",
            analysis.attempts.len()
        )?;
        let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
        for attempt in &analysis.attempts {
            *reasons.entry(reason_kind(&attempt.reason)).or_default() += 1;
        }
        for (reason, n) in reasons {
            writeln!(out, "  {n:>4} × {reason}")?;
        }
    }
    Ok(())
}

/// A failure's reason without its numbers, to count alike ones together.
fn reason_kind(reason: &str) -> String {
    let words: String = reason
        .chars()
        .map(|c| if c.is_ascii_digit() { '#' } else { c })
        .collect();
    words.split(':').next().unwrap_or(&words).trim().to_owned()
}

fn write_best(out: &mut dyn Write, best: &EvaluationMetrics) -> std::io::Result<()> {
    writeln!(
        out,
        "best:         evaluation {} (generation {}, genome {}): fitness {:.4} {}, cycle period {}, dynamic fraction {}",
        best.evaluation_id,
        best.generation,
        best.genome_id,
        best.fitness,
        best.fitness_unit,
        best.cycle_period.map_or("-".to_owned(), |c| c.to_string()),
        best.dynamic_fraction
            .map_or("-".to_owned(), |d| format!("{d:.3}"))
    )
}

/// What `/run`'s `pose_grid_bits` says of the record's poses.
fn pose_grid(bits: u32) -> String {
    match PoseGrid::from_bits(bits) {
        PoseGrid::Exact => "as the robot reported them".to_owned(),
        grid => format!(
            "on a grid of 2^-{bits} m ({:.3} µm), quaternion components 2^-{}",
            grid.translation_step_m().unwrap_or_default() * 1e6,
            bits + 2
        ),
    }
}
