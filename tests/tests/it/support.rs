//! Small runs written to temporary files through the library, as `evolve` does.

use std::path::Path;

use nonaped_evolve::run::RunSummary;
use nonaped_evolve::session::record_sim_run;
use nonaped_evolve::settings::RunSettings;
use nonaped_schemas::contract::GaConfig;
use nonaped_schemas::{RawMessage, RecordReader};

/// A run small enough for a test: 8 genomes, 3 generations.
pub fn small_settings(seed: u64) -> RunSettings {
    RunSettings {
        seed,
        generations: 3,
        ga: GaConfig {
            population_size: 8,
            pairs_per_generation: 6,
            shielded: 2,
            ..GaConfig::default()
        },
        ..RunSettings::default()
    }
}

/// Runs `settings` on the default simulated robot on `threads` threads,
/// recording to `path`.
pub fn record_run(path: &Path, settings: &RunSettings, threads: usize) -> RunSummary {
    record_sim_run(path, settings, threads, false).expect("run recorded")
}

/// Every message of a record, in file order.
pub fn messages(path: &Path) -> Vec<RawMessage> {
    RecordReader::open(path)
        .expect("record opens")
        .collect::<Result<Vec<_>, _>>()
        .expect("record reads")
}
