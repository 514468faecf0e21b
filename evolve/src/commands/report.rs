//! What a run tells as it goes and at its end: for people (a bar on a
//! terminal, a line a generation otherwise, on stderr; the summary on
//! stdout) or, with `--progress json`, the library's progress events, one
//! JSON object a line on stdout.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{HumanBytes, ProgressBar, ProgressDrawTarget, ProgressStyle};
use nonaped_evolve::progress::{Event, RunReport, rate};
use nonaped_evolve::run_loop::Progress;
use nonaped_evolve::session::{Recorded, RunPlan};
use nonaped_evolve::signals;

use crate::cli::ProgressFormat;

/// A run's reporter, in the format asked for.
pub(super) struct Reporter {
    format: Format,
    record: PathBuf,
    started: Instant,
    evaluations_before: u64,
    /// The fitness's unit: m (simulation) or px (camera).
    unit: &'static str,
}

enum Format {
    Human(Box<HumanProgress>),
    Json,
}

impl Reporter {
    pub fn new(
        format: ProgressFormat,
        plan: &RunPlan,
        record: &Path,
        unit: &'static str,
    ) -> Reporter {
        let format = match format {
            ProgressFormat::Human => Format::Human(Box::new(HumanProgress::new(plan, unit))),
            ProgressFormat::Json => {
                emit(&Event::started(plan, record, unit));
                Format::Json
            }
        };
        Reporter {
            format,
            record: record.to_owned(),
            started: Instant::now(),
            evaluations_before: plan.state.evaluations(),
            unit,
        }
    }

    /// This invocation's evaluations per second, `evaluations` being the
    /// run's so far.
    fn rate(&self, evaluations: u64) -> f64 {
        rate(
            evaluations.saturating_sub(self.evaluations_before),
            self.started.elapsed().as_secs_f64(),
        )
    }

    pub fn progress(&mut self, progress: &Progress) {
        let evaluations = match progress {
            Progress::Evaluation { evaluations, .. } => *evaluations,
            Progress::Generation(g) => g.evaluations,
            Progress::Attempt { .. } | Progress::Model(_) => self.evaluations_before,
        };
        // One event, told either way.
        let rate = self.rate(evaluations);
        let event = Event::of(progress, rate);
        match &mut self.format {
            Format::Human(human) => human.show(&event, rate, self.started),
            Format::Json => emit(&event),
        }
    }

    /// Clears the bar, if there is one.
    pub fn clear(&self) {
        if let Format::Human(human) = &self.format {
            human.bar.finish_and_clear();
        }
    }

    pub fn finished(&self, recorded: &Recorded, threads: usize) {
        let report = RunReport::new(
            recorded,
            &self.record,
            self.evaluations_before,
            self.started.elapsed().as_secs_f64(),
            threads,
            self.unit,
        );
        match &self.format {
            Format::Human(_) => print_summary(&report),
            Format::Json => emit(&Event::Finished(report)),
        }
    }

    pub fn stopped(&self, signal: i32, resume_command: &str) {
        if let Format::Json = self.format {
            emit(&Event::Stopped {
                signal: signals::signal_name(signal).to_owned(),
                record: self.record.clone(),
                resume_command: resume_command.to_owned(),
            });
        }
    }
}

/// One event on stdout, flushed: a reader sees it at once.
fn emit(event: &Event) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{}", event.to_json_line());
    let _ = out.flush();
}

/// Progress on stderr: a bar on a terminal, a line a generation otherwise.
struct HumanProgress {
    bar: ProgressBar,
    interactive: bool,
    /// Evaluations the run has when it ends (about: a generation evaluates
    /// the slots its breeding replaced), for a hardware run's time left.
    evaluations_at_end: u64,
    evaluations_before: u64,
    failures: u64,
    unit: &'static str,
    /// The best so far, for the bar's message between generations.
    best: String,
    /// A model step's trial and stage last told.
    model_stage: Option<(u32, String)>,
    /// A model-assisted run: each generation is one trial of the budget,
    /// told as such.
    trial_per_generation: bool,
    /// A model-assisted run's best fitness so far (its generations'
    /// "best" is their one trial's).
    best_so_far: f64,
}

