//! `analyze export`: the record's tables as Parquet.

use nonaped_analyze::export::export_parquet;

use super::Outcome;
use crate::cli::ExportArgs;

pub fn run(args: ExportArgs) -> anyhow::Result<Outcome> {
    let exported = export_parquet(&args.file, &args.parquet)?;
    let outcome = Outcome::of(
        &args.file,
        &exported.completion,
        "exported",
        exported.evaluations,
    );
    for (path, rows) in exported.tables {
        println!("{path}: {rows} rows");
    }
    Ok(outcome)
}
