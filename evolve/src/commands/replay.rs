//! `evolve replay GENOME.json --record out.mcap`: one genome, recorded.

use anyhow::Context;
use indicatif::HumanBytes;
use nonaped_evolve::session::record_replay;
use nonaped_evolve::settings::RecordSettings;
use nonaped_schemas::contract::Genome;
use nonaped_schemas::proto;

use crate::cli::ReplayArgs;

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.genome)
        .with_context(|| format!("cannot read {}", args.genome.display()))?;
    let genome = Genome::from_json_str(&text)
        .with_context(|| format!("{} is not a genome", args.genome.display()))?;
    let params = super::robot_params(&args.robot)?;
    let record = RecordSettings {
        pose_grid_bits: args.pose_grid_bits,
    };
    let (evaluation, stats) = record_replay(
        &genome,
        &params,
        record,
        &args.record,
        args.force,
        &super::command_line(),
    )?;
    if evaluation.status() != proto::EvaluationStatus::Ok {
        anyhow::bail!(
            "the trial failed: {} (recorded in {})",
            evaluation.error,
            args.record.display()
        );
    }
    println!("fitness:  {:.4} m", evaluation.fitness);
    println!(
        "record:   {} ({})",
        args.record.display(),
        HumanBytes(stats.bytes)
    );
    Ok(())
}
