//! Going on with a recorded run: what the record holds (its settings, the
//! last checkpoint, and every evaluation recorded after it, which are taken
//! as they are rather than run again), whether this build and this robot
//! would reproduce it, and the copy of its readable part that the rest of
//! the run continues.
//!
//! The copy ends at the last message that closes a unit of the record: an
//! `/evaluation`, an `/attempt` or a `/checkpoint`. What comes after it is
//! the trial a kill interrupted (its steps without an `/evaluation`), or a
//! `/generation` whose `/checkpoint` never reached the disk; the continued
//! run writes both again, as the uninterrupted run wrote them.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use nonaped_capture::robot::Robot;
use nonaped_schemas::contract::{
    ACTUATOR_COUNT, CONTROL_STEP_NS, GAIT_STEPS, Genome, INIT_STEPS, Topic, VALVE_COUNT,
};
use nonaped_schemas::{
    Completion, RecordEvent, RecordReader, RecordStream, Recorder, StreamOptions, proto,
};

use crate::ga::SlotEvaluation;
use crate::run_loop::RunError;
use crate::settings::RunSettings;
use crate::state::RunState;

/// What `evolve --resume` is told besides the record.
#[derive(Debug, Clone, Default)]
pub struct ResumeOptions {
    /// Run to this many generations instead of the record's (more extends a
    /// finished run).
    pub generations: Option<u32>,
    /// Go on although this build or robot differs from the record's, noting
    /// the differences in the record's metadata.
    pub allow_different: bool,
}

/// A record being resumed, as its first pass found it.
#[derive(Debug, Clone)]
pub struct Resumption {
    pub source: PathBuf,
    /// How the record ended.
    pub completion: Completion,
    /// Evaluations of the generation in progress taken from the record.
    pub reused: usize,
    /// Evaluations the record holds in all (what the continued record
    /// starts with).
    pub recorded: u64,
    /// What differs between the record and this build or robot; refused
    /// unless `allow_different`.
    pub differences: Vec<String>,
    pub allow_different: bool,
    /// The wall-clock time of the record's sessions so far.
    pub timing: Option<nonaped_schemas::contract::RunTiming>,
    /// `/evaluation`, `/attempt` and `/checkpoint` messages the copy takes:
    /// it ends at the last of them.
    units: u64,
    run: proto::Run,
    metadata: BTreeMap<String, String>,
    robot: Option<proto::RobotDescription>,
}

/// An evaluation recorded after the last checkpoint.
struct AfterCheckpoint {
    evaluation: proto::Evaluation,
    genome: Option<proto::Genome>,
    log_time_ns: u64,
}

/// Reads `record` for resuming it: its settings (with `generations` if
/// given), the state to go on from and what it already holds.
pub(crate) fn read(
    record: &Path,
    options: &ResumeOptions,
) -> Result<(RunSettings, RunState, Resumption), RunError> {
    if nonaped_schemas::being_written(record) {
        return Err(RunError::Resume(format!(
            "{} is being written by another process (an evolve still running?); stop it first (Ctrl-C), then resume",
            record.display()
        )));
    }
    let mut stream = RecordStream::open(record, StreamOptions::SUMMARY)?;
    let run = stream.run().clone();
    let metadata = stream.metadata().clone();
    let mut settings = RunSettings::from_run(&run)?;
    if let Some(generations) = options.generations {
        if settings.model.is_some() {
            return Err(RunError::Resume(format!(
                "{} is a model-assisted run of {} hardware trials: its budget stays what it was (leave out --generations)",
                record.display(),
                settings.generations
            )));
        }
        settings.generations = generations;
    }
    let scanned = scan(&mut stream);
    let (checkpoint, after, attempts) = (scanned.checkpoint, scanned.after, scanned.attempts);
    let end = stream.into_end();
    settings.validate()?;
    // A run extended before: its checkpoints know how far it was asked to go.
    if options.generations.is_none()
        && let Some(checkpoint) = &checkpoint
    {
        settings.generations = settings.generations.max(checkpoint.generations);
    }
    let mut state = state_at(checkpoint.as_ref(), &settings)?;
    let generation = state.next_generation;
    if generation >= settings.generations && !after.is_empty() {
        return Err(RunError::Resume(format!(
            "{} holds evaluations of generation {} of a run extended past its {} generations; pass --generations N as the extension did",
            record.display(),
            generation + 1,
            settings.generations,
        )));
    }
    let reused = after.len();
    take_evaluations(record, &mut state, after)?;
    if let Some((evaluation_id, attempt)) = attempts
        && evaluation_id == state.counters.next_evaluation_id
    {
        state.failed_attempts = attempt;
    }
    // All there but not finished (killed while it wrote the summary): the
    // copy finishes it.
    if generation >= settings.generations && end.completion.is_finished() {
        return Err(RunError::AlreadyRan {
            path: record.to_owned(),
            generations: settings.generations,
            done: generation,
        });
    }
    let resumption = Resumption {
        source: record.to_owned(),
        timing: end.timing(),
        completion: end.completion,
        reused,
        recorded: scanned.recorded,
        differences: differences(&run),
        allow_different: options.allow_different,
        units: scanned.units,
        run,
        metadata,
        robot: scanned.robot,
    };
    Ok((settings, state, resumption))
}

