//! `analyze urdf`: the robot as built, as a URDF.

use std::io::Write;

use nonaped_schemas::contract::urdf;
use nonaped_schemas::{RecordEvent, RecordStream, StreamOptions};

use super::{Outcome, output};
use crate::cli::UrdfArgs;

pub fn run(args: UrdfArgs) -> anyhow::Result<Outcome> {
    let mut stream = RecordStream::open(&args.file, StreamOptions::SUMMARY)?;
    // The first /robot is the robot as built; the rest is read only to
    // tell whether the record is whole.
    let robot = stream.by_ref().find_map(|event| match event {
        RecordEvent::Robot(robot) => Some(robot),
        _ => None,
    });
    let Some(robot) = robot else {
        let end = stream.into_end();
        anyhow::bail!(
            "{} has no /robot description ({})",
            args.file.display(),
            end.completion
        );
    };
    let mut out = output(&args.output)?;
    out.write_all(urdf::urdf(&robot).as_bytes())?;
    out.flush()?;
    let evaluations = stream
        .by_ref()
        .filter(|e| matches!(e, RecordEvent::Evaluation(_)))
        .count();
    let end = stream.into_end();
    Ok(Outcome::of(
        &args.file,
        &end.completion,
        "read",
        evaluations,
    ))
}
