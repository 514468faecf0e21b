//! Runs of the `evolve` binary killed, interrupted and resumed: SIGKILL at
//! two dozen moments (and again during the resume), Ctrl-C once and twice,
//! SIGTERM. Each ends, resumed in place, as the record the uninterrupted
//! run writes, message by message, with no evaluation twice.
//!
//! A kill mostly lands while a trial is being simulated: the record then
//! holds the evaluations before it, and the trial is run again. (An
//! evaluation goes to disk in one write; kills inside a half-written chunk,
//! a checkpoint's included, are the cuts of `resume.rs`.)

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use nonaped_schemas::{Recording, StreamOptions};

use crate::support::{binary, message_list, python_script};

/// A run of six generations of eight genomes on one thread: about a
/// second, twenty-eight trials.
fn evolve(record: &Path) -> Command {
    let mut command = Command::new(binary("evolve"));
    command
        .arg("--record")
        .arg(record)
        .args(["--generations", "6", "--population", "8", "--pairs", "6"])
        .args(["--shielded", "2", "--seed", "77", "--threads", "1"]);
    command
}

fn resume(record: &Path) -> Output {
    Command::new(binary("evolve"))
        .arg("--resume")
        .arg(record)
        .output()
        .expect("evolve runs")
}

fn succeeded(output: &Output) {
    assert!(
        output.status.success(),
        "exit {:?}\nstderr: {}",
        output.status.code(),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The uninterrupted run, and how long it took.
fn uninterrupted(dir: &Path) -> (PathBuf, Duration) {
    let path = dir.join("full.mcap");
    let started = Instant::now();
    succeeded(&evolve(&path).output().expect("evolve runs"));
    (path, started.elapsed())
}

fn signal(child: &Child, name: &str) {
    let status = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
}

/// Waits until the record being written holds `n` evaluations.
fn wait_for_evaluations(path: &Path, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let held = Recording::read(path, StreamOptions::SUMMARY).map_or(0, |r| r.evaluations.len());
        if held >= n {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the run never got to {n} evaluations"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// True when the messages of `path` are the first ones of `full`.
fn is_prefix(path: &Path, full: &[(String, u64, Vec<u8>)]) -> bool {
    let part = message_list(path);
    part.len() <= full.len() && part[..] == full[..part.len()]
}

#[test]
fn a_run_killed_at_two_dozen_moments_resumes_in_place_to_the_uninterrupted_run() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (full_path, took) = uninterrupted(dir.path());
    let full = message_list(&full_path);
    let full_run = Recording::read(&full_path, StreamOptions::SUMMARY).expect("reads");
    let (mut resumed, mut inside, mut generations, mut crashed) =
        (0, 0, std::collections::BTreeSet::new(), 0);
    let moments = 24;
    for i in 0..moments {
        let path = dir.path().join(format!("killed-{i}.mcap"));
        // Spread over the run, start-up included.
        let at = took.mul_f64((f64::from(i) + 0.5) / f64::from(moments));
        let mut child = evolve(&path)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("evolve starts");
        std::thread::sleep(at);
        child.kill().expect("SIGKILL");
        child.wait().expect("waits");
        let Ok(killed) = Recording::read(&path, StreamOptions::SUMMARY) else {
            // Killed before its first flush: nothing to resume, nothing lost.
            let output = resume(&path);
            assert_eq!(output.status.code(), Some(1), "moment {i}");
            continue;
        };
        // What a kill leaves is the start of the uninterrupted record.
        assert!(is_prefix(&path, &full), "moment {i}: not a prefix");
        let on_record = killed.evaluations.len();
        if let Some(last) = killed.evaluations.last() {
            generations.insert(last.evaluation.generation);
        }
        // Killed inside a generation: its evaluations so far are reused.
        if killed.evaluations.len()
            > killed
                .checkpoints
                .last()
                .map_or(0, |c| c.total_evaluations as usize)
        {
            inside += 1;
        }
        // Every third: kill the resume too, somewhere.
        if i % 3 == 0 {
            let mut child = Command::new(binary("evolve"))
                .arg("--resume")
                .arg(&path)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("evolve starts");
            std::thread::sleep(took.mul_f64(0.05 + 0.5 * f64::from(i) / f64::from(moments)));
            child.kill().expect("SIGKILL");
            child.wait().expect("waits");
            // The record holds at least what it held, still the start of the run.
            let after = Recording::read(&path, StreamOptions::SUMMARY).expect("still reads");
            assert!(
                after.evaluations.len() >= on_record,
                "moment {i}: lost evaluations"
            );
            assert!(
                is_prefix(&path, &full),
                "moment {i}: the crashed resume broke it"
            );
            crashed += 1;
        }
        let done = Recording::read(&path, StreamOptions::SUMMARY)
            .is_ok_and(|r| r.completion.is_finished() && r.generations.len() == 6);
        // (Unless the resume it was finished before its kill.)
        if !done {
            let output = resume(&path);
            succeeded(&output);
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert!(stderr.contains("resuming generation"), "{stderr}");
        }
        let got = message_list(&path);
        assert_eq!(got.len(), full.len(), "moment {i} ({at:?})");
        assert!(
            got == full,
            "moment {i} ({at:?}): differs from the uninterrupted run"
        );
        let ids: Vec<u64> = Recording::read(&path, StreamOptions::SUMMARY)
            .expect("reads")
            .evaluations
            .iter()
            .map(|e| e.evaluation.id)
            .collect();
        assert_eq!(
            ids,
            (1..=full_run.evaluations.len() as u64).collect::<Vec<_>>()
        );
        resumed += 1;
    }
    println!(
        "{resumed} kills resumed ({inside} inside a generation, last evaluation in generations {generations:?}), {crashed} resumes killed too; the run took {took:?}"
    );
    assert!(
        resumed >= 20,
        "only {resumed} kills left something to resume"
    );
    assert!(inside >= 5, "only {inside} kills inside a generation");
    assert!(
        generations.len() >= 4,
        "kills in generations {generations:?}"
    );
}

/// A run's record checked by the official Python reader: its summary, its
/// indexes and the evaluations it decodes.
fn python_check(path: &Path) -> serde_json::Value {
    let printed = python_script("check_finished.py", &[path.as_os_str()]);
    serde_json::from_slice(&printed).expect("json")
}

/// The command a stopped run printed to resume it, run.
fn run_printed_command(stderr: &str) -> Output {
    let line = stderr
        .lines()
        .find_map(|l| l.strip_prefix("resume with: "))
        .unwrap_or_else(|| panic!("no resume command printed:\n{stderr}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(words[0], "evolve");
    Command::new(binary("evolve"))
        .args(&words[1..])
        .output()
        .expect("evolve runs")
}

#[test]
fn ctrl_c_finishes_the_record_and_the_printed_command_resumes_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (full_path, _) = uninterrupted(dir.path());
    let full = message_list(&full_path);
    for (name, code) in [("INT", 130), ("TERM", 143)] {
        let path = dir.path().join(format!("{name}.mcap"));
        let child = evolve(&path)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("evolve starts");
        wait_for_evaluations(&path, 10);
        // While it runs, nothing else writes its record.
        for other in [
            resume(&path),
            evolve(&path).arg("--force").output().expect("runs"),
        ] {
            assert_eq!(other.status.code(), Some(1));
            let stderr = String::from_utf8_lossy(&other.stderr);
            assert!(
                stderr.contains("is being written by another process"),
                "{stderr}"
            );
        }
        signal(&child, name);
        let output = child.wait_with_output().expect("waits");
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        assert_eq!(output.status.code(), Some(code), "SIG{name}: {stderr}");
        assert!(
            stderr.contains(&format!("SIG{name}: stopped on request")),
            "{stderr}"
        );
        // Finished: the Python reader finds its summary and indexes.
        let stopped = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
        assert!(stopped.completion.is_finished(), "SIG{name}");
        assert!(stopped.evaluations.len() < 28, "stopped before the end");
        let check = python_check(&path);
        assert_eq!(check["summary"], true, "{check}");
        assert!(check["chunk_indexes"].as_u64().unwrap_or(0) > 10, "{check}");
        assert_eq!(
            check["evaluations"].as_u64(),
            Some(stopped.evaluations.len() as u64),
            "{check}"
        );
        let output = run_printed_command(&stderr);
        succeeded(&output);
        assert!(
            message_list(&path) == full,
            "SIG{name}: differs from the uninterrupted run"
        );
    }
}

#[test]
fn a_second_ctrl_c_stops_at_once_and_the_record_still_resumes() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (full_path, _) = uninterrupted(dir.path());
    let path = dir.path().join("twice.mcap");
    let mut child = evolve(&path)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("evolve starts");
    let lines = BufReader::new(child.stderr.take().expect("stderr"));
    let (sender, heard) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in lines.lines().map_while(Result::ok) {
            let _ = sender.send(line);
        }
    });
    wait_for_evaluations(&path, 6);
    signal(&child, "INT");
    // The second once the first is heard (two pending SIGINTs are one),
    // while the trial in flight still runs.
    let mut stderr = String::new();
    for line in heard.iter() {
        stderr.push_str(&line);
        stderr.push('\n');
        if line.contains("finishing the trials in flight") {
            break;
        }
    }
    signal(&child, "INT");
    let status = child.wait().expect("waits");
    reader.join().expect("reader");
    for line in heard.try_iter() {
        stderr.push_str(&line);
        stderr.push('\n');
    }
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("SIGINT: stopped at once"), "{stderr}");
    assert!(Recording::read(&path, StreamOptions::SUMMARY).is_ok());
    succeeded(&run_printed_command(&stderr));
    assert!(message_list(&path) == message_list(&full_path));
}
