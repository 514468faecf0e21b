//! Command-line definitions of `evolve`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use nonaped_schemas::contract::DEFAULT_POSE_GRID_BITS;

use nonaped_evolve::calibrate::WallTrials;

/// Evolve rhythmic open-loop gaits for the Nonaped and record every valve
/// command, sensor sample and fitness to an MCAP file.
///
/// Without a subcommand, runs the paper's experiment in simulation: a
/// population of 30 genomes, 22 pairs a generation, the top 5 shielded,
/// each genome a 210-step trial in the rapier3d model of the robot.
///
/// The first Ctrl-C (or SIGTERM) lets the trials in flight finish, finishes
/// the record and prints the command that resumes it; a second stops at
/// once (the record stays readable and resumable). Every evaluation is on
/// disk when it is recorded.
///
/// Exit codes: 0 success, 1 error, 2 bad arguments, 3 data loss (`best`
/// on a record cut off or damaged, used up to the loss; `--resume` of a
/// damaged record, whose part after the damage was run again), 130 stopped
/// by SIGINT, 143 stopped by SIGTERM.
#[derive(Debug, Parser)]
#[command(name = "evolve", version, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate again: one genome (GENOME.json), or every trial of a record
    /// (RUN.mcap, a robot's or a simulation's), recorded as a run records
    /// its trials. A robot's trials are simulated as that robot observes
    /// them (its contact sensors, its rest before the after-image), so
    /// that `analyze compare RUN.mcap REPLAY.mcap` measures the gap
    /// between the robot and the model.
    Replay(ReplayArgs),
    /// Fit robot parameters to a record (system identification): the set
    /// under which the simulation, observing each recorded trial as the
    /// record's robot did, best reproduces the distance the marker moved
    /// and the feet's contacts. CMA-ES over a box around each parameter,
    /// restarted; reports each estimate with its tolerance (two standard
    /// errors, by the loss's curvature or clustered by trial, or the
    /// restarts' spread: which parameters the data pins down), the
    /// products of powers of them the data knows best (a force over a
    /// mass, say), the disagreement before and after, and the error on
    /// trials held out of the fit. Writes a parameter file that --config
    /// takes.
    Calibrate(CalibrateArgs),
    /// Print the best genome of a record as JSON.
    Best(BestArgs),
    /// Print the settings of a run (seed, generations, GA, robot
    /// parameters) as TOML, for a file that `--settings` reads back.
    Settings(PrintSettingsArgs),
    /// A study: --runs independent runs of one set of settings (seeds
    /// --base-seed, +1, …) on local processes, one record per run in --out
    /// beside its manifest (study.toml). The same command again (or `study
    /// resume DIR`) skips finished runs and resumes interrupted ones; a
    /// directory holding another study is refused.
    Study(Box<StudyArgs>),
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct StudyArgs {
    #[command(subcommand)]
    pub action: Option<StudyAction>,
    #[command(flatten)]
    pub start: StudyStartArgs,
}

