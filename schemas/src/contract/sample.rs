//! Samples, poses and trials: what a robot reports of one trial, and their
//! messages (`/sensors`, `/tf`, `/evaluation`).

use bytes::Bytes;
use glam::{DQuat, DVec2, DVec3};

use super::dvec3;
use super::{
    ACTUATOR_COUNT, CONTROL_STEP_NS, FOOT_COUNT, INIT_STEPS, PoseGrid, TRIAL_STEPS, WORLD_FRAME,
};
use crate::foxglove_messages as fox;
use crate::proto;

/// Where a body is: a point `p` of the body's frame is at
/// `translation_m + rotation * p` in the world (world_from_body).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub translation_m: DVec3,
    /// A unit quaternion.
    pub rotation: DQuat,
}

impl Pose {
    /// Where a body is whose frame is the world's.
    pub const IDENTITY: Pose = Pose {
        translation_m: DVec3::ZERO,
        rotation: DQuat::IDENTITY,
    };

    /// Where the body-frame point `p` is in the world.
    ///
    /// The rotation is `p + w·t + v × t` with `t = 2 v × p` (v the
    /// quaternion's vector part), not glam's `rotation * p`: the two agree
    /// for exactly unit quaternions, but the simulation's are unit only to
    /// float32 precision, where they differ by up to 3e-8 m at a foot, and
    /// this is the form every record's `/robot/points` was drawn with.
    pub fn apply(&self, p: DVec3) -> DVec3 {
        let v = self.rotation.xyz();
        let t = v.cross(p) * 2.0;
        self.translation_m + (p + t * self.rotation.w + v.cross(t))
    }
}

/// The state at the end of one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSample {
    pub step: u32,
    /// Time since the start of the trial, at the end of this step.
    pub time_ns: u64,
    /// LF RF LC RC LB RB UF UC UB.
    pub foot_contact: [bool; FOOT_COUNT],
    /// Measured from fully contracted.
    pub actuator_extension_m: [f64; ACTUATOR_COUNT],
    pub center_of_mass_m: DVec3,
    pub marker_m: DVec3,
    /// A pose per body, in `/robot` order, where known: every body's from
    /// the simulation, the ones a reader was asked for from a record; empty
    /// where the robot cannot tell (hardware).
    pub body_poses: Vec<Option<Pose>>,
    /// Feet with a contact sensor, bit i for foot i; 0 means every foot
    /// (the simulation). Unsensed feet read false.
    pub sensed_feet: u16,
    /// The robot read no contacts this step (they all read false).
    pub contacts_missing: bool,
    /// The valve word the robot applied this step, where it reports it (hardware).
    pub applied_valves: Option<u32>,
    /// How the robot ran the step on its own clock (hardware).
    pub timing: Option<StepTiming>,
}

/// When a hardware robot applied a step's valve word.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepTiming {
    /// Wall clock, ns since the Unix epoch.
    pub applied_unix_ns: u64,
    /// Against the step's deadline on the robot's clock; negative when early.
    pub lateness_ns: i64,
    /// The robot skipped the step after a stall: its word was not applied.
    pub skipped: bool,
}

/// The six lower feet, the ones a hardware robot senses.
pub const LOWER_FEET: u16 = 0b11_1111;

/// A message that does not follow the record contract.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ContractError {
    #[error("a /sensors message of step {step} has {count} foot contacts, expected {FOOT_COUNT}")]
    FootContacts { step: u32, count: usize },
    #[error(
        "a /sensors message of step {step} has {count} actuator extensions, expected {ACTUATOR_COUNT}"
    )]
    Extensions { step: u32, count: usize },
}

/// Foot contacts as a word: bit i is foot i, in `/sensors` order.
pub fn contact_bits(foot_contact: &[bool]) -> u16 {
    foot_contact
        .iter()
        .enumerate()
        .fold(0u16, |bits, (i, &c)| bits | (u16::from(c) << i))
}

