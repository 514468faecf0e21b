//! `analyze export`: a record's genomes, evaluations, valve commands and
//! sensor samples as Parquet tables, read in one pass. Genome rows and
//! lineage are list columns.

use std::path::Path;

use nonaped_schemas::contract::{ACTUATOR_COUNT, FOOT_COUNT, FOOT_NAMES, StepSample};
use nonaped_schemas::{
    Completion, EvaluationRecord, ReadError, RecordEvent, RecordStream, StreamOptions, proto,
};

use crate::table::{
    Column, TableError, column_of as col, list_column_of as list, table, write_parquet,
};

/// Errors of exporting a record.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("cannot create {path}")]
    Create {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("cannot build or write the {table} table")]
    Table {
        table: &'static str,
        source: TableError,
    },
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Exported {
    /// Each table's path and row count.
    pub tables: Vec<(String, usize)>,
    /// How the record ended; a cut-off record is exported up to the cut.
    pub completion: Completion,
    /// Evaluations exported.
    pub evaluations: usize,
}

/// `genomes.parquet`: a row per evaluated genome.
#[derive(Default)]
struct Genomes {
    genome_id: Vec<u64>,
    generation: Vec<u32>,
    cycle_period: Vec<u32>,
    slot: Vec<u32>,
    origin: Vec<&'static str>,
    parent_ids: Vec<Vec<u64>>,
    operations: Vec<Vec<String>>,
    init: Vec<Vec<u32>>,
    switch_a: Vec<Vec<u32>>,
    switch_b: Vec<Vec<u32>>,
}

impl Genomes {
    fn push(&mut self, g: &proto::Genome) {
        self.genome_id.push(g.id);
        self.generation.push(g.generation);
        self.cycle_period.push(g.cycle_period);
        self.slot.push(g.slot);
        self.origin.push(g.origin().as_str_name());
        self.parent_ids.push(g.parent_ids.clone());
        self.operations.push(g.operations.clone());
        self.init.push(g.init.clone());
        self.switch_a.push(g.switch_a.clone());
        self.switch_b.push(g.switch_b.clone());
    }

    fn columns(self) -> Vec<Column> {
        vec![
            col("genome_id", self.genome_id),
            col("generation", self.generation),
            col("cycle_period", self.cycle_period),
            col("slot", self.slot),
            col("origin", self.origin),
            list("parent_ids", &self.parent_ids),
            list("operations", &self.operations),
            list("init", &self.init),
            list("switch_a", &self.switch_a),
            list("switch_b", &self.switch_b),
        ]
    }
}

/// `evaluations.parquet`: a row per evaluation.
#[derive(Default)]
struct Evaluations {
    evaluation_id: Vec<u64>,
    genome_id: Vec<u64>,
    generation: Vec<u32>,
    slot: Vec<u32>,
    fitness: Vec<f64>,
    fitness_kind: Vec<&'static str>,
    status: Vec<&'static str>,
    displacement_m: [Vec<Option<f64>>; 3],
    steps: Vec<u32>,
    error: Vec<String>,
}

impl Evaluations {
    fn push(&mut self, e: &proto::Evaluation) {
        self.evaluation_id.push(e.id);
        self.genome_id.push(e.genome_id);
        self.generation.push(e.generation);
        self.slot.push(e.slot);
        self.fitness.push(e.fitness);
        self.fitness_kind.push(e.fitness_kind().as_str_name());
        self.status.push(e.status().as_str_name());
        let d = e.displacement_m.map(|d| [d.x, d.y, d.z]);
        for (axis, column) in self.displacement_m.iter_mut().enumerate() {
            column.push(d.map(|d| d[axis]));
        }
        self.steps.push(e.steps);
        self.error.push(e.error.clone());
    }

    fn columns(self) -> Vec<Column> {
        let [x, y, z] = self.displacement_m;
        vec![
            col("evaluation_id", self.evaluation_id),
            col("genome_id", self.genome_id),
            col("generation", self.generation),
            col("slot", self.slot),
            col("fitness", self.fitness),
            col("fitness_kind", self.fitness_kind),
            col("status", self.status),
            col("displacement_x_m", x),
            col("displacement_y_m", y),
            col("displacement_z_m", z),
            col("steps", self.steps),
            col("error", self.error),
        ]
    }
}

/// `valve_commands.parquet`: a row per control step.
#[derive(Default)]
struct ValveCommands {
    evaluation_id: Vec<u64>,
    step: Vec<u32>,
    time_ns: Vec<u64>,
    valves: Vec<u32>,
}