impl HumanProgress {
    fn new(plan: &RunPlan, unit: &'static str) -> HumanProgress {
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
        let generations_left = plan
            .settings
            .generations
            .saturating_sub(plan.state.next_generation());
        let per_generation =
            (2 * plan.settings.ga.pairs_per_generation as u64).min(plan.settings.slots() as u64);
        HumanProgress {
            bar,
            interactive,
            evaluations_at_end: plan.state.evaluations()
                + u64::from(generations_left) * per_generation,
            evaluations_before: plan.state.evaluations(),
            failures: 0,
            unit,
            best: String::new(),
            model_stage: None,
            trial_per_generation: plan.settings.model.is_some(),
            best_so_far: 0.0,
        }
    }

    /// Shows `event`; `rate` is the invocation's evaluations per second.
    fn show(&mut self, event: &Event, rate: f64, started: Instant) {
        match event {
            Event::Trial {
                generation,
                done,
                of,
                fitness,
                evaluations,
                max_lateness_ms,
            } => {
                // A hardware trial takes seconds: a line each, with its
                // lateness and the time left.
                if let Some(late) = max_lateness_ms {
                    let done_now = (*evaluations - self.evaluations_before) as f64;
                    let left = self.evaluations_at_end.saturating_sub(*evaluations) as f64;
                    let eta =
                        format_duration(started.elapsed().as_secs_f64() / done_now.max(1.0) * left);
                    let (trial, best) = if self.trial_per_generation {
                        self.best_so_far = self.best_so_far.max(*fitness);
                        (
                            format!("trial {}/{}", generation + 1, self.evaluations_at_end),
                            format!(" (best so far {:.1})", self.best_so_far),
                        )
                    } else {
                        (
                            format!("generation {} trial {done}/{of}", generation + 1),
                            String::new(),
                        )
                    };
                    self.bar.suspend(|| {
                        eprintln!(
                            "{trial}: fitness {fitness:.1}{best}, latest step {late:.2} ms late, {} failed attempts so far, about {eta} left",
                            self.failures,
                        )
                    });
                }
                self.bar.set_message(format!(
                    "trial {done}/{of} of generation {}, {}{rate:.1} evaluations/s",
                    generation + 1,
                    self.best,
                ));
            }
            Event::AttemptFailed {
                generation,
                slot,
                attempt,
                reason,
                retried,
            } => {
                self.failures += 1;
                let next = if *retried {
                    "trying again"
                } else {
                    "giving up"
                };
                self.bar.suspend(|| {
                    eprintln!(
                        "generation {} trial {}: attempt {attempt} failed ({reason}); {next}",
                        generation + 1,
                        slot + 1
                    )
                });
            }
            Event::Generation {
                generation,
                generations,
                evaluations,
                best_fitness,
                best_genome_id,
                evaluations_per_s,
            } => {
                self.bar.set_position(u64::from(generation + 1));
                if self.trial_per_generation {
                    // Its trial's line told it; the bar keeps the best so far.
                    self.best_so_far = self.best_so_far.max(*best_fitness);
                    self.best = format!("best so far {:.4} {}, ", self.best_so_far, self.unit);
                    if self.interactive {
                        self.bar.set_message(format!(
                            "{evaluations} trials, {}",
                            self.best.trim_end_matches(", ")
                        ));
                    }
                    return;
                }
                self.best = format!(
                    "best {best_fitness:.4} {} (genome {best_genome_id}), ",
                    self.unit
                );
                let message = format!(
                    "{evaluations} evaluations, best {best_fitness:.4} {} (genome {best_genome_id}), {evaluations_per_s:.1} evaluations/s",
                    self.unit,
                );
                if self.interactive {
                    self.bar.set_message(message);
                } else {
                    eprintln!("generation {}/{generations}: {message}", generation + 1);
                }
            }
            Event::ModelWork {
                step,
                stage,
                part,
                parts,
                done,
                of,
            } => {
                let what = if stage == "fitting" {
                    format!("fitting candidate model {}/{parts}", part + 1)
                } else {
                    "evolving in the models".to_owned()
                };
                let key = (*step, what.clone());
                if !self.interactive && self.model_stage.as_ref() != Some(&key) {
                    eprintln!("trial {}: {what}", step + 1);
                }
                self.model_stage = Some(key);
                self.bar
                    .set_message(format!("trial {}: {what}, {done}/{of}", step + 1));
            }
            Event::ModelStep {
                step,
                reason,
                seconds,
                best_fitness,
                ..
            } => {
                // The record's best before this trial (a resumed run's too).
                self.best_so_far = self.best_so_far.max(*best_fitness);
                let trials = self.bar.length().unwrap_or(0);
                self.bar.suspend(|| {
                    eprintln!("trial {}/{trials}: {reason} ({seconds:.1} s)", step + 1)
                });
            }
            Event::Started { .. } | Event::Stopped { .. } | Event::Finished(_) => {}
        }
    }
}

