//! The hardware path's tests whose claims are about real time: trials at
//! the robot's own pace (`--speed realtime`), or the README's example with
//! the daemon's default limits, where a host held back 100 ms loses its
//! trial. A machine busy with other tests holds a process back that long
//! now and then (a calibration beside one keeps both cores busy for
//! minutes), and a trial aborted late is, rightly, one more failed attempt:
//! so `scripts/test` runs these after all the others, one at a time
//! (`cargo test -p nonaped-tests --test it -- hardware::realtime::
//! --test-threads 1`), and skips them in the run of the others.
//!
//! Alone is not idle: CI's machines are shared, and a step held back
//! 13 ms three trials running has been seen there with nothing else of
//! ours running. So these tests relax the loop's limits (`RELAXED_TIMING`)
//! where their claim is not the loop's timing, and set aside, printed,
//! the attempts the loop failed for its timing: the daemon is right to
//! fail them, and they say nothing of the claim under test.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use nonaped_schemas::{Recording, proto};

use super::{
    Emulator, KillOnDrop, RELAXED_TIMING, assert_complete, assert_log_times_never_go_back, read,
};
use crate::support::{binary, succeeded};

/// The README's emulator example, its lines run as written (the viewer's
/// line aside: `view --save` is tested above) from a fresh emulator: seed
/// 1's sideways gaits once walked the emulated robot out of the camera's
/// image at generation 0, trial 27, before the emulator had the cage's walls.
#[test]
fn the_readme_emulator_example_runs_all_three_generations_as_written() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md"))
        .expect("the README");
    let block = readme
        .split("Without a robot, the emulator serves")
        .nth(1)
        .and_then(|rest| rest.split("```sh\n").nth(1))
        .and_then(|block| block.split("```").next())
        .expect("the README's emulator example");
    let lines: Vec<&str> = block
        .lines()
        .map(|line| line.split(" #").next().unwrap_or(line).trim())
        .filter(|line| !line.is_empty() && !line.starts_with("analyze view"))
        .collect();
    let dir = tempfile::tempdir().expect("dir");
    let bin = binary("evolve")
        .parent()
        .expect("the binaries' folder")
        .to_owned();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    // A background line is the shell's process itself (exec), so that
    // stopping it stops the program.
    let shell = |line: &str, background: bool| {
        let script = if background {
            format!("exec {line}")
        } else {
            line.to_owned()
        };
        let mut command = Command::new("sh");
        command
            .args(["-c", &script])
            .current_dir(dir.path())
            .env("PATH", &path);
        command
    };
    let mut emulator = None;
    let mut outputs = Vec::new();
    for line in &lines {
        if let Some(background) = line.strip_suffix('&') {
            let journal = dir.path().join("background.log");
            let mut child = shell(background.trim(), true)
                .stdout(Stdio::piped())
                .stderr(std::fs::File::create(&journal).expect("a log"))
                .spawn()
                .expect("the emulator starts");
            let mut first = String::new();
            BufReader::new(child.stdout.take().expect("stdout"))
                .read_line(&mut first)
                .expect("reads");
            assert!(
                first.starts_with("listening on "),
                "{line}: {first:?} (port 50051 taken by another run of this test?)\n{}",
                std::fs::read_to_string(&journal).unwrap_or_default()
            );
            emulator = Some(KillOnDrop(child));
        } else {
            let output = shell(line, false).output().expect("runs");
            succeeded(&output);
            outputs.push((line.to_string(), output));
        }
    }
    assert!(emulator.is_some(), "no emulator in {lines:?}");
    assert_log_times_never_go_back(&dir.path().join("hw.mcap"));
    let recording = read(&dir.path().join("hw.mcap"));
    assert_eq!(recording.run.robot_kind(), proto::RobotKind::Emulator);
    assert_eq!(recording.generations.len(), 3);
    assert_complete(&recording, recording.evaluations.len());
    // A gait may end with the marker against the wall's tape (one blob,
    // not a ball): such a trial is a failed attempt, tried again from the
    // middle, never the end of the run.
    assert!(recording.attempts.len() <= 3, "{:?}", recording.attempts);
    for attempt in &recording.attempts {
        assert!(attempt.retried, "{attempt:?}");
        assert!(attempt.reason.contains("no marker"), "{attempt:?}");
    }
    let (_, summary) = outputs
        .iter()
        .find(|(line, _)| line.starts_with("analyze summary"))
        .expect("the README analyses the record");
    let summary = String::from_utf8_lossy(&summary.stdout);
    let attempts = recording.attempts.len();
    assert!(
        summary.contains(&format!("{attempts} failed attempt")),
        "{summary}"
    );
}

