//! The way a trial's events leave the control loop: a lock-free
//! single-producer ring (rtrb) from the loop to one report thread, started
//! with the loop, which hands each event to its trial's [`TrialSink`] (the
//! service's, which streams it to the host and keeps it for `LastTrial`).
//!
//! The loop only moves values into the ring: no lock, no allocation, no
//! system call but the report thread's wake-up. A full ring (which its
//! size, twice the longest trial, rules out unless the report thread is
//! stuck) drops the event and counts it, never blocks the loop.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::{JoinHandle, Thread};
use std::time::Duration;

use nonaped_schemas::proto;

/// What the loop reports of a trial, in order: `Started` (or `Refused`),
/// a `Step` per step applied, then the `Outcome`.
#[derive(Debug, Clone, PartialEq)]
pub enum LoopEvent {
    Refused(proto::TrialRefused),
    Started(proto::TrialStarted),
    Step(proto::StepReport),
    Outcome(proto::TrialOutcome),
}

/// Where one trial's events go, on the report thread. Dropped after the
/// trial's last event (its `Outcome` or `Refused`), or when the loop ends.
pub trait TrialSink: Send + 'static {
    /// The trial's next event, in the order the loop sent them.
    fn event(&mut self, event: LoopEvent);
}

/// A sink that is a queue: a test's, or a caller that reads the events on
/// a thread of its own. Waits for room (it is sized for the trial).
impl TrialSink for std::sync::mpsc::SyncSender<LoopEvent> {
    fn event(&mut self, event: LoopEvent) {
        let _ = self.send(event);
    }
}

/// What the loop puts on the ring, by route (one per trial it was given).
pub(super) enum Report {
    /// A trial's sink: its events follow on `route`.
    Open(u64, Box<dyn TrialSink>),
    Event(u64, LoopEvent),
}

/// The loop's end of the ring.
pub(super) struct Reports {
    ring: rtrb::Producer<Report>,
    thread: Thread,
    dropped: Arc<AtomicU64>,
    routes: u64,
}

impl Reports {
    /// A new route for `sink`.
    pub(super) fn open(&mut self, sink: Box<dyn TrialSink>) -> u64 {
        self.routes += 1;
        self.push(Report::Open(self.routes, sink));
        self.routes
    }

    /// An event on `route`.
    pub(super) fn send(&mut self, route: u64, event: LoopEvent) {
        self.push(Report::Event(route, event));
    }

    fn push(&mut self, report: Report) {
        match self.ring.push(report) {
            Ok(()) => self.thread.unpark(),
            Err(rtrb::PushError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The report thread and what it shares with the controller.
#[derive(Debug)]
pub(super) struct ReportThread {
    pub handle: JoinHandle<()>,
    /// Events the loop found no room for.
    pub dropped: Arc<AtomicU64>,
}

/// Starts the report thread for a loop whose trials have at most
/// `max_steps` steps; returns the loop's end of the ring.
pub(super) fn start(max_steps: usize) -> std::io::Result<(Reports, ReportThread)> {
    let (ring, mut consumer) = rtrb::RingBuffer::<Report>::new(2 * (max_steps + 8));
    let handle = std::thread::Builder::new()
        .name("loop-reports".to_owned())
        .spawn(move || {
            let mut sinks: Vec<(u64, Box<dyn TrialSink>)> = Vec::new();
            loop {
                while let Ok(report) = consumer.pop() {
                    deliver(&mut sinks, report);
                }
                if consumer.is_abandoned() {
                    // The loop is gone (its end of the ring dropped): what
                    // it sent is delivered; open sinks end without outcome.
                    while let Ok(report) = consumer.pop() {
                        deliver(&mut sinks, report);
                    }
                    return;
                }
                std::thread::park_timeout(Duration::from_millis(5));
            }
        })?;
    let dropped = Arc::new(AtomicU64::new(0));
    let reports = Reports {
        ring,
        thread: handle.thread().clone(),
        dropped: Arc::clone(&dropped),
        routes: 0,
    };
    Ok((reports, ReportThread { handle, dropped }))
}

/// One report to its sink; a trial's last event closes the sink.
fn deliver(sinks: &mut Vec<(u64, Box<dyn TrialSink>)>, report: Report) {
    match report {
        Report::Open(route, sink) => sinks.push((route, sink)),
        Report::Event(route, event) => {
            let Some(at) = sinks.iter().position(|(r, _)| *r == route) else {
                return;
            };
            let last = matches!(event, LoopEvent::Outcome(_) | LoopEvent::Refused(_));
            sinks[at].1.event(event);
            if last {
                sinks.swap_remove(at);
            }
        }
    }
}
