//! The control loop's lateness on this machine: trials of 210 steps on the
//! real clock (absolute-deadline sleeps), against the fake lines, with
//! SCHED_FIFO and locked memory when permitted. Prints the lateness
//! percentiles the loop measured over every step.
//!
//! `cargo bench -p nonaped-capture --bench control_loop` runs 48 trials
//! (10,080 steps, 4.2 minutes at 25 ms a step); NONAPED_LOOP_TRIALS and
//! NONAPED_LOOP_STEP_MS change that.

use std::sync::Arc;

use nonaped_capture::daemon::clock::{MonotonicClock, TimeReader};
use nonaped_capture::daemon::control::{Controller, LinkWatch, LoopConfig, LoopEvent, TrialJob};
use nonaped_capture::daemon::io::FakeIo;

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` runs this
    // too, without it: one trial then.
    let benching = std::env::args().any(|a| a == "--bench");
    let trials = if benching {
        env("NONAPED_LOOP_TRIALS", 48)
    } else {
        1
    };
    let step_ns = env("NONAPED_LOOP_STEP_MS", 25) * 1_000_000;
    let clock = MonotonicClock::new();
    let io = FakeIo::new(TimeReader::new(|| 0));
    let config = LoopConfig {
        step_ns,
        heartbeat_timeout_ns: u64::MAX,
        realtime: true,
        // Measure, never abort.
        miss_window: 64,
        max_misses: 64,
        ..LoopConfig::default()
    };
    let controller = Controller::spawn(io, clock, config).expect("the loop starts");
    if let Some(warning) = &controller.realtime_warning {
        eprintln!("warning: {warning}");
    }
    let mut lateness = Vec::new();
    for trial in 0..trials {
        let (events, received) = Controller::event_queue(210);
        let watch = controller.watch();
        controller
            .run_trial(TrialJob {
                trial_id: trial,
                valves: (0..210u32).map(|k| k * 7919 % (1 << 24)).collect(),
                watch: Arc::clone(&watch),
                sink: Box::new(events),
            })
            .expect("queued");
        let _keep: Arc<LinkWatch> = watch;
        while let Ok(event) = received.recv() {
            match event {
                LoopEvent::Step(report) => lateness.push(report.lateness_ns),
                LoopEvent::Outcome(_) | LoopEvent::Refused(_) => break,
                LoopEvent::Started(_) => {}
            }
        }
    }
    lateness.sort_unstable();
    let rank = |p: f64| {
        lateness[((p * lateness.len() as f64).ceil() as usize).clamp(1, lateness.len()) - 1]
    };
    let us = |ns: i64| ns as f64 / 1e3;
    let timing = controller.status().timing.unwrap_or_default();
    println!(
        "control loop: {} steps of {} ms ({}): lateness p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; {} late beyond {} ms",
        lateness.len(),
        step_ns / 1_000_000,
        if timing.realtime && controller.realtime_warning.is_none() {
            "SCHED_FIFO, memory locked"
        } else {
            "ordinary scheduling"
        },
        us(rank(0.5)),
        us(rank(0.99)),
        us(lateness[lateness.len() - 1]),
        timing.late_steps,
        LoopConfig::default().late_threshold_ns / 1_000_000
    );
}
