//! `analyze view`: a record played back in Rerun, richer than the raw
//! record (`rerun run.mcap`) shows it.
//!
//! The robot in 3D (sections placed by `/tf`, actuators as lines coloured
//! by their valve pair's state, feet coloured by contact, the marker and its
//! trail, the centre of mass over the support polygon of the touching
//! feet), actuator extensions and valve bits as time series, foot contacts
//! and valve states as lanes, and per evaluation its fitness and dynamic
//! fractions. Two timelines: `sim_time` (the record's log time: simulated
//! time laid end to end, or wall-clock time on hardware) and `evaluation`.
//!
//! The record is streamed; one evaluation's samples are held at a time and
//! sent as columns (Arrow chunks) when its `/evaluation` arrives, so memory
//! stays bounded however long the run.

use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;

use nonaped_schemas::{
    ACTUATOR_COUNT, FOOT_NAMES, RecordReader, Topic, VALVE_COUNT, proto, xyz as v3,
};
use rerun::blueprint::{
    Blueprint, BlueprintPanel, Horizontal, SelectionPanel, Spatial3DView, StateTimelineView, Tabs,
    TextDocumentView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::{RecordingStream, RecordingStreamBuilder, TimeColumn};

use crate::evaluations::{
    AnalyzeError, EvaluationMetrics, RecordAnalysis, contact_bits, decode, ground_feet, read_poses,
};
use crate::geometry::{Pose, RobotGeometry};
use crate::stability::{self, Stability};

/// The application id of every recording `analyze view` makes, the one
/// `rerun mcap convert --application-id nonaped` gives the raw record too.
pub const APPLICATION_ID: &str = "nonaped";

/// The timeline of the record's log time.
pub const SIM_TIME: &str = "sim_time";
/// The timeline of evaluation ids.
pub const EVALUATION: &str = "evaluation";

/// Where the playback goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Destination {
    /// An `.rrd` file.
    Save(PathBuf),
    /// A new viewer from the `rerun` executable on PATH.
    Spawn,
    /// A running viewer (or server) at this gRPC URL.
    Connect(String),
}

/// What was sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ViewReport {
    pub evaluations: usize,
    pub steps: u64,
}

/// Errors of `analyze view`.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Read(#[from] nonaped_schemas::ReadError),
    #[error(transparent)]
    Decode(#[from] AnalyzeError),
    #[error("{0} has no /robot description to draw")]
    NoRobot(PathBuf),
    #[error("rerun: {0}")]
    Rerun(#[from] rerun::RecordingStreamError),
    #[error("rerun: {0}")]
    Serialization(#[from] rerun::SerializationError),
    #[error("rerun: cannot deliver the recording: {0}")]
    Flush(#[from] rerun::sink::SinkFlushError),
    #[error("the viewer did not take the recording within {0:?}; is it running at that address?")]
    Timeout(std::time::Duration),
}

type Result<T, E = ViewError> = std::result::Result<T, E>;

/// The four states of a valve pair (DESIGN.md: extend, retract).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PairState {
    Push,
    Pull,
    Lock,
    Passive,
}

impl PairState {
    const ALL: [PairState; 4] = [
        PairState::Push,
        PairState::Pull,
        PairState::Lock,
        PairState::Passive,
    ];

    /// Actuator `k`'s state in a valve word (bit 2k extend, 2k+1 retract).
    fn of(valves: u32, k: usize) -> Self {
        match (valves >> (2 * k) & 1, valves >> (2 * k + 1) & 1) {
            (1, 0) => PairState::Push,
            (0, 1) => PairState::Pull,
            (1, 1) => PairState::Lock,
            _ => PairState::Passive,
        }
    }

    fn label(self) -> &'static str {
        match self {
            PairState::Push => "push",
            PairState::Pull => "pull",
            PairState::Lock => "lock",
            PairState::Passive => "passive",
        }
    }

    fn color(self) -> u32 {
        match self {
            PairState::Push => 0xE8_6A_17_FF,
            PairState::Pull => 0x1F_77_B4_FF,
            PairState::Lock => 0x30_30_30_FF,
            PairState::Passive => 0xB4_B4_B4_FF,
        }
    }
}

const TOUCH: &str = "touch";
const AIR: &str = "air";
const TOUCH_COLOR: u32 = 0x2C_A0_2C_FF;
const AIR_COLOR: u32 = 0xD6_D6_D6_FF;
const MARKER_COLOR: u32 = 0xE0_1B_24_FF;
const COM_COLOR: u32 = 0x6A_3D_9A_FF;
const SUPPORTED_COLOR: u32 = 0x2C_A0_2C_FF;
const UNSUPPORTED_COLOR: u32 = 0xD6_27_28_FF;

fn stability_label(stability: Stability) -> &'static str {
    match stability {
        Stability::Stable => "stable",
        Stability::FewFeet => "two or fewer feet",
        Stability::UnstableTriplet => "unstable triplet",
    }
}

