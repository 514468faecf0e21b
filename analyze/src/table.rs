//! The dynamic-fraction table as a polars DataFrame, and its outputs: an
//! aligned table for a terminal, CSV, JSON (an array of rows) or Parquet.

use std::io::Write;

use polars::prelude::*;

use crate::metrics::EvaluationMetrics;

/// Output formats of a table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Aligned columns, for reading.
    Table,
    Csv,
    Json,
    Parquet,
}

/// The column `name`: `value` of each of `rows`.
pub(crate) fn column<'a, R, V>(name: &str, rows: &'a [R], value: impl Fn(&'a R) -> V) -> Column
where
    Series: NamedFrom<Vec<V>, [V]>,
{
    Column::new(name.into(), rows.iter().map(value).collect::<Vec<_>>())
}

/// One row per evaluation: run, evaluation_id, generation, genome_id,
/// fitness, cycle_period, dynamic_fraction, dynamic_fraction_support.
pub fn dynamic_fraction_frame(rows: &[&EvaluationMetrics]) -> PolarsResult<DataFrame> {
    DataFrame::new_infer_height(vec![
        column("run", rows, |r| r.run.as_str()),
        column("evaluation_id", rows, |r| r.evaluation_id),
        column("generation", rows, |r| r.generation),
        column("genome_id", rows, |r| r.genome_id),
        column("fitness", rows, |r| r.fitness),
        column("cycle_period", rows, |r| r.cycle_period),
        column("dynamic_fraction", rows, |r| r.dynamic_fraction),
        column("dynamic_fraction_support", rows, |r| {
            r.dynamic_fraction_support
        }),
    ])
}

/// A table that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("cannot write the table")]
    Polars(#[from] PolarsError),
    #[error("cannot write the table")]
    Io(#[from] std::io::Error),
}

/// Writes `frame` to `out` in `format`.
pub fn write_frame(
    frame: &mut DataFrame,
    format: Format,
    out: &mut dyn Write,
) -> Result<(), TableError> {
    match format {
        Format::Table => write_aligned(frame, out)?,
        Format::Csv => CsvWriter::new(out).finish(frame)?,
        Format::Json => JsonWriter::new(out)
            .with_json_format(JsonFormat::Json)
            .finish(frame)?,
        Format::Parquet => {
            ParquetWriter::new(out).finish(frame)?;
        }
    }
    Ok(())
}

fn cell(column: &Column, row: usize) -> String {
    match column.get(row) {
        Ok(AnyValue::Null) | Err(_) => "-".to_owned(),
        Ok(AnyValue::Float64(v)) => format!("{v:.4}"),
        Ok(AnyValue::String(s)) => s.to_owned(),
        Ok(value) => value.to_string(),
    }
}

/// Every row, columns padded to their widest cell; numbers right-aligned.
pub fn write_aligned(frame: &DataFrame, out: &mut dyn Write) -> std::io::Result<()> {
    let columns = frame.columns();
    let cells: Vec<Vec<String>> = columns
        .iter()
        .map(|column| (0..frame.height()).map(|row| cell(column, row)).collect())
        .collect();
    let widths: Vec<usize> = columns
        .iter()
        .zip(&cells)
        .map(|(column, cells)| {
            cells
                .iter()
                .map(String::len)
                .chain([column.name().len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let numeric: Vec<bool> = columns
        .iter()
        .map(|c| c.dtype().is_primitive_numeric())
        .collect();
    let line = |values: Vec<&str>| -> String {
        values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                if numeric[i] {
                    format!("{v:>width$}", width = widths[i])
                } else {
                    format!("{v:<width$}", width = widths[i])
                }
            })
            .collect::<Vec<_>>()
            .join("  ")
            .trim_end()
            .to_owned()
    };
    writeln!(
        out,
        "{}",
        line(columns.iter().map(|c| c.name().as_str()).collect())
    )?;
    for row in 0..frame.height() {
        writeln!(
            out,
            "{}",
            line(cells.iter().map(|c| c[row].as_str()).collect())
        )?;
    }
    Ok(())
}