/// `1 h 05 min`, `4 min 10 s`, `12 s`.
fn format_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, s % 3600 / 60),
    }
}

/// The run's summary, on stdout.
fn print_summary(report: &RunReport) {
    println!("generations:   {}", report.generations);
    println!(
        "evaluations:   {} in {:.1} s ({:.1} evaluations/s, {} thread{})",
        report.evaluations,
        report.elapsed_s,
        report.evaluations_per_s,
        report.threads,
        if report.threads == 1 { "" } else { "s" }
    );
    println!(
        "best fitness:  {:.4} {} (genome {}, cycle period {})",
        report.best_fitness, report.fitness_unit, report.best_genome_id, report.cycle_period
    );
    println!(
        "best genome:   {}",
        serde_json::to_string(&report.best_genome).unwrap_or_default()
    );
    let syncs = if report.syncs > 0 {
        format!(
            "; synced to disk {} times, {:.2} s in all",
            report.syncs, report.sync_s
        )
    } else {
        String::new()
    };
    println!(
        "record:        {} ({}{syncs})",
        report.record.display(),
        HumanBytes(report.bytes)
    );
}

/// Progress of counted work (a replay's trials, a calibration's
/// simulations) on stderr: a bar with the time left on a terminal, else a
/// line at most every ten seconds and at the end.
pub struct WorkProgress {
    bar: ProgressBar,
    interactive: bool,
    what: &'static str,
    started: Instant,
    last_line: Instant,
}

impl WorkProgress {
    pub fn new(what: &'static str, total: u64) -> WorkProgress {
        let bar = ProgressBar::new(total);
        let interactive = std::io::stderr().is_terminal();
        if interactive {
            bar.set_style(
                ProgressStyle::with_template(&format!(
                    "{{spinner}} {what} {{pos}}/{{len}} [{{bar:30}}] {{msg}} ({{elapsed}}, {{eta}} left)"
                ))
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
        } else {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        WorkProgress {
            bar,
            interactive,
            what,
            started: Instant::now(),
            last_line: Instant::now(),
        }
    }

    /// The total, once known better.
    pub fn set_total(&mut self, total: u64) {
        self.bar.set_length(total);
    }

    /// `done` of the total are done; `message` says how it goes.
    pub fn set(&mut self, done: u64, message: &str) {
        self.bar.set_position(done);
        self.bar.set_message(message.to_owned());
        let total = self.bar.length().unwrap_or(done);
        if !self.interactive && (self.last_line.elapsed().as_secs() >= 10 || done == total) {
            self.last_line = Instant::now();
            let elapsed = self.started.elapsed().as_secs_f64();
            let left = if done > 0 {
                elapsed / done as f64 * (total - done.min(total)) as f64
            } else {
                f64::NAN
            };
            eprintln!(
                "{} {done}/{total} {message} ({elapsed:.0} s, {left:.0} s left)",
                self.what
            );
        }
    }

    pub fn clear(&self) {
        self.bar.finish_and_clear();
    }
}
