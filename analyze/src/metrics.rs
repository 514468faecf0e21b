//! Per-evaluation metrics recomputed from a record's samples, an
//! evaluation at a time as the record streams past, so memory stays
//! bounded however large the file.
//!
//! Never from values the writer computed: the dynamic fraction comes from
//! `/sensors` foot contacts, the support rule from `/sensors` (centre of
//! mass) with `/tf` (poses) and `/robot` (where the feet are on their bodies).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nonaped_schemas::contract::{GROUND_FEET, INIT_STEPS, RobotGeometry};
use nonaped_schemas::{
    Completion, EvaluationRecord, ReadError, RecordEvent, RecordStream, StreamOptions, proto,
};

use crate::stability::{self, Stability};

/// One evaluation's recomputed metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationMetrics {
    pub run: String,
    pub evaluation_id: u64,
    pub generation: u32,
    pub genome_id: u64,
    pub fitness: f64,
    /// The fitness's unit: `m` (the centre of mass's displacement,
    /// simulation) or `px` (the marker's, on camera, hardware).
    pub fitness_unit: &'static str,
    pub ok: bool,
    pub cycle_period: Option<u32>,
    /// Section 3's rule on the six ground feet, over the gait steps.
    pub dynamic_fraction: Option<f64>,
    /// Centre of mass outside the support polygon of the touching feet,
    /// over the gait steps (where every gait step has its poses).
    pub dynamic_fraction_support: Option<f64>,
    pub gait_steps: u32,
    /// Per gait step, the contact bits of the nine feet (bit i = foot i).
    pub contacts: Vec<u16>,
}

/// The six ground feet of a contact word.
pub fn ground_feet(bits: u16) -> [bool; GROUND_FEET] {
    std::array::from_fn(|i| bits >> i & 1 == 1)
}

impl EvaluationMetrics {
    /// The metrics of one evaluation of the record named `run`, with the
    /// robot's geometry where the record describes it.
    pub fn of(
        record: &EvaluationRecord,
        geometry: Option<&RobotGeometry>,
        run: &str,
    ) -> EvaluationMetrics {
        let (mut gait_steps, mut unstable) = (0u32, 0u32);
        let (mut support_steps, mut outside) = (0u32, 0u32);
        let mut contacts = Vec::with_capacity(record.samples.len());
        for stamped in &record.samples {
            let sample = &stamped.sample;
            if sample.step < INIT_STEPS {
                continue;
            }
            let bits = sample.contact_bits();
            gait_steps += 1;
            unstable += u32::from(stability::classify(ground_feet(bits)).is_unstable());
            contacts.push(bits);
            if let Some(geometry) = geometry
                && !sample.body_poses.is_empty()
            {
                let feet = geometry.touching_feet_xy(&sample.body_poses, bits);
                support_steps += 1;
                outside += u32::from(stability::com_outside_support(
                    sample.center_of_mass_m.truncate(),
                    &feet,
                ));
            }
        }
        let share = |n: u32, d: u32| (d > 0).then(|| f64::from(n) / f64::from(d));
        let evaluation = &record.evaluation;
        EvaluationMetrics {
            run: run.to_owned(),
            evaluation_id: evaluation.id,
            generation: evaluation.generation,
            genome_id: evaluation.genome_id,
            fitness: evaluation.fitness,
            fitness_unit: nonaped_schemas::contract::fitness_unit(evaluation.fitness_kind()),
            ok: evaluation.status() == proto::EvaluationStatus::Ok,
            cycle_period: record.genome.as_ref().map(|g| g.cycle_period),
            dynamic_fraction: share(unstable, gait_steps),
            dynamic_fraction_support: share(outside, support_steps)
                .filter(|_| support_steps == gait_steps),
            gait_steps,
            contacts,
        }
    }

    /// Fig. 8's class of each gait step.
    pub fn stabilities(&self) -> impl Iterator<Item = Stability> + '_ {
        self.contacts
            .iter()
            .map(|&bits| stability::classify(ground_feet(bits)))
    }
}

/// What a record says, analysed.
#[derive(Debug, Clone)]
pub struct RecordAnalysis {
    pub path: PathBuf,
    pub completion: Completion,
    pub run: proto::Run,
    pub robot: Option<proto::RobotDescription>,
    pub evaluations: Vec<EvaluationMetrics>,
    /// The genomes of the evaluations, by id.
    pub genomes: BTreeMap<u64, proto::Genome>,
    pub generations: Vec<proto::Generation>,
    pub message_counts: BTreeMap<String, u64>,
    pub bytes_read: u64,
    /// Hardware: the trials that gave no fitness.
    pub attempts: Vec<proto::FailedAttempt>,
    /// Hardware: how late the robot applied its steps.
    pub lateness: Option<Lateness>,
    /// The run's wall-clock time, where the record says it.
    pub timing: Option<nonaped_schemas::contract::RunTiming>,
}

/// How late a hardware robot applied its valve words against its own
/// deadlines, over every step of a record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lateness {
    pub steps: u64,
    pub p50_ns: i64,
    pub p99_ns: i64,
    pub max_ns: i64,
}

impl Lateness {
    /// Nearest-rank percentiles of the lateness of every step; `None`
    /// without timed steps (simulation).
    pub fn of(mut values: Vec<i64>) -> Option<Lateness> {
        if values.is_empty() {
            return None;
        }
        values.sort_unstable();
        let rank =
            |p: f64| values[((p * values.len() as f64).ceil() as usize).clamp(1, values.len()) - 1];
        Some(Lateness {
            steps: values.len() as u64,
            p50_ns: rank(0.5),
            p99_ns: rank(0.99),
            max_ns: values[values.len() - 1],
        })
    }
}

