//! The hardware path end to end: `capture emulate` in its own process, the
//! GA in `evolve --robot grpc://…` over real gRPC on loopback, the record
//! read back and analysed; and the faults, each seen from both sides (the
//! daemon's journal on its stderr, the host's record).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use nonaped_schemas::contract::LOWER_FEET;
use nonaped_schemas::{Completion, Recording, StreamOptions, proto};

use crate::support::{binary, report_trials, succeeded};

mod realtime;

/// Heartbeats judged over a second: a busy test machine never loses a
/// trial by accident (the link's own tests set their faults).
const RELAXED_LINK: &str = "heartbeat_timeout_ms = 1000";
/// The default 100 ms heartbeat timeout, with steps late by up to 24 ms
/// (just under a step: later is a skipped step) and 30 of 40 allowed, and
/// a trial with a step that late still a fitness: real time on a busy test
/// machine.
const RELAXED_TIMING: &str = "late_threshold_ms = 24\nmax_misses = 30\nmax_late_ms = 24";
/// Both: a test of stopping in real time, not of the loop's timing, on a
/// machine whose other tests can hold a step back by 6 ms.
const RELAXED_LINK_AND_TIMING: &str =
    "heartbeat_timeout_ms = 1000\nlate_threshold_ms = 24\nmax_misses = 30\nmax_late_ms = 24";

/// A `capture emulate` on a free port of loopback; stopped when dropped.
struct Emulator {
    child: KillOnDrop,
    url: String,
    journal: PathBuf,
    token: PathBuf,
    _dir: tempfile::TempDir,
}

impl Emulator {
    /// An emulator with `extra` arguments. The tests share two cores with
    /// others: `loop_config` (the daemon's `[loop]` table) keeps what a
    /// test does not look at from tripping over a busy machine.
    fn start(extra: &[&str], loop_config: &str) -> Emulator {
        Emulator::try_start(extra, loop_config).unwrap_or_else(|journal| panic!("{journal}"))
    }

    /// An emulator, or what it said when it did not start.
    fn try_start(extra: &[&str], loop_config: &str) -> Result<Emulator, String> {
        let dir = tempfile::tempdir().expect("dir");
        let token = dir.path().join("token");
        write_secret(&token, "test-token\n");
        let config = dir.path().join("daemon.toml");
        std::fs::write(&config, format!("[loop]\n{loop_config}\n")).expect("config");
        let journal = dir.path().join("journal.txt");
        let listen = if extra.contains(&"--listen") {
            &[][..]
        } else {
            &["--listen", "127.0.0.1:0"][..]
        };
        let mut child = Command::new(binary("capture"))
            .arg("emulate")
            .args(listen)
            .arg("--token-file")
            .arg(&token)
            .arg("--config")
            .arg(&config)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&journal).expect("journal"))
            .spawn()
            .expect("capture emulate starts");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).expect("reads");
        let Some(address) = line.trim().strip_prefix("listening on ") else {
            let _ = child.wait();
            return Err(std::fs::read_to_string(&journal).unwrap_or_default());
        };
        Ok(Emulator {
            url: format!("grpc://{address}"),
            child: KillOnDrop(child),
            journal,
            token,
            _dir: dir,
        })
    }

    fn journal(&self) -> String {
        std::fs::read_to_string(&self.journal).unwrap_or_default()
    }

    /// `evolve` against this emulator, with a small GA.
    fn evolve(&self, record: &Path, generations: &str, population: &str) -> Command {
        self.evolve_at(&self.url, record, generations, population)
    }

    /// `evolve` against this emulator at `url` (grpcs://, say).
    fn evolve_at(&self, url: &str, record: &Path, generations: &str, population: &str) -> Command {
        let mut command = self.host(url, record);
        command
            .args(["--generations", generations, "--population", population])
            .args(["--pairs", "1", "--shielded", "1", "--seed", "5"]);
        command
    }

    /// `evolve` recording a run against this emulator at `url`.
    fn host(&self, url: &str, record: &Path) -> Command {
        let mut command = Command::new(binary("evolve"));
        command
            .args(["--robot", url, "--token-file"])
            .arg(&self.token)
            .args(["--camera", "emulator", "--record"])
            .arg(record);
        command
    }
}

/// A child process stopped (SIGTERM) and waited for when dropped, unless
/// it has already ended.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(Some(_))) {
            return;
        }
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let _ = self.0.wait();
    }
}

impl Emulator {
    /// A successful `evolve` run of `generations` × `population` against
    /// this emulator, read back (its folder kept alive with it).
    fn evolved(&self, generations: &str, population: &str) -> (tempfile::TempDir, Recording) {
        let dir = tempfile::tempdir().expect("dir");
        let record = dir.path().join("hw.mcap");
        let output = self
            .evolve(&record, generations, population)
            .output()
            .expect("evolve runs");
        succeeded(&output);
        let recording = read(&record);
        (dir, recording)
    }

    /// The journal's line that mentions `needle`.
    fn journal_line(&self, needle: &str) -> String {
        let journal = self.journal();
        journal
            .lines()
            .find(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("no {needle} in the journal:\n{journal}"))
            .to_owned()
    }
}

/// Every message of a record, in file order (read by the mcap crate, not
/// our reader), logged no earlier than the one before it.
fn assert_log_times_never_go_back(record: &Path) {
    let bytes = std::fs::read(record).expect("the record");
    let mut last: Option<(String, u64)> = None;
    let mut messages = 0;
    for message in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let message = message.expect("a message");
        let topic = message.channel.topic.clone();
        if let Some((before, time)) = &last {
            assert!(
                message.log_time >= *time,
                "message {messages} ({topic} at {}) logged before the one ahead of it ({before} at {time})",
                message.log_time
            );
        }
        last = Some((topic, message.log_time));
        messages += 1;
    }
    assert!(messages > 0);
}

/// A file only its owner may read, as a token file must be.
fn write_secret(path: &Path, text: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, text).expect("written");
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).expect("chmod");
}

fn read(record: &Path) -> Recording {
    Recording::read(record, StreamOptions::STEPS).expect("the record reads")
}

/// Every evaluation once, each with its whole trial as the robot ran it.
fn assert_complete(recording: &Recording, evaluations: usize) {
    assert_eq!(recording.completion, Completion::Finished);
    assert_eq!(recording.evaluations.len(), evaluations);
    let mut ids: Vec<u64> = recording
        .evaluations
        .iter()
        .map(|e| e.evaluation.id)
        .collect();
    ids.dedup();
    assert_eq!(ids.len(), evaluations, "an evaluation twice");
    for e in &recording.evaluations {
        assert_eq!(e.evaluation.status(), proto::EvaluationStatus::Ok);
        assert_eq!(
            e.evaluation.fitness_kind(),
            proto::FitnessKind::MarkerDisplacementPx
        );
        assert_eq!(e.samples.len(), 210);
        assert!(e.commands.iter().all(|c| c.command.applied));
        for s in &e.samples {
            assert_eq!(s.sample.sensed_feet, LOWER_FEET);
            assert!(s.sample.timing.is_some());
            // Wall-clock log times.
            assert!(s.log_time_ns > 1_600_000_000_000_000_000);
        }
        let scored: Vec<_> = e.markers.iter().filter(|m| m.found).collect();
        assert!(
            scored.len() >= 2,
            "evaluation {}: {:?}",
            e.evaluation.id,
            e.markers
        );
    }
}