impl StepSample {
    /// A hardware robot's sample: contacts of the `sensed` feet, what it
    /// applied and when; what it cannot measure (extensions, centre of mass,
    /// marker, poses) is NaN or empty.
    pub fn sensed(
        step: u32,
        time_ns: u64,
        contacts: u16,
        sensed: u16,
        applied_valves: u32,
        timing: StepTiming,
    ) -> StepSample {
        StepSample {
            step,
            time_ns,
            foot_contact: std::array::from_fn(|i| (contacts & sensed) >> i & 1 == 1),
            actuator_extension_m: [f64::NAN; ACTUATOR_COUNT],
            center_of_mass_m: DVec3::NAN,
            marker_m: DVec3::NAN,
            body_poses: Vec::new(),
            sensed_feet: sensed,
            contacts_missing: false,
            applied_valves: Some(applied_valves),
            timing: Some(timing),
        }
    }

    /// The feet's contacts as a word (bit i = foot i).
    pub fn contact_bits(&self) -> u16 {
        contact_bits(&self.foot_contact)
    }

    /// The `/sensors` message of this sample in evaluation `evaluation_id`.
    pub fn to_message(&self, evaluation_id: u64) -> proto::SensorSample {
        let measured = |v: DVec3| v.is_finite().then(|| v.into());
        let extensions = if self.actuator_extension_m.iter().all(|e| e.is_nan()) {
            Vec::new()
        } else {
            self.actuator_extension_m.to_vec()
        };
        proto::SensorSample {
            evaluation_id,
            step: self.step,
            foot_contact: self.foot_contact.to_vec(),
            actuator_extension_m: extensions,
            center_of_mass_m: measured(self.center_of_mass_m),
            marker_m: measured(self.marker_m),
            time_ns: self.time_ns,
            sensed_feet: u32::from(self.sensed_feet),
            contacts_missing: self.contacts_missing,
            applied_unix_ns: self.timing.map_or(0, |t| t.applied_unix_ns),
            lateness_ns: self.timing.map_or(0, |t| t.lateness_ns),
            skipped: self.timing.is_some_and(|t| t.skipped),
        }
    }

    /// The sample of a `/sensors` message, without poses (they are on `/tf`)
    /// and without the applied valve word (it is on `/valves`). What the
    /// robot did not measure (no extensions, no centre of mass) reads NaN.
    pub fn from_message(message: &proto::SensorSample) -> Result<StepSample, ContractError> {
        let step = message.step;
        let unmeasured = [f64::NAN; ACTUATOR_COUNT];
        let foot_contact = message.foot_contact.as_slice().try_into().map_err(|_| {
            ContractError::FootContacts {
                step,
                count: message.foot_contact.len(),
            }
        })?;
        let actuator_extension_m = match message.actuator_extension_m.as_slice() {
            [] => unmeasured,
            extensions => extensions
                .try_into()
                .map_err(|_| ContractError::Extensions {
                    step,
                    count: extensions.len(),
                })?,
        };
        let measured = |v: Option<&proto::Vector3>| v.map_or(DVec3::NAN, |v| dvec3(Some(v)));
        let timing = (message.applied_unix_ns != 0 || message.skipped).then_some(StepTiming {
            applied_unix_ns: message.applied_unix_ns,
            lateness_ns: message.lateness_ns,
            skipped: message.skipped,
        });
        Ok(StepSample {
            step,
            time_ns: message.time_ns,
            foot_contact,
            actuator_extension_m,
            center_of_mass_m: measured(message.center_of_mass_m.as_ref()),
            marker_m: measured(message.marker_m.as_ref()),
            body_poses: Vec::new(),
            sensed_feet: message.sensed_feet as u16,
            contacts_missing: message.contacts_missing,
            applied_valves: None,
            timing,
        })
    }
}

/// A foxglove timestamp of a log time (or any time in ns).
pub fn timestamp(time_ns: u64) -> fox::Timestamp {
    fox::Timestamp::new(
        u32::try_from(time_ns / 1_000_000_000).unwrap_or(u32::MAX),
        (time_ns % 1_000_000_000) as u32,
    )
}

/// The `/tf` message of the known `poses` (one per body, named by
/// `frames`, the bodies' names in `/robot` order) on `grid`, stamped with
/// its log time.
pub fn transforms_message(
    frames: &[String],
    poses: &[Option<Pose>],
    grid: PoseGrid,
    log_time_ns: u64,
) -> fox::FrameTransforms {
    let stamp = timestamp(log_time_ns);
    fox::FrameTransforms {
        transforms: frames
            .iter()
            .zip(poses)
            .filter_map(|(frame, pose)| Some((frame, grid.pose((*pose)?))))
            .map(|(frame, pose)| fox::FrameTransform {
                timestamp: Some(stamp),
                parent_frame_id: WORLD_FRAME.to_owned(),
                child_frame_id: frame.clone(),
                translation: Some(fox::Vector3 {
                    x: pose.translation_m.x,
                    y: pose.translation_m.y,
                    z: pose.translation_m.z,
                }),
                rotation: Some(fox::Quaternion {
                    x: pose.rotation.x,
                    y: pose.rotation.y,
                    z: pose.rotation.z,
                    w: pose.rotation.w,
                }),
            })
            .collect(),
    }
}

