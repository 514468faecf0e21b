//! Tables as Arrow record batches, and their outputs: an aligned table for a
//! terminal, CSV, JSON (an array of rows) or Parquet.
//!
//! Arrow rather than a dataframe library: the tables are built once, a
//! column at a time, and written out; nothing queries them. The arrow-rs
//! arrays are the ones the Rerun SDK is built on, so the build holds one
//! Arrow implementation.

use std::io::Write;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, ListBuilder, RecordBatch, StringArray,
    StringBuilder, UInt32Array, UInt32Builder, UInt64Array, UInt64Builder,
};
use arrow::error::ArrowError;
use arrow::util::display::{ArrayFormatter, FormatOptions};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::properties::WriterProperties;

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

/// A value a column holds; `Option` for a column with nulls.
pub trait Cell: Sized {
    /// The column of `values`.
    fn array(values: Vec<Self>) -> ArrayRef;
}

macro_rules! cells {
    ($($value:ty => $array:ty),* $(,)?) => {
        $(
            impl Cell for $value {
                fn array(values: Vec<Self>) -> ArrayRef {
                    Arc::new(<$array>::from(values))
                }
            }
        )*
    };
}

cells!(
    u32 => UInt32Array,
    Option<u32> => UInt32Array,
    u64 => UInt64Array,
    Option<u64> => UInt64Array,
    f64 => Float64Array,
    Option<f64> => Float64Array,
    bool => BooleanArray,
    &str => StringArray,
    String => StringArray,
);

/// A list column's values: one list per row.
pub trait ListCell: Sized {
    /// The list column of `rows`.
    fn lists(rows: &[Vec<Self>]) -> ArrayRef;
}

macro_rules! list_cells {
    ($($value:ty => $builder:ty),* $(,)?) => {
        $(
            impl ListCell for $value {
                fn lists(rows: &[Vec<Self>]) -> ArrayRef {
                    let mut builder = ListBuilder::new(<$builder>::new());
                    for row in rows {
                        builder.values().extend(row.iter().cloned().map(Some));
                        builder.append(true);
                    }
                    Arc::new(builder.finish())
                }
            }
        )*
    };
}

list_cells!(u32 => UInt32Builder, u64 => UInt64Builder, String => StringBuilder);

/// A named column.
pub type Column = (String, ArrayRef);

/// The column `name` of `values`.
pub fn column_of<V: Cell>(name: &str, values: Vec<V>) -> Column {
    (name.to_owned(), V::array(values))
}

/// The list column `name` of `rows`.
pub fn list_column_of<V: ListCell>(name: &str, rows: &[Vec<V>]) -> Column {
    (name.to_owned(), V::lists(rows))
}

/// The column `name`: `value` of each of `rows`.
pub(crate) fn column<'a, R, V: Cell>(
    name: &str,
    rows: &'a [R],
    value: impl Fn(&'a R) -> V,
) -> Column {
    column_of(name, rows.iter().map(value).collect())
}

/// A table of `columns`, all of one length.
pub fn table(columns: Vec<Column>) -> Result<RecordBatch, ArrowError> {
    RecordBatch::try_from_iter(columns)
}

