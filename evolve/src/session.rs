//! A session: one invocation's stint on a run's record, start to finish —
//! what to run ([`RunPlan`]: a new run, or the rest of a recorded one),
//! creating the record with its metadata and `/run` (or copying the one
//! resumed), evolving, and finishing the file (also when the run fails, so
//! that what was evaluated reads back). A run killed and resumed twice took
//! three sessions; the record's timing (`RunTiming`) adds up the wall-clock
//! time of those that finished it and counts them (`sessions`). `evolve`,
//! the tests and the benchmarks all record runs through here. (The robot
//! daemon's "session", on the wire and in its configuration, is its lease
//! to one client: `capture::daemon::service`.)

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use nonaped_capture::robot::Robot;
use nonaped_capture::sim::SimRobot;
use nonaped_schemas::contract::{Genome, RunTiming, TIMING_METADATA_NAME, TrialResult};
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::{EvaluationEntry, RecordError, Recorder, RecorderStats, proto};

use crate::resume::{ResumeOptions, Resumption};
use crate::run_loop::{Progress, RunControl, RunError, RunSummary, evolve_from};
use crate::settings::{Mode, RecordSettings, RunSettings, run_metadata};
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
    /// The record this plan continues.
    pub resumed: Option<Resumption>,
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

    /// The rest of the run recorded in `record` (finished, stopped or cut
    /// off at any byte), with its seed, GA settings and robot parameters:
    /// from its last checkpoint, with every evaluation recorded after it
    /// taken as it is (see [`crate::resume`]).
    pub fn resume(record: &Path, options: &ResumeOptions) -> Result<RunPlan, RunError> {
        let (settings, state, resumption) = crate::resume::read(record, options)?;
        Ok(RunPlan {
            settings,
            state,
            mode: Mode::Resume,
            metadata: BTreeMap::new(),
            resumed: Some(resumption),
        })
    }
}

/// Where and how a run is recorded.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The record. A resumed run given its own record is resumed in place.
    pub path: PathBuf,
    /// Replace an existing file.
    pub overwrite: bool,
    /// The command line, for the metadata.
    pub command: String,
    /// Threads, retries and the stop request; none changes the results.
    pub control: RunControl,
    /// Sync the record to disk after every evaluation (the default).
    pub sync: bool,
}

