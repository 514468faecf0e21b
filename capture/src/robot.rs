//! The interface every robot implements, simulated or physical: run one
//! trial (a 210-step valve schedule in; a sample per control step and the
//! fitness out, in the record contract's types).

use nonaped_schemas::contract::{Observation, Trial, TrialEvidence, TrialFailure, ValveSchedule};
use nonaped_schemas::proto;

/// A trial that could not be completed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    #[error(
        "the simulation diverged at step {step} (a non-finite state, or an actuator through its end stop)"
    )]
    Diverged { step: u32 },
    #[error("robot failure: {0}")]
    Failure(String),
    /// A hardware trial that gave no fitness but may on another try: the
    /// link dropped, the host's heartbeats stopped, the marker was not found.
    #[error("{reason}")]
    Attempt {
        reason: String,
        steps: u32,
        evidence: Option<Box<TrialEvidence>>,
    },
    /// The robot cannot run trials until a person acts (a latched fault,
    /// a refused session): the run stops.
    #[error("{0}")]
    Stopped(String),
}

impl RobotError {
    /// Another attempt at the same trial may succeed.
    pub fn retryable(&self) -> bool {
        matches!(self, RobotError::Attempt { .. })
    }

    /// The failure the record keeps, with what the robot ran and saw.
    pub fn into_failure(self, kind: proto::FitnessKind) -> TrialFailure {
        let error = self.to_string();
        match self {
            RobotError::Attempt {
                steps, evidence, ..
            } => TrialFailure {
                kind,
                error,
                evidence,
                steps,
            },
            _ => TrialFailure::new(kind, error),
        }
    }
}

/// A robot that runs trials: the rapier3d simulation, and a robot's daemon
/// (the physical robot's or the emulator's) through the host's client,
/// all through this one interface.
pub trait Robot: Send {
    /// What kind of robot this is, for the record.
    fn kind(&self) -> proto::RobotKind;

    /// The kind of fitness its trials report.
    fn fitness_kind(&self) -> proto::FitnessKind;

    /// The robot as built, for `/robot`.
    fn description(&self) -> proto::RobotDescription;

    /// How it observes a trial, where it is not the simulation (which
    /// observes everything): the record keeps it, so that a simulation of
    /// its trials observes them the same way.
    fn observation(&self) -> Option<Observation> {
        None
    }

    /// The cage it runs in, where a camera's calibration gives one (a
    /// robot's), for `/run`: the walls a trial may have met.
    fn cage(&self) -> Option<proto::Cage> {
        None
    }

    /// Runs one trial of the schedule's control steps and reports its
    /// samples and fitness.
    fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError>;

    /// An independent robot that gives the same results, for evaluating trials
    /// in parallel; `None` for a robot that exists once (hardware).
    fn try_clone(&self) -> Option<Box<dyn Robot>>;
}
