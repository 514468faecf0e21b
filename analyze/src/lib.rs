//! Analyses of Nonaped records, from the records alone: per-evaluation
//! dynamic fractions recomputed from the recorded samples (section 3,
//! Eq. 1), footprint patterns, the paper's figures, summaries, Parquet
//! exports and Rerun playback.
//!
//! Reads records through `nonaped-schemas`' one-pass stream; never links
//! the simulator (`nonaped-capture`), so a hardware record needs no physics.

pub mod compare;
pub mod export;
pub mod figures;
pub mod findings;
pub mod metrics;
pub mod model;
pub mod stability;
pub mod table;
pub mod view;

/// Ids or seeds as text: `3, 7, 12`.
pub(crate) fn comma_list(values: &[u64]) -> String {
    values
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}
