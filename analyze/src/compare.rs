//! Two records of the same genomes side by side (a robot's record and its
//! replay in simulation, `evolve replay`; or two simulations): the gap
//! between them per genome and overall. Trials are matched by evaluation
//! id and must be of the same genome.
//!
//! Per genome: the marker's displacement as both records measure it (at
//! rest before the trial to at rest after it where a record is a robot's
//! or a replay of one, else over the gait) — the error's length, the
//! difference of the lengths (signed: the second record's less the
//! first's) and the angle between them; per-foot contact agreement over
//! the 200 gait steps, on the feet both sense; the dynamic fractions'
//! difference; where one record tracked the marker during the trial
//! (`--camera-track`) and the other simulated it, the track error; and over
//! every genome the rank correlation (Spearman) of
//! the two fitnesses, which may be of different kinds (pixels, metres).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use arrow::error::ArrowError;
use glam::{DVec2, DVec3};
use nonaped_schemas::contract::{
    FOOT_COUNT, INIT_STEPS, camera_track, fitness_unit, marker_displacement_xy,
    track_distance_error_m,
};
use nonaped_schemas::{Completion, ReadError, RecordEvent, RecordStream, StreamOptions, proto};

use crate::findings::spearman;
use crate::metrics::EvaluationMetrics;
use crate::table::column_of;

/// One record's trial, as compared.
#[derive(Debug, Clone)]
pub struct Side {
    pub evaluation: proto::Evaluation,
    pub genome: proto::Genome,
    pub metrics: EvaluationMetrics,
    /// The feet with sensors (bit i: foot i; all nine in simulation).
    pub sensed_feet: u16,
    /// Per gait step, whether its contacts were read.
    pub read: Vec<bool>,
    /// The marker the camera followed during the trial (`--camera-track`):
    /// time after step 0's deadline (ns) and cage position (m).
    pub track: Vec<(u64, DVec2)>,
    /// The marker at the end of each step, where the record knows it (a
    /// simulation's).
    pub path: Vec<DVec3>,
}

/// One record, read for comparing.
#[derive(Debug, Clone)]
pub struct CompareRecord {
    pub path: PathBuf,
    pub completion: Completion,
    pub run: proto::Run,
    /// Completed trials by evaluation id.
    pub trials: BTreeMap<u64, Side>,
}

/// How a record measures the marker's displacement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measure {
    /// From at rest before the trial to at rest after it (the camera's).
    Settled,
    /// Over the gait, end of step 9 to end of step 209 (the simulation's).
    Gait,
}

impl Measure {
    pub fn name(self) -> &'static str {
        match self {
            Measure::Settled => "at rest before and after the trial",
            Measure::Gait => "over the gait (steps 9 to 209)",
        }
    }
}

impl CompareRecord {
    /// Reads a record's completed trials (finished or cut off: what it holds).
    pub fn read(path: &Path) -> Result<CompareRecord, ReadError> {
        let mut stream = RecordStream::open(path, StreamOptions::STEPS)?;
        let name = path.display().to_string();
        let mut trials = BTreeMap::new();
        let simulated = stream.run().robot_kind() == proto::RobotKind::Sim;
        for event in stream.by_ref() {
            let RecordEvent::Evaluation(record) = event else {
                continue;
            };
            let (Some(genome), true) = (
                record.genome.clone(),
                record.evaluation.status() == proto::EvaluationStatus::Ok,
            ) else {
                continue;
            };
            let sensed = record.samples.first().map_or(0, |s| s.sample.sensed_feet);
            let read = record
                .samples
                .iter()
                .filter(|s| s.sample.step >= INIT_STEPS)
                .map(|s| !s.sample.contacts_missing)
                .collect();
            let track = camera_track(&record.markers);
            let path = if simulated {
                record.samples.iter().map(|s| s.sample.marker_m).collect()
            } else {
                Vec::new()
            };
            trials.insert(
                record.evaluation.id,
                Side {
                    evaluation: record.evaluation.clone(),
                    genome,
                    metrics: EvaluationMetrics::of(&record, None, &name),
                    sensed_feet: if sensed == 0 { ALL_FEET } else { sensed },
                    read,
                    track,
                    path,
                },
            );
        }
        let run = stream.run().clone();
        let end = stream.into_end();
        Ok(CompareRecord {
            path: path.to_owned(),
            completion: end.completion,
            run,
            trials,
        })
    }

    /// How its trials' displacement is measured: at rest before and after
    /// where it is a robot's record or a replay of one (its evaluations
    /// have `settled_marker_displacement_m`, or, in a robot's record from
    /// before that field, `marker_displacement_m` is the camera's).
    pub fn measure(&self) -> Measure {
        let robot = self.run.robot_kind() != proto::RobotKind::Sim;
        let settled = self
            .trials
            .values()
            .any(|t| t.evaluation.settled_marker_displacement_m.is_some());
        if robot || settled {
            Measure::Settled
        } else {
            Measure::Gait
        }
    }

