//! What an evaluation puts on the record: the genome, 210 valve commands,
//! 210 sensor samples and transforms, then the evaluation with its fitness
//! (DESIGN.md, "The record"). `log_time` is simulated time laid end to end.

use std::io::{Seek, Write};

use nonaped_capture::{Trial, ValveSchedule, model};
use nonaped_schemas::foxglove_messages as fox;
use nonaped_schemas::{
    CONTROL_STEP_NS, INIT_STEPS, RecordError, Recorder, TRIAL_STEPS, Topic, proto, urdf,
};

/// The outcome of one trial, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationOutcome {
    pub message: proto::Evaluation,
}

/// Simulated fitness (section 2): forward displacement of the centre of mass
/// over the gait, from the end of step 9 to the end of step 209.
pub fn com_displacement(trial: &Trial) -> Option<[f64; 3]> {
    let start = trial.samples.get(INIT_STEPS as usize - 1)?;
    let end = trial.samples.get(TRIAL_STEPS as usize - 1)?;
    Some(std::array::from_fn(|i| {
        end.center_of_mass_m[i] - start.center_of_mass_m[i]
    }))
}

fn marker_displacement(trial: &Trial) -> Option<[f64; 3]> {
    let start = trial.samples.get(INIT_STEPS as usize - 1)?;
    let end = trial.samples.get(TRIAL_STEPS as usize - 1)?;
    Some(std::array::from_fn(|i| end.marker_m[i] - start.marker_m[i]))
}

fn vector(v: [f64; 3]) -> proto::Vector3 {
    proto::Vector3::new(v[0], v[1], v[2])
}

fn timestamp(time_ns: u64) -> fox::Timestamp {
    fox::Timestamp::new(
        (time_ns / 1_000_000_000) as u32,
        (time_ns % 1_000_000_000) as u32,
    )
}

/// Writes the robot as built: `/robot` and its URDF on `/robot_description`.
pub fn write_robot<W: Write + Seek>(
    recorder: &mut Recorder<W>,
    log_time_ns: u64,
    robot: &proto::RobotDescription,
) -> Result<(), RecordError> {
    recorder.write(Topic::Robot, log_time_ns, robot)?;
    recorder.write_encoded(
        Topic::RobotDescription,
        log_time_ns,
        &urdf::ros2_string_cdr(&urdf::urdf(robot)),
    )
}

