//! Running a generation's trials: in parallel where the robot can be
//! cloned, each on a robot (and world) of its own, and handed on in slot
//! order as soon as a trial and every one before it are done, so that a
//! record holds each trial the moment it can and a seed gives the same
//! record on any number of threads.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use nonaped_capture::robot::{Robot, RobotError};
use nonaped_schemas::contract::{Trial, ValveSchedule};

/// How a robot that runs one trial at a time (hardware) tries again: a
/// trial whose error is [`RobotError::retryable`] is run again up to
/// `limit` more times, and `failed` hears of every failed attempt (index,
/// attempt from 1, the error, whether it will be tried again).
pub(crate) struct Retries<'a, E> {
    pub limit: u32,
    pub failed: &'a mut FailedAttempt<'a, E>,
}

/// Hears of a failed attempt: index, attempt (from 1), error, retried.
pub(crate) type FailedAttempt<'a, E> =
    dyn FnMut(usize, u32, &RobotError, bool) -> Result<(), E> + 'a;

/// Runs a trial of every schedule on `robot` (on `pool` when it has more
/// than one thread and the robot can be cloned) and calls `done` with each
/// index and result in index order, as early as that order allows. An error
/// from `done` stops the trials not yet started and is returned. Trials run
/// one at a time are retried as `retries` says; the last error of a trial
/// that never succeeded goes to `done`. Once `halt` is set no trial starts
/// (nor another attempt): those running finish and go to `done` in order
/// up to the first one missing, and it returns.
pub(crate) fn run_in_order<E>(
    robot: &mut dyn Robot,
    schedules: &[ValveSchedule],
    pool: &rayon::ThreadPool,
    retries: Retries<'_, E>,
    halt: &AtomicBool,
    mut done: impl FnMut(usize, Result<Trial, RobotError>) -> Result<(), E>,
) -> Result<(), E> {
    let clones: Option<Vec<Box<dyn Robot>>> = if pool.current_num_threads() > 1 {
        schedules.iter().map(|_| robot.try_clone()).collect()
    } else {
        None
    };
    let Some(robots) = clones else {
        for (index, schedule) in schedules.iter().enumerate() {
            let mut attempt = 1;
            let result = loop {
                if halt.load(Ordering::SeqCst) {
                    return Ok(());
                }
                match robot.run_trial(schedule) {
                    Err(err) if err.retryable() => {
                        let again = attempt <= retries.limit;
                        (retries.failed)(index, attempt, &err, again)?;
                        if again && halt.load(Ordering::SeqCst) {
                            return Ok(());
                        }
                        if !again {
                            break Err(err);
                        }
                        attempt += 1;
                    }
                    other => break other,
                }
            };
            done(index, result)?;
        }
        return Ok(());
    };
    let stop = AtomicBool::new(false);
    let (sender, results) = mpsc::channel();
    pool.in_place_scope(|scope| {
        for (index, (mut robot, schedule)) in robots.into_iter().zip(schedules).enumerate() {
            let sender = sender.clone();
            let stop = &stop;
            // Spawned from outside the pool, the trials queue in index order.
            scope.spawn(move |_| {
                if !stop.load(Ordering::Relaxed) && !halt.load(Ordering::SeqCst) {
                    let _ = sender.send((index, robot.run_trial(schedule)));
                }
            });
        }
        drop(sender);
        // The reorder buffer: results that came before an earlier one.
        let mut waiting = BTreeMap::new();
        let mut next = 0;
        for (index, result) in results {
            waiting.insert(index, result);
            // After a halt, the trials after the first one not run are dropped.
            while let Some(result) = waiting.remove(&next) {
                if let Err(err) = done(next, result) {
                    stop.store(true, Ordering::Relaxed);
                    return Err(err);
                }
                next += 1;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use nonaped_schemas::contract::{Fitness, StepSample};
    use nonaped_schemas::proto;

    use super::*;

    /// A robot whose trial n takes longer the lower n is, so that trials
    /// finish out of order, and whose fitness is its schedule's first word.
    #[derive(Clone)]
    struct Staggered {
        started: Arc<Mutex<Vec<u32>>>,
    }

    fn no_retries<E>() -> Retries<'static, E> {
        Retries {
            limit: 0,
            failed: Box::leak(Box::new(|_: usize, _: u32, _: &RobotError, _: bool| Ok(()))),
        }
    }

    impl Robot for Staggered {
        fn kind(&self) -> proto::RobotKind {
            proto::RobotKind::Sim
        }
        fn fitness_kind(&self) -> proto::FitnessKind {
            proto::FitnessKind::ComDisplacementM
        }
        fn description(&self) -> proto::RobotDescription {
            proto::RobotDescription::default()
        }
        fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
            let n = schedule.steps()[0];
            self.started.lock().expect("lock").push(n);
            std::thread::sleep(std::time::Duration::from_millis(u64::from(8 - n) * 15));
            let sample = |step| StepSample {
                step,
                time_ns: 0,
                foot_contact: [false; 9],
                actuator_extension_m: [0.0; 12],
                center_of_mass_m: glam::DVec3::ZERO,
                marker_m: glam::DVec3::ZERO,
                body_poses: Vec::new(),
                sensed_feet: 0,
                contacts_missing: false,
                applied_valves: None,
                timing: None,
            };
            Ok(Trial {
                samples: vec![sample(0)],
                fitness: Fitness {
                    value: f64::from(n),
                    kind: proto::FitnessKind::ComDisplacementM,
                    displacement_m: None,
                    marker_displacement_m: None,
                    settled_marker_displacement_m: None,
                },
                evidence: None,
            })
        }
        fn try_clone(&self) -> Option<Box<dyn Robot>> {
            Some(Box::new(self.clone()))
        }
    }

    fn schedules() -> Vec<ValveSchedule> {
        (0..8)
            .map(|n| ValveSchedule::constant(n).expect("valid"))
            .collect()
    }

    #[test]
    fn results_come_in_slot_order_however_the_trials_finish() {
        for threads in [1, 2, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let mut robot = Staggered {
                started: Arc::default(),
            };
            let mut order = Vec::new();
            run_in_order::<()>(
                &mut robot,
                &schedules(),
                &pool,
                no_retries(),
                &AtomicBool::new(false),
                |index, result| {
                    let fitness = result.expect("trial").fitness.value;
                    order.push((index, fitness));
                    Ok(())
                },
            )
            .expect("runs");
            let expected: Vec<(usize, f64)> = (0..8).map(|n| (n, n as f64)).collect();
            assert_eq!(order, expected, "{threads} threads");
        }
    }

    #[test]
    fn an_error_stops_the_trials_not_yet_started() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        let started = Arc::new(Mutex::new(Vec::new()));
        let mut robot = Staggered {
            started: started.clone(),
        };
        let result = run_in_order(
            &mut robot,
            &schedules(),
            &pool,
            no_retries(),
            &AtomicBool::new(false),
            |index, _| if index == 0 { Err("disk full") } else { Ok(()) },
        );
        assert_eq!(result, Err("disk full"));
        // Trial 0 is the slowest: both threads are busy with 0 and 1 when
        // it ends, at most one more starts before the stop is seen.
        let started = started.lock().expect("lock").len();
        assert!(started < 8, "{started} trials started after the error");
    }

    #[test]
    fn a_halt_lets_the_running_trials_finish_and_starts_no_other() {
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let started = Arc::new(Mutex::new(Vec::new()));
            let mut robot = Staggered {
                started: started.clone(),
            };
            let halt = AtomicBool::new(false);
            let mut done = Vec::new();
            run_in_order::<()>(
                &mut robot,
                &schedules(),
                &pool,
                no_retries(),
                &halt,
                |index, result| {
                    assert!(result.is_ok());
                    done.push(index);
                    if index == 2 {
                        halt.store(true, Ordering::SeqCst);
                    }
                    Ok(())
                },
            )
            .expect("runs");
            let started = started.lock().expect("lock").len();
            // Handed on in order, no gap: 0, 1, 2 and those that had
            // started (trials finish out of order: some may be done already).
            assert_eq!(
                done,
                (0..done.len()).collect::<Vec<_>>(),
                "{threads} threads"
            );
            assert!(done.len() >= 3 && done.len() <= started, "{done:?}");
            // The last two would start 45 ms after the halt, at the earliest.
            assert!(started < 8, "{started} trials started, {threads} threads");
            if threads == 1 {
                assert_eq!(done, [0, 1, 2]);
                assert_eq!(started, 3);
            }
        }
    }
}