/// Reads a record and recomputes each evaluation's metrics.
pub fn analyze_record(path: &Path) -> Result<RecordAnalysis, ReadError> {
    let mut stream = RecordStream::open(path, StreamOptions::PARTS)?;
    let run_name = path.display().to_string();
    let mut robot: Option<proto::RobotDescription> = None;
    let mut geometry = None;
    let mut evaluations = Vec::new();
    let mut genomes = BTreeMap::new();
    let mut generations = Vec::new();
    let mut attempts = Vec::new();
    let mut lateness = Vec::new();
    for event in stream.by_ref() {
        match event {
            RecordEvent::Robot(description) => {
                geometry = Some(RobotGeometry::new(&description));
                robot = Some(description);
            }
            RecordEvent::Evaluation(record) => {
                lateness.extend(
                    record
                        .samples
                        .iter()
                        .filter_map(|s| s.sample.timing.map(|t| t.lateness_ns)),
                );
                evaluations.push(EvaluationMetrics::of(&record, geometry.as_ref(), &run_name));
                if let Some(genome) = record.genome {
                    genomes.insert(genome.id, genome);
                }
            }
            RecordEvent::Generation(generation) => generations.push(generation),
            RecordEvent::Checkpoint(_) | RecordEvent::Model(_) => {}
            RecordEvent::Attempt(attempt) => attempts.push(attempt),
        }
    }
    let run = stream.run().clone();
    let end = stream.into_end();
    Ok(RecordAnalysis {
        timing: end.timing(),
        path: path.to_owned(),
        completion: end.completion,
        run,
        robot,
        evaluations,
        genomes,
        generations,
        message_counts: end.message_counts,
        bytes_read: end.bytes_read,
        attempts,
        lateness: Lateness::of(lateness),
    })
}

/// Which evaluations of a record an analysis looks at.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// Only evaluations of these generations (all when empty).
    pub generations: Vec<u32>,
    /// Only these evaluations (all when empty).
    pub evaluations: Vec<u64>,
    /// Of those, only the K fittest completed ones.
    pub best: Option<usize>,
}

/// A selection that names what the record does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{path} has no evaluation {}", crate::comma_list(missing))]
pub struct MissingEvaluations {
    pub path: PathBuf,
    pub missing: Vec<u64>,
}

/// Fittest first; equal fitness in record order.
pub fn by_fitness(a: &EvaluationMetrics, b: &EvaluationMetrics) -> std::cmp::Ordering {
    b.fitness
        .total_cmp(&a.fitness)
        .then(a.evaluation_id.cmp(&b.evaluation_id))
}

/// The K fittest completed evaluations offered so far, each with what goes
/// with it (`--best K` of every command that takes it).
#[derive(Debug, Clone)]
pub struct Fittest<T> {
    k: usize,
    /// Fittest first.
    kept: Vec<(EvaluationMetrics, T)>,
}

impl<T> Fittest<T> {
    pub fn new(k: usize) -> Fittest<T> {
        Fittest {
            k,
            kept: Vec::new(),
        }
    }

    /// Keeps `metrics` and `item` if the evaluation completed and is among
    /// the K fittest so far (equal fitness: the earlier evaluation first).
    pub fn offer(&mut self, metrics: EvaluationMetrics, item: T) {
        if !metrics.ok {
            return;
        }
        let at = self
            .kept
            .partition_point(|(m, _)| by_fitness(m, &metrics).is_lt());
        if at < self.k {
            self.kept.insert(at, (metrics, item));
            self.kept.truncate(self.k);
        }
    }

    /// The ones kept, in record order.
    pub fn into_record_order(mut self) -> Vec<(EvaluationMetrics, T)> {
        self.kept.sort_by_key(|(m, _)| m.evaluation_id);
        self.kept
    }
}

impl Selection {
    /// Whether the generation and evaluation filters admit `metrics` (the
    /// K fittest are known only once all are).
    pub fn admits(&self, metrics: &EvaluationMetrics) -> bool {
        (self.generations.is_empty() || self.generations.contains(&metrics.generation))
            && (self.evaluations.is_empty() || self.evaluations.contains(&metrics.evaluation_id))
    }

    /// The asked-for evaluation ids that are not among `seen`.
    pub fn missing(&self, seen: &BTreeSet<u64>) -> Vec<u64> {
        self.evaluations
            .iter()
            .copied()
            .filter(|id| !seen.contains(id))
            .collect()
    }

    /// The rows of one record the selection keeps, in record order.
    pub fn apply<'a>(
        &self,
        path: &Path,
        rows: &'a [EvaluationMetrics],
    ) -> Result<Vec<&'a EvaluationMetrics>, MissingEvaluations> {
        let seen: BTreeSet<u64> = rows.iter().map(|e| e.evaluation_id).collect();
        let missing = self.missing(&seen);
        if !missing.is_empty() {
            return Err(MissingEvaluations {
                path: path.to_owned(),
                missing,
            });
        }
        let mut kept: Vec<&EvaluationMetrics> = rows.iter().filter(|e| self.admits(e)).collect();
        if let Some(k) = self.best {
            let mut fittest = Fittest::new(k);
            for e in &kept {
                fittest.offer((*e).clone(), ());
            }
            let keep: BTreeSet<u64> = fittest
                .into_record_order()
                .iter()
                .map(|(e, ())| e.evaluation_id)
                .collect();
            kept.retain(|e| keep.contains(&e.evaluation_id));
        }
        Ok(kept)
    }
}
