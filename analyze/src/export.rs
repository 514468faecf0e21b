//! `analyze export`: a record's genomes, evaluations, valve commands and
//! sensor samples as Parquet tables.

use std::path::Path;

use nonaped_schemas::{FOOT_NAMES, Recording};
use polars::prelude::*;

/// Tables written: path and row count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Exported {
    pub tables: Vec<(String, usize)>,
}

fn col<T: ?Sized, V>(name: &str, values: V) -> Column
where
    Series: NamedFrom<V, T>,
{
    Column::new(name.into(), values)
}

/// Writes `genomes.parquet`, `evaluations.parquet`, `valve_commands.parquet`
/// and `sensor_samples.parquet` into `dir`.
pub fn export_parquet(recording: &Recording, dir: &Path) -> anyhow::Result<Exported> {
    std::fs::create_dir_all(dir)?;
    let g = &recording.genomes;
    let genomes = DataFrame::new_infer_height(vec![
        col("genome_id", g.iter().map(|g| g.id).collect::<Vec<_>>()),
        col(
            "generation",
            g.iter().map(|g| g.generation).collect::<Vec<_>>(),
        ),
        col(
            "cycle_period",
            g.iter().map(|g| g.cycle_period).collect::<Vec<_>>(),
        ),
        col("slot", g.iter().map(|g| g.slot).collect::<Vec<_>>()),
        col(
            "origin",
            g.iter()
                .map(|g| g.origin().as_str_name())
                .collect::<Vec<_>>(),
        ),
        col(
            "parent_ids",
            g.iter()
                .map(|g| {
                    g.parent_ids
                        .iter()
                        .map(u64::to_string)
                        .collect::<Vec<_>>()
                        .join(" ")
                })
                .collect::<Vec<_>>(),
        ),
        col(
            "operations",
            g.iter().map(|g| g.operations.join(" ")).collect::<Vec<_>>(),
        ),
        col(
            "init",
            g.iter()
                .map(|g| {
                    g.init
                        .iter()
                        .map(u32::to_string)
                        .collect::<Vec<_>>()
                        .join("")
                })
                .collect::<Vec<_>>(),
        ),
        col(
            "switch_a",
            g.iter()
                .map(|g| {
                    g.switch_a
                        .iter()
                        .map(u32::to_string)
                        .collect::<Vec<_>>()
                        .join(" ")
                })
                .collect::<Vec<_>>(),
        ),
        col(
            "switch_b",
            g.iter()
                .map(|g| {
                    g.switch_b
                        .iter()
                        .map(u32::to_string)
                        .collect::<Vec<_>>()
                        .join(" ")
                })
                .collect::<Vec<_>>(),
        ),
    ])?;
    let e = &recording.evaluations;
    let vec3 = |v: &Option<nonaped_schemas::proto::Vector3>, i: usize| {
        v.as_ref().map(|v| [v.x, v.y, v.z][i])
    };
    let evaluations = DataFrame::new_infer_height(vec![
        col("evaluation_id", e.iter().map(|e| e.id).collect::<Vec<_>>()),
        col(
            "genome_id",
            e.iter().map(|e| e.genome_id).collect::<Vec<_>>(),
        ),
        col(
            "generation",
            e.iter().map(|e| e.generation).collect::<Vec<_>>(),
        ),
        col("slot", e.iter().map(|e| e.slot).collect::<Vec<_>>()),
        col("fitness", e.iter().map(|e| e.fitness).collect::<Vec<_>>()),
        col(
            "status",
            e.iter()
                .map(|e| e.status().as_str_name())
                .collect::<Vec<_>>(),
        ),
        col(
            "displacement_x_m",
            e.iter()
                .map(|e| vec3(&e.displacement_m, 0))
                .collect::<Vec<_>>(),
        ),
        col(
            "displacement_y_m",
            e.iter()
                .map(|e| vec3(&e.displacement_m, 1))
                .collect::<Vec<_>>(),
        ),
        col(
            "displacement_z_m",
            e.iter()
                .map(|e| vec3(&e.displacement_m, 2))
                .collect::<Vec<_>>(),
        ),
        col("steps", e.iter().map(|e| e.steps).collect::<Vec<_>>()),
        col(
            "error",
            e.iter().map(|e| e.error.as_str()).collect::<Vec<_>>(),
        ),
    ])?;
    let v = &recording.valves;
    let valves = DataFrame::new_infer_height(vec![
        col(
            "evaluation_id",
            v.iter().map(|v| v.evaluation_id).collect::<Vec<_>>(),
        ),
        col("step", v.iter().map(|v| v.step).collect::<Vec<_>>()),
        col("time_ns", v.iter().map(|v| v.time_ns).collect::<Vec<_>>()),
        col("valves", v.iter().map(|v| v.valves).collect::<Vec<_>>()),
    ])?;
    let s = &recording.sensors;
    let mut columns = vec![
        col(
            "evaluation_id",
            s.iter().map(|s| s.evaluation_id).collect::<Vec<_>>(),
        ),
        col("step", s.iter().map(|s| s.step).collect::<Vec<_>>()),
        col("time_ns", s.iter().map(|s| s.time_ns).collect::<Vec<_>>()),
    ];
    for (i, foot) in FOOT_NAMES.iter().enumerate() {
        columns.push(col(
            &format!("contact_{foot}"),
            s.iter()
                .map(|s| s.foot_contact.get(i).copied())
                .collect::<Vec<_>>(),
        ));
    }
    for k in 0..nonaped_schemas::ACTUATOR_COUNT {
        columns.push(col(
            &format!("extension_{}_m", k + 1),
            s.iter()
                .map(|s| s.actuator_extension_m.get(k).copied())
                .collect::<Vec<_>>(),
        ));
    }
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        columns.push(col(
            &format!("com_{axis}_m"),
            s.iter()
                .map(|s| vec3(&s.center_of_mass_m, i))
                .collect::<Vec<_>>(),
        ));
    }
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        columns.push(col(
            &format!("marker_{axis}_m"),
            s.iter().map(|s| vec3(&s.marker_m, i)).collect::<Vec<_>>(),
        ));
    }
    let sensors = DataFrame::new_infer_height(columns)?;
    let mut tables = Vec::new();
    for (name, mut frame) in [
        ("genomes", genomes),
        ("evaluations", evaluations),
        ("valve_commands", valves),
        ("sensor_samples", sensors),
    ] {
        let path = dir.join(format!("{name}.parquet"));
        let file = std::fs::File::create(&path)?;
        ParquetWriter::new(file).finish(&mut frame)?;
        tables.push((path.display().to_string(), frame.height()));
    }
    Ok(Exported { tables })
}