/// `foxglove.FrameTransforms` with each transform left encoded: prost
/// slices them out of the record's buffer without decoding them, so that
/// only the transforms a reader wants are decoded.
#[derive(Clone, PartialEq, prost::Message)]
struct TransformList {
    #[prost(bytes = "bytes", repeated, tag = "1")]
    transforms: Vec<Bytes>,
}

/// `foxglove.FrameTransform` with only the fields a pose needs: prost skips
/// the timestamp and the parent frame, and the name stays a slice of the
/// record's buffer.
#[derive(Clone, PartialEq, prost::Message)]
struct TransformPose {
    #[prost(bytes = "bytes", tag = "3")]
    child_frame_id: Bytes,
    #[prost(message, optional, tag = "4")]
    translation: Option<proto::Vector3>,
    #[prost(message, optional, tag = "5")]
    rotation: Option<proto::Quaternion>,
}

impl TransformPose {
    fn pose(&self) -> Pose {
        let q = self.rotation.unwrap_or_default();
        Pose {
            translation_m: dvec3(self.translation.as_ref()),
            rotation: DQuat::from_xyzw(q.x, q.y, q.z, q.w),
        }
    }
}

/// The poses of the bodies `wanted` (indices into `frames`, the bodies'
/// names) out of an encoded `/tf` message: a pose per frame, `Some` for the
/// wanted ones; `None` when the message lacks one of them.
pub(crate) fn decode_poses(
    data: Bytes,
    frames: &[String],
    wanted: &[usize],
) -> Result<Option<Vec<Option<Pose>>>, prost::DecodeError> {
    let list: TransformList = prost::Message::decode(data)?;
    let decode = |t: &Bytes| -> Result<TransformPose, prost::DecodeError> {
        prost::Message::decode(t.clone())
    };
    let mut poses = vec![None; frames.len()];
    // Every transform decoded, for a writer that does not list the bodies
    // in /robot order.
    let mut all: Option<Vec<TransformPose>> = None;
    for &body in wanted {
        let Some(frame) = frames.get(body).map(String::as_bytes) else {
            return Ok(None);
        };
        let in_order = list.transforms.get(body).map(decode).transpose()?;
        let found = match in_order {
            Some(t) if t.child_frame_id == frame => Some(t),
            _ => {
                if all.is_none() {
                    all = Some(
                        list.transforms
                            .iter()
                            .map(decode)
                            .collect::<Result<_, _>>()?,
                    );
                }
                all.iter()
                    .flatten()
                    .find(|t| t.child_frame_id == frame)
                    .cloned()
            }
        };
        match found {
            Some(t) => poses[body] = Some(t.pose()),
            None => return Ok(None),
        }
    }
    Ok(Some(poses))
}

/// The fitness a robot reports of a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fitness {
    pub value: f64,
    pub kind: proto::FitnessKind,
    /// The centre of mass's displacement over the gait, where the robot knows it.
    pub displacement_m: Option<DVec3>,
    /// The marker's displacement over the gait, where the robot knows it.
    pub marker_displacement_m: Option<DVec3>,
    /// The marker's displacement from at rest before the trial to at rest
    /// after it, retracted (the overhead camera's measure), where known.
    pub settled_marker_displacement_m: Option<DVec3>,
}

impl Fitness {
    /// The simulated robot's fitness (section 2): the forward displacement
    /// of the centre of mass over the gait, from the end of step 9 to the end
    /// of step 209; `None` without both samples.
    pub fn center_of_mass_displacement(samples: &[StepSample]) -> Option<Fitness> {
        let start = samples.get(INIT_STEPS as usize - 1)?;
        let end = samples.get(TRIAL_STEPS as usize - 1)?;
        let displacement = end.center_of_mass_m - start.center_of_mass_m;
        Some(Fitness {
            value: displacement.x,
            kind: proto::FitnessKind::ComDisplacementM,
            displacement_m: Some(displacement),
            marker_displacement_m: Some(end.marker_m - start.marker_m),
            settled_marker_displacement_m: None,
        })
    }
}

