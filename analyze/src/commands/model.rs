//! `analyze model RUN.mcap`: a model-assisted run's model steps.

use std::io::Write;

use anyhow::Context;
use nonaped_analyze::figures::ModelConvergence;
use nonaped_analyze::model::{Convergence, ModelSteps};
use nonaped_analyze::table::{self, Format};
use nonaped_schemas::params::RobotParams;

use super::{Outcome, output, write_figure};
use crate::cli::ModelArgs;

pub fn run(args: ModelArgs) -> anyhow::Result<Outcome> {
    if args.format == Format::Parquet && args.output.is_none() {
        anyhow::bail!("--format parquet needs -o PATH (Parquet is binary)");
    }
    if let Some(path) = &args.figure {
        nonaped_analyze::figures::check_path(path)?;
    }
    let truth = args
        .truth
        .as_deref()
        .map(|path| {
            RobotParams::from_toml_file(path).with_context(|| {
                format!("--truth {} is not a robot parameter file", path.display())
            })
        })
        .transpose()?;
    let steps = ModelSteps::read(&args.file)?;
    let outcome = Outcome::of(&args.file, &steps.completion, "read", steps.rows.len());
    let convergence = steps.convergence(truth.as_ref());
    let mut out = output(&args.output)?;
    table::write_table(&steps.table()?, args.format, &mut out)?;
    if args.format == Format::Table && truth.is_some() {
        writeln!(out)?;
        write_truth(&convergence, &mut out)?;
    }
    out.flush()?;
    if let Some(path) = &args.figure {
        let model_steps = convergence
            .trials
            .iter()
            .filter(|t| t.predicted.is_some())
            .count();
        write_figure(
            path,
            &ModelConvergence {
                convergence: &convergence,
                title: format!(
                    "{}: {} hardware trials, {model_steps} chosen by the models",
                    args.file.display(),
                    convergence.trials.len()
                ),
            },
        )?;
    }
    Ok(outcome)
}

/// Each fitted parameter at the last model step beside the truth: the
/// candidates' mean and spread, the truth, and the mean's error.
fn write_truth(c: &Convergence, out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<28} {:>12} {:>10} {:>12} {:>9}  truth within the spread",
        "parameter (last step)", "mean", "spread", "truth", "error"
    )?;
    for trace in &c.parameters {
        let (Some((mean, spread)), Some(truth)) = (trace.last(), trace.truth) else {
            continue;
        };
        let error = if truth != 0.0 {
            format!("{:+.1} %", (mean - truth) / truth.abs() * 100.0)
        } else {
            format!("{:+.4}", mean - truth)
        };
        writeln!(
            out,
            "{:<28} {mean:>12.4} {spread:>10.4} {truth:>12.4} {error:>9}  {}",
            trace.key,
            if (mean - truth).abs() <= spread {
                "yes"
            } else {
                "no"
            }
        )?;
    }
    Ok(())
}
