//! The genetic algorithm of section 2, with our reading of its ambiguous
//! parts written down in docs/design.md ("Genetic algorithm").
//!
//! Every random draw is made here, on one generator, in a fixed order, so
//! a seed reproduces a run whatever the number of threads evaluating. The
//! genomes are the record contract's, whose invariants every operator keeps
//! by building its results with [`Genome::clamped`].

use nonaped_schemas::contract::{
    GaConfig, Genome, MAX_CYCLE_PERIOD, MIN_CYCLE_PERIOD, VALVE_COUNT,
};
use nonaped_schemas::proto;
use rand::Rng;

/// Section 2: an initial genome draws its own period in [10, 100], row 1
/// uniform in [1, c-1], row 2 = c - row 1, row 0 uniform bits.
pub fn random_genome(rng: &mut impl Rng) -> Genome {
    let period = rng.random_range(MIN_CYCLE_PERIOD..=MAX_CYCLE_PERIOD);
    let switch_a = std::array::from_fn(|_| rng.random_range(1..period));
    let init = std::array::from_fn(|_| rng.random_bool(0.5));
    Genome::clamped(init, switch_a, period)
}

/// A switch time moved to another period: `round(a * to / from)` clamped
/// to [1, to - 1], in exact integer arithmetic (halves round up).
pub fn rescale_switch(a: u32, from: u32, to: u32) -> u32 {
    let scaled = (2 * u64::from(a) * u64::from(to) + u64::from(from)) / (2 * u64::from(from));
    (scaled as u32).clamp(1, to - 1)
}

/// The genome with every column rescaled to period `to`.
pub fn rescale(genome: &Genome, to: u32) -> Genome {
    let from = genome.cycle_period();
    let switch_a = genome.switch_a().map(|a| rescale_switch(a, from, to));
    Genome::clamped(*genome.init(), switch_a, to)
}

/// Crossover at column `k` (section 2): columns 0..=k of `first` go into
/// `second`, columns k+1.. of `second` go into `first`; incoming columns
/// are rescaled to the host's period. Returns (new first, new second).
pub fn crossover(first: &Genome, second: &Genome, k: usize) -> (Genome, Genome) {
    let (c1, c2) = (first.cycle_period(), second.cycle_period());
    let mut init1 = *first.init();
    let mut a1 = *first.switch_a();
    let mut init2 = *second.init();
    let mut a2 = *second.switch_a();
    for column in 0..VALVE_COUNT {
        if column <= k {
            init2[column] = first.init()[column];
            a2[column] = rescale_switch(first.switch_a()[column], c1, c2);
        } else {
            init1[column] = second.init()[column];
            a1[column] = rescale_switch(second.switch_a()[column], c2, c1);
        }
    }
    (
        Genome::clamped(init1, a1, c1),
        Genome::clamped(init2, a2, c2),
    )
}

/// How a switch-time mutation moves its column's `a`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwitchMove {
    Earlier,
    Later,
    Anew(u32),
}

/// The four equiprobable mutations (section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mutation {
    /// Period +2 or -2, clamped to [10, 100], all columns rescaled.
    PeriodStep { up: bool },
    /// A new random period in [10, 100], all columns rescaled.
    NewPeriod(u32),
    /// Flip one bit of row 0.
    FlipBit(usize),
    /// One column's switch time one step earlier or later (clamped to
    /// [1, c-1]), or drawn anew from [1, c-1].
    SwitchTime { valve: usize, change: SwitchMove },
}

impl Mutation {
    /// Draws one of the four mutations, each with probability 1/4, for `genome`.
    pub fn draw(genome: &Genome, rng: &mut impl Rng) -> Mutation {
        match rng.random_range(0..4u8) {
            0 => Mutation::PeriodStep {
                up: rng.random_bool(0.5),
            },
            1 => Mutation::NewPeriod(rng.random_range(MIN_CYCLE_PERIOD..=MAX_CYCLE_PERIOD)),
            2 => Mutation::FlipBit(rng.random_range(0..VALVE_COUNT)),
            _ => {
                let valve = rng.random_range(0..VALVE_COUNT);
                let change = match rng.random_range(0..3u8) {
                    0 => SwitchMove::Earlier,
                    1 => SwitchMove::Later,
                    _ => SwitchMove::Anew(rng.random_range(1..genome.cycle_period())),
                };
                Mutation::SwitchTime { valve, change }
            }
        }
    }