#[test]
fn a_ga_run_on_the_emulator_over_grpc_is_recorded_analysed_and_played_back() {
    let mut emulator = Emulator::start(&["--speed", "max"], RELAXED_LINK);
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    succeeded(
        &emulator
            .evolve(&record, "3", "4")
            .output()
            .expect("evolve runs"),
    );
    let recording = read(&record);
    assert_eq!(recording.run.robot_kind(), proto::RobotKind::Emulator);
    let evaluations = recording.evaluations.len();
    assert!(evaluations >= 6, "{evaluations} evaluations");
    assert_complete(&recording, evaluations);
    assert!(recording.attempts.is_empty());
    assert_eq!(
        recording.message_counts["/camera/image"],
        2 * evaluations as u64
    );
    // The daemon ran every trial and retracted after each.
    let journal = emulator.journal();
    assert_eq!(
        journal
            .matches("completed after 210 steps; all actuators retracted")
            .count(),
        evaluations,
        "{journal}"
    );

    let analyze = |args: &[&str]| {
        Command::new(binary("analyze"))
            .args(args)
            .output()
            .expect("analyze runs")
    };
    let path = record.to_str().expect("utf-8");
    let fractions = analyze(&["dynamic-fraction", path]);
    succeeded(&fractions);
    let table = String::from_utf8_lossy(&fractions.stdout);
    assert_eq!(table.lines().count(), evaluations + 1, "{table}");
    let summary = analyze(&["summary", path]);
    succeeded(&summary);
    let summary = String::from_utf8_lossy(&summary.stdout);
    assert!(summary.contains("lateness p50"), "{summary}");
    assert!(summary.contains("0 failed attempts"), "{summary}");
    // The official Python reader decodes every message, camera images
    // included, by the schemas the record embeds.
    let python = std::env::var("NONAPED_PYTHON").expect("NONAPED_PYTHON (set by scripts/test)");
    let decoded = Command::new(python)
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/python/decode_all.py"))
        .arg(&record)
        .output()
        .expect("python runs");
    succeeded(&decoded);
    let report: serde_json::Value = serde_json::from_slice(&decoded.stdout).expect("JSON");
    assert_eq!(report["counts"]["/camera/image"], 2 * evaluations as u64);
    assert_eq!(
        report["schemas"]["/camera/image"],
        "foxglove.CompressedImage"
    );
    assert_eq!(
        report["schemas"]["/camera/marker"],
        "nonaped.v1.MarkerDetection"
    );
    // JPEG, as Pillow reads them, of the camera's size; both images of an
    // evaluation in at most 150 KiB (PNG took about 1.1 MiB).
    assert_eq!(report["image_formats"], serde_json::json!(["jpeg:JPEG"]));
    assert_eq!(report["image_sizes"], serde_json::json!([[840, 360]]));
    let per_evaluation = report["image_bytes"].as_u64().expect("bytes") / evaluations as u64;
    println!("camera images: {} KiB an evaluation", per_evaluation / 1024);
    assert!(
        per_evaluation <= 150 * 1024,
        "{per_evaluation} bytes an evaluation"
    );
    let rrd = dir.path().join("hw.rrd");
    let view = analyze(&["view", "--save", rrd.to_str().expect("utf-8"), path]);
    succeeded(&view);
    assert!(std::fs::metadata(&rrd).expect("rrd written").len() > 100_000);
    // The robot senses no poses: alone, its record draws no robot in 3D
    // (once three stray feet at the origin); beside its replay, the 3D
    // panel shows the replay's robot on the record's wall-clock timeline
    // with the camera's marker over it.
    let listing = |rrd: &Path| {
        let rerun = Path::new(&crate::support::python())
            .parent()
            .expect("the venv's bin")
            .join("rerun");
        let printed = Command::new(rerun)
            .args(["rrd", "print", "-vv"])
            .arg(rrd)
            .output()
            .expect("rerun runs");
        succeeded(&printed);
        String::from_utf8_lossy(&printed.stdout).into_owned()
            + &String::from_utf8_lossy(&printed.stderr)
    };
    let alone = listing(&rrd);
    assert!(alone.contains("/contacts/LF"), "the lanes are drawn");
    for entity in [
        "/robot/front",
        "/robot/center_of_mass",
        "/robot/marker_trail",
    ] {
        assert!(!alone.contains(entity), "{entity} drawn without poses");
    }
    let replay = dir.path().join("replay.mcap");
    succeeded(
        &Command::new(binary("evolve"))
            .args(["replay", path, "--record"])
            .arg(&replay)
            .output()
            .expect("evolve replay runs"),
    );
    let beside = dir.path().join("beside.rrd");
    let replay_path = replay.to_str().expect("utf-8");
    let view = analyze(&[
        "view",
        "--save",
        beside.to_str().expect("utf-8"),
        "--beside",
        replay_path,
        path,
    ]);
    succeeded(&view);
    let drawn = listing(&beside);
    for entity in [
        "/robot/front",
        "/robot/center",
        "/robot/back",
        "/robot/actuators",
        "/robot/marker_trail",
        "/robot/camera_marker",
        "/contacts/LF",
    ] {
        assert!(drawn.contains(entity), "{entity} missing beside the replay");
    }
    // Another record's trials are not a replay of this one.
    let other = dir.path().join("other.mcap");
    succeeded(
        &emulator
            .host(&emulator.url, &other)
            .args(["--generations", "1", "--population", "2", "--pairs", "1"])
            .args(["--shielded", "1", "--seed", "6"])
            .output()
            .expect("evolve runs"),
    );
    let other_replay = dir.path().join("other-replay.mcap");
    succeeded(
        &Command::new(binary("evolve"))
            .args(["replay", other.to_str().expect("utf-8"), "--record"])
            .arg(&other_replay)
            .output()
            .expect("evolve replay runs"),
    );
    let refused = analyze(&[
        "view",
        "--save",
        beside.to_str().expect("utf-8"),
        "--beside",
        other_replay.to_str().expect("utf-8"),
        path,
    ]);
    assert_eq!(refused.status.code(), Some(1));
    let said = String::from_utf8_lossy(&refused.stderr);
    assert!(said.contains("is another genome"), "{said}");
    // A robot's record has no poses to draw beside.
    let refused = analyze(&["view", "--save", "x.rrd", "--beside", path, path]);
    assert_eq!(refused.status.code(), Some(1));
    let said = String::from_utf8_lossy(&refused.stderr);
    assert!(said.contains("has no poses to draw"), "{said}");
    // Stopped after its runs, idle, the daemon ends cleanly: nothing of it
    // panics on the way out.
    emulator.signal("TERM");
    let status = emulator
        .exits_within(Duration::from_secs(10))
        .expect("the daemon exits");
    assert!(status.success(), "{status:?}");
    let journal = emulator.journal();
    assert!(journal.contains("SIGTERM: stopping"), "{journal}");
    assert!(!journal.contains("panicked"), "{journal}");
}

