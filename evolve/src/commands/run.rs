//! `evolve --record run.mcap`: the paper's experiment in simulation, or the
//! rest of a recorded run (`--resume`).

use std::io::IsTerminal;
use std::time::Instant;

use indicatif::{HumanBytes, ProgressBar, ProgressDrawTarget, ProgressStyle};
use nonaped_capture::sim::SimRobot;
use nonaped_evolve::run::Progress;
use nonaped_evolve::session::{RecordOptions, RunPlan, record_run};
use nonaped_schemas::Completion;

use crate::cli::RunArgs;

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
    let plan = match &args.resume {
        Some(from) => {
            let plan = RunPlan::resume(from, args.settings.generations)?;
            let generation = plan.state.next_generation() + 1;
            match plan.resumed.as_ref().map(|(_, completion)| completion) {
                Some(Completion::Truncated) => eprintln!(
                    "warning: {} was not finished by its writer; resuming from its last checkpoint, generation {generation}",
                    from.display()
                ),
                Some(damaged @ Completion::Damaged { .. }) => eprintln!(
                    "warning: {} is {damaged}; resuming from its last checkpoint, generation {generation}",
                    from.display()
                ),
                _ => {}
            }
            plan
        }
        None => RunPlan::new(super::settings(&args.settings)?),
    };
    let mut robot = SimRobot::new(plan.settings.robot.clone())?;
    let options = RecordOptions {
        path: path.clone(),
        overwrite: args.force,
        threads,
        command: super::command_line(),
    };
    let generations = plan.settings.generations;
    let first_generation = plan.state.next_generation();
    let evaluations_before = plan.state.evaluations();

    let bar = ProgressBar::new(u64::from(generations));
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
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    let started = Instant::now();
    let rate = |evaluations: u64| {
        (evaluations - evaluations_before) as f64 / started.elapsed().as_secs_f64().max(1e-9)
    };
    let mut best = String::new();
    let mut on_progress = |progress: &Progress| match progress {
        Progress::Evaluation {
            generation,
            done,
            of,
            evaluations,
            ..
        } => bar.set_message(format!(
            "trial {done}/{of} of generation {}, {best}{:.1} evaluations/s",
            generation + 1,
            rate(*evaluations)
        )),
        Progress::Generation(progress) => {
            best = format!(
                "best {:.4} m (genome {}), ",
                progress.best_fitness, progress.best_genome_id
            );
            bar.set_position(u64::from(progress.generation + 1));
            let message = format!(
                "{} evaluations, best {:.4} m (genome {}), {:.1} evaluations/s",
                progress.evaluations,
                progress.best_fitness,
                progress.best_genome_id,
                rate(progress.evaluations)
            );
            if interactive {
                bar.set_message(message);
            } else {
                eprintln!(
                    "generation {}/{}: {message}",
                    progress.generation + 1,
                    progress.generations
                );
            }
        }
    };
    let result = record_run(plan, &mut robot, &options, &mut on_progress);
    bar.finish_and_clear();
    let recorded = result?;
    let summary = &recorded.summary;
    let elapsed = started.elapsed().as_secs_f64();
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
    println!("best genome:   {}", summary.best_genome.to_json_string());
    println!(
        "record:        {} ({})",
        path.display(),
        HumanBytes(recorded.stats.bytes)
    );
    Ok(())
}