#[derive(Debug, Subcommand)]
pub enum StudyAction {
    /// Go on with the study in DIR: resume its interrupted runs, run the
    /// missing ones.
    Resume {
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// Runs at a time (default: one per core).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// List the study's runs in DIR: finished, interrupted, missing.
    Status {
        #[arg(value_name = "DIR")]
        dir: PathBuf,
    },
    /// Run one run of the study in DIR (what each local process, or a job
    /// array's task, runs): to run-<seed>.mcap.partial, resumed if there,
    /// renamed to run-<seed>.mcap when finished.
    Run(StudyRunArgs),
}

#[derive(Debug, Args)]
pub struct StudyRunArgs {
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Which run, from 0.
    #[arg(long)]
    pub index: usize,
    /// Runs this task runs: runs I·R … I·R+R−1, one after another (a job
    /// array's task of a study whose short runs are bundled).
    #[arg(long, value_name = "R", default_value_t = 1)]
    pub runs_per_task: usize,
    /// Threads evaluating its trials.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// How progress is told (as for a run; `evolve study` runs its runs
    /// with `json`, into logs/run-<seed>.jsonl).
    #[arg(long, value_enum, default_value_t = ProgressFormat::Human)]
    pub progress: ProgressFormat,
}

#[derive(Debug, Args)]
pub struct StudyStartArgs {
    /// Runs in the study.
    #[arg(long)]
    pub runs: Option<usize>,
    /// The study's directory: its manifest, records and logs.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The seed of run 0; run i has seed S + i.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub base_seed: u64,
    /// Runs at a time (default: one per core).
    #[arg(long, conflicts_with = "slurm")]
    pub jobs: Option<usize>,
    #[command(flatten)]
    pub settings: SettingsArgs,
    #[command(flatten)]
    pub slurm: SlurmArgs,
}

#[derive(Debug, Args)]
#[command(next_help_heading = "Slurm")]
pub struct SlurmArgs {
    /// Do not run the study here: write DIR/study.sbatch, a Slurm job array
    /// of it (task i runs run i: `evolve study run DIR --index i`), for a
    /// person to read, edit and submit with `sbatch DIR/study.sbatch`.
    #[arg(long)]
    pub slurm: bool,
    /// Submit it too (`sbatch --parsable`) and print the job id.
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// With --submit: submit the analysis as well (`analyze study DIR --out
    /// DIR/analysis`, from DIR/analysis.sbatch), to start once every task of
    /// the array has succeeded.
    #[arg(long = "then-analyze", requires = "submit")]
    pub then_analyze: bool,
    /// The account jobs are charged to.
    #[arg(long, requires = "slurm")]
    pub account: Option<String>,
    /// The partition (queue) to run in.
    #[arg(long, requires = "slurm")]
    pub partition: Option<String>,
    /// The time limit of one task, as Slurm writes it ([D-]HH:MM:SS). A task
    /// still running then is stopped cleanly by Slurm's SIGTERM; its run
    /// resumes when the task is submitted again.
    #[arg(long, value_name = "TIME", default_value = "04:00:00")]
    pub time: String,
    /// Memory of one task (512M, 2G).
    #[arg(long, value_name = "MEM", default_value = "1G")]
    pub mem: String,
    /// Tasks running at once (the array's % throttle).
    #[arg(long, value_name = "N", requires = "slurm")]
    pub max_parallel: Option<usize>,
    /// Runs one task runs, one after another: bundles short runs so that
    /// the cluster schedules fewer, longer tasks.
    #[arg(long, value_name = "R", default_value_t = 1)]
    pub runs_per_task: usize,
    /// CPUs of one task; its run evaluates on that many threads.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub cpus_per_task: usize,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The MCAP record to write (with --resume: write the whole run there
    /// and leave the resumed record as it is).
    #[arg(long, value_name = "PATH")]
    pub record: Option<PathBuf>,
    /// Overwrite the record if it exists.
    #[arg(long)]
    pub force: bool,
    /// Go on with the run of this record, in place: killed at any moment,
    /// stopped by Ctrl-C or finished (with --generations, to extend it).
    /// Every evaluation on the record is kept and none is run again; the
    /// result is the record the uninterrupted run writes. Takes seed, GA
    /// settings and robot parameters from the record; a hardware run needs
    /// its robot named again (--robot, --token-file, --camera).
    #[arg(long, value_name = "RUN.mcap", conflicts_with_all = [
        "settings", "seed", "config", "population", "pairs", "shielded",
        "crossover_probability", "min_mutations", "max_mutations",
    ])]
    pub resume: Option<PathBuf>,
    /// With --resume: go on although this build (its version) or the robot
    /// (its kind, parameters or description) differs from the record's;
    /// the record's metadata notes each difference.
    #[arg(long, requires = "resume")]
    pub allow_different: bool,
    /// Do not sync the record to disk after each evaluation. A kill still
    /// loses only the trials in flight; a power cut may lose more.
    #[arg(long)]
    pub no_sync: bool,
    /// Threads evaluating trials (default: all cores); results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// The robot: `sim` (the rapier3d model) or `grpc://HOST:PORT` (or
    /// `grpcs://HOST:PORT`, TLS), a robot's `capture serve` daemon or a
    /// `capture emulate`. A robot daemon's own parameters replace --config.
    #[arg(long, value_name = "sim|grpc://HOST:PORT", default_value = "sim")]
    pub robot: String,
    /// With a grpc:// robot: the file whose first line is the daemon's
    /// token (mode 600: one readable by others is refused).
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// With a grpcs:// robot (TLS): the certificate (PEM) the daemon's is
    /// signed by, or the daemon's own.
    #[arg(long, value_name = "CA.pem")]
    pub tls_ca: Option<PathBuf>,
    /// With a grpc:// robot: the overhead camera, `emulator` (the
    /// emulator's own), `dir:PATH` (the newest PNG a camera program writes
    /// there) or `v4l2:/dev/videoN`.
    #[arg(long, value_name = "CAMERA", default_value = "emulator")]
    pub camera: String,
    /// The camera's calibration: the cage's corners in pixels and the
    /// marker's size (TOML; defaults fit the emulator's camera).
    #[arg(long, value_name = "CAMERA.toml")]
    pub camera_config: Option<PathBuf>,
    /// With a grpc:// robot: follow the marker during each trial at HZ,
    /// recorded on /camera/marker (CAMERA_PHASE_DURING, with its trial
    /// time; no image kept), beside the before and after images that score
    /// the fitness. The emulator's camera projects the marker's path; a
    /// v4l2: camera's frames are tracked.
    #[arg(long, value_name = "HZ")]
    pub camera_track: Option<f64>,
    /// Failed attempts at a hardware trial (link lost, marker not found)
    /// tried again before the run stops, resumable.
    #[arg(long, default_value_t = nonaped_evolve::run_loop::DEFAULT_RETRIES)]
    pub retries: u32,
    /// How progress is told: `human` (a bar on a terminal, a line a
    /// generation otherwise, on stderr; the summary on stdout) or `json`
    /// (one JSON object a line and event on stdout, for scripts and
    /// dashboards: see the README's "Progress as JSON").
    #[arg(long, value_enum, default_value_t = ProgressFormat::Human)]
    pub progress: ProgressFormat,
    #[command(flatten)]
    pub settings: SettingsArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Estimation–exploration on a robot.
