//! One trial on the robot, as the host sees it: the schedule sent with its
//! heartbeats, the reports and outcome received; a typed refusal acted on
//! (a latched fault stops the run, a busy robot is waited for); a stream
//! that broke answered from the daemon's `LastTrial` when the trial had run.

use std::time::{Duration, Instant};

use nonaped_schemas::contract::ValveSchedule;
use nonaped_schemas::proto::{self, trial_downlink, trial_uplink};
use tonic::Streaming;

use super::HardwareRobot;
use crate::robot::RobotError;

/// How often the host asks again whether a busy robot is free.
const POLL: Duration = Duration::from_millis(50);
/// How many times a trial waits for a busy robot before it gives up.
const BUSY_WAITS: u32 = 3;

/// What the robot sent back of one trial.
pub(super) struct RobotRun {
    pub started: Option<proto::TrialStarted>,
    pub reports: Vec<proto::StepReport>,
    pub outcome: Option<proto::TrialOutcome>,
    /// Why the reports stopped short of the outcome.
    pub broken: Option<String>,
}

/// How a trial's stream ended.
enum Received {
    Run(RobotRun),
    Refused(proto::TrialRefused),
}

impl RobotRun {
    fn broken(
        started: Option<proto::TrialStarted>,
        reports: Vec<proto::StepReport>,
        why: String,
    ) -> RobotRun {
        RobotRun {
            started,
            reports,
            outcome: None,
            broken: Some(why),
        }
    }

    /// The run of trial `trial_id` in a `LastTrial` answer, if it is there
    /// whole (started, and with its outcome).
    fn from_log(log: Vec<proto::TrialDownlink>, trial_id: u64) -> Option<RobotRun> {
        let mut run = RobotRun {
            started: None,
            reports: Vec::new(),
            outcome: None,
            broken: None,
        };
        for message in log {
            match message.kind {
                Some(trial_downlink::Kind::Started(s)) => run.started = Some(s),
                Some(trial_downlink::Kind::Step(report)) => run.reports.push(report),
                Some(trial_downlink::Kind::Outcome(o)) => run.outcome = Some(o),
                Some(trial_downlink::Kind::Refused(_)) | None => {}
            }
        }
        let ours = run.started.as_ref()?.trial_id == trial_id
            && run.outcome.as_ref()?.trial_id == trial_id;
        ours.then_some(run)
    }
}

impl HardwareRobot {
    /// Runs the schedule: its run, or `None` when the robot was busy with
    /// an earlier client's trial (it has been waited for, `waits` counts
    /// it: the caller looks at the robot again and asks again). A latched
    /// fault or a schedule the robot does not take stops the run. A stream
    /// that broke is answered from `LastTrial` when the robot finished the
    /// trial.
    pub(super) fn run_once(
        &mut self,
        schedule: &ValveSchedule,
        waits: &mut u32,
    ) -> Result<Option<RobotRun>, RobotError> {
        let refused = match self.run_on_robot(schedule)? {
            Received::Run(run) if run.broken.is_some() => return Ok(Some(self.recover(run))),
            Received::Run(run) => return Ok(Some(run)),
            Received::Refused(refused) => refused,
        };
        let reason = refused.reason();
        let why = format!(
            "the robot refused the trial ({}): {}",
            reason.as_str_name(),
            refused.detail
        );
        if reason != proto::RefusalReason::Busy {
            return Err(RobotError::Stopped(why));
        }
        *waits += 1;
        if *waits > BUSY_WAITS {
            return Err(RobotError::Attempt {
                reason: format!("{why}, {BUSY_WAITS} times"),
                steps: 0,
                evidence: None,
            });
        }
        eprintln!("{why}; waiting for it to end");
        self.wait_until_idle(self.trial_limit(schedule))?;
        Ok(None)
    }

    /// The longest a trial of `schedule` can take, with its rest and a margin.
    fn trial_limit(&self, schedule: &ValveSchedule) -> Duration {
        let limits = self.hello.limits.unwrap_or_default();
        let step_ns = if limits.control_step_ns == 0 {
            nonaped_schemas::contract::CONTROL_STEP_NS
        } else {
            limits.control_step_ns
        };
        Duration::from_nanos(schedule.steps().len() as u64 * step_ns + limits.settle_ns)
            + Duration::from_secs(10)
    }

    /// Polls the status until no trial runs, for at most `limit`: the
    /// status then.
    fn wait_until_idle(&mut self, limit: Duration) -> Result<proto::ControllerStatus, RobotError> {
        let asked = Instant::now();
        loop {
            let status = self.status()?;
            if status.state() != proto::ControllerState::Running {
                return Ok(status);
            }
            if asked.elapsed() > limit {
                return Err(RobotError::Stopped(format!(
                    "the robot is still running a trial after {:.0} s",
                    limit.as_secs_f64()
                )));
            }
            std::thread::sleep(POLL);
        }
    }

