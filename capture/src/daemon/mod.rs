//! The controller daemon on the robot's computer (`capture serve`) and its
//! parts: the robot's lines ([`io`], [`gpio`]), the loop's time ([`clock`]),
//! the real-time control loop ([`control`]), its set-up ([`rt`]), the
//! daemon's configuration ([`config`]), the gRPC service ([`service`]) and
//! the wiring's bring-up (`capture check`, [`check`]).
//!
//! Nothing here needs the simulation: `cargo build -p nonaped-capture
//! --no-default-features` builds the daemon a lab installs on the robot.

pub mod check;
pub mod clock;
pub mod config;
pub mod control;
pub mod gpio;
pub mod io;
mod reports;
pub mod rt;
pub mod server;
pub mod service;
