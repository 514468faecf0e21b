//! Valve words: bit i is valve i + 1; actuator k (from 0) has its extend
//! valve at bit 2k and its retract valve at bit 2k + 1 (section 2).

use super::{ACTUATOR_COUNT, TRIAL_STEPS, VALVE_COUNT};

/// What a pair of valves does to its actuator (section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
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
    /// The four states, in the order views list them.
    pub const ALL: [ValvePair; 4] = [
        ValvePair::Push,
        ValvePair::Pull,
        ValvePair::Lock,
        ValvePair::Passive,
    ];

    /// Actuator `k`'s state (from 0) in a valve word.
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

    /// The valve word with every actuator in this state.
    pub fn everywhere(self) -> u32 {
        let bits = match self {
            ValvePair::Passive => 0b00,
            ValvePair::Push => 0b01,
            ValvePair::Pull => 0b10,
            ValvePair::Lock => 0b11,
        };
        (0..ACTUATOR_COUNT).fold(0, |word, k| word | bits << (2 * k))
    }

    /// A lower-case name: `push`, `pull`, `lock`, `passive`.
    pub fn label(self) -> &'static str {
        match self {
            ValvePair::Push => "push",
            ValvePair::Pull => "pull",
            ValvePair::Lock => "lock",
            ValvePair::Passive => "passive",
        }
    }
}

/// The 24 valve bits of every control step of a trial.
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

    /// Steps already known to be [`TRIAL_STEPS`] 24-bit words.
    pub(crate) fn from_valid(steps: Vec<u32>) -> ValveSchedule {
        debug_assert!(ValveSchedule::new(steps.clone()).is_ok());
        ValveSchedule { steps }
    }

    /// The same valve word at every step.
    pub fn constant(valves: u32) -> Result<ValveSchedule, ScheduleError> {
        ValveSchedule::new(vec![valves; TRIAL_STEPS as usize])
    }

    /// The valve words, one per control step.
    pub fn steps(&self) -> &[u32] {
        &self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valve_pairs_follow_the_paper() {
        // Actuator 1 is valves 1 (bit 0, extend) and 2 (bit 1, retract).
        assert_eq!(ValvePair::of(0b01, 0), ValvePair::Push);
        assert_eq!(ValvePair::of(0b10, 0), ValvePair::Pull);
        assert_eq!(ValvePair::of(0b11, 0), ValvePair::Lock);
        assert_eq!(ValvePair::of(0b00, 0), ValvePair::Passive);
        // Actuator 12 is valves 23 and 24 (bits 22, 23).
        assert_eq!(ValvePair::of(1 << 22, 11), ValvePair::Push);
        assert_eq!(ValvePair::of(1 << 23, 11), ValvePair::Pull);
        assert_eq!(ValvePair::of(1 << 22, 10), ValvePair::Passive);
        for pair in ValvePair::ALL {
            let word = pair.everywhere();
            assert!((0..ACTUATOR_COUNT).all(|k| ValvePair::of(word, k) == pair));
        }
        assert_eq!(ValvePair::Lock.everywhere(), 0xFF_FFFF);
    }

    #[test]
    fn schedules_of_the_wrong_shape_are_refused() {
        assert_eq!(
            ValveSchedule::new(vec![0; 209]),
            Err(ScheduleError::Length(209))
        );
        let mut steps = vec![0; 210];
        steps[7] = 1 << 24;
        assert_eq!(
            ValveSchedule::new(steps),
            Err(ScheduleError::Bits {
                step: 7,
                bits: 1 << 24
            })
        );
        assert!(ValveSchedule::constant(0xFF_FFFF).is_ok());
    }
}