/// What a pass over a record found for resuming it.
struct Scanned {
    robot: Option<proto::RobotDescription>,
    checkpoint: Option<proto::Checkpoint>,
    after: Vec<AfterCheckpoint>,
    /// The failed attempts at the next trial: its evaluation id, how many.
    attempts: Option<(u64, u32)>,
    /// `/evaluation`, `/attempt` and `/checkpoint` messages, and the
    /// evaluations among them.
    units: u64,
    recorded: u64,
}

/// Reads the record's units: the last checkpoint, the evaluations after it
/// and the failed attempts at the trial after those.
fn scan(stream: &mut RecordStream) -> Scanned {
    let mut robot = None;
    let mut checkpoint = None;
    let mut after: Vec<AfterCheckpoint> = Vec::new();
    let mut attempts: Option<(u64, u32)> = None;
    let (mut units, mut recorded) = (0u64, 0u64);
    for event in stream.by_ref() {
        match event {
            RecordEvent::Robot(found) => robot = Some(found),
            RecordEvent::Checkpoint(found) => {
                checkpoint = Some(found);
                after.clear();
                attempts = None;
                units += 1;
            }
            RecordEvent::Evaluation(found) => {
                after.push(AfterCheckpoint {
                    evaluation: found.evaluation,
                    genome: found.genome,
                    log_time_ns: found.log_time_ns,
                });
                attempts = None;
                recorded += 1;
                units += 1;
            }
            RecordEvent::Attempt(found) => {
                attempts = Some((found.evaluation_id, found.attempt));
                units += 1;
            }
            RecordEvent::Generation(_) | RecordEvent::Model(_) => {}
        }
    }
    Scanned {
        robot,
        checkpoint,
        after,
        attempts,
        units,
        recorded,
    }
}

/// The state a run goes on from: its last checkpoint's (bred once more if
/// the run is extended past it), or a new run's.
fn state_at(
    checkpoint: Option<&proto::Checkpoint>,
    settings: &RunSettings,
) -> Result<RunState, RunError> {
    let mut state = match checkpoint {
        Some(checkpoint) => RunState::from_checkpoint(checkpoint)?,
        None => RunState::new(settings),
    };
    if state.slots.len() != settings.slots() {
        return Err(RunError::Population {
            found: state.slots.len(),
            expected: settings.slots(),
        });
    }
    // The last generation of a run breeds nothing; extended, it breeds as
    // the longer run would have.
    if let Some(checkpoint) = checkpoint
        && checkpoint.next_generation == checkpoint.generations
        && settings.generations > checkpoint.next_generation
    {
        crate::ga::breed(&mut state.slots, &settings.ga, &mut state.rng);
    }
    Ok(state)
}

/// How the record's trials differ from this build's (software version,
/// control step, step counts, valves, actuators).
fn differences(run: &proto::Run) -> Vec<String> {
    let mut differences = Vec::new();
    let ours = env!("CARGO_PKG_VERSION");
    if run.software_version != ours {
        differences.push(format!(
            "software version: the record's is {}, this build is {ours}",
            run.software_version
        ));
    }
    for (what, recorded, here) in [
        ("control step (ns)", run.control_step_ns, CONTROL_STEP_NS),
        (
            "initialisation steps",
            u64::from(run.init_steps),
            u64::from(INIT_STEPS),
        ),
        (
            "gait steps",
            u64::from(run.gait_steps),
            u64::from(GAIT_STEPS),
        ),
        ("valves", u64::from(run.valve_count), VALVE_COUNT as u64),
        (
            "actuators",
            u64::from(run.actuator_count),
            ACTUATOR_COUNT as u64,
        ),
    ] {
        if recorded != here {
            differences.push(format!(
                "{what}: the record's trials have {recorded}, this build's {here}"
            ));
        }
    }
    differences
}

