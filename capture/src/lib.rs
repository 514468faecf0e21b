//! Everything that produces Nonaped samples: the [`robot::Robot`] trait,
//! the robot's geometry ([`model`]), and the rapier3d simulation ([`sim`]).
//!
//! Samples, trials and schedules are the record contract's types
//! (`nonaped_schemas::contract`), so that whatever produces them can write
//! records without the GA; the parameter set the simulation is built from
//! is `nonaped_schemas::params`, as `/run` records it. Depends on the record format and rapier3d; never
//! on the GA (`nonaped-evolve`) or the analysis stack.

pub mod camera;
pub mod client;
pub mod daemon;
#[cfg(feature = "sim")]
pub mod emulator;
pub mod link;
pub mod model;
pub mod robot;
#[cfg(feature = "sim")]
pub mod sim;
