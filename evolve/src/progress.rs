//! A run's progress as data: the events `evolve --progress json` writes,
//! one JSON object a line on stdout (as cargo's `--message-format json`
//! does), for scripts, dashboards and a study's pool, which learns its runs'
//! progress from them and never from the lines printed for people.
//!
//! Every object has `"event"`: `started`, `trial`, `attempt_failed`,
//! `generation`, then `finished` or `stopped`. Generations count from 0 as
//! on the record (`generation` 4 of `generations` 10 is the fifth). Fields
//! are only ever added (the README lists them); a reader ignores the ones it
//! does not know.

use std::path::{Path, PathBuf};

use nonaped_schemas::contract::GenomeJson;
use nonaped_schemas::proto;
use serde::{Deserialize, Serialize};

use crate::assisted::ModelProgress;
use crate::run_loop::{GenerationProgress, Progress};
use crate::session::{Recorded, RunPlan};

/// One event of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The run began (or resumed) writing `record`.
    Started {
        record: PathBuf,
        seed: u64,
        /// The generations the run is to have.
        generations: u32,
        /// The first generation this invocation evaluates.
        next_generation: u32,
        population_size: usize,
        /// Evaluations on the record already (a resumed run's).
        evaluations: u64,
        fitness_unit: String,
    },
    /// A trial was recorded: the `done`-th of the `of` its generation runs.
    Trial {
        generation: u32,
        done: usize,
        of: usize,
        fitness: f64,
        /// Evaluations of the run so far.
        evaluations: u64,
        /// Hardware: how late the trial's latest step was, ms.
        max_lateness_ms: Option<f64>,
    },
    /// A hardware trial gave no fitness (`retried`: it runs again).
    AttemptFailed {
        generation: u32,
        slot: usize,
        attempt: u32,
        reason: String,
        retried: bool,
    },
    /// A generation was ranked, recorded and checkpointed.
    Generation {
        generation: u32,
        generations: u32,
        evaluations: u64,
        best_fitness: f64,
        best_genome_id: u64,
        /// This invocation's evaluations per second of wall-clock time.
        evaluations_per_s: f64,
    },
    /// A model-assisted run's model step is at work: `stage` `fitting`
    /// (candidate `part` of `parts`: `done` of `of` parameter sets tried)
    /// or `evolving` (`done` of `of` generations of the GA in the models).
    ModelWork {
        step: u32,
        stage: String,
        part: usize,
        parts: usize,
        done: usize,
        of: usize,
    },
    /// A model-assisted run chose the genome of trial `step` (from 0):
    /// `choice` `initial`, `explore` or `exploit`; what the models predict
    /// for it (metres) and why (the `/model` message's).
    ModelStep {
        step: u32,
        choice: String,
        fitted_trials: u32,
        kappa: f64,
        predicted_mean_m: f64,
        predicted_spread_m: f64,
        best_fitness: f64,
        seconds: f64,
        reason: String,
    },
    /// Stopped by a signal; the record is finished and resumable.
    Stopped {
        signal: String,
        record: PathBuf,
        resume_command: String,
    },
    /// Every generation ran; the record is finished.
    Finished(RunReport),
}

impl Event {
    /// The `started` event of `plan`, written to `record`.
    pub fn started(plan: &RunPlan, record: &Path, fitness_unit: &str) -> Event {
        Event::Started {
            record: record.to_owned(),
            seed: plan.settings.seed,
            generations: plan.settings.generations,
            next_generation: plan.state.next_generation(),
            population_size: plan.settings.ga.population_size,
            evaluations: plan.state.evaluations(),
            fitness_unit: fitness_unit.to_owned(),
        }
    }

