//! The Nonaped record format.
//!
//! Owns the hand-written protobuf messages (package `nonaped.v1`, generated
//! here by prost), the topic names of the record contract, the MCAP
//! [`Recorder`] that writes a run and the [`Recording`] reader that reads it
//! back, also from a file whose writer was killed.
//!
//! Depends on prost, mcap and the foxglove message types only: never on the
//! simulator, the GA or the analysis stack.

pub mod recorder;
pub mod recording;
pub mod topics;
pub mod urdf;

pub use recorder::{RecordError, Recorder, RecorderStats};
pub use recording::{Completion, RawMessage, ReadError, RecordReader, Recording};
pub use topics::Topic;

/// Generated protobuf types of package `nonaped.v1`.
#[allow(missing_docs, clippy::all, missing_debug_implementations)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/nonaped.v1.rs"));
}

/// The foxglove well-known messages used on the record (`/tf`).
pub use foxglove::messages as foxglove_messages;

/// The FileDescriptorSet of every `nonaped.v1` file, as embedded in each schema.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/nonaped_descriptor.bin"));

/// Version of the record format this build writes and the newest it reads.
pub const SCHEMA_VERSION: u32 = 1;

/// Name of the MCAP metadata record that carries the run's configuration.
pub const RUN_METADATA_NAME: &str = "nonaped.run";

/// Number of valves: two per actuator.
pub const VALVE_COUNT: usize = 24;
/// Number of actuators.
pub const ACTUATOR_COUNT: usize = 12;
/// Number of feet, in the order of [`FOOT_NAMES`].
pub const FOOT_COUNT: usize = 9;
/// Feet in record order (Fig. 8's six ground feet first, then the upper three).
pub const FOOT_NAMES: [&str; FOOT_COUNT] = ["LF", "RF", "LC", "RC", "LB", "RB", "UF", "UC", "UB"];
/// Initialisation steps before the gait (section 2).
pub const INIT_STEPS: u32 = 10;
/// Gait steps of an evaluation (section 2).
pub const GAIT_STEPS: u32 = 200;
/// Control steps of one evaluation.
pub const TRIAL_STEPS: u32 = INIT_STEPS + GAIT_STEPS;
/// One control step: 25 ms, in simulation and on hardware.
pub const CONTROL_STEP_NS: u64 = 25_000_000;

impl proto::Vector3 {
    /// A vector from its components.
    pub fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
}
