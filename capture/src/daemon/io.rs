//! The robot's inputs and outputs as the control loop sees them: 24 valve
//! outputs, the contact sensors of the six lower feet and an optional
//! e-stop input. [`crate::daemon::gpio::GpioIo`] drives real lines,
//! `capture emulate` the simulation, [`FakeIo`] a test's script.

use std::collections::BTreeMap;
use std::ops::{Deref, DerefMut};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use nonaped_schemas::contract::{LOWER_FEET, ValvePair};

/// Every actuator pulled in: the word the daemon applies at start-up,
/// before and after every trial and on every fault.
pub const RETRACT_ALL: u32 = retract_all();

const fn retract_all() -> u32 {
    // ValvePair::Pull on each of the twelve actuators: retract valve
    // (bit 2k + 1) open, extend valve (bit 2k) closed.
    let mut word = 0;
    let mut k = 0;
    while k < nonaped_schemas::contract::ACTUATOR_COUNT {
        word |= 0b10 << (2 * k);
        k += 1;
    }
    word
}

/// A failure of the robot's inputs or outputs.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct IoError(pub String);

/// The robot's lines.
pub trait RobotIo: Send + 'static {
    /// Sets the 24 valve outputs (bit i is valve i + 1).
    fn apply(&mut self, valves: u32) -> Result<(), IoError>;

    /// Reads the contact inputs: bit i for foot i, of the feet in
    /// [`RobotIo::sensed_feet`].
    fn contacts(&mut self) -> Result<u16, IoError>;

    /// Whether the e-stop input is pressed (false without one).
    fn estop(&mut self) -> Result<bool, IoError>;

    /// Reads the contact inputs, or `None` when this step has no reading
    /// (missing, not failed: the step is reported without contacts).
    fn try_contacts(&mut self) -> Result<Option<u16>, IoError> {
        self.contacts().map(Some)
    }

    /// The loop is about to run step `step` of its trial `trial` (counted
    /// from 1): for I/O that acts by the step (the emulator's faults).
    fn begin_step(&mut self, trial: u64, step: u32) {
        let _ = (trial, step);
    }

    /// Flips the hardware watchdog output, if the robot has one: the loop
    /// calls it once a step, and a charge pump or relay on the valve supply
    /// keeps the air on only while it keeps flipping.
    fn toggle_watchdog(&mut self) -> Result<(), IoError> {
        Ok(())
    }

    /// The feet with a contact sensor (bit i for foot i).
    fn sensed_feet(&self) -> u16 {
        LOWER_FEET
    }
}

/// A robot's lines that retract every actuator when dropped: however the
/// code holding them ends, a panic's unwinding included, the last word the
/// valves get is all-retract. The control loop and `capture check` hold
/// their lines in one.
pub struct RetractOnDrop<I: RobotIo>(I);

impl<I: RobotIo> RetractOnDrop<I> {
    pub fn new(io: I) -> RetractOnDrop<I> {
        RetractOnDrop(io)
    }

    /// Applies the all-retract word now.
    pub fn retract(&mut self) -> Result<(), IoError> {
        self.0.apply(RETRACT_ALL)
    }
}

impl<I: RobotIo> std::fmt::Debug for RetractOnDrop<I> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RetractOnDrop")
    }
}

impl<I: RobotIo> Drop for RetractOnDrop<I> {
    fn drop(&mut self) {
        if let Err(err) = self.0.apply(RETRACT_ALL) {
            eprintln!("the robot's lines are let go and cannot retract: {err}");
        }
    }
}

impl<I: RobotIo> Deref for RetractOnDrop<I> {
    type Target = I;
    fn deref(&self) -> &I {
        &self.0
    }
}

impl<I: RobotIo> DerefMut for RetractOnDrop<I> {
    fn deref_mut(&mut self) -> &mut I {
        &mut self.0
    }
}

/// What a [`FakeIo`] does at a given apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FakeEvent {
    /// The apply fails.
    Fail,
    /// The e-stop input is pressed (the apply goes through).
    PressEstop,
}

impl RobotIo for Box<dyn RobotIo> {
    fn apply(&mut self, valves: u32) -> Result<(), IoError> {
        (**self).apply(valves)
    }

    fn contacts(&mut self) -> Result<u16, IoError> {
        (**self).contacts()
    }

    fn estop(&mut self) -> Result<bool, IoError> {
        (**self).estop()
    }

    fn toggle_watchdog(&mut self) -> Result<(), IoError> {
        (**self).toggle_watchdog()
    }

    fn try_contacts(&mut self) -> Result<Option<u16>, IoError> {
        (**self).try_contacts()
    }

    fn begin_step(&mut self, trial: u64, step: u32) {
        (**self).begin_step(trial, step);
    }

    fn sensed_feet(&self) -> u16 {
        (**self).sensed_feet()
    }
}