/// One completed trial: a sample per control step and its fitness.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub samples: Vec<StepSample>,
    pub fitness: Fitness,
    /// A hardware trial's times and camera images; `None` in simulation.
    pub evidence: Option<Box<TrialEvidence>>,
}

/// What a hardware trial leaves besides its samples: when it ran (wall
/// clock) and the overhead camera's images with the marker found in them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrialEvidence {
    /// When the host began the trial (its first image), ns since the Unix epoch.
    pub begin_unix_ns: u64,
    /// The deadline of step 0 on the robot.
    pub start_unix_ns: u64,
    /// When the robot was retracted after it.
    pub end_unix_ns: u64,
    /// When the host was done with it (its last image).
    pub finish_unix_ns: u64,
    pub camera: Vec<CameraShot>,
    /// The marker followed during the trial (`--camera-track`), in time
    /// order: `CAMERA_PHASE_DURING` detections with their `trial_time_ns`
    /// and `image_unix_ns`, no image kept.
    pub track: Vec<proto::MarkerDetection>,
    /// Steps the robot skipped after a stall.
    pub skipped_steps: u32,
    /// The latest step's lateness on the robot's clock, ns.
    pub max_lateness_ns: i64,
}

/// One overhead camera image and the marker found in it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraShot {
    pub image: fox::CompressedImage,
    /// Its `evaluation_id` and `attempt` are filled in by the recorder.
    pub detection: proto::MarkerDetection,
}

/// A trial that did not complete.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialFailure {
    /// The kind of fitness the robot measures.
    pub kind: proto::FitnessKind,
    /// What went wrong.
    pub error: String,
    /// What a hardware robot ran and saw before it failed.
    pub evidence: Option<Box<TrialEvidence>>,
    /// Steps the robot ran.
    pub steps: u32,
}

impl TrialFailure {
    /// A failure with nothing but its reason.
    pub fn new(kind: proto::FitnessKind, error: impl Into<String>) -> TrialFailure {
        TrialFailure {
            kind,
            error: error.into(),
            evidence: None,
            steps: 0,
        }
    }
}

/// What a trial came to, as the record writes it.
pub type TrialResult = Result<Trial, TrialFailure>;

/// The `/evaluation` message of a trial of `genome` (whose generation and
/// slot it takes), with id `evaluation_id`.
pub fn evaluation_message(
    evaluation_id: u64,
    genome: &proto::Genome,
    result: &TrialResult,
) -> proto::Evaluation {
    let base = proto::Evaluation {
        id: evaluation_id,
        genome_id: genome.id,
        generation: genome.generation,
        slot: genome.slot,
        ..Default::default()
    };
    match result {
        Ok(trial) => proto::Evaluation {
            fitness: trial.fitness.value,
            displacement_m: trial.fitness.displacement_m.map(proto::Vector3::from),
            status: proto::EvaluationStatus::Ok as i32,
            fitness_kind: trial.fitness.kind as i32,
            steps: trial.samples.len() as u32,
            marker_displacement_m: trial
                .fitness
                .marker_displacement_m
                .map(proto::Vector3::from),
            settled_marker_displacement_m: trial
                .fitness
                .settled_marker_displacement_m
                .map(proto::Vector3::from),
            ..base
        },
        Err(failure) => proto::Evaluation {
            fitness: 0.0,
            status: proto::EvaluationStatus::Failed as i32,
            fitness_kind: failure.kind as i32,
            error: failure.error.clone(),
            ..base
        },
    }
}

/// An evaluation's marker displacement in the ground plane, metres: from
/// at rest before the trial to at rest after it where `at_rest` (the
/// camera's measure, `settled_marker_displacement_m`; a robot's record from
/// before that field has it in `marker_displacement_m`), else over the gait.
pub fn marker_displacement_xy(evaluation: &proto::Evaluation, at_rest: bool) -> Option<DVec2> {
    let v = if at_rest {
        evaluation
            .settled_marker_displacement_m
            .as_ref()
            .or(evaluation.marker_displacement_m.as_ref())
    } else {
        evaluation.marker_displacement_m.as_ref()
    }?;
    Some(DVec2::new(v.x, v.y))
}

