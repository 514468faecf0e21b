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
        if let Some(fault) = self.faults.first() {
            let reason = AbortReason::try_from(fault.reason).unwrap_or_default();
            self.send(
                &job,
                refused(
                    proto::RefusalReason::FaultLatched,
                    format!(
                        "a fault is latched ({}: {}); Reset first",
                        reason.as_str_name(),
                        fault.detail
                    ),
                ),
            );
            return;
        }
        if job.valves.is_empty() || job.valves.len() > self.config.max_trial_steps as usize {
            self.send(
                &job,
                refused(
                    proto::RefusalReason::BadSchedule,
                    format!(
                        "a schedule of {} steps (1 to {} allowed)",
                        job.valves.len(),
                        self.config.max_trial_steps
                    ),
                ),
            );
            return;
        }
        // Retracted before the trial, held for one step.
        self.retract();
        if !self.faults.is_empty() {
            self.send(
                &job,
                refused(
                    proto::RefusalReason::FaultLatched,
                    "cannot retract before the trial (the fault is latched)",
                ),
            );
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
        self.send(&job, LoopEvent::Outcome(outcome));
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
mod tests {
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
    fn start_faulty(
        config: LoopConfig,
        faults: Vec<LoopFault>,
    ) -> (Controller, FakeIo, VirtualClock) {
        let clock = VirtualClock::new();
        let io = FakeIo::new(clock.reader());
        let faults = crate::faults::Faults::new(faults);
        let controller =
            Controller::spawn(faults.io(io.clone()), faults.clock(clock.clone()), config)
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
        for (report, (applied, scheduled)) in reports.iter().zip(applied[2..].iter().zip(&schedule))
        {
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

    #[test]
    fn the_watchdog_flips_every_step_and_stops_when_the_loop_dies() {
        let (mut controller, io, clock) = start_faulty(
            patient(),
            vec![LoopFault::Panic {
                trial: 1,
                step: 100,
            }],
        );
        // Idle: once a step of real time (the virtual clock stands still,
        // so the toggles are counted, not timed).
        std::thread::sleep(std::time::Duration::from_millis(300));
        let idle = io.toggles().len();
        assert!((5..=13).contains(&idle), "{idle} toggles in 300 ms idle");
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
        let (mut controller, io, _clock) = start(patient());
        let started = std::time::Instant::now();
        while started.elapsed() < std::time::Duration::from_millis(300) {
            controller.retract().expect("retracts");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let n = io.toggles().len();
        assert!((5..=13).contains(&n), "{n} toggles in 300 ms of commands");
        controller.shutdown();
    }

    #[test]
    fn shutdown_during_a_trial_aborts_it_at_the_next_step_and_returns() {
        // On the real clock (a virtual one would finish the trial first),
        // with 5 ms steps whose lateness is never a fault (the test
        // machine is busy).
        let clock = crate::daemon::clock::MonotonicClock::new();
        let io = FakeIo::new(clock.link_clock());
        let mut controller = Controller::spawn(
            io.clone(),
            clock,
            LoopConfig {
                step_ns: 5_000_000,
                late_threshold_ns: 1_000_000_000,
                max_late_ns: 1_000_000_000,
                ..patient()
            },
        )
        .expect("the loop starts");
        let watch = controller.watch();
        let (events, received) = Controller::event_queue(TRIAL_STEPS as usize);
        controller
            .run_trial(TrialJob {
                trial_id: 3,
                valves: schedule(),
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
        assert_eq!(done.reason, AbortReason::Shutdown as i32);
        assert!(done.steps < TRIAL_STEPS);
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
}