    /// The event of the run loop's `progress`, `evaluations_per_s` being
    /// the invocation's rate so far.
    pub fn of(progress: &Progress, evaluations_per_s: f64) -> Event {
        match progress {
            Progress::Evaluation {
                generation,
                done,
                of,
                fitness,
                evaluations,
                max_lateness_ns,
            } => Event::Trial {
                generation: *generation,
                done: *done,
                of: *of,
                fitness: *fitness,
                evaluations: *evaluations,
                max_lateness_ms: max_lateness_ns.map(|ns| ns as f64 / 1e6),
            },
            Progress::Attempt {
                generation,
                slot,
                attempt,
                reason,
                retried,
            } => Event::AttemptFailed {
                generation: *generation,
                slot: *slot,
                attempt: *attempt,
                reason: reason.clone(),
                retried: *retried,
            },
            Progress::Model(ModelProgress::Fitting {
                step,
                candidate,
                candidates,
                evaluations,
                budget,
            }) => Event::ModelWork {
                step: *step,
                stage: "fitting".to_owned(),
                part: *candidate,
                parts: *candidates,
                done: *evaluations,
                of: *budget,
            },
            Progress::Model(ModelProgress::Evolving {
                step,
                generation,
                generations,
            }) => Event::ModelWork {
                step: *step,
                stage: "evolving".to_owned(),
                part: 0,
                parts: 1,
                done: *generation as usize,
                of: *generations as usize,
            },
            Progress::Model(ModelProgress::Chosen(message)) => Event::ModelStep {
                step: message.step,
                choice: match message.choice() {
                    proto::ModelChoice::Initial => "initial",
                    proto::ModelChoice::Explore => "explore",
                    proto::ModelChoice::Exploit => "exploit",
                    proto::ModelChoice::Unspecified => "unspecified",
                }
                .to_owned(),
                fitted_trials: message.fitted_trials,
                kappa: message.kappa,
                predicted_mean_m: message.predicted_mean_m,
                predicted_spread_m: message.predicted_spread_m,
                best_fitness: message.best_fitness,
                seconds: message.seconds,
                reason: message.reason.clone(),
            },
            Progress::Generation(GenerationProgress {
                generation,
                generations,
                evaluations,
                best_fitness,
                best_genome_id,
            }) => Event::Generation {
                generation: *generation,
                generations: *generations,
                evaluations: *evaluations,
                best_fitness: *best_fitness,
                best_genome_id: *best_genome_id,
                evaluations_per_s,
            },
        }
    }

    /// The event as one line of JSON.
    pub fn to_json_line(&self) -> String {
        // Plain data (no maps with other than string keys): cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// A finished run's numbers: the summary `evolve` prints and the
/// `finished` event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub record: PathBuf,
    pub generations: u32,
    pub evaluations: u64,
    /// This invocation's wall-clock seconds.
    pub elapsed_s: f64,
    /// Its evaluations (not the record's earlier ones) per second.
    pub evaluations_per_s: f64,
    pub threads: usize,
    pub best_fitness: f64,
    pub fitness_unit: String,
    pub best_genome_id: u64,
    pub cycle_period: u32,
    /// The best genome as `evolve best` and `replay --genome` take it.
    pub best_genome: GenomeJson,
    /// The finished record's size.
    pub bytes: u64,
    /// Times the record was synced to disk, and the seconds that took.
    pub syncs: u64,
    pub sync_s: f64,
}

impl RunReport {
    /// The report of `recorded`, a run to `record` that evaluated
    /// `evaluations_before` fewer than it ends with in `elapsed_s` seconds.
    pub fn new(
        recorded: &Recorded,
        record: &Path,
        evaluations_before: u64,
        elapsed_s: f64,
        threads: usize,
        fitness_unit: &str,
    ) -> RunReport {
        let summary = &recorded.summary;
        RunReport {
            record: record.to_owned(),
            generations: summary.generations,
            evaluations: summary.evaluations,
            elapsed_s,
            evaluations_per_s: rate(
                summary.evaluations.saturating_sub(evaluations_before),
                elapsed_s,
            ),
            threads,
            best_fitness: summary.best_fitness,
            fitness_unit: fitness_unit.to_owned(),
            best_genome_id: summary.best_genome_id,
            cycle_period: summary.best_genome.cycle_period(),
            best_genome: summary.best_genome.to_json(),
            bytes: recorded.stats.bytes,
            syncs: recorded.stats.syncs,
            sync_s: recorded.stats.sync_ns as f64 / 1e9,
        }
    }
}

/// `count` per second of `seconds` (0 for no time).
pub fn rate(count: u64, seconds: f64) -> f64 {
    if seconds > 0.0 {
        count as f64 / seconds
    } else {
        0.0
    }
}

/// Where a run stands, from the last of its events.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunProgress {
    /// Generations done (ranked and recorded).
    pub generations_done: u32,
    /// Evaluations on the record.
    pub evaluations: u64,
    /// The best fitness of the generations done.
    pub best_fitness: Option<f64>,
    /// Whether the run has finished.
    pub finished: bool,
}