/// One row per evaluation: run, evaluation_id, generation, genome_id,
/// fitness, cycle_period, dynamic_fraction, dynamic_fraction_support.
pub fn dynamic_fraction_table(rows: &[&EvaluationMetrics]) -> Result<RecordBatch, ArrowError> {
    table(vec![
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

/// A table that could not be built or written.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("cannot build the table")]
    Arrow(#[from] ArrowError),
    #[error("cannot write the table as Parquet")]
    Parquet(#[from] ParquetError),
    #[error("cannot write the table")]
    Io(#[from] std::io::Error),
}

/// Writes `table` to `out` in `format`.
pub fn write_table(
    table: &RecordBatch,
    format: Format,
    out: &mut dyn Write,
) -> Result<(), TableError> {
    match format {
        Format::Table => write_aligned(table, out)?,
        Format::Csv => write_csv(table, out)?,
        Format::Json => {
            let mut writer = arrow::json::WriterBuilder::new()
                .with_explicit_nulls(true)
                .build::<_, arrow::json::writer::JsonArray>(out);
            writer.write(table)?;
            writer.finish()?;
        }
        Format::Parquet => {
            // The writer wants a `Send` sink; tables written this way are
            // small (a row per run or gait), so through a buffer.
            let mut bytes = Vec::new();
            write_parquet(table, &mut bytes)?;
            out.write_all(&bytes)?;
        }
    }
    Ok(())
}

/// Writes `table` as a Parquet file, zstd-compressed.
pub fn write_parquet(table: &RecordBatch, out: impl Write + Send) -> Result<(), ParquetError> {
    let properties = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let mut writer = ArrowWriter::try_new(out, table.schema(), Some(properties))?;
    writer.write(table)?;
    writer.close()?;
    Ok(())
}

/// Each column's cells as text, `None` for a null; floats through `float`.
fn cells(
    table: &RecordBatch,
    float: fn(f64) -> String,
) -> Result<Vec<Vec<Option<String>>>, ArrowError> {
    let options = FormatOptions::default();
    table
        .columns()
        .iter()
        .map(|column| {
            let floats = column.as_any().downcast_ref::<Float64Array>();
            let formatter = ArrayFormatter::try_new(column.as_ref(), &options)?;
            Ok((0..column.len())
                .map(|row| {
                    column.is_valid(row).then(|| match floats {
                        Some(values) => float(values.value(row)),
                        None => formatter.value(row).to_string(),
                    })
                })
                .collect())
        })
        .collect()
}

/// Every row as CSV: a header, nulls empty, text quoted where it must be.
fn write_csv(table: &RecordBatch, out: &mut dyn Write) -> Result<(), TableError> {
    fn field(text: &str) -> std::borrow::Cow<'_, str> {
        if text.contains([',', '"', '\n', '\r']) {
            format!("\"{}\"", text.replace('"', "\"\"")).into()
        } else {
            text.into()
        }
    }
    let schema = table.schema();
    let names: Vec<_> = schema.fields().iter().map(|f| field(f.name())).collect();
    writeln!(out, "{}", names.join(","))?;
    // Floats in full: the shortest text that reads back as the same value.
    let cells = cells(table, |v| v.to_string())?;
    for row in 0..table.num_rows() {
        let line: Vec<_> = cells
            .iter()
            .map(|column| column[row].as_deref().map(field).unwrap_or_default())
            .collect();
        writeln!(out, "{}", line.join(","))?;
    }
    Ok(())
}

/// Every row, columns padded to their widest cell; numbers right-aligned,
/// floats to four places, nulls as `-`.
pub fn write_aligned(table: &RecordBatch, out: &mut dyn Write) -> Result<(), TableError> {
    let schema = table.schema();
    let cells: Vec<Vec<String>> = cells(table, |v| format!("{v:.4}"))?
        .into_iter()
        .map(|column| {
            column
                .into_iter()
                .map(|cell| cell.unwrap_or_else(|| "-".to_owned()))
                .collect()
        })
        .collect();
    let widths: Vec<usize> = schema
        .fields()
        .iter()
        .zip(&cells)
        .map(|(field, cells)| {
            cells
                .iter()
                .map(String::len)
                .chain([field.name().len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let numeric: Vec<bool> = schema
        .fields()
        .iter()
        .map(|f| f.data_type().is_numeric())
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
        line(schema.fields().iter().map(|f| f.name().as_str()).collect())
    )?;
    for row in 0..table.num_rows() {
        writeln!(
            out,
            "{}",
            line(cells.iter().map(|c| c[row].as_str()).collect())
        )?;
    }
    Ok(())
}
