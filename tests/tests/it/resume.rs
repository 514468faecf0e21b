//! `evolve --resume` from a checkpoint gives what the uninterrupted run gives.

use nonaped_capture::params::RobotParams;
use nonaped_capture::sim::SimRobot;
use nonaped_evolve::session::{RecordOptions, RunPlan, record_run as record_plan};
use nonaped_evolve::settings::{Mode, RunSettings};
use nonaped_schemas::contract::Topic;
use nonaped_schemas::{Recording, StreamOptions};

use crate::support::{messages, record_run, small_settings};

#[test]
fn a_run_resumed_from_a_cut_record_continues_bit_for_bit() {
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    let settings = RunSettings {
        generations: 4,
        ..small_settings(21)
    };
    record_run(&full_path, &settings, 2);
    let full = messages(&full_path);
    let bytes = std::fs::read(&full_path).expect("read");

    // Kill the writer somewhere in the third generation: keep a prefix.
    let cut_path = dir.path().join("cut.mcap");
    std::fs::write(&cut_path, &bytes[..bytes.len() * 3 / 5]).expect("write prefix");
    let cut = Recording::read(&cut_path, StreamOptions::SUMMARY).expect("reads");
    let checkpoint = cut.checkpoints.last().expect("a checkpoint before the cut");
    assert!(checkpoint.next_generation >= 1 && checkpoint.next_generation < 4);

    // Resume as `evolve --resume` does: settings and parameters from the record.
    let plan = RunPlan::resume(&cut_path, None).expect("resumable");
    assert_eq!(plan.settings.seed, settings.seed);
    assert_eq!(plan.settings.ga, settings.ga);
    assert_eq!(plan.settings.robot, RobotParams::default());
    assert_eq!(plan.mode, Mode::Resume);
    assert_eq!(plan.state.next_generation(), checkpoint.next_generation);
    let mut robot = SimRobot::new(plan.settings.robot.clone()).expect("robot");
    let rest_path = dir.path().join("rest.mcap");
    let options = RecordOptions {
        path: rest_path.clone(),
        overwrite: false,
        threads: 1,
        command: "test".to_owned(),
        retries: nonaped_evolve::run::DEFAULT_RETRIES,
    };
    record_plan(plan, &mut robot, &options, &mut |_| {}).expect("resumes");

    // The uninterrupted run's messages after that checkpoint...
    let checkpoint_index = full
        .iter()
        .rposition(|m| {
            m.contract_topic() == Some(Topic::Checkpoint) && m.log_time_ns == checkpoint.clock_ns
        })
        .expect("the checkpoint is in the full record");
    let expected: Vec<(String, u64, Vec<u8>)> = full[checkpoint_index + 1..]
        .iter()
        .map(|m| (m.topic().to_owned(), m.log_time_ns, m.data.to_vec()))
        .collect();
    // ...are the resumed record's, after its /run, /robot and /robot_description.
    let rest = messages(&rest_path);
    assert_eq!(rest[0].contract_topic(), Some(Topic::Run));
    assert_eq!(rest[1].contract_topic(), Some(Topic::Robot));
    assert_eq!(rest[2].contract_topic(), Some(Topic::RobotDescription));
    let got: Vec<(String, u64, Vec<u8>)> = rest[3..]
        .iter()
        .map(|m| (m.topic().to_owned(), m.log_time_ns, m.data.to_vec()))
        .collect();
    assert!(!expected.is_empty());
    assert_eq!(got.len(), expected.len());
    assert!(
        got == expected,
        "the resumed run differs from the uninterrupted one"
    );
    let resumed = Recording::read(&rest_path, StreamOptions::SUMMARY).expect("reads");
    assert_eq!(resumed.run.mode, "resume");
    assert_eq!(
        resumed.metadata.get("resumed_from").map(String::as_str),
        cut_path.to_str()
    );
}