/// Puts the evaluations recorded after the checkpoint into the population
/// they were made of, as the run that made them did.
fn take_evaluations(
    record: &Path,
    state: &mut RunState,
    after: Vec<AfterCheckpoint>,
) -> Result<(), RunError> {
    let mismatch = |id: u64, why: String| {
        RunError::Resume(format!(
            "{}: evaluation {id} does not follow from the checkpoint before it ({why}); the record cannot be resumed",
            record.display()
        ))
    };
    for found in after {
        let evaluation = &found.evaluation;
        let counters = &mut state.counters;
        if evaluation.id != counters.next_evaluation_id
            || evaluation.genome_id != counters.next_genome_id
        {
            return Err(mismatch(
                evaluation.id,
                format!(
                    "expected evaluation {} of genome {}",
                    counters.next_evaluation_id, counters.next_genome_id
                ),
            ));
        }
        if evaluation.generation != state.next_generation {
            return Err(mismatch(
                evaluation.id,
                format!(
                    "it is of generation {}, the checkpoint starts {}",
                    evaluation.generation, state.next_generation
                ),
            ));
        }
        let slot = state
            .slots
            .get_mut(evaluation.slot as usize)
            .ok_or_else(|| mismatch(evaluation.id, format!("no slot {}", evaluation.slot)))?;
        if slot.evaluation.is_some() {
            return Err(mismatch(
                evaluation.id,
                format!("slot {} was already evaluated", evaluation.slot),
            ));
        }
        let genome = found
            .genome
            .as_ref()
            .ok_or_else(|| mismatch(evaluation.id, "its /genome is missing".to_owned()))
            .and_then(|g| {
                Genome::from_proto(g).map_err(|err| mismatch(evaluation.id, err.to_string()))
            })?;
        if genome != slot.genome {
            return Err(mismatch(
                evaluation.id,
                format!("slot {} holds another genome", evaluation.slot),
            ));
        }
        slot.evaluation = Some(SlotEvaluation {
            genome_id: evaluation.genome_id,
            evaluation_id: evaluation.id,
            fitness: if evaluation.status() == proto::EvaluationStatus::Ok {
                evaluation.fitness
            } else {
                f64::NEG_INFINITY
            },
        });
        counters.next_genome_id += 1;
        counters.next_evaluation_id += 1;
        counters.evaluations += 1;
        counters.clock_ns = found.log_time_ns;
        state.reused += 1;
    }
    Ok(())
}

impl Resumption {
    /// Adds what differs between the record and `robot` with `settings`
    /// (its kind, its parameters, the robot as built) to the differences,
    /// then refuses them unless told to go on.
    pub fn check(&mut self, robot: &dyn Robot, settings: &RunSettings) -> Result<(), RunError> {
        let kind = robot.kind();
        if self.run.robot_kind() != kind {
            self.differences.push(format!(
                "robot: the record's is {}, this one is {}",
                self.run.robot_kind().as_str_name(),
                kind.as_str_name()
            ));
        }
        let here = settings.robot.to_toml_string();
        for line in toml_differences(&self.run.robot_parameters_toml, &here) {
            self.differences.push(format!("robot parameter {line}"));
        }
        if let Some(recorded) = &self.robot {
            let built = robot.description();
            if recorded != &built {
                self.differences.push(describe_difference(recorded, &built));
            }
        }
        if self.differences.is_empty() || self.allow_different {
            return Ok(());
        }
        Err(RunError::Resume(format!(
            "{} was recorded by another build or robot, which this one would not reproduce:\n  - {}\npass --allow-different to go on all the same (the record notes the differences)",
            self.source.display(),
            self.differences.join("\n  - ")
        )))
    }

    /// The metadata of the continued record: the record's, with this
    /// resume noted.
    pub fn metadata(&self, generation: u32, command: &str) -> BTreeMap<String, String> {
        let mut metadata = self.metadata.clone();
        let n = metadata
            .get("resumes")
            .and_then(|n| n.parse::<u32>().ok())
            .unwrap_or(0)
            + 1;
        metadata.insert("resumes".to_owned(), n.to_string());
        metadata.insert("resumed_from".to_owned(), self.source.display().to_string());
        metadata.insert("resumed_at_generation".to_owned(), generation.to_string());
        metadata.insert(
            format!("resume_{n}"),
            format!(
                "generation {}, {} of its evaluations taken from the record ({} in all), which was {}; {command}",
                generation + 1,
                self.reused,
                self.recorded,
                self.completion
            ),
        );
        if !self.differences.is_empty() {
            metadata.insert(
                format!("resume_{n}_differences"),
                self.differences.join("; "),
            );
        }
        metadata
    }

