//! The genetic algorithm of the paper and the run loop around it.
//!
//! Data flow: settings ([`settings`]) → population ([`ga`], [`state`]) →
//! genome → schedule (the record contract's `Genome::expand`) → robot
//! (`nonaped-capture`) → trials run in parallel and recorded in slot order
//! ([`trials`], [`run`]) → record (`nonaped-schemas`); [`session`] starts,
//! resumes (with [`resume`]) and finishes a run's record. Never links Arrow,
//! Parquet or the Rerun SDK.

/// rapier allocates and frees small vectors throughout each physics step;
/// with several trials running in one process, glibc's allocator made the
/// threads contend (see docs/design.md, "Speed").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

pub mod ga;
pub mod resume;
pub mod run;
pub mod session;
pub mod settings;
pub mod slurm;
pub mod state;
pub mod study;
mod trials;
