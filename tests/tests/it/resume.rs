//! `evolve --resume` turns a record cut off anywhere into the record the
//! uninterrupted run writes, in place, running only the evaluations that
//! are not on it; it refuses a record this build would not reproduce.
//!
//! A kill leaves on disk what the writer had flushed, at most part of the
//! chunk it was writing: a prefix of the finished file up to anywhere in
//! that chunk. These tests cut finished records so, at every kind of place
//! (inside an evaluation's chunk, at its end, inside the chunk of a
//! generation's checkpoint), and compare message by message; the kills of
//! real processes are in `recovery.rs`.

use std::collections::BTreeMap;
use std::path::Path;

use nonaped_capture::sim::SimRobot;
use nonaped_evolve::resume::ResumeOptions;
use nonaped_evolve::run_loop::{Progress, RunError};
use nonaped_evolve::session::{
    RecordOptions, RunPlan, record_run as record_plan, resume_temp_path,
};
use nonaped_evolve::settings::{RecordSettings, RunSettings};
use nonaped_schemas::contract::Topic;
use nonaped_schemas::{Recorder, Recording, StreamOptions, proto};
use prost::Message;

use crate::support::{chunk_spans, message_list, messages, record_run, small_settings};

/// Resumes `path` in place as `evolve --resume` does; returns the plan's
/// reuse count and the evaluations it ran.
fn resume_in_place(path: &Path) -> (usize, usize) {
    let plan = RunPlan::resume(path, &ResumeOptions::default()).expect("resumable");
    let reused = plan.resumed.as_ref().expect("resumed").reused;
    let mut robot = SimRobot::new(plan.settings.robot.clone()).expect("robot");
    let mut ran = 0;
    record_plan(
        plan,
        &mut robot,
        &RecordOptions::new(path, 2, "test"),
        &mut |p| {
            if matches!(p, Progress::Evaluation { .. }) {
                ran += 1;
            }
        },
    )
    .expect("resumes");
    (reused, ran)
}

#[test]
fn a_record_cut_anywhere_resumes_in_place_to_the_uninterrupted_run() {
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    let settings = RunSettings {
        generations: 4,
        ..small_settings(21)
    };
    record_run(&full_path, &settings, 2);
    let full = message_list(&full_path);
    let total = Recording::read(&full_path, StreamOptions::SUMMARY)
        .expect("reads")
        .evaluations
        .len();
    let bytes = std::fs::read(&full_path).expect("read");
    let chunks = chunk_spans(&bytes);

    // Inside every chunk holding a checkpoint (a kill while it was written),
    // and inside and at the end of every third evaluation's chunk. (The
    // first chunks, holding the schemas and /run, are on disk before the
    // first trial starts.)
    let mut cuts = Vec::new();
    for (i, chunk) in chunks.iter().enumerate() {
        let (start, len) = (chunk.start, chunk.end - chunk.start);
        if chunk.holds("/checkpoint") {
            cuts.push(("in a checkpoint's chunk", start + len / 2));
        } else if i % 3 == 1 && chunk.holds("/evaluation") {
            cuts.push(("inside an evaluation's chunk", start + len * 2 / 3));
            cuts.push(("at a chunk's end", start + len));
        }
    }
    assert!(cuts.len() >= 12, "{} cuts", cuts.len());
    assert!(
        cuts.iter()
            .filter(|(w, _)| w.contains("checkpoint"))
            .count()
            >= 3
    );
    for (what, cut) in cuts {
        let path = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&path, &bytes[..cut as usize]).expect("write prefix");
        let on_record = Recording::read(&path, StreamOptions::SUMMARY)
            .expect("a cut record reads")
            .evaluations
            .len();
        let (reused, ran) = resume_in_place(&path);
        // Nothing on the record is run again.
        assert_eq!(
            ran,
            total - on_record,
            "cut {what} at byte {cut}: ran {ran}"
        );
        assert!(reused <= on_record);
        let resumed = message_list(&path);
        assert_eq!(resumed.len(), full.len(), "cut {what} at byte {cut}");
        assert!(
            resumed == full,
            "cut {what} at byte {cut}: the resumed record differs from the uninterrupted one"
        );
        assert!(
            !resume_temp_path(&path).exists(),
            "the temporary file is left"
        );
        let resumed = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
        assert!(resumed.completion.is_finished());
        assert_eq!(
            resumed.metadata.get("resumes").map(String::as_str),
            Some("1")
        );
    }
}

