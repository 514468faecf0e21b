//! Where a run stands at the start of a generation: the population, the
//! generator and the counters — what a `/checkpoint` holds.

use nonaped_schemas::contract::Genome;
use nonaped_schemas::proto;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::ga::{self, Slot, SlotEvaluation};
use crate::settings::RunSettings;

/// The generator's name on `/checkpoint`.
const RNG_ALGORITHM: &str = "ChaCha8";

/// Counters and clock of a run in progress.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Counters {
    pub next_genome_id: u64,
    pub next_evaluation_id: u64,
    /// The log time the next message gets.
    pub clock_ns: u64,
    pub evaluations: u64,
}

/// Everything a run needs to go on from the start of a generation.
#[derive(Debug, Clone)]
pub struct RunState {
    pub(crate) next_generation: u32,
    pub(crate) slots: Vec<Slot>,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) counters: Counters,
    /// Evaluations of `next_generation` taken from a record being resumed
    /// (already in `slots`).
    pub(crate) reused: usize,
    /// Failed attempts at the trial to run next (hardware): on the record
    /// resumed, then as the run goes; its camera messages carry the number.
    pub(crate) failed_attempts: u32,
}

/// A checkpoint that does not describe a run this build can continue.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the checkpoint {0}")]
pub struct CheckpointError(String);

impl RunState {
    /// The start of a run: a random population drawn from the seed.
    pub fn new(settings: &RunSettings) -> RunState {
        let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
        let slots = if settings.model.is_some() {
            // A model-assisted run's first trial: one random genome.
            vec![ga::Slot::new(
                ga::random_genome(&mut rng),
                proto::GenomeOrigin::Random,
            )]
        } else {
            ga::initial_population(&settings.ga, &mut rng)
        };
        RunState {
            next_generation: 0,
            slots,
            rng,
            counters: Counters {
                next_genome_id: 1,
                next_evaluation_id: 1,
                clock_ns: 0,
                evaluations: 0,
            },
            reused: 0,
            failed_attempts: 0,
        }
    }

    /// The state a `/checkpoint` message describes.
    pub fn from_checkpoint(checkpoint: &proto::Checkpoint) -> Result<RunState, CheckpointError> {
        let bad = |what: String| CheckpointError(what);
        let rng_state = checkpoint
            .rng
            .as_ref()
            .ok_or_else(|| bad("has no generator state".to_owned()))?;
        if rng_state.algorithm != RNG_ALGORITHM {
            return Err(bad(format!(
                "uses generator {:?}, not {RNG_ALGORITHM}",
                rng_state.algorithm
            )));
        }
        let seed: [u8; 32] = rng_state
            .seed
            .as_slice()
            .try_into()
            .map_err(|_| bad("has a malformed generator seed".to_owned()))?;
        let word_pos: [u8; 16] = rng_state
            .word_pos
            .as_slice()
            .try_into()
            .map_err(|_| bad("has a malformed generator position".to_owned()))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(rng_state.stream);
        rng.set_word_pos(u128::from_le_bytes(word_pos));
        let slots = checkpoint
            .population
            .iter()
            .enumerate()
            .map(|(i, slot)| {
                let message = slot
                    .genome
                    .as_ref()
                    .ok_or_else(|| bad(format!("slot {i} has no genome")))?;
                let genome =
                    Genome::from_proto(message).map_err(|err| bad(format!("slot {i}: {err}")))?;
                let evaluation = slot.evaluated.then(|| SlotEvaluation {
                    genome_id: message.id,
                    evaluation_id: slot.evaluation_id,
                    fitness: if slot.status() == proto::EvaluationStatus::Failed {
                        f64::NEG_INFINITY
                    } else {
                        slot.fitness
                    },
                });
                Ok(Slot {
                    genome,
                    evaluation,
                    origin: message.origin(),
                    parent_ids: message.parent_ids.clone(),
                    operations: message.operations.clone(),
                })
            })
            .collect::<Result<Vec<Slot>, CheckpointError>>()?;
        Ok(RunState {
            next_generation: checkpoint.next_generation,
            slots,
            rng,
            counters: Counters {
                next_genome_id: checkpoint.next_genome_id,
                next_evaluation_id: checkpoint.next_evaluation_id,
                clock_ns: checkpoint.clock_ns,
                evaluations: checkpoint.total_evaluations,
            },
            reused: 0,
            failed_attempts: 0,
        })
    }

