//! `analyze view`: a record played back in Rerun, richer than the raw
//! record (`rerun run.mcap`) shows it.
//!
//! The robot in 3D ([`scene`]: sections placed by `/tf`, actuators as lines
//! coloured by their valve pair's state, feet coloured by contact, the
//! marker and its trail, the centre of mass over the support polygon of the
//! touching feet), foot contacts, stability and valve states as lanes
//! ([`lanes`]), actuator extensions and valve bits as time series and per
//! evaluation its fitness, dynamic fractions and genome ([`plots`]), in a
//! default layout ([`blueprint`]). Two timelines: `sim_time` (the record's
//! log time: simulated time laid end to end, or wall-clock time on
//! hardware) and `evaluation`.
//!
//! A robot senses no poses: its record's 3D panel is empty unless a replay
//! of it (`evolve replay`) is played beside it (`--beside`), whose robot
//! the panel then shows on the robot record's timeline, step for step, with
//! the camera's marker before and after the trial over it.
//!
//! The record is read once: each chosen evaluation is sent as columns
//! (Arrow chunks) when its `/evaluation` arrives, so memory stays one
//! evaluation however long the run; for `--best K` the K fittest so far are
//! held and sent at the end.

mod blueprint;
mod lanes;
mod plots;
mod scene;

/// The Rerun SDK's items under the paths its documentation gives them
/// (`rerun::Points3D`), from the SDK crates themselves: the `rerun` crate
/// re-exports these, but links a chunk store, a query engine and the data
/// platform's client besides, which playback does not use.
pub(crate) mod rerun {
    pub use re_sdk::log::TimeColumn;
    pub use re_sdk::{
        RecordingStream, RecordingStreamBuilder, RecordingStreamError, SerializationError,
        blueprint, sink,
    };
    pub use re_sdk_types::archetypes::*;
    pub use re_sdk_types::components::{self, Color, MediaType};
    pub use re_sdk_types::datatypes::Quaternion;
}

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use nonaped_schemas::contract::{Genome, RobotGeometry};
use nonaped_schemas::{
    Completion, EvaluationRecord, ReadError, RecordEvent, RecordStream, Recording, StreamOptions,
    proto,
};
use rerun::{RecordingStream, RecordingStreamBuilder, TimeColumn};

use crate::metrics::{EvaluationMetrics, Fittest, MissingEvaluations, Selection};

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
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewReport {
    pub evaluations: usize,
    pub steps: u64,
    /// How the record ended; a cut-off record plays up to the cut.
    pub completion: Completion,
    /// Bytes read from the record in all (following a growing record, about
    /// its length: each poll reads on from where the last stopped).
    pub bytes_read: u64,
}

/// Errors of `analyze view`.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Missing(#[from] MissingEvaluations),
    #[error("{0} has no /robot description to draw")]
    NoRobot(PathBuf),
    #[error("{0}: no evaluation to show")]
    Nothing(PathBuf, Completion),
    #[error("rerun")]
    Rerun(#[from] rerun::RecordingStreamError),
    #[error("rerun")]
    Serialization(#[from] rerun::SerializationError),
    #[error("rerun: cannot deliver the recording")]
    Flush(#[from] rerun::sink::SinkFlushError),
    #[error("the viewer did not take the recording within {0:?}; is it running at that address?")]
    Timeout(Duration),
    #[error(
        "{beside}: evaluation {id} is another genome than {path}'s; --beside takes a replay of the record (evolve replay)"
    )]
    NotAReplay {
        path: PathBuf,
        beside: PathBuf,
        id: u64,
    },
    #[error("{0} has no poses to draw (a robot's record?); --beside takes a simulation's replay")]
    NoPoses(PathBuf),
}

type Result<T, E = ViewError> = std::result::Result<T, E>;