    /// The kind of fitness its trials report.
    fn run_fitness_kind(&self) -> proto::FitnessKind {
        self.trials
            .values()
            .next()
            .map_or(proto::FitnessKind::Unspecified, |t| {
                t.evaluation.fitness_kind()
            })
    }
}

const ALL_FEET: u16 = (1 << FOOT_COUNT) - 1;

/// The gap of one genome's two trials (`a`, then `b`).
#[derive(Debug, Clone, PartialEq)]
pub struct GenomeGap {
    pub evaluation_id: u64,
    pub genome_id: u64,
    pub generation: u32,
    pub fitness_a: f64,
    pub fitness_b: f64,
    /// The marker's displacement in each, metres, in the ground plane.
    pub displacement_a: Option<DVec2>,
    pub displacement_b: Option<DVec2>,
    /// Per foot (those both sense), the share of gait steps read in both
    /// whose contact agrees.
    pub contact_agreement: [Option<f64>; FOOT_COUNT],
    pub dynamic_fraction_a: Option<f64>,
    pub dynamic_fraction_b: Option<f64>,
    /// Where one record tracked the marker during the trial and the other
    /// simulated its path: the distances from the start apart, metres
    /// (root mean square over the track; see
    /// `nonaped_schemas::contract::track_distance_error_m`).
    pub track_error_m: Option<f64>,
}

impl GenomeGap {
    /// The length of the displacements' difference, metres.
    pub fn displacement_error_m(&self) -> Option<f64> {
        Some((self.displacement_b? - self.displacement_a?).length())
    }

    /// The second displacement's length less the first's, metres: positive
    /// where `b` went farther.
    pub fn distance_difference_m(&self) -> Option<f64> {
        Some(self.displacement_b?.length() - self.displacement_a?.length())
    }

    /// The angle from the first displacement to the second, degrees,
    /// counter-clockwise (seen from above) positive, in (−180, 180];
    /// `None` where either is shorter than a millimetre.
    pub fn direction_error_deg(&self) -> Option<f64> {
        let (a, b) = (self.displacement_a?, self.displacement_b?);
        if a.length() < 1e-3 || b.length() < 1e-3 {
            return None;
        }
        Some(a.perp_dot(b).atan2(a.dot(b)).to_degrees())
    }

    /// Contact agreement over every foot both sense (their mean).
    pub fn contact_agreement_all(&self) -> Option<f64> {
        mean(self.contact_agreement.iter().flatten().copied())
    }

    /// The second dynamic fraction less the first.
    pub fn dynamic_fraction_difference(&self) -> Option<f64> {
        Some(self.dynamic_fraction_b? - self.dynamic_fraction_a?)
    }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Why two records cannot be compared.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(
        "evaluation {id} is genome {a} in {first} and genome {b} in {second}: not a replay of the same trials"
    )]
    OtherGenome {
        id: u64,
        a: u64,
        b: u64,
        first: String,
        second: String,
    },
    #[error(
        "evaluation {id}'s genome differs between {first} and {second}: not a replay of the same trials"
    )]
    OtherSchedule {
        id: u64,
        first: String,
        second: String,
    },
    #[error(
        "{first} measures the marker {} and {second} {}: replay a robot's record with `evolve replay RUN.mcap` to compare it",
        .a.name(),
        .b.name()
    )]
    Measures {
        first: String,
        second: String,
        a: Measure,
        b: Measure,
    },
    #[error("{first} and {second} share no completed evaluation")]
    Nothing { first: String, second: String },
}

/// The gap between two records.
#[derive(Debug, Clone)]
pub struct Gap {
    pub measure: Measure,
    pub genomes: Vec<GenomeGap>,
    /// Completed trials of one record with none in the other.
    pub only_a: usize,
    pub only_b: usize,
    pub unit_a: &'static str,
    pub unit_b: &'static str,
}

