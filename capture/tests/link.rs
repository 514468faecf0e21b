//! The daemon's safety rules over real gRPC on loopback, against the fake
//! GPIO on a virtual clock: what a client may and may not make the robot do.

use std::time::Duration;

use nonaped_capture::daemon::clock::{Clock, MonotonicClock, VirtualClock};
use nonaped_capture::daemon::control::{Controller, LoopConfig};
use nonaped_capture::daemon::io::{FakeIo, retracts_all};
use nonaped_capture::daemon::server;
use nonaped_capture::daemon::service::{RobotService, ServiceConfig};
use nonaped_capture::faults::{Faults, LoopFault};
use nonaped_capture::link::PROTOCOL_VERSION;
use nonaped_capture::link::services::robot_control_client::RobotControlClient;
use nonaped_schemas::proto::{self, trial_downlink, trial_uplink};
use tonic::transport::Channel;

const TOKEN: &str = "s3cret";

struct Daemon {
    io: FakeIo,
    url: String,
    runtime: tokio::runtime::Runtime,
    served: tokio::task::JoinHandle<Result<(), server::ServeError>>,
}

fn daemon() -> Daemon {
    daemon_with(Vec::new())
}

/// A daemon whose loop injects `faults`.
fn daemon_with(faults: Vec<LoopFault>) -> Daemon {
    let clock = VirtualClock::new();
    let io = FakeIo::new(clock.reader());
    let config = LoopConfig {
        // Virtual time runs far ahead of the test's real heartbeats.
        heartbeat_timeout_ns: u64::MAX,
        ..LoopConfig::default()
    };
    let faults = Faults::new(faults);
    daemon_on(io.clone(), faults.io(io), faults.clock(clock), config)
}

/// A daemon whose trials take real time: 5 ms steps, lateness no fault
/// (the test machine is busy).
fn daemon_in_real_time() -> Daemon {
    let clock = MonotonicClock::new();
    let io = FakeIo::new(clock.link_clock());
    let config = LoopConfig {
        step_ns: 5_000_000,
        heartbeat_timeout_ns: u64::MAX,
        late_threshold_ns: 1_000_000_000,
        max_late_ns: 1_000_000_000,
        settle_ns: 10_000_000,
        ..LoopConfig::default()
    };
    daemon_on(io.clone(), io, clock, config)
}

