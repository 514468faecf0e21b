//! The genetic algorithm of the paper and the run loop around it.
//!
//! Data flow: settings ([`settings`]) → population ([`ga`], [`state`]) →
//! genome → schedule (the record contract's `Genome::expand`) → robot
//! ([`robots`], from `nonaped-capture`) → trials run in parallel and
//! recorded in slot order ([`run_loop`]) → record (`nonaped-schemas`);
//! [`session`] starts, resumes (with [`resume`]) and finishes a run's
//! record, reporting [`progress`] as it goes. A study is many runs of one
//! [`manifest`], run by a local [`pool`] of processes or a [`slurm`] job
//! array; [`signals`] is the one watcher of SIGINT and SIGTERM for both.
//! [`replay`] simulates a record's trials again, a robot's as it observed
//! them, and [`calibrate`] fits the robot's parameters to them;
//! [`assisted`] chooses a model-assisted run's trials with models fitted
//! so.
//! Never links Arrow, Parquet or the Rerun SDK, and sets no global
//! allocator (the `evolve` binary does: see docs/design.md, "Speed").

pub mod assisted;
pub mod calibrate;
pub mod ga;
pub mod manifest;
pub mod pool;
pub mod progress;
pub mod replay;
pub mod resume;
pub mod robots;
pub mod run_loop;
pub mod session;
pub mod settings;
pub mod signals;
pub mod slurm;
pub mod state;
mod trials;
