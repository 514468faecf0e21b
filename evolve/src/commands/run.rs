//! `evolve --record run.mcap`: the paper's experiment in simulation.

use std::io::IsTerminal;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use nonaped_capture::Robot;

use nonaped_capture::{RobotParams, SimRobot};
use nonaped_schemas::recording::ReadOptions;
use nonaped_schemas::{Recording, proto};

use crate::cli::RunArgs;
use crate::ga::GaConfig;
use crate::run::{Progress, RunSettings, RunState, evolve_from, run_message, run_metadata};

/// Default number of generations (section 3: the simulated runs).
const DEFAULT_GENERATIONS: u32 = 30;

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
    let (settings, state, robot, params, mode) = match &args.resume {
        Some(from) => resume_from(from, &path, args.generations, threads)?,
        None => {
            let settings = new_settings(&args, threads);
            settings.ga.validate()?;
            let (robot, params) = super::sim_robot(&args.robot)?;
            let state = RunState::new(&settings);
            (settings, state, robot, params, "evolve")
        }
    };
    let mut robot = robot;
    let run = run_message(&settings, robot.kind(), mode, params.to_toml_string());
    let mut metadata = run_metadata(&run, &super::command_line());
    if let Some(from) = &args.resume {
        metadata.insert("resumed_from".to_owned(), from.display().to_string());
        metadata.insert(
            "resumed_at_generation".to_owned(),
            state.next_generation().to_string(),
        );
    }
    let mut recorder = super::create_record(&path, args.force, &metadata)?;
    recorder.write(nonaped_schemas::Topic::Run, 0, &run)?;
    let first_generation = state.next_generation();
    evolve_and_report(
        &settings,
        state,
        &mut robot,
        recorder,
        &path,
        threads,
        first_generation,
    )
}

fn new_settings(args: &RunArgs, threads: usize) -> RunSettings {
    RunSettings {
        seed: args.seed,
        generations: args.generations.unwrap_or(DEFAULT_GENERATIONS),
        ga: GaConfig {
            population_size: args.population,
            pairs_per_generation: args.pairs,
            shielded: args.shielded,
            crossover_probability: args.crossover_probability,
            min_mutations: args.min_mutations,
            max_mutations: args.max_mutations,
        },
        threads,
    }
}

type Resumed = (RunSettings, RunState, SimRobot, RobotParams, &'static str);

/// Settings, state and robot of the run recorded in `from`, at its last checkpoint.
fn resume_from(
    from: &std::path::Path,
    to: &std::path::Path,
    generations: Option<u32>,
    threads: usize,
) -> anyhow::Result<Resumed> {
    if from == to {
        anyhow::bail!(
            "--resume and --record name the same file; write the rest of the run to a new record"
        );
    }
    let recording = Recording::read(from, ReadOptions::default())?;
    if recording.run.robot_kind() != proto::RobotKind::Sim {
        anyhow::bail!(
            "{} is not a simulated run; only simulated runs can be resumed here",
            from.display()
        );
    }
    let Some(checkpoint) = recording.checkpoints.last() else {
        anyhow::bail!(
            "{} holds no checkpoint: the run stopped before its first generation ended; start it again with --seed {}",
            from.display(),
            recording.run.seed
        );
    };
    let mut settings = RunSettings::from_run(&recording.run, threads)?;
    if let Some(generations) = generations {
        settings.generations = generations;
    }
    if checkpoint.next_generation >= settings.generations {
        anyhow::bail!(
            "{} already ran all {} generations; pass --generations N (more than {}) to go on",
            from.display(),
            settings.generations,
            checkpoint.next_generation
        );
    }
    let params = RobotParams::from_toml_str(&recording.run.robot_parameters_toml)
        .with_context(|| format!("{}: the recorded robot parameters", from.display()))?;
    let robot = SimRobot::new(params.clone())?;
    let state = RunState::from_checkpoint(checkpoint)?;
    if !recording.completion.is_finished() {
        eprintln!(
            "warning: {} was not finished by its writer; resuming from its last checkpoint, generation {}",
            from.display(),
            checkpoint.next_generation + 1
        );
    }
    Ok((settings, state, robot, params, "resume"))
}

fn evolve_and_report(
    settings: &RunSettings,
    state: RunState,
    robot: &mut SimRobot,
    mut recorder: nonaped_schemas::Recorder<std::io::BufWriter<std::fs::File>>,
    path: &std::path::Path,
    threads: usize,
    first_generation: u32,
) -> anyhow::Result<()> {
    let bar = ProgressBar::new(u64::from(settings.generations));
    bar.set_position(u64::from(first_generation));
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
    let evaluations_before = state.evaluations();
    let mut on_progress = |progress: &Progress| {
        let rate = (progress.evaluations - evaluations_before) as f64
            / started.elapsed().as_secs_f64().max(1e-9);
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
    let result = evolve_from(state, settings, robot, &mut recorder, &mut on_progress);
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
    let here = summary.evaluations - evaluations_before;
    println!(
        "evaluations:   {} in {elapsed:.1} s ({:.1} evaluations/s, {threads} threads)",
        summary.evaluations,
        here as f64 / elapsed.max(1e-9)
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
