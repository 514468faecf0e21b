//! `evolve --resume` from a checkpoint gives what the uninterrupted run gives.

use nonaped_capture::{Robot, RobotParams, SimRobot};
use nonaped_evolve::run::{run_message, run_metadata};
use nonaped_evolve::{RunSettings, RunState, evolve_from};
use nonaped_schemas::recording::ReadOptions;
use nonaped_schemas::{Recorder, Recording, Topic};

use crate::support::{messages, record_run, small_settings};

#[test]
fn a_run_resumed_from_a_cut_record_continues_bit_for_bit() {
    let dir = tempfile::tempdir().expect("temp dir");
    let full_path = dir.path().join("full.mcap");
    let settings = RunSettings {
        generations: 4,
        ..small_settings(21, 2)
    };
    record_run(&full_path, &settings);
    let full = messages(&full_path);
    let bytes = std::fs::read(&full_path).expect("read");

    // Kill the writer somewhere in the third generation: keep a prefix.
    let cut_path = dir.path().join("cut.mcap");
    std::fs::write(&cut_path, &bytes[..bytes.len() * 3 / 5]).expect("write prefix");
    let cut = Recording::read(&cut_path, ReadOptions::default()).expect("reads");
    let checkpoint = cut.checkpoints.last().expect("a checkpoint before the cut");
    assert!(checkpoint.next_generation >= 1 && checkpoint.next_generation < 4);

    // Resume as `evolve --resume` does: settings and parameters from the record.
    let resumed_settings = RunSettings::from_run(&cut.run, 1).expect("settings");
    assert_eq!(resumed_settings.seed, settings.seed);
    assert_eq!(resumed_settings.ga, settings.ga);
    let params = RobotParams::from_toml_str(&cut.run.robot_parameters_toml).expect("params");
    assert_eq!(params, RobotParams::default());
    let mut robot = SimRobot::new(params.clone()).expect("robot");
    let state = RunState::from_checkpoint(checkpoint).expect("state");
    let rest_path = dir.path().join("rest.mcap");
    let run = run_message(
        &resumed_settings,
        robot.kind(),
        "resume",
        params.to_toml_string(),
    );
    let mut recorder =
        Recorder::create(&rest_path, false, &run_metadata(&run, "test")).expect("create");
    recorder.write(Topic::Run, 0, &run).expect("run");
    evolve_from(
        state,
        &resumed_settings,
        &mut robot,
        &mut recorder,
        &mut |_| {},
    )
    .expect("resumes");
    recorder.finish().expect("finish");

    // The uninterrupted run's messages after that checkpoint...
    let checkpoint_index = full
        .iter()
        .rposition(|m| {
            m.contract_topic() == Some(Topic::Checkpoint) && m.log_time_ns == checkpoint.clock_ns
        })
        .expect("the checkpoint is in the full record");
    let expected: Vec<(String, u64, Vec<u8>)> = full[checkpoint_index + 1..]
        .iter()
        .map(|m| (m.topic.to_string(), m.log_time_ns, m.data.to_vec()))
        .collect();
    // ...are the resumed record's, after its /run, /robot and /robot_description.
    let rest = messages(&rest_path);
    assert_eq!(rest[0].contract_topic(), Some(Topic::Run));
    assert_eq!(rest[1].contract_topic(), Some(Topic::Robot));
    assert_eq!(rest[2].contract_topic(), Some(Topic::RobotDescription));
    let got: Vec<(String, u64, Vec<u8>)> = rest[3..]
        .iter()
        .map(|m| (m.topic.to_string(), m.log_time_ns, m.data.to_vec()))
        .collect();
    assert!(!expected.is_empty());
    assert_eq!(got.len(), expected.len());
    assert!(
        got == expected,
        "the resumed run differs from the uninterrupted one"
    );
}
