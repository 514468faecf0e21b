//! The control loop's time. [`MonotonicClock`] is the robot's: absolute
//! deadlines on `CLOCK_MONOTONIC` with `clock_nanosleep(TIMER_ABSTIME)`, so a
//! late step never shifts the ones after it. [`VirtualClock`] jumps to each
//! deadline at once: tests run a trial in microseconds with every lateness
//! under their control, and `capture emulate --speed max` runs the
//! simulation as fast as it steps.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// A shared reader of a clock, for the network side and for fakes.
#[derive(Clone)]
pub struct TimeReader(Arc<dyn Fn() -> u64 + Send + Sync>);

impl TimeReader {
    pub fn new(read: impl Fn() -> u64 + Send + Sync + 'static) -> TimeReader {
        TimeReader(Arc::new(read))
    }

    /// The time now, ns.
    pub fn now(&self) -> u64 {
        (self.0)()
    }
}

impl std::fmt::Debug for TimeReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "TimeReader({})", self.now())
    }
}

/// Time as the control loop keeps it.
pub trait Clock: Send + 'static {
    /// Now on the loop's timeline, ns.
    fn now_ns(&self) -> u64;

    /// Sleeps until `deadline_ns` on that timeline (at once when it has passed).
    fn sleep_until(&mut self, deadline_ns: u64);

    /// The wall clock (ns since the Unix epoch) at `time_ns` of the timeline.
    fn wall_ns(&self, time_ns: u64) -> u64;

    /// Now on the clock heartbeats are judged by: real time, even when the
    /// loop's own time is virtual, so that a host keeps up with an emulator
    /// running at full speed.
    fn link_ns(&self) -> u64;

    /// A reader of [`Clock::link_ns`] for the network side.
    fn link_clock(&self) -> TimeReader;

    /// Samples the wall clock's offset again (once a trial: NTP may have
    /// slewed it since), so that the reports' wall-clock times stay true.
    fn resync_wall(&mut self) {}
}

pub use crate::link::unix_now_ns;

/// The robot's clock: `CLOCK_MONOTONIC`, slept on with absolute deadlines.
#[derive(Debug, Clone)]
pub struct MonotonicClock {
    /// Wall clock minus monotonic clock when the clock was made.
    wall_offset_ns: i128,
}

impl MonotonicClock {
    pub fn new() -> MonotonicClock {
        let monotonic = monotonic_ns();
        MonotonicClock {
            wall_offset_ns: i128::from(unix_now_ns()) - i128::from(monotonic),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        MonotonicClock::new()
    }
}

fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        let request = rustix::time::Timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as i64,
            tv_nsec: (deadline_ns % 1_000_000_000) as i64,
        };
        // Interrupted by a signal: sleep again to the same deadline.
        while let Err(err) =
            rustix::thread::clock_nanosleep_absolute(rustix::thread::ClockId::Monotonic, &request)
        {
            if err != rustix::io::Errno::INTR {
                break;
            }
        }
    }

    fn wall_ns(&self, time_ns: u64) -> u64 {
        (i128::from(time_ns) + self.wall_offset_ns).max(0) as u64
    }

    fn resync_wall(&mut self) {
        self.wall_offset_ns = i128::from(unix_now_ns()) - i128::from(monotonic_ns());
    }

    fn link_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn link_clock(&self) -> TimeReader {
        TimeReader::new(monotonic_ns)
    }
}

/// A clock that jumps to each deadline. Shared: every clone sees (and
/// moves) the same time.
#[derive(Debug, Clone)]
pub struct VirtualClock {
    now: Arc<AtomicU64>,
    /// Wall clock at virtual time 0.
    wall_base_ns: u64,
    /// Heartbeats on real time (the emulator) or on this virtual time (tests).
    real_link: Option<Instant>,
}

impl VirtualClock {
    /// A clock for tests: heartbeats are judged on the virtual time too.
    pub fn new() -> VirtualClock {
        VirtualClock {
            now: Arc::new(AtomicU64::new(1_000_000_000)),
            wall_base_ns: 1_700_000_000_000_000_000,
            real_link: None,
        }
    }

    /// A clock for an emulator at full speed: virtual steps, real heartbeats.
    pub fn with_real_link() -> VirtualClock {
        VirtualClock {
            now: Arc::new(AtomicU64::new(0)),
            wall_base_ns: unix_now_ns(),
            real_link: Some(Instant::now()),
        }
    }

    /// Moves time on by `ns`.
    pub fn advance(&self, ns: u64) {
        self.now.fetch_add(ns, Ordering::SeqCst);
    }

    /// A reader of the time, for fakes that stamp what they see.
    pub fn reader(&self) -> TimeReader {
        let now = Arc::clone(&self.now);
        TimeReader::new(move || now.load(Ordering::SeqCst))
    }
}

impl Default for VirtualClock {
    fn default() -> Self {
        VirtualClock::new()
    }
}

impl Clock for VirtualClock {
    fn now_ns(&self) -> u64 {
        self.now.load(Ordering::SeqCst)
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        self.now.fetch_max(deadline_ns, Ordering::SeqCst);
    }

    fn wall_ns(&self, time_ns: u64) -> u64 {
        match self.real_link {
            // Real time passes as the emulator steps: stamp with it.
            Some(_) => unix_now_ns(),
            None => self.wall_base_ns + time_ns,
        }
    }

    fn link_ns(&self) -> u64 {
        match self.real_link {
            Some(start) => start.elapsed().as_nanos() as u64,
            None => self.now_ns(),
        }
    }

    fn link_clock(&self) -> TimeReader {
        match self.real_link {
            Some(start) => TimeReader::new(move || start.elapsed().as_nanos() as u64),
            None => self.reader(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_monotonic_clock_sleeps_to_an_absolute_deadline() {
        let mut clock = MonotonicClock::new();
        let deadline = clock.now_ns() + 2_000_000;
        clock.sleep_until(deadline);
        assert!(clock.now_ns() >= deadline);
        // A deadline in the past returns at once.
        let before = clock.now_ns();
        clock.sleep_until(before - 1_000_000);
        let wall = clock.wall_ns(clock.now_ns());
        assert!(wall.abs_diff(unix_now_ns()) < 1_000_000_000);
    }

    #[test]
    fn the_virtual_clock_jumps_and_never_goes_back() {
        let mut clock = VirtualClock::new();
        let start = clock.now_ns();
        clock.sleep_until(start + 25);
        assert_eq!(clock.now_ns(), start + 25);
        clock.sleep_until(start);
        assert_eq!(clock.now_ns(), start + 25);
        clock.advance(5);
        assert_eq!(clock.link_ns(), start + 30);
    }
}
