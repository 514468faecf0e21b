//! The control loop: one dedicated thread that owns the robot's lines and
//! runs each trial on absolute deadlines, 25 ms a step, and that alone
//! decides what the valves do.
//!
//! Safety lives here, never in the host: every actuator is retracted when
//! the loop starts, before and after every trial, on any error, on an
//! e-stop (command or input), when the link is lost or the heartbeats stop,
//! and when the loop ends. The e-stop, an I/O failure and too many missed
//! steps latch a fault: no trial runs until [`Controller::reset`].
//!
//! The network side talks to the loop only through bounded queues and
//! atomics: a trial's reports go on a queue sized for the whole trial, so
//! the loop never waits for the network; the live status is published with
//! a `try_lock`, and an update it cannot publish is dropped and counted.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use nonaped_schemas::contract::{CONTROL_STEP_NS, TRIAL_STEPS};
use nonaped_schemas::proto;
use proto::AbortReason;

use super::clock::Clock;
use super::io::{RETRACT_ALL, RetractOnDrop, RobotIo};
use super::reports::{self, ReportThread, Reports};
pub use super::reports::{LoopEvent, TrialSink};

/// How the loop runs trials and when it gives up on one.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopConfig {
    pub step_ns: u64,
    /// Longer schedules are refused.
    pub max_trial_steps: u32,
    /// A trial is aborted when no heartbeat came for this long.
    pub heartbeat_timeout_ns: u64,
    /// A step applied later than this after its deadline is a miss.
    pub late_threshold_ns: u64,
    /// More than `max_misses` misses in the last `miss_window` steps
    /// (at most 64) is a fault.
    pub miss_window: u32,
    pub max_misses: u32,
    /// A trial with a step applied later than this after its deadline, or
    /// with a skipped step, ends late (never a fitness); the trial goes on
    /// to its end on the clock's slots.
    pub max_late_ns: u64,
    /// After the final retract the robot rests this long (the contacts
    /// read, the watchdog flipped, once a step) before the outcome goes out.
    pub settle_ns: u64,
    /// Ask for SCHED_FIFO and locked memory (the robot's daemon; not tests).
    pub realtime: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            step_ns: CONTROL_STEP_NS,
            max_trial_steps: TRIAL_STEPS,
            heartbeat_timeout_ns: 100_000_000,
            late_threshold_ns: 5_000_000,
            miss_window: 40,
            max_misses: 4,
            max_late_ns: CONTROL_STEP_NS / 2,
            settle_ns: 500_000_000,
            realtime: false,
        }
    }
}

/// What the host's side of a trial tells the loop: when it last heard a
/// heartbeat, and whether the link is gone.
#[derive(Debug)]
pub struct LinkWatch {
    last_heartbeat_ns: AtomicU64,
    lost: AtomicBool,
    clock: LinkClock,
}

/// The clock heartbeats are judged by.
pub type LinkClock = super::clock::TimeReader;

impl LinkWatch {
    pub fn new(clock: LinkClock) -> LinkWatch {
        LinkWatch {
            last_heartbeat_ns: AtomicU64::new(clock.now()),
            lost: AtomicBool::new(false),
            clock,
        }
    }

    /// A heartbeat arrived.
    pub fn beat(&self) {
        self.last_heartbeat_ns
            .store(self.clock.now(), Ordering::SeqCst);
    }

    /// The link dropped.
    pub fn lose(&self) {
        self.lost.store(true, Ordering::SeqCst);
    }

    fn silent_for_ns(&self) -> u64 {
        self.clock
            .now()
            .saturating_sub(self.last_heartbeat_ns.load(Ordering::SeqCst))
    }
}

/// One trial for the loop.
pub struct TrialJob {
    pub trial_id: u64,
    pub valves: Vec<u32>,
    pub watch: Arc<LinkWatch>,
    /// Where its events go, on the report thread (a queue from
    /// [`Controller::event_queue`], or the service's stream to the host).
    pub sink: Box<dyn TrialSink>,
}

impl std::fmt::Debug for TrialJob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrialJob")
            .field("trial_id", &self.trial_id)
            .field("steps", &self.valves.len())
            .finish_non_exhaustive()
    }
}

/// A trial the loop has taken: its sink is on the report thread, its
/// events go by `route`.
struct Job {
    trial_id: u64,
    valves: Vec<u32>,
    watch: Arc<LinkWatch>,
    route: u64,
}