/// Plays the evaluations of the record at `path` that `selection` picks
/// back into Rerun. A viewer (spawned or connected) gets `timeout` to take
/// everything; a file is written to the end. `progress` hears how many
/// evaluations were sent.
///
/// With `follow` (a poll interval) a record still being written is played
/// as it grows: whenever the file has grown it is read again and the
/// evaluations not yet sent are sent, until its writer finishes it.
///
/// With `beside` (a simulation's replay of the record), the 3D panel shows
/// the replay's robot in each evaluation of the record, at the record's
/// step times.
#[allow(clippy::too_many_arguments)]
pub fn view(
    path: &Path,
    selection: &Selection,
    destination: &Destination,
    timeout: Duration,
    follow: Option<Duration>,
    beside: Option<&Path>,
    progress: impl FnMut(usize),
) -> Result<ViewReport> {
    let beside = beside.map(read_beside).transpose()?;
    let mut stream = RecordStream::open(path, StreamOptions::PARTS.with_images())?;
    let mut playback = Playback {
        path,
        destination,
        name: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string()),
        wall_clock: stream.run().robot_kind() != proto::RobotKind::Sim,
        robot: None,
        painter: None,
        evaluations: 0,
        steps: 0,
        progress,
        beside,
    };
    let mut chosen = Chosen {
        run: path.display().to_string(),
        seen: BTreeSet::new(),
        fittest: selection.best.map(Fittest::new),
    };
    let completion = read_following(&mut stream, path, follow, &mut |event| {
        chosen.take(event, selection, &mut playback)
    })?;
    let bytes_read = stream.total_bytes_read();
    if let Some(fittest) = chosen.fittest.take() {
        for (metrics, record) in fittest.into_record_order() {
            playback.paint(&metrics, &record)?;
        }
    }
    let missing = selection.missing(&chosen.seen);
    let missing_error = |missing: Vec<u64>| MissingEvaluations {
        path: path.to_owned(),
        missing,
    };
    let Some(painter) = playback.painter else {
        return Err(if missing.is_empty() {
            ViewError::Nothing(path.to_owned(), completion)
        } else {
            missing_error(missing).into()
        });
    };
    painter.finish(destination, timeout)?;
    if !missing.is_empty() {
        return Err(missing_error(missing).into());
    }
    Ok(ViewReport {
        evaluations: playback.evaluations,
        steps: playback.steps,
        completion,
        bytes_read,
    })
}

/// A replay played beside a record: its evaluations by id.
struct Beside {
    path: PathBuf,
    evaluations: BTreeMap<u64, EvaluationRecord>,
}

fn read_beside(path: &Path) -> Result<Beside> {
    let recording = Recording::read(path, StreamOptions::PARTS)?;
    let evaluations: BTreeMap<u64, EvaluationRecord> = recording
        .evaluations
        .into_iter()
        .map(|e| (e.evaluation.id, e))
        .collect();
    let posed = evaluations
        .values()
        .any(|e| e.samples.iter().any(|s| !s.sample.body_poses.is_empty()));
    if !posed {
        return Err(ViewError::NoPoses(path.to_owned()));
    }
    Ok(Beside {
        path: path.to_owned(),
        evaluations,
    })
}

/// `replay`'s trial of `record` drawn on `record`'s timeline: its samples
/// at the log times of `record`'s samples of the same steps (steps `record`
/// lacks left out).
fn on_timeline_of(record: &EvaluationRecord, replay: &EvaluationRecord) -> EvaluationRecord {
    let times: BTreeMap<u32, u64> = record
        .samples
        .iter()
        .map(|s| (s.sample.step, s.log_time_ns))
        .collect();
    let mut drawn = replay.clone();
    drawn.samples = replay
        .samples
        .iter()
        .filter_map(|s| {
            times.get(&s.sample.step).map(|&t| {
                let mut s = s.clone();
                s.log_time_ns = t;
                s
            })
        })
        .collect();
    drawn.commands = record.commands.clone();
    drawn
}

/// The genome of a `/genome`, where it is one.
fn genome_of(genome: Option<&proto::Genome>) -> Option<Genome> {
    genome.and_then(|g| Genome::from_proto(g).ok())
}

/// What of the record goes to the viewer, as it is read.
struct Chosen {
    /// The record's name on each evaluation's metrics.
    run: String,
    /// Every evaluation read (each is sent once, however often the file
    /// is read again).
    seen: BTreeSet<u64>,
    /// For `--best K`: the K fittest so far, painted at the end.
    fittest: Option<Fittest<Box<EvaluationRecord>>>,
}

impl Chosen {
    fn take<F: FnMut(usize)>(
        &mut self,
        event: RecordEvent,
        selection: &Selection,
        playback: &mut Playback<'_, F>,
    ) -> Result<()> {
        match event {
            RecordEvent::Robot(description) => {
                if playback.robot.is_none() {
                    let geometry = RobotGeometry::new(&description);
                    playback.robot = Some((description, geometry));
                }
            }
            RecordEvent::Evaluation(record) if self.seen.contains(&record.evaluation.id) => {}
            RecordEvent::Evaluation(record) => {
                let geometry = playback.robot.as_ref().map(|(_, g)| g);
                let metrics = EvaluationMetrics::of(&record, geometry, &self.run);
                self.seen.insert(metrics.evaluation_id);
                if selection.admits(&metrics) {
                    match &mut self.fittest {
                        None => playback.paint(&metrics, &record)?,
                        Some(fittest) => fittest.offer(metrics, record),
                    }
                }
            }
            RecordEvent::Generation(_)
            | RecordEvent::Checkpoint(_)
            | RecordEvent::Attempt(_)
            | RecordEvent::Model(_) => {}
        }
        Ok(())
    }
}