/// One step's sample, as the view needs it.
#[derive(Debug, Clone)]
struct Sample {
    log_time_ns: u64,
    step: u32,
    contacts: u16,
    extension_m: Vec<f64>,
    com: [f64; 3],
    marker: [f64; 3],
    poses: Option<Vec<Option<Pose>>>,
}

/// One evaluation's samples, gathered until its `/evaluation` arrives.
#[derive(Debug, Default)]
struct Trial {
    /// (log time, step, valve word) of each command.
    valves: Vec<(u64, u32, u32)>,
    samples: Vec<Sample>,
}

/// The default layout: the robot on the left; contacts, valve states and
/// plots on the right.
pub fn blueprint() -> Blueprint {
    let robot = Spatial3DView::new("Robot")
        .with_origin("/")
        .with_contents(["/robot/**"]);
    let lanes = Vertical::new([
        StateTimelineView::new("Foot contacts")
            .with_origin("/contacts")
            .with_contents(["/contacts/**"])
            .into(),
        StateTimelineView::new("Valve pairs")
            .with_origin("/valves")
            .with_contents(["/valves/**"])
            .into(),
    ]);
    let plots = Tabs::new([
        TimeSeriesView::new("Actuator extension (mm)")
            .with_origin("/plots/extension_mm")
            .into(),
        TimeSeriesView::new("Valve bits")
            .with_origin("/plots/valve_bits")
            .into(),
        TimeSeriesView::new("Fitness (m)")
            .with_origin("/plots/fitness_m")
            .into(),
        TimeSeriesView::new("Dynamic fraction")
            .with_origin("/plots/dynamic_fraction")
            .into(),
        TextDocumentView::new("Evaluation")
            .with_origin("/evaluation")
            .into(),
    ]);
    let right = Vertical::new([lanes.into(), plots.into()]).with_row_shares([0.55, 0.45]);
    Blueprint::new(Horizontal::new([robot.into(), right.into()]).with_column_shares([0.55, 0.45]))
        .with_blueprint_panel(
            BlueprintPanel::new().with_state(rerun::blueprint::components::PanelState::Collapsed),
        )
        .with_selection_panel(
            SelectionPanel::new().with_state(rerun::blueprint::components::PanelState::Collapsed),
        )
        .with_time_panel(TimePanel::new().with_timeline(SIM_TIME))
}

fn stream(destination: &Destination, recording_name: &str) -> Result<RecordingStream> {
    let builder = RecordingStreamBuilder::new(APPLICATION_ID)
        .recording_name(recording_name)
        .with_default_blueprint(blueprint());
    Ok(match destination {
        Destination::Save(path) => builder.save(path)?,
        Destination::Spawn => builder.spawn()?,
        Destination::Connect(url) => builder.connect_grpc_opts(url.clone())?,
    })
}