/// The marker the camera followed during a trial (`--camera-track`), from
/// an evaluation's detections: (time after step 0's deadline in ns, cage
/// position in m) of each `CAMERA_PHASE_DURING` one that found it in the
/// attempt that gave the evaluation (the last: a failed attempt's track is
/// on the record under the same id, another trial's).
pub fn camera_track(markers: &[proto::MarkerDetection]) -> Vec<(u64, DVec2)> {
    scoring_attempt_found(markers)
        .filter(|m| m.phase() == proto::CameraPhase::During)
        .map(|m| (m.trial_time_ns, DVec2::new(m.x_m, m.y_m)))
        .collect()
}

/// Where the camera saw the marker in the image of `phase` (before or
/// after the trial) of the attempt that gave the evaluation, cage metres;
/// `None` where that image did not find it.
pub fn camera_image(
    markers: &[proto::MarkerDetection],
    phase: proto::CameraPhase,
) -> Option<DVec2> {
    scoring_attempt_found(markers)
        .find(|m| m.phase() == phase)
        .map(|m| DVec2::new(m.x_m, m.y_m))
}

/// Of an evaluation's detections, those that found the marker in the
/// attempt that gave the evaluation: the last, since a failed attempt's
/// images are on the record under the same id.
fn scoring_attempt_found(
    markers: &[proto::MarkerDetection],
) -> impl Iterator<Item = &proto::MarkerDetection> {
    let last = markers.iter().map(|m| m.attempt).max();
    markers
        .iter()
        .filter(move |m| Some(m.attempt) == last && m.found)
}

/// How near the marker came to the walls of `cage` in an evaluation, from
/// its detections: the least distance, metres (negative outside the
/// cage), over those that found it in the attempt that gave the
/// evaluation (the last: a failed attempt's images are on the record under
/// the same id), before, during and after the trial. `None` where none
/// found it.
pub fn nearest_wall_m(markers: &[proto::MarkerDetection], cage: &proto::Cage) -> Option<f64> {
    scoring_attempt_found(markers)
        .map(|m| cage.wall_distance_m(m.x_m, m.y_m))
        .reduce(f64::min)
}

impl proto::Cage {
    /// How far a point of the cage (metres from its centre, x along its
    /// length) is from the nearest wall; negative outside.
    pub fn wall_distance_m(&self, x_m: f64, y_m: f64) -> f64 {
        (self.length_m / 2.0 - x_m.abs()).min(self.width_m / 2.0 - y_m.abs())
    }
}

/// How far a tracked marker's path is from a simulated one, metres: the
/// root mean square, over the track's points, of the difference between
/// the two distances from where each started (a robot's heading is not
/// measured: the distance from the start is what both know alike).
/// `track` is the camera's, (time after step 0's deadline in ns, position),
/// its first point the start; `path` the simulation's marker at the end of
/// each step (step i ends at (i + 1) · 25 ms; before step 0 ends it is
/// taken where step 0 left it), linear between steps. `None` for an empty
/// track or path.
pub fn track_distance_error_m(track: &[(u64, DVec2)], path: &[DVec3]) -> Option<f64> {
    root_mean_square(&track_distance_errors_m(track, path)?)
}

/// The root mean square of `values`; `None` for none.
pub fn root_mean_square(values: &[f64]) -> Option<f64> {
    let squares: f64 = values.iter().map(|d| d * d).sum();
    (!values.is_empty()).then(|| (squares / values.len() as f64).sqrt())
}

/// The differences [`track_distance_error_m`] is the root mean square of,
/// one a point of `track` in its order: the camera's distance from the
/// track's first point less the simulation's from where its marker was
/// then, metres. `None` for an empty track or path.
pub fn track_distance_errors_m(track: &[(u64, DVec2)], path: &[DVec3]) -> Option<Vec<f64>> {
    let (&(t0, start), _) = (track.first()?, path.first()?);
    // The path is not empty (above): every time has a place.
    let at = |t_ns: u64| path_at(path, t_ns).unwrap_or_default();
    let sim_start = at(t0);
    Some(
        track
            .iter()
            .map(|&(t, p)| (p - start).length() - (at(t) - sim_start).length())
            .collect(),
    )
}

