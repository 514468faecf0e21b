//! A record's trials simulated again: every evaluation's genome, on the
//! simulated robot with the record's parameters (or others), observed as
//! the record's robot observed it (its sensors, its settle, its camera's
//! measure; see [`Observation`]), recorded as a record of its own whose
//! evaluations keep the ids, genomes, generations and slots of the
//! original. `analyze compare` sets the two records side by side; the
//! calibration ([`crate::calibrate`]) simulates the same trials without
//! recording them.

use std::path::Path;

use nonaped_capture::robot::Robot;
use nonaped_capture::sim::SimRobot;
use nonaped_schemas::contract::{
    Genome, Observation, TrialResult, ValveSchedule, nearest_wall_m, reach_from_marker_m,
};
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::{
    Completion, EvaluationEntry, RecorderStats, Recording, StreamOptions, proto,
};

use crate::run_loop::RunError;
use crate::session::{RecordOptions, create_record};
use crate::settings::{Mode, RecordSettings, RunSettings, run_metadata};
use crate::trials::{Retries, run_in_order};

/// One trial of a record, to be simulated again: its genome and what the
/// robot measured of it.
#[derive(Debug, Clone)]
pub struct RecordedTrial {
    pub genome: proto::Genome,
    pub schedule: ValveSchedule,
    pub evaluation: proto::Evaluation,
    /// Per step, the contacts the robot read (bit i: foot i), of its
    /// sensed feet; `None` where it read none.
    pub contacts: Vec<Option<u16>>,
    /// The camera's detections of the marker in the trial's evaluation
    /// (every attempt's; before, during and after): its track
    /// (`--camera-track`) is `contract::camera_track` of them.
    pub markers: Vec<proto::MarkerDetection>,
}

/// The trials of a record, in record order, with what it says of its
/// robot.
#[derive(Debug, Clone)]
pub struct RecordedTrials {
    pub run: proto::Run,
    pub robot: Option<proto::RobotDescription>,
    /// The record's robot parameters (a hardware record's: those its
    /// daemon described, the nominal robot).
    pub params: RobotParams,
    /// How its robot observed the trials; `None` for a simulated record.
    pub observation: Option<Observation>,
    pub trials: Vec<RecordedTrial>,
    /// Failed trials on it, which are not replayed.
    pub failed: usize,
    pub completion: Completion,
    /// The record's `/model` steps (a model-assisted run's), in order.
    pub model_steps: Vec<proto::ModelStep>,
}

impl RecordedTrials {
    /// Reads every completed evaluation of a record (finished, or cut off:
    /// what it holds), with its genome and its contacts.
    pub fn read(path: &Path) -> Result<RecordedTrials, RunError> {
        let recording = Recording::read(path, StreamOptions::STEPS)?;
        let params = RobotParams::from_toml_str(&recording.run.robot_parameters_toml)?;
        let mut trials = Vec::new();
        let mut failed = 0;
        let mut sensed_feet = 0;
        for record in recording.evaluations {
            let Some(genome) = record.genome else {
                continue;
            };
            if record.evaluation.status() != proto::EvaluationStatus::Ok {
                failed += 1;
                continue;
            }
            let schedule = Genome::from_proto(&genome)
                .map_err(|err| {
                    RunError::Resume(format!(
                        "{}: evaluation {}: {err}",
                        path.display(),
                        record.evaluation.id
                    ))
                })?
                .expand();
            if let Some(first) = record.samples.first() {
                sensed_feet = first.sample.sensed_feet;
            }
            trials.push(RecordedTrial {
                genome,
                schedule,
                evaluation: record.evaluation,
                contacts: record
                    .samples
                    .iter()
                    .map(|s| (!s.sample.contacts_missing).then(|| s.sample.contact_bits()))
                    .collect(),
                markers: record.markers,
            });
        }
        Ok(RecordedTrials {
            observation: Observation::of_run(&recording.run, sensed_feet),
            run: recording.run,
            robot: recording.robot,
            params,
            trials,
            failed,
            completion: recording.completion,
            model_steps: recording.model_steps,
        })
    }