    /// The `/checkpoint` of this state, in a run asked for `generations`.
    pub fn checkpoint(&self, generations: u32) -> proto::Checkpoint {
        let counters = &self.counters;
        proto::Checkpoint {
            next_generation: self.next_generation,
            population: self
                .slots
                .iter()
                .enumerate()
                .map(|(i, slot)| proto::Slot {
                    genome: Some(proto::Genome {
                        id: slot.evaluation.map_or(0, |e| e.genome_id),
                        origin: slot.origin as i32,
                        parent_ids: slot.parent_ids.clone(),
                        operations: slot.operations.clone(),
                        slot: i as u32,
                        ..slot.genome.to_proto()
                    }),
                    evaluated: slot.evaluation.is_some(),
                    fitness: slot.evaluation.map_or(0.0, |e| finite(e.fitness)),
                    evaluation_id: slot.evaluation.map_or(0, |e| e.evaluation_id),
                    status: match slot.evaluation {
                        Some(e) if e.fitness.is_finite() => proto::EvaluationStatus::Ok,
                        Some(_) => proto::EvaluationStatus::Failed,
                        None => proto::EvaluationStatus::Unspecified,
                    } as i32,
                })
                .collect(),
            rng: Some(proto::RngState {
                algorithm: RNG_ALGORITHM.to_owned(),
                seed: self.rng.get_seed().to_vec(),
                stream: self.rng.get_stream(),
                word_pos: self.rng.get_word_pos().to_le_bytes().to_vec(),
            }),
            next_genome_id: counters.next_genome_id,
            next_evaluation_id: counters.next_evaluation_id,
            clock_ns: counters.clock_ns,
            total_evaluations: counters.evaluations,
            generations,
        }
    }

    /// The generation this state starts.
    pub fn next_generation(&self) -> u32 {
        self.next_generation
    }

    /// Evaluations run before this state.
    pub fn evaluations(&self) -> u64 {
        self.counters.evaluations
    }

    /// Population size.
    pub fn population_size(&self) -> usize {
        self.slots.len()
    }

    /// Slots of the generation this state starts that are evaluated
    /// already: the shielded ones, and those a resumed record holds.
    pub fn evaluated_slots(&self) -> usize {
        self.slots.iter().filter(|s| s.evaluation.is_some()).count()
    }
}

/// A ranking fitness as recorded: a failed trial (ranked at minus
/// infinity) is written as 0.
pub(crate) fn finite(fitness: f64) -> f64 {
    if fitness.is_finite() { fitness } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_gives_back_the_state_it_was_made_of() {
        let settings = RunSettings {
            seed: 17,
            ..RunSettings::default()
        };
        let mut state = RunState::new(&settings);
        state.slots[3].evaluation = Some(SlotEvaluation {
            genome_id: 4,
            evaluation_id: 4,
            fitness: 0.25,
        });
        state.slots[5].evaluation = Some(SlotEvaluation {
            genome_id: 6,
            evaluation_id: 6,
            fitness: f64::NEG_INFINITY,
        });
        state.next_generation = 2;
        state.counters.clock_ns = 42;
        let message = state.checkpoint(30);
        let back = RunState::from_checkpoint(&message).expect("valid");
        assert_eq!(back.slots, state.slots);
        assert_eq!(back.counters, state.counters);
        assert_eq!(back.next_generation, 2);
        assert_eq!(back.rng, state.rng);
        assert_eq!(message.population[5].fitness, 0.0);
        let mut broken = message.clone();
        broken.rng.as_mut().expect("rng").algorithm = "Pcg".into();
        assert!(
            RunState::from_checkpoint(&broken)
                .unwrap_err()
                .to_string()
                .contains("Pcg")
        );
    }
}