impl Emulator {
    /// Sends the emulator signal `name` (TERM, HUP, …).
    fn signal(&self, name: &str) {
        let sent = Command::new("kill")
            .args([&format!("-{name}"), &self.child.0.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(sent.success());
    }

    /// Its exit status, if it exits within `limit`.
    fn exits_within(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let deadline = std::time::Instant::now() + limit;
        loop {
            if let Some(status) = self.child.0.try_wait().expect("waits") {
                return Some(status);
            }
            if std::time::Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

#[test]
fn a_panic_in_the_control_loop_retracts_ends_the_daemon_non_zero_and_the_run_keeps_its_trials() {
    let mut emulator = Emulator::start(
        &["--speed", "max", "--fault", "panic@trial=2,step=50"],
        RELAXED_LINK,
    );
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    let output = emulator
        .evolve(&record, "1", "3")
        .output()
        .expect("evolve runs");
    // The host stops at once on the faulted daemon, its record finished:
    // told by the status it asks for once the stream broke, not by a
    // second attempt (the daemon exits a second later; under load the
    // second attempt found it gone and spent the attempts on the link).
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("the robot is faulted (the control loop panicked"),
        "{stderr}"
    );
    let recording = read(&record);
    assert_complete(&recording, 1);
    assert_eq!(recording.attempts.len(), 1, "{:?}", recording.attempts);
    let attempt = &recording.attempts[0];
    assert_eq!(attempt.slot, 1);
    assert!(
        attempt.reason.contains("ended before the trial's outcome"),
        "{}",
        attempt.reason
    );
    // The daemon says so and exits non-zero for its supervisor.
    let status = emulator
        .exits_within(Duration::from_secs(10))
        .expect("the daemon exits");
    assert_eq!(status.code(), Some(1));
    let line = emulator.journal_line("the control loop panicked");
    assert!(
        line.contains("step 50 of trial 2") && line.contains("every actuator was retracted"),
        "{line}"
    );
}

#[test]
fn sigterm_sighup_and_sigquit_mid_trial_retract_at_once_and_the_daemon_exits_within_a_second() {
    for signal in ["TERM", "HUP", "QUIT"] {
        // Real time: a trial takes 5.25 s.
        let mut emulator = Emulator::start(&[], RELAXED_LINK_AND_TIMING);
        let dir = tempfile::tempdir().expect("dir");
        let record = dir.path().join("hw.mcap");
        let evolve = emulator
            .evolve(&record, "1", "3")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("evolve starts");
        // Into the first trial (the camera's image before it is quick).
        std::thread::sleep(Duration::from_millis(2000));
        emulator.signal(signal);
        let status = emulator
            .exits_within(Duration::from_secs(1))
            .unwrap_or_else(|| panic!("SIG{signal}: still running a second later"));
        assert!(status.success(), "SIG{signal}: {status:?}");
        let journal = emulator.journal();
        assert!(
            journal.contains(&format!(
                "SIG{signal}: stopping, every actuator retracted now"
            )),
            "{journal}"
        );
        // Nothing of the daemon panicked on the way out (its loop's thread
        // once dropped the last of the controller and waited on itself).
        assert!(!journal.contains("panicked"), "SIG{signal}: {journal}");
        // The trial was cut short by the stop, not run to its end.
        let line = emulator.journal_line("trial 1 ");
        assert!(
            line.contains("aborted (ABORT_REASON_SHUTDOWN"),
            "SIG{signal}: {line}"
        );
        let steps: u32 = line
            .split(" after ")
            .nth(1)
            .and_then(|rest| rest.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{line}"));
        assert!((20..200).contains(&steps), "SIG{signal}: {line}");
        // The host loses its robot: a failed attempt, never a fitness.
        let host = evolve.wait_with_output().expect("evolve ends");
        assert_eq!(host.status.code(), Some(1), "SIG{signal}");
        let recording = read(&record);
        assert!(recording.evaluations.is_empty());
        assert!(!recording.attempts.is_empty());
    }
}

#[test]
fn a_second_sigint_stops_the_daemon_at_once_while_a_stream_drains() {
    // Every report held back a second: the trial's stream would keep the
    // daemon draining after the first SIGINT.
    let mut emulator = Emulator::start(
        &["--fault", "delay@trial=1,step=0,ms=1000"],
        RELAXED_LINK_AND_TIMING,
    );
    let dir = tempfile::tempdir().expect("dir");
    let mut evolve = emulator
        .evolve(&dir.path().join("hw.mcap"), "1", "3")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("evolve starts");
    std::thread::sleep(Duration::from_millis(1500));
    emulator.signal("INT");
    std::thread::sleep(Duration::from_millis(100));
    emulator.signal("INT");
    let status = emulator
        .exits_within(Duration::from_secs(1))
        .expect("exits at once");
    assert!(status.success(), "{status:?}");
    let journal = emulator.journal();
    assert!(journal.contains("SIGINT: stopping"), "{journal}");
    assert!(
        journal.contains("SIGINT again: stopping at once"),
        "{journal}"
    );
    let _ = evolve.wait();
}

#[test]
fn a_link_dropped_after_the_last_step_keeps_the_trial_from_last_trial() {
    let emulator = Emulator::start(
        &["--speed", "max", "--fault", "drop-link@trial=2,step=209"],
        RELAXED_LINK,
    );
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    let output = emulator
        .evolve(&record, "1", "3")
        .output()
        .expect("evolve runs");
    succeeded(&output);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("trial 2 taken from the robot's LastTrial"),
        "{stderr}"
    );
    // Scored once from the trial the robot ran, never run again.
    let recording = read(&record);
    assert_complete(&recording, 3);
    assert!(recording.attempts.is_empty(), "{:?}", recording.attempts);
    let journal = emulator.journal();
    let trials = journal
        .lines()
        .filter(|l| l.contains("all actuators retracted"))
        .count();
    assert_eq!(trials, 3, "{journal}");
    assert!(emulator.journal_line("trial 2 ").contains("completed"));
}

/// A certificate authority and a daemon certificate it signed for
/// 127.0.0.1 and localhost, made with openssl in `dir`; also a second,
/// unrelated authority. Returns (ca, cert, key, other ca).
fn certificates(dir: &Path) -> [PathBuf; 4] {
    let openssl = |args: &[&str]| {
        let output = Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl runs (scripts/test installs it)");
        assert!(
            output.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    };
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    for ca in ["ca", "other-ca"] {
        let mut args = vec!["req", "-x509", "-days", "2", "-subj"];
        let subject = format!("/CN=nonaped test {ca}");
        let (key, cert) = (format!("{ca}.key"), format!("{ca}.pem"));
        args.push(&subject);
        args.extend(ec);
        args.extend(["-keyout", &key, "-out", &cert]);
        openssl(&args);
    }
    let mut args = vec!["req", "-new", "-subj", "/CN=robot"];
    args.extend(ec);
    args.extend(["-keyout", "robot.key", "-out", "robot.csr"]);
    openssl(&args);
    std::fs::write(
        dir.join("san.ext"),
        "subjectAltName=IP:127.0.0.1,DNS:localhost\n",
    )
    .expect("ext");
    openssl(&[
        "x509",
        "-req",
        "-in",
        "robot.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "san.ext",
        "-out",
        "robot.crt",
    ]);
    ["ca.pem", "robot.crt", "robot.key", "other-ca.pem"].map(|f| dir.join(f))
}

#[test]
fn over_tls_only_the_right_authority_gets_a_session_and_plaintext_is_refused() {
    let certs = tempfile::tempdir().expect("dir");
    let [ca, cert, key, other] = certificates(certs.path());
    let (cert, key) = (cert.display().to_string(), key.display().to_string());
    let emulator = Emulator::start(
        &["--speed", "max", "--tls-cert", &cert, "--tls-key", &key],
        RELAXED_LINK,
    );
    let secure = emulator.url.replace("grpc://", "grpcs://");
    let dir = tempfile::tempdir().expect("dir");
    // The right authority: a whole run over TLS.
    let record = dir.path().join("tls.mcap");
    let output = emulator
        .evolve_at(&secure, &record, "1", "2")
        .arg("--tls-ca")
        .arg(&ca)
        .output()
        .expect("evolve runs");
    succeeded(&output);
    assert_complete(&read(&record), 2);
    // Another authority: no session.
    let output = emulator
        .evolve_at(&secure, &dir.path().join("wrong.mcap"), "1", "2")
        .arg("--tls-ca")
        .arg(&other)
        .output()
        .expect("evolve runs");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("cannot reach the robot"), "{stderr}");
    // Plaintext to a TLS daemon: no session either.
    let output = emulator
        .evolve(&dir.path().join("plain.mcap"), "1", "2")
        .output()
        .expect("evolve runs");
    assert_eq!(output.status.code(), Some(1));
    // grpcs:// without an authority is an error before anything is sent.
    let output = emulator
        .evolve_at(&secure, &dir.path().join("none.mcap"), "1", "2")
        .output()
        .expect("evolve runs");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("needs --tls-ca"), "{stderr}");
}

#[test]
fn an_open_token_file_and_a_network_listen_without_tls_are_refused() {
    // A token file others can read, at either end.
    let dir = tempfile::tempdir().expect("dir");
    let open = dir.path().join("open-token");
    std::fs::write(&open, "test-token\n").expect("token");
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    }
    let output = Command::new(binary("capture"))
        .args(["emulate", "--listen", "127.0.0.1:0", "--token-file"])
        .arg(&open)
        .output()
        .expect("capture runs");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("mode 0644") && stderr.contains("chmod 600"),
        "{stderr}"
    );
    let emulator = Emulator::start(&["--speed", "max"], RELAXED_LINK);
    let output = Command::new(binary("evolve"))
        .args(["--robot", &emulator.url, "--token-file"])
        .arg(&open)
        .args(["--record"])
        .arg(dir.path().join("run.mcap"))
        .output()
        .expect("evolve runs");
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("chmod 600"));
    // Beyond loopback: refused without TLS, started with --insecure.
    let refused = Emulator::try_start(&["--listen", "0.0.0.0:0"], RELAXED_LINK)
        .err()
        .expect("refused");
    assert!(refused.contains("without TLS"), "{refused}");
    let insecure = Emulator::try_start(&["--listen", "0.0.0.0:0", "--insecure"], RELAXED_LINK)
        .expect("started with --insecure");
    assert!(insecure.journal().contains("in clear"));
}

#[test]
fn a_camera_that_gives_no_image_is_a_failed_attempt_not_a_hung_host() {
    // Trial 2's after-image takes 8 s; the host waits 5.
    let emulator = Emulator::start(
        &["--speed", "max", "--fault", "stall-camera@trial=2,ms=8000"],
        RELAXED_LINK,
    );
    let started = std::time::Instant::now();
    let (_dir, recording) = emulator.evolved("1", "3");
    assert!(started.elapsed() < Duration::from_secs(60));
    assert_complete(&recording, 3);
    assert_eq!(recording.attempts.len(), 1, "{:?}", recording.attempts);
    let attempt = &recording.attempts[0];
    assert!(
        attempt
            .reason
            .contains("the camera gave no image within 5 s"),
        "{}",
        attempt.reason
    );
    assert!(attempt.retried);
}

#[test]
fn a_measured_trial_is_kept_when_the_robot_cannot_be_put_back_and_the_run_stops_before_the_next() {
    // Every trial ends within the edge margin (0.6 m of a 1.22 m cage), so
    // the host asks for the robot back after the first; that fails once.
    let emulator = Emulator::start(
        &["--speed", "max", "--fault", "no-carry@trial=1"],
        RELAXED_LINK,
    );
    let dir = tempfile::tempdir().expect("dir");
    let camera = dir.path().join("camera.toml");
    std::fs::write(&camera, "edge_margin_m = 0.6\n").expect("camera.toml");
    let record = dir.path().join("hw.mcap");
    let output = emulator
        .evolve(&record, "1", "3")
        .arg("--camera-config")
        .arg(&camera)
        .output()
        .expect("evolve runs");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("could not carry it back"), "{stderr}");
    // The first trial was measured before the failure: on the record.
    let recording = read(&record);
    assert_complete(&recording, 1);
    assert!(recording.attempts.is_empty(), "{:?}", recording.attempts);
    assert_eq!(
        emulator
            .journal()
            .matches("all actuators retracted")
            .count(),
        1
    );
}

#[test]
fn a_hidden_marker_is_never_scored_and_the_trial_is_tried_again() {
    let emulator = Emulator::start(
        &["--speed", "max", "--fault", "hide-marker@trial=2"],
        RELAXED_LINK,
    );
    let (_dir, recording) = emulator.evolved("1", "3");
    assert_complete(&recording, 3);
    assert_eq!(recording.attempts.len(), 1);
    assert!(
        recording.attempts[0].reason.contains("no marker"),
        "{}",
        recording.attempts[0].reason
    );
    // The failed attempt's image is on the record, with no marker found.
    let second = &recording.evaluations[1];
    let missed: Vec<_> = second.markers.iter().filter(|m| !m.found).collect();
    assert_eq!(missed.len(), 1, "{:?}", second.markers);
    assert_eq!(missed[0].attempt, 1);
    assert_eq!(missed[0].phase(), proto::CameraPhase::After);
    // The images that scored it are the second attempt's, both found.
    let scored: Vec<_> = second.markers.iter().filter(|m| m.attempt == 2).collect();
    assert_eq!(scored.len(), 2);
    assert!(scored.iter().all(|m| m.found));
}

