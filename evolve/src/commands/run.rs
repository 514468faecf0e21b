//! `evolve --record run.mcap`: the paper's experiment in simulation.

use std::io::IsTerminal;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use nonaped_capture::Robot;

use crate::cli::RunArgs;
use crate::ga::GaConfig;
use crate::run::{Progress, RunSettings, evolve, run_message, run_metadata};

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let Some(path) = args.record.clone() else {
        anyhow::bail!("missing --record PATH: the MCAP record to write (see evolve --help)");
    };
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    let settings = RunSettings {
        seed: args.seed,
        generations: args.generations,
        ga: GaConfig {
            population_size: args.population,
            pairs_per_generation: args.pairs,
            shielded: args.shielded,
            crossover_probability: args.crossover_probability,
            min_mutations: args.min_mutations,
            max_mutations: args.max_mutations,
        },
        threads,
    };
    settings.ga.validate()?;
    let (mut robot, params) = super::sim_robot(&args.robot)?;
    let run = run_message(&settings, robot.kind(), "evolve", params.to_toml_string());
    let mut recorder = super::create_record(
        &path,
        args.force,
        &run_metadata(&run, &super::command_line()),
    )?;
    recorder.write(nonaped_schemas::Topic::Run, 0, &run)?;

    let bar = ProgressBar::new(u64::from(settings.generations));
    let interactive = std::io::stderr().is_terminal();
    if interactive {
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} generation {pos}/{len} [{bar:30}] {msg} ({elapsed})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
    } else {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let started = Instant::now();
    let mut on_progress = |progress: &Progress| {
        let rate = progress.evaluations as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let message = format!(
            "{} evaluations, best {:.4} m (genome {}), {rate:.1} evaluations/s",
            progress.evaluations, progress.best_fitness, progress.best_genome_id
        );
        bar.set_position(u64::from(progress.generation + 1));
        if interactive {
            bar.set_message(message);
        } else {
            eprintln!(
                "generation {}/{}: {message}",
                progress.generation + 1,
                progress.generations
            );
        }
    };
    let result = evolve(&settings, &mut robot, &mut recorder, &mut on_progress);
    bar.finish_and_clear();
    let summary = match result {
        Ok(summary) => summary,
        Err(err) => {
            // Whatever was evaluated is on the record; finish it so it reads back.
            let finished = recorder.finish();
            return Err(anyhow::Error::new(err).context(match finished {
                Ok(_) => format!(
                    "the run stopped; {} holds every evaluation before the failure",
                    path.display()
                ),
                Err(_) => format!(
                    "the run stopped and {} could not be finished",
                    path.display()
                ),
            }));
        }
    };
    let (_, stats) = recorder
        .finish()
        .with_context(|| format!("cannot finish {}", path.display()))?;
    let elapsed = started.elapsed().as_secs_f64();
    let genome = serde_json::to_string(&summary.best_genome.to_json())?;
    println!("generations:   {}", summary.generations);
    println!(
        "evaluations:   {} in {elapsed:.1} s ({:.1} evaluations/s, {threads} threads)",
        summary.evaluations,
        summary.evaluations as f64 / elapsed.max(1e-9)
    );
    println!(
        "best fitness:  {:.4} m (genome {}, cycle period {})",
        summary.best_fitness,
        summary.best_genome_id,
        summary.best_genome.cycle_period()
    );
    println!("best genome:   {genome}");
    println!(
        "record:        {} ({})",
        path.display(),
        super::human_bytes(stats.bytes)
    );
    Ok(())
}
