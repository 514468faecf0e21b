//! `analyze`: analyses of Nonaped records. Thin: definitions in `cli`,
//! one module per subcommand in `commands`, logic in the library.

mod cli;
mod commands;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    let result = match cli.command {
        cli::Command::DynamicFraction(args) => commands::dynamic_fraction::run(args),
        cli::Command::Footprint(args) => commands::footprint::run(args),
        cli::Command::Progress(args) => commands::progress::run(args),
        cli::Command::Gaits(args) => commands::gaits::run(args),
        cli::Command::Study(args) => commands::study::run(args),
        cli::Command::Compare(args) => commands::compare::run(args),
        cli::Command::Model(args) => commands::model::run(args),
        cli::Command::Summary(args) => commands::summary::run(args),
        cli::Command::Export(args) => commands::export::run(args),
        cli::Command::Urdf(args) => commands::urdf::run(args),
        cli::Command::View(args) => commands::view::run(args),
    };
    match result {
        Ok(commands::Outcome::Complete) => ExitCode::SUCCESS,
        // 3: data loss (a record cut off or damaged, used up to the loss).
        Ok(commands::Outcome::DataLoss) => ExitCode::from(3),
        // The reader of our output went away (`analyze summary … | head`):
        // nothing more to say.
        Err(err)
            if err.chain().any(|cause| {
                cause
                    .downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("Error: {err:#}");
            // Failed for want of what the damage took (warned of above).
            if commands::DATA_LOST.load(std::sync::atomic::Ordering::SeqCst) {
                ExitCode::from(3)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
