//! `evolve best run.mcap`: the best genome of a record, as JSON.

use nonaped_schemas::recording::ReadOptions;
use nonaped_schemas::{Completion, Recording};

use crate::cli::BestArgs;
use crate::genome::Genome;

/// Exit status: printed, and whether the record was cut off.
pub fn run(args: BestArgs) -> anyhow::Result<Completion> {
    let recording = Recording::read(&args.record, ReadOptions::default())?;
    let Some((message, _fitness)) = recording.best_genome() else {
        anyhow::bail!("{} holds no completed evaluation", args.record.display());
    };
    let genome = Genome::from_proto(message)?;
    println!("{}", serde_json::to_string(&genome.to_json())?);
    if !recording.completion.is_finished() {
        eprintln!(
            "warning: {} was not finished by its writer; best of the {} evaluations before the cut",
            args.record.display(),
            recording.evaluations.len()
        );
    }
    Ok(recording.completion)
}
