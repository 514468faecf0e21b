//! How far a trial's marker is from where it started, step by step, and
//! how far that moves between two starts of the same gait (the gaits'
//! chaos) and under one parameter's change (what a calibration's track
//! can tell): the mean over 16 random gaits of the nominal robot, without
//! walls. docs/design.md, "The reality gap", finding 20.
//!
//!     cargo run --release -p nonaped-evolve --example track_chaos -- \
//!         [KEY] [FACTOR]
//!
//! KEY a numeric robot parameter (actuator.push_force_n), FACTOR what it
//! is multiplied by (1.05).

use nonaped_capture::sim::{SimRobot, Start};
use nonaped_schemas::contract::ValveSchedule;
use nonaped_schemas::params::RobotParams;
use rand::SeedableRng;

/// The steps the table shows (of 210: the gait's 200 and the start's 10).
const STEPS: [usize; 8] = [20, 40, 60, 80, 100, 120, 160, 209];

/// The marker's distance from its start at the end of each step, metres.
fn distances(robot: &SimRobot, schedule: &ValveSchedule, yaw_rad: f64) -> anyhow::Result<Vec<f64>> {
    let path = robot.marker_path(schedule, Start::turned(yaw_rad), 210)?;
    let start = path[0].truncate();
    Ok(path
        .iter()
        .map(|p| (p.truncate() - start).length())
        .collect())
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let key = args
        .next()
        .unwrap_or_else(|| "actuator.push_force_n".to_owned());
    let factor: f64 = args.next().map_or(Ok(1.05), |s| s.parse())?;
    let nominal = RobotParams::default();
    let value = nominal
        .value_of(&key)
        .ok_or_else(|| anyhow::anyhow!("{key} is not a numeric robot parameter"))?;
    let changed = SimRobot::new(nominal.with_value(&key, value * factor)?)?;
    let robot = SimRobot::new(nominal)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let gaits = 16;
    let mut rows = [[0.0; 3]; STEPS.len()];
    for _ in 0..gaits {
        let schedule = nonaped_evolve::ga::random_genome(&mut rng).expand();
        let (one, other) = (
            distances(&robot, &schedule, 0.0)?,
            distances(&robot, &schedule, 2.0)?,
        );
        let moved = distances(&changed, &schedule, 0.0)?;
        for (row, &step) in rows.iter_mut().zip(&STEPS) {
            row[0] += one[step] / gaits as f64;
            row[1] += (one[step] - other[step]).abs() / gaits as f64;
            row[2] += (one[step] - moved[step]).abs() / gaits as f64;
        }
    }
    println!("{key} × {factor}: means over {gaits} random gaits, centimetres");
    println!("step  from the start  two starts apart  changed apart");
    for (row, step) in rows.iter().zip(STEPS) {
        println!(
            "{step:>4}  {:>14.2}  {:>16.2}  {:>13.2}",
            row[0] * 100.0,
            row[1] * 100.0,
            row[2] * 100.0
        );
    }
    Ok(())
}
