//! The interface every robot implements, simulated or physical: run one
//! trial (a 210-step valve schedule in, one sample per control step out).

use nonaped_schemas::{ACTUATOR_COUNT, FOOT_COUNT, TRIAL_STEPS, VALVE_COUNT, proto};

use crate::model::BODY_COUNT;

/// The 24 valve bits of every control step of a trial (bit i = valve i+1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ValveSchedule {
    steps: Vec<u32>,
}

/// A schedule of the wrong length or with bits beyond valve 24.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScheduleError {
    #[error("expected {TRIAL_STEPS} control steps, got {0}")]
    Length(usize),
    #[error("step {step}: valve bits {bits:#x} name valves beyond valve {VALVE_COUNT}")]
    Bits { step: usize, bits: u32 },
}

impl ValveSchedule {
    /// A schedule of exactly [`TRIAL_STEPS`] steps of 24-bit valve words.
    pub fn new(steps: Vec<u32>) -> Result<ValveSchedule, ScheduleError> {
        if steps.len() != TRIAL_STEPS as usize {
            return Err(ScheduleError::Length(steps.len()));
        }
        if let Some((step, &bits)) = steps
            .iter()
            .enumerate()
            .find(|(_, bits)| **bits >> VALVE_COUNT != 0)
        {
            return Err(ScheduleError::Bits { step, bits });
        }
        Ok(ValveSchedule { steps })
    }

    /// The valve words, one per control step.
    pub fn steps(&self) -> &[u32] {
        &self.steps
    }
}

/// What a pair of valves does to its actuator (section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValvePair {
    /// (0, 0): no force, the piston moves freely.
    Passive,
    /// (1, 0): push the rods apart.
    Push,
    /// (0, 1): pull the rods together.
    Pull,
    /// (1, 1): hold the current extension.
    Lock,
}

impl ValvePair {
    /// Actuator `k`'s state (0-based) in a valve word: valve 2k+1 extends, 2k+2 retracts.
    pub fn of(valves: u32, actuator: usize) -> ValvePair {
        let extend = valves >> (2 * actuator) & 1 == 1;
        let retract = valves >> (2 * actuator + 1) & 1 == 1;
        match (extend, retract) {
            (false, false) => ValvePair::Passive,
            (true, false) => ValvePair::Push,
            (false, true) => ValvePair::Pull,
            (true, true) => ValvePair::Lock,
        }
    }
}

/// A body's pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    pub position_m: [f64; 3],
    /// Unit quaternion (x, y, z, w).
    pub rotation: [f64; 4],
}

/// The state at the end of one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSample {
    pub step: u32,
    /// Time since the start of the trial, at the end of this step.
    pub time_ns: u64,
    /// LF RF LC RC LB RB UF UC UB.
    pub foot_contact: [bool; FOOT_COUNT],
    /// Measured from fully contracted.
    pub actuator_extension_m: [f64; ACTUATOR_COUNT],
    pub center_of_mass_m: [f64; 3],
    pub marker_m: [f64; 3],
    /// All 27 bodies, in `/robot` order; empty where the robot cannot tell.
    pub body_poses: Vec<BodyPose>,
}

/// The samples of one trial, one per control step.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub samples: Vec<StepSample>,
}

/// A trial that could not be completed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    #[error("the simulation diverged at step {step} (non-finite state)")]
    Diverged { step: u32 },
    #[error("robot failure: {0}")]
    Failure(String),
}

/// A robot that runs trials: the rapier3d simulation now, the hardware
/// client and the emulator later, all through this one interface.
pub trait Robot: Send {
    /// What kind of robot this is, for the record.
    fn kind(&self) -> proto::RobotKind;

    /// The robot as built, for `/robot`.
    fn description(&self) -> proto::RobotDescription;

    /// Runs one trial of [`TRIAL_STEPS`] control steps.
    fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError>;

    /// An independent robot that gives the same results, for evaluating trials
    /// in parallel; `None` for a robot that exists once (hardware).
    fn try_clone(&self) -> Option<Box<dyn Robot>>;
}

const _: () = assert!(BODY_COUNT == 27);