    /// The mutated genome.
    pub fn apply(self, genome: &Genome) -> Genome {
        let c = genome.cycle_period();
        match self {
            Mutation::PeriodStep { up } => {
                let to = if up { c + 2 } else { c.saturating_sub(2) };
                rescale(genome, to.clamp(MIN_CYCLE_PERIOD, MAX_CYCLE_PERIOD))
            }
            Mutation::NewPeriod(to) => rescale(genome, to),
            Mutation::FlipBit(valve) => {
                let mut init = *genome.init();
                init[valve] = !init[valve];
                Genome::clamped(init, *genome.switch_a(), c)
            }
            Mutation::SwitchTime { valve, change } => {
                let mut a = *genome.switch_a();
                a[valve] = match change {
                    SwitchMove::Earlier => a[valve].saturating_sub(1).max(1),
                    SwitchMove::Later => (a[valve] + 1).min(c - 1),
                    SwitchMove::Anew(value) => value,
                };
                Genome::clamped(*genome.init(), a, c)
            }
        }
    }

    /// A short name for the record, e.g. `period+2`, `flip@3`.
    pub fn label(self) -> String {
        match self {
            Mutation::PeriodStep { up: true } => "period+2".to_owned(),
            Mutation::PeriodStep { up: false } => "period-2".to_owned(),
            Mutation::NewPeriod(c) => format!("period={c}"),
            Mutation::FlipBit(valve) => format!("flip@{}", valve + 1),
            Mutation::SwitchTime { valve, change } => match change {
                SwitchMove::Earlier => format!("switch@{}-1", valve + 1),
                SwitchMove::Later => format!("switch@{}+1", valve + 1),
                SwitchMove::Anew(a) => format!("switch@{}={a}", valve + 1),
            },
        }
    }
}

/// One place in the population.
#[derive(Debug, Clone, PartialEq)]
pub struct Slot {
    pub genome: Genome,
    /// Set once the genome has been evaluated.
    pub evaluation: Option<SlotEvaluation>,
    /// How the genome was made: the evaluated genomes it came from and the
    /// operators applied since.
    pub origin: proto::GenomeOrigin,
    pub parent_ids: Vec<u64>,
    pub operations: Vec<String>,
}

/// The result of a slot's evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotEvaluation {
    pub genome_id: u64,
    pub evaluation_id: u64,
    /// Fitness for ranking: a failed trial ranks below every completed one.
    pub fitness: f64,
}

impl Slot {
    /// A slot holding a new, unevaluated genome.
    pub fn new(genome: Genome, origin: proto::GenomeOrigin) -> Slot {
        Slot {
            genome,
            evaluation: None,
            origin,
            parent_ids: Vec::new(),
            operations: Vec::new(),
        }
    }

    /// Ranking fitness; unevaluated slots rank last.
    pub fn fitness(&self) -> f64 {
        self.evaluation.map_or(f64::NEG_INFINITY, |e| e.fitness)
    }

    /// Lineage a genome made from this slot inherits: this slot's genome if
    /// it was evaluated, else what this slot itself was made from.
    fn lineage(&self) -> (Vec<u64>, Vec<String>) {
        match self.evaluation {
            Some(e) => (vec![e.genome_id], Vec::new()),
            None => (self.parent_ids.clone(), self.operations.clone()),
        }
    }

    /// Puts `genome` in this slot unless it is the genome already here.
    fn replace(
        &mut self,
        genome: Genome,
        origin: proto::GenomeOrigin,
        parent_ids: Vec<u64>,
        operations: Vec<String>,
    ) {
        if genome == self.genome {
            return;
        }
        *self = Slot {
            genome,
            evaluation: None,
            origin,
            parent_ids,
            operations,
        };
    }
}

/// Slot indices from fittest to least fit; ties keep slot order.
pub fn ranking(slots: &[Slot]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..slots.len()).collect();
    order.sort_by(|&i, &j| {
        slots[j]
            .fitness()
            .total_cmp(&slots[i].fitness())
            .then(i.cmp(&j))
    });
    order
}

/// The initial population.
pub fn initial_population(config: &GaConfig, rng: &mut impl Rng) -> Vec<Slot> {
    (0..config.population_size)
        .map(|_| Slot::new(random_genome(rng), proto::GenomeOrigin::Random))
        .collect()
}

