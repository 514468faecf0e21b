//! The Nonaped genome, its expansion to valve schedules, the genetic
//! algorithm, the run loop and its record.
//!
//! Data flow: genome → schedule → robot (nonaped-capture) → samples →
//! record (nonaped-schemas). Never links polars or rerun.

pub mod ga;
pub mod genome;
pub mod record;
pub mod run;

pub use ga::GaConfig;
pub use genome::{Genome, GenomeError, GenomeJson};
pub use run::{Progress, RunError, RunSettings, RunState, RunSummary, evolve, evolve_from, replay};
