//! A run and its record, start to finish: what to run ([`RunPlan`]: a new
//! run, or the rest of a recorded one), creating the record with its
//! metadata and `/run`, evolving, and finishing the file (also when the run
//! fails, so that what was evaluated reads back). `evolve`, the tests and
//! the benchmarks all record runs through here.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use nonaped_capture::params::RobotParams;
use nonaped_capture::robot::Robot;
use nonaped_capture::sim::SimRobot;
use nonaped_schemas::contract::{Genome, TrialResult};
use nonaped_schemas::{
    Completion, EvaluationEntry, RecordError, RecordEvent, RecordStream, Recorder, RecorderStats,
    StreamOptions, proto,
};

use crate::run::{Progress, RunError, RunSummary, evolve_from};
use crate::settings::{Mode, RunSettings, run_metadata};
use crate::state::RunState;

/// What to run: settings, the state to start from, and what the record
/// says of it.
#[derive(Debug, Clone)]
pub struct RunPlan {
    pub settings: RunSettings,
    pub state: RunState,
    pub mode: Mode,
    /// Added to the record's metadata.
    pub metadata: BTreeMap<String, String>,
    /// The record this plan continues, and how that record ended.
    pub resumed: Option<(PathBuf, Completion)>,
}

impl RunPlan {
    /// A run from its first generation.
    pub fn new(settings: RunSettings) -> RunPlan {
        RunPlan {
            state: RunState::new(&settings),
            settings,
            mode: Mode::Evolve,
            metadata: BTreeMap::new(),
            resumed: None,
        }
    }

    /// The rest of the simulated run recorded in `record` (finished or cut
    /// off), from its last checkpoint, with its seed, GA settings and robot
    /// parameters; `generations` asks for another number of generations
    /// than the run was asked for.
    pub fn resume(record: &Path, generations: Option<u32>) -> Result<RunPlan, RunError> {
        let mut stream = RecordStream::open(record, StreamOptions::SUMMARY)?;
        let run = stream.run().clone();
        if run.robot_kind() != proto::RobotKind::Sim {
            return Err(RunError::Resume(format!(
                "{} is not a simulated run; only simulated runs can be resumed here",
                record.display()
            )));
        }
        let mut checkpoint = None;
        for event in stream.by_ref() {
            if let RecordEvent::Checkpoint(found) = event {
                checkpoint = Some(found);
            }
        }
        let completion = stream.into_end().completion;
        let Some(checkpoint) = checkpoint else {
            return Err(RunError::Resume(format!(
                "{} holds no checkpoint: the run stopped before its first generation ended; start it again with --seed {}",
                record.display(),
                run.seed
            )));
        };
        let mut settings = RunSettings::from_run(&run)?;
        if let Some(generations) = generations {
            settings.generations = generations;
        }
        if checkpoint.next_generation >= settings.generations {
            return Err(RunError::Resume(format!(
                "{} already ran all {} generations; pass --generations N (more than {}) to go on",
                record.display(),
                settings.generations,
                checkpoint.next_generation
            )));
        }
        let state = RunState::from_checkpoint(&checkpoint)?;
        let metadata = BTreeMap::from([
            ("resumed_from".to_owned(), record.display().to_string()),
            (
                "resumed_at_generation".to_owned(),
                state.next_generation().to_string(),
            ),
        ]);
        Ok(RunPlan {
            settings,
            state,
            mode: Mode::Resume,
            metadata,
            resumed: Some((record.to_owned(), completion)),
        })
    }
}

/// Where and how a run is recorded.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub path: PathBuf,
    /// Replace an existing file.
    pub overwrite: bool,
    /// Threads evaluating trials; results do not depend on it.
    pub threads: usize,
    /// The command line, for the metadata.
    pub command: String,
    /// Failed attempts at a hardware trial before the run stops.
    pub retries: u32,
}

/// What a recorded run came to.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    pub summary: RunSummary,
    pub stats: RecorderStats,
}