#[derive(Debug, Args)]
#[command(next_help_heading = "Model-assisted (estimation–exploration)")]
pub struct ModelArgs {
    /// With a grpc:// robot: evolve with models of it instead of the
    /// paper's GA. After --initial-trials random genomes, before each
    /// trial: fit --ensemble candidate parameter sets to the trials so far
    /// (CMA-ES, as `evolve calibrate`; the first to all of them, the
    /// others to bootstrap resamples), run the GA (--population,
    /// --pairs, …) in them for --model-generations generations, and send
    /// the robot the untried genome with the highest mean + kappa·spread
    /// of the candidates' predicted distances: early, one they rate highly
    /// and dispute; kappa falls to −kappa at the last trial, the best they
    /// agree on. Each step is recorded on /model; --resume goes on after a
    /// kill as for any run.
    #[arg(long, conflicts_with = "resume")]
    pub model_assisted: bool,
    /// Hardware trials in all, the initial ones included (the run's
    /// generations: each is one trial).
    #[arg(
        long,
        value_name = "N",
        requires = "model_assisted",
        default_value_t = 25
    )]
    pub hardware_budget: u32,
    /// Random genomes tried before the first model.
    #[arg(
        long,
        value_name = "K",
        requires = "model_assisted",
        default_value_t = 4
    )]
    pub initial_trials: u32,
    /// Candidate models fitted at each step.
    #[arg(
        long,
        value_name = "M",
        requires = "model_assisted",
        default_value_t = 4
    )]
    pub ensemble: u32,
    /// A robot parameter the models fit, KEY or KEY=LOW:HIGH, as for
    /// `evolve calibrate --param`; again for more [default: those of
    /// `evolve calibrate`].
    #[arg(
        long = "model-param",
        value_name = "KEY[=LOW:HIGH]",
        requires = "model_assisted"
    )]
    pub model_params: Vec<String>,
    /// A parameter measured on the robot, KEY=VALUE (a section weighed,
    /// say), as for `evolve calibrate --measured`: set in every candidate
    /// model and not fitted, so left out of the default --model-param
    /// parameters (naming it there too is refused); again for more. On
    /// ten hidden sets, with the masses weighed a calibration of 16 trials
    /// brought both forces within 5 % of the truth on seven, three with
    /// all nine fitted (docs/design.md, "The reality gap", finding 13);
    /// on five, runs of 25 trials passed the plain GA's 750-trial best on
    /// four with the masses weighed, three without (docs/design.md,
    /// "Estimation–exploration").
    #[arg(
        long = "model-measured",
        value_name = "KEY=VALUE",
        requires = "model_assisted"
    )]
    pub model_measured: Vec<String>,
    /// Parameter sets each candidate's CMA-ES tries (each simulates every
    /// trial so far).
    #[arg(
        long,
        value_name = "E",
        requires = "model_assisted",
        default_value_t = 120
    )]
    pub model_evaluations: u32,
    /// Parameter sets each candidate's CMA-ES tries at the later steps,
    /// refining the same candidate of the step before (from its
    /// parameters, a third of the first search's step) instead of
    /// searching the whole box again; 0: every step searches the whole box
    /// with --model-evaluations.
    #[arg(
        long,
        value_name = "E",
        requires = "model_assisted",
        default_value_t = 40
    )]
    pub model_refit_evaluations: u32,
    /// Generations of the GA in the models at each step.
    #[arg(
        long,
        value_name = "G",
        requires = "model_assisted",
        default_value_t = 10
    )]
    pub model_generations: u32,
    /// Start each step's GA in the models afresh, from the genomes tried
    /// and random ones, as runs recorded before this option did. By default it starts from the step
    /// before's last generation as well as from the genomes tried, so that
    /// the search in the models goes on over the steps (--model-generations
    /// at each) instead of beginning again at each.
    #[arg(long, requires = "model_assisted")]
    pub model_fresh_ga: bool,
    /// What the candidate models make of the trials whose marker came
    /// within the robot's reach of the cage's walls, as `evolve calibrate
    /// --near-walls`: censor (its distance a lower bound, its contacts only
    /// up to the first tracked point within the reach), fit (as any other
    /// trial, as runs recorded before this option did) or simulate (with
    /// the cage's walls, from where it started, then as any other trial).
    #[arg(
        long,
        value_enum,
        value_name = "HOW",
        requires = "model_assisted",
        default_value_t = WallTrials::Censor
    )]
    pub model_near_walls: WallTrials,
    /// The weight of the models' disagreement at the first model step.
    #[arg(long, requires = "model_assisted", default_value_t = 1.0)]
    pub kappa: f64,
}

