//! `evolve replay GENOME.json --record out.mcap`: one genome, recorded.

use anyhow::Context;
use nonaped_capture::Robot;

use crate::cli::ReplayArgs;
use crate::ga::GaConfig;
use crate::genome::{Genome, GenomeJson};
use crate::run::{RunSettings, replay, run_message, run_metadata};

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.genome)
        .with_context(|| format!("cannot read {}", args.genome.display()))?;
    let json: GenomeJson = serde_json::from_str(&text).with_context(|| format!("{} is not a genome: expected {{\"init\": [24], \"switch_a\": [24], \"switch_b\": [24]}}", args.genome.display()))?;
    let genome = Genome::from_json(&json)
        .with_context(|| format!("{} is not a valid genome", args.genome.display()))?;
    let (mut robot, params) = super::sim_robot(&args.robot)?;
    let settings = RunSettings {
        seed: 0,
        generations: 1,
        ga: GaConfig::default(),
        threads: 1,
    };
    let run = run_message(&settings, robot.kind(), "replay", params.to_toml_string());
    let mut recorder = super::create_record(
        &args.record,
        args.force,
        &run_metadata(&run, &super::command_line()),
    )?;
    recorder.write(nonaped_schemas::Topic::Run, 0, &run)?;
    let evaluation = replay(&genome, &mut robot, &mut recorder)?;
    let (_, stats) = recorder.finish()?;
    if evaluation.status() != nonaped_schemas::proto::EvaluationStatus::Ok {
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
        super::human_bytes(stats.bytes)
    );
    Ok(())
}
