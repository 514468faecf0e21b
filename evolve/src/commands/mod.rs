//! One file per subcommand.

pub mod best;
pub mod replay;
pub mod run;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use nonaped_capture::{RobotParams, SimRobot};
use nonaped_schemas::Recorder;

use crate::cli::RobotArgs;

/// The simulated robot with the parameters of `--config`, if given.
pub fn sim_robot(args: &RobotArgs) -> anyhow::Result<(SimRobot, RobotParams)> {
    let params = match &args.config {
        Some(path) => RobotParams::from_toml_file(path)?,
        None => RobotParams::default(),
    };
    let robot = SimRobot::new(params.clone())?;
    Ok((robot, params))
}

/// Creates the record, refusing an existing file unless `force`.
pub fn create_record(
    path: &Path,
    force: bool,
    metadata: &BTreeMap<String, String>,
) -> anyhow::Result<Recorder<BufWriter<File>>> {
    Ok(Recorder::create(path, force, metadata)?)
}

/// The command line as typed, for the record's metadata.
pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// Bytes in a human unit.
pub fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["B", "KiB", "MiB", "GiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}
