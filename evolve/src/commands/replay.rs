//! `evolve replay GENOME.json --record out.mcap`: one genome, recorded;
//! `evolve replay RUN.mcap --record out.mcap`: every trial of a record.

use std::io::Read;
use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use indicatif::HumanBytes;
use nonaped_evolve::replay::{RecordedTrials, record_replay_of};
use nonaped_evolve::run_loop::{RunControl, RunError, Stop};
use nonaped_evolve::session::{RecordOptions, record_replay};
use nonaped_evolve::settings::RecordSettings;
use nonaped_evolve::signals;
use nonaped_schemas::Completion;
use nonaped_schemas::contract::Genome;
use nonaped_schemas::proto;

use super::report::WorkProgress;
use crate::cli::ReplayArgs;

/// An MCAP file's first bytes.
const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

fn is_record(path: &Path) -> anyhow::Result<bool> {
    let mut start = [0u8; 8];
    let mut file =
        std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let read = file
        .read(&mut start)
        .with_context(|| format!("cannot read {}", path.display()))?;
    Ok(read == start.len() && &start == MCAP_MAGIC)
}

pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    if is_record(&args.input)? {
        return replay_record(&args);
    }
    let text = std::fs::read_to_string(&args.input)
        .with_context(|| format!("cannot read {}", args.input.display()))?;
    let genome = Genome::from_json_str(&text).with_context(|| {
        format!(
            "{} is not a genome (nor an MCAP record)",
            args.input.display()
        )
    })?;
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
    Ok(ExitCode::SUCCESS)
}

fn replay_record(args: &ReplayArgs) -> anyhow::Result<ExitCode> {
    let threads = super::threads(args.threads)?;
    let source = RecordedTrials::read(&args.input)?;
    match &source.completion {
        Completion::Finished => {}
        other => eprintln!(
            "warning: {} is not whole ({other}); replaying the trials it holds",
            args.input.display()
        ),
    }
    if source.trials.is_empty() {
        anyhow::bail!(
            "{} holds no completed trial to replay",
            args.input.display()
        );
    }
    let params = match &args.robot.config {
        Some(_) => super::robot_params(&args.robot)?,
        None => source.params.clone(),
    };
    let options = RecordOptions {
        path: args.record.clone(),
        overwrite: args.force,
        command: super::command_line(),
        control: RunControl {
            threads,
            retries: 0,
            stop: Stop::default(),
            record: None,
        },
        sync: false,
    };
    let watch = signals::watch()?;
    let again = super::command_line();
    watch.arm(&options.control.stop, &again);
    let total = source.trials.len();
    let mut progress = WorkProgress::new("trial", total as u64);
    let mut done = 0u64;
    let result = record_replay_of(
        &source,
        &params,
        RecordSettings {
            pose_grid_bits: args.pose_grid_bits,
        },
        &options,
        &mut |_| {
            done += 1;
            progress.set(done, "simulated");
        },
    );
    progress.clear();
    let replayed = match result {
        Ok(replayed) => replayed,
        Err(RunError::Stopped { path, source })
            if matches!(*source, RunError::Interrupted { .. }) =>
        {
            let signal = watch.first();
            eprintln!(
                "{}: {source}; {} is finished and holds them, not the whole replay",
                signals::signal_name(signal),
                path.display()
            );
            return Ok(signals::exit_code(signal));
        }
        Err(err) => return Err(err.into()),
    };
    let how = match source.observation {
        Some(o) => format!(
            "as its robot observed them (contacts within {:.1} mm, {} ms retracted before the after-image)",
            o.contact_threshold_m * 1e3,
            o.settle_ns / 1_000_000
        ),
        None => "as the simulation observes them".to_owned(),
    };
    println!(
        "replayed: {} trials of {} {how}",
        replayed.trials,
        args.input.display()
    );
    if source.failed > 0 {
        println!("skipped:  {} failed trials on the source", source.failed);
    }
    if replayed.failed > 0 {
        println!(
            "failed:   {} trials diverged in the simulation",
            replayed.failed
        );
    }
    println!(
        "record:   {} ({})",
        args.record.display(),
        HumanBytes(replayed.stats.bytes)
    );
    Ok(ExitCode::SUCCESS)
}