/// Reads `stream` to its end, handing each event to `take`; with `follow`
/// (a poll interval), a record still being written is read on as it grows
/// until its writer finishes it. How the record ended.
fn read_following(
    stream: &mut RecordStream,
    path: &Path,
    follow: Option<Duration>,
    take: &mut dyn FnMut(RecordEvent) -> Result<()>,
) -> Result<Completion> {
    let mut read_bytes = file_len(path);
    loop {
        for event in stream.by_ref() {
            take(event)?;
        }
        let completion = stream
            .end()
            .map_or(Completion::Finished, |end| end.completion.clone());
        let Some(poll) = follow else {
            return Ok(completion);
        };
        if !matches!(completion, Completion::Truncated { .. }) {
            return Ok(completion);
        }
        // Wait for the writer to add to the file, then read on from where
        // the reading stopped (not from the start: an hours-long run costs
        // the same per trial at its end as at its beginning).
        loop {
            std::thread::sleep(poll);
            let len = file_len(path);
            if len != read_bytes {
                read_bytes = len;
                break;
            }
        }
        if !stream.resume()? {
            return Ok(completion);
        }
    }
}

/// The file's length now (0 when it cannot be read).
fn file_len(path: &Path) -> u64 {
    std::fs::metadata(path).map_or(0, |m| m.len())
}

/// The chosen evaluations on their way to Rerun; the stream opens with the
/// first of them.
struct Playback<'a, F> {
    path: &'a Path,
    destination: &'a Destination,
    name: String,
    wall_clock: bool,
    robot: Option<(proto::RobotDescription, RobotGeometry)>,
    painter: Option<Painter>,
    evaluations: usize,
    steps: u64,
    progress: F,
    beside: Option<Beside>,
}

impl<F: FnMut(usize)> Playback<'_, F> {
    fn paint(&mut self, metrics: &EvaluationMetrics, record: &EvaluationRecord) -> Result<()> {
        let scene = match &self.beside {
            None => None,
            Some(beside) => match beside.evaluations.get(&record.evaluation.id) {
                None => None,
                Some(replay) => {
                    if genome_of(replay.genome.as_ref()) != genome_of(record.genome.as_ref()) {
                        return Err(ViewError::NotAReplay {
                            path: self.path.to_owned(),
                            beside: beside.path.clone(),
                            id: record.evaluation.id,
                        });
                    }
                    Some(on_timeline_of(record, replay))
                }
            },
        };
        // The robot in 3D: the record's own where it has poses, the
        // replay's beside it, none for a robot's record alone.
        let draws_robot = !self.wall_clock || self.beside.is_some();
        let painter = match &mut self.painter {
            Some(painter) => painter,
            None => {
                let (description, geometry) = self
                    .robot
                    .as_ref()
                    .ok_or_else(|| ViewError::NoRobot(self.path.to_owned()))?;
                self.painter.insert(Painter::new(
                    self.destination,
                    &self.name,
                    description,
                    geometry,
                    self.wall_clock,
                    draws_robot,
                )?)
            }
        };
        let scene = match (&scene, draws_robot) {
            (Some(scene), _) => Some(scene),
            (None, true) if self.beside.is_none() => Some(record),
            _ => None,
        };
        painter.trial(metrics, record, scene)?;
        self.evaluations += 1;
        self.steps += record.samples.len() as u64;
        (self.progress)(self.evaluations);
        Ok(())
    }
}

/// A recording stream with the robot it draws.
struct Painter {
    rec: RecordingStream,
    robot: proto::RobotDescription,
    geometry: RobotGeometry,
    wall_clock: bool,
}

fn f32x3(p: glam::DVec3) -> [f32; 3] {
    p.as_vec3().to_array()
}

impl Painter {
    /// Opens the stream with the default layout and logs what never changes.
    fn new(
        destination: &Destination,
        recording_name: &str,
        robot: &proto::RobotDescription,
        geometry: &RobotGeometry,
        wall_clock: bool,
        draws_robot: bool,
    ) -> Result<Painter> {
        // Active, not only the default: a viewer that is already running
        // (or starts before the layout arrives) would otherwise keep its
        // own automatic layout.
        let builder = RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_name(recording_name)
            .with_blueprint(blueprint::blueprint(wall_clock));
        let rec = match destination {
            Destination::Save(path) => builder.save(path)?,
            Destination::Spawn => builder.spawn()?,
            Destination::Connect(url) => builder.connect_grpc_opts(url.clone())?,
        };
        let painter = Painter {
            rec,
            robot: robot.clone(),
            geometry: geometry.clone(),
            wall_clock,
        };
        // A component logged static hides its temporal values, so what
        // changes is never logged here (the feet's colours come per step).
        if draws_robot {
            scene::statics(&painter)?;
        }
        lanes::statics(&painter)?;
        plots::statics(&painter)?;
        Ok(painter)
    }

