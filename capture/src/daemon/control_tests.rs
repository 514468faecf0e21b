//! The control loop's tests: on the fake I/O and a virtual clock (or the
//! real one where timing is the point), with the emulator's faults.
use super::*;
use crate::daemon::clock::VirtualClock;
use crate::daemon::io::{FakeIo, retracts_all};
use crate::faults::LoopFault;

/// The loop with no heartbeat timeout (on the virtual clock, time runs
/// far ahead of any test's heartbeats).
fn patient() -> LoopConfig {
    LoopConfig {
        heartbeat_timeout_ns: u64::MAX,
        ..LoopConfig::default()
    }
}

fn start(config: LoopConfig) -> (Controller, FakeIo, VirtualClock) {
    start_faulty(config, Vec::new())
}

/// The loop on the fake I/O and a virtual clock, with the emulator's
/// `faults` injected through them.
fn start_faulty(config: LoopConfig, faults: Vec<LoopFault>) -> (Controller, FakeIo, VirtualClock) {
    let clock = VirtualClock::new();
    let io = FakeIo::new(clock.reader());
    let faults = crate::faults::Faults::new(faults);
    let controller = Controller::spawn(faults.io(io.clone()), faults.clock(clock.clone()), config)
        .expect("the loop starts");
    (controller, io, clock)
}

/// Runs a trial and collects its events; `before` is done to its link
/// before the loop has it.
fn trial(
    controller: &Controller,
    clock: &VirtualClock,
    valves: Vec<u32>,
    before: impl FnOnce(&LinkWatch),
) -> Vec<LoopEvent> {
    let watch = Arc::new(LinkWatch::new(clock.reader()));
    before(&watch);
    let (events, received) = Controller::event_queue(valves.len());
    controller
        .run_trial(TrialJob {
            trial_id: 7,
            valves,
            watch: Arc::clone(&watch),
            sink: Box::new(events),
        })
        .expect("queued");
    let mut out = Vec::new();
    while let Ok(event) = received.recv() {
        let done = matches!(event, LoopEvent::Outcome(_) | LoopEvent::Refused(_));
        out.push(event);
        if done {
            break;
        }
    }
    out
}

fn outcome(events: &[LoopEvent]) -> &proto::TrialOutcome {
    match events.last() {
        Some(LoopEvent::Outcome(outcome)) => outcome,
        other => panic!("no outcome: {other:?}"),
    }
}

fn steps(events: &[LoopEvent]) -> Vec<&proto::StepReport> {
    events
        .iter()
        .filter_map(|e| match e {
            LoopEvent::Step(s) => Some(s),
            _ => None,
        })
        .collect()
}

fn schedule() -> Vec<u32> {
    (0..TRIAL_STEPS).map(|k| (k * 7919) & 0xFF_FFFF).collect()
}

#[test]
fn a_trial_applies_its_schedule_on_time_between_two_retracts() {
    let (mut controller, io, clock) = start(patient());
    let schedule = schedule();
    let events = trial(&controller, &clock, schedule.clone(), |w| w.beat());
    let done = outcome(&events);
    assert!(done.completed, "{done:?}");
    assert_eq!(done.steps, TRIAL_STEPS);
    let reports = steps(&events);
    assert_eq!(reports.len(), TRIAL_STEPS as usize);
    // What it reports is what it applied, step by step.
    let applied = io.applied();
    let words: Vec<u32> = applied.iter().map(|a| a.valves).collect();
    // Start-up retract, pre-trial retract, the schedule, post-trial retract.
    assert!(retracts_all(words[0]) && retracts_all(words[1]));
    assert_eq!(&words[2..2 + schedule.len()], &schedule[..]);
    assert!(retracts_all(*words.last().expect("words")));
    assert_eq!(words.len(), schedule.len() + 3);
    for (report, (applied, scheduled)) in reports.iter().zip(applied[2..].iter().zip(&schedule)) {
        assert_eq!(report.valves, *scheduled);
        assert_eq!(applied.valves, *scheduled);
    }
    // 25 ms apart on the loop's clock, from one step after the retract.
    let t0 = applied[2].time_ns;
    assert_eq!(t0 - applied[1].time_ns, CONTROL_STEP_NS);
    for (k, a) in applied[2..2 + schedule.len()].iter().enumerate() {
        assert_eq!(a.time_ns, t0 + k as u64 * CONTROL_STEP_NS);
    }
    assert_eq!(reports[209].time_ns, 210 * CONTROL_STEP_NS);
    assert!(
        reports
            .iter()
            .all(|r| r.lateness_ns == 0 && r.contacts == 0b11_1111)
    );
    controller.shutdown();
}