enum Command {
    Trial(TrialJob),
    Retract,
    EStop(String),
    Reset(SyncSender<Result<(), String>>),
    Shutdown,
}

/// What the loop shares with the network side.
#[derive(Debug, Default)]
struct Shared {
    status: Mutex<proto::ControllerStatus>,
    dropped: AtomicU64,
    /// The last trial a lost link or a silent host aborted, until a client
    /// has been told.
    last_abort: Mutex<Option<proto::TrialAbort>>,
    /// Why the loop's thread died, once it has.
    died: Mutex<Option<String>>,
}

impl Shared {
    /// The loop's thread is gone (its guard has retracted): faulted for good.
    fn die(&self, why: String) {
        let mut status = self
            .status
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        status.state = proto::ControllerState::Faulted as i32;
        status.faults.push(proto::Fault {
            reason: AbortReason::LoopDied as i32,
            detail: why.clone(),
            unix_ns: super::clock::unix_now_ns(),
        });
        drop(status);
        *self
            .died
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(why);
    }

    fn died(&self) -> Option<String> {
        self.died
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .clone()
    }
}

/// What a panic said, for the journal and the status.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_owned())
}

/// The handle on the control loop's thread. Dropping it stops the loop,
/// which retracts everything.
#[derive(Debug)]
pub struct Controller {
    commands: SyncSender<Command>,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    reports: Option<ReportThread>,
    config: LoopConfig,
    sensed_feet: u16,
    link_clock: LinkClock,
    /// Why the loop runs without real-time priority, if it does.
    pub realtime_warning: Option<String>,
}

/// The control loop cannot start.
#[derive(Debug, thiserror::Error)]
#[error("cannot start the control loop: {0}")]
pub struct StartError(String);