/// One generation's selection, crossover and mutation on an evaluated
/// population (section 2).
///
/// The top `shielded` slots are neither mutated nor replaced. Then
/// `pairs_per_generation` times in turn: two distinct slots at random;
/// with the crossover probability they are crossed (a shielded one keeps
/// its genome), else a copy of the fitter replaces the less fit and
/// receives 1 to 3 mutations. Fitness comparisons use the fitness each slot
/// had when the generation began; ties go to the first slot drawn.
pub fn breed(slots: &mut [Slot], config: &GaConfig, rng: &mut impl Rng) {
    let n = slots.len();
    let start_fitness: Vec<f64> = slots.iter().map(Slot::fitness).collect();
    let order = ranking(slots);
    let mut shielded = vec![false; n];
    for &i in order.iter().take(config.shielded) {
        shielded[i] = true;
    }
    for _ in 0..config.pairs_per_generation {
        let i = rng.random_range(0..n);
        let mut j = rng.random_range(0..n - 1);
        if j >= i {
            j += 1;
        }
        if rng.random_bool(config.crossover_probability) {
            let k = rng.random_range(0..VALVE_COUNT);
            let (first, second) = crossover(&slots[i].genome, &slots[j].genome, k);
            let (mut parents, _) = slots[i].lineage();
            parents.extend(slots[j].lineage().0);
            let operation = vec![format!("crossover@{}", k + 1)];
            if !shielded[i] {
                slots[i].replace(
                    first,
                    proto::GenomeOrigin::Crossover,
                    parents.clone(),
                    operation.clone(),
                );
            }
            if !shielded[j] {
                slots[j].replace(second, proto::GenomeOrigin::Crossover, parents, operation);
            }
        } else {
            let (winner, loser) = if start_fitness[i] >= start_fitness[j] {
                (i, j)
            } else {
                (j, i)
            };
            let count = rng.random_range(config.min_mutations..=config.max_mutations);
            let mut copy = slots[winner].genome.clone();
            let (parents, mut operations) = slots[winner].lineage();
            for _ in 0..count {
                let mutation = Mutation::draw(&copy, rng);
                copy = mutation.apply(&copy);
                operations.push(mutation.label());
            }
            if !shielded[loser] {
                slots[loser].replace(copy, proto::GenomeOrigin::Mutation, parents, operations);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Any genome: arbitrary rows, each `a` drawn within its period.
    fn arb_genome() -> impl Strategy<Value = Genome> {
        (MIN_CYCLE_PERIOD..=MAX_CYCLE_PERIOD)
            .prop_flat_map(|c| {
                (
                    proptest::array::uniform24(any::<bool>()),
                    proptest::array::uniform24(1..c),
                    Just(c),
                )
            })
            .prop_map(|(init, a, c)| Genome::clamped(init, a, c))
    }

    /// A genome is valid when its rows pass the public validation.
    fn assert_valid(genome: &Genome) {
        let json = genome.to_json();
        Genome::from_json(&json).expect("every operator yields a valid genome");
    }

    fn evaluated(genomes: Vec<Genome>, fitness: &[f64]) -> Vec<Slot> {
        genomes
            .into_iter()
            .zip(fitness)
            .enumerate()
            .map(|(i, (genome, &fitness))| Slot {
                evaluation: Some(SlotEvaluation {
                    genome_id: i as u64,
                    evaluation_id: i as u64,
                    fitness,
                }),
                ..Slot::new(genome, proto::GenomeOrigin::Random)
            })
            .collect()
    }

    #[test]
    fn rescaling_rounds_to_nearest_and_clamps() {
        assert_eq!(rescale_switch(24, 60, 30), 12);
        assert_eq!(rescale_switch(1, 60, 10), 1); // 0.17 rounds to 0, clamped to 1
        assert_eq!(rescale_switch(59, 60, 10), 9); // 9.83 rounds to 10, clamped to 9
        assert_eq!(rescale_switch(5, 20, 30), 8); // 7.5 rounds half up
        assert_eq!(rescale_switch(7, 10, 10), 7);
    }

    proptest! {
        #[test]
        fn random_genomes_are_valid(seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            assert_valid(&random_genome(&mut rng));
        }

        #[test]
        fn crossover_is_valid_and_rescales_incoming_columns_to_the_host(
            first in arb_genome(), second in arb_genome(), k in 0..VALVE_COUNT
        ) {
            let (new_first, new_second) = crossover(&first, &second, k);
            assert_valid(&new_first);
            assert_valid(&new_second);
            prop_assert_eq!(new_first.cycle_period(), first.cycle_period());
            prop_assert_eq!(new_second.cycle_period(), second.cycle_period());
            let (c1, c2) = (f64::from(first.cycle_period()), f64::from(second.cycle_period()));
            for column in 0..VALVE_COUNT {
                if column <= k {
                    // Own columns stay in the first; the second receives the first's, rescaled.
                    prop_assert_eq!(new_first.switch_a()[column], first.switch_a()[column]);
                    prop_assert_eq!(new_second.init()[column], first.init()[column]);
                    let expected = (f64::from(first.switch_a()[column]) * c2 / c1).round().clamp(1.0, c2 - 1.0);
                    prop_assert_eq!(f64::from(new_second.switch_a()[column]), expected);
                } else {
                    prop_assert_eq!(new_second.switch_a()[column], second.switch_a()[column]);
                    prop_assert_eq!(new_first.init()[column], second.init()[column]);
                    let expected = (f64::from(second.switch_a()[column]) * c1 / c2).round().clamp(1.0, c1 - 1.0);
                    prop_assert_eq!(f64::from(new_first.switch_a()[column]), expected);
                }
                prop_assert_eq!(new_first.switch_a()[column] + new_first.switch_b()[column], first.cycle_period());
            }
        }

        #[test]
        fn each_mutation_does_what_it_says(genome in arb_genome(), seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mutation = Mutation::draw(&genome, &mut rng);
            let mutated = mutation.apply(&genome);
            assert_valid(&mutated);
            let c = genome.cycle_period();
            match mutation {
                Mutation::PeriodStep { up } => {
                    let expected = if up { (c + 2).min(MAX_CYCLE_PERIOD) } else { (c - 2).max(MIN_CYCLE_PERIOD) };
                    prop_assert_eq!(mutated.cycle_period(), expected);
                    prop_assert_eq!(mutated.init(), genome.init());
                }
                Mutation::NewPeriod(to) => {
                    prop_assert!((MIN_CYCLE_PERIOD..=MAX_CYCLE_PERIOD).contains(&to));
                    prop_assert_eq!(mutated.cycle_period(), to);
                    for v in 0..VALVE_COUNT {
                        prop_assert_eq!(mutated.switch_a()[v], rescale_switch(genome.switch_a()[v], c, to));
                    }
                }
                Mutation::FlipBit(valve) => {
                    for v in 0..VALVE_COUNT {
                        prop_assert_eq!(mutated.init()[v], genome.init()[v] ^ (v == valve));
                    }
                    prop_assert_eq!(mutated.switch_a(), genome.switch_a());
                }
                Mutation::SwitchTime { valve, change } => {
                    prop_assert_eq!(mutated.cycle_period(), c);
                    for v in 0..VALVE_COUNT {
                        if v != valve {
                            prop_assert_eq!(mutated.switch_a()[v], genome.switch_a()[v]);
                        }
                    }
                    let (before, after) = (i64::from(genome.switch_a()[valve]), i64::from(mutated.switch_a()[valve]));
                    match change {
                        SwitchMove::Earlier => prop_assert_eq!(after, (before - 1).max(1)),
                        SwitchMove::Later => prop_assert_eq!(after, (before + 1).min(i64::from(c) - 1)),
                        SwitchMove::Anew(a) => prop_assert_eq!(after, i64::from(a)),
                    }
                }
            }
        }

        #[test]
        fn breeding_keeps_the_five_fittest_and_yields_valid_genomes(
            genomes in proptest::collection::vec(arb_genome(), 30),
            fitness in proptest::collection::vec(-1.0f64..1.0, 30),
            seed in any::<u64>(),
        ) {
            let config = GaConfig::default();
            let mut slots = evaluated(genomes, &fitness);
            let before = slots.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            breed(&mut slots, &config, &mut rng);
            // The five fittest by the fitness they had, computed independently.
            let mut by_fitness: Vec<usize> = (0..30).collect();
            by_fitness.sort_by(|&a, &b| fitness[b].total_cmp(&fitness[a]).then(a.cmp(&b)));
            for &i in &by_fitness[..5] {
                prop_assert_eq!(&slots[i], &before[i], "shielded slot {} changed", i);
            }
            for slot in &slots {
                assert_valid(&slot.genome);
                if slot.evaluation.is_none() {
                    prop_assert!(!slot.parent_ids.is_empty());
                    prop_assert!(!slot.operations.is_empty());
                }
            }
        }
    }
}
