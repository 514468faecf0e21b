//! `analyze gaits`: Fig. 5, every gait of every run given.

use nonaped_analyze::figures::Gaits;

use super::{Outcome, load, write_figure};
use crate::cli::GaitsArgs;

pub fn run(args: GaitsArgs) -> anyhow::Result<Outcome> {
    let (analyses, outcome) = load(&args.files)?;
    if analyses.iter().all(|a| a.evaluations.is_empty()) {
        anyhow::bail!("the records hold no evaluation");
    }
    let figure = Gaits {
        runs: analyses
            .iter()
            .map(|a| a.evaluations.iter().collect())
            .collect(),
    };
    write_figure(&args.output, &figure)?;
    Ok(outcome)
}