#[test]
fn a_link_dropped_mid_trial_is_retracted_retried_and_recorded_once() {
    // Real time: how soon the robot notices is a matter of its 25 ms steps.
    let emulator = Emulator::start(
        &[
            "--speed",
            "realtime",
            "--fault",
            "drop-link@trial=2,step=100",
        ],
        RELAXED_TIMING,
    );
    let (_dir, recording) = emulator.evolved("1", "2");
    assert_complete(&recording, 2);
    let (attempts, set_aside) = attempts_beside_timing(&recording);
    assert_eq!(attempts.len(), 1, "{attempts:?}");
    let attempt = attempts[0];
    assert!(attempt.reason.contains("link"), "{}", attempt.reason);
    assert!(attempt.retried);
    // The robot's trial 2: evaluation 2's first attempt, or evaluation 1's
    // second if the timing failed its first.
    let failed_before = set_aside
        .iter()
        .any(|a| a.start_unix_ns < attempt.start_unix_ns);
    assert_eq!(attempt.evaluation_id, if failed_before { 1 } else { 2 });
    // The daemon saw the link go and retracted within a step or two.
    let line = emulator.journal_line("LINK_LOST");
    assert!(line.starts_with("trial 2 "), "{line}");
    let steps: u32 = line
        .split(" after ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .expect("steps in the line");
    assert!((100..=102).contains(&steps), "{line}");
    assert!(line.contains("all actuators retracted"));
}

/// An earlier host's whole trial on the emulator at `url`: its session
/// handed back (Goodbye) as soon as the trial has started, the trial
/// heartbeated to its end. Returns once it has started; the thread ends
/// with the trial, with the number of messages the stream gave and when
/// the robot had come to rest after it (wall clock).
fn an_earlier_hosts_trial(url: &str, token: &str) -> std::thread::JoinHandle<(usize, u64)> {
    use nonaped_capture::link::services::robot_control_client::RobotControlClient;
    use nonaped_schemas::proto::{trial_downlink, trial_uplink};
    let endpoint = url.replace("grpc://", "http://");
    let token = token.to_owned();
    let (started, has_started) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("runtime");
        runtime.block_on(async move {
            let mut client = RobotControlClient::connect(endpoint)
                .await
                .expect("connects");
            let token_value = token.clone();
            let hello = client
                .hello(proto::HelloRequest {
                    protocol_version: nonaped_capture::link::PROTOCOL_VERSION,
                    token,
                    client: "an earlier host".to_owned(),
                })
                .await
                .expect("hello")
                .into_inner();
            let (uplink, rx) = tokio::sync::mpsc::channel(8);
            let start = proto::TrialUplink {
                kind: Some(trial_uplink::Kind::Start(proto::TrialStart {
                    session: hello.session.clone(),
                    trial_id: 1,
                    valves: vec![0x55_5555; 210],
                })),
            };
            uplink.send(start).await.expect("queued");
            let beats = tokio::spawn(async move {
                let mut every = tokio::time::interval(Duration::from_millis(20));
                for sequence in 1.. {
                    every.tick().await;
                    let beat = proto::TrialUplink {
                        kind: Some(trial_uplink::Kind::Heartbeat(proto::Heartbeat { sequence })),
                    };
                    if uplink.send(beat).await.is_err() {
                        break;
                    }
                }
            });
            let mut request = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
            request.metadata_mut().insert(
                nonaped_capture::link::TOKEN_METADATA,
                token_value.parse().expect("ASCII"),
            );
            let mut stream = client
                .run_trial(request)
                .await
                .expect("the trial starts")
                .into_inner();
            let mut messages = 0;
            let mut settled = 0;
            while let Some(message) = stream.message().await.expect("a message") {
                messages += 1;
                if let Some(trial_downlink::Kind::Outcome(outcome)) = &message.kind {
                    settled = outcome.settled_unix_ns;
                }
                if matches!(message.kind, Some(trial_downlink::Kind::Started(_))) {
                    client
                        .goodbye(proto::SessionRequest {
                            session: hello.session.clone(),
                        })
                        .await
                        .expect("goodbye");
                    let _ = started.send(());
                }
            }
            beats.abort();
            (messages, settled)
        })
    });
    has_started.recv().expect("the earlier trial started");
    thread
}

