//! `analyze footprint`: Fig. 8, footprint patterns of chosen gaits.

use nonaped_analyze::figures::Footprint;
use nonaped_analyze::metrics::{EvaluationMetrics, Selection};

use super::{Outcome, load_one, write_figure};
use crate::cli::FootprintArgs;

pub fn run(args: FootprintArgs) -> anyhow::Result<Outcome> {
    let (analysis, outcome) = load_one(&args.file)?;
    let gaits: Vec<&EvaluationMetrics> = match args.best {
        Some(k) => {
            let selection = Selection {
                best: Some(k),
                ..Selection::default()
            };
            let mut best = selection.apply(&analysis.path, &analysis.evaluations)?;
            best.sort_by(|a, b| nonaped_analyze::metrics::by_fitness(a, b));
            // Fig. 8: improvement goes from top to bottom.
            best.reverse();
            best
        }
        None => {
            let selection = Selection {
                evaluations: args.evaluation.clone(),
                ..Selection::default()
            };
            let chosen = selection.apply(&analysis.path, &analysis.evaluations)?;
            // In the order given.
            args.evaluation
                .iter()
                .filter_map(|id| chosen.iter().copied().find(|e| e.evaluation_id == *id))
                .collect()
        }
    };
    if gaits.iter().all(|g| g.contacts.is_empty()) {
        anyhow::bail!(
            "{}: the chosen evaluations have no gait samples to draw",
            args.file.display()
        );
    }
    let figure = Footprint {
        gaits: gaits
            .into_iter()
            .map(|g| {
                (
                    format!(
                        "evaluation {} ({:.2} {})",
                        g.evaluation_id, g.fitness, g.fitness_unit
                    ),
                    g,
                )
            })
            .collect(),
    };
    write_figure(&args.output, &figure)?;
    Ok(outcome)
}