/// Plays the chosen evaluations of an analysed record back into Rerun.
///
/// A viewer (spawned or connected) gets `timeout` to take everything; a
/// file is written to the end.
pub fn view(
    analysis: &RecordAnalysis,
    selected: &BTreeSet<u64>,
    destination: &Destination,
    timeout: std::time::Duration,
    mut progress: impl FnMut(usize),
) -> Result<ViewReport> {
    let robot = analysis
        .robot
        .as_ref()
        .ok_or_else(|| ViewError::NoRobot(analysis.path.clone()))?;
    let geometry = RobotGeometry::new(robot);
    let metrics: HashMap<u64, &EvaluationMetrics> = analysis
        .evaluations
        .iter()
        .map(|e| (e.evaluation_id, e))
        .collect();
    let name = analysis
        .path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| analysis.path.display().to_string());
    let rec = stream(destination, &name)?;
    let wall_clock = analysis.run.robot_kind() == proto::RobotKind::Hardware;
    let painter = Painter {
        rec: &rec,
        robot,
        geometry: &geometry,
        wall_clock,
    };
    painter.statics()?;

    let path = analysis.path.as_path();
    let mut reader = RecordReader::open(path)?;
    let mut open: HashMap<u64, Trial> = HashMap::new();
    let mut waiting_tf: Option<(u64, u64)> = None;
    let mut report = ViewReport::default();
    while let Some(message) = reader.next_message()? {
        let Some(topic) = message.contract_topic() else {
            continue;
        };
        let data = &message.data[..];
        match topic {
            Topic::Valves => {
                let command: proto::ValveCommand = decode(path, topic, data)?;
                if selected.contains(&command.evaluation_id) {
                    open.entry(command.evaluation_id).or_default().valves.push((
                        message.log_time_ns,
                        command.step,
                        command.valves,
                    ));
                }
            }
            Topic::Sensors => {
                let sample: proto::SensorSample = decode(path, topic, data)?;
                waiting_tf = None;
                if selected.contains(&sample.evaluation_id) {
                    let contacts = contact_bits(&sample.foot_contact);
                    open.entry(sample.evaluation_id)
                        .or_default()
                        .samples
                        .push(Sample {
                            log_time_ns: message.log_time_ns,
                            step: sample.step,
                            contacts,
                            extension_m: sample.actuator_extension_m,
                            com: v3(sample.center_of_mass_m.as_ref()),
                            marker: v3(sample.marker_m.as_ref()),
                            poses: None,
                        });
                    waiting_tf = Some((sample.evaluation_id, message.log_time_ns));
                }
            }
            Topic::Tf => {
                let Some((id, log_time_ns)) = waiting_tf.take() else {
                    continue;
                };
                if log_time_ns != message.log_time_ns {
                    continue;
                }
                let mut poses = geometry.pose_buffer();
                read_poses(&geometry, path, data, &mut poses)?;
                if let Some(last) = open.get_mut(&id).and_then(|t| t.samples.last_mut()) {
                    last.poses = Some(poses);
                }
            }
            Topic::Evaluation => {
                let evaluation: proto::Evaluation = decode(path, topic, data)?;
                let Some(trial) = open.remove(&evaluation.id) else {
                    continue;
                };
                let Some(metrics) = metrics.get(&evaluation.id) else {
                    continue;
                };
                let genome = analysis.genomes.get(&evaluation.genome_id);
                report.steps += trial.samples.len() as u64;
                painter.trial(metrics, genome, &trial)?;
                report.evaluations += 1;
                progress(report.evaluations);
            }
            _ => {}
        }
    }
    // Samples still in `open` belong to the evaluation a killed writer was
    // in: without their `/evaluation` they are not a finished trial, and are
    // not shown.
    match destination {
        Destination::Save(_) => rec.flush_blocking()?,
        Destination::Spawn | Destination::Connect(_) => {
            if let Err(err) = rec.flush_with_timeout(timeout) {
                // Dropping the stream would wait for the unreachable viewer
                // for ever; the process is about to end anyway.
                std::mem::forget(rec);
                return Err(match err {
                    rerun::sink::SinkFlushError::Timeout => ViewError::Timeout(timeout),
                    err => ViewError::Flush(err),
                });
            }
        }
    }
    Ok(report)
}

