//! A model-assisted run's model steps (its `/model` topic) beside the
//! trials they chose: how the candidate models converged, what they
//! predicted for each trial and what the robot measured.

use std::collections::BTreeMap;
use std::path::Path;

use arrow::array::RecordBatch;
use arrow::error::ArrowError;
use nonaped_schemas::contract::marker_displacement_xy;
use nonaped_schemas::{Completion, ReadError, Recording, StreamOptions, proto};

use crate::table::column_of;

/// One model step and the trial it chose.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    pub step: proto::ModelStep,
    /// The trial's fitness on the robot, where it completed.
    pub fitness: Option<f64>,
    /// The marker's distance from at rest before to at rest after, metres.
    pub measured_distance_m: Option<f64>,
    /// The best fitness of this trial and those before it.
    pub best_fitness: Option<f64>,
}

impl StepRow {
    /// The models' mean prediction less what the robot measured, metres
    /// (model steps only).
    pub fn prediction_error_m(&self) -> Option<f64> {
        if self.step.candidates.is_empty() {
            return None;
        }
        Some(self.step.predicted_mean_m - self.measured_distance_m?)
    }

    /// Over the candidates, each parameter's mean and (population)
    /// standard deviation.
    pub fn parameter_spread(&self, key: &str) -> Option<(f64, f64)> {
        let values: Vec<f64> = self
            .step
            .candidates
            .iter()
            .filter_map(|c| c.parameters.iter().find(|p| p.key == key).map(|p| p.value))
            .collect();
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        Some((mean, variance.sqrt()))
    }
}

/// A model-assisted record's steps.
#[derive(Debug, Clone)]
pub struct ModelSteps {
    pub completion: Completion,
    /// The parameters the models fit, as `/run` names them.
    pub keys: Vec<String>,
    pub rows: Vec<StepRow>,
}

/// Why a record's model steps cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(
        "{0} is not a model-assisted run (its /run has no model_assisted settings; evolve --model-assisted makes one)"
    )]
    NotAssisted(String),
}

impl ModelSteps {
    pub fn read(path: &Path) -> Result<ModelSteps, ModelError> {
        let recording = Recording::read(path, StreamOptions::SUMMARY)?;
        let Some(settings) = &recording.run.model_assisted else {
            return Err(ModelError::NotAssisted(path.display().to_string()));
        };
        let keys = settings.parameters.iter().map(|p| p.key.clone()).collect();
        let evaluations: BTreeMap<u64, &proto::Evaluation> = recording
            .evaluations
            .iter()
            .map(|e| (e.evaluation.id, &e.evaluation))
            .collect();
        let mut best: Option<f64> = None;
        let rows = recording
            .model_steps
            .iter()
            .map(|step| {
                let evaluation = evaluations
                    .get(&step.evaluation_id)
                    .filter(|e| e.status() == proto::EvaluationStatus::Ok);
                let fitness = evaluation.map(|e| e.fitness);
                if let Some(f) = fitness {
                    best = Some(best.map_or(f, |b| b.max(f)));
                }
                StepRow {
                    step: step.clone(),
                    fitness,
                    measured_distance_m: evaluation
                        .and_then(|e| marker_displacement_xy(e, true))
                        .map(|d| d.length()),
                    best_fitness: best,
                }
            })
            .collect();
        Ok(ModelSteps {
            completion: recording.completion,
            keys,
            rows,
        })
    }

    /// A row per step: its choice, κ, the models' prediction and the
    /// robot's measure, and each parameter's mean and spread over the
    /// candidates.
    pub fn table(&self) -> Result<RecordBatch, ArrowError> {
        let r = &self.rows;
        let model = |f: &dyn Fn(&StepRow) -> f64| {
            r.iter()
                .map(|row| (!row.step.candidates.is_empty()).then(|| f(row)))
                .collect::<Vec<_>>()
        };
        let mut columns = vec![
            column_of("step", r.iter().map(|s| s.step.step).collect()),
            column_of(
                "evaluation_id",
                r.iter().map(|s| s.step.evaluation_id).collect(),
            ),
            column_of(
                "choice",
                r.iter()
                    .map(|s| choice_name(s.step.choice()).to_owned())
                    .collect(),
            ),
            column_of(
                "fitted_trials",
                r.iter().map(|s| s.step.fitted_trials).collect(),
            ),
            column_of("kappa", model(&|s| s.step.kappa)),
            column_of("predicted_mean_m", model(&|s| s.step.predicted_mean_m)),
            column_of("predicted_spread_m", model(&|s| s.step.predicted_spread_m)),
            column_of(
                "measured_distance_m",
                r.iter().map(|s| s.measured_distance_m).collect(),
            ),
            column_of(
                "prediction_error_m",
                r.iter().map(StepRow::prediction_error_m).collect(),
            ),
            column_of("fitness", r.iter().map(|s| s.fitness).collect()),
            column_of("best_fitness", r.iter().map(|s| s.best_fitness).collect()),
        ];
        for key in &self.keys {
            let short = key.rsplit('.').next().unwrap_or(key);
            let spread = |pick: fn((f64, f64)) -> f64| {
                r.iter()
                    .map(|s| s.parameter_spread(key).map(pick))
                    .collect::<Vec<_>>()
            };
            columns.push(column_of(&format!("{short}_mean"), spread(|p| p.0)));
            columns.push(column_of(&format!("{short}_spread"), spread(|p| p.1)));
        }
        columns.push(column_of("seconds", model(&|s| s.step.seconds)));
        crate::table::table(columns)
    }
}

/// The choice as the tables name it.
pub fn choice_name(choice: proto::ModelChoice) -> &'static str {
    match choice {
        proto::ModelChoice::Initial => "initial",
        proto::ModelChoice::Explore => "explore",
        proto::ModelChoice::Exploit => "exploit",
        proto::ModelChoice::Unspecified => "unspecified",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(push: f64, predicted: f64) -> proto::CandidateModel {
        proto::CandidateModel {
            parameters: vec![proto::ModelParameterValue {
                key: "actuator.push_force_n".to_owned(),
                value: push,
            }],
            predicted_distance_m: predicted,
            ..proto::CandidateModel::default()
        }
    }

    #[test]
    fn a_step_s_spread_and_error_by_hand() {
        let row = StepRow {
            step: proto::ModelStep {
                candidates: vec![candidate(30.0, 0.5), candidate(40.0, 0.7)],
                predicted_mean_m: 0.6,
                ..proto::ModelStep::default()
            },
            fitness: Some(100.0),
            measured_distance_m: Some(0.5),
            best_fitness: Some(100.0),
        };
        assert_eq!(
            row.parameter_spread("actuator.push_force_n"),
            Some((35.0, 5.0))
        );
        assert_eq!(row.parameter_spread("mass.rod_kg"), None);
        let error = row.prediction_error_m().expect("a model step");
        assert!((error - 0.1).abs() < 1e-12);
        // An initial trial has no model to be wrong.
        let initial = StepRow {
            step: proto::ModelStep::default(),
            ..row
        };
        assert_eq!(initial.prediction_error_m(), None);
    }
}
