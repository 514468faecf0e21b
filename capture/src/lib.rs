//! Everything that produces Nonaped samples: the [`Robot`] trait, the
//! robot's geometry and parameter set, and the rapier3d simulation.
//!
//! Depends on the record format (`nonaped-schemas`) and rapier3d; never on
//! the GA (`nonaped-evolve`) or the analysis stack.

pub mod model;
pub mod params;
pub mod robot;
pub mod sim;

pub use model::RobotModel;
pub use params::{ParamsError, RobotParams};
pub use robot::{
    BodyPose, Robot, RobotError, ScheduleError, StepSample, Trial, ValvePair, ValveSchedule,
};
pub use sim::SimRobot;
