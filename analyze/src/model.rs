//! A model-assisted run's model steps (its `/model` topic) beside the
//! trials they chose: how the candidate models converged, what they
//! predicted for each trial and what the robot measured.

use std::collections::BTreeMap;
use std::path::Path;

use arrow::array::RecordBatch;
use arrow::error::ArrowError;
use nonaped_schemas::contract::{fitness_unit, marker_displacement_xy};
use nonaped_schemas::params::RobotParams;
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
        mean_and_spread(&self.candidate_values(key))
    }

    /// Each candidate's value of parameter `key`.
    pub fn candidate_values(&self, key: &str) -> Vec<f64> {
        self.step
            .candidates
            .iter()
            .filter_map(|c| c.parameters.iter().find(|p| p.key == key).map(|p| p.value))
            .collect()
    }
}

/// A model-assisted record's steps.
#[derive(Debug, Clone)]
pub struct ModelSteps {
    pub completion: Completion,
    /// The parameters the models fit, as `/run` names them.
    pub keys: Vec<String>,
    /// Each one's box (low, high), in the order of `keys`.
    pub boxes: Vec<(f64, f64)>,
    /// The record's parameter set (`/run`'s, the model the run started
    /// from); `None` where it does not read as one.
    pub record_parameters: Option<RobotParams>,
    /// The unit of the trials' fitness (`px` from a camera).
    pub fitness_unit: &'static str,
    /// The parameters measured on the robot (`evolve --model-measured`),
    /// set in every candidate and not fitted: key and value.
    pub measured: Vec<(String, f64)>,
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
        let boxes = settings
            .parameters
            .iter()
            .map(|p| (p.low, p.high))
            .collect();
        let record_parameters =
            RobotParams::from_toml_str(&recording.run.robot_parameters_toml).ok();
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
            boxes,
            record_parameters,
            fitness_unit: recording
                .evaluations
                .first()
                .map_or("px", |e| fitness_unit(e.evaluation.fitness_kind())),
            measured: settings
                .measured
                .iter()
                .map(|m| (m.key.clone(), m.value))
                .collect(),
            rows,
        })
    }

    /// The figure of how the models converged, with the parameters the
    /// robot truly has drawn beside theirs where they are known (an
    /// emulator's `--true-params`).
    pub fn convergence(&self, truth: Option<&RobotParams>) -> Convergence {
        let trials = self
            .rows
            .iter()
            .map(|row| TrialPoint {
                trial: row.step.step + 1,
                choice: row.step.choice(),
                predicted: (!row.step.candidates.is_empty())
                    .then_some((row.step.predicted_mean_m, row.step.predicted_spread_m)),
                measured_m: row.measured_distance_m,
                fitness: row.fitness,
                best_fitness: row.best_fitness,
            })
            .collect();
        let parameters = self
            .keys
            .iter()
            .zip(&self.boxes)
            .map(|(key, &bounds)| ParameterTrace {
                key: key.clone(),
                bounds,
                record: self
                    .record_parameters
                    .as_ref()
                    .and_then(|p| p.value_of(key)),
                truth: truth.and_then(|p| p.value_of(key)),
                steps: self
                    .rows
                    .iter()
                    .filter(|row| !row.step.candidates.is_empty())
                    .map(|row| (row.step.step + 1, row.candidate_values(key)))
                    .collect(),
            })
            .collect();
        Convergence {
            trials,
            parameters,
            fitness_unit: self.fitness_unit,
        }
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

/// What [`crate::figures`] draws of a model-assisted run: per trial the
/// models' prediction and the robot's measure, and per fitted parameter
/// the candidates' values at each model step.
#[derive(Debug, Clone, PartialEq)]
pub struct Convergence {
    pub trials: Vec<TrialPoint>,
    pub parameters: Vec<ParameterTrace>,
    pub fitness_unit: &'static str,
}

/// One hardware trial of a model-assisted run.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialPoint {
    /// From 1.
    pub trial: u32,
    pub choice: proto::ModelChoice,
    /// The candidates' predicted distance, mean and spread (metres); none
    /// for an initial trial.
    pub predicted: Option<(f64, f64)>,
    pub measured_m: Option<f64>,
    pub fitness: Option<f64>,
    pub best_fitness: Option<f64>,
}

/// One fitted parameter over a run's model steps.
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterTrace {
    pub key: String,
    /// Its box (low, high).
    pub bounds: (f64, f64),
    /// The record's value (the model the run started from).
    pub record: Option<f64>,
    /// The robot's true value, where known.
    pub truth: Option<f64>,
    /// Per model step: the trial it chose (from 1) and each candidate's
    /// value.
    pub steps: Vec<(u32, Vec<f64>)>,
}

impl ParameterTrace {
    /// The candidates' mean and (population) standard deviation at the
    /// last model step.
    pub fn last(&self) -> Option<(f64, f64)> {
        mean_and_spread(&self.steps.last()?.1)
    }
}

/// Mean and population standard deviation; `None` of nothing.
pub fn mean_and_spread(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    Some((mean, variance.sqrt()))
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

    #[test]
    fn the_convergence_figure_s_data_by_hand() {
        let initial = StepRow {
            step: proto::ModelStep::default(),
            fitness: Some(50.0),
            measured_distance_m: Some(0.25),
            best_fitness: Some(50.0),
        };
        let mut model = proto::ModelStep {
            step: 1,
            candidates: vec![candidate(30.0, 0.5), candidate(36.0, 0.9)],
            predicted_mean_m: 0.7,
            predicted_spread_m: 0.2,
            ..proto::ModelStep::default()
        };
        model.set_choice(proto::ModelChoice::Exploit);
        let steps = ModelSteps {
            completion: Completion::Finished,
            keys: vec!["actuator.push_force_n".to_owned(), "mass.rod_kg".to_owned()],
            boxes: vec![(20.0, 70.0), (0.1, 0.3)],
            record_parameters: Some(RobotParams::default()),
            fitness_unit: "px",
            measured: Vec::new(),
            rows: vec![
                initial,
                StepRow {
                    step: model,
                    fitness: Some(40.0),
                    measured_distance_m: Some(0.6),
                    best_fitness: Some(50.0),
                },
            ],
        };
        let truth = RobotParams::from_toml_str("[actuator]\npush_force_n = 35.0\n").expect("toml");
        let c = steps.convergence(Some(&truth));
        assert_eq!(c.trials.len(), 2);
        assert_eq!((c.trials[0].trial, c.trials[0].predicted), (1, None));
        assert_eq!(c.trials[1].trial, 2);
        assert_eq!(c.trials[1].predicted, Some((0.7, 0.2)));
        assert_eq!(c.trials[1].choice, proto::ModelChoice::Exploit);
        let push = &c.parameters[0];
        assert_eq!(push.bounds, (20.0, 70.0));
        assert_eq!(push.record, Some(47.1), "the model's push force");
        assert_eq!(push.truth, Some(35.0));
        // Only the model step has candidates: the trial it chose, theirs.
        assert_eq!(push.steps, vec![(2, vec![30.0, 36.0])]);
        assert_eq!(push.last(), Some((33.0, 3.0)));
        // A key no candidate holds and no parameter file has.
        let other = &c.parameters[1];
        assert_eq!((other.record, other.truth), (None, None));
        assert_eq!(other.steps, vec![(2, vec![])]);
        assert_eq!(other.last(), None);
    }
}
