//! Everything that produces Nonaped samples, by where it runs:
//!
//! - **both sides**: the [`robot::Robot`] trait the GA runs trials
//!   through, the robot's geometry ([`model`]), and the link's protocol
//!   ([`link`]: the generated gRPC services, the token file, the wall clock
//!   both ends stamp with);
//! - **the robot's computer** ([`daemon`]): its lines behind `RobotIo`
//!   (GPIO, the retracting guard, a test fake), the loop's clocks, the
//!   real-time control loop and its report thread, the daemon's
//!   configuration, the gRPC service and server (TLS), and `capture
//!   check`'s bring-up. Nothing there needs the simulation:
//!   `--no-default-features` builds the daemon alone;
//! - **the host** ([`client`]: `HardwareRobot`, one trial's stream and its
//!   recovery; [`camera`]: image sources, the marker tracker and the
//!   emulator's renderer);
//! - **the simulation** ([`sim`], feature `sim`): the rapier3d robot, one
//!   fresh world per trial or one that lives on;
//! - **the emulator** ([`emulator`], feature `sim`): the daemon's own
//!   service and loop on a living simulated world, its camera, and the
//!   faults it injects, kept out of the loop ([`faults`]: a `RobotIo` and a
//!   `Clock` around the real ones).
//!
//! Samples, trials and schedules are the record contract's types
//! (`nonaped_schemas::contract`), so that whatever produces them can write
//! records without the GA; the parameter set the simulation is built from
//! is `nonaped_schemas::params`, as `/run` records it. Depends on the
//! record format and rapier3d; never on the GA (`nonaped-evolve`) or the
//! analysis stack.

pub mod camera;
pub mod client;
pub mod daemon;
#[cfg(feature = "sim")]
pub mod emulator;
#[cfg_attr(not(feature = "sim"), allow(dead_code))]
pub mod faults;
pub mod link;
pub mod model;
pub mod robot;
#[cfg(feature = "sim")]
pub mod sim;
