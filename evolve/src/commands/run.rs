//! `evolve --record run.mcap`: the paper's experiment in simulation, or the
//! rest of a recorded run (`--resume`).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::{HumanBytes, ProgressBar, ProgressDrawTarget, ProgressStyle};
use nonaped_capture::camera::CameraConfig;
use nonaped_capture::camera::source::CameraSpec;
use nonaped_capture::client::{HardwareRobot, LinkOptions};
use nonaped_capture::link::read_token;
use nonaped_capture::robot::Robot;
use nonaped_capture::sim::SimRobot;
use nonaped_evolve::resume::ResumeOptions;
use nonaped_evolve::run::{GenerationProgress, Progress, RunControl, RunError, Stop};
use nonaped_evolve::session::{RecordOptions, Recorded, RunPlan, record_run};
use nonaped_schemas::Completion;
use nonaped_schemas::params::RobotParams;
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

use crate::cli::RunArgs;

pub fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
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
    let resume_command = resume_command(&args, &path, plan.settings.generations);
    let session = Session {
        path,
        overwrite: args.force,
        threads,
        retries: args.retries,
        sync: !args.no_sync,
        resume_command,
    };
    Ok(match record(plan, robot.as_mut(), &session)? {
        Ended::Done { damaged: false } => ExitCode::SUCCESS,
        Ended::Done { damaged: true } => ExitCode::from(3),
        Ended::Stopped(signal) => signal_exit(signal),
    })
}

/// How a run is recorded, besides its plan and robot.
pub(super) struct Session {
    pub path: PathBuf,
    pub overwrite: bool,
    pub threads: usize,
    pub retries: u32,
    pub sync: bool,
    /// What the user runs to go on after a stop.
    pub resume_command: String,
}

/// How a recorded run ended (errors aside).
pub(super) enum Ended {
    /// All of it; `damaged`: it resumed a damaged record.
    Done { damaged: bool },
    /// Stopped by this signal, the record finished.
    Stopped(i32),
}

/// Records `plan` on `robot` as `session` says, with progress on stderr,
/// the summary on stdout, and Ctrl-C / SIGTERM handled (see `evolve --help`).
pub(super) fn record(
    plan: RunPlan,
    robot: &mut dyn Robot,
    session: &Session,
) -> anyhow::Result<Ended> {
    let path = &session.path;
    let stop = Stop::default();
    let resume_command = &session.resume_command;
    let signal = watch_signals(stop.clone(), resume_command.clone())?;
    let options = RecordOptions {
        path: path.clone(),
        overwrite: session.overwrite,
        command: super::command_line(),
        control: RunControl {
            threads: session.threads,
            retries: session.retries,
            stop,
        },
        sync: session.sync,
    };
    let damaged = plan
        .resumed
        .as_ref()
        .is_some_and(|r| matches!(r.completion, Completion::Damaged { .. }));
    let mut display = Display::new(&plan);
    if robot.fitness_kind() == nonaped_schemas::proto::FitnessKind::MarkerDisplacementPx {
        display.unit = "px";
    }
    let result = record_run(plan, robot, &options, &mut |p| display.show(p));
    display.bar.finish_and_clear();
    match result {
        Ok(recorded) => {
            print_summary(&recorded, &display, path, session.threads);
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
            let signal = signal.load(Ordering::SeqCst);
            eprintln!(
                "{}: {source}; {} is finished and holds them all.\nresume with: {resume_command}",
                signal_name(signal),
                path.display()
            );
            Ok(Ended::Stopped(signal))
        }
        Err(err) => Err(err.into()),
    }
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

/// The process's one signal watcher: a run's stop is requested by the first
/// SIGINT or SIGTERM, even one that came before the run began (a study task
/// running its runs one after another stops at the one in hand).
struct SignalWatch {
    /// The first signal's number, or 0.
    first: AtomicI32,
    /// The run in hand: its stop and the command that resumes it.
    current: Mutex<(Stop, String)>,
}

static SIGNALS: OnceLock<SignalWatch> = OnceLock::new();

/// Watches for signals (once a process) on behalf of the run about to start.
/// The first signal stops it; a second exits at once.
fn watch_signals(stop: Stop, resume_command: String) -> anyhow::Result<&'static AtomicI32> {
    if SIGNALS.get().is_none() {
        let mut signals = Signals::new([SIGINT, SIGTERM])?;
        let watch = SIGNALS.get_or_init(|| SignalWatch {
            first: AtomicI32::new(0),
            current: Mutex::new((Stop::default(), String::new())),
        });
        std::thread::Builder::new()
            .name("evolve-signals".into())
            .spawn(move || {
                for signal in signals.forever() {
                    let (stop, resume_command) = watch
                        .current
                        .lock()
                        .map(|c| c.clone())
                        .unwrap_or_default();
                    if watch
                        .first
                        .compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst)
                        .is_ok()
                    {
                        stop.request();
                        eprintln!(
                            "\n{}: finishing the trials in flight and the record ({} again stops at once)",
                            signal_name(signal),
                            signal_name(signal)
                        );
                    } else {
                        // Every evaluation recorded is on disk already.
                        eprintln!(
                            "\n{}: stopped at once; the record holds every evaluation before.\nresume with: {resume_command}",
                            signal_name(signal)
                        );
                        std::process::exit(128 + signal);
                    }
                }
            })?;
    }
    let watch = SIGNALS.get().expect("initialised above");
    if let Ok(mut current) = watch.current.lock() {
        *current = (stop.clone(), resume_command);
    }
    if watch.first.load(Ordering::SeqCst) != 0 {
        stop.request();
    }
    Ok(&watch.first)
}

