//! The control loop allocates nothing per step: a counting allocator (this
//! test binary's global allocator) counts every allocation while a trial
//! runs, the loop's, the report thread's and the reader's, and a trial ten
//! times as long makes not one more.
//! And the reports of a 2,100-step trial, the longest the loop takes, all
//! reach the trial's sink, in order, through the ring and the report
//! thread.

use std::alloc::System;
use std::sync::Arc;

use nonaped_capture::daemon::clock::VirtualClock;
use nonaped_capture::daemon::control::{Controller, LinkWatch, LoopConfig, LoopEvent, TrialJob};
use nonaped_capture::daemon::io::FakeIo;
use nonaped_schemas::contract::TRIAL_STEPS;
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Runs a trial of `steps` steps; its events, and the allocations made
/// (by any thread) from handing it to the loop to its outcome.
fn run(controller: &Controller, clock: &VirtualClock, steps: usize) -> (Vec<LoopEvent>, usize) {
    let valves: Vec<u32> = (0..steps as u32).map(|k| (k * 7919) & 0xFF_FFFF).collect();
    let watch = Arc::new(LinkWatch::new(clock.reader()));
    let (events, received) = Controller::event_queue(steps);
    let sink = Box::new(events);
    let mut out = Vec::with_capacity(steps + 2);
    let region = Region::new(GLOBAL);
    controller
        .run_trial(TrialJob {
            trial_id: 1,
            valves,
            watch,
            sink,
        })
        .expect("queued");
    // Polled, never waited on: a receiver that blocks registers with the
    // new channel's waker, whose list allocates the first time (seen under
    // load, up to five times in one trial). That is this test's reader,
    // not the loop or its report thread.
    loop {
        match received.try_recv() {
            Ok(event) => {
                let done = matches!(event, LoopEvent::Outcome(_) | LoopEvent::Refused(_));
                out.push(event);
                if done {
                    break;
                }
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
            Err(std::sync::mpsc::TryRecvError::Disconnected) => break,
        }
    }
    let change = region.change();
    (out, change.allocations + change.reallocations)
}

#[test]
fn the_loop_allocates_nothing_per_step_and_every_report_of_the_longest_trial_arrives_in_order() {
    let clock = VirtualClock::new();
    let io = FakeIo::new(clock.reader());
    // The fake's own log must not grow on the loop's thread.
    io.reserve(8 * TRIAL_STEPS as usize * 10);
    let config = LoopConfig {
        heartbeat_timeout_ns: u64::MAX,
        max_trial_steps: 10 * TRIAL_STEPS,
        ..LoopConfig::default()
    };
    let mut controller = Controller::spawn(io, clock.clone(), config).expect("starts");
    // A first trial warms up whatever is allocated once.
    let _ = run(&controller, &clock, TRIAL_STEPS as usize);
    let (short, short_allocations) = run(&controller, &clock, TRIAL_STEPS as usize);
    let longest = 10 * TRIAL_STEPS as usize;
    let (long, long_allocations) = run(&controller, &clock, longest);
    assert_eq!(short.len(), TRIAL_STEPS as usize + 2);
    // Not one more for ten times the steps.
    assert!(
        long_allocations <= short_allocations,
        "2,100 steps allocated {long_allocations} times, 210 steps {short_allocations}"
    );
    // Every report of the longest trial, in order, between its start and
    // its outcome.
    assert!(matches!(long.first(), Some(LoopEvent::Started(_))));
    let steps: Vec<u32> = long
        .iter()
        .filter_map(|e| match e {
            LoopEvent::Step(s) => Some(s.step),
            _ => None,
        })
        .collect();
    assert_eq!(steps, (0..longest as u32).collect::<Vec<_>>());
    match long.last() {
        Some(LoopEvent::Outcome(outcome)) => {
            assert!(outcome.completed, "{outcome:?}");
            assert_eq!(outcome.steps, longest as u32);
        }
        other => panic!("no outcome: {other:?}"),
    }
    assert_eq!(controller.status().reports_dropped, 0);
    controller.shutdown();
}
