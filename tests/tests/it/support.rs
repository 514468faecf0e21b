//! Small runs written to temporary files through the library, as `evolve` does.

use std::path::Path;

use nonaped_capture::{Robot, RobotParams, SimRobot};
use nonaped_evolve::run::{run_message, run_metadata};
use nonaped_evolve::{GaConfig, RunSettings, RunSummary, evolve};
use nonaped_schemas::{RawMessage, RecordReader, Recorder, Topic};

/// A run small enough for a test: 8 genomes, 3 generations.
pub fn small_settings(seed: u64, threads: usize) -> RunSettings {
    RunSettings {
        seed,
        generations: 3,
        ga: GaConfig {
            population_size: 8,
            pairs_per_generation: 6,
            shielded: 2,
            ..GaConfig::default()
        },
        threads,
    }
}

/// Runs `settings` on the default simulated robot, recording to `path`.
pub fn record_run(path: &Path, settings: &RunSettings) -> RunSummary {
    let params = RobotParams::default();
    let mut robot = SimRobot::new(params.clone()).expect("default parameters are valid");
    let run = run_message(settings, robot.kind(), "evolve", params.to_toml_string());
    let mut recorder =
        Recorder::create(path, false, &run_metadata(&run, "test")).expect("record created");
    recorder.write(Topic::Run, 0, &run).expect("run written");
    let summary = evolve(settings, &mut robot, &mut recorder, &mut |_| {}).expect("run completes");
    recorder.finish().expect("record finished");
    summary
}

/// Every message of a record, in file order.
pub fn messages(path: &Path) -> Vec<RawMessage> {
    RecordReader::open(path)
        .expect("record opens")
        .collect::<Result<Vec<_>, _>>()
        .expect("record reads")
}
