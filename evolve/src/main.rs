//! `evolve`: evolve gaits and record them. Thin: definitions in `cli`,
//! one module per subcommand, logic in the library.

mod cli;
mod commands;

use std::process::ExitCode;

use clap::Parser;

/// rapier allocates and frees small vectors throughout each physics step;
/// with several trials running in one process, glibc's allocator made the
/// threads contend (see docs/design.md, "Speed").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    let result = match cli.command {
        None => commands::run::run(cli.run),
        Some(cli::Command::Replay(args)) => commands::replay::run(args),
        Some(cli::Command::Calibrate(args)) => commands::calibrate::run(args),
        Some(cli::Command::Settings(args)) => {
            commands::settings::run(args).map(|()| ExitCode::SUCCESS)
        }
        Some(cli::Command::Study(args)) => commands::study::run(*args),
        Some(cli::Command::Best(args)) => commands::best::run(args).map(|finished| {
            // 3: finished with data loss (the record was cut off or damaged).
            if finished {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(3)
            }
        }),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("Error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
