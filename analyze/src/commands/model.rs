//! `analyze model RUN.mcap`: a model-assisted run's model steps.

use std::io::Write;

use nonaped_analyze::model::ModelSteps;
use nonaped_analyze::table::{self, Format};

use super::{Outcome, output};
use crate::cli::ModelArgs;

pub fn run(args: ModelArgs) -> anyhow::Result<Outcome> {
    if args.format == Format::Parquet && args.output.is_none() {
        anyhow::bail!("--format parquet needs -o PATH (Parquet is binary)");
    }
    let steps = ModelSteps::read(&args.file)?;
    let outcome = Outcome::of(&args.file, &steps.completion, "read", steps.rows.len());
    let mut out = output(&args.output)?;
    table::write_table(&steps.table()?, args.format, &mut out)?;
    out.flush()?;
    Ok(outcome)
}