impl Gap {
    /// Matches the two records' trials by evaluation id.
    pub fn of(a: &CompareRecord, b: &CompareRecord) -> Result<Gap, CompareError> {
        let name = |r: &CompareRecord| r.path.display().to_string();
        let (measure_a, measure_b) = (a.measure(), b.measure());
        if measure_a != measure_b {
            return Err(CompareError::Measures {
                first: name(a),
                second: name(b),
                a: measure_a,
                b: measure_b,
            });
        }
        let at_rest = measure_a == Measure::Settled;
        let mut genomes = Vec::new();
        for (id, side_a) in &a.trials {
            let Some(side_b) = b.trials.get(id) else {
                continue;
            };
            if side_a.genome.id != side_b.genome.id {
                return Err(CompareError::OtherGenome {
                    id: *id,
                    a: side_a.genome.id,
                    b: side_b.genome.id,
                    first: name(a),
                    second: name(b),
                });
            }
            let rows = |g: &proto::Genome| (g.init.clone(), g.switch_a.clone(), g.switch_b.clone());
            if rows(&side_a.genome) != rows(&side_b.genome) {
                return Err(CompareError::OtherSchedule {
                    id: *id,
                    first: name(a),
                    second: name(b),
                });
            }
            genomes.push(GenomeGap {
                evaluation_id: *id,
                genome_id: side_a.genome.id,
                generation: side_a.evaluation.generation,
                fitness_a: side_a.evaluation.fitness,
                fitness_b: side_b.evaluation.fitness,
                displacement_a: marker_displacement_xy(&side_a.evaluation, at_rest),
                displacement_b: marker_displacement_xy(&side_b.evaluation, at_rest),
                contact_agreement: agreement(side_a, side_b),
                dynamic_fraction_a: side_a.metrics.dynamic_fraction,
                dynamic_fraction_b: side_b.metrics.dynamic_fraction,
                track_error_m: track_distance_error_m(&side_a.track, &side_b.path)
                    .or_else(|| track_distance_error_m(&side_b.track, &side_a.path)),
            });
        }
        if genomes.is_empty() {
            return Err(CompareError::Nothing {
                first: name(a),
                second: name(b),
            });
        }
        let shared = genomes.len();
        Ok(Gap {
            measure: measure_a,
            only_a: a.trials.len() - shared,
            only_b: b.trials.len() - shared,
            genomes,
            unit_a: fitness_unit(a.run_fitness_kind()),
            unit_b: fitness_unit(b.run_fitness_kind()),
        })
    }

    /// Spearman's rank correlation of the two fitnesses over every genome.
    pub fn rank_correlation(&self) -> Option<f64> {
        let pairs: Vec<(f64, f64)> = self
            .genomes
            .iter()
            .map(|g| (g.fitness_a, g.fitness_b))
            .collect();
        spearman(&pairs)
    }

    /// Spearman's rank correlation of the distances the marker moved in
    /// the two records (the same measure on both, where the fitnesses may
    /// be of different kinds).
    pub fn distance_rank_correlation(&self) -> Option<f64> {
        let pairs: Vec<(f64, f64)> = self
            .genomes
            .iter()
            .filter_map(|g| Some((g.displacement_a?.length(), g.displacement_b?.length())))
            .collect();
        spearman(&pairs)
    }

    pub fn mean_displacement_error_m(&self) -> Option<f64> {
        mean(
            self.genomes
                .iter()
                .filter_map(GenomeGap::displacement_error_m),
        )
    }

    pub fn mean_distance_difference_m(&self) -> Option<f64> {
        mean(
            self.genomes
                .iter()
                .filter_map(GenomeGap::distance_difference_m),
        )
    }

    /// The mean of the direction errors' absolute values, degrees.
    pub fn mean_direction_error_deg(&self) -> Option<f64> {
        mean(
            self.genomes
                .iter()
                .filter_map(GenomeGap::direction_error_deg)
                .map(f64::abs),
        )
    }

    pub fn mean_contact_agreement(&self) -> Option<f64> {
        mean(
            self.genomes
                .iter()
                .filter_map(GenomeGap::contact_agreement_all),
        )
    }

    /// Per foot, the mean agreement over every genome.
    pub fn contact_agreement_by_foot(&self) -> [Option<f64>; FOOT_COUNT] {
        std::array::from_fn(|foot| {
            mean(
                self.genomes
                    .iter()
                    .filter_map(|g| g.contact_agreement[foot]),
            )
        })
    }

    /// The mean track error over the genomes tracked, metres.
    pub fn mean_track_error_m(&self) -> Option<f64> {
        mean(self.genomes.iter().filter_map(|g| g.track_error_m))
    }

    /// The mean of the dynamic fractions' differences (second less first).
    pub fn mean_dynamic_fraction_difference(&self) -> Option<f64> {
        mean(
            self.genomes
                .iter()
                .filter_map(GenomeGap::dynamic_fraction_difference),
        )
    }