#[test]
fn a_stalled_loop_counts_its_misses_latches_a_fault_and_stops_the_run_cleanly() {
    let mut args = vec!["--speed".to_owned(), "max".to_owned()];
    for step in 50..55 {
        args.push("--fault".to_owned());
        args.push(format!("stall@trial=2,step={step},ms=30"));
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let emulator = Emulator::start(&args, RELAXED_LINK);
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    let output = emulator
        .evolve(&record, "1", "3")
        .output()
        .expect("evolve runs");
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("MISSED_STEPS") && stderr.contains("latched"),
        "{stderr}"
    );
    // What ran before the fault is on a finished record.
    let recording = read(&record);
    assert_complete(&recording, 1);
    let line = emulator.journal_line("MISSED_STEPS");
    assert!(line.contains("5 late steps"), "{line}");
}

#[test]
fn a_stall_skips_steps_instead_of_bursting_and_the_late_trial_is_retried_unscored() {
    let emulator = Emulator::start(
        &["--speed", "max", "--fault", "stall@trial=2,step=50,ms=60"],
        RELAXED_LINK,
    );
    let (_dir, recording) = emulator.evolved("1", "3");
    // Every evaluation scored once, from trials that ran on time.
    assert_complete(&recording, 3);
    assert_eq!(recording.attempts.len(), 1, "{:?}", recording.attempts);
    let attempt = &recording.attempts[0];
    assert!(
        attempt.reason.contains("ABORT_REASON_LATE"),
        "{}",
        attempt.reason
    );
    assert!(
        attempt.reason.contains("steps 50 to 52 skipped"),
        "{}",
        attempt.reason
    );
    assert!(attempt.retried);
    assert_eq!(attempt.evaluation_id, 2);
    assert_eq!(attempt.skipped_steps, 3);
    assert_eq!(attempt.max_lateness_ns, 60_000_000);
    assert_eq!(attempt.steps, 207);
    // The evaluation's own samples (the retry's) have no skipped step and
    // none later than half a step.
    for e in &recording.evaluations {
        assert!(
            e.samples.iter().all(|s| s
                .sample
                .timing
                .is_some_and(|t| !t.skipped && t.lateness_ns <= 12_500_000)),
            "evaluation {}",
            e.evaluation.id
        );
    }
    let line = emulator.journal_line("ABORT_REASON_LATE");
    assert!(line.starts_with("trial 2 "), "{line}");
}

#[test]
fn a_refused_start_is_tried_again_and_delayed_reports_are_waited_for() {
    let emulator = Emulator::start(
        &[
            "--speed",
            "max",
            "--fault",
            "refuse-start@trial=1",
            "--fault",
            "delay@trial=3,step=0,ms=2",
        ],
        RELAXED_LINK,
    );
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    succeeded(
        &emulator
            .evolve(&record, "1", "2")
            .output()
            .expect("evolve runs"),
    );
    let recording = read(&record);
    assert_complete(&recording, 2);
    assert_eq!(recording.attempts.len(), 1);
    let attempt = &recording.attempts[0];
    assert!(
        attempt.reason.contains("refused to start"),
        "{}",
        attempt.reason
    );
    assert_eq!(attempt.steps, 0);
    // The daemon ran trials 2 and 3 (its count), the second slowly.
    let journal = emulator.journal();
    assert_eq!(
        journal.matches("completed after 210 steps").count(),
        2,
        "{journal}"
    );
}

#[test]
fn a_hardware_run_killed_mid_run_resumes_in_place_with_its_robot_named_again() {
    let emulator = Emulator::start(&["--speed", "max"], RELAXED_LINK);
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("hw.mcap");
    let mut child = emulator
        .evolve(&record, "3", "4")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("evolve starts");
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    let before = loop {
        let held =
            Recording::read(&record, StreamOptions::SUMMARY).map_or(0, |r| r.evaluations.len());
        if held >= 5 {
            break held;
        }
        assert!(std::time::Instant::now() < deadline, "no progress");
        std::thread::sleep(Duration::from_millis(20));
    };
    child.kill().expect("SIGKILL");
    child.wait().expect("waits");

    // The robot is named again, or the resume is refused.
    let refused = Command::new(binary("evolve"))
        .arg("--resume")
        .arg(&record)
        .output()
        .expect("evolve runs");
    assert_eq!(refused.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("robot: the record's is ROBOT_KIND_EMULATOR, this one is ROBOT_KIND_SIM"),
        "{stderr}"
    );

    let resumed = Command::new(binary("evolve"))
        .arg("--resume")
        .arg(&record)
        .args(["--robot", &emulator.url, "--token-file"])
        .arg(&emulator.token)
        .args(["--camera", "emulator"])
        .output()
        .expect("evolve runs");
    succeeded(&resumed);
    let recording = read(&record);
    let evaluations: u32 = recording.generations.iter().map(|g| g.evaluations).sum();
    assert_eq!(recording.generations.len(), 3);
    assert!(evaluations as usize > before);
    assert_complete(&recording, evaluations as usize);
    let ids: Vec<u64> = recording
        .evaluations
        .iter()
        .map(|e| e.evaluation.id)
        .collect();
    assert_eq!(ids, (1..=u64::from(evaluations)).collect::<Vec<_>>());
    // The daemon ran each trial once, but for the one the kill interrupted.
    let journal = emulator.journal();
    let completed = journal
        .matches("completed after 210 steps; all actuators retracted")
        .count();
    assert!(
        completed == evaluations as usize || completed == evaluations as usize + 1,
        "{completed} trials for {evaluations} evaluations\n{journal}"
    );
}

#[test]
fn an_emulator_with_hidden_parameters_tells_the_host_the_nominal_robot_and_moves_as_the_hidden_one()
{
    // The hidden robot's pistons have a stroke of 1 mm: whatever the
    // valves say, it keeps its shape and stays where it is.
    let dir = tempfile::tempdir().expect("dir");
    let hidden = dir.path().join("hidden.toml");
    std::fs::write(&hidden, "[actuator]\nstroke_m = 0.001\n").expect("toml");
    let nominal = Emulator::start(&["--speed", "max"], RELAXED_LINK);
    let weak = Emulator::start(
        &[
            "--speed",
            "max",
            "--true-params",
            hidden.to_str().expect("utf-8"),
        ],
        RELAXED_LINK,
    );
    let (_a, moved) = nominal.evolved("1", "3");
    let (_b, stayed) = weak.evolved("1", "3");
    assert_complete(&moved, 3);
    assert_complete(&stayed, 3);
    // Both daemons describe the nominal robot: the host is not told.
    let nominal_toml = nonaped_schemas::params::RobotParams::default().to_toml_string();
    assert_eq!(moved.run.robot_parameters_toml, nominal_toml);
    assert_eq!(stayed.run.robot_parameters_toml, nominal_toml);
    // The same three genomes: the nominal robot walks, the hidden one does
    // not (its marker moves by the camera's noise only).
    let fitness = |r: &Recording| -> Vec<f64> {
        r.evaluations
            .iter()
            .map(|e| e.evaluation.fitness.abs())
            .collect()
    };
    let (walked, still) = (fitness(&moved), fitness(&stayed));
    println!("nominal {walked:?}, hidden {still:?}");
    assert!(walked.iter().any(|&f| f > 10.0), "{walked:?}");
    assert!(still.iter().all(|&f| f < 3.0), "{still:?}");
}

/// The arguments of `capture emulate` for a hidden robot pushing with 35 N,
/// not the model's 47.1 N (−26 %), in a 4 m arena (in the 1.22 m cage the
/// robot meets the walls, which no simulation of a trial from an unknown
/// heading knows of, and its trials come out short); and the arena's
/// camera configuration, files in `dir`.
fn weak_robot_in_an_arena(dir: &Path) -> ([String; 6], String) {
    let hidden = dir.join("hidden.toml");
    std::fs::write(&hidden, "[actuator]\npush_force_n = 35.0\n").expect("toml");
    let arena = dir.join("arena.toml");
    std::fs::write(
        &arena,
        "cage_px = [20.0, 20.0, 820.0, 820.0]\ncage_m = [4.0, 4.0]\n",
    )
    .expect("toml");
    let path = |p: &Path| p.to_str().expect("utf-8").to_owned();
    let emulate = [
        "--speed".to_owned(),
        "max".to_owned(),
        "--camera-config".to_owned(),
        path(&arena),
        "--true-params".to_owned(),
        path(&hidden),
    ];
    (emulate, path(&arena))
}