impl Controller {
    /// Starts the loop on a thread of its own and returns once it has
    /// retracted every actuator.
    pub fn spawn<C: Clock, I: RobotIo>(
        io: I,
        clock: C,
        config: LoopConfig,
    ) -> Result<Controller, StartError> {
        let (commands, receiver) = mpsc::sync_channel(16);
        let shared = Arc::new(Shared::default());
        let (ready, started) = mpsc::sync_channel(1);
        let sensed_feet = io.sensed_feet();
        let link_clock = clock.link_clock();
        let (ring, report_thread) = reports::start(config.max_trial_steps as usize)
            .map_err(|err| StartError(err.to_string()))?;
        let state = LoopState::new(
            io,
            clock,
            config.clone(),
            Arc::clone(&shared),
            receiver,
            ring,
        );
        let on_death = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("control-loop".to_owned())
            .spawn(move || {
                // The state, its I/O guard with it, is dropped inside: a
                // panic retracts while it unwinds, before `die` below.
                let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
                    let mut state = state;
                    let warning = if state.config.realtime {
                        let (grant, warning) = super::rt::prepare_realtime();
                        state.grant = grant;
                        warning
                    } else {
                        None
                    };
                    // Everything retracted before anyone can ask for anything.
                    state.retract();
                    state.publish(proto::ControllerState::Idle);
                    let _ = ready.send(warning);
                    state.run();
                }));
                if let Err(payload) = ran {
                    let why = format!(
                        "the control loop panicked ({}); every actuator was retracted",
                        panic_message(payload.as_ref())
                    );
                    eprintln!("{why}");
                    on_death.die(why);
                }
            })
            .map_err(|err| StartError(err.to_string()))?;
        let realtime_warning = started
            .recv()
            .map_err(|_| StartError("the loop thread ended at start-up".to_owned()))?;
        Ok(Controller {
            commands,
            shared,
            thread: Some(thread),
            reports: Some(report_thread),
            config,
            sensed_feet,
            link_clock,
            realtime_warning,
        })
    }

    pub fn config(&self) -> &LoopConfig {
        &self.config
    }

    /// A link watch for a new trial, on the loop's heartbeat clock.
    pub fn watch(&self) -> Arc<LinkWatch> {
        Arc::new(LinkWatch::new(self.link_clock.clone()))
    }

    /// The feet the robot senses.
    pub fn sensed_feet(&self) -> u16 {
        self.sensed_feet
    }

    /// A queue big enough for every event of a trial of `steps` steps, so
    /// the loop never finds it full.
    pub fn event_queue(steps: usize) -> (SyncSender<LoopEvent>, Receiver<LoopEvent>) {
        mpsc::sync_channel(steps + 4)
    }

    /// Why the loop's thread died (a panic), once it has: the controller
    /// then takes no command, and the daemon must exit.
    pub fn died(&self) -> Option<String> {
        self.shared.died()
    }

    /// The error of a command the loop cannot take.
    fn gone(&self) -> String {
        self.died()
            .unwrap_or_else(|| "the control loop has stopped".to_owned())
    }

    /// Hands the loop a command (waiting for room on its queue); fails
    /// when the loop is gone.
    fn command(&self, command: Command) -> Result<(), String> {
        if let Some(why) = self.died() {
            return Err(why);
        }
        self.commands.send(command).map_err(|_| self.gone())
    }

    /// Hands the loop a trial. Its events go to `job.sink`.
    pub fn run_trial(&self, job: TrialJob) -> Result<(), String> {
        if let Some(why) = self.died() {
            return Err(why);
        }
        self.commands
            .try_send(Command::Trial(job))
            .map_err(|err| match err {
                TrySendError::Full(_) => "the control loop is busy".to_owned(),
                TrySendError::Disconnected(_) => self.gone(),
            })
    }

    /// Retracts every actuator, aborting a running trial; fails when the
    /// loop is gone (it retracted as it went).
    pub fn retract(&self) -> Result<(), String> {
        self.command(Command::Retract)
    }

    /// Aborts any trial, retracts and latches a fault; fails when the loop
    /// is gone.
    pub fn estop(&self, why: impl Into<String>) -> Result<(), String> {
        self.command(Command::EStop(why.into()))
    }

    /// Tells the loop to stop: a running trial is aborted (reason shutdown)
    /// and everything retracted at its next step, then the loop ends.
    /// Returns at once; [`Controller::shutdown`] waits for it.
    pub fn stop(&self) {
        let _ = self.commands.try_send(Command::Shutdown);
    }

    /// Clears latched faults; refused while a trial runs or the e-stop
    /// input is pressed.
    pub fn reset(&self) -> Result<(), String> {
        let (reply, answer) = mpsc::sync_channel(1);
        self.command(Command::Reset(reply))?;
        answer.recv().map_err(|_| self.gone())?
    }

    /// The live status.
    pub fn status(&self) -> proto::ControllerStatus {
        let mut status = self
            .shared
            .status
            .lock()
            .map(|s| s.clone())
            .unwrap_or_default();
        status.status_updates_dropped = self.shared.dropped.load(Ordering::Relaxed);
        status.reports_dropped = self
            .reports
            .as_ref()
            .map_or(0, |r| r.dropped.load(Ordering::Relaxed));
        status
    }

    /// The last trial a lost link or a silent host aborted, once.
    pub fn take_last_abort(&self) -> Option<proto::TrialAbort> {
        self.shared.last_abort.lock().ok()?.take()
    }

    /// Stops the loop (retracting everything, aborting a running trial at
    /// its next step) and waits for it.
    pub fn shutdown(&mut self) {
        let on_the_loop = self
            .thread
            .as_ref()
            .is_some_and(|thread| thread.thread().id() == std::thread::current().id());
        if on_the_loop {
            // Dropped by the loop's own thread as it ends (its I/O held the
            // last of the controller): the loop has retracted and is ending,
            // and to wait for it here would be to wait on itself. Both
            // threads end on their own.
            let _ = self.commands.try_send(Command::Shutdown);
            self.thread = None;
            self.reports = None;
            return;
        }
        let _ = self.commands.send(Command::Shutdown);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        // The loop's end of the ring went with it: the report thread
        // delivers what is left and ends.
        if let Some(reports) = self.reports.take() {
            let _ = reports.handle.join();
        }
    }
}

impl Drop for Controller {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Lateness statistics without allocation: 1 µs buckets up to 1 ms, then
/// 100 µs buckets up to 100 ms.
#[derive(Debug, Clone)]
struct Lateness {
    buckets: Box<[u64; Lateness::BUCKETS]>,
    steps: u64,
    late: u64,
    max_ns: i64,
}

impl Lateness {
    const BUCKETS: usize = 1000 + 990;

    fn new() -> Lateness {
        Lateness {
            buckets: Box::new([0; Lateness::BUCKETS]),
            steps: 0,
            late: 0,
            max_ns: i64::MIN,
        }
    }