/// One valve word a [`FakeIo`] was given, with the loop's time of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Applied {
    pub time_ns: u64,
    pub valves: u32,
}

/// A scripted robot for tests: it keeps every valve word applied, reads the
/// contacts and e-stop it is told, and can fail on demand.
#[derive(Debug, Clone)]
pub struct FakeIo {
    pub log: Arc<Mutex<Vec<Applied>>>,
    pub contacts: Arc<Mutex<u16>>,
    pub estop: Arc<AtomicBool>,
    /// What happens at the n-th `apply` (counted from 0, start-up included).
    pub script: Arc<Mutex<BTreeMap<usize, FakeEvent>>>,
    /// The loop's time of every watchdog toggle.
    pub watchdog: Arc<Mutex<Vec<u64>>>,
    /// The contact reads from this one on (counted from 0) fail.
    pub contacts_fail_from: Arc<AtomicUsize>,
    applies: Arc<AtomicUsize>,
    reads: Arc<AtomicUsize>,
    /// The loop's clock, for the times in the log.
    clock: super::clock::TimeReader,
}

impl FakeIo {
    /// A fake that stamps its log with `clock`.
    pub fn new(clock: super::clock::TimeReader) -> FakeIo {
        FakeIo {
            log: Arc::default(),
            contacts: Arc::new(Mutex::new(LOWER_FEET)),
            estop: Arc::default(),
            script: Arc::default(),
            watchdog: Arc::default(),
            contacts_fail_from: Arc::new(AtomicUsize::new(usize::MAX)),
            applies: Arc::default(),
            reads: Arc::default(),
            clock,
        }
    }

    /// At the `n`-th apply (from 0), `event`.
    pub fn at_apply(&self, n: usize, event: FakeEvent) {
        if let Ok(mut script) = self.script.lock() {
            script.insert(n, event);
        }
    }

    /// Every valve word applied so far.
    pub fn applied(&self) -> Vec<Applied> {
        self.log.lock().map(|log| log.clone()).unwrap_or_default()
    }

    /// Room for `n` more applies and toggles in the logs, so that logging
    /// allocates nothing (the allocation test's loop).
    pub fn reserve(&self, n: usize) {
        if let Ok(mut log) = self.log.lock() {
            log.reserve(n);
        }
        if let Ok(mut toggles) = self.watchdog.lock() {
            toggles.reserve(n);
        }
    }

    /// The loop's time of every watchdog toggle so far.
    pub fn toggles(&self) -> Vec<u64> {
        self.watchdog.lock().map(|w| w.clone()).unwrap_or_default()
    }

    /// The `n`-th contact read (from 0) and every one after it fail.
    pub fn fail_contacts_from(&self, n: usize) {
        self.contacts_fail_from.store(n, Ordering::SeqCst);
    }
}

impl RobotIo for FakeIo {
    fn apply(&mut self, valves: u32) -> Result<(), IoError> {
        let n = self.applies.fetch_add(1, Ordering::SeqCst);
        let event = self.script.lock().ok().and_then(|mut s| s.remove(&n));
        match event {
            Some(FakeEvent::Fail) => {
                return Err(IoError("the valve lines failed (injected)".to_owned()));
            }
            Some(FakeEvent::PressEstop) => self.estop.store(true, Ordering::SeqCst),
            None => {}
        }
        let time_ns = self.clock.now();
        if let Ok(mut log) = self.log.lock() {
            log.push(Applied { time_ns, valves });
        }
        Ok(())
    }

    fn contacts(&mut self) -> Result<u16, IoError> {
        let n = self.reads.fetch_add(1, Ordering::SeqCst);
        if n >= self.contacts_fail_from.load(Ordering::SeqCst) {
            return Err(IoError("the contact lines failed (injected)".to_owned()));
        }
        Ok(self.contacts.lock().map(|c| *c).unwrap_or(0))
    }

    fn estop(&mut self) -> Result<bool, IoError> {
        Ok(self.estop.load(Ordering::SeqCst))
    }

    fn toggle_watchdog(&mut self) -> Result<(), IoError> {
        let time_ns = self.clock.now();
        if let Ok(mut toggles) = self.watchdog.lock() {
            toggles.push(time_ns);
        }
        Ok(())
    }
}

/// Whether a valve word retracts every actuator.
pub fn retracts_all(valves: u32) -> bool {
    (0..nonaped_schemas::contract::ACTUATOR_COUNT)
        .all(|k| ValvePair::of(valves, k) == ValvePair::Pull)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retract_all_pulls_every_actuator_as_the_valve_pairs_say() {
        assert_eq!(RETRACT_ALL, ValvePair::Pull.everywhere());
        assert!(retracts_all(RETRACT_ALL));
        assert!(!retracts_all(0));
        assert_eq!(RETRACT_ALL, 0xAA_AAAA);
    }
}