/// A daemon on `lines` (`io`, perhaps with faults around it), the fake
/// the test looks at.
fn daemon_on(
    io: FakeIo,
    lines: impl nonaped_capture::daemon::io::RobotIo,
    clock: impl Clock,
    config: LoopConfig,
) -> Daemon {
    let controller = Controller::spawn(lines, clock, config).expect("the loop starts");
    let service = RobotService::new(
        controller,
        ServiceConfig {
            token: TOKEN.to_owned(),
            lease: Duration::from_secs(30),
            robot: proto::RobotDescription {
                name: "fake".to_owned(),
                ..Default::default()
            },
            robot_kind: proto::RobotKind::Hardware,
            parameters_toml: String::new(),
            contact_threshold_m: 0.0,
            faults: Vec::new(),
        },
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .expect("bind");
    let url = format!("http://{}", listener.local_addr().expect("address"));
    let served = runtime.spawn(server::serve(
        listener,
        None,
        server::routes(service.clone()),
        service,
    ));
    Daemon {
        io,
        url,
        runtime,
        served,
    }
}

impl Daemon {
    fn client(&self) -> RobotControlClient<Channel> {
        self.runtime
            .block_on(RobotControlClient::connect(self.url.clone()))
            .expect("connects")
    }

    fn hello(
        &self,
        client: &mut RobotControlClient<Channel>,
        version: u32,
        token: &str,
    ) -> Result<proto::HelloReply, tonic::Status> {
        self.runtime
            .block_on(client.hello(proto::HelloRequest {
                protocol_version: version,
                token: token.to_owned(),
                client: "test".to_owned(),
            }))
            .map(tonic::Response::into_inner)
    }

    /// Sends a trial and collects the daemon's answer.
    fn trial(
        &self,
        client: &mut RobotControlClient<Channel>,
        session: &str,
        valves: Vec<u32>,
    ) -> Result<Vec<proto::TrialDownlink>, tonic::Status> {
        let start = proto::TrialUplink {
            kind: Some(trial_uplink::Kind::Start(proto::TrialStart {
                session: session.to_owned(),
                trial_id: 1,
                valves,
            })),
        };
        self.runtime.block_on(async {
            let (uplink, rx) = tokio::sync::mpsc::channel(4);
            uplink.send(start).await.expect("queued");
            let mut stream = client
                .run_trial(moving(tokio_stream::wrappers::ReceiverStream::new(rx)))
                .await?
                .into_inner();
            let mut out = Vec::new();
            while let Some(message) = stream.message().await? {
                let last = matches!(message.kind, Some(trial_downlink::Kind::Outcome(_)));
                out.push(message);
                if last {
                    break;
                }
            }
            drop(uplink);
            Ok(out)
        })
    }
}

/// The refusal that is a stream's only message.
fn only_refusal(messages: &[proto::TrialDownlink]) -> &proto::TrialRefused {
    match messages {
        [
            proto::TrialDownlink {
                kind: Some(trial_downlink::Kind::Refused(refused)),
            },
        ] => refused,
        other => panic!("not a refusal: {other:?}"),
    }
}

impl Daemon {
    /// The daemon's LastTrial answer.
    fn last_trial(
        &self,
        client: &mut RobotControlClient<Channel>,
        session: &str,
    ) -> Vec<proto::TrialDownlink> {
        self.runtime.block_on(async {
            let mut stream = client
                .last_trial(proto::SessionRequest {
                    session: session.to_owned(),
                })
                .await
                .expect("LastTrial")
                .into_inner();
            let mut log = Vec::new();
            while let Some(message) = stream.message().await.expect("a message") {
                log.push(message);
            }
            log
        })
    }
}

#[test]
fn a_trial_asked_for_while_another_runs_is_refused_busy_and_refusals_keep_last_trial() {
    let daemon = daemon_in_real_time();
    let mut client = daemon.client();
    let owner = daemon
        .hello(&mut client, PROTOCOL_VERSION, TOKEN)
        .expect("hello");
    // A first trial, 1.05 s, from a second connection of the same owner.
    let first = {
        let url = daemon.url.clone();
        let session = owner.session.clone();
        std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            runtime.block_on(async {
                let mut client = RobotControlClient::connect(url).await.expect("connects");
                let (uplink, rx) = tokio::sync::mpsc::channel(4);
                let start = proto::TrialUplink {
                    kind: Some(trial_uplink::Kind::Start(proto::TrialStart {
                        session,
                        trial_id: 41,
                        valves: schedule(),
                    })),
                };
                uplink.send(start).await.expect("queued");
                let mut stream = client
                    .run_trial(moving(tokio_stream::wrappers::ReceiverStream::new(rx)))
                    .await
                    .expect("started")
                    .into_inner();
                let mut n = 0;
                let mut last = None;
                while let Some(message) = stream.message().await.expect("a message") {
                    n += 1;
                    last = Some(message);
                }
                drop(uplink);
                (n, last)
            })
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    let busy = daemon
        .trial(&mut client, &owner.session, vec![0; 5])
        .expect("a typed refusal, not a broken link");
    assert_eq!(only_refusal(&busy).reason(), proto::RefusalReason::Busy);
    // The first trial ran on, whole.
    let (messages, last) = first.join().expect("the first trial");
    assert_eq!(messages, 1 + 210 + 1, "the last: {last:?}");
    let kept = daemon.last_trial(&mut client, &owner.session);
    assert_eq!(kept.len(), 212);
    assert!(matches!(
        &kept[0].kind,
        Some(trial_downlink::Kind::Started(s)) if s.trial_id == 41
    ));
    // A latched fault's refusal keeps it too.
    daemon
        .runtime
        .block_on(client.e_stop(proto::EStopRequest {
            session: owner.session.clone(),
            token: String::new(),
        }))
        .expect("stopped");
    let latched = daemon
        .trial(&mut client, &owner.session, vec![0; 5])
        .expect("a typed refusal");
    assert_eq!(
        only_refusal(&latched).reason(),
        proto::RefusalReason::FaultLatched
    );
    assert_eq!(daemon.last_trial(&mut client, &owner.session), kept);
}

/// A request that moves the robot: the token on its metadata.
fn moving<T>(message: T) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.metadata_mut().insert(
        nonaped_capture::link::TOKEN_METADATA,
        TOKEN.parse().expect("ASCII"),
    );
    request
}

fn schedule() -> Vec<u32> {
    (0..210u32).map(|k| k * 48_271 % (1 << 24)).collect()
}

#[test]
fn a_trial_over_the_link_starts_and_ends_all_retracted_and_reports_what_was_applied() {
    let daemon = daemon();
    let mut client = daemon.client();
    let hello = daemon
        .hello(&mut client, PROTOCOL_VERSION, TOKEN)
        .expect("welcome");
    assert_eq!(hello.robot.expect("robot").name, "fake");
    let schedule = schedule();
    let messages = daemon
        .trial(&mut client, &hello.session, schedule.clone())
        .expect("runs");
    let reports: Vec<&proto::StepReport> = messages
        .iter()
        .filter_map(|m| match &m.kind {
            Some(trial_downlink::Kind::Step(s)) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(reports.len(), 210);
    let words: Vec<u32> = daemon.io.applied().iter().map(|a| a.valves).collect();
    // Start-up, before the trial, the schedule, after the trial.
    assert!(retracts_all(words[0]) && retracts_all(words[1]));
    assert!(retracts_all(*words.last().expect("words")));
    assert_eq!(&words[2..212], &schedule[..]);
    let reported: Vec<u32> = reports.iter().map(|r| r.valves).collect();
    assert_eq!(reported, schedule);
    match &messages.last().and_then(|m| m.kind.clone()) {
        Some(trial_downlink::Kind::Outcome(outcome)) => assert!(outcome.completed),
        other => panic!("no outcome: {other:?}"),
    }
    // The robot keeps the trial's reports for a host that lost them.
    let again: Vec<proto::TrialDownlink> = daemon.runtime.block_on(async {
        let mut stream = client
            .last_trial(proto::SessionRequest {
                session: hello.session.clone(),
            })
            .await
            .expect("last trial")
            .into_inner();
        let mut out = Vec::new();
        while let Some(message) = stream.message().await.expect("reads") {
            out.push(message);
        }
        out
    });
    assert_eq!(again, messages);
}

#[test]
fn bad_schedules_move_nothing_and_strangers_are_turned_away() {
    let daemon = daemon();
    let mut client = daemon.client();
    // A wrong version or token is refused, saying which.
    let version = daemon
        .hello(&mut client, PROTOCOL_VERSION + 1, TOKEN)
        .expect_err("refused");
    assert!(
        version.message().contains("protocol version"),
        "{}",
        version.message()
    );
    let token = daemon
        .hello(&mut client, PROTOCOL_VERSION, "guess")
        .expect_err("refused");
    assert_eq!(token.code(), tonic::Code::Unauthenticated);
    assert!(token.message().contains("wrong token"));
    let owner = daemon
        .hello(&mut client, PROTOCOL_VERSION, TOKEN)
        .expect("welcome");
    // One client at a time.
    let mut other = daemon.client();
    let second = daemon
        .hello(&mut other, PROTOCOL_VERSION, TOKEN)
        .expect_err("busy");
    assert!(second.message().contains("in use"), "{}", second.message());
    // The wrong shape is refused before any valve moves.
    let before = daemon.io.applied().len();
    for bad in [vec![0; 211], Vec::new(), vec![1 << 24; 210]] {
        let refused = daemon
            .trial(&mut client, &owner.session, bad)
            .expect_err("refused");
        assert_eq!(
            refused.code(),
            tonic::Code::InvalidArgument,
            "{}",
            refused.message()
        );
    }
    // Nor does a trial from someone who is not the owner.
    let stranger = daemon
        .trial(&mut other, "not-a-session", schedule())
        .expect_err("refused");
    assert_eq!(stranger.code(), tonic::Code::PermissionDenied);
    assert_eq!(daemon.io.applied().len(), before);
    // The owner's session alone does not move the robot: the token rides
    // on every call that does.
    let bare = daemon
        .runtime
        .block_on(client.retract(proto::SessionRequest {
            session: owner.session.clone(),
        }))
        .expect_err("no token");
    assert_eq!(bare.code(), tonic::Code::Unauthenticated);
    assert_eq!(daemon.io.applied().len(), before);
    // EStop by token from anyone; it latches, so the owner's trial is refused.
    let stopped = daemon
        .runtime
        .block_on(other.e_stop(proto::EStopRequest {
            session: String::new(),
            token: TOKEN.to_owned(),
        }))
        .expect("stopped")
        .into_inner();
    assert_eq!(stopped.state, proto::ControllerState::Faulted as i32);
    let latched = daemon
        .trial(&mut client, &owner.session, schedule())
        .expect("a typed refusal, not a broken link");
    let refused = only_refusal(&latched);
    assert_eq!(refused.reason(), proto::RefusalReason::FaultLatched);
    assert!(refused.detail.contains("Reset"), "{}", refused.detail);
    assert!(retracts_all(
        daemon.io.applied().last().expect("applied").valves
    ));
    // Reset, and the robot runs again; Goodbye frees it for the other client.
    let session = proto::SessionRequest {
        session: owner.session.clone(),
    };
    daemon
        .runtime
        .block_on(client.reset(moving(session.clone())))
        .expect("reset");
    assert!(
        daemon
            .trial(&mut client, &owner.session, vec![0; 5])
            .is_ok()
    );
    daemon
        .runtime
        .block_on(client.goodbye(session))
        .expect("goodbye");
    assert!(daemon.hello(&mut other, PROTOCOL_VERSION, TOKEN).is_ok());
}

#[test]
fn a_panic_in_the_control_loop_retracts_faults_the_daemon_and_ends_it_with_an_error() {
    let daemon = daemon_with(vec![LoopFault::Panic { trial: 1, step: 50 }]);
    let mut client = daemon.client();
    let hello = daemon
        .hello(&mut client, PROTOCOL_VERSION, TOKEN)
        .expect("welcome");
    let schedule = schedule();
    let messages = daemon
        .trial(&mut client, &hello.session, schedule.clone())
        .expect("the stream ends");
    // Steps 0 to 49 reported, then the stream ends with no outcome.
    assert!(
        messages
            .iter()
            .all(|m| !matches!(m.kind, Some(trial_downlink::Kind::Outcome(_))))
    );
    let session = proto::SessionRequest {
        session: hello.session.clone(),
    };
    // Faulted once the unwinding is over (the stream ends as it starts).
    let status = (0..500)
        .find_map(|_| {
            let status = daemon
                .runtime
                .block_on(client.status(session.clone()))
                .expect("status")
                .into_inner();
            if status.state == proto::ControllerState::Faulted as i32 {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(2));
            None
        })
        .expect("the daemon says it is faulted");
    // The last word the valves got is all-retract, right after step 50's.
    let words: Vec<u32> = daemon.io.applied().iter().map(|a| a.valves).collect();
    assert_eq!(words[words.len() - 2], schedule[50]);
    assert!(retracts_all(*words.last().expect("words")));
    assert!(
        status
            .faults
            .iter()
            .any(|f| f.reason == proto::AbortReason::LoopDied as i32
                && f.detail.contains("panicked"))
    );
    // EStop and Retract fail loudly rather than answer a stale status;
    // another trial is refused.
    let estop = daemon
        .runtime
        .block_on(client.e_stop(proto::EStopRequest {
            session: hello.session.clone(),
            token: String::new(),
        }))
        .expect_err("no loop to stop");
    assert_eq!(estop.code(), tonic::Code::Internal);
    assert!(estop.message().contains("panicked"), "{}", estop.message());
    let retract = daemon
        .runtime
        .block_on(client.retract(moving(session)))
        .expect_err("no loop to retract");
    assert_eq!(retract.code(), tonic::Code::Internal);
    let refused = daemon
        .trial(&mut client, &hello.session, schedule)
        .expect_err("refused");
    assert_eq!(refused.code(), tonic::Code::Internal);
    assert_eq!(
        daemon.io.applied().len(),
        words.len(),
        "nothing moved after"
    );
    // The daemon stops serving, with the loop's death as its error.
    let served = daemon
        .runtime
        .block_on(async { tokio::time::timeout(Duration::from_secs(10), daemon.served).await })
        .expect("the daemon stops within its grace")
        .expect("joins");
    let err = served.expect_err("an error");
    assert!(err.to_string().contains("panicked"), "{err}");
}