    fn bucket(ns: i64) -> usize {
        let ns = ns.max(0) as u64;
        if ns < 1_000_000 {
            (ns / 1000) as usize
        } else {
            (1000 + (ns - 1_000_000) / 100_000).min(Lateness::BUCKETS as u64 - 1) as usize
        }
    }

    /// The upper edge of a bucket, ns.
    fn edge(bucket: usize) -> i64 {
        if bucket < 1000 {
            (bucket as i64 + 1) * 1000
        } else {
            1_000_000 + (bucket as i64 - 999) * 100_000
        }
    }

    fn record(&mut self, ns: i64, late: bool) {
        self.buckets[Lateness::bucket(ns)] += 1;
        self.steps += 1;
        self.late += u64::from(late);
        self.max_ns = self.max_ns.max(ns);
    }

    fn percentile(&self, p: f64) -> i64 {
        let rank = (p * self.steps as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (bucket, &n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return Lateness::edge(bucket).min(self.max_ns.max(0));
            }
        }
        self.max_ns.max(0)
    }

    fn timing(&self, realtime: bool) -> proto::LoopTiming {
        proto::LoopTiming {
            steps: self.steps,
            late_steps: self.late,
            p50_lateness_ns: if self.steps > 0 {
                self.percentile(0.5)
            } else {
                0
            },
            p99_lateness_ns: if self.steps > 0 {
                self.percentile(0.99)
            } else {
                0
            },
            max_lateness_ns: self.max_ns.max(0),
            realtime,
        }
    }
}

/// A trial the loop does not start.
fn refused(reason: proto::RefusalReason, detail: impl Into<String>) -> LoopEvent {
    LoopEvent::Refused(proto::TrialRefused {
        reason: reason as i32,
        detail: detail.into(),
    })
}

/// Why a trial stopped early, and whether that latches.
struct Abort {
    reason: AbortReason,
    detail: String,
}

impl Abort {
    fn new(reason: AbortReason, detail: impl Into<String>) -> Abort {
        Abort {
            reason,
            detail: detail.into(),
        }
    }

    /// Hardware faults latch until Reset; a lost link or an asked-for
    /// retract do not.
    fn latches(&self) -> bool {
        matches!(
            self.reason,
            AbortReason::EstopCommand
                | AbortReason::EstopInput
                | AbortReason::MissedSteps
                | AbortReason::IoError
        )
    }
}

struct LoopState<C: Clock, I: RobotIo> {
    io: RetractOnDrop<I>,
    clock: C,
    config: LoopConfig,
    shared: Arc<Shared>,
    commands: Receiver<Command>,
    faults: Vec<proto::Fault>,
    trials: u64,
    valves: u32,
    contacts: u16,
    lateness: Lateness,
    /// What the kernel granted the loop's thread.
    grant: super::rt::RealtimeGrant,
    /// The loop's end of the ring to the report thread.
    reports: Reports,
    /// A Shutdown came during a trial: the loop ends after it.
    stopping: bool,
}

impl<C: Clock, I: RobotIo> LoopState<C, I> {
    fn new(
        io: I,
        clock: C,
        config: LoopConfig,
        shared: Arc<Shared>,
        commands: Receiver<Command>,
        reports: Reports,
    ) -> Self {
        LoopState {
            io: RetractOnDrop::new(io),
            clock,
            grant: super::rt::RealtimeGrant::default(),
            reports,
            config,
            shared,
            commands,
            faults: Vec::new(),
            trials: 0,
            valves: 0,
            contacts: 0,
            lateness: Lateness::new(),
            stopping: false,
        }
    }