/// `evolve calibrate` of `record` fitting `actuator.push_force_n` only,
/// the estimate chosen after five rechecks: its report.
fn calibrated_push_force(record: &Path) -> serde_json::Value {
    let dir = record.parent().expect("a folder");
    let (out, report) = (dir.join("calibrated.toml"), dir.join("report.json"));
    let output = Command::new(binary("evolve"))
        .arg("calibrate")
        .arg(record)
        .arg("-o")
        .arg(&out)
        .args(["--param", "actuator.push_force_n", "--evaluations", "100"])
        .args(["--restarts", "2", "--replicas", "2", "--threads", "2"])
        .args(["--bootstrap", "4", "--bootstrap-evaluations", "8"])
        .args(["--rechecks", "5"])
        .arg("--report")
        .arg(&report)
        .output()
        .expect("evolve calibrate runs");
    succeeded(&output);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("the report")).expect("JSON");
    // The parameter file is one `--config` takes, with the estimate in it.
    let params = nonaped_schemas::params::RobotParams::from_toml_str(
        &std::fs::read_to_string(&out).expect("the parameters"),
    )
    .expect("a parameter file");
    let found = &report["parameters"][0];
    let estimate = found["estimate"].as_f64().expect("estimate");
    assert_eq!(params.actuator.push_force_n, estimate);
    // The clustered errors say how they are adjusted.
    assert_eq!(report["trial_adjustment"], serde_json::json!("CR2"));
    // Inside its box (half to one and a half of 47.1 N), so not at its
    // edge.
    assert_eq!(found["at_edge"], serde_json::json!(false), "{report}");
    // One parameter: one combination, the parameter itself, known to
    // within two standard errors of it (its tolerance is those, or the
    // restarts' spread if more).
    let combinations = report["combinations"].as_array().expect("combinations");
    assert_eq!(combinations.len(), 1, "{report}");
    let only = &combinations[0];
    assert_eq!(
        only["exponents"],
        serde_json::json!({"actuator.push_force_n": 1.0})
    );
    let value = only["value"].as_f64().expect("value");
    assert!((value - estimate).abs() <= 1e-9 * estimate, "{only}");
    let relative = only["tolerance"].as_f64().expect("tolerance");
    let tolerance = found["tolerance"].as_f64().expect("tolerance");
    assert!(
        relative > 0.0 && relative * estimate <= tolerance * (1.0 + 1e-9),
        "{report}"
    );
    // Both standard errors are there, and the tolerance is at least two of
    // each; the product's logarithm is the parameter's, d log θ = dθ / θ,
    // so its two standard errors by trial are 2 e / θ.
    let error = |key: &str| {
        found[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}: {report}"))
    };
    let (curvature, by_trial) = (error("standard_error"), error("trial_standard_error"));
    assert!(
        tolerance >= 2.0 * curvature.max(by_trial) * (1.0 - 1e-9),
        "{report}"
    );
    let trial_tolerance = only["trial_tolerance"].as_f64().expect("by trial");
    assert!(
        (trial_tolerance - 2.0 * by_trial / estimate).abs() <= 1e-9 * trial_tolerance,
        "{report}"
    );
    let values = |key: &str| -> Vec<f64> {
        found[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key}: {report}"))
            .iter()
            .map(|v| v.as_f64().expect("a value"))
            .collect()
    };
    // Over the restarts, the product's logarithm spans ln(max / min) of
    // their values; its restarts' tolerance is half that.
    let restarts = values("restarts");
    let (lo, hi) = restarts
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let restarts_tolerance = only["restarts_tolerance"].as_f64().expect("restarts");
    assert!(
        (restarts_tolerance - (hi / lo).ln() / 2.0).abs() <= 1e-9,
        "{report}"
    );
    // Four bootstrap refits: the tolerance is at least two of their sample
    // standard deviations, the product's two of their logarithms'.
    let refits = values("bootstrap");
    assert_eq!(refits.len(), 4, "{report}");
    let sample_sd = |values: &[f64]| {
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (values.len() - 1) as f64).sqrt()
    };
    assert!(
        tolerance >= 2.0 * sample_sd(&refits) * (1.0 - 1e-9),
        "{report}"
    );
    let logs: Vec<f64> = refits.iter().map(|v| v.ln()).collect();
    let bootstrap_tolerance = only["bootstrap_tolerance"].as_f64().expect("bootstrap");
    assert!(
        (bootstrap_tolerance - 2.0 * sample_sd(&logs)).abs()
            <= 1e-9 * bootstrap_tolerance.max(1e-9),
        "{report}"
    );
    rechecked_choice(&report);
    report
}

/// The choice of a robot record's calibration with five rechecks: the
/// start, the five best sets tried and each restart's mean, each simulated
/// from both draws, the estimate the least mean of the two.
fn rechecked_choice(report: &serde_json::Value) {
    let candidates = report["choice"]["candidates"]
        .as_array()
        .unwrap_or_else(|| panic!("candidates: {report}"));
    let origins: Vec<(&str, Option<u64>)> = candidates
        .iter()
        .map(|k| (k["origin"].as_str().expect("origin"), k["index"].as_u64()))
        .collect();
    let restarts = report["restart_losses"].as_array().expect("losses");
    let mut expected = vec![("start", None)];
    expected.extend((0..5).map(|rank| ("tried", Some(rank))));
    expected.extend((0..restarts.len() as u64).map(|restart| ("mean", Some(restart))));
    assert_eq!(origins, expected, "{report}");
    let loss = |k: &serde_json::Value, key: &str| k[key].as_f64().expect("a loss");
    // The start's loss as searched is the one before; the best set tried
    // is the best restart's, and the others follow it.
    assert_eq!(
        loss(&candidates[0], "searched_loss"),
        report["before"]["loss"]
    );
    let best = restarts
        .iter()
        .map(|l| l.as_f64().expect("a loss"))
        .fold(f64::MAX, f64::min);
    assert_eq!(loss(&candidates[1], "searched_loss"), best, "{report}");
    for pair in candidates[1..6].windows(2) {
        assert!(loss(&pair[0], "searched_loss") <= loss(&pair[1], "searched_loss"));
    }
    // The other draw is another: the start's trials come out otherwise
    // from headings turned half a step.
    assert_ne!(
        loss(&candidates[0], "searched_loss"),
        loss(&candidates[0], "fresh_loss"),
        "{report}"
    );
    let mean = |k: &serde_json::Value| (loss(k, "searched_loss") + loss(k, "fresh_loss")) / 2.0;
    let least = (0..candidates.len())
        .min_by(|&a, &b| mean(&candidates[a]).total_cmp(&mean(&candidates[b])))
        .expect("candidates");
    assert_eq!(report["choice"]["chosen"], least, "{report}");
    let chosen = &candidates[least];
    assert_eq!(report["search_loss"], chosen["searched_loss"], "{report}");
    assert_eq!(
        report["parameters"][0]["estimate"], chosen["values"][0],
        "{report}"
    );
}

#[test]
fn calibration_finds_a_hidden_push_force_and_leaves_the_nominal_one_where_it_is() {
    let dir = tempfile::tempdir().expect("dir");
    let (emulate, arena) = weak_robot_in_an_arena(dir.path());
    let arena = arena.as_str();
    let weak = Emulator::start(&emulate.each_ref().map(String::as_str), RELAXED_LINK);
    let nominal = Emulator::start(&["--speed", "max", "--camera-config", arena], RELAXED_LINK);
    for (emulator, truth) in [(&weak, 35.0), (&nominal, 47.1)] {
        let run_dir = tempfile::tempdir().expect("dir");
        let record = run_dir.path().join("hw.mcap");
        let output = emulator
            .evolve(&record, "1", "16")
            .args(["--camera-config", arena])
            .output()
            .expect("evolve runs");
        succeeded(&output);
        let recording = read(&record);
        assert_complete(&recording, 16);
        // The record keeps how the daemon observed its trials, and the
        // cage its camera saw them in (the arena's, the default margin).
        assert_eq!(recording.run.settle_ns, 500_000_000);
        assert_eq!(recording.run.contact_threshold_m, 0.006);
        assert_eq!(
            recording.run.cage,
            Some(proto::Cage {
                length_m: 4.0,
                width_m: 4.0,
                edge_margin_m: 0.25,
            })
        );
        let report = calibrated_push_force(&record);
        let cage = recording.run.cage.expect("a cage");
        assert_near_walls(&report, &recording, &cage);
        let found = &report["parameters"][0];
        let estimate = found["estimate"].as_f64().expect("estimate");
        let tolerance = found["tolerance"].as_f64().expect("tolerance");
        println!("push force {truth} N: estimate {estimate:.2} ± {tolerance:.2} N\n{report}");
        assert!(
            (estimate - truth).abs() <= tolerance,
            "{truth} N is not within {estimate:.2} ± {tolerance:.2} N"
        );
        assert!(
            tolerance <= 0.1 * truth,
            "told within {tolerance:.2} N only"
        );
        assert_eq!(report["fitted_trials"], 12);
        assert_eq!(report["held_out_trials"], 4);
        let loss = |when: &str| report[when]["loss"].as_f64().expect("loss");
        assert!(loss("after") <= loss("before"), "{report}");
    }
}

/// One generation of `trials` random genomes on the nominal emulator in a
/// square arena of `side_m` at 200 px/m, recorded in `dir`: the record and
/// what it holds, every trial complete.
fn evolved_in_arena(
    dir: &Path,
    side_m: f64,
    trials: usize,
    extra: &[&str],
) -> (PathBuf, Recording) {
    let arena = dir.join("arena.toml");
    let far_px = 20.0 + 200.0 * side_m;
    std::fs::write(
        &arena,
        format!("cage_px = [20.0, 20.0, {far_px:.1}, {far_px:.1}]\ncage_m = [{side_m:.1}, {side_m:.1}]\n"),
    )
    .expect("toml");
    let arena = arena.to_str().expect("utf-8");
    let emulator = Emulator::start(&["--speed", "max", "--camera-config", arena], RELAXED_LINK);
    let record = dir.join("hw.mcap");
    let output = emulator
        .evolve(&record, "1", &trials.to_string())
        .args(["--camera-config", arena])
        .args(extra)
        .output()
        .expect("evolve runs");
    succeeded(&output);
    let recording = read(&record);
    assert_complete(&recording, trials);
    (record, recording)
}

