//! `--progress json`: the events of a small run and of a small study's
//! runs, parsed with serde_json and checked against the records they
//! describe.

use std::path::Path;

use serde_json::Value;

use super::{assert_success, evolve, path_str};

/// Every line of `text` as a JSON object (a line that is not one fails).
fn events(text: &str) -> Vec<Value> {
    text.lines()
        .map(|line| {
            let value: Value =
                serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: not JSON: {line:?}"));
            assert!(value["event"].is_string(), "{line}");
            value
        })
        .collect()
}

/// The fitness of each evaluation on the record, in record order.
fn recorded_fitness(path: &Path) -> Vec<f64> {
    nonaped_schemas::Recording::read(path, nonaped_schemas::StreamOptions::SUMMARY)
        .expect("reads")
        .evaluations
        .iter()
        .map(|e| e.evaluation.fitness)
        .collect()
}

/// Checks a whole run's events: started, then each generation's trials
/// (numbered from 1, the run's evaluations counting up by one) and its
/// generation event, then finished; returns the trials' fitness in order
/// and the finished event.
fn check_run(events: &[Value], seed: u64, generations: u64, population: u64) -> (Vec<f64>, Value) {
    let started = &events[0];
    assert_eq!(started["event"], "started");
    assert_eq!(started["seed"], seed);
    assert_eq!(started["generations"], generations);
    assert_eq!(started["next_generation"], 0);
    assert_eq!(started["population_size"], population);
    assert_eq!(started["evaluations"], 0);
    assert_eq!(started["fitness_unit"], "m");
    let mut fitness = Vec::new();
    let mut evaluations = 0;
    let mut at = 1;
    for generation in 0..generations {
        let mut done = 0;
        while events[at]["event"] == "trial" {
            let trial = &events[at];
            done += 1;
            evaluations += 1;
            assert_eq!(trial["generation"], generation, "{trial}");
            assert_eq!(trial["done"], done, "{trial}");
            assert_eq!(trial["evaluations"], evaluations, "{trial}");
            assert!(trial["max_lateness_ms"].is_null(), "simulation: {trial}");
            fitness.push(trial["fitness"].as_f64().expect("fitness"));
            at += 1;
        }
        // The first generation evaluates everyone; later ones the slots
        // their breeding replaced (two a pair at most).
        if generation == 0 {
            assert_eq!(done, population);
        }
        assert!(done > 0, "generation {generation} evaluated none");
        for trial in &events[at - done as usize..at] {
            assert_eq!(trial["of"], done, "{trial}");
        }
        let end = &events[at];
        assert_eq!(end["event"], "generation", "{end}");
        assert_eq!(end["generation"], generation);
        assert_eq!(end["generations"], generations);
        assert_eq!(end["evaluations"], evaluations);
        let best = end["best_fitness"].as_f64().expect("best");
        let so_far = fitness.iter().copied().fold(f64::MIN, f64::max);
        assert_eq!(best, so_far, "the best of every evaluation so far");
        at += 1;
    }
    let finished = events[at].clone();
    assert_eq!(finished["event"], "finished", "{finished}");
    assert_eq!(events.len(), at + 1, "nothing after finished");
    assert_eq!(finished["generations"], generations);
    assert_eq!(finished["evaluations"], evaluations);
    assert_eq!(
        finished["best_fitness"].as_f64(),
        Some(fitness.iter().copied().fold(f64::MIN, f64::max))
    );
    for row in ["init", "switch_a", "switch_b"] {
        assert_eq!(
            finished["best_genome"][row].as_array().map(Vec::len),
            Some(24)
        );
    }
    (fitness, finished)
}

#[test]
fn a_run_s_json_progress_is_every_trial_and_generation_of_its_record() {
    let dir = tempfile::tempdir().expect("dir");
    let record = dir.path().join("run.mcap");
    let output = evolve(&[
        "--record",
        path_str(&record),
        "--generations",
        "3",
        "--population",
        "6",
        "--pairs",
        "2",
        "--shielded",
        "1",
        "--seed",
        "4",
        "--threads",
        "2",
        "--progress",
        "json",
    ]);
    assert_success(&output);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let events = events(&stdout);
    let (fitness, finished) = check_run(&events, 4, 3, 6);
    // The trials as told are the record's evaluations, in its order.
    assert_eq!(fitness, recorded_fitness(&record));
    assert_eq!(finished["record"], path_str(&record));
    assert_eq!(finished["threads"], 2);
    assert_eq!(
        finished["bytes"].as_u64(),
        Some(std::fs::metadata(&record).expect("record").len())
    );
    // No words for people in the stream; none of the per-generation lines
    // on stderr either.
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!stderr.contains("generation 1/3"), "{stderr}");
}

#[test]
fn a_study_s_runs_write_their_events_and_its_progress_adds_them_up() {
    let dir = tempfile::tempdir().expect("dir");
    let out = dir.path().join("study");
    let output = evolve(&[
        "study",
        "--runs",
        "2",
        "--jobs",
        "2",
        "--out",
        path_str(&out),
        "--base-seed",
        "5",
        "--generations",
        "2",
        "--population",
        "6",
        "--pairs",
        "2",
        "--shielded",
        "1",
    ]);
    assert_success(&output);
    let (mut evaluations, mut best) = (0, (f64::MIN, 0));
    for seed in [5, 6] {
        let text =
            std::fs::read_to_string(out.join(format!("logs/run-{seed}.jsonl"))).expect("events");
        let (fitness, finished) = check_run(&events(&text), seed, 2, 6);
        let record = out.join(format!("run-{seed}.mcap"));
        assert_eq!(fitness, recorded_fitness(&record));
        assert_eq!(
            finished["record"],
            path_str(&out.join(format!("run-{seed}.mcap.partial")))
        );
        evaluations += fitness.len();
        let top = fitness.iter().copied().fold(f64::MIN, f64::max);
        if top > best.0 {
            best = (top, seed);
        }
    }
    // The study's last progress line adds the runs' events up.
    let stderr = String::from_utf8_lossy(&output.stderr);
    let last = stderr
        .lines()
        .rfind(|l| l.starts_with("runs done"))
        .unwrap_or_else(|| panic!("no progress line: {stderr}"));
    assert!(
        last.starts_with("runs done 2/2 (0 running, 100 % of the study's generations)"),
        "{last}"
    );
    assert!(
        last.contains(&format!(
            "evaluations {evaluations}, best so far {:.4} (run-{})",
            best.0, best.1
        )),
        "{last}"
    );
}