impl RecordOptions {
    /// Recording to `path` with `threads` threads, syncing, no overwrite.
    pub fn new(path: &Path, threads: usize, command: &str) -> RecordOptions {
        RecordOptions {
            path: path.to_owned(),
            overwrite: false,
            command: command.to_owned(),
            control: RunControl::new(threads),
            sync: true,
        }
    }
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

/// The temporary file a record is resumed into, beside it, before it
/// replaces it.
pub fn resume_temp_path(record: &Path) -> PathBuf {
    let name = record
        .file_name()
        .map_or_else(|| "record".into(), |n| n.to_string_lossy().into_owned());
    record.with_file_name(format!(".{name}.resuming"))
}

/// Removes the temporary copy a resume of `record` in place leaves when
/// it is killed before renaming it over the record (the record itself is
/// whole: it is never written to). Whether there was one.
pub fn remove_stale_resume(record: &Path) -> std::io::Result<bool> {
    match std::fs::remove_file(resume_temp_path(record)) {
        Ok(()) => Ok(true),
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(err) => Err(err),
    }
}

/// Runs `plan` on `robot` and records it to `options.path`. If the run
/// fails or is stopped, the record is finished all the same, holding every
/// evaluation before the failure.
///
/// A resumed run is recorded whole: the resumed record's readable part is
/// copied, then the run goes on. Resumed in place (`options.path` is the
/// resumed record), the copy is written to a temporary file beside it,
/// synced, and renamed over it before the run goes on, so that the record
/// is never modified and, at every moment, the file at its path is a
/// record holding at least what it held.
pub fn record_run(
    mut plan: RunPlan,
    robot: &mut dyn Robot,
    options: &RecordOptions,
    on_progress: &mut dyn FnMut(&Progress),
) -> Result<Recorded, RunError> {
    plan.settings.validate()?;
    if let Some(resumption) = plan.resumed.as_mut() {
        resumption.check(robot, &plan.settings)?;
    }
    let mut recorder = match &plan.resumed {
        None => {
            let mut run = plan.settings.run_message(robot.kind(), plan.mode);
            if let Some(observation) = robot.observation() {
                observation.write_to(&mut run);
            }
            run.cage = robot.cage();
            let mut metadata = run_metadata(&run, &options.command);
            metadata.extend(plan.metadata);
            create_record(&options.path, options.overwrite, &run, metadata)?
        }
        Some(resumption) => continue_record(resumption, &plan, options)?,
    };
    recorder.set_sync(options.sync);
    let earlier = plan.resumed.as_ref().and_then(|r| r.timing);
    let started = std::time::Instant::now();
    let control = RunControl {
        record: Some(options.path.clone()),
        ..options.control.clone()
    };
    let result = evolve_from(
        plan.state,
        &plan.settings,
        robot,
        &mut recorder,
        &control,
        on_progress,
    );
    // How long the run took: this session and those before it.
    let session_s = started.elapsed().as_secs_f64();
    let timing = RunTiming {
        wall_time_s: earlier.map_or(0.0, |t| t.wall_time_s) + session_s,
        sessions: earlier.map_or(0, |t| t.sessions) + 1,
    };
    let timed = recorder.write_metadata(
        TIMING_METADATA_NAME,
        &timing.to_metadata(session_s, options.control.threads),
    );
    let finished = match (timed, recorder.finish()) {
        (Err(err), Ok(_)) => Err(err),
        (_, finished) => finished,
    };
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

/// The record a resumed run goes on in, holding the resumed record's
/// readable part: `options.path`, or, in place, the temporary copy renamed
/// over the resumed record.
fn continue_record(
    resumption: &Resumption,
    plan: &RunPlan,
    options: &RecordOptions,
) -> Result<Recorder<BufWriter<File>>, RunError> {
    let in_place = same_file(&resumption.source, &options.path);
    let (path, overwrite) = if in_place {
        (resume_temp_path(&resumption.source), true)
    } else {
        (options.path.clone(), options.overwrite)
    };
    let mut metadata = resumption.metadata(plan.state.next_generation(), &options.command);
    metadata.extend(plan.metadata.clone());
    let mut recorder = Recorder::create(&path, overwrite, &metadata)?;
    recorder.set_sync(options.sync);
    let copied = resumption
        .copy_to(&mut recorder)
        .and_then(|_| Ok(recorder.flush()?));
    if let Err(err) = copied {
        drop(recorder);
        if in_place {
            let _ = std::fs::remove_file(&path);
        }
        return Err(err);
    }
    if in_place {
        let io = |source: std::io::Error| RecordError::Create {
            path: resumption.source.clone(),
            source,
        };
        std::fs::rename(&path, &resumption.source).map_err(io)?;
        // The rename itself on disk: sync the directory.
        let dir = match resumption.source.parent() {
            Some(dir) if !dir.as_os_str().is_empty() => dir.to_owned(),
            _ => PathBuf::from("."),
        };
        if options.sync {
            File::open(&dir).and_then(|d| d.sync_all()).map_err(io)?;
        }
    }
    Ok(recorder)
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
        overwrite,
        ..RecordOptions::new(path, threads, "record_sim_run")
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
/// it as a run records an evaluation (genome and evaluation id 1), its
/// poses kept as `record` says.
pub fn record_replay(
    genome: &Genome,
    params: &RobotParams,
    record: RecordSettings,
    path: &Path,
    overwrite: bool,
    command: &str,
) -> Result<(proto::Evaluation, RecorderStats), RunError> {
    let settings = RunSettings {
        seed: 0,
        generations: 1,
        robot: params.clone(),
        record,
        ..RunSettings::default()
    };
    settings.validate()?;
    let mut robot = SimRobot::new(params.clone())?;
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