#[test]
fn a_record_cut_after_k_evaluations_of_a_generation_runs_only_the_rest_of_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    let settings = small_settings(22);
    record_run(&full_path, &settings, 2);
    let full = Recording::read(&full_path, StreamOptions::SUMMARY).expect("reads");
    let bytes = std::fs::read(&full_path).expect("read");
    // Generation 2's evaluations, each ending its own chunk.
    let second: Vec<u64> = full
        .evaluations
        .iter()
        .filter(|e| e.evaluation.generation == 1)
        .map(|e| e.evaluation.id)
        .collect();
    assert!(second.len() >= 4, "{second:?}");
    let evaluation_chunks: Vec<u64> = chunk_spans(&bytes)
        .iter()
        .filter(|c| c.holds("/evaluation"))
        .map(|c| c.end)
        .collect();
    assert_eq!(evaluation_chunks.len(), full.evaluations.len());
    for k in [1, 3] {
        // Right after the k-th evaluation of generation 2.
        let index = (second[0] - 1) as usize + k - 1;
        let cut = evaluation_chunks[index] as usize;
        let path = dir.path().join(format!("cut-{k}.mcap"));
        std::fs::write(&path, &bytes[..cut]).expect("write prefix");
        let mut ran_in_second = Vec::new();
        let plan = RunPlan::resume(&path, &ResumeOptions::default()).expect("resumable");
        assert_eq!(plan.resumed.as_ref().expect("resumed").reused, k);
        assert_eq!(plan.state.next_generation(), 1);
        let mut robot = SimRobot::new(plan.settings.robot.clone()).expect("robot");
        let options = RecordOptions::new(&path, 1, "test");
        record_plan(plan, &mut robot, &options, &mut |p| {
            if let Progress::Evaluation {
                generation: 1,
                done,
                of,
                ..
            } = p
            {
                ran_in_second.push((*done, *of));
            }
        })
        .expect("resumes");
        // Exactly the missing ones, numbered after those reused.
        let of = second.len();
        let expected: Vec<(usize, usize)> = (k + 1..=of).map(|done| (done, of)).collect();
        assert_eq!(ran_in_second, expected, "cut after {k}");
        assert!(
            message_list(&path) == message_list(&full_path),
            "cut after {k}"
        );
    }
}

#[test]
fn resuming_into_another_record_writes_the_whole_run_there_and_leaves_the_original() {
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    record_run(&full_path, &small_settings(23), 2);
    let bytes = std::fs::read(&full_path).expect("read");
    let cut_path = dir.path().join("cut.mcap");
    std::fs::write(&cut_path, &bytes[..bytes.len() / 2]).expect("write prefix");
    let other = dir.path().join("whole.mcap");
    let plan = RunPlan::resume(&cut_path, &ResumeOptions::default()).expect("resumable");
    let mut robot = SimRobot::new(plan.settings.robot.clone()).expect("robot");
    record_plan(
        plan,
        &mut robot,
        &RecordOptions::new(&other, 2, "test"),
        &mut |_| {},
    )
    .expect("resumes");
    assert!(message_list(&other) == message_list(&full_path));
    assert_eq!(
        std::fs::read(&cut_path).expect("read"),
        &bytes[..bytes.len() / 2]
    );
}

#[test]
fn a_record_of_exact_poses_resumes_with_exact_poses() {
    // As a record from before the pose grid (0.3.0) does: its /run has no
    // pose_grid_bits, which reads as 0.
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    let settings = RunSettings {
        record: RecordSettings { pose_grid_bits: 0 },
        ..small_settings(24)
    };
    record_run(&full_path, &settings, 2);
    let bytes = std::fs::read(&full_path).expect("read");
    let path = dir.path().join("cut.mcap");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("write prefix");
    let plan = RunPlan::resume(&path, &ResumeOptions::default()).expect("resumable");
    assert_eq!(plan.settings.record.pose_grid_bits, 0);
    resume_in_place(&path);
    assert!(message_list(&path) == message_list(&full_path));
    // The poses after the cut are the simulation's f32 values, off any
    // grid: the last transform's.
    let last = messages(&path)
        .into_iter()
        .rev()
        .find(|m| m.topic() == Topic::Tf.name())
        .expect("a /tf");
    let transforms =
        nonaped_schemas::foxglove_messages::FrameTransforms::decode(last.data).expect("decodes");
    let off_grid = transforms
        .transforms
        .iter()
        .filter_map(|t| t.translation.as_ref())
        .any(|v| (v.x * 65536.0).fract() != 0.0);
    assert!(off_grid);
}

