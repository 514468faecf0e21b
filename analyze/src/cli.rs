//! Command-line definitions of `analyze`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use nonaped_analyze::metrics::Selection;
use nonaped_analyze::table::Format;

/// Analyse Nonaped records: recompute the paper's dynamic fractions and
/// footprints from the recorded samples, draw its figures, summarise and
/// export. Works from MCAP records alone, simulated or from hardware.
///
/// Exit codes: 0 success, 1 error (among them: nothing of a record is
/// readable), 2 bad arguments, 3 data loss (a record whose writer was
/// killed, or whose bytes were damaged, analysed up to the loss, which is
/// named with its byte offset; also when the loss left nothing to analyse).
#[derive(Debug, Parser)]
#[command(name = "analyze", version)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// One row per evaluation: fitness, cycle period and the dynamic
    /// fraction recomputed from /sensors (section 3's rule on the six ground
    /// feet, and the support-polygon rule).
    DynamicFraction(DynamicFractionArgs),
    /// Fig. 8: footprint patterns of chosen gaits.
    Footprint(FootprintArgs),
    /// Fig. 4: fitness, cycle period and dynamic fraction of every genome of a run.
    Progress(FigureArgs),
    /// Fig. 5: cycle period and dynamic fraction against fitness, for every gait of every run.
    Gaits(GaitsArgs),
    /// A study's findings, from the directory `evolve study` wrote: a row
    /// per run (its best gait's fitness, the generation it appeared, cycle
    /// period, both dynamic fractions and speed; evaluations; run time),
    /// Fig. 5 over every gait of every run, and the paper's claims as
    /// numbers: the rank correlation of fitness and dynamic fraction among
    /// fit gaits and among the rest, the spread of the fit gaits' cycle
    /// periods, and the best speed beside the paper's 28 cm/s hardware gait.
    /// The records are read in parallel, each streamed: memory holds each
    /// gait's metrics, never a record's samples (78 MB for a 50-run study
    /// of 6.4 GB).
    Study(StudyArgs),
    /// The gap between two records of the same genomes (a robot's record
    /// and its replay, `evolve replay RUN.mcap --record REPLAY.mcap`, or two
    /// simulations), matched by evaluation id: per genome and overall, the
    /// marker's displacement error (metres; the distances' signed
    /// difference, second less first; the angle between them), per-foot
    /// contact agreement over the 200 gait steps on the feet both sense,
    /// the dynamic fractions' difference, and the rank correlation of the
    /// two fitnesses.
    Compare(CompareArgs),
    /// A model-assisted run's model steps (evolve --model-assisted): per
    /// hardware trial, why it was chosen (initial, explore, exploit), κ,
    /// the candidate models' predicted distance (mean ± spread) against
    /// the distance the robot's camera measured, the best fitness so far,
    /// and each fitted parameter's mean and spread over the candidates:
    /// how the models converged.
    Model(ModelArgs),
    /// Run configuration, channels and counts, finished or recovered, best evaluation.
    Summary(SummaryArgs),
    /// Genomes, evaluations, valve commands and sensor samples as Parquet tables.
    Export(ExportArgs),
    /// The robot as built, as a URDF (for ROS, Foxglove or MuJoCo).
    Urdf(UrdfArgs),
    /// Play evaluations back in Rerun: the robot in 3D (sections, actuators
    /// coloured by valve state, feet by contact, the marker and its trail,
    /// the centre of mass over the support polygon), actuator extensions and
    /// valve bits as series, foot contacts and valve states as lanes,
    /// fitness and dynamic fraction per evaluation; timelines `sim_time` and
    /// `evaluation`. Without --save or --connect, spawns the viewer (the
    /// `rerun` executable on PATH: `pip install rerun-sdk==0.36.3`).
    ///
    /// The raw record plays back without this too: `rerun run.mcap`.
    View(ViewArgs),
}

#[derive(Debug, Args)]
pub struct SelectionArgs {
    /// Only evaluations of these generations.
    #[arg(long, value_name = "G")]
    pub generation: Vec<u32>,
    /// Only these evaluations (ids as on /evaluation).
    #[arg(long, value_name = "ID")]
    pub evaluation: Vec<u64>,
    /// Only the K fittest evaluations of each record.
    #[arg(long, value_name = "K")]
    pub best: Option<usize>,
}

impl SelectionArgs {
    /// The evaluations these flags pick.
    pub fn selection(&self) -> Selection {
        Selection {
            generations: self.generation.clone(),
            evaluations: self.evaluation.clone(),
            best: self.best,
        }
    }
}

#[derive(Debug, Args)]
pub struct DynamicFractionArgs {
    /// Records to analyse (read in parallel).
    #[arg(value_name = "FILE", required = true)]
    pub files: Vec<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write to this file instead of standard output (needed for parquet).
    #[arg(short, long, value_name = "PATH")]
    pub output: Option<PathBuf>,
    #[command(flatten)]
    pub selection: SelectionArgs,
}

