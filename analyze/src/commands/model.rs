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
    if args.format == Format::Table && !steps.measured.is_empty() {
        let measured: Vec<String> = steps
            .measured
            .iter()
            .map(|(key, value)| format!("{key} = {value}"))
            .collect();
        writeln!(
            out,
            "\nmeasured on the robot, set in every candidate and not fitted: {}",
            measured.join(", ")
        )?;
    }
    if let (Format::Table, Some(truth)) = (args.format, &truth) {
        writeln!(out)?;
        write_truth(&convergence, &steps.measured, truth, &mut out)?;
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
/// candidates' mean and spread, the truth, and the mean's error; then each
/// measured one's value beside it.
fn write_truth(
    c: &Convergence,
    measured: &[(String, f64)],
    truth: &RobotParams,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<28} {:>12} {:>10} {:>12} {:>9}  truth within the spread",
        "parameter (last step)", "mean", "spread", "truth", "error"
    )?;
    for trace in &c.parameters {
        let (Some((mean, spread)), Some(truth)) = (trace.last(), trace.truth) else {
            continue;
        };
        let error = error_words(mean, truth);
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
    for (key, value) in measured {
        let Some(truth) = truth.value_of(key) else {
            continue;
        };
        writeln!(
            out,
            "{key:<28} {value:>12.4} {:>10} {truth:>12.4} {:>9}  (measured, not fitted)",
            "measured",
            error_words(*value, truth)
        )?;
    }
    Ok(())
}

/// How far `value` is from `truth`: a percentage of it, or the difference
/// where the truth is 0.
fn error_words(value: f64, truth: f64) -> String {
    if truth != 0.0 {
        format!("{:+.1} %", (value - truth) / truth.abs() * 100.0)
    } else {
        format!("{:+.4}", value - truth)
    }
}
