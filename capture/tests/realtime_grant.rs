//! What the kernel granted the control loop (SCHED_FIFO, locked memory) is
//! what its status says, granted or not: in a process of its own, since
//! the memory lock is the whole process's.

use nonaped_capture::daemon::clock::VirtualClock;
use nonaped_capture::daemon::control::{Controller, LoopConfig};
use nonaped_capture::daemon::io::FakeIo;

#[test]
fn the_status_says_what_real_time_the_loop_was_granted() {
    let clock = VirtualClock::new();
    let io = FakeIo::new(clock.reader());
    let config = LoopConfig {
        realtime: true,
        ..LoopConfig::default()
    };
    let mut controller = Controller::spawn(io, clock, config).expect("starts");
    let status = controller.status();
    let warning = controller.realtime_warning.clone().unwrap_or_default();
    eprintln!(
        "SCHED_FIFO {}, memory locked {} ({warning})",
        status.sched_fifo, status.memory_locked
    );
    // Each one refused is named in the warning; each one granted is not.
    assert_eq!(
        !status.sched_fifo,
        warning.contains("SCHED_FIFO"),
        "{warning}"
    );
    assert_eq!(
        !status.memory_locked,
        warning.contains("mlockall"),
        "{warning}"
    );
    let timing = status.timing.expect("timing");
    assert_eq!(timing.realtime, status.sched_fifo && status.memory_locked);
    // A loop that did not ask has neither.
    controller.shutdown();
    let clock = VirtualClock::new();
    let controller = Controller::spawn(FakeIo::new(clock.reader()), clock, LoopConfig::default())
        .expect("starts");
    let status = controller.status();
    assert!(!status.sched_fifo && !status.memory_locked);
}
