//! The genetic algorithm's sizes and rates (section 2), and their form on
//! `/run` (`nonaped.v1.GaConfig`, which also carries the generations asked
//! for and the cycle-period range).

use serde::{Deserialize, Serialize};

use super::{MAX_CYCLE_PERIOD, MIN_CYCLE_PERIOD};
use crate::proto;

/// Sizes and rates; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaConfig {
    /// Genomes in the population (30).
    pub population_size: usize,
    /// Pairs drawn for crossover or mutation each generation (22).
    pub pairs_per_generation: usize,
    /// Fittest genomes shielded from mutation and replacement (5).
    pub shielded: usize,
    /// Probability that a drawn pair is crossed rather than copied and mutated (0.5).
    pub crossover_probability: f64,
    /// Fewest mutations a copied genome receives (1).
    pub min_mutations: u32,
    /// Most mutations a copied genome receives (3).
    pub max_mutations: u32,
}

impl Default for GaConfig {
    fn default() -> Self {
        GaConfig {
            population_size: 30,
            pairs_per_generation: 22,
            shielded: 5,
            crossover_probability: 0.5,
            min_mutations: 1,
            max_mutations: 3,
        }
    }
}

/// GA sizes that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GaConfigError {
    #[error("population size {0} must be at least 2")]
    Population(usize),
    #[error("{shielded} shielded genomes must be fewer than the population of {population}")]
    Shielded { shielded: usize, population: usize },
    #[error("crossover probability {0} must be in [0, 1]")]
    Crossover(f64),
    #[error("mutations per copy {min}..={max} must satisfy 1 <= min <= max")]
    Mutations { min: u32, max: u32 },
    #[error(
        "the recorded GA settings use cycle periods {min}..={max}; this build evolves {MIN_CYCLE_PERIOD}..={MAX_CYCLE_PERIOD}"
    )]
    CyclePeriods { min: u32, max: u32 },
}

impl GaConfig {
    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), GaConfigError> {
        if self.population_size < 2 {
            return Err(GaConfigError::Population(self.population_size));
        }
        if self.shielded >= self.population_size {
            return Err(GaConfigError::Shielded {
                shielded: self.shielded,
                population: self.population_size,
            });
        }
        if !(0.0..=1.0).contains(&self.crossover_probability) {
            return Err(GaConfigError::Crossover(self.crossover_probability));
        }
        if self.min_mutations == 0 || self.min_mutations > self.max_mutations {
            return Err(GaConfigError::Mutations {
                min: self.min_mutations,
                max: self.max_mutations,
            });
        }
        Ok(())
    }

    /// The `/run` form, with the generations the run is asked for.
    pub fn to_proto(&self, generations: u32) -> proto::GaConfig {
        proto::GaConfig {
            population_size: saturating_u32(self.population_size),
            pairs_per_generation: saturating_u32(self.pairs_per_generation),
            shielded: saturating_u32(self.shielded),
            crossover_probability: self.crossover_probability,
            min_mutations: self.min_mutations,
            max_mutations: self.max_mutations,
            min_cycle_period: MIN_CYCLE_PERIOD,
            max_cycle_period: MAX_CYCLE_PERIOD,
            generations,
        }
    }

    /// The settings and the generations asked for of a recorded `/run`'s GA
    /// settings. A record made with another cycle-period range would not
    /// continue the same way here, and is refused.
    pub fn from_proto(message: &proto::GaConfig) -> Result<(GaConfig, u32), GaConfigError> {
        let (min, max) = (message.min_cycle_period, message.max_cycle_period);
        if (min, max) != (MIN_CYCLE_PERIOD, MAX_CYCLE_PERIOD) {
            return Err(GaConfigError::CyclePeriods { min, max });
        }
        let config = GaConfig {
            population_size: message.population_size as usize,
            pairs_per_generation: message.pairs_per_generation as usize,
            shielded: message.shielded as usize,
            crossover_probability: message.crossover_probability,
            min_mutations: message.min_mutations,
            max_mutations: message.max_mutations,
        };
        Ok((config, message.generations))
    }
}

fn saturating_u32(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn validation_names_the_problem() {
        let bad = GaConfig {
            shielded: 30,
            ..GaConfig::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("30 shielded")
        );
        assert!(GaConfig::default().validate().is_ok());
    }

    proptest! {
        #[test]
        fn settings_round_trip_through_the_run_message(
            population_size in 2usize..1000,
            pairs_per_generation in 0usize..1000,
            shielded in 0usize..1000,
            crossover_probability in 0.0f64..=1.0,
            min_mutations in 1u32..10,
            max_mutations in 1u32..10,
            generations in 1u32..10_000,
        ) {
            let config = GaConfig {
                population_size,
                pairs_per_generation,
                shielded,
                crossover_probability,
                min_mutations,
                max_mutations,
            };
            let message = config.to_proto(generations);
            let bytes = prost::Message::encode_to_vec(&message);
            let decoded = <proto::GaConfig as prost::Message>::decode(bytes.as_slice()).expect("decodes");
            prop_assert_eq!(GaConfig::from_proto(&decoded).expect("same build"), (config, generations));
        }
    }

    #[test]
    fn another_cycle_period_range_is_refused() {
        let mut message = GaConfig::default().to_proto(3);
        message.max_cycle_period = 120;
        assert_eq!(
            GaConfig::from_proto(&message),
            Err(GaConfigError::CyclePeriods { min: 10, max: 120 })
        );
    }
}
