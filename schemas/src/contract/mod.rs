//! The record contract: what the messages of a record mean, and the one
//! place where the project's values become messages and messages become
//! values again (docs/record.md is its reference for users).
//!
//! - sizes and timing of a trial, feet and valves ([`TRIAL_STEPS`],
//!   [`FOOT_NAMES`], …) and the topics ([`Topic`]);
//! - valve words and schedules ([`ValvePair`], [`ValveSchedule`]);
//! - genomes with their JSON and `/genome` forms ([`Genome`]);
//! - the GA's settings and their `/run` form ([`GaConfig`]);
//! - samples, poses and trials ([`StepSample`], [`Pose`], [`Trial`]) and
//!   their `/sensors`, `/tf` and `/robot/points` forms, and the grid
//!   those poses are kept on ([`PoseGrid`]);
//! - how a robot other than the simulation observes a trial
//!   ([`Observation`]);
//! - the robot as built placed by its poses, with the frame names of its
//!   description ([`RobotGeometry`]), and its URDF ([`urdf`]).
//!
//! Nothing here does I/O; the writer ([`crate::Recorder`]) and the reader
//! ([`crate::RecordStream`]) are built on it.

mod ga_config;
mod genome;
mod geometry;
mod grid;
mod observation;
mod sample;
mod topics;
pub mod urdf;
mod valves;

pub use ga_config::{GaConfig, GaConfigError};
pub use genome::{Genome, GenomeError, GenomeJson, MAX_CYCLE_PERIOD, MIN_CYCLE_PERIOD};
pub use geometry::{RobotGeometry, reach_from_marker_m};
pub use grid::{DEFAULT_POSE_GRID_BITS, POSE_GRID_BITS, PoseGrid};
pub use observation::Observation;
pub(crate) use sample::decode_poses;
pub use sample::{
    CameraShot, ContractError, Fitness, LOWER_FEET, Pose, StepSample, StepTiming, Trial,
    TrialEvidence, TrialFailure, TrialResult, camera_image, camera_track, contact_bits,
    evaluation_message, marker_displacement_xy, nearest_wall_m, path_at, path_samples_read,
    root_mean_square, timestamp, track_distance_error_m, track_distance_errors_m,
    transforms_message,
};
pub use topics::Topic;
pub use valves::{ScheduleError, ValvePair, ValveSchedule};

/// The unit of a fitness of `kind`, as every tool prints it: `m` (the
/// centre of mass's forward displacement, simulation; also records from
/// before the kind was recorded) or `px` (the camera's marker).
pub fn fitness_unit(kind: crate::proto::FitnessKind) -> &'static str {
    match kind {
        crate::proto::FitnessKind::MarkerDisplacementPx => "px",
        crate::proto::FitnessKind::ComDisplacementM | crate::proto::FitnessKind::Unspecified => "m",
    }
}

/// Version of the record format this build writes and the newest it reads.
pub const SCHEMA_VERSION: u32 = 1;

/// Name of the MCAP metadata record that carries the run's configuration.
pub const RUN_METADATA_NAME: &str = "nonaped.run";

/// Name of the MCAP metadata record, written as a record is finished, that
/// carries how long the run took on the wall clock (`wall_time_s`: every
/// session that finished its record, resumed ones added up; a session
/// killed outright is not counted) and in how many sessions (`sessions`).
/// The last one in a file counts.
pub const TIMING_METADATA_NAME: &str = "nonaped.timing";

/// What a record's [`TIMING_METADATA_NAME`] record says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunTiming {
    /// Wall-clock seconds of the run's sessions, added up.
    pub wall_time_s: f64,
    /// Sessions counted: the first and each resume that finished.
    pub sessions: u32,
}

impl RunTiming {
    /// Reads the metadata record's fields; `None` when they are not there
    /// or not numbers.
    pub fn from_metadata(fields: &std::collections::BTreeMap<String, String>) -> Option<RunTiming> {
        Some(RunTiming {
            wall_time_s: fields.get("wall_time_s")?.parse().ok()?,
            sessions: fields.get("sessions")?.parse().ok()?,
        })
    }

    /// The record's fields: these two, and the last session's own.
    pub fn to_metadata(
        &self,
        session_wall_time_s: f64,
        threads: usize,
    ) -> std::collections::BTreeMap<String, String> {
        [
            ("wall_time_s", format!("{:.3}", self.wall_time_s)),
            ("sessions", self.sessions.to_string()),
            (
                "last_session_wall_time_s",
                format!("{session_wall_time_s:.3}"),
            ),
            ("last_session_threads", threads.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect()
    }
}

/// Number of valves: two per actuator.
pub const VALVE_COUNT: usize = 24;
/// Number of actuators.
pub const ACTUATOR_COUNT: usize = 12;
/// Number of feet, in the order of [`FOOT_NAMES`].
pub const FOOT_COUNT: usize = 9;
/// Feet in record order (Fig. 8's six ground feet first, then the upper three).
pub const FOOT_NAMES: [&str; FOOT_COUNT] = ["LF", "RF", "LC", "RC", "LB", "RB", "UF", "UC", "UB"];
/// The ground feet, LF RF LC RC LB RB: the first six of [`FOOT_NAMES`].
pub const GROUND_FEET: usize = 6;
/// Initialisation steps before the gait (section 2).
pub const INIT_STEPS: u32 = 10;
/// Gait steps of an evaluation (section 2).
pub const GAIT_STEPS: u32 = 200;
/// Control steps of one evaluation.
pub const TRIAL_STEPS: u32 = INIT_STEPS + GAIT_STEPS;
/// One control step: 25 ms, in simulation and on hardware.
pub const CONTROL_STEP_NS: u64 = 25_000_000;
/// One trial on the record's clock: 210 control steps.
pub const TRIAL_NS: u64 = TRIAL_STEPS as u64 * CONTROL_STEP_NS;
/// The parent frame of every pose on `/tf` and of `/robot/points`.
pub const WORLD_FRAME: &str = "world";

impl From<crate::proto::Vector3> for glam::DVec3 {
    fn from(v: crate::proto::Vector3) -> Self {
        glam::DVec3::new(v.x, v.y, v.z)
    }
}

impl From<glam::DVec3> for crate::proto::Vector3 {
    fn from(v: glam::DVec3) -> Self {
        crate::proto::Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

/// An optional message vector; absent is zero, as proto3 reads it.
pub(crate) fn dvec3(v: Option<&crate::proto::Vector3>) -> glam::DVec3 {
    v.map_or(glam::DVec3::ZERO, |&v| v.into())
}
