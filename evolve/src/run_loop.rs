//! The run loop, a generation at a time: evaluate every genome not yet
//! evaluated (recording each trial as soon as it and every earlier slot are
//! done), rank and record the generation, breed, checkpoint.

use std::io::{Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nonaped_capture::robot::{Robot, RobotError};
use nonaped_schemas::contract::{Genome, TRIAL_NS, Topic, TrialResult, ValveSchedule};
use nonaped_schemas::{AttemptEntry, EvaluationEntry, ReadError, RecordError, Recorder, proto};

use crate::assisted::{self, ModelProgress, StepInput};
use crate::ga::{self, Slot, SlotEvaluation};
use crate::settings::{RunSettings, SettingsError};
use crate::state::{CheckpointError, RunState, finite};
use crate::trials;

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Params(#[from] nonaped_schemas::params::ParamsError),
    #[error("cannot start {threads} evaluation threads")]
    Threads {
        threads: usize,
        source: rayon::ThreadPoolBuildError,
    },
    #[error("the checkpoint holds {found} genomes, the run has a population of {expected}")]
    Population { found: usize, expected: usize },
    #[error("{0}")]
    Resume(String),
    #[error(
        "generation {} trial {} (on the record: generation {generation}, slot {slot}) failed {attempts} times, the last: {reason}",
        generation + 1,
        slot + 1
    )]
    GaveUp {
        generation: u32,
        slot: usize,
        attempts: u32,
        reason: String,
    },
    #[error("the robot cannot go on: {0}")]
    Robot(String),
    #[error(
        "{} already ran all {generations} generations; pass --generations N (more than {done}) to go on",
        path.display()
    )]
    AlreadyRan {
        path: std::path::PathBuf,
        generations: u32,
        /// Generations the record holds.
        done: u32,
    },
    #[error("stopped on request after {evaluations} evaluations")]
    Interrupted { evaluations: u64 },
    #[error("the run stopped; {path} holds every evaluation before the failure")]
    Stopped {
        path: std::path::PathBuf,
        source: Box<RunError>,
    },
    #[error("the run stopped and {path} could not be finished ({finish})")]
    Unfinished {
        path: std::path::PathBuf,
        finish: RecordError,
        source: Box<RunError>,
    },
}

/// How a run is going, reported as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// A trial was recorded: the `done`-th of the `of` the generation evaluates.
    Evaluation {
        generation: u32,
        done: usize,
        of: usize,
        fitness: f64,
        /// Evaluations of the run so far.
        evaluations: u64,
        /// Hardware: the latest step of the trial, ns after its deadline.
        max_lateness_ns: Option<i64>,
    },
    /// A generation was ranked, recorded and checkpointed.
    Generation(GenerationProgress),
    /// A hardware trial gave no fitness.
    Attempt {
        generation: u32,
        slot: usize,
        attempt: u32,
        reason: String,
        retried: bool,
    },
    /// A model-assisted run's model step.
    Model(ModelProgress),
}

/// Failed attempts at one trial a hardware run makes before it stops.
pub const DEFAULT_RETRIES: u32 = 3;

/// Asks a run to stop once the trials in flight are done and recorded (the
/// first Ctrl-C). Clones share the request.
#[derive(Debug, Clone, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    pub(crate) fn flag(&self) -> &AtomicBool {
        &self.0
    }
}

/// How a run's trials are run, none of which changes its results.
#[derive(Debug, Clone)]
pub struct RunControl {
    /// Threads evaluating trials, where the robot can be cloned.
    pub threads: usize,
    /// Failed attempts at a trial of a robot that exists once (hardware)
    /// tried again before the run stops.
    pub retries: u32,
    /// Stops the run between trials.
    pub stop: Stop,
    /// The run's record, which a model-assisted run's model steps read its
    /// trials from (the session sets it).
    pub record: Option<PathBuf>,
}

impl RunControl {
    pub fn new(threads: usize) -> RunControl {
        RunControl {
            threads,
            retries: DEFAULT_RETRIES,
            stop: Stop::default(),
            record: None,
        }
    }
}