#[test]
fn the_emulator_s_camera_sends_frames_of_a_large_arena_past_grpc_s_default_limit() {
    let dir = tempfile::tempdir().expect("dir");
    // 1820 px square: its PNG is about 6 MB, past gRPC's 4 MiB default.
    let (_, recording) = evolved_in_arena(dir.path(), 9.0, 2, &[]);
    // Each trial scored from its two images, found in the big frames.
    for e in &recording.evaluations {
        let found: Vec<bool> = e.markers.iter().map(|m| m.found).collect();
        assert_eq!(found, [true, true], "evaluation {}", e.evaluation.id);
    }
}

#[test]
fn a_calibration_lists_the_trials_that_came_within_the_robot_s_reach_of_a_wall() {
    let dir = tempfile::tempdir().expect("dir");
    // A 2.8 m arena: the marker starts 0.34 m ahead of the middle, 1.06 m
    // from the wall ahead, so that trials that end a little forward come
    // within the robot's reach of it and the others do not.
    let (record, recording) = evolved_in_arena(dir.path(), 2.8, 8, &[]);
    let cage = recording.run.cage.expect("a cage on the record");
    assert_eq!((cage.length_m, cage.width_m), (2.8, 2.8));
    let report_path = dir.path().join("report.json");
    let output = Command::new(binary("evolve"))
        .arg("calibrate")
        .arg(&record)
        .arg("-o")
        .arg(dir.path().join("calibrated.toml"))
        .args(["--param", "actuator.push_force_n", "--evaluations", "1"])
        .args(["--restarts", "1", "--replicas", "1", "--threads", "2"])
        .arg("--report")
        .arg(&report_path)
        .output()
        .expect("evolve calibrate runs");
    succeeded(&output);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).expect("the report"))
            .expect("JSON");
    let listed = assert_near_walls(&report, &recording, &cage);
    // Some trials, not all: the test tells the near from the far.
    assert!(
        !listed.is_empty() && listed.len() < 8,
        "{listed:?}: {}",
        report["walls"]
    );
    // And the fit censored each of them, by default.
    assert_eq!(report["walls"]["near_walls"], "censor");
    assert_eq!(report["censored_trials"], listed.len());
    // The warning names them.
    let stderr = String::from_utf8_lossy(&output.stderr);
    let ids: Vec<String> = listed.iter().map(|(id, _)| id.to_string()).collect();
    assert!(
        stderr.contains(&format!(
            "warning: {} of the 8 trials came within the robot's reach (0.98 m) of the cage's walls (evaluations {})",
            listed.len(),
            ids.join(", ")
        )),
        "{stderr}"
    );
}

#[test]
fn a_calibration_simulates_the_trials_near_the_walls_in_their_cage_and_the_walls_explain_them() {
    let dir = tempfile::tempdir().expect("dir");
    // A 1.6 m arena: the robot starts 0.44–0.46 m from each wall, so that
    // every trial is within its reach of one and the gaits that walk meet
    // them. Every trial starts in the middle, facing +x: the emulator
    // carries the robot back whenever its marker ends within 0.6 m of a
    // wall. The camera tracks the marker, so that where it went before
    // it could touch a wall tells the model's heading.
    let trials = 8;
    let (record, recording) = evolved_in_arena(dir.path(), 1.6, trials, &["--camera-track", "10"]);
    let cage = recording.run.cage.expect("a cage on the record");
    // At the truth (the emulator hides nothing), fitted as the others and
    // simulated in the cage, three starts a trial.
    let calibrated = |how: &str| -> serde_json::Value {
        let report = dir.path().join(format!("{how}.json"));
        let output = Command::new(binary("evolve"))
            .arg("calibrate")
            .arg(&record)
            .arg("-o")
            .arg(dir.path().join(format!("{how}.toml")))
            .args(["--param", "actuator.push_force_n", "--evaluations", "1"])
            .args(["--restarts", "1", "--replicas", "3", "--threads", "2"])
            .args(["--holdout-every", "0", "--near-walls", how])
            .arg("--report")
            .arg(&report)
            .output()
            .expect("evolve calibrate runs");
        succeeded(&output);
        serde_json::from_str(&std::fs::read_to_string(&report).expect("the report")).expect("JSON")
    };
    let (fitted, caged) = (calibrated("fit"), calibrated("simulate"));
    let listed = assert_near_walls(&caged, &recording, &cage);
    assert_eq!(listed.len(), trials, "every trial near a wall");
    assert_eq!(caged["walls"]["near_walls"], "simulate");
    assert_eq!(caged["caged_trials"], trials);
    assert_eq!(caged["censored_trials"], 0);
    let outcomes = |report: &serde_json::Value| -> Vec<(u64, bool, f64)> {
        report_trials(report, |t| {
            (
                t["evaluation_id"].as_u64().expect("an id"),
                t["caged"].as_bool().expect("caged or not"),
                t["before"]["distance_error_m"].as_f64().expect("an error"),
            )
        })
    };
    let (free, walled) = (outcomes(&fitted), outcomes(&caged));
    assert_eq!(free.len(), trials);
    eprintln!("without walls {free:?}\nwith them {walled:?}");
    let (mut stopped, mut free_error, mut walled_error) = (0, 0.0, 0.0);
    for (&(id, in_cage, f), &(walled_id, caged_here, w)) in free.iter().zip(&walled) {
        assert_eq!(id, walled_id);
        assert!(!in_cage && caged_here, "evaluation {id}");
        free_error += f.abs();
        walled_error += w.abs();
        // Where the model without walls is 10 cm or more off, a wall
        // stopped or turned the robot (a chaotic gait's three starts
        // spread less): the walls explain the trial better.
        if f.abs() > 0.1 {
            stopped += 1;
            assert!(
                w.abs() < f.abs(),
                "evaluation {id}: {w} m with walls against {f} m without"
            );
        }
    }
    assert!(stopped >= 1, "no trial the walls stopped: {free:?}");
    assert!(
        walled_error < 0.5 * free_error,
        "|error| {walled_error} m with walls against {free_error} m without"
    );
}

/// The robot's reach from its marker in the ground plane, by the design's
/// numbers (docs/design.md, "The robot"): the marker above the front
/// section's upper foot, at x = +342 mm, y = 0; the farthest feet the back
/// section's lower ones, at x = −342 mm and y = ±342 mm (the 724 mm
/// frames' corners, less the feet's 20 mm radius), 20 mm in radius; and a
/// 100 mm stroke more for each of the two Stewart platforms.
fn nominal_reach_m() -> f64 {
    0.684f64.hypot(0.342) + 0.020 + 2.0 * 0.100
}

/// A calibration report's `walls` against the record: the trials whose
/// marker, in any image of the attempt that scored them (or on their
/// track), was within the robot's reach of `cage`'s walls. Returns them
/// (evaluation id, least distance).
fn assert_near_walls(
    report: &serde_json::Value,
    recording: &Recording,
    cage: &proto::Cage,
) -> Vec<(u64, f64)> {
    let walls = &report["walls"];
    let reach = walls["reach_m"]
        .as_f64()
        .unwrap_or_else(|| panic!("{walls}"));
    assert!((reach - nominal_reach_m()).abs() < 1e-9, "{reach}");
    let mut expected = Vec::new();
    for e in &recording.evaluations {
        let scored = e.markers.iter().map(|m| m.attempt).max().expect("markers");
        let nearest = e
            .markers
            .iter()
            .filter(|m| m.found && m.attempt == scored)
            .map(|m| (cage.length_m / 2.0 - m.x_m.abs()).min(cage.width_m / 2.0 - m.y_m.abs()))
            .fold(f64::INFINITY, f64::min);
        if nearest < reach {
            expected.push((e.evaluation.id, nearest));
        }
    }
    let listed: Vec<(u64, f64)> = walls["trials"]
        .as_array()
        .unwrap_or_else(|| panic!("{walls}"))
        .iter()
        .map(|t| {
            (
                t["evaluation_id"].as_u64().expect("an id"),
                t["nearest_wall_m"].as_f64().expect("a distance"),
            )
        })
        .collect();
    assert_eq!(listed.len(), expected.len(), "{listed:?} {expected:?}");
    for ((id, near), (want_id, want)) in listed.iter().zip(&expected) {
        assert_eq!(id, want_id, "{listed:?} {expected:?}");
        assert!((near - want).abs() < 1e-12, "{listed:?} {expected:?}");
    }
    listed
}

/// A model-assisted run of 8 hardware trials (4 initial) against
/// `emulator`, recorded to `record`: small models (one parameter, an edge
/// section weighed at 1.3 kg, two candidates of 8 parameter sets each, a
/// GA of 6 for 1 generation) for a test's time.
fn model_assisted(emulator: &Emulator, record: &Path, arena: &str) -> Command {
    let mut command = emulator.host(&emulator.url, record);
    command
        .args(["--camera-config", arena, "--population", "6", "--seed", "5"])
        .args(["--pairs", "3", "--shielded", "2", "--threads", "2"])
        .args(["--model-assisted", "--hardware-budget", "8"])
        .args(["--model-param", "actuator.push_force_n", "--ensemble", "2"])
        .args(["--model-measured", "mass.edge_section_kg=1.3"])
        .args(["--model-evaluations", "8", "--model-refit-evaluations", "8"])
        .args(["--model-generations", "1"]);
    command
}

