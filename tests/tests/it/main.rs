//! End-to-end tests of records written by a real run: round trip,
//! determinism, recovery of cut-off files, and interop with the official
//! Python MCAP reader. One test binary, as STYLE.md asks.

mod calibrate;
mod compare;
mod damage;
mod determinism;
mod docs;
mod fixture;
mod grid;
mod hardware;
mod interop;
mod partial;
mod recovery;
mod resume;
mod round_trip;
mod slurm;
mod study;
mod support;
mod truncation;