/// `/robot/points`: the nine feet (green touching, grey lifted), the marker
/// (red) and the centre of mass (yellow), in `world`, for raw playback.
fn points(
    robot: &proto::RobotDescription,
    sample: &nonaped_capture::StepSample,
    time_ns: u64,
) -> fox::PointCloud {
    use fox::packed_element_field::NumericType;
    let mut data = Vec::with_capacity(16 * 11);
    let mut push = |p: [f64; 3], rgba: [u8; 4]| {
        for c in p {
            data.extend_from_slice(&(c as f32).to_le_bytes());
        }
        data.extend_from_slice(&rgba);
    };
    for (foot, touching) in robot.feet.iter().zip(sample.foot_contact) {
        let Some(pose) = sample.body_poses.get(foot.body_index as usize) else {
            continue;
        };
        let local = foot
            .position_m
            .as_ref()
            .map_or([0.0; 3], |p| [p.x, p.y, p.z]);
        let turned = nonaped_schemas::rotate(pose.rotation, local);
        let world = std::array::from_fn(|i| pose.position_m[i] + turned[i]);
        push(
            world,
            if touching {
                [40, 200, 60, 255]
            } else {
                [150, 150, 150, 255]
            },
        );
    }
    push(sample.marker_m, [230, 30, 30, 255]);
    push(sample.center_of_mass_m, [250, 210, 20, 255]);
    let field = |name: &str, offset: u32, kind: NumericType| fox::PackedElementField {
        name: name.to_owned(),
        offset,
        r#type: kind as i32,
    };
    fox::PointCloud {
        timestamp: Some(timestamp(time_ns)),
        frame_id: "world".to_owned(),
        pose: Some(fox::Pose {
            position: Some(fox::Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            // A zero quaternion blanks Rerun's 3D view: always a unit one.
            orientation: Some(fox::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        point_stride: 16,
        fields: vec![
            field("x", 0, NumericType::Float32),
            field("y", 4, NumericType::Float32),
            field("z", 8, NumericType::Float32),
            field("red", 12, NumericType::Uint8),
            field("green", 13, NumericType::Uint8),
            field("blue", 14, NumericType::Uint8),
            field("alpha", 15, NumericType::Uint8),
        ],
        data: data.into(),
    }
}

/// Duration of one evaluation on the record's clock.
pub const EVALUATION_NS: u64 = TRIAL_STEPS as u64 * CONTROL_STEP_NS;

/// Writes one evaluation starting at `start_ns` and flushes, so that it
/// survives a kill. `result` is the trial or why it failed.
#[allow(clippy::too_many_arguments)]
pub fn write_evaluation<W: Write + Seek>(
    recorder: &mut Recorder<W>,
    robot: &proto::RobotDescription,
    start_ns: u64,
    genome: &proto::Genome,
    evaluation_id: u64,
    generation: u32,
    slot: u32,
    schedule: &ValveSchedule,
    result: &Result<Trial, nonaped_capture::RobotError>,
) -> Result<proto::Evaluation, RecordError> {
    recorder.write(Topic::Genome, start_ns, genome)?;
    let samples = result.as_ref().map(|t| t.samples.as_slice()).unwrap_or(&[]);
    for (step, &valves) in schedule.steps().iter().enumerate() {
        let step = step as u32;
        let command_ns = u64::from(step) * CONTROL_STEP_NS;
        recorder.write(
            Topic::Valves,
            start_ns + command_ns,
            &proto::ValveCommand {
                evaluation_id,
                step,
                valves,
                time_ns: command_ns,
            },
        )?;
        let Some(sample) = samples.get(step as usize) else {
            continue;
        };
        let sample_ns = start_ns + sample.time_ns;
        recorder.write(
            Topic::Sensors,
            sample_ns,
            &proto::SensorSample {
                evaluation_id,
                step,
                foot_contact: sample.foot_contact.to_vec(),
                actuator_extension_m: sample.actuator_extension_m.to_vec(),
                center_of_mass_m: Some(vector(sample.center_of_mass_m)),
                marker_m: Some(vector(sample.marker_m)),
                time_ns: sample.time_ns,
            },
        )?;
        if !sample.body_poses.is_empty() {
            let transforms = sample
                .body_poses
                .iter()
                .enumerate()
                .map(|(body, pose)| fox::FrameTransform {
                    timestamp: Some(timestamp(sample_ns)),
                    parent_frame_id: "world".to_owned(),
                    child_frame_id: model::body_name(body),
                    translation: Some(fox::Vector3 {
                        x: pose.position_m[0],
                        y: pose.position_m[1],
                        z: pose.position_m[2],
                    }),
                    rotation: Some(fox::Quaternion {
                        x: pose.rotation[0],
                        y: pose.rotation[1],
                        z: pose.rotation[2],
                        w: pose.rotation[3],
                    }),
                })
                .collect();
            recorder.write(Topic::Tf, sample_ns, &fox::FrameTransforms { transforms })?;
            recorder.write(
                Topic::RobotPoints,
                sample_ns,
                &points(robot, sample, sample_ns),
            )?;
        }
    }
    let message = match result {
        Ok(trial) => match com_displacement(trial) {
            Some(displacement) => proto::Evaluation {
                id: evaluation_id,
                genome_id: genome.id,
                generation,
                fitness: displacement[0],
                displacement_m: Some(vector(displacement)),
                status: proto::EvaluationStatus::Ok as i32,
                fitness_kind: proto::FitnessKind::ComDisplacementM as i32,
                steps: trial.samples.len() as u32,
                error: String::new(),
                marker_displacement_m: marker_displacement(trial).map(vector),
                slot,
            },
            None => failed(
                evaluation_id,
                genome.id,
                generation,
                slot,
                samples.len(),
                "trial returned too few samples",
            ),
        },
        Err(err) => failed(
            evaluation_id,
            genome.id,
            generation,
            slot,
            samples.len(),
            &err.to_string(),
        ),
    };
    recorder.write(Topic::Evaluation, start_ns + EVALUATION_NS, &message)?;
    recorder.flush()?;
    Ok(message)
}

fn failed(
    id: u64,
    genome_id: u64,
    generation: u32,
    slot: u32,
    steps: usize,
    error: &str,
) -> proto::Evaluation {
    proto::Evaluation {
        id,
        genome_id,
        generation,
        fitness: 0.0,
        displacement_m: None,
        status: proto::EvaluationStatus::Failed as i32,
        fitness_kind: proto::FitnessKind::ComDisplacementM as i32,
        steps: steps as u32,
        error: error.to_owned(),
        marker_displacement_m: None,
        slot,
    }
}
