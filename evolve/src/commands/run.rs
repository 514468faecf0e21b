//! `evolve --record run.mcap`: the paper's experiment in simulation, or the
//! rest of a recorded run (`--resume`).

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use nonaped_capture::client::OperatorPrompt;
use nonaped_capture::robot::Robot;
use nonaped_evolve::calibrate::WallTrials;
use nonaped_evolve::resume::ResumeOptions;
use nonaped_evolve::robots::{RobotOptions, connect};
use nonaped_evolve::run_loop::{RunControl, RunError, Stop};
use nonaped_evolve::session::{RecordOptions, RunPlan, record_run};
use nonaped_evolve::settings::{MeasuredParam, ModelSettings};
use nonaped_evolve::signals;
use nonaped_schemas::Completion;
use nonaped_schemas::contract::fitness_unit;

use super::report::Reporter;
use crate::cli::{ProgressFormat, RunArgs};

pub fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let threads = super::threads(args.threads)?;
    if args.resume.is_some() && args.settings.pose_grid_bits.is_some() {
        anyhow::bail!(
            "--pose-grid-bits cannot change with --resume: a resumed run keeps its record's pose grid"
        );
    }
    let (mut plan, path) = match (&args.resume, &args.record) {
        (Some(from), record) => match resume(from, &args) {
            Ok(plan) => (plan, record.clone().unwrap_or_else(|| from.clone())),
            // A run already done: nothing to do is no failure (a scheduler
            // that requeues a task resumes it blindly).
            Err(err)
                if matches!(
                    err.downcast_ref::<RunError>(),
                    Some(RunError::AlreadyRan { .. })
                ) =>
            {
                eprintln!("nothing to do: {err}");
                return Ok(ExitCode::SUCCESS);
            }
            Err(err) => return Err(err),
        },
        (None, Some(record)) => (
            RunPlan::new(super::settings(&args.settings)?),
            record.clone(),
        ),
        (None, None) => anyhow::bail!(
            "missing --record PATH (the MCAP record to write) or --resume RUN.mcap (see evolve --help)"
        ),
    };
    let mut robot = robot(&args, &mut plan)?;
    if args.model.model_assisted {
        plan = model_assisted(&args, plan, robot.as_ref())?;
    }
    let resume_command = resume_command(&args, &path, plan.settings.generations);
    let options = RecordOptions {
        path,
        overwrite: args.force,
        command: super::command_line(),
        control: RunControl {
            threads,
            retries: args.retries,
            stop: Stop::default(),
            record: None,
        },
        sync: !args.no_sync,
    };
    Ok(
        match record(
            plan,
            robot.as_mut(),
            &options,
            &resume_command,
            args.progress,
        )? {
            Ended::Done { damaged: false } => ExitCode::SUCCESS,
            Ended::Done { damaged: true } => ExitCode::from(3),
            Ended::Stopped(signal) => signals::exit_code(signal),
        },
    )
}

/// How a recorded run ended (errors aside).
pub(super) enum Ended {
    /// All of it; `damaged`: it resumed a damaged record.
    Done { damaged: bool },
    /// Stopped by this signal, the record finished.
    Stopped(i32),
}

/// Records `plan` on `robot` as `options` say, with progress on stderr (or
/// as JSON events on stdout), the summary on stdout, and Ctrl-C / SIGTERM
/// handled (see `evolve --help`): the process's signal watcher is armed
/// with this run's stop and `resume_command`.
pub(super) fn record(
    plan: RunPlan,
    robot: &mut dyn Robot,
    options: &RecordOptions,
    resume_command: &str,
    format: ProgressFormat,
) -> anyhow::Result<Ended> {
    let watch = signals::watch()?;
    watch.arm(&options.control.stop, resume_command);
    let damaged = plan
        .resumed
        .as_ref()
        .is_some_and(|r| matches!(r.completion, Completion::Damaged { .. }));
    let unit = fitness_unit(robot.fitness_kind());
    let mut reporter = Reporter::new(format, &plan, &options.path, unit);
    let result = record_run(plan, robot, options, &mut |p| reporter.progress(p));
    reporter.clear();
    match result {
        Ok(recorded) => {
            reporter.finished(&recorded, options.control.threads);
            if damaged {
                eprintln!(
                    "warning: the record resumed was damaged; what followed the damage was lost and run again"
                );
            }
            Ok(Ended::Done { damaged })
        }
        Err(RunError::Stopped { path, source })
            if matches!(*source, RunError::Interrupted { .. }) =>
        {
            let signal = watch.first();
            eprintln!(
                "{}: {source}; {} is finished and holds them all.\nresume with: {resume_command}",
                signals::signal_name(signal),
                path.display()
            );
            reporter.stopped(signal, resume_command);
            Ok(Ended::Stopped(signal))
        }
        Err(err) => Err(err.into()),
    }
}