/// `--progress`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProgressFormat {
    Human,
    Json,
}

/// What decides a run: a settings file, or the flags (the paper's values
/// by default).
#[derive(Debug, Args)]
pub struct SettingsArgs {
    /// Read the run's settings from this file (TOML, or JSON when it ends
    /// in .json; see `evolve settings`). --seed and --generations override it.
    #[arg(long, value_name = "RUN.toml", conflicts_with_all = [
        "config", "population", "pairs", "shielded",
        "crossover_probability", "min_mutations", "max_mutations",
    ])]
    pub settings: Option<PathBuf>,
    /// Seed of the run's random generator; a seed reproduces a run bit for
    /// bit [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Generations to evaluate, the initial one included [default: 30, or
    /// the resumed run's].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub generations: Option<u32>,
    /// How finely the record keeps poses (/tf, /robot/points): translations
    /// rounded to multiples of 2^-BITS m, quaternion components to
    /// 2^-(BITS+2); 8 to 30, or 0 for the simulation's own f32 values. The
    /// evolution and every fitness are the same whatever it is [default:
    /// 16 (15 µm), or the settings file's; a resumed run keeps its
    /// record's].
    #[arg(long, value_name = "BITS")]
    pub pose_grid_bits: Option<u32>,
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Genomes in the population.
    #[arg(long, default_value_t = 30)]
    pub population: usize,
    /// Pairs drawn for crossover or mutation each generation.
    #[arg(long, default_value_t = 22)]
    pub pairs: usize,
    /// Fittest genomes shielded from mutation and replacement.
    #[arg(long, default_value_t = 5)]
    pub shielded: usize,
    /// Probability that a drawn pair is crossed rather than copied and mutated.
    #[arg(long, default_value_t = 0.5)]
    pub crossover_probability: f64,
    /// Fewest mutations a copied genome receives.
    #[arg(long, default_value_t = 1)]
    pub min_mutations: u32,
    /// Most mutations a copied genome receives.
    #[arg(long, default_value_t = 3)]
    pub max_mutations: u32,
}