/// The first SIGINT or SIGTERM this process was sent, or 0.
pub(super) fn signal_seen() -> i32 {
    SIGNALS.get().map_or(0, |w| w.first.load(Ordering::SeqCst))
}

/// The exit code of a process stopped by `signal`: 128 + its number.
pub(super) fn signal_exit(signal: i32) -> ExitCode {
    ExitCode::from(128 + signal.clamp(0, 127) as u8)
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        _ => "signal",
    }
}

/// The robot `--robot` names. A daemon's robot parameters become the run's.
fn robot(args: &RunArgs, plan: &mut RunPlan) -> anyhow::Result<Box<dyn Robot>> {
    if args.robot == "sim" {
        return Ok(Box::new(SimRobot::new(plan.settings.robot.clone())?));
    }
    if !args.robot.starts_with("grpc://") && !args.robot.starts_with("grpcs://") {
        anyhow::bail!(
            "--robot {:?}: use sim, grpc://HOST:PORT or grpcs://HOST:PORT (TLS)",
            args.robot
        );
    }
    let Some(token_file) = &args.token_file else {
        anyhow::bail!(
            "--robot {} needs --token-file FILE: the daemon's token",
            args.robot
        );
    };
    let token = read_token(token_file).map_err(anyhow::Error::msg)?;
    let camera: CameraSpec = args.camera.parse().map_err(anyhow::Error::msg)?;
    let camera_config = match &args.camera_config {
        Some(path) => CameraConfig::from_toml_file(path)?,
        None => CameraConfig::default(),
    };
    let mut robot = HardwareRobot::connect(LinkOptions {
        url: args.robot.clone(),
        tls_ca: args.tls_ca.clone(),
        token,
        camera,
        camera_config,
        client: format!("evolve on {}", hostname()),
        // Long enough for the session of a killed run to lapse.
        wait_in_use: Duration::from_secs(15),
    })?;
    let hello = robot.hello();
    if let Some(abort) = &hello.last_abort {
        eprintln!(
            "note: the robot aborted its last trial (for another client, {} steps in): {}",
            abort.steps, abort.detail
        );
    }
    if !hello.robot_parameters_toml.is_empty() {
        plan.settings.robot = RobotParams::from_toml_str(&hello.robot_parameters_toml)?;
    }
    if std::io::stdin().is_terminal() {
        robot.on_edge = Some(Box::new(|message: &str| {
            eprintln!(
                "\n{message}: carry the robot back to the middle of the cage and press Enter"
            );
            let mut line = String::new();
            let _ = std::io::stdin().read_line(&mut line);
        }));
    }
    Ok(Box::new(robot))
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

/// Progress on stderr: a bar on a terminal, a line a generation otherwise.
struct Display {
    bar: ProgressBar,
    interactive: bool,
    started: Instant,
    evaluations_before: u64,
    /// Evaluations the run will have done when it ends (about: a
    /// generation evaluates the slots its breeding replaced).
    evaluations_left: u64,
    failures: u64,
    /// The fitness's unit: m (simulation) or px (camera).
    unit: &'static str,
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
            evaluations_left: plan.state.evaluations()
                + u64::from(
                    plan.settings
                        .generations
                        .saturating_sub(plan.state.next_generation()),
                ) * (2 * plan.settings.ga.pairs_per_generation as u64)
                    .min(plan.settings.ga.population_size as u64),
            failures: 0,
            unit: "m",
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
                fitness,
                max_lateness_ns,
            } => {
                let message = format!(
                    "trial {done}/{of} of generation {}, {}{:.1} evaluations/s",
                    generation + 1,
                    self.best,
                    self.rate(*evaluations)
                );
                // A hardware trial takes seconds: a line each, with its
                // lateness and the time left.
                if let Some(late) = max_lateness_ns {
                    let done_now = (*evaluations - self.evaluations_before) as f64;
                    let left = self.evaluations_left.saturating_sub(*evaluations) as f64;
                    let eta = self.started.elapsed().as_secs_f64() / done_now.max(1.0) * left;
                    self.bar.suspend(|| {
                        eprintln!(
                            "generation {} trial {done}/{of}: fitness {fitness:.1}, latest step {:.2} ms late, {} failed attempts so far, about {} left",
                            generation + 1,
                            *late as f64 / 1e6,
                            self.failures,
                            format_duration(eta)
                        )
                    });
                }
                self.bar.set_message(message);
            }
            Progress::Attempt {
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
            Progress::Generation(progress) => self.generation(progress),
        }
    }

    fn generation(&mut self, progress: &GenerationProgress) {
        self.best = format!(
            "best {:.4} {} (genome {}), ",
            progress.best_fitness, self.unit, progress.best_genome_id
        );
        self.bar.set_position(u64::from(progress.generation + 1));
        let message = format!(
            "{} evaluations, best {:.4} {} (genome {}), {:.1} evaluations/s",
            progress.evaluations,
            progress.best_fitness,
            self.unit,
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
fn print_summary(recorded: &Recorded, display: &Display, path: &Path, threads: usize) {
    let summary = &recorded.summary;
    let elapsed = display.started.elapsed().as_secs_f64();
    println!("generations:   {}", summary.generations);
    println!(
        "evaluations:   {} in {elapsed:.1} s ({:.1} evaluations/s, {threads} thread{})",
        summary.evaluations,
        display.rate(summary.evaluations),
        if threads == 1 { "" } else { "s" }
    );
    println!(
        "best fitness:  {:.4} {} (genome {}, cycle period {})",
        summary.best_fitness,
        display.unit,
        summary.best_genome_id,
        summary.best_genome.cycle_period()
    );
    println!("best genome:   {}", summary.best_genome.to_json_string());
    let stats = &recorded.stats;
    let syncs = if stats.syncs > 0 {
        format!(
            "; synced to disk {} times, {:.2} s in all",
            stats.syncs,
            stats.sync_ns as f64 / 1e9
        )
    } else {
        String::new()
    };
    println!(
        "record:        {} ({}{syncs})",
        path.display(),
        HumanBytes(stats.bytes)
    );
}
