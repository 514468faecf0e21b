//! The faults the emulator (and the tests) inject into the control loop,
//! kept out of the loop itself: a [`RobotIo`] and a [`Clock`] around the
//! real ones that stall, drop contact readings or panic at a given step of
//! a given trial, as ros2_control keeps its mock components apart from the
//! controllers. The loop tells its I/O which step it is at
//! ([`RobotIo::begin_step`]); nothing else in it knows of faults.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::daemon::clock::{Clock, TimeReader};
use crate::daemon::io::{IoError, RobotIo};

/// A fault in trial `trial` (the daemon's count, from 1, retries included).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopFault {
    /// The loop stops for `ns` at step `step`, after its deadline.
    Stall { trial: u64, step: u32, ns: u64 },
    /// No contact readings from step `step` for `steps` steps.
    DropContacts { trial: u64, step: u32, steps: u32 },
    /// The loop's thread panics at step `step`, after applying its word.
    Panic { trial: u64, step: u32 },
}

/// Where the loop is: shared by the faulty I/O (which the loop tells) and
/// the faulty clock (which stalls by it).
#[derive(Debug, Default)]
struct At {
    /// trial << 32 | step, of the step begun last.
    now: AtomicU64,
    /// The panic has happened (it happens once: the retract on unwinding
    /// goes through the same I/O).
    panicked: AtomicBool,
    /// The step last stalled (a stall happens once, at the step's first
    /// sleep).
    stalled: AtomicU64,
}

impl At {
    fn get(&self) -> (u64, u32) {
        let at = self.now.load(Ordering::SeqCst);
        (at >> 32, at as u32)
    }
}

/// The faults of a run, for a [`FaultyIo`] and a [`FaultyClock`] made
/// together.
#[derive(Debug, Clone, Default)]
pub struct Faults {
    faults: Arc<Vec<LoopFault>>,
    at: Arc<At>,
}

impl Faults {
    pub fn new(faults: Vec<LoopFault>) -> Faults {
        Faults {
            faults: Arc::new(faults),
            at: Arc::default(),
        }
    }

    /// `io` with these faults.
    pub fn io<I: RobotIo>(&self, io: I) -> FaultyIo<I> {
        FaultyIo {
            inner: io,
            faults: self.clone(),
        }
    }

    /// `clock` with these faults.
    pub fn clock<C: Clock>(&self, clock: C) -> FaultyClock<C> {
        FaultyClock {
            inner: clock,
            faults: self.clone(),
        }
    }

    fn stall_now(&self) -> Option<u64> {
        let (trial, step) = self.at.get();
        let ns = self.faults.iter().find_map(|f| match *f {
            LoopFault::Stall {
                trial: t,
                step: s,
                ns,
            } if t == trial && s == step => Some(ns),
            _ => None,
        })?;
        let key = self.at.now.load(Ordering::SeqCst);
        (self.at.stalled.swap(key, Ordering::SeqCst) != key).then_some(ns)
    }

    /// The contacts read at step k's deadline end step k − 1: its reading
    /// is the one dropped.
    fn contacts_dropped_now(&self) -> bool {
        let (trial, begun) = self.at.get();
        let Some(step) = begun.checked_sub(1) else {
            return false;
        };
        self.faults.iter().any(|f| match *f {
            LoopFault::DropContacts {
                trial: t,
                step: s,
                steps,
            } => t == trial && (s..s.saturating_add(steps)).contains(&step),
            LoopFault::Stall { .. } | LoopFault::Panic { .. } => false,
        })
    }

    fn panics_now(&self) -> bool {
        let (trial, step) = self.at.get();
        self.faults.iter().any(
            |f| matches!(*f, LoopFault::Panic { trial: t, step: s } if t == trial && s == step),
        ) && !self.at.panicked.swap(true, Ordering::SeqCst)
    }
}

/// The robot's lines with faults: contact readings dropped, a panic after
/// a word is applied.
#[derive(Debug)]
pub struct FaultyIo<I> {
    inner: I,
    faults: Faults,
}

impl<I: RobotIo> RobotIo for FaultyIo<I> {
    fn apply(&mut self, valves: u32) -> Result<(), IoError> {
        self.inner.apply(valves)?;
        if self.faults.panics_now() {
            let (trial, step) = self.faults.at.get();
            panic!("injected fault: panic at step {step} of trial {trial}");
        }
        Ok(())
    }

    fn contacts(&mut self) -> Result<u16, IoError> {
        self.inner.contacts()
    }

    fn try_contacts(&mut self) -> Result<Option<u16>, IoError> {
        if self.faults.contacts_dropped_now() {
            return Ok(None);
        }
        self.inner.try_contacts()
    }

    fn estop(&mut self) -> Result<bool, IoError> {
        self.inner.estop()
    }

    fn toggle_watchdog(&mut self) -> Result<(), IoError> {
        self.inner.toggle_watchdog()
    }

    fn sensed_feet(&self) -> u16 {
        self.inner.sensed_feet()
    }

    fn begin_step(&mut self, trial: u64, step: u32) {
        self.faults
            .at
            .now
            .store(trial << 32 | u64::from(step), Ordering::SeqCst);
        self.inner.begin_step(trial, step);
    }
}

/// The loop's clock with faults: a stall is a sleep that overshoots the
/// step's deadline.
#[derive(Debug)]
pub struct FaultyClock<C> {
    inner: C,
    faults: Faults,
}

impl<C: Clock> Clock for FaultyClock<C> {
    fn now_ns(&self) -> u64 {
        self.inner.now_ns()
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        self.inner.sleep_until(deadline_ns);
        if let Some(ns) = self.faults.stall_now() {
            let late = self.inner.now_ns() + ns;
            self.inner.sleep_until(late);
        }
    }

    fn wall_ns(&self, time_ns: u64) -> u64 {
        self.inner.wall_ns(time_ns)
    }

    fn link_ns(&self) -> u64 {
        self.inner.link_ns()
    }

    fn link_clock(&self) -> TimeReader {
        self.inner.link_clock()
    }

    fn resync_wall(&mut self) {
        self.inner.resync_wall();
    }
}
