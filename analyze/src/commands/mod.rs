//! The subcommands of `analyze`, one module each. Each returns whether its
//! input was cut off or damaged (exit code 3: finished with data loss).

pub mod compare;
pub mod dynamic_fraction;
pub mod export;
pub mod footprint;
pub mod gaits;
pub mod model;
pub mod progress;
pub mod study;
pub mod summary;
pub mod urdf;
pub mod view;

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use nonaped_analyze::figures;
use nonaped_analyze::metrics::{RecordAnalysis, analyze_record};
use nonaped_schemas::Completion;
use rayon::prelude::*;

/// Whether some input was cut off or damaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Complete,
    DataLoss,
}

/// Set once some input was found cut off or damaged (and warned of): a
/// command that then fails for want of data failed for the loss (exit 3).
pub static DATA_LOST: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

impl Outcome {
    /// Warns of a record that was not read whole, and says so.
    pub fn of(path: &Path, completion: &Completion, what: &str, evaluations: usize) -> Outcome {
        if !completion.is_finished() {
            DATA_LOST.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        match completion {
            Completion::Finished => return Outcome::Complete,
            Completion::Truncated { offset } => eprintln!(
                "warning: {} was not finished by its writer; {what} the {evaluations} evaluations before the cut at byte {offset}",
                path.display()
            ),
            damaged @ Completion::Damaged { .. } => eprintln!(
                "warning: {} is {damaged}; {what} the {evaluations} evaluations before the damage",
                path.display()
            ),
        }
        Outcome::DataLoss
    }

    /// Data loss in any input is data loss.
    pub fn and(self, other: Outcome) -> Outcome {
        if self == Outcome::Complete {
            other
        } else {
            self
        }
    }
}

/// Reads and analyses records in parallel, in the order given; warns of
/// each record that was not read whole.
fn load(files: &[PathBuf]) -> anyhow::Result<(Vec<RecordAnalysis>, Outcome)> {
    let analyses: Vec<RecordAnalysis> = files
        .par_iter()
        .map(|path| analyze_record(path))
        .collect::<Result<_, _>>()?;
    let outcome = analyses.iter().fold(Outcome::Complete, |outcome, a| {
        outcome.and(Outcome::of(
            &a.path,
            &a.completion,
            "analysed",
            a.evaluations.len(),
        ))
    });
    Ok((analyses, outcome))
}

/// One record, analysed.
fn load_one(path: &Path) -> anyhow::Result<(RecordAnalysis, Outcome)> {
    let (mut analyses, outcome) = load(&[path.to_owned()])?;
    let analysis = analyses.pop().context("one record read")?;
    Ok((analysis, outcome))
}

/// A file, or standard output.
fn output(path: &Option<PathBuf>) -> anyhow::Result<Box<dyn Write>> {
    Ok(match path {
        Some(path) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => Box::new(std::io::stdout().lock()),
    })
}

fn write_figure(path: &Path, figure: &impl figures::Figure) -> anyhow::Result<()> {
    figures::render(path, figure)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}
