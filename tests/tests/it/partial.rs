//! A trial is on the record as soon as it and every earlier slot of its
//! generation are done: a kill loses at most the trials in flight, never
//! the finished trials of an unfinished generation.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use nonaped_capture::robot::{Robot, RobotError};
use nonaped_capture::sim::SimRobot;
use nonaped_evolve::session::{RecordOptions, RunPlan, record_run};
use nonaped_schemas::contract::{Trial, ValveSchedule};
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::{Completion, Recording, StreamOptions, proto};

use crate::support::{record_run as record_small_run, small_settings};

/// The simulated robot, which before each trial reads the record being
/// written, as a second process would after a kill at that moment.
struct Watching {
    robot: SimRobot,
    record: PathBuf,
    /// Per trial: the evaluations the record held when it started.
    seen: Arc<Mutex<Vec<Vec<u64>>>>,
}

fn evaluations_on_disk(path: &Path) -> Vec<u64> {
    let recording = Recording::read(path, StreamOptions::SUMMARY).expect("readable while written");
    recording
        .evaluations
        .iter()
        .map(|e| e.evaluation.id)
        .collect()
}

impl Robot for Watching {
    fn kind(&self) -> proto::RobotKind {
        self.robot.kind()
    }
    fn fitness_kind(&self) -> proto::FitnessKind {
        self.robot.fitness_kind()
    }
    fn description(&self) -> proto::RobotDescription {
        self.robot.description()
    }
    fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
        let seen = evaluations_on_disk(&self.record);
        self.seen.lock().expect("lock").push(seen);
        self.robot.run_trial(schedule)
    }
    /// One robot, trials one after another, as on hardware.
    fn try_clone(&self) -> Option<Box<dyn Robot>> {
        None
    }
}

#[test]
fn every_finished_trial_is_on_disk_before_the_next_one_starts() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    let settings = small_settings(31);
    let seen = Arc::new(Mutex::new(Vec::new()));
    let mut robot = Watching {
        robot: SimRobot::new(RobotParams::default()).expect("robot"),
        record: path.clone(),
        seen: seen.clone(),
    };
    let options = RecordOptions::new(&path, 2, "test");
    let recorded =
        record_run(RunPlan::new(settings), &mut robot, &options, &mut |_| {}).expect("runs");
    let seen = seen.lock().expect("lock").clone();
    assert_eq!(seen.len() as u64, recorded.summary.evaluations);
    // Trial n (from 0) starts with evaluations 1..=n on disk, those of its
    // own generation included: 8 in the first generation, so trials 1..8
    // see part of an unfinished generation.
    for (n, ids) in seen.iter().enumerate() {
        let expected: Vec<u64> = (1..=n as u64).collect();
        assert_eq!(ids, &expected, "when trial {n} started");
    }
}

#[test]
fn a_record_cut_after_k_trials_of_a_generation_keeps_those_k() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    record_small_run(&path, &small_settings(32), 2);
    let bytes = std::fs::read(&path).expect("read");
    let full = Recording::read(&path, StreamOptions::STEPS).expect("reads");
    // Each evaluation ends with a flush, which closes its chunk: the chunk
    // index of the finished file (read by the mcap crate) says where each
    // evaluation's last chunk ends.
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("indexed");
    let generation = 1;
    let of_generation: Vec<&nonaped_schemas::EvaluationRecord> = full
        .evaluations
        .iter()
        .filter(|e| e.evaluation.generation == generation)
        .collect();
    assert!(of_generation.len() >= 3, "generation 1 evaluates several");
    let before = full.evaluations.len()
        - full
            .evaluations
            .iter()
            .filter(|e| e.evaluation.generation >= generation)
            .count();
    for k in 1..of_generation.len() {
        let last = of_generation[k - 1];
        // Its /evaluation is the last message of its chunk; the next chunk
        // starts at the same log time, with the next /genome.
        let end = summary
            .chunk_indexes
            .iter()
            .find(|c| c.message_end_time == last.log_time_ns)
            .map(|c| c.chunk_start_offset + c.chunk_length)
            .expect("the chunk its /evaluation ends") as usize;
        let cut = dir.path().join(format!("cut-{k}.mcap"));
        std::fs::write(&cut, &bytes[..end]).expect("write prefix");
        let recovered = Recording::read(&cut, StreamOptions::STEPS).expect("reads");
        assert!(matches!(recovered.completion, Completion::Truncated { .. }));
        assert_eq!(recovered.evaluations.len(), before + k, "cut after {k}");
        assert_eq!(&recovered.evaluations[..], &full.evaluations[..before + k]);
        // No /generation for the unfinished generation, and no step of the
        // next trial half-read.
        assert_eq!(recovered.generations.len(), generation as usize);
        assert_eq!(recovered.dropped_step_messages, 0);
    }
}