#[test]
fn a_robot_busy_with_an_earlier_hosts_trial_is_waited_for() {
    // Real time: the earlier trial lasts 5.25 s.
    let emulator = Emulator::start(&["--speed", "realtime"], RELAXED_TIMING);
    let earlier = an_earlier_hosts_trial(&emulator.url, "test-token");
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    let output = emulator
        .evolve(&record, "1", "2")
        .output()
        .expect("evolve runs");
    succeeded(&output);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("REFUSAL_REASON_BUSY") && stderr.contains("waiting for it to end"),
        "{stderr}"
    );
    // The earlier trial ran whole; the run's trials after it, none lost,
    // every image of them taken once the robot was at rest again.
    let (messages, settled) = earlier.join().expect("the earlier trial");
    assert_eq!(messages, 1 + 210 + 1);
    let recording = read(&record);
    assert_complete(&recording, 2);
    let (attempts, _) = attempts_beside_timing(&recording);
    assert!(attempts.is_empty(), "{attempts:?}");
    for e in &recording.evaluations {
        for m in e.markers.iter().filter(|m| m.found) {
            assert!(
                m.image_unix_ns > settled,
                "an image of the robot still moving: {m:?}"
            );
        }
    }
}

#[test]
fn a_host_frozen_mid_trial_loses_the_trial_within_the_heartbeat_timeout() {
    // Real time: a trial lasts 5.25 s, so the host is frozen inside one.
    let emulator = Emulator::start(&["--speed", "realtime"], RELAXED_TIMING);
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    let host = emulator
        .evolve(&record, "1", "2")
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .expect("evolve starts");
    // The first trial starts within a moment (connect, one image); freeze
    // the host 1.5 s into it.
    std::thread::sleep(Duration::from_millis(1500));
    let pid = host.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-STOP", &pid])
            .status()
            .expect("kill")
            .success()
    );
    std::thread::sleep(Duration::from_millis(800));
    assert!(
        Command::new("kill")
            .args(["-CONT", &pid])
            .status()
            .expect("kill")
            .success()
    );
    let output = host.wait_with_output().expect("evolve ends");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let line = emulator.journal_line("HEARTBEAT_LOST");
    // "no heartbeat from the host for N ms (limit 100 ms)": aborted and
    // retracted within one step of the timeout.
    let silent: u64 = line
        .split("from the host for ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no silence in {line}"));
    assert!((100..=130).contains(&silent), "{line}");
    assert!(line.contains("all actuators retracted"));
    let recording = read(&record);
    assert_complete(&recording, 2);
    let (attempts, _) = attempts_beside_timing(&recording);
    assert_eq!(attempts.len(), 1, "{attempts:?}");
    assert!(
        attempts[0].reason.contains("HEARTBEAT_LOST"),
        "{}",
        attempts[0].reason
    );
}

/// The record's failed attempts split: those the daemon failed for the
/// loop's own timing (a step applied late or skipped, too many missed
/// deadlines), each printed, and the rest.
fn attempts_beside_timing(
    recording: &Recording,
) -> (Vec<&proto::FailedAttempt>, Vec<&proto::FailedAttempt>) {
    let (timing, rest): (Vec<_>, Vec<_>) = recording.attempts.iter().partition(|a| {
        a.reason.contains("ABORT_REASON_LATE") || a.reason.contains("ABORT_REASON_MISSED_STEPS")
    });
    for a in &timing {
        eprintln!("set aside, a failure of the machine's timing: {a:?}");
    }
    (rest, timing)
}