    fn run(mut self) {
        let tick = std::time::Duration::from_nanos(self.config.step_ns);
        let mut next_tick = std::time::Instant::now() + tick;
        loop {
            let wait = next_tick.saturating_duration_since(std::time::Instant::now());
            match self.commands.recv_timeout(wait) {
                Ok(Command::Trial(job)) => {
                    self.trial(job);
                    if self.stopping {
                        self.publish(proto::ControllerState::Idle);
                        return;
                    }
                }
                Ok(Command::Retract) => self.retract(),
                Ok(Command::EStop(why)) => {
                    self.retract();
                    self.latch(Abort::new(AbortReason::EstopCommand, why));
                }
                Ok(Command::Reset(reply)) => {
                    let _ = reply.send(self.reset());
                }
                Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => {
                    self.retract();
                    self.publish(proto::ControllerState::Idle);
                    return;
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            // Once a step of real time, whatever commands come meanwhile:
            // the watchdog flips and the e-stop input is read.
            let now = std::time::Instant::now();
            if now >= next_tick {
                next_tick = (next_tick + tick).max(now);
                if let Some(abort) = self.toggle_watchdog().or_else(|| self.estop_input()) {
                    self.retract();
                    self.latch(abort);
                }
            }
            self.publish(self.idle_state());
        }
    }

    /// Flips the watchdog output; a failure is an I/O fault (the supply's
    /// relay will drop: the daemon says why).
    fn toggle_watchdog(&mut self) -> Option<Abort> {
        self.io.toggle_watchdog().err().map(|err| {
            Abort::new(
                AbortReason::IoError,
                format!("cannot flip the watchdog line: {err}"),
            )
        })
    }

    fn idle_state(&self) -> proto::ControllerState {
        if self.faults.is_empty() {
            proto::ControllerState::Idle
        } else {
            proto::ControllerState::Faulted
        }
    }

    /// Applies the all-retract word; a failure latches.
    fn retract(&mut self) {
        match self.io.apply(RETRACT_ALL) {
            Ok(()) => self.valves = RETRACT_ALL,
            Err(err) => self.latch(Abort::new(
                AbortReason::IoError,
                format!("cannot retract: {err}"),
            )),
        }
    }

    fn latch(&mut self, abort: Abort) {
        let unix_ns = self.clock.wall_ns(self.clock.now_ns());
        if !self.faults.iter().any(|f| f.reason == abort.reason as i32) {
            self.faults.push(proto::Fault {
                reason: abort.reason as i32,
                detail: abort.detail,
                unix_ns,
            });
        }
    }

    fn reset(&mut self) -> Result<(), String> {
        if matches!(self.io.estop(), Ok(true)) {
            return Err("the e-stop input is still pressed: release it first".to_owned());
        }
        self.faults.clear();
        self.retract();
        if self.faults.is_empty() {
            Ok(())
        } else {
            Err("the valves still fail: see the status's faults".to_owned())
        }
    }

    fn estop_input(&mut self) -> Option<Abort> {
        match self.io.estop() {
            Ok(false) => None,
            Ok(true) => Some(Abort::new(
                AbortReason::EstopInput,
                "the e-stop input is pressed",
            )),
            Err(err) => Some(Abort::new(
                AbortReason::IoError,
                format!("cannot read the e-stop input: {err}"),
            )),
        }
    }

    /// Publishes the live status unless the network side holds it now.
    fn publish(&mut self, state: proto::ControllerState) {
        match self.shared.status.try_lock() {
            Ok(mut status) => {
                status.state = state as i32;
                status.faults.clone_from(&self.faults);
                status.trials = self.trials;
                status.valves = self.valves;
                status.contacts = u32::from(self.contacts);
                status.sched_fifo = self.grant.sched_fifo;
                status.memory_locked = self.grant.memory_locked;
                if state != proto::ControllerState::Running
                    || self.lateness.steps.is_multiple_of(40)
                {
                    let realtime = self.grant.sched_fifo && self.grant.memory_locked;
                    status.timing = Some(self.lateness.timing(realtime));
                }
            }
            Err(_) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Whatever stops the trial before its next step: the link, the host,
    /// the e-stop, a command.
    fn check(&mut self, job: &Job) -> Option<Abort> {
        self.check_link(job).or_else(|| self.check_robot())
    }

    /// The host: its link and its heartbeats.
    fn check_link(&self, job: &Job) -> Option<Abort> {
        if job.watch.lost.load(Ordering::SeqCst) {
            return Some(Abort::new(AbortReason::LinkLost, "the host's link dropped"));
        }
        let silent = job.watch.silent_for_ns();
        if silent > self.config.heartbeat_timeout_ns {
            return Some(Abort::new(
                AbortReason::HeartbeatLost,
                format!(
                    "no heartbeat from the host for {} ms (limit {} ms)",
                    silent / 1_000_000,
                    self.config.heartbeat_timeout_ns / 1_000_000
                ),
            ));
        }
        None
    }

    /// The robot's side: the e-stop input and the commands that came.
    fn check_robot(&mut self) -> Option<Abort> {
        if let Some(abort) = self.estop_input() {
            return Some(abort);
        }
        match self.commands.try_recv() {
            Ok(Command::EStop(why)) => Some(Abort::new(AbortReason::EstopCommand, why)),
            Ok(Command::Retract) => Some(Abort::new(
                AbortReason::RetractRequested,
                "a client asked to retract",
            )),
            Ok(Command::Shutdown) | Err(TryRecvError::Disconnected) => {
                self.stopping = true;
                Some(Abort::new(AbortReason::Shutdown, "the daemon is stopping"))
            }
            Ok(Command::Trial(other)) => {
                let route = self.reports.open(other.sink);
                self.reports.send(
                    route,
                    refused(proto::RefusalReason::Busy, "another trial is running"),
                );
                None
            }
            Ok(Command::Reset(reply)) => {
                let _ = reply.send(Err("a trial is running".to_owned()));
                None
            }
            Err(TryRecvError::Empty) => None,
        }
    }

    fn send(&mut self, job: &Job, event: LoopEvent) {
        self.reports.send(job.route, event);
    }

    fn trial(&mut self, job: TrialJob) {
        let TrialJob {
            trial_id,
            valves,
            watch,
            sink,
        } = job;
        let route = self.reports.open(sink);
        let job = Job {
            trial_id,
            valves,
            watch,
            route,
        };
        if self.refused(&job) {
            return;
        }
        self.trials += 1;
        let trial = self.trials;
        self.clock.resync_wall();
        let step_ns = self.config.step_ns;
        let t0 = self.clock.now_ns() + step_ns;
        self.send(
            &job,
            LoopEvent::Started(proto::TrialStarted {
                trial_id: job.trial_id,
                daemon_trial: trial,
                start_unix_ns: self.clock.wall_ns(t0),
            }),
        );
        let mut run = TrialRun::new(trial, t0, self.config.miss_window);
        let mut abort = self.steps(&job, &mut run);
        // Retracted after every trial, whatever happened.
        self.retract();
        if let Some(mut report) = run.pending.take() {
            // Applied, then aborted before the step's end: reported all the
            // same, without contacts.
            report.contacts_missing = true;
            self.send(&job, LoopEvent::Step(report));
        }
        let end_unix_ns = self.clock.wall_ns(self.clock.now_ns());
        if abort.is_none() && run.late.is_none() {
            // At rest before the after-image.
            abort = self.settle();
        }
        self.conclude(&job, &mut run, abort, end_unix_ns);
    }

    /// Refuses the trial, if a latched fault or its schedule says so;
    /// otherwise retracts, held for one step, before it.
    fn refused(&mut self, job: &Job) -> bool {
        if let Some(fault) = self.faults.first() {
            let reason = AbortReason::try_from(fault.reason).unwrap_or_default();
            self.send(
                job,
                refused(
                    proto::RefusalReason::FaultLatched,
                    format!(
                        "a fault is latched ({}: {}); Reset first",
                        reason.as_str_name(),
                        fault.detail
                    ),
                ),
            );
            return true;
        }
        if job.valves.is_empty() || job.valves.len() > self.config.max_trial_steps as usize {
            self.send(
                job,
                refused(
                    proto::RefusalReason::BadSchedule,
                    format!(
                        "a schedule of {} steps (1 to {} allowed)",
                        job.valves.len(),
                        self.config.max_trial_steps
                    ),
                ),
            );
            return true;
        }
        // Retracted before the trial, held for one step.
        self.retract();
        if !self.faults.is_empty() {
            self.send(
                job,
                refused(
                    proto::RefusalReason::FaultLatched,
                    "cannot retract before the trial (the fault is latched)",
                ),
            );
            return true;
        }
        false
    }

    /// The trial's outcome, after its last step and the retract: a late
    /// trial aborted, a lost link remembered for the next client, a fault
    /// latched; the status published before the outcome is sent.
    fn conclude(
        &mut self,
        job: &Job,
        run: &mut TrialRun,
        mut abort: Option<Abort>,
        end_unix_ns: u64,
    ) {
        if abort.is_none()
            && let Some(late) = run.late.take()
        {
            abort = Some(Abort::new(
                AbortReason::Late,
                format!(
                    "{late}; {} steps skipped, the latest applied {:.1} ms late (limit {:.1} ms)",
                    run.skipped,
                    run.max_lateness as f64 / 1e6,
                    self.config.max_late_ns as f64 / 1e6
                ),
            ));
        }
        let outcome = proto::TrialOutcome {
            trial_id: job.trial_id,
            completed: abort.is_none(),
            reason: abort.as_ref().map_or(0, |a| a.reason as i32),
            detail: abort
                .as_ref()
                .map_or_else(String::new, |a| a.detail.clone()),
            steps: run.applied,
            late_steps: run.late_steps,
            max_lateness_ns: run.max_lateness,
            end_unix_ns,
            skipped_steps: run.skipped,
            settled_unix_ns: self.clock.wall_ns(self.clock.now_ns()),
        };
        if let Some(abort) = abort {
            if matches!(
                abort.reason,
                AbortReason::LinkLost | AbortReason::HeartbeatLost
            ) && let Ok(mut last) = self.shared.last_abort.lock()
            {
                *last = Some(proto::TrialAbort {
                    trial_id: job.trial_id,
                    reason: abort.reason as i32,
                    detail: abort.detail.clone(),
                    steps: run.applied,
                    unix_ns: end_unix_ns,
                });
            }
            if abort.latches() {
                self.latch(abort);
            }
        }
        // The status tells the trial's end by the time its outcome does.
        self.publish(self.idle_state());
        self.send(job, LoopEvent::Outcome(outcome));
    }

    /// Runs the schedule's steps on their deadlines until its end or an
    /// abort. At deadline k the contacts end step k − 1, then word k is
    /// applied; after a stall the loop goes on at the slot the clock is in,
    /// the steps it passed reported skipped, never sent late in a burst.
    fn steps(&mut self, job: &Job, run: &mut TrialRun) -> Option<Abort> {
        let step_ns = self.config.step_ns;
        let steps = job.valves.len();
        let mut k = 0;
        loop {
            let deadline = run.t0 + k as u64 * step_ns;
            self.io.begin_step(run.trial, k as u32);
            self.clock.sleep_until(deadline);
            if let Some(abort) = self.report_pending(job, run) {
                return Some(abort);
            }
            if k >= steps {
                return None;
            }
            if let Some(abort) = self.check(job) {
                return Some(abort);
            }
            let now = self.clock.now_ns();
            if now >= deadline + step_ns {
                // A stall: the clock is in a later step's slot. Every step
                // whose slot has passed is skipped, and the one the clock
                // is in unless it is still on time, and the loop resumes on
                // a deadline: never words microseconds apart.
                // (Within the slot whatever the configured threshold: a
                // passed slot is always skipped, never waited out.)
                let on_time = self.config.late_threshold_ns.min(step_ns - 1);
                let mut j = k;
                while j < steps && now > run.t0 + j as u64 * step_ns + on_time {
                    if let Some(abort) = self.skip(job, run, j, now) {
                        return Some(abort);
                    }
                    j += 1;
                }
                run.late.get_or_insert_with(|| {
                    format!(
                        "the loop was {:.1} ms behind at step {k}: steps {k} to {} skipped",
                        (now - deadline) as f64 / 1e6,
                        j - 1
                    )
                });
                k = j;
                continue;
            }
            if let Some(abort) = self.apply_step(job, run, k) {
                return Some(abort);
            }
            k += 1;
        }
    }

    /// Step k's word, applied on its slot: lateness stamped after the write.
    fn apply_step(&mut self, job: &Job, run: &mut TrialRun, k: usize) -> Option<Abort> {
        let deadline = run.t0 + k as u64 * self.config.step_ns;
        let word = job.valves[k];
        if let Err(err) = self.io.apply(word) {
            return Some(Abort::new(
                AbortReason::IoError,
                format!("cannot set the valves: {err}"),
            ));
        }
        let applied_at = self.clock.now_ns();
        self.valves = word;
        run.applied += 1;
        let lateness = applied_at as i64 - deadline as i64;
        if lateness > self.config.max_late_ns as i64 {
            run.late.get_or_insert_with(|| {
                format!("step {k} was applied {:.1} ms late", lateness as f64 / 1e6)
            });
        }
        let missed = self.count(run, lateness).or_else(|| self.toggle_watchdog());
        run.pending = Some(proto::StepReport {
            step: k as u32,
            valves: word,
            applied_unix_ns: self.clock.wall_ns(applied_at),
            lateness_ns: lateness,
            contacts: 0,
            contacts_missing: false,
            time_ns: (k as u64 + 1) * self.config.step_ns,
            skipped: false,
        });
        self.publish(proto::ControllerState::Running);
        missed
    }

    /// Step k passed while the loop stalled: reported skipped, a miss.
    fn skip(&mut self, job: &Job, run: &mut TrialRun, k: usize, now: u64) -> Option<Abort> {
        let deadline = run.t0 + k as u64 * self.config.step_ns;
        let lateness = now as i64 - deadline as i64;
        run.skipped += 1;
        let missed = self.count(run, lateness);
        self.send(
            job,
            LoopEvent::Step(proto::StepReport {
                step: k as u32,
                valves: job.valves[k],
                applied_unix_ns: 0,
                lateness_ns: lateness,
                contacts: 0,
                contacts_missing: true,
                time_ns: (k as u64 + 1) * self.config.step_ns,
                skipped: true,
            }),
        );
        missed
    }

    /// A step's lateness into the statistics and the miss window: too many
    /// misses is a fault.
    fn count(&mut self, run: &mut TrialRun, lateness: i64) -> Option<Abort> {
        let late = lateness > self.config.late_threshold_ns as i64;
        self.lateness.record(lateness, late);
        run.max_lateness = run.max_lateness.max(lateness);
        run.window = (run.window << 1 | u64::from(late)) & run.window_mask;
        if !late {
            return None;
        }
        run.late_steps += 1;
        (run.window.count_ones() > self.config.max_misses).then(|| {
            Abort::new(
                AbortReason::MissedSteps,
                format!(
                    "{} of the last {} steps missed their deadline by more than {} ms",
                    run.window.count_ones(),
                    self.config.miss_window,
                    self.config.late_threshold_ns as f64 / 1e6
                ),
            )
        })
    }

    /// The end of the last applied step: its contacts, and its report.
    fn report_pending(&mut self, job: &Job, run: &mut TrialRun) -> Option<Abort> {
        let mut report = run.pending.take()?;
        let mut abort = None;
        match self.io.try_contacts() {
            Ok(Some(contacts)) => {
                self.contacts = contacts;
                report.contacts = u32::from(contacts);
            }
            Ok(None) => report.contacts_missing = true,
            Err(err) => {
                report.contacts_missing = true;
                abort = Some(Abort::new(
                    AbortReason::IoError,
                    format!("cannot read the contact sensors: {err}"),
                ));
            }
        }
        self.send(job, LoopEvent::Step(report));
        abort
    }

    /// The robot rests, retracted, for the configured settle time, a step
    /// at a time (the contacts read, which runs the emulator's physics; the
    /// watchdog flipped), watching the e-stop and the commands. The trial's
    /// steps are done: a link lost now loses only the outcome's delivery,
    /// and the host takes the trial from LastTrial.
    fn settle(&mut self) -> Option<Abort> {
        let step_ns = self.config.step_ns;
        let start = self.clock.now_ns();
        for i in 1..=self.config.settle_ns.div_ceil(step_ns) {
            self.clock.sleep_until(start + i * step_ns);
            match self.io.contacts() {
                Ok(contacts) => self.contacts = contacts,
                Err(err) => {
                    return Some(Abort::new(
                        AbortReason::IoError,
                        format!("cannot read the contact sensors while settling: {err}"),
                    ));
                }
            }
            if let Some(abort) = self.toggle_watchdog().or_else(|| self.check_robot()) {
                return Some(abort);
            }
        }
        None
    }
}

/// One trial's progress as the loop runs it.
struct TrialRun {
    /// The daemon's count of it, from 1.
    trial: u64,
    /// The deadline of step 0 on the loop's clock.
    t0: u64,
    /// The last steps' misses, a bit each (newest lowest).
    window: u64,
    window_mask: u64,
    late_steps: u32,
    skipped: u32,
    max_lateness: i64,
    applied: u32,
    /// The first reason its timing is not the genome's, if any.
    late: Option<String>,
    /// The last applied step, reported once its contacts are read.
    pending: Option<proto::StepReport>,
}

impl TrialRun {
    fn new(trial: u64, t0: u64, miss_window: u32) -> TrialRun {
        TrialRun {
            trial,
            t0,
            window: 0,
            window_mask: if miss_window >= 64 {
                u64::MAX
            } else {
                (1u64 << miss_window) - 1
            },
            late_steps: 0,
            skipped: 0,
            max_lateness: 0,
            applied: 0,
            late: None,
            pending: None,
        }
    }
}

#[cfg(test)]
#[path = "control_tests.rs"]
mod tests;