struct Painter<'a> {
    rec: &'a RecordingStream,
    robot: &'a proto::RobotDescription,
    geometry: &'a RobotGeometry,
    wall_clock: bool,
}

fn f32x3(p: [f64; 3]) -> [f32; 3] {
    p.map(|c| c as f32)
}

impl Painter<'_> {
    fn time(&self, log_times_ns: impl Iterator<Item = u64>) -> TimeColumn {
        let nanos = log_times_ns.map(|t| i64::try_from(t).unwrap_or(i64::MAX));
        if self.wall_clock {
            TimeColumn::new_timestamp_nanos_since_epoch(SIM_TIME, nanos)
        } else {
            TimeColumn::new_duration_nanos(SIM_TIME, nanos)
        }
    }

    fn timelines(&self, log_times_ns: &[u64], evaluation: u64) -> [TimeColumn; 2] {
        let id = i64::try_from(evaluation).unwrap_or(i64::MAX);
        [
            self.time(log_times_ns.iter().copied()),
            TimeColumn::new_sequence(EVALUATION, std::iter::repeat_n(id, log_times_ns.len())),
        ]
    }

    /// What does not change: the sections' shapes, the feet, the marker,
    /// the lanes' and series' styles. (A component logged static hides
    /// its temporal values, so what changes is never logged here: the
    /// feet's colours come per step.)
    fn statics(&self) -> Result<()> {
        let rec = self.rec;
        rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        let sections = self
            .robot
            .bodies
            .iter()
            .enumerate()
            .filter(|(_, b)| b.kind() == proto::BodyKind::Section);
        for (index, body) in sections {
            let base = format!("robot/{}", body.name);
            let strips: Vec<Vec<[f32; 3]>> = body
                .shapes
                .iter()
                .filter(|s| s.kind() == proto::ShapeKind::Capsule)
                .map(|s| vec![f32x3(v3(s.a_m.as_ref())), f32x3(v3(s.b_m.as_ref()))])
                .collect();
            let radii: Vec<f32> = body
                .shapes
                .iter()
                .filter(|s| s.kind() == proto::ShapeKind::Capsule)
                .map(|s| s.radius_m as f32)
                .collect();
            rec.log_static(
                format!("{base}/frame"),
                &rerun::LineStrips3D::new(strips)
                    .with_radii(radii)
                    .with_colors([0x5A_5A_5A_FFu32]),
            )?;
            let feet: Vec<&proto::Foot> = self
                .robot
                .feet
                .iter()
                .filter(|f| f.body_index as usize == index)
                .collect();
            if !feet.is_empty() {
                rec.log_static(
                    format!("{base}/feet"),
                    &rerun::Points3D::new(feet.iter().map(|f| f32x3(v3(f.position_m.as_ref()))))
                        .with_radii(feet.iter().map(|f| f.radius_m as f32 * 1.3))
                        .with_labels(feet.iter().map(|f| f.name.clone())),
                )?;
            }
            if let Some(marker) = self
                .robot
                .marker
                .as_ref()
                .filter(|m| m.body_index as usize == index)
            {
                rec.log_static(
                    format!("{base}/marker"),
                    &rerun::Points3D::new([f32x3(v3(marker.position_m.as_ref()))])
                        .with_radii([marker.radius_m as f32])
                        .with_colors([MARKER_COLOR]),
                )?;
            }
        }
        rec.log_static(
            "robot/actuators",
            &rerun::LineStrips3D::update_fields().with_radii([0.008f32]),
        )?;
        rec.log_static(
            "robot/marker_trail",
            &rerun::LineStrips3D::update_fields()
                .with_radii([0.004f32])
                .with_colors([MARKER_COLOR]),
        )?;
        let lane_style = |values: &[&str], colors: &[u32]| {
            rerun::StateConfiguration::new()
                .with_values(values.iter().map(|v| v.to_string()))
                .with_colors(colors.to_vec())
        };
        for name in FOOT_NAMES {
            rec.log_static(
                format!("contacts/{name}"),
                &lane_style(&[TOUCH, AIR], &[TOUCH_COLOR, AIR_COLOR]),
            )?;
        }
        rec.log_static(
            "contacts/stability",
            &lane_style(
                &[
                    stability_label(Stability::Stable),
                    stability_label(Stability::FewFeet),
                    stability_label(Stability::UnstableTriplet),
                ],
                &[0x9E_DA_9E_FF, 0xF4_A2_59_FF, UNSUPPORTED_COLOR],
            ),
        )?;
        let pair_labels: Vec<&str> = PairState::ALL.iter().map(|s| s.label()).collect();
        let pair_colors: Vec<u32> = PairState::ALL.iter().map(|s| s.color()).collect();
        for actuator in &self.robot.actuators {
            rec.log_static(
                format!("valves/a{:02}", actuator.index + 1),
                &lane_style(&pair_labels, &pair_colors),
            )?;
        }
        rec.log_static(
            "plots/extension_mm",
            &rerun::SeriesLines::new().with_names(
                self.robot
                    .actuators
                    .iter()
                    .map(|a| format!("a{} {}", a.index + 1, a.name)),
            ),
        )?;
        rec.log_static(
            "plots/valve_bits",
            &rerun::SeriesLines::new().with_names((1..=VALVE_COUNT).map(|v| {
                let k = v.div_ceil(2);
                let role = if v % 2 == 1 { "extend" } else { "retract" };
                format!("valve {v} (a{k} {role})")
            })),
        )?;
        for (entity, name) in [
            ("plots/fitness_m", "fitness (m)"),
            (
                "plots/dynamic_fraction/paper",
                "dynamic fraction (paper's rule)",
            ),
            (
                "plots/dynamic_fraction/support",
                "dynamic fraction (support polygon)",
            ),
        ] {
            rec.log_static(
                entity,
                &rerun::SeriesPoints::new()
                    .with_names([name])
                    .with_marker_sizes([3.0f32]),
            )?;
        }
        Ok(())
    }

    /// One evaluation, as columns.
    fn trial(
        &self,
        metrics: &EvaluationMetrics,
        genome: Option<&proto::Genome>,
        trial: &Trial,
    ) -> Result<()> {
        let rec = self.rec;
        let id = metrics.evaluation_id;
        let samples = &trial.samples;
        let sample_times: Vec<u64> = samples.iter().map(|s| s.log_time_ns).collect();
        let Some(&first_ns) = sample_times
            .first()
            .or(trial.valves.first().map(|(t, _, _)| t))
        else {
            return Ok(());
        };
        let last_ns = sample_times.last().copied().unwrap_or(first_ns);

        rec.send_columns(
            "evaluation",
            self.timelines(&[first_ns], id),
            rerun::TextDocument::update_fields()
                .with_text(describe(metrics, genome))
                .with_media_type(rerun::MediaType::markdown())
                .columns_of_unit_batches()?,
        )?;
        for (entity, value) in [
            ("plots/fitness_m", Some(metrics.fitness)),
            ("plots/dynamic_fraction/paper", metrics.dynamic_fraction),
            (
                "plots/dynamic_fraction/support",
                metrics.dynamic_fraction_support,
            ),
        ] {
            if let Some(value) = value.filter(|_| metrics.ok) {
                rec.send_columns(
                    entity,
                    self.timelines(&[last_ns], id),
                    rerun::Scalars::update_fields()
                        .with_scalars([value])
                        .columns_of_unit_batches()?,
                )?;
            }
        }
        self.valves(id, &trial.valves)?;
        if samples.is_empty() {
            return Ok(());
        }
        self.contacts(id, samples)?;

        let n = samples.len();
        let extensions = samples[0].extension_m.len();
        if extensions > 0 && samples.iter().all(|s| s.extension_m.len() == extensions) {
            rec.send_columns(
                "plots/extension_mm",
                self.timelines(&sample_times, id),
                rerun::Scalars::update_fields()
                    .with_scalars(
                        samples
                            .iter()
                            .flat_map(|s| s.extension_m.iter().map(|e| e * 1e3)),
                    )
                    .columns(std::iter::repeat_n(extensions, n))?,
            )?;
        }
        rec.send_columns(
            "robot/center_of_mass",
            self.timelines(&sample_times, id),
            rerun::Points3D::update_fields()
                .with_positions(samples.iter().flat_map(com_over_ground))
                .with_radii(std::iter::repeat_n([0.03f32, 0.015], n).flatten())
                .with_colors(std::iter::repeat_n([COM_COLOR, COM_COLOR], n).flatten())
                .columns(std::iter::repeat_n(2, n))?,
        )?;
        rec.send_columns(
            "robot/center_of_mass/drop",
            self.timelines(&sample_times, id),
            rerun::LineStrips3D::update_fields()
                .with_strips(samples.iter().map(|s| com_over_ground(s).to_vec()))
                .with_radii(std::iter::repeat_n(0.002f32, n))
                .with_colors(std::iter::repeat_n(COM_COLOR, n))
                .columns_of_unit_batches()?,
        )?;
        // The trail: the marker's path so far in this evaluation, every
        // third step and the current one.
        rec.send_columns(
            "robot/marker_trail",
            self.timelines(&sample_times, id),
            rerun::LineStrips3D::update_fields()
                .with_strips((0..n).map(|i| {
                    let mut strip: Vec<[f32; 3]> = (0..i)
                        .step_by(3)
                        .map(|j| f32x3(samples[j].marker))
                        .collect();
                    strip.push(f32x3(samples[i].marker));
                    strip
                }))
                .columns_of_unit_batches()?,
        )?;
        self.bodies(id, samples, &trial.valves)
    }

    /// Valve bits as series and each pair's state as a lane (a row where
    /// the state changes, and at the start of the evaluation).
    fn valves(&self, id: u64, valves: &[(u64, u32, u32)]) -> Result<()> {
        if valves.is_empty() {
            return Ok(());
        }
        let rec = self.rec;
        let times: Vec<u64> = valves.iter().map(|&(t, _, _)| t).collect();
        rec.send_columns(
            "plots/valve_bits",
            self.timelines(&times, id),
            rerun::Scalars::update_fields()
                .with_scalars(valves.iter().flat_map(|&(_, _, bits)| {
                    (0..VALVE_COUNT).map(move |i| f64::from(bits >> i & 1))
                }))
                .columns(std::iter::repeat_n(VALVE_COUNT, valves.len()))?,
        )?;
        for actuator in self.robot.actuators.iter().take(ACTUATOR_COUNT) {
            let k = actuator.index as usize;
            let changes = changes(
                valves
                    .iter()
                    .map(|&(t, _, bits)| (t, PairState::of(bits, k))),
            );
            let times: Vec<u64> = changes.iter().map(|&(t, _)| t).collect();
            rec.send_columns(
                format!("valves/a{:02}", k + 1),
                self.timelines(&times, id),
                rerun::StateChange::update_fields()
                    .with_state(changes.iter().map(|&(_, s)| s.label()))
                    .columns_of_unit_batches()?,
            )?;
        }
        Ok(())
    }

    /// Foot contacts and the paper's stability class as lanes.
    fn contacts(&self, id: u64, samples: &[Sample]) -> Result<()> {
        let rec = self.rec;
        for (i, name) in FOOT_NAMES.iter().enumerate() {
            let changes = changes(
                samples
                    .iter()
                    .map(|s| (s.log_time_ns, s.contacts >> i & 1 == 1)),
            );
            let times: Vec<u64> = changes.iter().map(|&(t, _)| t).collect();
            rec.send_columns(
                format!("contacts/{name}"),
                self.timelines(&times, id),
                rerun::StateChange::update_fields()
                    .with_state(changes.iter().map(|&(_, c)| if c { TOUCH } else { AIR }))
                    .columns_of_unit_batches()?,
            )?;
        }
        let changes = changes(samples.iter().map(|s| {
            let class = if s.step < nonaped_schemas::INIT_STEPS {
                "initialisation"
            } else {
                stability_label(stability::classify(ground_feet(s.contacts)))
            };
            (s.log_time_ns, class)
        }));
        let times: Vec<u64> = changes.iter().map(|&(t, _)| t).collect();
        rec.send_columns(
            "contacts/stability",
            self.timelines(&times, id),
            rerun::StateChange::update_fields()
                .with_state(changes.iter().map(|&(_, c)| c))
                .columns_of_unit_batches()?,
        )?;
        Ok(())
    }

    /// Section poses, foot colours, actuator lines and the support polygon:
    /// everything placed by `/tf` (absent on hardware, which has no poses).
    fn bodies(&self, id: u64, samples: &[Sample], valves: &[(u64, u32, u32)]) -> Result<()> {
        let rec = self.rec;
        let posed: Vec<(&Sample, &Vec<Option<Pose>>)> = samples
            .iter()
            .filter_map(|s| s.poses.as_ref().map(|p| (s, p)))
            .collect();
        if posed.is_empty() {
            return Ok(());
        }
        let times: Vec<u64> = posed.iter().map(|(s, _)| s.log_time_ns).collect();
        let n = posed.len();
        let frames = self.geometry.pose_reader().frames();
        for (slot, frame) in frames.iter().enumerate() {
            let poses: Vec<Pose> = posed
                .iter()
                .map(|(_, p)| {
                    p[slot].unwrap_or(Pose {
                        translation: [0.0; 3],
                        rotation: [0.0, 0.0, 0.0, 1.0],
                    })
                })
                .collect();
            rec.send_columns(
                format!("robot/{frame}"),
                self.timelines(&times, id),
                rerun::Transform3D::update_fields()
                    .with_many_translation(poses.iter().map(|p| f32x3(p.translation)))
                    .with_many_quaternion(
                        poses
                            .iter()
                            .map(|p| rerun::Quaternion::from_xyzw(p.rotation.map(|c| c as f32))),
                    )
                    .columns_of_unit_batches()?,
            )?;
            let feet: Vec<usize> = self
                .robot
                .feet
                .iter()
                .enumerate()
                .filter(|(_, f)| {
                    self.robot
                        .bodies
                        .get(f.body_index as usize)
                        .map(|b| &b.name)
                        == Some(frame)
                })
                .map(|(i, _)| i)
                .collect();
            if !feet.is_empty() {
                rec.send_columns(
                    format!("robot/{frame}/feet"),
                    self.timelines(&times, id),
                    rerun::Points3D::update_fields()
                        .with_colors(posed.iter().flat_map(|(s, _)| {
                            feet.iter().map(|&i| {
                                if s.contacts >> i & 1 == 1 {
                                    TOUCH_COLOR
                                } else {
                                    AIR_COLOR
                                }
                            })
                        }))
                        .columns(std::iter::repeat_n(feet.len(), n))?,
                )?;
            }
        }
        let actuators = self.robot.actuators.len();
        // The valve word in force during each sample's step.
        let command: HashMap<u32, u32> =
            valves.iter().map(|&(_, step, bits)| (step, bits)).collect();
        rec.send_columns(
            "robot/actuators",
            self.timelines(&times, id),
            rerun::LineStrips3D::update_fields()
                .with_strips(posed.iter().flat_map(|(_, poses)| {
                    (0..actuators).map(|k| {
                        self.geometry
                            .actuator(poses, k)
                            .map(|ends| ends.map(f32x3).to_vec())
                            .unwrap_or_default()
                    })
                }))
                .with_colors(posed.iter().flat_map(|(s, _)| {
                    let bits = command.get(&s.step).copied();
                    (0..actuators)
                        .map(move |k| bits.map_or(AIR_COLOR, |bits| PairState::of(bits, k).color()))
                }))
                .columns(std::iter::repeat_n(actuators, n))?,
        )?;
        let support: Vec<(Vec<[f32; 3]>, u32)> = posed
            .iter()
            .map(|(s, poses)| {
                let feet = self.geometry.touching_feet_xy(poses, s.contacts & 0x3F);
                let outside = stability::com_outside_support([s.com[0], s.com[1]], &feet);
                let mut hull: Vec<[f32; 3]> = stability::convex_hull(&feet)
                    .iter()
                    .map(|p| [p[0] as f32, p[1] as f32, 0.001])
                    .collect();
                if hull.len() >= 3 {
                    hull.push(hull[0]);
                }
                (
                    hull,
                    if outside {
                        UNSUPPORTED_COLOR
                    } else {
                        SUPPORTED_COLOR
                    },
                )
            })
            .collect();
        rec.send_columns(
            "robot/support_polygon",
            self.timelines(&times, id),
            rerun::LineStrips3D::update_fields()
                .with_strips(support.iter().map(|(hull, _)| hull.clone()))
                .with_colors(support.iter().map(|&(_, color)| color))
                .with_radii(std::iter::repeat_n(0.005f32, n))
                .columns_of_unit_batches()?,
        )?;
        Ok(())
    }
}

