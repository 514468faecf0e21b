//! [`Recording`]: everything a [`RecordStream`] yields, collected.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::proto;
use crate::reader::{Completion, ReadError};
use crate::stream::{EvaluationRecord, RecordEvent, RecordStream, StreamOptions};

/// The decoded contents of a record: what one pass yields, kept. For a
/// large record prefer the stream, which holds an evaluation at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub path: PathBuf,
    pub completion: Completion,
    /// The `nonaped.run` metadata record.
    pub metadata: BTreeMap<String, String>,
    pub run: proto::Run,
    pub robot: Option<proto::RobotDescription>,
    /// Complete evaluations, in record order.
    pub evaluations: Vec<EvaluationRecord>,
    pub generations: Vec<proto::Generation>,
    pub checkpoints: Vec<proto::Checkpoint>,
    /// Hardware: the trials that gave no fitness, in record order.
    pub attempts: Vec<proto::FailedAttempt>,
    /// A model-assisted run: its `/model` steps, in record order.
    pub model_steps: Vec<proto::ModelStep>,
    /// Messages read per topic name, including those not decoded.
    pub message_counts: BTreeMap<String, u64>,
    /// Per-step messages of an evaluation whose `/evaluation` never came
    /// (the tail of a trial cut off by a kill); not kept.
    pub dropped_step_messages: u64,
}

impl Recording {
    /// Reads a record, finished, cut off or damaged.
    pub fn read(path: &Path, options: StreamOptions) -> Result<Recording, ReadError> {
        let mut stream = RecordStream::open(path, options)?;
        let mut robot = None;
        let mut evaluations = Vec::new();
        let mut generations = Vec::new();
        let mut checkpoints = Vec::new();
        let mut attempts = Vec::new();
        let mut model_steps = Vec::new();
        for event in stream.by_ref() {
            match event {
                RecordEvent::Robot(description) => robot = Some(description),
                RecordEvent::Evaluation(evaluation) => evaluations.push(*evaluation),
                RecordEvent::Generation(generation) => generations.push(generation),
                RecordEvent::Checkpoint(checkpoint) => checkpoints.push(checkpoint),
                RecordEvent::Attempt(attempt) => attempts.push(attempt),
                RecordEvent::Model(step) => model_steps.push(*step),
            }
        }
        let run = stream.run().clone();
        let metadata = stream.metadata().clone();
        let end = stream.into_end();
        Ok(Recording {
            path: path.to_owned(),
            completion: end.completion,
            metadata,
            run,
            robot,
            evaluations,
            generations,
            checkpoints,
            attempts,
            model_steps,
            message_counts: end.message_counts,
            dropped_step_messages: end.dropped_step_messages,
        })
    }

    /// The completed evaluation with the highest fitness (the first of equals).
    pub fn best_evaluation(&self) -> Option<&EvaluationRecord> {
        self.evaluations
            .iter()
            .filter(|e| e.evaluation.status() == proto::EvaluationStatus::Ok)
            .fold(None, |best: Option<&EvaluationRecord>, e| match best {
                Some(b) if b.evaluation.fitness >= e.evaluation.fitness => Some(b),
                _ => Some(e),
            })
    }

    /// The fittest genome the record knows of, with its fitness: the best
    /// completed evaluation's, or a fitter genome of the last checkpoint's
    /// population (a resumed record starts with genomes that were evaluated
    /// in the record it resumed).
    pub fn best_genome(&self) -> Option<(&proto::Genome, f64)> {
        let evaluated = self
            .best_evaluation()
            .and_then(|e| e.genome.as_ref().map(|g| (g, e.evaluation.fitness)));
        let carried = self.checkpoints.last().and_then(|checkpoint| {
            checkpoint
                .population
                .iter()
                .filter(|slot| slot.evaluated && slot.status() == proto::EvaluationStatus::Ok)
                .filter_map(|slot| slot.genome.as_ref().map(|g| (g, slot.fitness)))
                .fold(
                    None,
                    |best: Option<(&proto::Genome, f64)>, candidate| match best {
                        Some(b) if b.1 >= candidate.1 => Some(b),
                        _ => Some(candidate),
                    },
                )
        });
        match (evaluated, carried) {
            (Some(e), Some(c)) if c.1 > e.1 => Some(c),
            (Some(e), _) => Some(e),
            (None, c) => c,
        }
    }

    /// The genome of a given id, as recorded with its evaluation.
    pub fn genome(&self, id: u64) -> Option<&proto::Genome> {
        self.evaluations
            .iter()
            .filter_map(|e| e.genome.as_ref())
            .find(|genome| genome.id == id)
    }
}
