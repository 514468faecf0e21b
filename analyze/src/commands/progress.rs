//! `analyze progress`: Fig. 4 of one run.

use nonaped_analyze::figures::Progress;

use super::{Outcome, load_one, write_figure};
use crate::cli::FigureArgs;

pub fn run(args: FigureArgs) -> anyhow::Result<Outcome> {
    let (analysis, outcome) = load_one(&args.file)?;
    if analysis.evaluations.is_empty() {
        anyhow::bail!("{} holds no evaluation", args.file.display());
    }
    let figure = Progress {
        evaluations: analysis.evaluations.iter().collect(),
        title: format!(
            "Progress of {} (seed {})",
            args.file.display(),
            analysis.run.seed
        ),
    };
    write_figure(&args.output, &figure)?;
    Ok(outcome)
}