impl ValveCommands {
    fn push(&mut self, c: &proto::ValveCommand) {
        self.evaluation_id.push(c.evaluation_id);
        self.step.push(c.step);
        self.time_ns.push(c.time_ns);
        self.valves.push(c.valves);
    }

    fn columns(self) -> Vec<Column> {
        vec![
            col("evaluation_id", self.evaluation_id),
            col("step", self.step),
            col("time_ns", self.time_ns),
            col("valves", self.valves),
        ]
    }
}

/// `sensor_samples.parquet`: a row per control step, a column per foot,
/// actuator and coordinate.
#[derive(Default)]
struct SensorSamples {
    evaluation_id: Vec<u64>,
    step: Vec<u32>,
    time_ns: Vec<u64>,
    contact: [Vec<bool>; FOOT_COUNT],
    extension_m: [Vec<f64>; ACTUATOR_COUNT],
    com_m: [Vec<f64>; 3],
    marker_m: [Vec<f64>; 3],
}

impl SensorSamples {
    fn push(&mut self, evaluation_id: u64, s: &StepSample) {
        self.evaluation_id.push(evaluation_id);
        self.step.push(s.step);
        self.time_ns.push(s.time_ns);
        for (column, &c) in self.contact.iter_mut().zip(&s.foot_contact) {
            column.push(c);
        }
        for (column, &e) in self.extension_m.iter_mut().zip(&s.actuator_extension_m) {
            column.push(e);
        }
        for axis in 0..3 {
            self.com_m[axis].push(s.center_of_mass_m[axis]);
            self.marker_m[axis].push(s.marker_m[axis]);
        }
    }

    fn columns(self) -> Vec<Column> {
        let mut columns = vec![
            col("evaluation_id", self.evaluation_id),
            col("step", self.step),
            col("time_ns", self.time_ns),
        ];
        for (foot, values) in FOOT_NAMES.iter().zip(self.contact) {
            columns.push(col(&format!("contact_{foot}"), values));
        }
        for (k, values) in self.extension_m.into_iter().enumerate() {
            columns.push(col(&format!("extension_{}_m", k + 1), values));
        }
        let axes = ["x", "y", "z"];
        for (axis, values) in axes.iter().zip(self.com_m) {
            columns.push(col(&format!("com_{axis}_m"), values));
        }
        for (axis, values) in axes.iter().zip(self.marker_m) {
            columns.push(col(&format!("marker_{axis}_m"), values));
        }
        columns
    }
}

/// All four tables, filled an evaluation at a time.
#[derive(Default)]
struct Tables {
    genomes: Genomes,
    evaluations: Evaluations,
    valves: ValveCommands,
    sensors: SensorSamples,
}

impl Tables {
    fn push(&mut self, record: &EvaluationRecord) {
        if let Some(genome) = &record.genome {
            self.genomes.push(genome);
        }
        self.evaluations.push(&record.evaluation);
        for stamped in &record.commands {
            self.valves.push(&stamped.command);
        }
        for stamped in &record.samples {
            self.sensors.push(record.evaluation.id, &stamped.sample);
        }
    }
}

/// Writes `genomes.parquet`, `evaluations.parquet`, `valve_commands.parquet`
/// and `sensor_samples.parquet` of the record at `path` into `dir`.
pub fn export_parquet(path: &Path, dir: &Path) -> Result<Exported, ExportError> {
    let mut stream = RecordStream::open(path, StreamOptions::STEPS)?;
    let mut tables = Tables::default();
    let mut evaluations = 0;
    for event in stream.by_ref() {
        if let RecordEvent::Evaluation(record) = event {
            tables.push(&record);
            evaluations += 1;
        }
    }
    let completion = stream.into_end().completion;
    std::fs::create_dir_all(dir).map_err(|source| ExportError::Create {
        path: dir.to_owned(),
        source,
    })?;
    let tables = [
        ("genomes", tables.genomes.columns()),
        ("evaluations", tables.evaluations.columns()),
        ("valve_commands", tables.valves.columns()),
        ("sensor_samples", tables.sensors.columns()),
    ];
    let mut written = Vec::new();
    for (name, columns) in tables {
        let failed = |source| ExportError::Table {
            table: name,
            source,
        };
        let batch = table(columns).map_err(|e| failed(e.into()))?;
        let out = dir.join(format!("{name}.parquet"));
        let file = std::fs::File::create(&out).map_err(|source| ExportError::Create {
            path: out.clone(),
            source,
        })?;
        write_parquet(&batch, std::io::BufWriter::new(file)).map_err(|e| failed(e.into()))?;
        written.push((out.display().to_string(), batch.num_rows()));
    }
    Ok(Exported {
        tables: written,
        completion,
        evaluations,
    })
}
