//! The run loop: evaluate every genome not yet evaluated (in parallel where
//! the robot allows, results in slot order), record each evaluation, rank,
//! record the generation, breed, checkpoint; repeat.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use nonaped_capture::{Robot, RobotError, Trial, ValveSchedule};
use nonaped_schemas::{
    CONTROL_STEP_NS, GAIT_STEPS, INIT_STEPS, RecordError, Recorder, Topic, proto,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::ga::{self, GaConfig, Slot, SlotEvaluation};
use crate::genome::Genome;
use crate::record::{EVALUATION_NS, write_evaluation, write_robot};

/// Everything that decides a run besides the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSettings {
    pub seed: u64,
    pub generations: u32,
    pub ga: GaConfig,
    /// Threads evaluating trials; results do not depend on it.
    pub threads: usize,
}

impl RunSettings {
    /// The settings a recorded `/run` was made with, evaluated on `threads`.
    pub fn from_run(run: &proto::Run, threads: usize) -> Result<RunSettings, RunError> {
        let ga = run
            .ga
            .as_ref()
            .ok_or_else(|| RunError::Resume("the record's /run has no GA settings".to_owned()))?;
        Ok(RunSettings {
            seed: run.seed,
            generations: ga.generations,
            ga: GaConfig {
                population_size: ga.population_size as usize,
                pairs_per_generation: ga.pairs_per_generation as usize,
                shielded: ga.shielded as usize,
                crossover_probability: ga.crossover_probability,
                min_mutations: ga.min_mutations,
                max_mutations: ga.max_mutations,
            },
            threads,
        })
    }
}

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("invalid GA settings: {0}")]
    Config(#[from] ga::GaConfigError),
    #[error("cannot start {threads} evaluation threads: {message}")]
    Threads { threads: usize, message: String },
    #[error("cannot resume: {0}")]
    Resume(String),
    #[error(transparent)]
    Params(#[from] nonaped_capture::ParamsError),
}

/// Where a run stands, reported after each generation.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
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

/// The `/run` message.
pub fn run_message(
    settings: &RunSettings,
    robot_kind: proto::RobotKind,
    mode: &str,
    robot_parameters_toml: String,
) -> proto::Run {
    let ga = &settings.ga;
    proto::Run {
        schema_version: nonaped_schemas::SCHEMA_VERSION,
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        seed: settings.seed,
        robot_kind: robot_kind as i32,
        mode: mode.to_owned(),
        ga: Some(proto::GaConfig {
            population_size: ga.population_size as u32,
            pairs_per_generation: ga.pairs_per_generation as u32,
            shielded: ga.shielded as u32,
            crossover_probability: ga.crossover_probability,
            min_mutations: ga.min_mutations,
            max_mutations: ga.max_mutations,
            min_cycle_period: crate::genome::MIN_CYCLE_PERIOD,
            max_cycle_period: crate::genome::MAX_CYCLE_PERIOD,
            generations: settings.generations,
        }),
        robot_parameters_toml,
        control_step_ns: CONTROL_STEP_NS,
        init_steps: INIT_STEPS,
        gait_steps: GAIT_STEPS,
        valve_count: nonaped_schemas::VALVE_COUNT as u32,
        actuator_count: nonaped_schemas::ACTUATOR_COUNT as u32,
    }
}

/// The metadata record of a run: configuration, seed, version, robot kind.
pub fn run_metadata(run: &proto::Run, command: &str) -> BTreeMap<String, String> {
    let kind = match run.robot_kind() {
        proto::RobotKind::Sim => "sim",
        proto::RobotKind::Emulator => "emulator",
        proto::RobotKind::Hardware => "hardware",
        proto::RobotKind::Unspecified => "unspecified",
    };
    let mut metadata = BTreeMap::new();
    metadata.insert("seed".to_owned(), run.seed.to_string());
    metadata.insert("software_version".to_owned(), run.software_version.clone());
    metadata.insert("robot_kind".to_owned(), kind.to_owned());
    metadata.insert("mode".to_owned(), run.mode.clone());
    metadata.insert("schema_version".to_owned(), run.schema_version.to_string());
    if let Some(ga) = &run.ga {
        metadata.insert("generations".to_owned(), ga.generations.to_string());
        metadata.insert("population_size".to_owned(), ga.population_size.to_string());
        metadata.insert(
            "pairs_per_generation".to_owned(),
            ga.pairs_per_generation.to_string(),
        );
        metadata.insert("shielded".to_owned(), ga.shielded.to_string());
        metadata.insert(
            "crossover_probability".to_owned(),
            ga.crossover_probability.to_string(),
        );
        metadata.insert(
            "mutations".to_owned(),
            format!("{}..={}", ga.min_mutations, ga.max_mutations),
        );
    }
    metadata.insert(
        "robot_parameters".to_owned(),
        run.robot_parameters_toml.clone(),
    );
    metadata.insert("command".to_owned(), command.to_owned());
    metadata
}

/// Counters and clock of a run in progress.
#[derive(Debug, Clone, PartialEq)]
struct Counters {
    next_genome_id: u64,
    next_evaluation_id: u64,
    clock_ns: u64,
    evaluations: u64,
}

/// Everything a run needs to go on from the start of a generation: what a
/// `/checkpoint` holds.
#[derive(Debug, Clone)]
pub struct RunState {
    next_generation: u32,
    slots: Vec<Slot>,
    rng: ChaCha8Rng,
    counters: Counters,
}

impl RunState {
    /// The start of a run: a random population drawn from the seed.
    pub fn new(settings: &RunSettings) -> RunState {
        let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
        let slots = ga::initial_population(&settings.ga, &mut rng);
        RunState {
            next_generation: 0,
            slots,
            rng,
            counters: Counters {
                next_genome_id: 1,
                next_evaluation_id: 1,
                clock_ns: 0,
                evaluations: 0,
            },
        }
    }

    /// The state a `/checkpoint` message describes.
    pub fn from_checkpoint(checkpoint: &proto::Checkpoint) -> Result<RunState, RunError> {
        let bad = |what: String| RunError::Resume(format!("the checkpoint {what}"));
        let rng_state = checkpoint
            .rng
            .as_ref()
            .ok_or_else(|| bad("has no generator state".to_owned()))?;
        if rng_state.algorithm != "ChaCha8" {
            return Err(bad(format!(
                "uses generator {:?}, not ChaCha8",
                rng_state.algorithm
            )));
        }
        let seed: [u8; 32] = rng_state
            .seed
            .as_slice()
            .try_into()
            .map_err(|_| bad("has a malformed generator seed".to_owned()))?;
        let word_pos: [u8; 16] = rng_state
            .word_pos
            .as_slice()
            .try_into()
            .map_err(|_| bad("has a malformed generator position".to_owned()))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(rng_state.stream);
        rng.set_word_pos(u128::from_le_bytes(word_pos));
        let slots = checkpoint
            .population
            .iter()
            .enumerate()
            .map(|(i, slot)| {
                let message = slot
                    .genome
                    .as_ref()
                    .ok_or_else(|| bad(format!("slot {i} has no genome")))?;
                let genome =
                    Genome::from_proto(message).map_err(|err| bad(format!("slot {i}: {err}")))?;
                let evaluation = slot.evaluated.then(|| SlotEvaluation {
                    genome_id: message.id,
                    evaluation_id: slot.evaluation_id,
                    fitness: if slot.status() == proto::EvaluationStatus::Failed {
                        f64::NEG_INFINITY
                    } else {
                        slot.fitness
                    },
                });
                Ok(Slot {
                    genome,
                    evaluation,
                    origin: message.origin(),
                    parent_ids: message.parent_ids.clone(),
                    operations: message.operations.clone(),
                })
            })
            .collect::<Result<Vec<Slot>, RunError>>()?;
        Ok(RunState {
            next_generation: checkpoint.next_generation,
            slots,
            rng,
            counters: Counters {
                next_genome_id: checkpoint.next_genome_id,
                next_evaluation_id: checkpoint.next_evaluation_id,
                clock_ns: checkpoint.clock_ns,
                evaluations: checkpoint.total_evaluations,
            },
        })
    }

    /// The generation this state starts.
    pub fn next_generation(&self) -> u32 {
        self.next_generation
    }

    /// Evaluations run before this state.
    pub fn evaluations(&self) -> u64 {
        self.counters.evaluations
    }

    /// Population size.
    pub fn population_size(&self) -> usize {
        self.slots.len()
    }
}

/// Runs trials of `schedules`, results in order; in parallel when the robot
/// can be cloned. Each trial gets a robot of its own and builds its own
/// world, so results do not depend on which thread runs which.
fn run_trials(
    robot: &mut dyn Robot,
    schedules: &[ValveSchedule],
    pool: &rayon::ThreadPool,
) -> Vec<Result<Trial, RobotError>> {
    let clones: Option<Vec<Box<dyn Robot>>> = if pool.current_num_threads() > 1 {
        schedules.iter().map(|_| robot.try_clone()).collect()
    } else {
        None
    };
    match clones {
        Some(robots) => pool.install(|| {
            robots
                .into_par_iter()
                .zip(schedules.par_iter())
                .map(|(mut robot, schedule)| robot.run_trial(schedule))
                .collect()
        }),
        None => schedules
            .iter()
            .map(|schedule| robot.run_trial(schedule))
            .collect(),
    }
}

/// Evolves gaits on `robot`, recording everything on `recorder`.
pub fn evolve<W: Write + Seek>(
    settings: &RunSettings,
    robot: &mut dyn Robot,
    recorder: &mut Recorder<W>,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, RunError> {
    evolve_from(
        RunState::new(settings),
        settings,
        robot,
        recorder,
        on_progress,
    )
}

/// Goes on with a run from `state` (its start, or a checkpoint) up to
/// `settings.generations`, recording everything on `recorder`.
pub fn evolve_from<W: Write + Seek>(
    state: RunState,
    settings: &RunSettings,
    robot: &mut dyn Robot,
    recorder: &mut Recorder<W>,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<RunSummary, RunError> {
    settings.ga.validate()?;
    if state.slots.len() != settings.ga.population_size {
        return Err(RunError::Resume(format!(
            "the checkpoint holds {} genomes, the run has a population of {}",
            state.slots.len(),
            settings.ga.population_size
        )));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(settings.threads.max(1))
        .build()
        .map_err(|err| RunError::Threads {
            threads: settings.threads,
            message: err.to_string(),
        })?;
    let RunState {
        next_generation,
        mut slots,
        mut rng,
        mut counters,
    } = state;
    let description = robot.description();
    write_robot(recorder, counters.clock_ns, &description)?;
    let mut last_progress = None;
    for generation in next_generation..settings.generations {
        let pending: Vec<usize> = (0..slots.len())
            .filter(|&i| slots[i].evaluation.is_none())
            .collect();
        let schedules: Vec<ValveSchedule> =
            pending.iter().map(|&i| slots[i].genome.expand()).collect();
        let results = run_trials(robot, &schedules, &pool);
        for ((&slot_index, schedule), result) in pending.iter().zip(&schedules).zip(&results) {
            let slot = &mut slots[slot_index];
            let genome_id = counters.next_genome_id;
            let evaluation_id = counters.next_evaluation_id;
            counters.next_genome_id += 1;
            counters.next_evaluation_id += 1;
            let message = genome_message(slot, genome_id, generation, slot_index as u32);
            let evaluation = write_evaluation(
                recorder,
                &description,
                counters.clock_ns,
                &message,
                evaluation_id,
                generation,
                slot_index as u32,
                schedule,
                result,
            )?;
            counters.clock_ns += EVALUATION_NS;
            counters.evaluations += 1;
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
        }
        let order = ga::ranking(&slots);
        let best = slots[order[0]].clone();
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
            evaluations: pending.len() as u32,
            total_evaluations: counters.evaluations,
            best_cycle_period: best.genome.cycle_period(),
        };
        recorder.write(Topic::Generation, counters.clock_ns, &summary)?;
        if generation + 1 < settings.generations {
            ga::breed(&mut slots, &settings.ga, &mut rng);
        }
        recorder.write(
            Topic::Checkpoint,
            counters.clock_ns,
            &checkpoint(
                &slots,
                &rng,
                &counters,
                generation + 1,
                settings.generations,
            ),
        )?;
        recorder.flush()?;
        let progress = Progress {
            generation,
            generations: settings.generations,
            evaluations: counters.evaluations,
            best_fitness: summary.best_fitness,
            best_genome_id: summary.best_genome_id,
        };
        on_progress(&progress);
        last_progress = Some((progress, best.genome.clone()));
    }
    let (progress, best_genome) = match last_progress {
        Some(last) => last,
        None => {
            let order = ga::ranking(&slots);
            (
                Progress {
                    generation: 0,
                    generations: 0,
                    evaluations: 0,
                    best_fitness: 0.0,
                    best_genome_id: 0,
                },
                slots[order[0]].genome.clone(),
            )
        }
    };
    Ok(RunSummary {
        best_genome,
        best_genome_id: progress.best_genome_id,
        best_fitness: progress.best_fitness,
        evaluations: counters.evaluations,
        generations: settings.generations,
    })
}

/// Runs `settings` on the simulated robot with `params` and records the
/// whole run to `path` (an existing file is refused unless `overwrite`):
/// what `evolve --record` does, without the progress display.
pub fn record_sim_run(
    path: &std::path::Path,
    settings: &RunSettings,
    params: &nonaped_capture::RobotParams,
    overwrite: bool,
) -> Result<RunSummary, RunError> {
    let mut robot = nonaped_capture::SimRobot::new(params.clone())?;
    let run = run_message(settings, robot.kind(), "evolve", params.to_toml_string());
    let mut recorder = Recorder::create(path, overwrite, &run_metadata(&run, "record_sim_run"))?;
    recorder.write(Topic::Run, 0, &run)?;
    let summary = evolve(settings, &mut robot, &mut recorder, &mut |_| {})?;
    recorder.finish()?;
    Ok(summary)
}

/// Evaluates one genome and records it the same way a run does.
pub fn replay<W: Write + Seek>(
    genome: &Genome,
    robot: &mut dyn Robot,
    recorder: &mut Recorder<W>,
) -> Result<proto::Evaluation, RunError> {
    let description = robot.description();
    write_robot(recorder, 0, &description)?;
    let schedule = genome.expand();
    let result = robot.run_trial(&schedule);
    let mut message = genome.to_proto();
    message.id = 1;
    message.origin = proto::GenomeOrigin::Given as i32;
    let evaluation = write_evaluation(
        recorder,
        &description,
        0,
        &message,
        1,
        0,
        0,
        &schedule,
        &result,
    )?;
    Ok(evaluation)
}

fn finite(fitness: f64) -> f64 {
    if fitness.is_finite() { fitness } else { 0.0 }
}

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

fn checkpoint(
    slots: &[Slot],
    rng: &ChaCha8Rng,
    counters: &Counters,
    next_generation: u32,
    generations: u32,
) -> proto::Checkpoint {
    proto::Checkpoint {
        next_generation,
        population: slots
            .iter()
            .enumerate()
            .map(|(i, slot)| proto::Slot {
                genome: Some(proto::Genome {
                    id: slot.evaluation.map_or(0, |e| e.genome_id),
                    origin: slot.origin as i32,
                    parent_ids: slot.parent_ids.clone(),
                    operations: slot.operations.clone(),
                    slot: i as u32,
                    ..slot.genome.to_proto()
                }),
                evaluated: slot.evaluation.is_some(),
                fitness: slot.evaluation.map_or(0.0, |e| finite(e.fitness)),
                evaluation_id: slot.evaluation.map_or(0, |e| e.evaluation_id),
                status: match slot.evaluation {
                    Some(e) if e.fitness.is_finite() => proto::EvaluationStatus::Ok,
                    Some(_) => proto::EvaluationStatus::Failed,
                    None => proto::EvaluationStatus::Unspecified,
                } as i32,
            })
            .collect(),
        rng: Some(proto::RngState {
            algorithm: "ChaCha8".to_owned(),
            seed: rng.get_seed().to_vec(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_le_bytes().to_vec(),
        }),
        next_genome_id: counters.next_genome_id,
        next_evaluation_id: counters.next_evaluation_id,
        clock_ns: counters.clock_ns,
        total_evaluations: counters.evaluations,
        generations,
    }
}

#[cfg(test)]
mod tests {
    use nonaped_capture::{RobotParams, SimRobot};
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