#[test]
fn a_finished_run_is_extended_to_more_generations_as_the_longer_run_evolves() {
    let dir = tempfile::tempdir().expect("temp dir");
    let short = dir.path().join("short.mcap");
    let long = dir.path().join("long.mcap");
    let settings = small_settings(24);
    record_run(&short, &settings, 2);
    record_run(
        &long,
        &RunSettings {
            generations: 5,
            ..settings.clone()
        },
        2,
    );
    let refused = RunPlan::resume(&short, &ResumeOptions::default()).expect_err("finished");
    assert!(
        refused
            .to_string()
            .contains("already ran all 3 generations"),
        "{refused}"
    );
    let options = ResumeOptions {
        generations: Some(5),
        ..ResumeOptions::default()
    };
    let plan = RunPlan::resume(&short, &options).expect("extendable");
    let mut robot = SimRobot::new(plan.settings.robot.clone()).expect("robot");
    record_plan(
        plan,
        &mut robot,
        &RecordOptions::new(&short, 2, "test"),
        &mut |_| {},
    )
    .expect("extends");
    // The trials and generations are the longer run's; the /run and the
    // third checkpoint say what the shorter run was asked for.
    let of = |path: &Path| -> Vec<(String, u64, Vec<u8>)> {
        message_list(path)
            .into_iter()
            .filter(|(topic, _, _)| !matches!(topic.as_str(), "/run" | "/checkpoint"))
            .collect()
    };
    assert!(
        of(&short) == of(&long),
        "the extended run differs from the longer one"
    );
    let extended = Recording::read(&short, StreamOptions::SUMMARY).expect("reads");
    assert_eq!(extended.generations.len(), 5);
    // Resumed again without --generations, its checkpoints say it is done.
    let refused = RunPlan::resume(&short, &ResumeOptions::default()).expect_err("finished");
    assert!(
        refused
            .to_string()
            .contains("already ran all 5 generations"),
        "{refused}"
    );
}

/// A copy of the record at `from` with its `/run` and `/robot` changed.
fn rewritten(
    from: &Path,
    to: &Path,
    run: impl Fn(&mut proto::Run),
    robot: impl Fn(&mut proto::RobotDescription),
) {
    let mut recorder = Recorder::create(to, true, &BTreeMap::new()).expect("create");
    for message in messages(from) {
        match message.contract_topic() {
            Some(Topic::Run) => {
                let mut changed = proto::Run::decode(message.data.clone()).expect("decodes");
                run(&mut changed);
                recorder
                    .write(Topic::Run, message.log_time_ns, &changed)
                    .expect("write");
            }
            Some(Topic::Robot) => {
                let mut changed =
                    proto::RobotDescription::decode(message.data.clone()).expect("decodes");
                robot(&mut changed);
                recorder
                    .write(Topic::Robot, message.log_time_ns, &changed)
                    .expect("write");
            }
            _ => recorder.copy(&message).expect("copy"),
        }
    }
    recorder.finish().expect("finish");
}

/// A change to a record: its name, the difference it must be refused for,
/// and what it does to `/run` and `/robot`.
type Change = (
    &'static str,
    &'static str,
    Box<dyn Fn(&mut proto::Run)>,
    Box<dyn Fn(&mut proto::RobotDescription)>,
);

#[test]
fn a_record_this_build_would_not_reproduce_is_refused_naming_the_difference() {
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    record_run(&full_path, &small_settings(25), 2);
    let cases: [Change; 2] = [
        (
            "version",
            "software version: the record's is 0.0.1",
            Box::new(|run| run.software_version = "0.0.1".to_owned()),
            Box::new(|_| {}),
        ),
        (
            "robot",
            "robot as built: 1 of its 27 bodies differ from the record's /robot",
            Box::new(|_| {}),
            Box::new(|robot| robot.bodies[3].mass_kg *= 1.5),
        ),
    ];
    for (name, expected, run, robot) in cases {
        let path = dir.path().join(format!("{name}.mcap"));
        rewritten(&full_path, &path, run, robot);
        let before = std::fs::read(&path).expect("read");
        let plan = RunPlan::resume(
            &path,
            &ResumeOptions {
                generations: Some(4),
                ..ResumeOptions::default()
            },
        )
        .expect("readable");
        let mut sim = SimRobot::new(plan.settings.robot.clone()).expect("robot");
        let err = record_plan(
            plan,
            &mut sim,
            &RecordOptions::new(&path, 2, "test"),
            &mut |_| {},
        )
        .expect_err("refused");
        assert!(matches!(err, RunError::Resume(_)), "{err:?}");
        let text = err.to_string();
        assert!(text.contains(expected), "{name}: {text}");
        assert!(text.contains("--allow-different"), "{text}");
        assert_eq!(
            std::fs::read(&path).expect("read"),
            before,
            "{name}: the record changed"
        );

        let plan = RunPlan::resume(
            &path,
            &ResumeOptions {
                generations: Some(4),
                allow_different: true,
            },
        )
        .expect("readable");
        record_plan(
            plan,
            &mut sim,
            &RecordOptions::new(&path, 2, "test"),
            &mut |_| {},
        )
        .expect("allowed");
        let resumed = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
        let noted = resumed
            .metadata
            .get("resume_1_differences")
            .expect("the differences are noted");
        assert!(noted.contains(expected), "{name}: {noted}");
        assert_eq!(resumed.generations.len(), 4);
    }
}
