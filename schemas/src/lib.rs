//! The Nonaped record (docs/record.md).
//!
//! - [`proto`]: the hand-written protobuf messages (package `nonaped.v1`),
//!   generated here by prost;
//! - [`contract`]: what the messages mean, and the conversions between the
//!   project's values (genomes, schedules, samples, poses, trials, GA
//!   settings) and the messages;
//! - [`params`]: the simulated robot's parameter set, which `/run` records
//!   as TOML (`robot_parameters_toml`) and the simulation is built from;
//! - [`Recorder`]: writes a run as MCAP, an evaluation at a time;
//! - [`RecordStream`]: reads a record in one pass, an evaluation at a time,
//!   also a record whose writer was killed or whose bytes were damaged;
//!   [`Recording`] collects what it yields; [`RecordReader`] is the raw
//!   message stream under both;
//! - [`study_dir`]: a study's directory (manifest, records, logs) and what
//!   "finished" means, for every tool that writes or reads one.
//!
//! Depends on prost, mcap, glam, serde (JSON and TOML) and the foxglove
//! message types only: never on
//! the simulator, the GA or the analysis stack, so that everything that
//! produces or reads records (the simulation, a robot's daemon, `analyze`)
//! shares this one contract.

pub mod contract;
pub mod params;
mod reader;
mod recorder;
mod recording;
mod stream;
pub mod study_dir;

pub use reader::{Completion, RawMessage, ReadError, RecordReader};
pub use recorder::{AttemptEntry, EvaluationEntry, RecordError, Recorder, RecorderStats};
pub use recording::Recording;
pub use stream::{
    EvaluationRecord, PoseSet, RecordEvent, RecordStream, StampedCommand, StampedSample, StreamEnd,
    StreamOptions,
};

/// Generated protobuf types of package `nonaped.v1`.
#[allow(missing_docs, clippy::all, missing_debug_implementations)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/nonaped.v1.rs"));
}

/// The foxglove well-known messages used on the record (`/tf`, `/robot/points`).
pub use foxglove::messages as foxglove_messages;

/// The FileDescriptorSet of every `nonaped.v1` file, as embedded in each schema.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/nonaped_descriptor.bin"));

/// True when a [`Recorder`] (of this or another process) is writing the
/// record at `path` now.
pub fn being_written(path: &std::path::Path) -> bool {
    std::fs::File::open(path).is_ok_and(|file| {
        matches!(
            file.try_lock_shared(),
            Err(std::fs::TryLockError::WouldBlock)
        )
    })
}