/// Where a run stands after a generation.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerationProgress {
    pub generation: u32,
    pub generations: u32,
    pub evaluations: u64,
    pub best_fitness: f64,
    pub best_genome_id: u64,
}

/// The end of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    pub best_genome: Genome,
    pub best_genome_id: u64,
    pub best_fitness: f64,
    pub evaluations: u64,
    pub generations: u32,
}

/// Evolves gaits on `robot` from the start, recording everything on
/// `recorder` (after its `/run`), trials on `threads` threads.
pub fn evolve<W: Write + Seek>(
    settings: &RunSettings,
    robot: &mut dyn Robot,
    recorder: &mut Recorder<W>,
    threads: usize,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, RunError> {
    evolve_from(
        RunState::new(settings),
        settings,
        robot,
        recorder,
        &RunControl::new(threads),
        on_progress,
    )
}

/// Goes on with a run from `state` (its start, a checkpoint, or a
/// checkpoint and the evaluations recorded after it) up to
/// `settings.generations`, recording everything on `recorder` (the robot's
/// description first, unless the record has it), trials run as `control`
/// says. A [`Stop`] request ends it with [`RunError::Interrupted`] once the
/// trials in flight are recorded.
pub fn evolve_from<W: Write + Seek>(
    state: RunState,
    settings: &RunSettings,
    robot: &mut dyn Robot,
    recorder: &mut Recorder<W>,
    control: &RunControl,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, RunError> {
    let RunControl {
        threads,
        retries,
        ref stop,
        ref record,
    } = *control;
    settings.validate()?;
    if state.slots.len() != settings.slots() {
        return Err(RunError::Population {
            found: state.slots.len(),
            expected: settings.slots(),
        });
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|source| RunError::Threads { threads, source })?;
    if !recorder.has_robot() {
        recorder.write_robot(state.counters.clock_ns, &robot.description())?;
    }
    // On disk before the first trial: the record reads back from the start.
    recorder.flush()?;
    let mut run = RunLoop {
        settings,
        state,
        recorder,
        on_progress,
        retries,
        stop,
        record: record.as_deref(),
        threads,
    };
    run.first_model_step()?;
    let mut last = None;
    for generation in run.state.next_generation..settings.generations {
        run.stopped()?;
        let evaluated = run.evaluate(generation, robot, &pool)?;
        let (progress, best) = run.rank(generation, evaluated)?;
        run.breed_and_checkpoint(generation)?;
        (run.on_progress)(&Progress::Generation(progress.clone()));
        last = Some((progress, best));
    }
    if settings.model.is_some() {
        return run.assisted_summary();
    }
    let (best_genome_id, best_fitness, best_genome) = match last {
        Some((progress, best)) => (progress.best_genome_id, progress.best_fitness, best),
        // Nothing left to run (a record resumed only to be finished).
        None => {
            let order = ga::ranking(&run.state.slots);
            let best = &run.state.slots[order[0]];
            let (id, fitness) = best
                .evaluation
                .map_or((0, 0.0), |e| (e.genome_id, finite(e.fitness)));
            (id, fitness, best.genome.clone())
        }
    };
    Ok(RunSummary {
        best_genome,
        best_genome_id,
        best_fitness,
        evaluations: run.state.counters.evaluations,
        generations: settings.generations,
    })
}

/// A run between its generations.
struct RunLoop<'a, W: Write + Seek> {
    settings: &'a RunSettings,
    state: RunState,
    recorder: &'a mut Recorder<W>,
    on_progress: &'a mut dyn FnMut(&Progress),
    retries: u32,
    stop: &'a Stop,
    /// The record's path, for a model-assisted run's model steps.
    record: Option<&'a Path>,
    threads: usize,
}

impl<W: Write + Seek> RunLoop<'_, W> {
    /// [`RunError::Interrupted`] once a stop was requested.
    fn stopped(&self) -> Result<(), RunError> {
        if self.stop.requested() {
            return Err(RunError::Interrupted {
                evaluations: self.state.counters.evaluations,
            });
        }
        Ok(())
    }

    /// Evaluates every slot not yet evaluated and records each trial;
    /// returns how many the generation evaluated, those taken from the
    /// record it resumes included.
    fn evaluate(
        &mut self,
        generation: u32,
        robot: &mut dyn Robot,
        pool: &rayon::ThreadPool,
    ) -> Result<usize, RunError> {
        let pending: Vec<usize> = (0..self.state.slots.len())
            .filter(|&i| self.state.slots[i].evaluation.is_none())
            .collect();
        let schedules: Vec<ValveSchedule> = pending
            .iter()
            .map(|&i| self.state.slots[i].genome.expand())
            .collect();
        let kind = robot.fitness_kind();
        // Evaluations of this generation already on the record resumed.
        let reused = std::mem::take(&mut self.state.reused);
        let of = reused + pending.len();
        let stop = self.stop;
        // The loop's state is shared by the two callbacks, one at a time.
        let this = std::cell::RefCell::new(self);
        let mut failed = |n: usize, attempt: u32, err: &RobotError, retried: bool| {
            this.borrow_mut()
                .record_attempt(generation, pending[n], attempt, err, kind, retried)
        };
        let limit = this.borrow().retries;
        let retries = trials::Retries {
            limit,
            failed: &mut failed,
        };
        trials::run_in_order(
            robot,
            &schedules,
            pool,
            retries,
            stop.flag(),
            |n, result| {
                let mut run = this.borrow_mut();
                let result: TrialResult = match result {
                    Ok(trial) => Ok(trial),
                    Err(RobotError::Stopped(why)) => return Err(RunError::Robot(why)),
                    Err(err) if err.retryable() => {
                        return Err(RunError::GaveUp {
                            generation,
                            slot: pending[n],
                            attempts: limit + 1,
                            reason: err.to_string(),
                        });
                    }
                    Err(err) => Err(err.into_failure(kind)),
                };
                let max_lateness_ns = result.as_ref().ok().and_then(|t| {
                    t.samples
                        .iter()
                        .filter_map(|s| s.timing.map(|t| t.lateness_ns))
                        .max()
                });
                let fitness = run.record(generation, pending[n], &schedules[n], &result)?;
                let evaluations = run.state.counters.evaluations;
                (run.on_progress)(&Progress::Evaluation {
                    generation,
                    done: reused + n + 1,
                    of,
                    fitness,
                    evaluations,
                    max_lateness_ns,
                });
                Ok::<(), RunError>(())
            },
        )?;
        let this = this.into_inner();
        if this.state.slots.iter().any(|s| s.evaluation.is_none()) {
            // Stopped between trials: the record holds those done.
            this.stopped()?;
        }
        Ok(of)
    }

    /// Records a failed attempt at slot `slot_index`'s trial: its camera
    /// images and `/attempt`, under the ids the evaluation will have.
    fn record_attempt(
        &mut self,
        generation: u32,
        slot_index: usize,
        attempt: u32,
        err: &RobotError,
        kind: proto::FitnessKind,
        retried: bool,
    ) -> Result<(), RunError> {
        let counters = &self.state.counters;
        let slot = &self.state.slots[slot_index];
        let genome = genome_message(slot, counters.next_genome_id, generation, slot_index as u32);
        let failure = err.clone().into_failure(kind);
        let log_time_ns = failure.evidence.as_ref().map_or(counters.clock_ns, |e| {
            e.finish_unix_ns.max(counters.clock_ns)
        });
        self.recorder.write_attempt(&AttemptEntry {
            log_time_ns,
            evaluation_id: counters.next_evaluation_id,
            genome: &genome,
            attempt,
            failure: &failure,
            retried,
        })?;
        self.state.counters.clock_ns = log_time_ns;
        self.state.failed_attempts = attempt;
        (self.on_progress)(&Progress::Attempt {
            generation,
            slot: slot_index,
            attempt,
            reason: failure.error,
            retried,
        });
        Ok(())
    }

    /// Records slot `slot`'s trial as the next evaluation; returns its fitness.
    fn record(
        &mut self,
        generation: u32,
        slot_index: usize,
        schedule: &ValveSchedule,
        result: &TrialResult,
    ) -> Result<f64, RunError> {
        let counters = &mut self.state.counters;
        let genome_id = counters.next_genome_id;
        let evaluation_id = counters.next_evaluation_id;
        counters.next_genome_id += 1;
        counters.next_evaluation_id += 1;
        let slot = &mut self.state.slots[slot_index];
        let genome = genome_message(slot, genome_id, generation, slot_index as u32);
        // A hardware trial is logged at its wall-clock times; a simulated
        // one at trial time laid end to end.
        let evidence = match result {
            Ok(trial) => trial.evidence.as_deref(),
            Err(failure) => failure.evidence.as_deref(),
        };
        let start_ns = evidence.map_or(counters.clock_ns, |e| {
            e.begin_unix_ns.max(counters.clock_ns)
        });
        let evaluation = self.recorder.write_evaluation(&EvaluationEntry {
            start_ns,
            evaluation_id,
            genome: &genome,
            schedule,
            result,
            attempt: self.state.failed_attempts + 1,
        })?;
        self.state.failed_attempts = 0;
        counters.clock_ns = match evidence {
            Some(e) => e.finish_unix_ns.max(start_ns),
            None => start_ns + TRIAL_NS,
        };
        counters.evaluations += 1;
        // A failed trial ranks below every completed one.
        let fitness = if evaluation.status() == proto::EvaluationStatus::Ok {
            evaluation.fitness
        } else {
            f64::NEG_INFINITY
        };
        slot.evaluation = Some(SlotEvaluation {
            genome_id,
            evaluation_id,
            fitness,
        });
        Ok(evaluation.fitness)
    }

    /// Ranks the population and records the generation; returns where the
    /// run stands and the best genome.
    fn rank(
        &mut self,
        generation: u32,
        evaluated: usize,
    ) -> Result<(GenerationProgress, Genome), RunError> {
        let slots = &self.state.slots;
        let order = ga::ranking(slots);
        let best = &slots[order[0]];
        let best_evaluation = best.evaluation.unwrap_or(SlotEvaluation {
            genome_id: 0,
            evaluation_id: 0,
            fitness: f64::NEG_INFINITY,
        });
        let fitness: Vec<f64> = slots.iter().map(|s| finite(s.fitness())).collect();
        let summary = proto::Generation {
            index: generation,
            best_fitness: finite(best_evaluation.fitness),
            mean_fitness: fitness.iter().sum::<f64>() / fitness.len() as f64,
            best_genome_id: best_evaluation.genome_id,
            population: slots
                .iter()
                .map(|s| s.evaluation.map_or(0, |e| e.genome_id))
                .collect(),
            fitness,
            evaluations: evaluated as u32,
            total_evaluations: self.state.counters.evaluations,
            best_cycle_period: best.genome.cycle_period(),
        };
        let best_genome = best.genome.clone();
        self.recorder
            .write(Topic::Generation, self.state.counters.clock_ns, &summary)?;
        Ok((
            GenerationProgress {
                generation,
                generations: self.settings.generations,
                evaluations: self.state.counters.evaluations,
                best_fitness: summary.best_fitness,
                best_genome_id: summary.best_genome_id,
            },
            best_genome,
        ))
    }

    /// Breeds the next generation (unless this was the last) and records
    /// the checkpoint it starts from.
    fn breed_and_checkpoint(&mut self, generation: u32) -> Result<(), RunError> {
        let settings = self.settings;
        let state = &mut self.state;
        if generation + 1 < settings.generations {
            match &settings.model {
                None => ga::breed(&mut state.slots, &settings.ga, &mut state.rng),
                Some(model) => {
                    // The trial just recorded on disk for the step to read.
                    self.recorder.flush()?;
                    let input = StepInput {
                        settings,
                        model,
                        record: model_record(self.record)?,
                        step: generation + 1,
                        evaluation_id: state.counters.next_evaluation_id,
                        threads: self.threads,
                        stop: self.stop,
                    };
                    let on_progress = &mut *self.on_progress;
                    let choice = assisted::choose(&input, &mut state.rng, &mut |p| {
                        on_progress(&Progress::Model(p.clone()))
                    })?;
                    self.recorder
                        .write(Topic::Model, state.counters.clock_ns, &choice.message)?;
                    state.slots[0] = Slot::new(choice.genome, choice.origin);
                }
            }
        }
        state.next_generation = generation + 1;
        self.recorder.write(
            Topic::Checkpoint,
            state.counters.clock_ns,
            &state.checkpoint(settings.generations),
        )?;
        self.recorder.flush()?;
        Ok(())
    }
}

