//! Analyses of Nonaped records, from the records alone: per-evaluation
//! dynamic fractions recomputed from the recorded samples (section 3,
//! Eq. 1), footprint patterns, the paper's figures, summaries and Parquet
//! exports.
//!
//! Reads records through `nonaped-schemas`; never links the simulator
//! (`nonaped-capture`), so a hardware record needs no physics.

pub mod evaluations;
pub mod export;
pub mod figures;
pub mod geometry;
pub mod stability;
pub mod table;
pub mod view;

pub use evaluations::{AnalyzeError, EvaluationMetrics, RecordAnalysis, analyze_record};