/// A new run's plan made model-assisted: the budget its generations, the
/// models' parameters in boxes around the robot's (known once it is
/// connected), one trial a generation.
fn model_assisted(args: &RunArgs, plan: RunPlan, robot: &dyn Robot) -> anyhow::Result<RunPlan> {
    if robot.observation().is_none() {
        anyhow::bail!(
            "--model-assisted evolves on a robot (--robot grpc://HOST:PORT): its models are fitted to what the robot measured; in simulation every trial is cheap and the paper's GA is the run"
        );
    }
    if args.settings.generations.is_some() {
        anyhow::bail!(
            "--model-assisted runs --hardware-budget trials, one a generation: leave out --generations"
        );
    }
    let mut settings = plan.settings;
    // As `evolve calibrate --measured` and `--param`: the default boxes
    // are around the measured values, which are not fitted.
    let (_, measured, knobs) = super::calibrate::measured_and_fitted(
        ["--model-measured", "--model-param"],
        &args.model.model_measured,
        &args.model.model_params,
        settings.robot.clone(),
    )?;
    let measured = measured
        .into_iter()
        .map(|m| MeasuredParam {
            key: m.key,
            value: m.value,
        })
        .collect();
    let m = &args.model;
    settings.generations = m.hardware_budget;
    settings.model = Some(ModelSettings {
        initial_trials: m.initial_trials,
        ensemble: m.ensemble,
        parameters: knobs,
        calibration_evaluations: m.model_evaluations,
        refit_evaluations: m.model_refit_evaluations,
        model_generations: m.model_generations,
        kappa: m.kappa,
        measured,
        carry_population: !m.model_fresh_ga,
        censor_near_walls: m.model_near_walls == WallTrials::Censor,
        simulate_near_walls: m.model_near_walls == WallTrials::Simulate,
    });
    settings.validate()?;
    Ok(RunPlan {
        metadata: plan.metadata,
        ..RunPlan::new(settings)
    })
}

/// The command that resumes the run recorded at `path`, as this one was
/// asked for: its robot named again.
fn resume_command(args: &RunArgs, path: &Path, generations: u32) -> String {
    let mut words = vec!["evolve".to_owned(), "--resume".to_owned(), quote(path)];
    if args.settings.generations.is_some() {
        words.push(format!("--generations {generations}"));
    }
    if args.robot != "sim" {
        words.push(format!("--robot {}", args.robot));
        if let Some(token) = &args.token_file {
            words.push(format!("--token-file {}", quote(token)));
        }
        if let Some(ca) = &args.tls_ca {
            words.push(format!("--tls-ca {}", quote(ca)));
        }
        words.push(format!("--camera {}", args.camera));
        if let Some(config) = &args.camera_config {
            words.push(format!("--camera-config {}", quote(config)));
        }
        if let Some(hz) = args.camera_track {
            words.push(format!("--camera-track {hz}"));
        }
    }
    if args.allow_different {
        words.push("--allow-different".to_owned());
    }
    words.join(" ")
}

/// A path as a shell word.
pub(super) fn quote(path: &Path) -> String {
    let text = path.display().to_string();
    if text
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_./=:+@%".contains(c))
    {
        text
    } else {
        format!("'{}'", text.replace('\'', "'\\''"))
    }
}

/// The robot `--robot` names. A daemon's robot parameters become the run's.
fn robot(args: &RunArgs, plan: &mut RunPlan) -> anyhow::Result<Box<dyn Robot>> {
    let options = RobotOptions {
        robot: args.robot.clone(),
        token_file: args.token_file.clone(),
        tls_ca: args.tls_ca.clone(),
        camera: args.camera.clone(),
        camera_config: args.camera_config.clone(),
        camera_track_hz: args.camera_track,
    };
    // On a terminal, the operator carries the robot back from the edge.
    let on_edge: Option<OperatorPrompt> = std::io::stdin().is_terminal().then(|| {
        Box::new(|message: &str| {
            eprintln!(
                "\n{message}: carry the robot back to the middle of the cage and press Enter"
            );
            let mut line = String::new();
            let _ = std::io::stdin().read_line(&mut line);
        }) as OperatorPrompt
    });
    let client = format!("evolve on {}", hostname());
    let (robot, hello) = connect(&options, plan, &client, on_edge)?;
    if let Some(abort) = hello.as_ref().and_then(|h| h.last_abort.as_ref()) {
        eprintln!(
            "note: the robot aborted its last trial (for another client, {} steps in): {}",
            abort.steps, abort.detail
        );
    }
    Ok(robot)
}

fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_else(|_| "this host".to_owned())
}

/// The plan that goes on with the run recorded in `from`, with a warning
/// when that record was not read whole.
fn resume(from: &Path, args: &RunArgs) -> anyhow::Result<RunPlan> {
    let stale = nonaped_evolve::session::remove_stale_resume(from).with_context(|| {
        format!(
            "cannot remove {}, left by a resume that was stopped",
            nonaped_evolve::session::resume_temp_path(from).display()
        )
    })?;
    if stale {
        eprintln!(
            "note: removed {}, the copy a resume stopped before it was done left behind ({} is whole)",
            nonaped_evolve::session::resume_temp_path(from).display(),
            from.display()
        );
    }
    let options = ResumeOptions {
        generations: args.settings.generations,
        allow_different: args.allow_different,
    };
    let plan = RunPlan::resume(from, &options)?;
    let Some(resumption) = &plan.resumed else {
        return Ok(plan);
    };
    let generation = plan.state.next_generation() + 1;
    match &resumption.completion {
        Completion::Finished => {}
        Completion::Truncated { offset } => eprintln!(
            "note: {} was not finished by its writer (killed?); read up to byte {offset}",
            from.display(),
        ),
        damaged @ Completion::Damaged { .. } => {
            eprintln!("warning: {} is {damaged}", from.display())
        }
    }
    eprintln!(
        "resuming generation {generation}: {} evaluations on record ({} of this generation, taken as they are), {} to run",
        resumption.recorded,
        resumption.reused,
        plan.state.population_size() - plan.state.evaluated_slots()
    );
    Ok(plan)
}