#[test]
fn silent_heartbeats_abort_within_the_timeout_and_are_reported_once() {
    // No settling: the virtual clock would run it past the timeout.
    let (mut controller, io, clock) = start(LoopConfig {
        settle_ns: 0,
        ..LoopConfig::default()
    });
    // No heartbeat at all: 100 ms is four steps.
    let events = trial(&controller, &clock, schedule(), |_| {});
    let done = outcome(&events);
    assert!(!done.completed);
    assert_eq!(done.reason, AbortReason::HeartbeatLost as i32);
    let applied = io.applied();
    let last = applied.last().expect("applied");
    assert!(retracts_all(last.valves));
    // Started at t0 - 1 step (the watch's birth); retracted at most
    // one step after the timeout.
    let first = applied[2].time_ns;
    assert!(
        last.time_ns - first <= 100_000_000 + CONTROL_STEP_NS,
        "retracted {} ms after the first step",
        (last.time_ns - first) / 1_000_000
    );
    let abort = controller
        .take_last_abort()
        .expect("kept for the next client");
    assert_eq!(abort.reason, AbortReason::HeartbeatLost as i32);
    assert!(controller.take_last_abort().is_none());
    // Not latched: the next trial runs.
    let config_ok = trial(&controller, &clock, vec![0; 3], |w| w.beat());
    assert!(outcome(&config_ok).completed);
    controller.shutdown();
}

#[test]
fn the_robot_rests_retracted_before_the_outcome_and_a_silent_host_then_costs_nothing() {
    let (mut controller, io, clock) = start(patient());
    let toggles = io.toggles().len();
    let events = trial(&controller, &clock, vec![0x55_5555; 4], |w| w.beat());
    let done = outcome(&events);
    assert!(done.completed, "{done:?}");
    // 500 ms: 20 steps of rest, a toggle each, after the final retract.
    assert_eq!(done.settled_unix_ns - done.end_unix_ns, 500_000_000);
    let applied = io.applied();
    assert!(retracts_all(applied.last().expect("words").valves));
    assert_eq!(applied.len(), 2 + 4 + 1, "nothing moves while it rests");
    let toggles = &io.toggles()[toggles..];
    assert_eq!(toggles.len(), 4 + 20);
    // (The last step's toggle is one step before the retract.)
    assert_eq!(toggles[23] - toggles[3], 21 * CONTROL_STEP_NS);
    controller.shutdown();
    // The steps are done: a host silent (its 100 ms long past on the
    // virtual clock) or a link lost while the robot rests costs nothing,
    // the outcome is kept for LastTrial.
    let (mut controller, _io, clock) = start(LoopConfig::default());
    let events = trial(&controller, &clock, vec![0; 3], |w| w.beat());
    let done = outcome(&events);
    assert!(done.completed, "{done:?}");
    assert_eq!(done.settled_unix_ns - done.end_unix_ns, 500_000_000);
    controller.shutdown();
}