#[test]
fn a_model_assisted_run_stopped_by_sigterm_says_how_many_trials_the_record_keeps() {
    let dir = tempfile::tempdir().expect("dir");
    let (emulate, arena) = weak_robot_in_an_arena(dir.path());
    let emulator = Emulator::start(&emulate.each_ref().map(String::as_str), RELAXED_LINK);
    // SIGTERM once the 5th trial is on disk: most often during the model
    // step that chooses the 6th (it takes seconds), else in that trial.
    let record = dir.path().join("stopped.mcap");
    let child = model_assisted(&emulator, &record, arena.as_str())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("evolve starts");
    let deadline = std::time::Instant::now() + Duration::from_secs(300);
    while Recording::read(&record, StreamOptions::SUMMARY).map_or(0, |r| r.evaluations.len()) < 5 {
        assert!(std::time::Instant::now() < deadline, "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
    let output = child.wait_with_output().expect("waits");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    // The count it gives is the record's trials, not the model fit's
    // parameter sets or the GA's simulations.
    let kept = read(&record).evaluations.len();
    assert!(kept == 5 || kept == 6, "{kept} trials kept\n{stderr}");
    assert!(
        stderr.contains(&format!(
            "SIGTERM: stopped on request after {kept} evaluations"
        )),
        "{kept} trials on the record\n{stderr}"
    );
    assert!(stderr.contains("resume with: evolve --resume"), "{stderr}");
}

/// A model step with its wall-clock time left out: the rest is decided
/// by the trials and the seed.
fn decided(step: &proto::ModelStep) -> proto::ModelStep {
    proto::ModelStep {
        seconds: 0.0,
        ..step.clone()
    }
}

#[test]
fn a_model_assisted_run_records_its_8_trials_and_model_steps_and_resumes_after_a_kill_to_the_same_result()
 {
    let dir = tempfile::tempdir().expect("dir");
    let (emulate, arena) = weak_robot_in_an_arena(dir.path());
    let (emulate, arena) = (emulate.each_ref().map(String::as_str), arena.as_str());
    // The same hidden robot twice: one run straight through, one killed.
    let straight = Emulator::start(&emulate, RELAXED_LINK);
    let killed = Emulator::start(&emulate, RELAXED_LINK);

    let reference = dir.path().join("straight.mcap");
    succeeded(
        &model_assisted(&straight, &reference, arena)
            .output()
            .expect("evolve runs"),
    );

    // Killed while the models choose trial 6 (a model step takes seconds;
    // the 5th trial is on disk when it starts).
    let record = dir.path().join("killed.mcap");
    let mut child = model_assisted(&killed, &record, arena)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("evolve starts");
    let deadline = std::time::Instant::now() + Duration::from_secs(300);
    loop {
        let held =
            Recording::read(&record, StreamOptions::SUMMARY).map_or(0, |r| r.evaluations.len());
        if held >= 5 {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("waits");
    let cut = read(&record);
    assert_eq!(
        cut.evaluations.len(),
        5,
        "killed during a trial, not a model step"
    );
    let resumed = Command::new(binary("evolve"))
        .arg("--resume")
        .arg(&record)
        .args(["--robot", &killed.url, "--token-file"])
        .arg(&killed.token)
        .args(["--camera", "emulator", "--camera-config", arena])
        .output()
        .expect("evolve runs");
    succeeded(&resumed);

    let (a, b) = (read(&reference), read(&record));
    for recording in [&a, &b] {
        assert_complete(recording, 8);
        let model = recording
            .run
            .model_assisted
            .as_ref()
            .expect("/run says how");
        assert_eq!(model.hardware_budget, 8);
        assert_eq!(model.refit_evaluations, 8);
        assert_eq!(model.parameters[0].key, "actuator.push_force_n");
        // The weighed section on the record, so that the resumed run's
        // models (which read it there) are the straight run's.
        assert_eq!(model.measured.len(), 1);
        assert_eq!(
            (model.measured[0].key.as_str(), model.measured[0].value),
            ("mass.edge_section_kg", 1.3)
        );
        // A step before each trial, naming the evaluation it chose.
        let steps = &recording.model_steps;
        assert_eq!(steps.len(), 8, "{steps:#?}");
        for (k, step) in steps.iter().enumerate() {
            assert_eq!(step.step as usize, k);
            assert_eq!(step.evaluation_id, k as u64 + 1);
        }
        for step in &steps[..4] {
            assert_eq!(step.choice(), proto::ModelChoice::Initial);
            assert!(step.candidates.is_empty());
            assert!(step.population.is_empty());
        }
        // Each step's GA goes on from the step before's last generation,
        // which each model step records, the run's population of 6 (so the
        // resumed run's step 5 started from the record's step 4, and the
        // two runs' steps agree below).
        assert!(model.carry_population);
        // Trials near the walls censored, by default.
        assert!(model.censor_near_walls && !model.simulate_near_walls);
        for step in &steps[4..] {
            assert_eq!(step.population.len(), 6, "step {}", step.step);
        }
        // κ by hand: +1 at the first model step (4) to −1 at the last (7).
        let kappas = [1.0, 1.0 / 3.0, -1.0 / 3.0, -1.0];
        for (step, kappa) in steps[4..].iter().zip(kappas) {
            assert!((step.kappa - kappa).abs() < 1e-12, "{step:#?}");
            let expected = if kappa > 0.0 {
                proto::ModelChoice::Explore
            } else {
                proto::ModelChoice::Exploit
            };
            assert_eq!(step.choice(), expected);
            assert_eq!(step.fitted_trials, step.step, "every trial before it");
            assert_eq!(step.candidates.len(), 2);
            // Mean, spread and mean + κ·spread, again from the candidates.
            let p: Vec<f64> = step
                .candidates
                .iter()
                .map(|c| c.predicted_distance_m)
                .collect();
            let mean = (p[0] + p[1]) / 2.0;
            let spread = (p[0] - p[1]).abs() / 2.0;
            assert!((step.predicted_mean_m - mean).abs() < 1e-12);
            assert!((step.predicted_spread_m - spread).abs() < 1e-12);
            assert!((step.acquisition - (mean + kappa * spread)).abs() < 1e-9);
            for c in &step.candidates {
                let push = c.parameters[0].value;
                assert!((23.55..=70.65).contains(&push), "outside its box: {push}");
            }
        }
        // The genomes the models chose are new: none was tried before.
        let genomes: Vec<_> = recording
            .evaluations
            .iter()
            .map(|e| e.genome.clone().expect("genome"))
            .collect();
        for (k, g) in genomes.iter().enumerate().skip(4) {
            assert_eq!(g.origin(), proto::GenomeOrigin::Model);
            let genes =
                |g: &proto::Genome| (g.init.clone(), g.switch_a.clone(), g.switch_b.clone());
            assert!(
                genomes[..k].iter().all(|h| genes(h) != genes(g)),
                "trial {k} repeats an earlier genome"
            );
        }
    }
    // Killed and resumed, the same run: the same trials, fitnesses and
    // model steps as straight through (on another emulator of the same
    // hidden robot).
    let trials = |r: &Recording| -> Vec<(proto::Genome, f64)> {
        r.evaluations
            .iter()
            .map(|e| (e.genome.clone().expect("genome"), e.evaluation.fitness))
            .collect()
    };
    assert_eq!(trials(&a), trials(&b));
    let steps =
        |r: &Recording| -> Vec<proto::ModelStep> { r.model_steps.iter().map(decided).collect() };
    assert_eq!(steps(&a), steps(&b));
    // Only 8 trials ran on the robot: the kill came between two.
    let journal = killed.journal();
    assert_eq!(
        journal
            .matches("completed after 210 steps; all actuators retracted")
            .count(),
        8,
        "{journal}"
    );
    // `analyze model`: a row per step, the robot's measure beside the
    // models' prediction, recomputed here from the evaluations.
    let output = Command::new(binary("analyze"))
        .args(["model", "--format", "json"])
        .arg(&record)
        .output()
        .expect("analyze runs");
    succeeded(&output);
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).expect("JSON");
    assert_eq!(rows.len(), 8);
    for (row, (evaluation, step)) in rows.iter().zip(b.evaluations.iter().zip(&b.model_steps)) {
        let d = evaluation
            .evaluation
            .settled_marker_displacement_m
            .as_ref()
            .expect("the camera's measure");
        let distance = d.x.hypot(d.y);
        let measured = row["measured_distance_m"].as_f64().expect("measured");
        assert!((measured - distance).abs() < 1e-9, "{row}");
        if step.candidates.is_empty() {
            assert!(row["prediction_error_m"].is_null(), "{row}");
        } else {
            let error = row["prediction_error_m"].as_f64().expect("error");
            assert!((error - (step.predicted_mean_m - distance)).abs() < 1e-9);
        }
    }
    assert_model_figure_and_truth(&b, &record, &dir.path().join("hidden.toml"));
    println!(
        "model-assisted fitnesses: {:?}",
        trials(&a).iter().map(|t| t.1).collect::<Vec<_>>()
    );
}

/// `analyze model --truth --figure` of a model-assisted record whose robot
/// hid a push force of 35 N: the last step's candidates beside the truth,
/// recomputed here from the record, in the table and in the figure's
/// caption; the figure as PNG (its size: one parameter panel) and as SVG.
fn assert_model_figure_and_truth(recording: &Recording, record: &Path, hidden: &Path) {
    let last = recording.model_steps.last().expect("model steps");
    let push: Vec<f64> = last
        .candidates
        .iter()
        .map(|c| c.parameters[0].value)
        .collect();
    let mean = push.iter().sum::<f64>() / push.len() as f64;
    let spread = (push.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / push.len() as f64).sqrt();
    let dir = record.parent().expect("a folder");
    for extension in ["png", "svg"] {
        let figure = dir.join(format!("model.{extension}"));
        let output = Command::new(binary("analyze"))
            .arg("model")
            .arg(record)
            .arg("--truth")
            .arg(hidden)
            .arg("--figure")
            .arg(&figure)
            .output()
            .expect("analyze runs");
        succeeded(&output);
        let stdout = String::from_utf8_lossy(&output.stdout);
        let line = stdout
            .lines()
            .find(|l| l.starts_with("actuator.push_force_n"))
            .unwrap_or_else(|| panic!("no truth line: {stdout}"));
        let words: Vec<&str> = line.split_whitespace().collect();
        let number = |i: usize| words[i].parse::<f64>().expect("a number");
        assert!((number(1) - mean).abs() < 1e-4, "{line}");
        assert!((number(2) - spread).abs() < 1e-4, "{line}");
        assert_eq!(number(3), 35.0, "{line}");
        let error = format!("{:+.1}", (mean - 35.0) / 35.0 * 100.0);
        assert_eq!(words[4], error, "{line}");
        let within = if (mean - 35.0).abs() <= spread {
            "yes"
        } else {
            "no"
        };
        assert_eq!(words.last(), Some(&within), "{line}");
        // The weighed section (1.3 kg) beside the truth the hidden file
        // leaves at the model's 1.158 kg: 12.3 % heavy.
        assert!(
            stdout.contains(
                "measured on the robot, set in every candidate and not fitted: mass.edge_section_kg = 1.3"
            ),
            "{stdout}"
        );
        let weighed = stdout
            .lines()
            .find(|l| l.starts_with("mass.edge_section_kg"))
            .unwrap_or_else(|| panic!("no measured line: {stdout}"));
        let words: Vec<&str> = weighed.split_whitespace().collect();
        assert_eq!(
            &words[1..6],
            ["1.3000", "measured", "1.1580", "+12.3", "%"],
            "{weighed}"
        );
        if extension == "png" {
            let image = image::open(&figure).expect("a PNG").to_rgb8();
            assert_eq!(image.dimensions(), (1500, 40 + 340 + 250));
            // Drawn on: not one colour.
            let first = image.get_pixel(0, 0);
            assert!(image.pixels().any(|p| p != first));
        } else {
            let text = std::fs::read_to_string(&figure).expect("svg");
            let document = roxmltree::Document::parse(&text).expect("SVG is XML");
            let caption = format!("push_force_n: {mean:.1} ± {spread:.1} (truth 35.0)");
            assert!(
                document
                    .descendants()
                    .filter_map(|n| n.text())
                    .any(|t| t.trim() == caption),
                "no caption {caption:?} in the SVG"
            );
        }
    }
    // A truth that is not a parameter file, or a figure of neither format,
    // is refused before anything is written.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[actuator]\npush_force_n = \"strong\"\n").expect("toml");
    for (option, value, needle) in [
        ("--truth", bad, "is not a robot parameter file"),
        (
            "--figure",
            dir.join("model.jpg"),
            "must end in .png or .svg",
        ),
    ] {
        let output = Command::new(binary("analyze"))
            .arg("model")
            .arg(record)
            .arg(option)
            .arg(&value)
            .output()
            .expect("analyze runs");
        assert!(!output.status.success());
        assert!(output.stdout.is_empty());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains(needle), "{stderr}");
    }
    assert!(!dir.join("model.jpg").exists());
}

#[test]
fn the_marker_tracked_during_a_trial_is_on_the_record_at_the_asked_rate_within_half_a_pixel_of_the_truth()
 {
    let emulator = Emulator::start(&["--speed", "max"], RELAXED_LINK);
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("tracked.mcap");
    succeeded(
        &emulator
            .evolve(&record, "1", "2")
            .args(["--camera-track", "20"])
            .output()
            .expect("evolve runs"),
    );
    let recording = read(&record);
    assert_complete(&recording, 2);
    // The emulator's truth: the marker's pixels it projected, in its
    // journal, one line a trial.
    let journal = emulator.journal();
    let truths: Vec<Vec<(f64, f64)>> = journal
        .lines()
        .filter_map(|l| l.split_once("points at 20 Hz (px): "))
        .map(|(_, points)| {
            points
                .split(' ')
                .map(|p| {
                    let (u, v) = p.split_once(',').expect("u,v");
                    (u.parse().expect("u"), v.parse().expect("v"))
                })
                .collect()
        })
        .collect();
    assert_eq!(truths.len(), 2, "{journal}");
    for (evaluation, truth) in recording.evaluations.iter().zip(&truths) {
        let during: Vec<&proto::MarkerDetection> = evaluation
            .markers
            .iter()
            .filter(|m| m.phase() == proto::CameraPhase::During)
            .collect();
        // 20 Hz over the 210 steps of 25 ms: t = 0, 50 ms, …, 5.25 s.
        assert_eq!(during.len(), 106);
        assert_eq!(truth.len(), 106);
        for (k, (m, &(u, v))) in during.iter().zip(truth).enumerate() {
            assert_eq!(m.trial_time_ns, k as u64 * 50_000_000);
            assert_eq!(m.evaluation_id, evaluation.evaluation.id);
            assert!(m.found);
            let error = (m.u_px - u).hypot(m.v_px - v);
            assert!(error <= 0.5, "point {k}: {error} px from the truth");
        }
        // The track starts where the camera's before image, tracked from
        // its pixels, saw the marker.
        let before = evaluation
            .markers
            .iter()
            .find(|m| m.phase() == proto::CameraPhase::Before)
            .expect("a before image");
        let gap = (during[0].u_px - before.u_px).hypot(during[0].v_px - before.v_px);
        assert!(
            gap <= 0.5,
            "the track starts {gap} px from the before image's marker"
        );
        // The marker moved during the trial, and the track saw it move.
        let last = during.last().expect("points");
        assert!((last.u_px - during[0].u_px).hypot(last.v_px - during[0].v_px) > 1.0);
        // On the record between the trial's steps, in time order.
        let times: Vec<u64> = during.iter().map(|m| m.image_unix_ns).collect();
        assert!(times.windows(2).all(|w| w[0] < w[1]));
    }
    assert_log_times_never_go_back(&record);

    // `analyze compare` against the record's replay: the track error,
    // recomputed here from the decoded markers and the replay's samples.
    let replay = dir.path().join("replay.mcap");
    succeeded(
        &Command::new(binary("evolve"))
            .arg("replay")
            .arg(&record)
            .arg("--record")
            .arg(&replay)
            .output()
            .expect("evolve replay runs"),
    );
    let compared = Command::new(binary("analyze"))
        .args(["compare", "--format", "json"])
        .arg(&record)
        .arg(&replay)
        .output()
        .expect("analyze runs");
    succeeded(&compared);
    let report: serde_json::Value = serde_json::from_slice(&compared.stdout).expect("JSON");
    let simulated = Recording::read(&replay, StreamOptions::STEPS).expect("the replay");
    for (row, (robot, sim)) in report["genomes"]
        .as_array()
        .expect("rows")
        .iter()
        .zip(recording.evaluations.iter().zip(&simulated.evaluations))
    {
        let track: Vec<&proto::MarkerDetection> = robot
            .markers
            .iter()
            .filter(|m| m.phase() == proto::CameraPhase::During)
            .collect();
        let marker = |i: usize| sim.samples[i].sample.marker_m;
        let (x0, y0) = (track[0].x_m, track[0].y_m);
        let mut squares = 0.0;
        for m in &track {
            // Step i ends at (i + 1) · 25 ms; before that, step 0's end.
            let steps = m.trial_time_ns as f64 / 25e6 - 1.0;
            let sim_at = if steps <= 0.0 {
                marker(0)
            } else {
                let i = (steps.floor() as usize).min(sim.samples.len() - 2);
                let f = steps - i as f64;
                marker(i) * (1.0 - f) + marker(i + 1) * f
            };
            let d_robot = (m.x_m - x0).hypot(m.y_m - y0);
            let d_sim = (sim_at.x - marker(0).x).hypot(sim_at.y - marker(0).y);
            squares += (d_robot - d_sim).powi(2);
        }
        let expected = (squares / track.len() as f64).sqrt();
        let found = row["track_error_m"].as_f64().expect("a track error");
        assert!(
            (found - expected).abs() < 1e-9,
            "{found} against {expected}"
        );
    }
    assert!(report["mean_track_error_m"].as_f64().is_some(), "{report}");
}