    /// The trials whose marker came within the robot's reach of its
    /// cage's walls (where a wall may have stopped it, and the distance is
    /// then the wall's doing, not the robot's): `None` for a record
    /// without a cage (a simulation's, or one from before `/run`'s `cage`)
    /// or a robot description to reach from.
    pub fn near_walls(&self) -> Option<NearWalls> {
        let cage = self.run.cage.as_ref()?;
        let reach_m = reach_from_marker_m(self.robot.as_ref()?)?;
        let trials = self
            .trials
            .iter()
            .filter_map(|t| {
                let near = nearest_wall_m(&t.markers, cage)?;
                (near < reach_m).then_some((t.evaluation.id, near))
            })
            .collect();
        Some(NearWalls { reach_m, trials })
    }

    /// The simulated robot with `params`, its trials observed as this
    /// record's robot observed them.
    pub fn simulated(&self, params: RobotParams) -> Result<SimRobot, RunError> {
        let robot = SimRobot::new(params)?;
        Ok(match self.observation {
            Some(observation) => robot.observed_as(observation),
            None => robot,
        })
    }
}

/// A record's trials that may have met a wall ([`RecordedTrials::near_walls`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NearWalls {
    /// How far the robot reaches from its marker in the ground plane
    /// (`contract::reach_from_marker_m`).
    pub reach_m: f64,
    /// (evaluation id, the marker's least distance from a wall) of each
    /// trial whose marker came within the reach, in record order.
    pub trials: Vec<(u64, f64)>,
}

/// What a replay of a record came to.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    /// Trials simulated and recorded.
    pub trials: usize,
    /// Of them, those whose simulation failed (diverged).
    pub failed: usize,
    pub stats: RecorderStats,
}

/// Simulates every trial of `source` on the simulated robot with `params`
/// (observed as `source`'s robot observed them) and records them to
/// `options.path`, `threads` at a time, in the source's order; `on_trial`
/// hears of each one recorded (its index). A stop request ends it after
/// the trials in flight, the record finished with those done.
pub fn record_replay_of(
    source: &RecordedTrials,
    params: &RobotParams,
    record: RecordSettings,
    options: &RecordOptions,
    on_trial: &mut dyn FnMut(usize),
) -> Result<Replayed, RunError> {
    let settings = RunSettings {
        seed: source.run.seed,
        generations: 1,
        robot: params.clone(),
        record,
        ..RunSettings::default()
    };
    settings.validate()?;
    let mut robot = source.simulated(params.clone())?;
    let mut run = settings.run_message(robot.kind(), Mode::Replay);
    if let Some(observation) = robot.observation() {
        observation.write_to(&mut run);
    }
    let mut recorder = create_record(
        &options.path,
        options.overwrite,
        &run,
        run_metadata(&run, &options.command),
    )?;
    recorder.set_sync(options.sync);
    recorder.write_robot(0, &robot.description())?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.control.threads.max(1))
        .build()
        .map_err(|source| RunError::Threads {
            threads: options.control.threads,
            source,
        })?;
    let schedules: Vec<ValveSchedule> = source.trials.iter().map(|t| t.schedule.clone()).collect();
    let kind = robot.fitness_kind();
    let mut failed = 0;
    let mut done = 0;
    let mut no_retries = |_: usize, _: u32, _: &_, _: bool| Ok::<(), RunError>(());
    let written = run_in_order(
        &mut robot,
        &schedules,
        &pool,
        Retries {
            limit: 0,
            failed: &mut no_retries,
        },
        options.control.stop.flag(),
        |index, result| {
            let trial = &source.trials[index];
            let result: TrialResult = result.map_err(|err| err.into_failure(kind));
            failed += usize::from(result.is_err());
            recorder.write_evaluation(&EvaluationEntry {
                start_ns: index as u64 * nonaped_schemas::contract::TRIAL_NS,
                evaluation_id: trial.evaluation.id,
                genome: &trial.genome,
                schedule: &trial.schedule,
                result: &result,
                attempt: 1,
            })?;
            done += 1;
            on_trial(index);
            Ok(())
        },
    );
    let finished = recorder.finish();
    written?;
    let (_, stats) = finished?;
    if done < source.trials.len() {
        return Err(RunError::Stopped {
            path: options.path.clone(),
            source: Box::new(RunError::Interrupted {
                evaluations: done as u64,
            }),
        });
    }
    Ok(Replayed {
        trials: done,
        failed,
        stats,
    })
}
