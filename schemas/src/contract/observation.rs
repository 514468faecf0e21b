//! How a robot other than the simulation observes its trials, so that a
//! simulation of them (a replay of its record, a calibration) observes
//! them the same way: after the gait the robot retracts and rests before
//! the camera's after-image, and its contact sensors read a foot's
//! distance from the ground, on the lower feet only.

use crate::contract::{CONTROL_STEP_NS, LOWER_FEET};
use crate::proto;

/// A robot's way of observing a trial, as its record keeps it (`/run`'s
/// `settle_ns` and `contact_threshold_m`, the samples' `sensed_feet`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// How long the robot rests, retracted, after the gait before the
    /// after-image.
    pub settle_ns: u64,
    /// A foot reads contact when its lowest point is within this of the
    /// ground.
    pub contact_threshold_m: f64,
    /// Bit i set when foot i has a contact sensor.
    pub sensed_feet: u16,
}

impl Observation {
    /// The daemon's defaults (`loop.settle_ms` 500), the emulator's sensors
    /// (6 mm, the six lower feet): what a record that does not say is taken
    /// to have had.
    pub const DEFAULT: Observation = Observation {
        settle_ns: 500_000_000,
        contact_threshold_m: 0.006,
        sensed_feet: LOWER_FEET,
    };

    /// The observation of a robot's record: its `/run`'s fields, the
    /// defaults where it has none (records before they were kept), and
    /// `sensed_feet` as its samples say (0: the six lower feet). `None`
    /// for a simulated record, which observes everything.
    pub fn of_run(run: &proto::Run, sensed_feet: u16) -> Option<Observation> {
        if run.robot_kind() == proto::RobotKind::Sim {
            return None;
        }
        let defaults = Observation::DEFAULT;
        Some(Observation {
            settle_ns: if run.settle_ns > 0 {
                run.settle_ns
            } else {
                defaults.settle_ns
            },
            contact_threshold_m: if run.contact_threshold_m > 0.0 {
                run.contact_threshold_m
            } else {
                defaults.contact_threshold_m
            },
            sensed_feet: if sensed_feet == 0 {
                defaults.sensed_feet
            } else {
                sensed_feet
            },
        })
    }

    /// The observation a daemon describes in its Hello (its limits).
    pub fn of_limits(limits: &proto::DaemonLimits) -> Observation {
        let defaults = Observation::DEFAULT;
        Observation {
            settle_ns: limits.settle_ns,
            contact_threshold_m: if limits.contact_threshold_m > 0.0 {
                limits.contact_threshold_m
            } else {
                defaults.contact_threshold_m
            },
            sensed_feet: if limits.sensed_feet == 0 {
                defaults.sensed_feet
            } else {
                limits.sensed_feet as u16
            },
        }
    }

    /// Its fields on a record's `/run`.
    pub fn write_to(&self, run: &mut proto::Run) {
        run.settle_ns = self.settle_ns;
        run.contact_threshold_m = self.contact_threshold_m;
    }

    /// The settle in whole control steps, as the daemon's loop rests it.
    pub fn settle_steps(&self) -> u32 {
        self.settle_ns.div_ceil(CONTROL_STEP_NS) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_simulated_record_observes_everything_and_a_robot_s_keeps_its_own_ways() {
        let sim = proto::Run {
            robot_kind: proto::RobotKind::Sim as i32,
            settle_ns: 1,
            ..Default::default()
        };
        assert_eq!(Observation::of_run(&sim, 0), None);
        let mut run = proto::Run {
            robot_kind: proto::RobotKind::Emulator as i32,
            ..Default::default()
        };
        // A record from before the fields were kept: the daemon's defaults.
        assert_eq!(Observation::of_run(&run, 0), Some(Observation::DEFAULT));
        let own = Observation {
            settle_ns: 260_000_000,
            contact_threshold_m: 0.004,
            sensed_feet: 0b11,
        };
        own.write_to(&mut run);
        assert_eq!(Observation::of_run(&run, 0b11), Some(own));
        // 260 ms rests 11 steps of 25 ms (the loop sleeps whole steps).
        assert_eq!(own.settle_steps(), 11);
        assert_eq!(Observation::DEFAULT.settle_steps(), 20);
    }
}
