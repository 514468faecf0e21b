//! `capture check`: bring-up of a robot's wiring. Each valve is opened in
//! turn for a while, with the contact inputs and the e-stop shown live.
//!
//! It is as safe as the daemon: the lines are held in a guard that
//! retracts every actuator however the check ends, and it stops, retracted,
//! when the e-stop input is pressed, when it is told to stop (Ctrl-C or a
//! signal) and on any I/O error. The watchdog output flips at every poll,
//! so a supply relay on it stays on while the check runs.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nonaped_schemas::contract::{FOOT_NAMES, VALVE_COUNT};

use super::io::{IoError, RetractOnDrop, RobotIo};

/// What the check does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckPlan {
    /// How long each valve stays open.
    pub hold: Duration,
    /// Cycles through the valves; 0 repeats until stopped.
    pub rounds: u32,
    /// How often the inputs are read and the watchdog flipped.
    pub poll: Duration,
}

impl CheckPlan {
    pub fn new(hold: Duration, rounds: u32) -> CheckPlan {
        CheckPlan {
            hold,
            rounds,
            poll: Duration::from_millis(25),
        }
    }
}

/// How a check ended (every actuator retracted in each case).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckEnd {
    /// Every round went through.
    Done,
    /// The e-stop input was pressed while valve `valve` (from 1) was open.
    EStop { valve: usize },
    /// It was told to stop while valve `valve` (from 1) was open.
    Stopped { valve: usize },
}

/// A check the lines ended: the guard has retracted (or says it could not).
#[derive(Debug, thiserror::Error)]
#[error("valve {valve} open: {source}; every actuator retracted")]
pub struct CheckError {
    pub valve: usize,
    pub source: IoError,
}

/// Runs `plan` on `io`, telling each poll's state to `show`, until it is
/// done, the e-stop is pressed, `stop` is set or the lines fail.
pub fn run<I: RobotIo>(
    io: I,
    plan: CheckPlan,
    stop: &AtomicBool,
    mut show: impl FnMut(&str),
) -> Result<CheckEnd, CheckError> {
    let mut io = RetractOnDrop::new(io);
    let failed = |valve| move |source| CheckError { valve, source };
    io.retract().map_err(failed(0))?;
    let mut round = 0;
    while plan.rounds == 0 || round < plan.rounds {
        round += 1;
        for valve in 0..VALVE_COUNT {
            let number = valve + 1;
            let actuator = valve / 2 + 1;
            let role = if valve % 2 == 0 { "extend" } else { "retract" };
            let opened = Instant::now();
            io.apply(1 << valve).map_err(failed(number))?;
            loop {
                io.toggle_watchdog().map_err(failed(number))?;
                let contacts = io.contacts().map_err(failed(number))?;
                let pressed = io.estop().map_err(failed(number))?;
                let feet: String = FOOT_NAMES[..6]
                    .iter()
                    .enumerate()
                    .map(|(i, name)| {
                        let on = if contacts >> i & 1 == 1 { "on " } else { "off" };
                        format!("{name}:{on} ")
                    })
                    .collect();
                let estop = if pressed { "E-STOP PRESSED" } else { "" };
                show(&format!(
                    "valve {number:2} (actuator {actuator:2} {role:7}) open | {feet}{estop}"
                ));
                if pressed {
                    io.retract().map_err(failed(number))?;
                    return Ok(CheckEnd::EStop { valve: number });
                }
                if stop.load(Ordering::SeqCst) {
                    io.retract().map_err(failed(number))?;
                    return Ok(CheckEnd::Stopped { valve: number });
                }
                if opened.elapsed() >= plan.hold {
                    break;
                }
                std::thread::sleep(plan.poll.min(plan.hold.saturating_sub(opened.elapsed())));
            }
            io.retract().map_err(failed(number))?;
        }
    }
    Ok(CheckEnd::Done)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::daemon::clock::VirtualClock;
    use crate::daemon::io::{FakeEvent, FakeIo, RETRACT_ALL, retracts_all};

    fn fake() -> FakeIo {
        FakeIo::new(VirtualClock::new().reader())
    }

    fn quick(rounds: u32) -> CheckPlan {
        CheckPlan {
            hold: Duration::from_millis(3),
            rounds,
            poll: Duration::from_millis(1),
        }
    }

    fn words(io: &FakeIo) -> Vec<u32> {
        io.applied().iter().map(|a| a.valves).collect()
    }

    #[test]
    fn a_round_opens_each_valve_alone_between_retracts() {
        let io = fake();
        let mut shown = Vec::new();
        let end = run(io.clone(), quick(1), &AtomicBool::new(false), |s| {
            shown.push(s.to_owned())
        });
        assert_eq!(end.expect("no error"), CheckEnd::Done);
        let words = words(&io);
        // Retract, then (valve, retract) 24 times, then the guard's retract.
        assert_eq!(words.len(), 1 + 2 * VALVE_COUNT + 1);
        for valve in 0..VALVE_COUNT {
            assert_eq!(words[1 + 2 * valve], 1 << valve, "valve {}", valve + 1);
            assert_eq!(words[2 + 2 * valve], RETRACT_ALL);
        }
        assert!(shown[0].starts_with("valve  1 (actuator  1 extend ) open | LF:on "));
        assert!(
            shown
                .iter()
                .any(|s| s.starts_with("valve 24 (actuator 12 retract)"))
        );
        assert!(!io.toggles().is_empty());
    }

    #[test]
    fn the_estop_stops_it_retracted() {
        let io = fake();
        // Apply 0 is the first retract, apply 5 opens valve 3.
        io.at_apply(5, FakeEvent::PressEstop);
        let end = run(io.clone(), quick(0), &AtomicBool::new(false), |_| {});
        assert_eq!(end.expect("no error"), CheckEnd::EStop { valve: 3 });
        let words = words(&io);
        assert_eq!(words[words.len() - 3], 1 << 2);
        assert!(words[words.len() - 2..].iter().all(|&w| retracts_all(w)));
    }

    #[test]
    fn being_told_to_stop_ends_it_retracted() {
        let io = fake();
        let stop = Arc::new(AtomicBool::new(false));
        let setter = Arc::clone(&stop);
        let mut polls = 0;
        let end = run(io.clone(), quick(0), &stop, |_| {
            polls += 1;
            if polls == 10 {
                setter.store(true, Ordering::SeqCst);
            }
        });
        assert!(matches!(end, Ok(CheckEnd::Stopped { .. })), "{end:?}");
        let words = words(&io);
        assert!(!retracts_all(words[words.len() - 3]), "a valve was open");
        assert!(retracts_all(*words.last().expect("words")));
    }

    #[test]
    fn an_io_error_ends_it_retracted() {
        // A valve word that fails: valve 2's (apply 3).
        let io = fake();
        io.at_apply(3, FakeEvent::Fail);
        let err = run(io.clone(), quick(1), &AtomicBool::new(false), |_| {}).expect_err("fails");
        assert_eq!(err.valve, 2);
        assert!(err.to_string().contains("injected"), "{err}");
        assert!(retracts_all(*words(&io).last().expect("words")));
        // A contact read that fails while valve 1 is open.
        let io = fake();
        io.fail_contacts_from(0);
        let err = run(io.clone(), quick(1), &AtomicBool::new(false), |_| {}).expect_err("fails");
        assert_eq!(err.valve, 1);
        let words = words(&io);
        assert_eq!(words, vec![RETRACT_ALL, 1, RETRACT_ALL]);
    }
}