#[test]
fn a_lost_link_aborts_and_retracts_at_the_next_step() {
    let (mut controller, io, clock) = start(patient());
    let events = trial(&controller, &clock, schedule(), |watch| watch.lose());
    let done = outcome(&events);
    assert_eq!(done.reason, AbortReason::LinkLost as i32);
    assert!(done.steps < 3, "{} steps ran", done.steps);
    assert!(retracts_all(io.applied().last().expect("applied").valves));
    controller.shutdown();
}

#[test]
fn the_estop_input_latches_until_reset_and_nothing_moves_meanwhile() {
    let (mut controller, io, clock) = start(patient());
    // Pressed as the trial's step 5 is applied (start-up and the
    // pre-trial retract are applies 0 and 1).
    io.at_apply(7, crate::daemon::io::FakeEvent::PressEstop);
    let events = trial(&controller, &clock, schedule(), |_| {});
    assert_eq!(steps(&events).len(), 6);
    let done = outcome(&events);
    assert_eq!(done.reason, AbortReason::EstopInput as i32);
    assert!(retracts_all(io.applied().last().expect("applied").valves));
    // Refused, and no valve moves, while latched.
    let before = io.applied().len();
    let refused = trial(&controller, &clock, schedule(), |_| {});
    assert!(
        matches!(refused.as_slice(), [LoopEvent::Refused(why)] if why.detail.contains("ESTOP_INPUT") && why.reason() == proto::RefusalReason::FaultLatched)
    );
    assert_eq!(io.applied().len(), before);
    // Reset is refused while the input is pressed, then works.
    assert!(
        controller
            .reset()
            .expect_err("pressed")
            .contains("still pressed")
    );
    io.estop.store(false, Ordering::SeqCst);
    controller.reset().expect("reset");
    assert!(outcome(&trial(&controller, &clock, vec![1; 4], |w| w.beat())).completed);
    controller.shutdown();
    assert!(retracts_all(io.applied().last().expect("applied").valves));
}

#[test]
fn a_panic_in_the_loop_retracts_as_it_unwinds_and_the_controller_refuses_everything_after() {
    let (mut controller, io, clock) =
        start_faulty(patient(), vec![LoopFault::Panic { trial: 1, step: 50 }]);
    let schedule = schedule();
    let events = trial(&controller, &clock, schedule.clone(), |w| w.beat());
    // Words 0 to 50 applied, step 49's report the last (step 50's
    // contacts were never read), and no outcome: the queue's sender
    // went with the thread.
    assert!(matches!(events.first(), Some(LoopEvent::Started(_))));
    let reports = steps(&events);
    assert_eq!(reports.len(), 50);
    assert!(matches!(events.last(), Some(LoopEvent::Step(s)) if s.step == 49));
    // (The queue closes as the unwinding starts; the controller knows
    // of the death once it is over.)
    let why = (0..1000)
        .find_map(|_| {
            std::thread::sleep(std::time::Duration::from_millis(1));
            controller.died()
        })
        .expect("the controller knows its loop died");
    assert!(why.contains("injected fault: panic at step 50"), "{why}");
    let applied = io.applied();
    let last = applied.last().expect("words applied");
    assert!(retracts_all(last.valves), "last word {:#08x}", last.valves);
    assert_eq!(applied[applied.len() - 2].valves, schedule[50]);
    let status = controller.status();
    assert_eq!(status.state, proto::ControllerState::Faulted as i32);
    assert_eq!(
        status.faults.last().map(|f| f.reason),
        Some(AbortReason::LoopDied as i32)
    );
    assert!(controller.estop("after").is_err());
    assert!(controller.retract().is_err());
    let (events, _) = Controller::event_queue(1);
    let refused = controller.run_trial(TrialJob {
        trial_id: 8,
        valves: vec![0],
        watch: Arc::new(LinkWatch::new(clock.reader())),
        sink: Box::new(events),
    });
    assert!(refused.is_err_and(|why| why.contains("panicked")));
    assert_eq!(io.applied().len(), applied.len(), "nothing moved after");
    controller.shutdown();
}

