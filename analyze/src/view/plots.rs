//! Series and text: actuator extensions (mm) and the 24 valve bits per
//! step; per evaluation its fitness and both dynamic fractions, and a text
//! panel with its genome.

use nonaped_schemas::contract::VALVE_COUNT;
use nonaped_schemas::{StampedCommand, StampedSample, proto};

use super::{Painter, Result, rerun};
use crate::metrics::EvaluationMetrics;

/// The series' names and styles.
pub(super) fn statics(painter: &Painter) -> Result<()> {
    let rec = &painter.rec;
    rec.log_static(
        "plots/extension_mm",
        &rerun::SeriesLines::new().with_names(
            painter
                .robot
                .actuators
                .iter()
                .map(|a| format!("a{} {}", a.index + 1, a.name)),
        ),
    )?;
    rec.log_static(
        "plots/valve_bits",
        &rerun::SeriesLines::new().with_names((1..=VALVE_COUNT).map(|v| {
            let k = v.div_ceil(2);
            let role = if v % 2 == 1 { "extend" } else { "retract" };
            format!("valve {v} (a{k} {role})")
        })),
    )?;
    for (entity, name) in [
        ("plots/fitness_m", "fitness (m)"),
        (
            "plots/dynamic_fraction/paper",
            "dynamic fraction (paper's rule)",
        ),
        (
            "plots/dynamic_fraction/support",
            "dynamic fraction (support polygon)",
        ),
    ] {
        rec.log_static(
            entity,
            &rerun::SeriesPoints::new()
                .with_names([name])
                .with_marker_sizes([3.0f32]),
        )?;
    }
    Ok(())
}

/// The evaluation's text panel at its start, and its fitness and dynamic
/// fractions at its end.
pub(super) fn evaluation(
    painter: &Painter,
    metrics: &EvaluationMetrics,
    genome: Option<&proto::Genome>,
    first_ns: u64,
    last_ns: u64,
) -> Result<()> {
    let rec = &painter.rec;
    let id = metrics.evaluation_id;
    rec.send_columns(
        "evaluation",
        painter.timelines(&[first_ns], id),
        rerun::TextDocument::update_fields()
            .with_text(describe(metrics, genome))
            .with_media_type(rerun::MediaType::markdown())
            .columns_of_unit_batches()?,
    )?;
    for (entity, value) in [
        ("plots/fitness_m", Some(metrics.fitness)),
        ("plots/dynamic_fraction/paper", metrics.dynamic_fraction),
        (
            "plots/dynamic_fraction/support",
            metrics.dynamic_fraction_support,
        ),
    ] {
        if let Some(value) = value.filter(|_| metrics.ok) {
            rec.send_columns(
                entity,
                painter.timelines(&[last_ns], id),
                rerun::Scalars::update_fields()
                    .with_scalars([value])
                    .columns_of_unit_batches()?,
            )?;
        }
    }
    Ok(())
}

/// The 24 valve bits of every step.
pub(super) fn valve_bits(painter: &Painter, id: u64, commands: &[StampedCommand]) -> Result<()> {
    let times: Vec<u64> = commands.iter().map(|c| c.log_time_ns).collect();
    painter.rec.send_columns(
        "plots/valve_bits",
        painter.timelines(&times, id),
        rerun::Scalars::update_fields()
            .with_scalars(commands.iter().flat_map(|c| {
                let bits = c.command.valves;
                (0..VALVE_COUNT).map(move |i| f64::from(bits >> i & 1))
            }))
            .columns(std::iter::repeat_n(VALVE_COUNT, commands.len()))?,
    )?;
    Ok(())
}

/// Every actuator's extension at every step, in millimetres.
pub(super) fn extensions(painter: &Painter, id: u64, samples: &[StampedSample]) -> Result<()> {
    let times: Vec<u64> = samples.iter().map(|s| s.log_time_ns).collect();
    let per_sample = samples
        .first()
        .map_or(0, |s| s.sample.actuator_extension_m.len());
    painter.rec.send_columns(
        "plots/extension_mm",
        painter.timelines(&times, id),
        rerun::Scalars::update_fields()
            .with_scalars(
                samples
                    .iter()
                    .flat_map(|s| s.sample.actuator_extension_m.iter().map(|e| e * 1e3)),
            )
            .columns(std::iter::repeat_n(per_sample, samples.len()))?,
    )?;
    Ok(())
}

fn describe(metrics: &EvaluationMetrics, genome: Option<&proto::Genome>) -> String {
    let percent = |f: Option<f64>| f.map_or("–".to_owned(), |f| format!("{:.1} %", f * 100.0));
    let mut text = format!(
        "# Evaluation {}\n\n| | |\n|---|---|\n| generation | {} |\n| genome | {} |\n| fitness | {:.4} m{} |\n| cycle period | {} |\n| dynamic fraction (paper's rule) | {} |\n| dynamic fraction (support polygon) | {} |\n",
        metrics.evaluation_id,
        metrics.generation,
        metrics.genome_id,
        metrics.fitness,
        if metrics.ok { "" } else { " (failed trial)" },
        metrics
            .cycle_period
            .map_or("–".to_owned(), |c| format!("{c} steps")),
        percent(metrics.dynamic_fraction),
        percent(metrics.dynamic_fraction_support),
    );
    if let Some(genome) = genome {
        let row = |values: &[u32]| {
            values
                .iter()
                .map(u32::to_string)
                .collect::<Vec<_>>()
                .join(" ")
        };
        text.push_str(&format!(
            "\n## Genome\n\n```\ninit {}\na    {}\nb    {}\n```\n",
            row(&genome.init),
            row(&genome.switch_a),
            row(&genome.switch_b)
        ));
    }
    text
}