    /// A row per genome.
    pub fn table(&self) -> Result<RecordBatch, ArrowError> {
        let g = &self.genomes;
        let opt = |f: &dyn Fn(&GenomeGap) -> Option<f64>| g.iter().map(f).collect::<Vec<_>>();
        let xy = |d: Option<DVec2>, axis: usize| d.map(|v| v[axis]);
        crate::table::table(vec![
            column_of("evaluation_id", g.iter().map(|g| g.evaluation_id).collect()),
            column_of("genome_id", g.iter().map(|g| g.genome_id).collect()),
            column_of("generation", g.iter().map(|g| g.generation).collect()),
            column_of("fitness_a", g.iter().map(|g| g.fitness_a).collect()),
            column_of("fitness_b", g.iter().map(|g| g.fitness_b).collect()),
            column_of("dx_a_m", opt(&|g| xy(g.displacement_a, 0))),
            column_of("dy_a_m", opt(&|g| xy(g.displacement_a, 1))),
            column_of("dx_b_m", opt(&|g| xy(g.displacement_b, 0))),
            column_of("dy_b_m", opt(&|g| xy(g.displacement_b, 1))),
            column_of(
                "displacement_error_m",
                opt(&GenomeGap::displacement_error_m),
            ),
            column_of(
                "distance_difference_m",
                opt(&GenomeGap::distance_difference_m),
            ),
            column_of("direction_error_deg", opt(&GenomeGap::direction_error_deg)),
            column_of("track_error_m", opt(&|g| g.track_error_m)),
            column_of("contact_agreement", opt(&GenomeGap::contact_agreement_all)),
            column_of("dynamic_fraction_a", opt(&|g| g.dynamic_fraction_a)),
            column_of("dynamic_fraction_b", opt(&|g| g.dynamic_fraction_b)),
            column_of(
                "dynamic_fraction_difference",
                opt(&GenomeGap::dynamic_fraction_difference),
            ),
        ])
    }
}

/// Per foot both sense, the share of gait steps read in both whose
/// contact agrees.
fn agreement(a: &Side, b: &Side) -> [Option<f64>; FOOT_COUNT] {
    let both = a.sensed_feet & b.sensed_feet;
    let steps: Vec<(u16, u16)> = a
        .metrics
        .contacts
        .iter()
        .zip(&b.metrics.contacts)
        .zip(a.read.iter().zip(&b.read))
        .filter(|(_, (ra, rb))| **ra && **rb)
        .map(|((ca, cb), _)| (*ca, *cb))
        .collect();
    std::array::from_fn(|foot| {
        if both >> foot & 1 == 0 || steps.is_empty() {
            return None;
        }
        let same = steps
            .iter()
            .filter(|(ca, cb)| (ca >> foot & 1) == (cb >> foot & 1))
            .count();
        Some(same as f64 / steps.len() as f64)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(kind: proto::RobotKind) -> CompareRecord {
        CompareRecord {
            path: PathBuf::from(format!("{kind:?}.mcap")),
            completion: Completion::Finished,
            run: proto::Run {
                robot_kind: kind as i32,
                ..Default::default()
            },
            trials: BTreeMap::new(),
        }
    }

    #[test]
    fn a_robot_s_record_is_not_compared_with_a_simulation_that_measures_over_the_gait() {
        let robot = record(proto::RobotKind::Emulator);
        let sim = record(proto::RobotKind::Sim);
        assert_eq!(robot.measure(), Measure::Settled);
        assert_eq!(sim.measure(), Measure::Gait);
        let err = Gap::of(&robot, &sim).expect_err("refused");
        assert!(err.to_string().contains("evolve replay"), "{err}");
    }

    fn gap(a: Option<DVec2>, b: Option<DVec2>) -> GenomeGap {
        GenomeGap {
            evaluation_id: 1,
            genome_id: 1,
            generation: 0,
            fitness_a: 0.0,
            fitness_b: 0.0,
            displacement_a: a,
            displacement_b: b,
            contact_agreement: [None; FOOT_COUNT],
            dynamic_fraction_a: Some(0.25),
            dynamic_fraction_b: Some(0.5),
            track_error_m: None,
        }
    }

    #[test]
    fn the_gap_s_numbers_by_hand() {
        // A went 3 m along x, B 4 m along y: 5 m apart, B 1 m farther,
        // turned a quarter turn counter-clockwise.
        let g = gap(Some(DVec2::new(3.0, 0.0)), Some(DVec2::new(0.0, 4.0)));
        assert_eq!(g.displacement_error_m(), Some(5.0));
        assert_eq!(g.distance_difference_m(), Some(1.0));
        assert!((g.direction_error_deg().expect("an angle") - 90.0).abs() < 1e-12);
        let g = gap(Some(DVec2::new(3.0, 0.0)), Some(DVec2::new(0.0, -4.0)));
        assert!((g.direction_error_deg().expect("an angle") + 90.0).abs() < 1e-12);
        assert_eq!(g.dynamic_fraction_difference(), Some(0.25));
        // No direction for a robot that stayed put.
        let g = gap(Some(DVec2::new(0.0005, 0.0)), Some(DVec2::new(1.0, 0.0)));
        assert_eq!(g.direction_error_deg(), None);
        assert_eq!(gap(None, Some(DVec2::X)).displacement_error_m(), None);
    }
}