/// Waits (up to 10 s, doing `meanwhile` every 5 ms) until the watchdog
/// has flipped 5 times since `since`, and checks that it flipped no more
/// often than once a step of real time: the toggles of an idle loop are
/// counted, not timed (the virtual clock stands still). A loaded machine
/// may hold the loop back (3 toggles in 300 ms beside a CI run), never
/// make it flip faster.
fn flips_once_a_step_of_real_time(
    io: &FakeIo,
    since: std::time::Instant,
    meanwhile: &mut dyn FnMut(),
) {
    let deadline = since + std::time::Duration::from_secs(10);
    while io.toggles().len() < 5 {
        assert!(
            std::time::Instant::now() < deadline,
            "{} toggles in 10 s",
            io.toggles().len()
        );
        meanwhile();
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let n = io.toggles().len() as u128;
    let steps = since.elapsed().as_nanos() / u128::from(CONTROL_STEP_NS);
    assert!(n <= steps + 2, "{n} toggles in {steps} steps of real time");
}

#[test]
fn the_watchdog_flips_every_step_and_stops_when_the_loop_dies() {
    let started = std::time::Instant::now();
    let (mut controller, io, clock) = start_faulty(
        patient(),
        vec![LoopFault::Panic {
            trial: 1,
            step: 100,
        }],
    );
    // Idle: once a step of real time.
    flips_once_a_step_of_real_time(&io, started, &mut || {});
    // A trial: one toggle per step, 25 ms apart on the loop's clock,
    // each right after its word.
    let before = io.toggles().len();
    let _ = trial(&controller, &clock, schedule(), |w| w.beat());
    let _ = (0..1000).find_map(|_| {
        std::thread::sleep(std::time::Duration::from_millis(1));
        controller.died()
    });
    let toggles = io.toggles();
    let in_trial = &toggles[before..];
    // Steps 0 to 99 flipped it; the loop died right after step 100's word.
    assert_eq!(in_trial.len(), 100, "steps 0 to 99 flipped it");
    let applied = io.applied();
    let first = applied[2].time_ns;
    for (k, &t) in in_trial.iter().enumerate() {
        assert_eq!(t, first + k as u64 * CONTROL_STEP_NS, "toggle {k}");
    }
    // Dead: not one toggle more.
    std::thread::sleep(std::time::Duration::from_millis(200));
    assert_eq!(io.toggles().len(), toggles.len());
    controller.shutdown();
}

#[test]
fn the_watchdog_flips_while_commands_keep_coming() {
    let started = std::time::Instant::now();
    let (mut controller, io, _clock) = start(patient());
    flips_once_a_step_of_real_time(&io, started, &mut || {
        controller.retract().expect("retracts");
    });
    controller.shutdown();
}

#[test]
fn shutdown_during_a_trial_aborts_it_at_the_next_step_and_returns() {
    // On the real clock (a virtual one would finish the trial first),
    // with 5 ms steps whose lateness is never a fault (the test
    // machine is busy), and the longest trial the loop takes: 10.5 s, so
    // that the shutdown lands in it even when this thread is held back a
    // second (a 1 s trial once ran to its end, late, on a loaded machine).
    let clock = crate::daemon::clock::MonotonicClock::new();
    let io = FakeIo::new(clock.link_clock());
    let steps = 10 * TRIAL_STEPS;
    let mut controller = Controller::spawn(
        io.clone(),
        clock,
        LoopConfig {
            step_ns: 5_000_000,
            late_threshold_ns: 1_000_000_000,
            max_late_ns: 1_000_000_000,
            max_trial_steps: steps,
            ..patient()
        },
    )
    .expect("the loop starts");
    let watch = controller.watch();
    let (events, received) = Controller::event_queue(steps as usize);
    controller
        .run_trial(TrialJob {
            trial_id: 3,
            valves: (0..steps).map(|k| (k * 7919) & 0xFF_FFFF).collect(),
            watch,
            sink: Box::new(events),
        })
        .expect("queued");
    // Some steps in, then stopped from another thread.
    let mut seen = Vec::new();
    while seen.len() < 20 {
        seen.push(
            received
                .recv()
                .unwrap_or_else(|_| panic!("no event after {seen:?}")),
        );
    }
    controller.shutdown();
    seen.extend(received.iter());
    let done = outcome(&seen);
    assert!(!done.completed);
    assert_eq!(done.reason, AbortReason::Shutdown as i32, "{done:?}");
    assert!(done.steps < steps);
    let last = io.applied().last().expect("applied").valves;
    assert!(retracts_all(last));
}

#[test]
fn an_estop_command_latches_and_a_schedule_too_long_is_refused_before_any_valve_moves() {
    let (mut controller, io, clock) = start(LoopConfig::default());
    let before = io.applied().len();
    let refused = trial(&controller, &clock, vec![0; 211], |_| {});
    assert!(
        matches!(refused.as_slice(), [LoopEvent::Refused(why)] if why.detail.contains("211 steps") && why.reason() == proto::RefusalReason::BadSchedule)
    );
    let empty = trial(&controller, &clock, Vec::new(), |_| {});
    assert!(matches!(empty.as_slice(), [LoopEvent::Refused(_)]));
    assert_eq!(io.applied().len(), before);
    controller.estop("test").expect("the loop takes it");
    // The status shows the fault once the loop has taken the command.
    let faulted = (0..1000).find_map(|_| {
        std::thread::sleep(std::time::Duration::from_millis(1));
        let status = controller.status();
        (status.state == proto::ControllerState::Faulted as i32).then_some(status)
    });
    let status = faulted.expect("faulted");
    assert_eq!(status.faults[0].reason, AbortReason::EstopCommand as i32);
    assert!(retracts_all(status.valves));
    controller.shutdown();
}

#[test]
fn steps_late_beyond_the_threshold_are_misses_and_too_many_raise_a_fault() {
    // 10 ms late at each of steps 20 to 25: a miss each (over 5 ms),
    // none late enough to skip.
    let faults = (20..26)
        .map(|step| LoopFault::Stall {
            trial: 1,
            step,
            ns: 10_000_000,
        })
        .collect();
    let (mut controller, io, clock) = start_faulty(patient(), faults);
    let events = trial(&controller, &clock, schedule(), |w| w.beat());
    let done = outcome(&events);
    assert_eq!(done.reason, AbortReason::MissedSteps as i32, "{done:?}");
    // Five misses in the window is one more than allowed: the fifth
    // (step 24) was applied, and reported, then the trial ended.
    assert_eq!(done.late_steps, 5);
    assert_eq!(done.steps, 25);
    let reports = steps(&events);
    assert_eq!(reports.len(), 25);
    assert!(reports[20..].iter().all(|r| r.lateness_ns == 10_000_000));
    assert!(reports[24].contacts_missing);
    assert!(retracts_all(io.applied().last().expect("applied").valves));
    let status = controller.status();
    assert!(status.timing.expect("timing").late_steps >= 5);
    // Latched.
    let refused = trial(&controller, &clock, vec![0; 3], |_| {});
    assert!(matches!(refused.as_slice(), [LoopEvent::Refused(_)]));
    controller.shutdown();
}

#[test]
fn after_a_stall_the_loop_skips_to_the_clocks_slot_and_the_trial_is_late() {
    let (mut controller, io, clock) = start_faulty(
        patient(),
        vec![LoopFault::Stall {
            trial: 1,
            step: 20,
            ns: 60_000_000,
        }],
    );
    let schedule = schedule();
    let events = trial(&controller, &clock, schedule.clone(), |w| w.beat());
    let done = outcome(&events);
    // Ran to the end, but not as the genome says: never a fitness.
    assert!(!done.completed);
    assert_eq!(done.reason, AbortReason::Late as i32, "{done:?}");
    // At step 20's deadline the clock was 10 ms into step 22's slot:
    // 20, 21 and 22 skipped, the loop back on time at step 23.
    assert_eq!(done.skipped_steps, 3);
    assert_eq!(done.steps, TRIAL_STEPS - 3);
    assert!(
        done.detail.contains("steps 20 to 22 skipped"),
        "{}",
        done.detail
    );
    // Every step reported once, in order, the skipped ones marked.
    let reports = steps(&events);
    assert_eq!(reports.len(), TRIAL_STEPS as usize);
    assert!(reports.iter().enumerate().all(|(k, r)| r.step == k as u32));
    let skipped: Vec<u32> = reports
        .iter()
        .filter(|r| r.skipped)
        .map(|r| r.step)
        .collect();
    assert_eq!(skipped, vec![20, 21, 22]);
    assert!(reports[20..23].iter().all(|r| r.contacts_missing));
    let lateness: Vec<i64> = reports[20..23].iter().map(|r| r.lateness_ns).collect();
    assert_eq!(lateness, vec![60_000_000, 35_000_000, 10_000_000]);
    assert!(
        reports[23..]
            .iter()
            .all(|r| r.lateness_ns == 0 && !r.skipped)
    );
    // No burst: no two words applied closer than 20 ms, and the phase
    // never drifts (step k at t0 + k·25 ms from step 23 on).
    let applied = io.applied();
    let trial_words = &applied[2..2 + TRIAL_STEPS as usize - 3];
    for pair in trial_words.windows(2) {
        assert!(
            pair[1].time_ns - pair[0].time_ns >= 20_000_000,
            "words {} ms apart",
            (pair[1].time_ns - pair[0].time_ns) as f64 / 1e6
        );
    }
    let words: Vec<u32> = trial_words.iter().map(|a| a.valves).collect();
    let expected: Vec<u32> = schedule
        .iter()
        .enumerate()
        .filter(|&(k, _)| !(20..23).contains(&k))
        .map(|(_, &w)| w)
        .collect();
    assert_eq!(words, expected);
    let t0 = applied[2].time_ns;
    assert_eq!(applied[2 + 20].time_ns, t0 + 23 * CONTROL_STEP_NS);
    // Not latched: the next trial runs.
    let next = trial(&controller, &clock, vec![0; 3], |w| w.beat());
    assert!(outcome(&next).completed);
    controller.shutdown();
}

#[test]
fn a_miss_threshold_longer_than_a_step_still_skips_a_passed_slot() {
    // 100 ms allowed before a miss, 25 ms steps: a 30 ms stall at step
    // 20 passes step 20's slot, which is skipped (not waited out, the
    // loop spinning until 100 ms had gone).
    let config = LoopConfig {
        late_threshold_ns: 100_000_000,
        ..patient()
    };
    let faults = vec![LoopFault::Stall {
        trial: 1,
        step: 20,
        ns: 30_000_000,
    }];
    let (mut controller, _io, clock) = start_faulty(config, faults);
    let (events, received) = Controller::event_queue(TRIAL_STEPS as usize);
    controller
        .run_trial(TrialJob {
            trial_id: 1,
            valves: schedule(),
            watch: Arc::new(LinkWatch::new(clock.reader())),
            sink: Box::new(events),
        })
        .expect("queued");
    let mut done = None;
    while let Ok(event) = received.recv_timeout(std::time::Duration::from_secs(10)) {
        if let LoopEvent::Outcome(outcome) = event {
            done = Some(outcome);
            break;
        }
    }
    let done = done.expect("an outcome within 10 s: the loop does not spin");
    assert_eq!(done.reason, AbortReason::Late as i32, "{done:?}");
    assert_eq!(done.skipped_steps, 1);
    controller.shutdown();
}

#[test]
fn a_step_later_than_max_late_makes_the_trial_late_without_skipping() {
    let (mut controller, _io, clock) = start_faulty(
        patient(),
        vec![LoopFault::Stall {
            trial: 1,
            step: 30,
            ns: 20_000_000,
        }],
    );
    let events = trial(&controller, &clock, schedule(), |w| w.beat());
    let done = outcome(&events);
    assert_eq!(done.reason, AbortReason::Late as i32, "{done:?}");
    assert_eq!((done.skipped_steps, done.steps), (0, TRIAL_STEPS));
    assert!(
        done.detail.contains("step 30 was applied 20.0 ms late"),
        "{}",
        done.detail
    );
    controller.shutdown();
}

#[test]
fn a_valve_failure_retracts_and_latches() {
    let (mut controller, io, clock) = start(patient());
    io.at_apply(50, crate::daemon::io::FakeEvent::Fail);
    let events = trial(&controller, &clock, schedule(), |_| {});
    let done = outcome(&events);
    assert_eq!(done.reason, AbortReason::IoError as i32);
    assert_eq!(done.steps, 48);
    assert!(retracts_all(io.applied().last().expect("applied").valves));
    controller.shutdown();
}

#[test]
fn dropped_contact_readings_are_marked_missing() {
    let (mut controller, _io, clock) = start_faulty(
        patient(),
        vec![LoopFault::DropContacts {
            trial: 1,
            step: 100,
            steps: 5,
        }],
    );
    let events = trial(&controller, &clock, schedule(), |w| w.beat());
    let missing: Vec<u32> = steps(&events)
        .iter()
        .filter(|r| r.contacts_missing)
        .map(|r| r.step)
        .collect();
    assert_eq!(missing, vec![100, 101, 102, 103, 104]);
    assert!(outcome(&events).completed);
    controller.shutdown();
}

#[test]
fn lateness_percentiles_come_from_the_buckets() {
    let mut lateness = Lateness::new();
    for us in 0..1000 {
        lateness.record(us * 1000 + 500, false);
    }
    let timing = lateness.timing(false);
    assert_eq!(timing.p50_lateness_ns, 500_000);
    assert_eq!(timing.p99_lateness_ns, 990_000);
    assert_eq!(timing.max_lateness_ns, 999_500);
}

/// I/O that holds the controller running on it, as the emulator's world
/// once held the service (and through it the controller).
struct Holding {
    io: FakeIo,
    _held: Arc<Mutex<Option<Controller>>>,
}

impl RobotIo for Holding {
    fn apply(&mut self, valves: u32) -> Result<(), crate::daemon::io::IoError> {
        self.io.apply(valves)
    }

    fn contacts(&mut self) -> Result<u16, crate::daemon::io::IoError> {
        self.io.contacts()
    }

    fn estop(&mut self) -> Result<bool, crate::daemon::io::IoError> {
        self.io.estop()
    }
}

#[test]
fn a_controller_held_by_its_own_loop_ends_with_the_loop_retracted_never_waiting_on_itself() {
    let clock = VirtualClock::new();
    let io = FakeIo::new(clock.reader());
    let held = Arc::new(Mutex::new(None));
    let controller = Controller::spawn(
        Holding {
            io: io.clone(),
            _held: Arc::clone(&held),
        },
        clock,
        patient(),
    )
    .expect("the loop starts");
    let shared = Arc::clone(&controller.shared);
    let commands = controller.commands.clone();
    *held.lock().expect("held") = Some(controller);
    // The loop's I/O now holds the only controller: the loop's thread drops
    // it as it ends.
    drop(held);
    commands.send(Command::Shutdown).expect("the loop takes it");
    drop(commands);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while Arc::strong_count(&shared) > 1 {
        assert!(
            std::time::Instant::now() < deadline,
            "the loop's thread never ended"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert_eq!(
        shared.died(),
        None,
        "the loop's thread panicked as it ended"
    );
    let applied = io.applied();
    let last = applied.last().expect("the loop applied valves");
    assert!(retracts_all(last.valves), "{last:?}");
}