/// Where a simulation's marker `path` (its position at the end of each
/// step: step i ends at (i + 1) · 25 ms) is `t_ns` after step 0's deadline,
/// in the ground plane: linear between steps, and where step 0 left it
/// before step 0 ends. `None` for an empty path.
pub fn path_at(path: &[DVec3], t_ns: u64) -> Option<DVec2> {
    let first = path.first()?;
    let x = path_position(t_ns);
    if x <= 0.0 || path.len() == 1 {
        return Some(first.truncate());
    }
    let i = (x.floor() as usize).min(path.len() - 2);
    Some(
        path[i]
            .lerp(path[i + 1], (x - i as f64).min(1.0))
            .truncate(),
    )
}

/// How many of a path's first samples [`path_at`] reads at `t_ns`: the
/// path cut to them is at the same place then as the whole.
pub fn path_samples_read(t_ns: u64) -> usize {
    let x = path_position(t_ns);
    if x <= 0.0 { 1 } else { x.floor() as usize + 2 }
}

/// Where on a path `t_ns` after step 0's deadline falls, in samples from
/// step 0's (sample i is at (i + 1) · 25 ms).
fn path_position(t_ns: u64) -> f64 {
    t_ns as f64 / CONTROL_STEP_NS as f64 - 1.0
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_track_error_by_hand() {
        // The simulation moves 1 cm a step along x; the robot's camera sees
        // 1 cm a step along y (another heading), then stops.
        let path: Vec<DVec3> = (0..4)
            .map(|i| DVec3::new(0.01 * i as f64, 0.0, 0.0))
            .collect();
        let step = CONTROL_STEP_NS;
        let track = [
            (step, DVec2::new(5.0, 5.0)),
            (2 * step, DVec2::new(5.0, 5.01)),
            (3 * step, DVec2::new(5.0, 5.01)),
        ];
        // Distances: robot 0, 0.01, 0.01; simulation 0, 0.01, 0.02.
        let error = track_distance_error_m(&track, &path).expect("an error");
        assert!(
            (error - (0.01f64 * 0.01 / 3.0).sqrt()).abs() < 1e-12,
            "{error}"
        );
        // Point by point, the camera's distance less the simulation's.
        let errors = track_distance_errors_m(&track, &path).expect("errors");
        assert_eq!(errors.len(), 3);
        for (e, want) in errors.iter().zip([0.0, 0.0, -0.01]) {
            assert!((e - want).abs() < 1e-12, "{errors:?}");
        }
        assert_eq!(track_distance_error_m(&[], &path), None);
        assert_eq!(track_distance_errors_m(&track, &[]), None);
        // Half-way through step 1 (t = 37.5 ms): half a centimetre.
        let half = [(step, DVec2::ZERO), (step * 3 / 2, DVec2::new(0.005, 0.0))];
        assert!(track_distance_error_m(&half, &path).expect("an error") < 1e-12);
    }

    fn finite() -> impl Strategy<Value = f64> {
        -1e3f64..1e3
    }

    fn arb_dvec3() -> impl Strategy<Value = DVec3> {
        (finite(), finite(), finite()).prop_map(|(x, y, z)| DVec3::new(x, y, z))
    }

    fn arb_pose() -> impl Strategy<Value = Pose> {
        (arb_dvec3(), finite(), finite(), finite(), finite()).prop_map(|(t, x, y, z, w)| Pose {
            translation_m: t,
            rotation: DQuat::from_xyzw(x, y, z, w),
        })
    }

    pub(crate) fn arb_sample(bodies: usize) -> impl Strategy<Value = StepSample> {
        (
            0u32..210,
            any::<u64>(),
            proptest::array::uniform9(any::<bool>()),
            proptest::array::uniform12(0.0f64..0.1),
            arb_dvec3(),
            arb_dvec3(),
            proptest::collection::vec(arb_pose().prop_map(Some), bodies),
        )
            .prop_map(
                |(step, time_ns, foot_contact, actuator_extension_m, com, marker, body_poses)| {
                    StepSample {
                        step,
                        time_ns,
                        foot_contact,
                        actuator_extension_m,
                        center_of_mass_m: com,
                        marker_m: marker,
                        body_poses,
                        sensed_feet: 0,
                        contacts_missing: false,
                        applied_valves: None,
                        timing: None,
                    }
                },
            )
    }

    #[test]
    fn the_samples_a_place_on_the_path_is_read_from_by_hand() {
        let step = CONTROL_STEP_NS;
        // Before and at step 0's end: step 0's sample alone.
        assert_eq!(path_samples_read(0), 1);
        assert_eq!(path_samples_read(step), 1);
        // Half-way through step 1: between samples 0 and 1.
        assert_eq!(path_samples_read(step * 3 / 2), 2);
        // At step 3's end: sample 3, weighted wholly (and sample 4 at 0).
        assert_eq!(path_samples_read(4 * step), 5);
    }

    proptest! {
        #[test]
        fn a_path_cut_to_the_samples_read_is_where_the_whole_is(
            xs in proptest::collection::vec(-5.0f64..5.0, 1..40),
            t_ns in 0u64..(45 * CONTROL_STEP_NS),
        ) {
            let path: Vec<DVec3> = xs.iter().enumerate().map(|(i, &x)| DVec3::new(x, i as f64, 0.0)).collect();
            let cut = &path[..path_samples_read(t_ns).min(path.len())];
            prop_assert_eq!(path_at(cut, t_ns), path_at(&path, t_ns));
        }

        #[test]
        fn a_sample_comes_back_from_its_sensors_and_tf_messages(
            sample in arb_sample(27),
            evaluation_id in any::<u64>(),
            log_time_ns in any::<u64>(),
        ) {
            let frames: Vec<String> = (0..27).map(|i| format!("body{i}")).collect();
            let sensors = prost::Message::encode_to_vec(&sample.to_message(evaluation_id));
            let tf = prost::Message::encode_to_vec(&transforms_message(&frames, &sample.body_poses, PoseGrid::Exact, log_time_ns));
            let message = <proto::SensorSample as prost::Message>::decode(sensors.as_slice()).expect("decodes");
            prop_assert_eq!(message.evaluation_id, evaluation_id);
            let mut back = StepSample::from_message(&message).expect("follows the contract");
            let every: Vec<usize> = (0..27).collect();
            back.body_poses = decode_poses(Bytes::from(tf), &frames, &every).expect("decodes").expect("every frame");
            prop_assert_eq!(back, sample);
        }
    }

    /// The selective decode reads what foxglove's full decode reads,
    /// whatever the order of the frames and with frames it does not want.
    #[test]
    fn poses_decode_as_the_full_message_does() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let pose = |t: [f64; 3], q: [f64; 4]| Pose {
            translation_m: DVec3::from_array(t),
            rotation: DQuat::from_array(q),
        };
        let frames: Vec<String> = ["front", "center", "actuator1_rod", "back"]
            .map(String::from)
            .to_vec();
        let poses = [
            pose([0.342, 0.0, 0.21], [0.0, 0.0, 0.0, 1.0]),
            pose([-0.001, 0.25, 0.0], [0.0, 0.0, h, h]),
            pose([9.0, 9.0, 9.0], [1.0, 0.0, 0.0, 0.0]),
            pose(
                [-0.342, -1e-9, 0.2],
                [0.1, -0.2, 0.3, 0.927_361_849_549_570_4],
            ),
        ];
        let message = transforms_message(&frames, &poses.map(Some), PoseGrid::Exact, 3_025_000_000);
        let bytes = Bytes::from(prost::Message::encode_to_vec(&message));
        let full =
            <fox::FrameTransforms as prost::Message>::decode(bytes.clone()).expect("decodes");
        // In /robot order and in another order, with a frame the message
        // does not have and that is not wanted.
        let orders: [Vec<String>; 2] = [
            frames.clone(),
            ["back", "nowhere", "front", "center"]
                .map(String::from)
                .to_vec(),
        ];
        for order in orders {
            let wanted: Vec<usize> = (0..order.len())
                .filter(|&i| order[i] != "nowhere")
                .collect();
            let got = decode_poses(bytes.clone(), &order, &wanted)
                .expect("decodes")
                .expect("all there");
            assert_eq!(got.len(), order.len());
            for (i, frame) in order.iter().enumerate() {
                let Some(pose) = got[i] else {
                    assert!(!wanted.contains(&i));
                    continue;
                };
                let t = full
                    .transforms
                    .iter()
                    .find(|t| &t.child_frame_id == frame)
                    .expect("in the message");
                let (p, q) = (t.translation.expect("t"), t.rotation.expect("q"));
                assert_eq!(pose.translation_m, DVec3::new(p.x, p.y, p.z), "{frame}");
                assert_eq!(
                    pose.rotation,
                    DQuat::from_xyzw(q.x, q.y, q.z, q.w),
                    "{frame}"
                );
                assert_eq!(t.parent_frame_id, WORLD_FRAME);
            }
        }
        let missing = ["front".to_owned(), "nowhere".to_owned()];
        assert_eq!(
            decode_poses(bytes.clone(), &missing, &[0, 1]).expect("decodes"),
            None
        );
        assert!(decode_poses(bytes.slice(..bytes.len() - 3), &frames, &[0]).is_err());
    }

    #[test]
    fn a_pose_turns_then_moves() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // 90° about z, then +1 m in x: (1, 0, 0) -> (1, 1, 0).
        let pose = Pose {
            translation_m: DVec3::X,
            rotation: DQuat::from_xyzw(0.0, 0.0, h, h),
        };
        assert!(pose.apply(DVec3::X).distance(DVec3::new(1.0, 1.0, 0.0)) < 1e-12);
    }

    #[test]
    fn messages_of_the_wrong_shape_are_named() {
        let message = proto::SensorSample {
            step: 4,
            foot_contact: vec![true; 6],
            actuator_extension_m: vec![0.0; 12],
            ..Default::default()
        };
        assert_eq!(
            StepSample::from_message(&message),
            Err(ContractError::FootContacts { step: 4, count: 6 })
        );
    }

    #[test]
    fn the_track_is_the_scoring_attempt_s_found_markers_during_the_trial() {
        let seen =
            |attempt, phase: proto::CameraPhase, found, t_ms: u64, x_m| proto::MarkerDetection {
                attempt,
                phase: phase as i32,
                found,
                trial_time_ns: t_ms * 1_000_000,
                x_m,
                y_m: -x_m,
                ..Default::default()
            };
        use proto::CameraPhase::{After, Before, During};
        let markers = [
            // A first attempt, failed after its track.
            seen(1, Before, true, 0, 0.0),
            seen(1, During, true, 0, 0.0),
            seen(1, During, true, 100, 0.7),
            // The second, which scored: its track's points that found the
            // marker, in order.
            seen(2, Before, true, 0, 0.1),
            seen(2, During, true, 0, 0.1),
            seen(2, During, false, 100, 9.0),
            seen(2, During, true, 200, 0.3),
            seen(2, After, true, 0, 0.4),
        ];
        assert_eq!(
            camera_track(&markers),
            [
                (0, DVec2::new(0.1, -0.1)),
                (200_000_000, DVec2::new(0.3, -0.3))
            ]
        );
        assert!(camera_track(&[]).is_empty());
    }

    #[test]
    fn the_nearest_wall_is_of_the_scoring_attempt_s_found_markers_before_during_and_after() {
        let cage = proto::Cage {
            length_m: 4.0,
            width_m: 2.0,
            edge_margin_m: 0.25,
        };
        let seen = |attempt, phase: proto::CameraPhase, found, x_m, y_m| proto::MarkerDetection {
            attempt,
            phase: phase as i32,
            found,
            x_m,
            y_m,
            ..Default::default()
        };
        use proto::CameraPhase::{After, Before, During};
        let markers = [
            // A failed first attempt that ended on the far wall.
            seen(1, Before, true, 0.0, 0.0),
            seen(1, After, true, 1.95, 0.0),
            // The second: 1.5 m from the ends and 0.6 m from a side
            // (1 − 0.4) before; during, 2 − 1.7 = 0.3 m from an end; after,
            // not found where it says 0.1 m.
            seen(2, Before, true, 0.5, -0.4),
            seen(2, During, true, -1.7, 0.2),
            seen(2, After, false, 1.9, 0.0),
        ];
        let near = nearest_wall_m(&markers, &cage).expect("found");
        assert!((near - 0.3).abs() < 1e-12, "{near}");
        // Outside the cage: negative.
        let outside = [seen(1, After, true, 0.0, -1.2)];
        let near = nearest_wall_m(&outside, &cage).expect("found");
        assert!((near + 0.2).abs() < 1e-12, "{near}");
        // None found, or none at all.
        assert_eq!(
            nearest_wall_m(&[seen(1, After, false, 0.0, 0.0)], &cage),
            None
        );
        assert_eq!(nearest_wall_m(&[], &cage), None);
    }
}
