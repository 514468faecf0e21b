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

/// `p` (in a body's frame) turned by unit quaternion `q` (x, y, z, w), as
/// a recorded pose turns a body-frame point (a foot, the marker) into the
/// world: p + 2w(v×p) + 2v×(v×p).
pub fn rotate(q: [f64; 4], p: [f64; 3]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross([x, y, z], p).map(|e| 2.0 * e);
    let u = cross([x, y, z], t);
    std::array::from_fn(|i| p[i] + w * t[i] + u[i])
}

impl proto::Vector3 {
    /// A vector from its components.
    pub fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
}

/// The components of an optional message field; an absent vector is zero,
/// as proto3 reads it.
pub fn xyz(v: Option<&proto::Vector3>) -> [f64; 3] {
    v.map_or([0.0; 3], |v| [v.x, v.y, v.z])
}

#[cfg(test)]
mod tests {
    #[test]
    fn rotate_turns_by_the_quaternion() {
        let half = std::f64::consts::FRAC_1_SQRT_2;
        // A quarter turn about z takes x to y; a half turn about x takes y to -y.
        let r = super::rotate([0.0, 0.0, half, half], [1.0, 0.0, 0.0]);
        assert!((r[0]).abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12 && r[2].abs() < 1e-12);
        let r = super::rotate([1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 2.0]);
        assert!(r[0].abs() < 1e-12 && (r[1] + 1.0).abs() < 1e-12 && (r[2] + 2.0).abs() < 1e-12);
    }
}