    /// Copies the record's readable part to `recorder`, which holds
    /// nothing yet: every message up to the last that closes an
    /// evaluation, an attempt or a generation (of a record without one,
    /// its `/run` and `/robot`). Returns the messages copied and those left
    /// out for not being of the record contract.
    pub fn copy_to<W: Write + Seek>(
        &self,
        recorder: &mut Recorder<W>,
    ) -> Result<(u64, u64), RunError> {
        let (mut copied, mut foreign, mut units) = (0u64, 0u64, 0u64);
        for message in RecordReader::open(&self.source)? {
            // The damage the first pass found, after all that is copied.
            let message = match message {
                Ok(message) => message,
                Err(_) if units == self.units => break,
                Err(err) => return Err(err.into()),
            };
            let Some(topic) = message.contract_topic() else {
                foreign += 1;
                continue;
            };
            let opening = matches!(topic, Topic::Run | Topic::Robot | Topic::RobotDescription);
            if self.units == 0 && !opening {
                break;
            }
            recorder.copy(&message)?;
            copied += 1;
            if matches!(
                topic,
                Topic::Evaluation | Topic::Attempt | Topic::Checkpoint
            ) {
                units += 1;
                if units == self.units {
                    break;
                }
            }
        }
        if units != self.units {
            return Err(RunError::Resume(format!(
                "{} read differently the second time ({units} of {} evaluations, attempts and checkpoints); is another program writing it?",
                self.source.display(),
                self.units
            )));
        }
        Ok((copied, foreign))
    }
}

/// The keys whose values differ between two TOML documents, as
/// `table.key: the record's V, here W`.
fn toml_differences(recorded: &str, here: &str) -> Vec<String> {
    fn flatten(prefix: &str, table: &toml::Table, out: &mut BTreeMap<String, String>) {
        for (key, value) in table {
            let name = if prefix.is_empty() {
                key.clone()
            } else {
                format!("{prefix}.{key}")
            };
            match value {
                toml::Value::Table(inner) => flatten(&name, inner, out),
                other => {
                    out.insert(name, other.to_string());
                }
            }
        }
    }
    let parse = |text: &str| {
        let mut out = BTreeMap::new();
        if let Ok(table) = text.parse::<toml::Table>() {
            flatten("", &table, &mut out);
        }
        out
    };
    let (a, b) = (parse(recorded), parse(here));
    let missing = "(none)".to_owned();
    a.keys()
        .chain(b.keys())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .filter(|key| a.get(*key) != b.get(*key))
        .map(|key| {
            format!(
                "{key}: the record's {}, this robot's {}",
                a.get(key).unwrap_or(&missing),
                b.get(key).unwrap_or(&missing)
            )
        })
        .collect()
}

/// What differs between the robot a record describes and one built now.
fn describe_difference(
    recorded: &proto::RobotDescription,
    built: &proto::RobotDescription,
) -> String {
    if recorded.bodies.len() != built.bodies.len() {
        return format!(
            "robot as built: the record's /robot has {} bodies, this robot {}",
            recorded.bodies.len(),
            built.bodies.len()
        );
    }
    let bodies: Vec<&str> = recorded
        .bodies
        .iter()
        .zip(&built.bodies)
        .filter(|(a, b)| a != b)
        .map(|(a, _)| a.name.as_str())
        .collect();
    if bodies.is_empty() {
        "robot as built: its feet, actuators or marker differ from the record's /robot".to_owned()
    } else {
        format!(
            "robot as built: {} of its {} bodies differ from the record's /robot ({}{})",
            bodies.len(),
            built.bodies.len(),
            bodies[..bodies.len().min(4)].join(", "),
            if bodies.len() > 4 { ", ..." } else { "" }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_differences_name_the_key_and_both_values() {
        let recorded = "[mass]\nsection_kg = 1.5\nrod_kg = 0.2\n[contact]\nfriction = 0.8\n";
        let here =
            "[mass]\nsection_kg = 1.5\nrod_kg = 0.25\n[contact]\nfriction = 0.8\nextra = 1\n";
        assert_eq!(
            toml_differences(recorded, here),
            [
                "contact.extra: the record's (none), this robot's 1",
                "mass.rod_kg: the record's 0.2, this robot's 0.25",
            ]
        );
        assert!(toml_differences(recorded, recorded).is_empty());
    }
}