/// The record a model step reads.
fn model_record(record: Option<&Path>) -> Result<&Path, RunError> {
    record.ok_or_else(|| {
        RunError::Resume(
            "a model-assisted run's model steps read its record: run it through a session"
                .to_owned(),
        )
    })
}

impl<W: Write + Seek> RunLoop<'_, W> {
    /// A model-assisted run from its start: the `/model` of its first
    /// trial, the random genome the run's generator drew.
    fn first_model_step(&mut self) -> Result<(), RunError> {
        let (Some(model), state) = (&self.settings.model, &self.state) else {
            return Ok(());
        };
        if state.next_generation > 0 || state.counters.evaluations > 0 || state.failed_attempts > 0
        {
            return Ok(());
        }
        let input = StepInput {
            settings: self.settings,
            model,
            record: model_record(self.record)?,
            step: 0,
            evaluation_id: state.counters.next_evaluation_id,
            threads: self.threads,
            stop: self.stop,
        };
        let message = assisted::initial_step(&input, 0.0);
        (self.on_progress)(&Progress::Model(ModelProgress::Chosen(Box::new(
            message.clone(),
        ))));
        self.recorder
            .write(Topic::Model, state.counters.clock_ns, &message)?;
        Ok(())
    }

    /// A model-assisted run's end: the best trial on its record.
    fn assisted_summary(&mut self) -> Result<RunSummary, RunError> {
        self.recorder.flush()?;
        let trials = crate::replay::RecordedTrials::read(model_record(self.record)?)?;
        let best = trials
            .trials
            .iter()
            .max_by(|a, b| {
                a.evaluation
                    .fitness
                    .total_cmp(&b.evaluation.fitness)
                    .then(b.evaluation.id.cmp(&a.evaluation.id))
            })
            .ok_or_else(|| RunError::Robot("no trial of the run completed".to_owned()))?;
        let genome = Genome::from_proto(&best.genome)
            .map_err(|err| RunError::Resume(format!("evaluation {}: {err}", best.evaluation.id)))?;
        Ok(RunSummary {
            best_genome: genome,
            best_genome_id: best.evaluation.genome_id,
            best_fitness: best.evaluation.fitness,
            evaluations: self.state.counters.evaluations,
            generations: self.settings.generations,
        })
    }
}

