//! One file per subcommand.

pub mod best;
pub mod calibrate;
pub mod replay;
mod report;
pub mod run;
pub mod settings;
pub mod study;

use anyhow::Context;
use nonaped_evolve::settings::RunSettings;
use nonaped_schemas::contract::GaConfig;
use nonaped_schemas::params::RobotParams;

use crate::cli::{RobotArgs, SettingsArgs};

/// The robot parameters of `--config`, or the defaults.
pub fn robot_params(args: &RobotArgs) -> anyhow::Result<RobotParams> {
    Ok(match &args.config {
        Some(path) => RobotParams::from_toml_file(path)?,
        None => RobotParams::default(),
    })
}

/// The settings the flags describe: a settings file with --seed,
/// --generations and --pose-grid-bits over it, or the flags.
pub fn settings(args: &SettingsArgs) -> anyhow::Result<RunSettings> {
    let mut settings = match &args.settings {
        Some(path) => RunSettings::from_file(path)
            .with_context(|| format!("cannot use the settings in {}", path.display()))?,
        None => RunSettings {
            robot: robot_params(&args.robot)?,
            ga: GaConfig {
                population_size: args.population,
                pairs_per_generation: args.pairs,
                shielded: args.shielded,
                crossover_probability: args.crossover_probability,
                min_mutations: args.min_mutations,
                max_mutations: args.max_mutations,
            },
            ..RunSettings::default()
        },
    };
    if let Some(seed) = args.seed {
        settings.seed = seed;
    }
    if let Some(generations) = args.generations {
        settings.generations = generations;
    }
    if let Some(bits) = args.pose_grid_bits {
        settings.record.pose_grid_bits = bits;
    }
    settings.validate()?;
    Ok(settings)
}

/// The command line as typed, for the record's metadata.
/// `--threads`: as given (at least 1), or one per core.
pub fn threads(given: Option<usize>) -> anyhow::Result<usize> {
    let threads =
        given.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    Ok(threads)
}

pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}
