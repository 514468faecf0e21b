//! The daemon's gRPC service, `nonaped.v1.RobotControl`: sessions, the one
//! owner, trials handed to the control loop and their reports streamed
//! back. It never moves a valve itself: it asks the loop, which enforces
//! every safety rule.

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nonaped_schemas::proto;
use nonaped_schemas::proto::{trial_downlink, trial_uplink};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::control::{Controller, LinkWatch, LoopEvent, TrialJob, TrialSink};
use crate::link::services::robot_control_server::RobotControl;
use crate::link::{PROTOCOL_VERSION, TOKEN_METADATA};

/// What the service tells clients and how it judges them.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub token: String,
    /// A session lapses after this long without a request.
    pub lease: Duration,
    pub robot: proto::RobotDescription,
    pub robot_kind: proto::RobotKind,
    pub parameters_toml: String,
    /// The contact sensors' range, metres (0: not known), for the host's
    /// record: what a simulation of its trials senses.
    pub contact_threshold_m: f64,
    /// Link faults to inject (the emulator's).
    pub faults: Vec<LinkFault>,
}

/// A fault of the link the service injects into RunTrial number `trial`
/// (counted from 1 since the daemon started).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// The link drops as the report of step `step` would go out.
    DropLink { trial: u64, step: u32 },
    /// The reports from step `step` on are held back by `ms` each.
    Delay { trial: u64, step: u32, ms: u64 },
    /// The trial is refused before anything moves.
    RefuseStart { trial: u64 },
}

/// The one client that owns the robot now, for as long as its requests
/// keep coming (the wire's and the configuration's "session": its id is
/// the `session` field of every request).
#[derive(Debug)]
struct Lease {
    id: String,
    client: String,
    peer: Option<SocketAddr>,
    since: Instant,
    last_seen: Instant,
}

#[derive(Debug)]
struct Shared {
    controller: Controller,
    config: ServiceConfig,
    lease: Mutex<Option<Lease>>,
    /// Every report of the last trial, for a host that lost them.
    last_trial: Mutex<Vec<proto::TrialDownlink>>,
    /// Trials asked for, shared with [`RobotService::trial_counter`]'s
    /// readers without the rest.
    requests: Arc<AtomicU64>,
    sessions: AtomicU64,
}