    fn time(&self, log_times_ns: impl Iterator<Item = u64>) -> TimeColumn {
        let nanos = log_times_ns.map(|t| i64::try_from(t).unwrap_or(i64::MAX));
        if self.wall_clock {
            TimeColumn::new_timestamp_nanos_since_epoch(SIM_TIME, nanos)
        } else {
            TimeColumn::new_duration_nanos(SIM_TIME, nanos)
        }
    }

    /// Both timelines for rows at these log times of evaluation `evaluation`.
    fn timelines(&self, log_times_ns: &[u64], evaluation: u64) -> [TimeColumn; 2] {
        let id = i64::try_from(evaluation).unwrap_or(i64::MAX);
        [
            self.time(log_times_ns.iter().copied()),
            TimeColumn::new_sequence(EVALUATION, std::iter::repeat_n(id, log_times_ns.len())),
        ]
    }

    /// One evaluation, as columns; the robot in 3D as `scene` has it (the
    /// record itself, a replay of it on its timeline, or none).
    fn trial(
        &self,
        metrics: &EvaluationMetrics,
        record: &EvaluationRecord,
        scene: Option<&EvaluationRecord>,
    ) -> Result<()> {
        let sample_times: Vec<u64> = record.samples.iter().map(|s| s.log_time_ns).collect();
        let Some(&first_ns) = sample_times
            .first()
            .or(record.commands.first().map(|c| &c.log_time_ns))
        else {
            return Ok(());
        };
        let last_ns = sample_times.last().copied().unwrap_or(first_ns);
        plots::evaluation(self, metrics, record.genome.as_ref(), first_ns, last_ns)?;
        self.camera(metrics.evaluation_id, record)?;
        if !record.commands.is_empty() {
            lanes::valves(self, metrics.evaluation_id, &record.commands)?;
            plots::valve_bits(self, metrics.evaluation_id, &record.commands)?;
        }
        if record.samples.is_empty() {
            return Ok(());
        }
        lanes::contacts(self, metrics.evaluation_id, &record.samples)?;
        plots::extensions(self, metrics.evaluation_id, &record.samples)?;
        match scene {
            Some(scene) if !scene.samples.is_empty() => {
                scene::trial(self, metrics.evaluation_id, scene)?;
                if !std::ptr::eq(scene, record) {
                    scene::camera_marker(self, metrics.evaluation_id, record, scene)?;
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// A hardware evaluation's overhead images, each at the time it was
    /// taken, with the marker the tracker found in it.
    fn camera(&self, evaluation: u64, record: &EvaluationRecord) -> Result<()> {
        for (time_ns, image) in &record.images {
            let detection = record
                .markers
                .iter()
                .find(|m| m.image_unix_ns == *time_ns || m.image_unix_ns == 0);
            let nanos = i64::try_from(*time_ns).unwrap_or(i64::MAX);
            if self.wall_clock {
                self.rec.set_timestamp_nanos_since_epoch(SIM_TIME, nanos);
            } else {
                self.rec
                    .set_time(SIM_TIME, std::time::Duration::from_nanos(*time_ns));
            }
            self.rec
                .set_time_sequence(EVALUATION, i64::try_from(evaluation).unwrap_or(i64::MAX));
            let media = if image.format == "png" {
                rerun::components::MediaType::png()
            } else {
                rerun::components::MediaType::jpeg()
            };
            self.rec.log(
                "camera",
                &rerun::EncodedImage::from_file_contents(image.data.to_vec())
                    .with_media_type(media),
            )?;
            match detection.filter(|d| d.found) {
                Some(d) => self.rec.log(
                    "camera/marker",
                    &rerun::Points2D::new([(d.u_px as f32, d.v_px as f32)])
                        .with_radii([6.0])
                        .with_colors([rerun::Color::from_rgb(255, 255, 0)]),
                )?,
                None => self.rec.log("camera/marker", &rerun::Clear::flat())?,
            }
        }
        self.rec.reset_time();
        Ok(())
    }

    /// Delivers everything: to the end of the file, or to the viewer within
    /// `timeout`.
    fn finish(self, destination: &Destination, timeout: Duration) -> Result<()> {
        match destination {
            Destination::Save(_) => self.rec.flush_blocking()?,
            Destination::Spawn | Destination::Connect(_) => {
                if let Err(err) = self.rec.flush_with_timeout(timeout) {
                    // Dropping the stream would wait for the unreachable viewer
                    // for ever; the process is about to end anyway.
                    std::mem::forget(self.rec);
                    return Err(match err {
                        rerun::sink::SinkFlushError::Timeout => ViewError::Timeout(timeout),
                        err => ViewError::Flush(err),
                    });
                }
            }
        }
        Ok(())
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