/// Creates a record for `run`: the metadata record and `/run`.
pub fn create_record(
    path: &Path,
    overwrite: bool,
    run: &proto::Run,
    metadata: BTreeMap<String, String>,
) -> Result<Recorder<BufWriter<File>>, RecordError> {
    let mut recorder = Recorder::create(path, overwrite, &metadata)?;
    recorder.write_run(run)?;
    Ok(recorder)
}

/// Runs `plan` on `robot` and records it to `options.path`. If the run
/// fails, the record is finished all the same, holding every evaluation
/// before the failure.
pub fn record_run(
    plan: RunPlan,
    robot: &mut dyn Robot,
    options: &RecordOptions,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<Recorded, RunError> {
    if let Some((source, _)) = &plan.resumed
        && same_file(source, &options.path)
    {
        return Err(RunError::Resume(
            "--resume and --record name the same file; write the rest of the run to a new record"
                .to_owned(),
        ));
    }
    plan.settings.validate()?;
    let run = plan.settings.run_message(robot.kind(), plan.mode);
    let mut metadata = run_metadata(&run, &options.command);
    metadata.extend(plan.metadata);
    let mut recorder = create_record(&options.path, options.overwrite, &run, metadata)?;
    let result = evolve_from(
        plan.state,
        &plan.settings,
        robot,
        &mut recorder,
        (options.threads, options.retries),
        on_progress,
    );
    let finished = recorder.finish();
    match (result, finished) {
        (Ok(summary), Ok((_, stats))) => Ok(Recorded { summary, stats }),
        (Ok(_), Err(err)) => Err(err.into()),
        (Err(err), Ok(_)) => Err(RunError::Stopped {
            path: options.path.clone(),
            source: Box::new(err),
        }),
        (Err(err), Err(finish)) => Err(RunError::Unfinished {
            path: options.path.clone(),
            finish,
            source: Box::new(err),
        }),
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    a == b
        || matches!(
            (a.canonicalize(), b.canonicalize()),
            (Ok(a), Ok(b)) if a == b
        )
}

/// Runs `settings` on the simulated robot they describe and records the
/// run to `path` (an existing file is refused unless `overwrite`): what
/// `evolve --record` does, without the progress display.
pub fn record_sim_run(
    path: &Path,
    settings: &RunSettings,
    threads: usize,
    overwrite: bool,
) -> Result<RunSummary, RunError> {
    let mut robot = SimRobot::new(settings.robot.clone())?;
    let options = RecordOptions {
        path: path.to_owned(),
        overwrite,
        threads,
        command: "record_sim_run".to_owned(),
        retries: crate::run::DEFAULT_RETRIES,
    };
    let recorded = record_run(
        RunPlan::new(settings.clone()),
        &mut robot,
        &options,
        &mut |_| {},
    )?;
    Ok(recorded.summary)
}

/// Evaluates one genome on the simulated robot with `params` and records
/// it as a run records an evaluation (genome and evaluation id 1).
pub fn record_replay(
    genome: &Genome,
    params: &RobotParams,
    path: &Path,
    overwrite: bool,
    command: &str,
) -> Result<(proto::Evaluation, RecorderStats), RunError> {
    let mut robot = SimRobot::new(params.clone())?;
    let settings = RunSettings {
        seed: 0,
        generations: 1,
        robot: params.clone(),
        ..RunSettings::default()
    };
    let run = settings.run_message(robot.kind(), Mode::Replay);
    let mut recorder = create_record(path, overwrite, &run, run_metadata(&run, command))?;
    recorder.write_robot(0, &robot.description())?;
    let schedule = genome.expand();
    let kind = robot.fitness_kind();
    let result: TrialResult = robot
        .run_trial(&schedule)
        .map_err(|err| err.into_failure(kind));
    let message = proto::Genome {
        id: 1,
        origin: proto::GenomeOrigin::Given as i32,
        ..genome.to_proto()
    };
    let evaluation = recorder.write_evaluation(&EvaluationEntry {
        start_ns: 0,
        evaluation_id: 1,
        genome: &message,
        schedule: &schedule,
        result: &result,
        attempt: 1,
    })?;
    let (_, stats) = recorder.finish()?;
    Ok((evaluation, stats))
}