/// The service; clones share one daemon.
#[derive(Debug, Clone)]
pub struct RobotService {
    shared: Arc<Shared>,
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Compares secrets in time independent of where they differ.
fn same_secret(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

impl RobotService {
    pub fn new(controller: Controller, config: ServiceConfig) -> RobotService {
        RobotService {
            shared: Arc::new(Shared {
                controller,
                config,
                lease: Mutex::new(None),
                last_trial: Mutex::new(Vec::new()),
                requests: Arc::new(AtomicU64::new(0)),
                sessions: AtomicU64::new(0),
            }),
        }
    }

    /// The control loop behind the service.
    pub fn controller(&self) -> &Controller {
        &self.shared.controller
    }

    /// Refuses a schedule the robot cannot run: no steps, more than it
    /// runs, or valves beyond its 24.
    fn check_schedule(&self, valves: &[u32]) -> Result<(), Status> {
        let max = self.shared.controller.config().max_trial_steps as usize;
        if valves.is_empty() || valves.len() > max {
            return Err(Status::invalid_argument(format!(
                "a schedule of {} steps: this robot runs 1 to {max}",
                valves.len()
            )));
        }
        if let Some((step, word)) = valves.iter().enumerate().find(|(_, w)| **w >> 24 != 0) {
            return Err(Status::invalid_argument(format!(
                "step {step}: valve word {word:#x} names valves beyond the 24 the robot has"
            )));
        }
        Ok(())
    }

    /// A trial's heartbeats in, each renewing the lease; a broken or closed
    /// stream is a lost link.
    async fn heartbeats(
        self,
        mut inbound: Streaming<proto::TrialUplink>,
        watch: Arc<LinkWatch>,
        session: String,
    ) {
        loop {
            match inbound.message().await {
                Ok(Some(proto::TrialUplink {
                    kind: Some(trial_uplink::Kind::Heartbeat(_)),
                })) => {
                    watch.beat();
                    let _ = self.owner(&session);
                }
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => {
                    watch.lose();
                    break;
                }
            }
        }
    }

    /// Checks that `session` owns the robot, and renews its lease.
    fn owner(&self, session: &str) -> Result<(), Status> {
        let mut current = lock(&self.shared.lease);
        match current.as_mut() {
            Some(s)
                if same_secret(&s.id, session)
                    && s.last_seen.elapsed() <= self.shared.config.lease =>
            {
                s.last_seen = Instant::now();
                Ok(())
            }
            Some(s) if same_secret(&s.id, session) => Err(Status::permission_denied(
                "the session lapsed (no request for longer than the lease): say Hello again",
            )),
            _ => Err(Status::permission_denied(
                "not the robot's owner: open a session with Hello first",
            )),
        }
    }

    /// A call that moves the robot: the token on its metadata
    /// ([`TOKEN_METADATA`]) and the owner's session.
    pub fn mover<T>(&self, request: &Request<T>, session: &str) -> Result<(), Status> {
        let token = request
            .metadata()
            .get(TOKEN_METADATA)
            .and_then(|value| value.to_str().ok())
            .unwrap_or("");
        if !same_secret(token, &self.shared.config.token) {
            return Err(Status::unauthenticated(format!(
                "a call that moves the robot needs the daemon's token in its {TOKEN_METADATA} metadata"
            )));
        }
        self.owner(session)
    }

    /// The status, for the owner of the robot only.
    pub fn owned_status(&self, session: &str) -> Result<proto::ControllerStatus, Status> {
        self.owner(session)?;
        Ok(self.status())
    }

    /// Whether `session` owns the robot (renewing its lease).
    pub fn session_ok(&self, session: &str) -> bool {
        self.owner(session).is_ok()
    }

    /// Trials asked for since the daemon started (refused ones included).
    pub fn trials_requested(&self) -> u64 {
        self.shared.requests.load(Ordering::SeqCst)
    }

    /// [`RobotService::trials_requested`] for what the control loop's own
    /// I/O holds (the emulated world counts its trials by it): it reads the
    /// count alone and keeps nothing else of the service alive. A service
    /// kept by the loop's I/O would form a cycle through the controller,
    /// and once the loop ended, its thread would drop the controller and
    /// wait on itself.
    pub fn trial_counter(&self) -> impl Fn() -> u64 + Send + Sync + 'static {
        let requests = Arc::clone(&self.shared.requests);
        move || requests.load(Ordering::SeqCst)
    }

    fn status(&self) -> proto::ControllerStatus {
        let mut status = self.shared.controller.status();
        if let Some(s) = lock(&self.shared.lease).as_ref()
            && s.last_seen.elapsed() <= self.shared.config.lease
        {
            status.owner = match s.peer {
                Some(peer) => format!("{} ({peer})", s.client),
                None => s.client.clone(),
            };
        }
        status
    }

    /// A command the control loop did not take: once the loop has died,
    /// an internal error saying so (the daemon is faulted and exits);
    /// otherwise the robot is busy.
    fn refusal(&self, why: String) -> Status {
        if self.shared.controller.died().is_some() {
            Status::internal(format!(
                "{why}: this daemon is faulted and exits; its supervisor restarts it"
            ))
        } else {
            Status::unavailable(why)
        }
    }

    fn fault(&self, trial: u64, matches: impl Fn(&LinkFault) -> bool) -> Option<LinkFault> {
        self.shared
            .config
            .faults
            .iter()
            .copied()
            .find(|f| matches(f) && fault_trial(f) == trial)
    }
}

fn fault_trial(fault: &LinkFault) -> u64 {
    match *fault {
        LinkFault::DropLink { trial, .. }
        | LinkFault::Delay { trial, .. }
        | LinkFault::RefuseStart { trial } => trial,
    }
}

/// The daemon's log line of a trial, on stderr, for the operator (and the
/// tests): how it ended, that everything was retracted, its timing.
fn journal(trial: u64, outcome: &proto::TrialOutcome) {
    let reason = proto::AbortReason::try_from(outcome.reason).unwrap_or_default();
    let how = if outcome.completed {
        "completed".to_owned()
    } else if reason == proto::AbortReason::Late {
        format!(
            "ran late, not to be scored ({}: {})",
            reason.as_str_name(),
            outcome.detail
        )
    } else {
        format!("aborted ({}: {})", reason.as_str_name(), outcome.detail)
    };
    eprintln!(
        "trial {trial} (host's {}): {how} after {} steps; all actuators retracted; {} late steps, {} skipped, latest {:.3} ms",
        outcome.trial_id,
        outcome.steps,
        outcome.late_steps,
        outcome.skipped_steps,
        outcome.max_lateness_ns as f64 / 1e6
    );
}

fn downlink(kind: trial_downlink::Kind) -> proto::TrialDownlink {
    proto::TrialDownlink { kind: Some(kind) }
}

/// A session id: 128 bits from the operating system's random source, so
/// that no one can guess the owner's session (the token is still checked
/// at Hello). `n` is mixed in should the source ever fail.
fn session_id(n: u64) -> String {
    let mut bytes = [0u8; 16];
    let mut filled = 0;
    while filled < bytes.len() {
        match rustix::rand::getrandom(&mut bytes[filled..], rustix::rand::GetRandomFlags::empty()) {
            Err(rustix::io::Errno::INTR) => {}
            Ok(0) | Err(_) => break,
            Ok(k) => filled += k,
        }
    }
    if filled < bytes.len() {
        // No random source (a kernel before 3.17): still unique, logged.
        eprintln!("warning: the kernel's random source failed; session ids are guessable");
        bytes[..8].copy_from_slice(&crate::daemon::clock::unix_now_ns().to_le_bytes());
        bytes[8..].copy_from_slice(&(n ^ u64::from(std::process::id()) << 32).to_le_bytes());
    }
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

type DownlinkStream = Pin<Box<dyn Stream<Item = Result<proto::TrialDownlink, Status>> + Send>>;

#[tonic::async_trait]
impl RobotControl for RobotService {
    async fn hello(
        &self,
        request: Request<proto::HelloRequest>,
    ) -> Result<Response<proto::HelloReply>, Status> {
        let peer = request.remote_addr();
        let hello = request.into_inner();
        if hello.protocol_version != PROTOCOL_VERSION {
            return Err(Status::failed_precondition(format!(
                "protocol version mismatch: this daemon speaks version {PROTOCOL_VERSION}, the client version {}; update the older of the two",
                hello.protocol_version
            )));
        }
        if !same_secret(&hello.token, &self.shared.config.token) {
            return Err(Status::unauthenticated(
                "wrong token: the client's token file does not hold the daemon's token",
            ));
        }
        let id = {
            let mut current = lock(&self.shared.lease);
            if let Some(s) = current.as_ref()
                && s.last_seen.elapsed() <= self.shared.config.lease
            {
                return Err(Status::resource_exhausted(format!(
                    "the robot is in use by {}{} (connected {:.0} s ago); one client drives it at a time",
                    s.client,
                    s.peer.map(|p| format!(" from {p}")).unwrap_or_default(),
                    s.since.elapsed().as_secs_f64()
                )));
            }
            let n = self.shared.sessions.fetch_add(1, Ordering::SeqCst);
            let id = session_id(n);
            *current = Some(Lease {
                id: id.clone(),
                client: if hello.client.is_empty() {
                    "a client".to_owned()
                } else {
                    hello.client
                },
                peer,
                since: Instant::now(),
                last_seen: Instant::now(),
            });
            id
        };
        let loop_config = self.shared.controller.config();
        let lease = self.shared.config.lease;
        Ok(Response::new(proto::HelloReply {
            protocol_version: PROTOCOL_VERSION,
            session: id,
            robot: Some(self.shared.config.robot.clone()),
            robot_kind: self.shared.config.robot_kind as i32,
            status: Some(self.status()),
            last_abort: self.shared.controller.take_last_abort(),
            limits: Some(proto::DaemonLimits {
                max_trial_steps: loop_config.max_trial_steps,
                control_step_ns: loop_config.step_ns,
                heartbeat_timeout_ns: loop_config.heartbeat_timeout_ns,
                session_lease_ns: lease.as_nanos() as u64,
                sensed_feet: u32::from(self.shared.controller.sensed_feet()),
                max_late_ns: loop_config.max_late_ns,
                settle_ns: loop_config.settle_ns,
                contact_threshold_m: self.shared.config.contact_threshold_m,
            }),
            daemon_version: env!("CARGO_PKG_VERSION").to_owned(),
            robot_parameters_toml: self.shared.config.parameters_toml.clone(),
        }))
    }

    type RunTrialStream = DownlinkStream;

    async fn run_trial(
        &self,
        request: Request<Streaming<proto::TrialUplink>>,
    ) -> Result<Response<Self::RunTrialStream>, Status> {
        let metadata_only = Request::from_parts(request.metadata().clone(), Default::default(), ());
        let mut inbound = request.into_inner();
        let first = inbound
            .message()
            .await?
            .ok_or_else(|| Status::invalid_argument("the trial's stream ended before its start"))?;
        let Some(trial_uplink::Kind::Start(start)) = first.kind else {
            return Err(Status::invalid_argument(
                "a trial's first message must be its TrialStart",
            ));
        };
        self.mover(&metadata_only, &start.session)?;
        self.check_schedule(&start.valves)?;
        let trial = self.shared.requests.fetch_add(1, Ordering::SeqCst) + 1;
        if self
            .fault(trial, |f| matches!(f, LinkFault::RefuseStart { .. }))
            .is_some()
        {
            return Err(Status::unavailable(format!(
                "the robot refused to start trial {trial} (injected fault)"
            )));
        }
        let steps = start.valves.len();
        let watch = self.shared.controller.watch();
        // Reports out: the loop's report thread hands them to this sink,
        // which streams them to the client; whatever the client misses is
        // kept for LastTrial.
        let (sender, receiver) = tokio::sync::mpsc::channel(steps + 8);
        let sink = ClientSink {
            service: self.clone(),
            trial,
            watch: Arc::clone(&watch),
            client: sender,
            log: Vec::with_capacity(steps + 2),
            connected: true,
        };
        self.shared
            .controller
            .run_trial(TrialJob {
                trial_id: start.trial_id,
                valves: start.valves,
                watch: Arc::clone(&watch),
                sink: Box::new(sink),
            })
            .map_err(|why| self.refusal(why))?;

        tokio::spawn(self.clone().heartbeats(inbound, watch, start.session));
        Ok(Response::new(Box::pin(ReceiverStream::new(receiver))))
    }

    type LastTrialStream = DownlinkStream;

    async fn last_trial(
        &self,
        request: Request<proto::SessionRequest>,
    ) -> Result<Response<Self::LastTrialStream>, Status> {
        self.owner(&request.get_ref().session)?;
        let reports: Vec<Result<proto::TrialDownlink, Status>> = lock(&self.shared.last_trial)
            .iter()
            .cloned()
            .map(Ok)
            .collect();
        Ok(Response::new(Box::pin(tokio_stream::iter(reports))))
    }

    async fn retract(
        &self,
        request: Request<proto::SessionRequest>,
    ) -> Result<Response<proto::ControllerStatus>, Status> {
        self.mover(&request, &request.get_ref().session)?;
        self.shared
            .controller
            .retract()
            .map_err(|why| self.refusal(why))?;
        Ok(Response::new(self.status()))
    }

    async fn status(
        &self,
        request: Request<proto::SessionRequest>,
    ) -> Result<Response<proto::ControllerStatus>, Status> {
        self.owner(&request.get_ref().session)?;
        Ok(Response::new(self.status()))
    }

    async fn e_stop(
        &self,
        request: Request<proto::EStopRequest>,
    ) -> Result<Response<proto::ControllerStatus>, Status> {
        let stop = request.into_inner();
        let by_token =
            !stop.token.is_empty() && same_secret(&stop.token, &self.shared.config.token);
        if !by_token {
            self.owner(&stop.session)?;
        }
        self.shared
            .controller
            .estop("EStop requested by a client")
            .map_err(|why| self.refusal(why))?;
        // The loop takes the command within a step; the status shows it then.
        tokio::time::sleep(Duration::from_nanos(
            2 * self.shared.controller.config().step_ns,
        ))
        .await;
        Ok(Response::new(self.status()))
    }

    async fn reset(
        &self,
        request: Request<proto::SessionRequest>,
    ) -> Result<Response<proto::ControllerStatus>, Status> {
        self.mover(&request, &request.get_ref().session)?;
        let controller = self.clone();
        tokio::task::spawn_blocking(move || controller.shared.controller.reset())
            .await
            .map_err(|err| Status::internal(err.to_string()))?
            .map_err(Status::failed_precondition)?;
        Ok(Response::new(self.status()))
    }

    async fn goodbye(
        &self,
        request: Request<proto::SessionRequest>,
    ) -> Result<Response<proto::ControllerStatus>, Status> {
        self.owner(&request.get_ref().session)?;
        *lock(&self.shared.lease) = None;
        Ok(Response::new(self.status()))
    }
}

/// A trial's events on their way to the host that asked for it: streamed
/// (with the emulator's link faults for trial `trial`), and kept whole for
/// `LastTrial` once the trial has ended. Runs on the loop's report thread.
struct ClientSink {
    service: RobotService,
    trial: u64,
    watch: Arc<LinkWatch>,
    client: tokio::sync::mpsc::Sender<Result<proto::TrialDownlink, Status>>,
    log: Vec<proto::TrialDownlink>,
    connected: bool,
}

impl TrialSink for ClientSink {
    fn event(&mut self, event: LoopEvent) {
        let trial = self.trial;
        let (message, step) = match event {
            LoopEvent::Refused(refused) => (downlink(trial_downlink::Kind::Refused(refused)), None),
            LoopEvent::Started(started) => (downlink(trial_downlink::Kind::Started(started)), None),
            LoopEvent::Step(report) => {
                let step = report.step;
                (downlink(trial_downlink::Kind::Step(report)), Some(step))
            }
            LoopEvent::Outcome(outcome) => {
                journal(trial, &outcome);
                (downlink(trial_downlink::Kind::Outcome(outcome)), None)
            }
        };
        // A trial the loop refused never started: not one for LastTrial.
        if !matches!(message.kind, Some(trial_downlink::Kind::Refused(_))) {
            self.log.push(message.clone());
        }
        if !self.connected {
            return;
        }
        let service = &self.service;
        let dropped = step.is_some_and(|s| {
            service
                .fault(
                    trial,
                    |f| matches!(f, LinkFault::DropLink { step, .. } if *step == s),
                )
                .is_some()
        });
        if dropped {
            let _ = self.client.blocking_send(Err(Status::unavailable(format!(
                "the link dropped at step {} of trial {trial} (injected fault)",
                step.unwrap_or(0)
            ))));
            self.connected = false;
            self.watch.lose();
            return;
        }
        let delay = step.and_then(|s| {
            match service.fault(trial, |f| matches!(f, LinkFault::Delay { .. })) {
                Some(LinkFault::Delay { step: from, ms, .. }) if s >= from => Some(ms),
                _ => None,
            }
        });
        if let Some(ms) = delay {
            std::thread::sleep(Duration::from_millis(ms));
        }
        if self.client.blocking_send(Ok(message)).is_err() {
            self.connected = false;
            self.watch.lose();
        }
    }
}

impl Drop for ClientSink {
    /// The trial has ended (or the loop has): the last trial that started
    /// is LastTrial's; a refused one leaves the one before.
    fn drop(&mut self) {
        if !self.log.is_empty() {
            *lock(&self.service.shared.last_trial) = std::mem::take(&mut self.log);
        }
    }
}
