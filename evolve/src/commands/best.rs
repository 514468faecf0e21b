//! `evolve best run.mcap`: the best genome of a record, as JSON.

use nonaped_schemas::contract::Genome;
use nonaped_schemas::{Completion, Recording, StreamOptions};

use crate::cli::BestArgs;

/// Prints the best genome; says whether the whole record was read.
pub fn run(args: BestArgs) -> anyhow::Result<bool> {
    let recording = Recording::read(&args.record, StreamOptions::SUMMARY)?;
    let Some((message, _fitness)) = recording.best_genome() else {
        if !recording.completion.is_finished() {
            // Exit 3: the loss left nothing.
            eprintln!(
                "Error: {} holds no completed evaluation before it ends: it is {}",
                args.record.display(),
                recording.completion
            );
            return Ok(false);
        }
        anyhow::bail!("{} holds no completed evaluation", args.record.display());
    };
    let genome = Genome::from_proto(message)?;
    println!("{}", genome.to_json_string());
    let evaluations = recording.evaluations.len();
    match &recording.completion {
        Completion::Finished => {}
        Completion::Truncated { offset } => eprintln!(
            "warning: {} was not finished by its writer; best of the {evaluations} evaluations before the cut at byte {offset}",
            args.record.display()
        ),
        damaged @ Completion::Damaged { .. } => eprintln!(
            "warning: {} is {damaged}; best of the {evaluations} evaluations before the damage",
            args.record.display()
        ),
    }
    Ok(recording.completion.is_finished())
}
