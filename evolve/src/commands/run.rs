//! `evolve --record run.mcap`: the paper's experiment in simulation, or the
//! rest of a recorded run (`--resume`).

use std::io::IsTerminal;
use std::path::Path;
use std::time::Instant;

use indicatif::{HumanBytes, ProgressBar, ProgressDrawTarget, ProgressStyle};
use nonaped_capture::sim::SimRobot;
use nonaped_evolve::run::{GenerationProgress, Progress};
use nonaped_evolve::session::{RecordOptions, Recorded, RunPlan, record_run};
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
        Some(from) => resume(from, args.settings.generations)?,
        None => RunPlan::new(super::settings(&args.settings)?),
    };
    let mut robot = SimRobot::new(plan.settings.robot.clone())?;
    let options = RecordOptions {
        path: path.clone(),
        overwrite: args.force,
        threads,
        command: super::command_line(),
    };
    let mut display = Display::new(&plan);
    let result = record_run(plan, &mut robot, &options, &mut |p| display.show(p));
    display.bar.finish_and_clear();
    print_summary(&result?, &display, &path, threads);
    Ok(())
}

/// The plan that goes on with the run recorded in `from`, with a warning
/// when that record was not read whole.
fn resume(from: &Path, generations: Option<u32>) -> anyhow::Result<RunPlan> {
    let plan = RunPlan::resume(from, generations)?;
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
    Ok(plan)
}

/// Progress on stderr: a bar on a terminal, a line a generation otherwise.
struct Display {
    bar: ProgressBar,
    interactive: bool,
    started: Instant,
    evaluations_before: u64,
    /// The best so far, for the bar's message between generations.
    best: String,
}

impl Display {
    fn new(plan: &RunPlan) -> Display {
        let bar = ProgressBar::new(u64::from(plan.settings.generations));
        bar.set_position(u64::from(plan.state.next_generation()));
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
        Display {
            bar,
            interactive,
            started: Instant::now(),
            evaluations_before: plan.state.evaluations(),
            best: String::new(),
        }
    }

    /// Evaluations per second of this session.
    fn rate(&self, evaluations: u64) -> f64 {
        (evaluations - self.evaluations_before) as f64
            / self.started.elapsed().as_secs_f64().max(1e-9)
    }

    fn show(&mut self, progress: &Progress) {
        match progress {
            Progress::Evaluation {
                generation,
                done,
                of,
                evaluations,
                ..
            } => self.bar.set_message(format!(
                "trial {done}/{of} of generation {}, {}{:.1} evaluations/s",
                generation + 1,
                self.best,
                self.rate(*evaluations)
            )),
            Progress::Generation(progress) => self.generation(progress),
        }
    }

    fn generation(&mut self, progress: &GenerationProgress) {
        self.best = format!(
            "best {:.4} m (genome {}), ",
            progress.best_fitness, progress.best_genome_id
        );
        self.bar.set_position(u64::from(progress.generation + 1));
        let message = format!(
            "{} evaluations, best {:.4} m (genome {}), {:.1} evaluations/s",
            progress.evaluations,
            progress.best_fitness,
            progress.best_genome_id,
            self.rate(progress.evaluations)
        );
        if self.interactive {
            self.bar.set_message(message);
        } else {
            eprintln!(
                "generation {}/{}: {message}",
                progress.generation + 1,
                progress.generations
            );
        }
    }
}

/// The run's summary, on stdout.
fn print_summary(recorded: &Recorded, display: &Display, path: &Path, threads: usize) {
    let summary = &recorded.summary;
    let elapsed = display.started.elapsed().as_secs_f64();
    println!("generations:   {}", summary.generations);
    println!(
        "evaluations:   {} in {elapsed:.1} s ({:.1} evaluations/s, {threads} threads)",
        summary.evaluations,
        display.rate(summary.evaluations)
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
}