/// The `/genome` of a slot's genome, evaluated as genome `id`.
fn genome_message(slot: &Slot, id: u64, generation: u32, index: u32) -> proto::Genome {
    proto::Genome {
        id,
        generation,
        origin: slot.origin as i32,
        parent_ids: slot.parent_ids.clone(),
        operations: slot.operations.clone(),
        slot: index,
        ..slot.genome.to_proto()
    }
}

#[cfg(test)]
mod tests {
    use nonaped_capture::sim::SimRobot;
    use nonaped_schemas::params::RobotParams;
    use rand::SeedableRng;

    use crate::ga::random_genome;

    #[test]
    fn genome_schedules_keep_the_end_stops_within_5_mm() {
        let robot = SimRobot::new(RobotParams::default()).expect("defaults valid");
        let stroke = robot.model().params.actuator.stroke_m;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2024);
        let mut worst = 0.0f64;
        for _ in 0..16 {
            let genome = random_genome(&mut rng);
            let trial = robot.simulate(&genome.expand()).expect("trial completes");
            for sample in &trial.samples {
                for e in sample.actuator_extension_m {
                    worst = worst.max((-e).max(e - stroke));
                }
            }
        }
        println!(
            "random genomes: worst end-stop overrun {:.2} mm",
            worst * 1e3
        );
        assert!(worst < 5e-3, "overrun {worst} m");
    }
}