/// The centre of mass and its ground projection.
fn com_over_ground(s: &Sample) -> [[f32; 3]; 2] {
    let com = f32x3(s.com);
    [com, [com[0], com[1], 0.0]]
}

/// The rows where a value changes, with the first.
fn changes<T: PartialEq + Copy>(values: impl Iterator<Item = (u64, T)>) -> Vec<(u64, T)> {
    let mut out: Vec<(u64, T)> = Vec::new();
    for (t, value) in values {
        if out.last().is_none_or(|&(_, last)| last != value) {
            out.push((t, value));
        }
    }
    out
}

fn describe(metrics: &EvaluationMetrics, genome: Option<&proto::Genome>) -> String {
    let percent = |f: Option<f64>| f.map_or("–".to_owned(), |f| format!("{:.1} %", f * 100.0));
    let mut text = format!(
        "# Evaluation {}\n\n| | |\n|---|---|\n| generation | {} |\n| genome | {} |\n| fitness | {:.4} m{} |\n| cycle period | {} |\n| dynamic fraction (paper's rule) | {} |\n| dynamic fraction (support polygon) | {} |\n",
        metrics.evaluation_id,
        metrics.generation,
        metrics.genome_id,
        metrics.fitness,
        if metrics.ok { "" } else { " (failed trial)" },
        metrics
            .cycle_period
            .map_or("–".to_owned(), |c| format!("{c} steps")),
        percent(metrics.dynamic_fraction),
        percent(metrics.dynamic_fraction_support),
    );
    if let Some(genome) = genome {
        let row = |values: &[u32]| {
            values
                .iter()
                .map(u32::to_string)
                .collect::<Vec<_>>()
                .join(" ")
        };
        text.push_str(&format!(
            "\n## Genome\n\n```\ninit {}\na    {}\nb    {}\n```\n",
            row(&genome.init),
            row(&genome.switch_a),
            row(&genome.switch_b)
        ));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valve_pairs_follow_design_md() {
        // Actuator 1 is valves 1 (bit 0, extend) and 2 (bit 1, retract).
        assert_eq!(PairState::of(0b01, 0), PairState::Push);
        assert_eq!(PairState::of(0b10, 0), PairState::Pull);
        assert_eq!(PairState::of(0b11, 0), PairState::Lock);
        assert_eq!(PairState::of(0b00, 0), PairState::Passive);
        // Actuator 12 is valves 23 and 24 (bits 22, 23).
        assert_eq!(PairState::of(1 << 22, 11), PairState::Push);
        assert_eq!(PairState::of(1 << 23, 11), PairState::Pull);
        assert_eq!(PairState::of(1 << 22, 10), PairState::Passive);
    }

    #[test]
    fn changes_keep_the_first_row_and_each_change() {
        let rows = [(0, 'a'), (1, 'a'), (2, 'b'), (3, 'b'), (4, 'a')];
        assert_eq!(
            changes(rows.into_iter()),
            vec![(0, 'a'), (2, 'b'), (4, 'a')]
        );
        assert!(changes(std::iter::empty::<(u64, u8)>()).is_empty());
    }
}