#[derive(Debug, Args)]
pub struct RobotArgs {
    /// Robot parameters to override, as TOML (tables geometry, mass,
    /// actuator, contact, solver; docs/design.md lists every key); unknown
    /// keys are refused.
    #[arg(long, value_name = "PARAMS.toml")]
    pub config: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The genome, as {"init": [24], "switch_a": [24], "switch_b": [24]},
    /// or a record whose every completed trial is simulated again (same
    /// evaluation ids, genomes, generations and slots) with the record's
    /// robot parameters, or those of --config.
    #[arg(value_name = "GENOME.json|RUN.mcap")]
    pub input: PathBuf,
    /// The MCAP record to write.
    #[arg(long, value_name = "PATH")]
    pub record: PathBuf,
    /// Overwrite the record if it exists.
    #[arg(long)]
    pub force: bool,
    /// How finely the record keeps poses, as for a run: 2^-BITS m, or 0 for
    /// the simulation's own values.
    #[arg(long, value_name = "BITS", default_value_t = DEFAULT_POSE_GRID_BITS)]
    pub pose_grid_bits: u32,
    /// Threads simulating a record's trials (default: all cores); the
    /// replay does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// The record whose trials are fitted (a robot's, or a simulation's).
    #[arg(value_name = "RUN.mcap")]
    pub record: PathBuf,
    /// The calibrated parameter set to write (TOML, for --config).
    #[arg(short, long, value_name = "CALIBRATED.toml")]
    pub output: PathBuf,
    /// Overwrite the output if it exists.
    #[arg(long)]
    pub force: bool,
    /// A parameter to fit, as KEY or KEY=LOW:HIGH (its box; default half to
    /// one and a half times its value, the valve delay 0 to 0.05 s); again
    /// for more. Default: contact.ground_friction, actuator.push_force_n,
    /// actuator.pull_force_n, actuator.max_speed_m_per_s,
    /// actuator.pull_speed_m_per_s, actuator.valve_delay_s,
    /// actuator.passive_friction_n, mass.center_section_kg,
    /// mass.edge_section_kg.
    #[arg(long = "param", value_name = "KEY[=LOW:HIGH]")]
    pub params: Vec<String>,
    /// A parameter measured on the robot, KEY=VALUE (a section weighed,
    /// say): set to VALUE and not fitted, so left out of the default
    /// parameters (naming it in --param too is refused); again for more.
    /// The trials know forces and masses mostly as their ratios: on ten
    /// hidden sets, with the masses weighed the push and pull forces both
    /// came within 5 % of the truth on seven, three with all nine
    /// fitted (docs/design.md, "The reality gap", finding 13).
    #[arg(long = "measured", value_name = "KEY=VALUE")]
    pub measured: Vec<String>,
    /// Pull the estimates towards the start's values (the record's, or
    /// --config's): the search minimises the trials' loss plus W × Σ
    /// (shift / half the box)², so a parameter moved by half its box (a
    /// default box's middle to its edge, ±50 %) adds W to the loss, by
    /// ±25 % a quarter of W. Against fitting the chaos of a few trials
    /// with many parameters; the losses reported are the trials' alone,
    /// and the tolerances too. 0 (the default): no pull. On ten hidden
    /// sets with the masses weighed, 0.3 mended the two worst fits and
    /// spoilt one: the error on fresh trials fell by 52 % on average with
    /// it and without (docs/design.md, "The reality gap", finding 14).
    #[arg(long, value_name = "W", default_value_t = 0.0)]
    pub prior_weight: f64,
    /// CMA-ES runs, sharing --evaluations: the first from the record's
    /// parameters, the others from random points of the boxes. Their
    /// spread is part of each tolerance, but a run cut short fits worse:
    /// on ten hidden sets, one run of 300 sets fitted better than three
    /// of 100 on nine and ranked the trials better on seven, worse on two
    /// (docs/design.md, "The reality gap").
    #[arg(long, default_value_t = 2)]
    pub restarts: usize,
    /// Parameter sets the restarts try in all (each simulates every fitted
    /// trial). The polish and the standard errors come after, on top.
    #[arg(long, default_value_t = 600)]
    pub evaluations: usize,
    /// Levenberg–Marquardt rounds from the restarts' best set: each a
    /// Jacobian by finite differences (2 sets a parameter) and up to 5
    /// damped steps, ending early when a round finds nothing better; the
    /// standard errors come from the last Jacobian, at the estimate. None
    /// by default: on five hidden sets the polish lowered the fitted
    /// trials' loss, below the true parameters' twice, but raised the
    /// held-out error on three of the five runs it moved and lowered it
    /// on one (docs/design.md, "The reality gap").
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub polish_rounds: usize,
    /// On a robot's record, before choosing the estimate, simulate the N
    /// best sets the restarts tried and each restart's final mean (and the
    /// start) again from starts turned half a step, and choose the one
    /// that fits best on both draws together (N + 1 + 2 × restarts sets
    /// more; the report keeps every candidate's two losses). The best on
    /// one draw of the gaits' chaos is in part the set whose draw happened
    /// to fit, but on ten hidden sets 5 rechecks changed the estimate on
    /// five and the held-out error rose on three of those and fell on one
    /// (docs/design.md, "The reality gap", finding 11): none by default.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub rechecks: usize,
    /// Check the tolerances by resampling: refit the estimate to N
    /// bootstrap resamples of the fitted trials and widen each tolerance
    /// to two standard deviations of the refits where that is more. The
    /// standard errors alone are a local linearisation's and on chaotic
    /// gaits too narrow: on ten hidden sets the truth lay within the
    /// tolerances on 61 of 84 combinations, 40 by the curvature alone
    /// (docs/design.md, "The reality gap").
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub bootstrap: usize,
    /// Parameter sets each bootstrap refit tries, from the estimate.
    #[arg(long, value_name = "SETS", default_value_t = 16)]
    pub bootstrap_evaluations: usize,
    /// Refit each bootstrap resample by the calibration's own search from
    /// its own start (its --restarts, --evaluations and --rechecks), not
    /// from the estimate: --bootstrap N takes N times the search's time,
    /// and the refits spread as far as the minimum moves with the trials.
    /// A refit from the estimate moves little from it, so its spread is
    /// too narrow (docs/design.md, "The reality gap", finding 8).
    #[arg(long, conflicts_with = "bootstrap_evaluations")]
    pub bootstrap_search: bool,
    /// Hold every Nth trial out of the fit, to measure the calibrated
    /// model on trials it was not fitted to; 0 holds none out (once that
    /// error has been seen, a fit of every trial estimates better).
    #[arg(long, value_name = "N", default_value_t = 4)]
    pub holdout_every: usize,
    /// What to make of the trials whose marker came within the robot's
    /// reach of its cage's walls (on a robot's record that keeps its cage,
    /// or is given one by --cage-m), where a wall may have stopped or
    /// turned the robot and the simulation has no walls. censor: its
    /// distance is a lower bound (a simulation that goes further is not
    /// wrong), and its contacts and track count only up to the first
    /// tracked point within the reach (none untracked, --camera-track
    /// keeps them); fit: as any other trial; simulate: simulated with the
    /// cage's walls, the robot placed where the before image saw its
    /// marker and turned so that, free, it would head where the robot's
    /// marker went, then fitted as any other trial (each trial's starts
    /// simulated twice: free, only as far as the tracked point the way is
    /// told from, then caged). On two model-assisted records of
    /// 25 trials, 21 near the walls, censoring brought the push and pull
    /// forces within 13 % of the truth, where fitting left them 13–31 %
    /// off (docs/design.md, "The reality gap", Walls).
    #[arg(long, value_enum, value_name = "HOW", default_value_t = WallTrials::Censor)]
    pub near_walls: WallTrials,
    /// Fit a tracked trial's track only up to SECONDS after the trial's
    /// start, each point a residual of its own; by default every point,
    /// their root mean square one residual. A chaotic gait's two starts
    /// part after about a hundred steps (2.5 s), while early in the trial
    /// a parameter's change moves the marker several times as far as the
    /// chaos does (docs/design.md, "The reality gap", finding 20).
    #[arg(long, value_name = "SECONDS")]
    pub track_window: Option<f64>,
    /// The cage the record's trials were run in, LENGTH:WIDTH in metres
    /// (the camera configuration's cage_m), for a record from before
    /// `/run` kept it: which trials came near the walls is then measured
    /// against it. Refused for a record that keeps its cage.
    #[arg(long, value_name = "LENGTH:WIDTH")]
    pub cage_m: Option<String>,
    /// Fit only the last N completed trials of the record (a long run's
    /// latest gaits, say: a calibration's time grows with its trials);
    /// every one by default. Held-out trials are counted among these.
    #[arg(long, value_name = "N")]
    pub last: Option<usize>,
    /// A robot's trial is simulated from this many starts turned evenly
    /// about the vertical (where it faced is not recorded, and the gaits
    /// are chaotic), and the mean compared.
    #[arg(long, default_value_t = 3)]
    pub replicas: usize,
    /// Seed of the search.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads simulating trials (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also write the report as JSON here (its fields: docs/design.md,
    /// "The calibration report").
    #[arg(long, value_name = "PATH")]
    pub report: Option<PathBuf>,
    /// Start from these parameters instead of the record's (TOML over the
    /// defaults, as for a run).
    #[command(flatten)]
    pub robot: RobotArgs,
}

#[derive(Debug, Args)]
pub struct BestArgs {
    /// A record written by `evolve` (finished or cut off).
    #[arg(value_name = "RUN.mcap")]
    pub record: PathBuf,
}

#[derive(Debug, Args)]
pub struct PrintSettingsArgs {
    #[command(flatten)]
    pub settings: SettingsArgs,
    /// Print JSON instead of TOML.
    #[arg(long)]
    pub json: bool,
    /// Write to this file instead of standard output.
    #[arg(short, long, value_name = "PATH")]
    pub output: Option<PathBuf>,
}