#[derive(Debug, Args)]
pub struct ModelArgs {
    /// A model-assisted run's record.
    #[arg(value_name = "RUN.mcap")]
    pub file: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write to this file instead of standard output (needed for parquet).
    #[arg(short, long, value_name = "PATH")]
    pub output: Option<PathBuf>,
    /// Also draw how the models converged (PNG or SVG): per trial the
    /// distance they predicted against the one measured, and the fitness;
    /// per fitted parameter the candidates' values at each step over its
    /// box, the record's value dashed.
    #[arg(long, value_name = "PATH")]
    pub figure: Option<PathBuf>,
    /// A parameter file of the robot's true parameters (an emulator's
    /// `--true-params`), drawn in the figure's parameter panels beside the
    /// models' and, in the table format, listed after the table with the
    /// last step's candidates: how near the truth they came.
    #[arg(long, value_name = "PARAMS.toml")]
    pub truth: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The first record (a robot's, say).
    #[arg(value_name = "A.mcap")]
    pub first: PathBuf,
    /// The second (its replay, say): differences are second less first.
    #[arg(value_name = "B.mcap")]
    pub second: PathBuf,
    /// Output format: table (a row per genome, then the overall gap), csv
    /// or parquet (the rows), json (the overall gap and the rows).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write to this file instead of standard output (needed for parquet).
    #[arg(short, long, value_name = "PATH")]
    pub output: Option<PathBuf>,
    /// Also draw one fitness against the other (PNG or SVG).
    #[arg(long, value_name = "PATH")]
    pub figure: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct FootprintArgs {
    /// The record.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Evaluations to draw, top to bottom.
    #[arg(
        long,
        value_name = "ID",
        required_unless_present = "best",
        conflicts_with = "best"
    )]
    pub evaluation: Vec<u64>,
    /// Draw the K fittest evaluations, least fit at the top (as Fig. 8).
    #[arg(long, value_name = "K")]
    pub best: Option<usize>,
    /// Output image, .png or .svg.
    #[arg(short, long, value_name = "PATH", default_value = "footprint.png")]
    pub output: PathBuf,
}

#[derive(Debug, Args)]
pub struct FigureArgs {
    /// The record.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Output image, .png or .svg.
    #[arg(short, long, value_name = "PATH", default_value = "progress.png")]
    pub output: PathBuf,
}

#[derive(Debug, Args)]
pub struct GaitsArgs {
    /// Records, one run each.
    #[arg(value_name = "FILE", required = true)]
    pub files: Vec<PathBuf>,
    /// Output image, .png or .svg.
    #[arg(short, long, value_name = "PATH", default_value = "gaits.png")]
    pub output: PathBuf,
}

#[derive(Debug, Args)]
pub struct StudyArgs {
    /// The study's directory (its study.toml and run-<seed>.mcap records).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Format of the table of runs on standard output (or -o); the findings
    /// follow a terminal table, and go to standard error otherwise.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write the table of runs to this file instead (needed for parquet).
    #[arg(short, long, value_name = "PATH")]
    pub output: Option<PathBuf>,
    /// Also write everything to this directory: runs.csv, runs.json,
    /// runs.parquet, gaits.parquet (a row per gait), findings.json and
    /// fig5.png.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Fit gaits: fitness at least this share of the study's best.
    #[arg(long, value_name = "SHARE", default_value_t = nonaped_analyze::findings::DEFAULT_FIT_SHARE, conflicts_with = "fit_threshold")]
    pub fit_share: f64,
    /// Fit gaits: fitness at least this (metres in simulation), instead of
    /// a share of the best.
    #[arg(long, value_name = "FITNESS")]
    pub fit_threshold: Option<f64>,
    /// Also analyse the runs not finished, from their run-<seed>.mcap.partial
    /// records as far as they are written: a study still running (here or
    /// on a cluster), or one that was stopped. Their rows say finished =
    /// false.
    #[arg(long)]
    pub unfinished: bool,
}

#[derive(Debug, Args)]
pub struct SummaryArgs {
    /// The record.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The record.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Folder to write genomes, evaluations, valve_commands and sensor_samples .parquet into.
    #[arg(long, value_name = "DIR")]
    pub parquet: PathBuf,
}

#[derive(Debug, Args)]
pub struct UrdfArgs {
    /// The record.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Write to this file instead of standard output.
    #[arg(short, long, value_name = "PATH")]
    pub output: Option<PathBuf>,
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("destination").args(["save", "spawn", "connect"])))]
pub struct ViewArgs {
    /// The record.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Only these evaluations (ids as on /evaluation); all by default.
    #[arg(long, value_name = "ID", conflicts_with = "best")]
    pub evaluation: Vec<u64>,
    /// Only evaluations of these generations.
    #[arg(long, value_name = "G")]
    pub generation: Vec<u32>,
    /// Only the fittest evaluation, or the K fittest.
    #[arg(long, value_name = "K", num_args = 0..=1, default_missing_value = "1")]
    pub best: Option<usize>,
    /// Write the recording to this .rrd file (open it with `rerun FILE.rrd`).
    #[arg(long, value_name = "RRD")]
    pub save: Option<PathBuf>,
    /// Start a viewer and stream to it (the default).
    #[arg(long)]
    pub spawn: bool,
    /// Stream to a running viewer or server.
    #[arg(
        long,
        value_name = "URL",
        num_args = 0..=1,
        default_missing_value = "rerun+http://127.0.0.1:9876/proxy"
    )]
    pub connect: Option<String>,
    /// Seconds a viewer (--spawn, --connect) gets to take the recording.
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    pub timeout: f64,
    /// Play a record still being written (an hours-long hardware run):
    /// each evaluation as it reaches the file, until its writer finishes it
    /// (or Ctrl-C). Each time the file grows it is read on from where the
    /// last reading stopped, never again from the start.
    #[arg(long, conflicts_with = "best")]
    pub follow: bool,
    /// A simulation's replay of the record (`evolve replay FILE --record
    /// REPLAY.mcap`): a robot senses no poses, so the 3D panel shows the
    /// replay's robot in each of the record's evaluations, step for step
    /// on the record's own timeline, with the camera's marker before and
    /// after the trial over it (placed from the replay's start).
    #[arg(long, value_name = "REPLAY.mcap", conflicts_with = "follow")]
    pub beside: Option<PathBuf>,
}