    /// A trial whose stream broke: once the robot is idle, its `LastTrial`
    /// has the whole trial if the robot ran it to its outcome (the link
    /// dropped after the last step, say), and that is what the host takes
    /// instead of running it again. Otherwise the broken run stands.
    fn recover(&mut self, broken: RobotRun) -> RobotRun {
        let trial_id = self.trials;
        let limit = Duration::from_secs(2);
        match self.wait_until_idle(limit) {
            // A faulted robot (its loop died, a latched fault) finishes
            // nothing more: this attempt failed, and the run stops before
            // the next one (a daemon whose loop died exits within a
            // second: asked again later, it would be gone, and the
            // attempts spent on the link without saying why).
            Ok(status) if status.state() == proto::ControllerState::Faulted => {
                let why = status
                    .faults
                    .last()
                    .map_or("no fault given", |f| f.detail.as_str());
                self.stop_before_next = Some(format!(
                    "the robot is faulted ({why}); it runs no trial until the fault is cleared"
                ));
                return broken;
            }
            Ok(_) => {}
            Err(_) => return broken,
        }
        // The daemon keeps a trial's log right after its outcome went out.
        let asked = Instant::now();
        while asked.elapsed() < limit {
            match self.last_trial() {
                Ok(log) => {
                    if let Some(run) = RobotRun::from_log(log, trial_id) {
                        eprintln!(
                            "the link broke ({}); trial {trial_id} taken from the robot's LastTrial",
                            broken.broken.as_deref().unwrap_or("")
                        );
                        return run;
                    }
                }
                Err(_) => return broken,
            }
            std::thread::sleep(POLL);
        }
        broken
    }

    /// The daemon's reports of its last trial that started.
    fn last_trial(&mut self) -> Result<Vec<proto::TrialDownlink>, tonic::Status> {
        let request = proto::SessionRequest {
            session: self.session.clone(),
        };
        let mut control = self.control.clone();
        self.runtime.block_on(async move {
            let mut stream = control.last_trial(request).await?.into_inner();
            let mut log = Vec::new();
            while let Some(message) = stream.message().await? {
                log.push(message);
            }
            Ok(log)
        })
    }

    /// Sends the schedule and heartbeats; receives the trial's stream.
    fn run_on_robot(&mut self, schedule: &ValveSchedule) -> Result<Received, RobotError> {
        self.trials += 1;
        let start = proto::TrialUplink {
            kind: Some(trial_uplink::Kind::Start(proto::TrialStart {
                session: self.session.clone(),
                trial_id: self.trials,
                valves: schedule.steps().to_vec(),
            })),
        };
        let period = self
            .hello
            .limits
            .as_ref()
            .map_or(Duration::from_millis(20), |l| {
                Duration::from_nanos(l.heartbeat_timeout_ns / 5)
            });
        let steps = schedule.steps().len();
        let limit = self.trial_limit(schedule);
        let mut control = self.control.clone();
        let (uplink, uplink_rx) = tokio::sync::mpsc::channel(8);
        let request = self.moving(tokio_stream::wrappers::ReceiverStream::new(uplink_rx));
        self.runtime
            .block_on(async move {
                let _ = uplink.send(start).await;
                let heartbeats = tokio::spawn(heartbeats(uplink, period));
                let result = tokio::time::timeout(limit, async {
                    let stream = control.run_trial(request).await?.into_inner();
                    Ok(receive(stream, steps).await)
                })
                .await;
                heartbeats.abort();
                match result {
                    Err(_) => Ok(Received::Run(RobotRun::broken(
                        None,
                        Vec::new(),
                        format!(
                            "no outcome from the robot within {:.0} s",
                            limit.as_secs_f64()
                        ),
                    ))),
                    Ok(received) => received,
                }
            })
            .map_err(|status: tonic::Status| match status.code() {
                // Refusals the operator must see to (a daemon whose loop
                // died says Internal): the run stops.
                tonic::Code::PermissionDenied
                | tonic::Code::FailedPrecondition
                | tonic::Code::InvalidArgument
                | tonic::Code::Internal => RobotError::Stopped(format!(
                    "the robot refused the trial: {}",
                    status.message()
                )),
                _ => RobotError::Attempt {
                    reason: format!("the robot did not start the trial: {}", status.message()),
                    steps: 0,
                    evidence: None,
                },
            })
    }
}

/// A heartbeat every `period` until the stream is gone.
async fn heartbeats(uplink: tokio::sync::mpsc::Sender<proto::TrialUplink>, period: Duration) {
    let mut every = tokio::time::interval(period);
    let mut sequence = 0;
    loop {
        every.tick().await;
        sequence += 1;
        let beat = proto::TrialUplink {
            kind: Some(trial_uplink::Kind::Heartbeat(proto::Heartbeat { sequence })),
        };
        if uplink.send(beat).await.is_err() {
            break;
        }
    }
}

/// The trial's messages until its outcome, a refusal, or the stream's end.
async fn receive(mut stream: Streaming<proto::TrialDownlink>, steps: usize) -> Received {
    let mut started = None;
    let mut reports = Vec::with_capacity(steps);
    loop {
        match stream.message().await {
            Ok(Some(message)) => match message.kind {
                Some(trial_downlink::Kind::Started(s)) => started = Some(s),
                Some(trial_downlink::Kind::Step(report)) => reports.push(report),
                Some(trial_downlink::Kind::Outcome(outcome)) => {
                    return Received::Run(RobotRun {
                        started,
                        reports,
                        outcome: Some(outcome),
                        broken: None,
                    });
                }
                Some(trial_downlink::Kind::Refused(refused)) => return Received::Refused(refused),
                None => {}
            },
            Ok(None) => {
                return Received::Run(RobotRun::broken(
                    started,
                    reports,
                    "the robot's stream ended before the trial's outcome".to_owned(),
                ));
            }
            Err(status) => {
                return Received::Run(RobotRun::broken(
                    started,
                    reports,
                    format!("the link to the robot broke: {}", status.message()),
                ));
            }
        }
    }
}