impl RunProgress {
    /// Folds one event in.
    pub fn take(&mut self, event: &Event) {
        match event {
            Event::Started {
                next_generation,
                evaluations,
                ..
            } => {
                self.generations_done = *next_generation;
                self.evaluations = *evaluations;
            }
            Event::Trial { evaluations, .. } => self.evaluations = *evaluations,
            Event::Generation {
                generation,
                evaluations,
                best_fitness,
                ..
            } => {
                self.generations_done = generation + 1;
                self.evaluations = *evaluations;
                // A model-assisted run's generation is one trial: the best
                // so far is the best of them.
                self.best_fitness = Some(
                    self.best_fitness
                        .map_or(*best_fitness, |b| b.max(*best_fitness)),
                );
            }
            Event::Finished(report) => {
                self.generations_done = report.generations;
                self.evaluations = report.evaluations;
                self.best_fitness = Some(report.best_fitness);
                self.finished = true;
            }
            Event::AttemptFailed { .. }
            | Event::Stopped { .. }
            | Event::ModelWork { .. }
            | Event::ModelStep { .. } => {}
        }
    }

    /// The progress the events in `text` (JSON lines; lines that are not an
    /// event, such as a line cut by a kill, are skipped) come to.
    pub fn of_lines(text: &str) -> RunProgress {
        let mut progress = RunProgress::default();
        for line in text.lines() {
            if let Ok(event) = serde_json::from_str::<Event>(line) {
                progress.take(&event);
            }
        }
        progress
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_loop::RunSummary;

    #[test]
    fn a_report_counts_this_invocation_s_evaluations_only() {
        let genome = nonaped_schemas::contract::Genome::from_rows(&[1; 24], &[20; 24], &[30; 24])
            .expect("genome");
        let recorded = Recorded {
            summary: RunSummary {
                best_genome: genome,
                best_genome_id: 17,
                best_fitness: 0.25,
                evaluations: 300,
                generations: 10,
            },
            stats: nonaped_schemas::RecorderStats {
                messages: Default::default(),
                bytes: 4096,
                syncs: 4,
                sync_ns: 1_500_000_000,
            },
        };
        // 300 on the record, 100 of them before this invocation, in 40 s.
        let report = RunReport::new(&recorded, Path::new("r.mcap"), 100, 40.0, 2, "m");
        assert_eq!(report.evaluations_per_s, 5.0);
        assert_eq!(report.cycle_period, 50);
        assert_eq!(report.sync_s, 1.5);
        assert_eq!(report.best_genome.switch_b, vec![30; 24]);
        let value: serde_json::Value =
            serde_json::from_str(&Event::Finished(report).to_json_line()).expect("json");
        assert_eq!(value["event"], "finished");
        assert_eq!(value["best_genome_id"], 17);
        assert_eq!(value["record"], "r.mcap");
        assert_eq!(rate(5, 0.0), 0.0);
    }

    #[test]
    fn events_are_tagged_objects_and_a_cut_line_is_skipped() {
        let trial = Event::Trial {
            generation: 2,
            done: 3,
            of: 4,
            fitness: 0.5,
            evaluations: 63,
            max_lateness_ms: None,
        };
        let value: serde_json::Value = serde_json::from_str(&trial.to_json_line()).expect("json");
        assert_eq!(value["event"], "trial");
        assert_eq!(value["evaluations"], 63);
        assert!(value["max_lateness_ms"].is_null());
        let lines = format!(
            "{}\n{}\n{{\"event\":\"generation\",\"generation\":2,\"gener",
            r#"{"event":"started","record":"r.mcap","seed":1,"generations":5,"next_generation":2,"population_size":30,"evaluations":60,"fitness_unit":"m"}"#,
            trial.to_json_line()
        );
        let progress = RunProgress::of_lines(&lines);
        assert_eq!(
            progress,
            RunProgress {
                generations_done: 2,
                evaluations: 63,
                best_fitness: None,
                finished: false
            }
        );
    }
}
