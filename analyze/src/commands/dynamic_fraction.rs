//! `analyze dynamic-fraction`: a row per evaluation of every record given.

use std::io::Write;

use nonaped_analyze::table::{self, Format};

use super::{Outcome, load, output};
use crate::cli::DynamicFractionArgs;

pub fn run(args: DynamicFractionArgs) -> anyhow::Result<Outcome> {
    if args.format == Format::Parquet && args.output.is_none() {
        anyhow::bail!("--format parquet needs -o PATH (Parquet is binary)");
    }
    let (analyses, outcome) = load(&args.files)?;
    let selection = args.selection.selection();
    let mut rows = Vec::new();
    for analysis in &analyses {
        rows.extend(selection.apply(&analysis.path, &analysis.evaluations)?);
    }
    let rows = table::dynamic_fraction_table(&rows)?;
    let mut out = output(&args.output)?;
    table::write_table(&rows, args.format, &mut out)?;
    out.flush()?;
    Ok(outcome)
}
