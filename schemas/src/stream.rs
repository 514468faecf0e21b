//! One pass over a record: [`RecordStream`] yields the robot, each complete
//! evaluation (its genome, valve commands and samples with their poses) as
//! its `/evaluation` arrives, each generation and each checkpoint, holding
//! only the evaluations still open.
//!
//! Everything that reads records is built on it (`Recording`, `analyze`'s
//! metrics, export and view, `evolve best` and resume), so the rules live
//! here once: the first message is `/run`, a newer schema is refused, a
//! sample's poses are the `/tf` at its log time, and the per-step messages
//! of an evaluation whose `/evaluation` never came (a killed writer) are
//! dropped. Damage after `/run` (a chunk whose CRC does not match, bytes that
//! do not decode, a message that breaks the contract) ends the stream like
//! a cut does: everything before it is yielded, and [`StreamEnd`] says what
//! was found and where.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use prost::Message;

use crate::contract::{RUN_METADATA_NAME, RobotGeometry, SCHEMA_VERSION, StepSample, Topic};
use crate::reader::{Completion, RawMessage, ReadError, RecordReader};
use crate::{contract, proto};

/// What a [`RecordStream`] decodes besides the evaluations, generations
/// and checkpoints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamOptions {
    /// The per-step messages: `/valves` and `/sensors`.
    pub steps: bool,
    /// With the steps, which bodies' poses to read from `/tf`.
    pub poses: PoseSet,
    /// A hardware record's camera images (`/camera/image`); their marker
    /// detections are always read.
    pub images: bool,
}

/// The bodies whose poses a [`RecordStream`] reads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum PoseSet {
    /// None.
    #[default]
    None,
    /// The sections and the bodies the feet, actuator anchors and marker
    /// are fixed in ([`RobotGeometry::parts`]): all that places the robot's
    /// feet, actuators, marker and support polygon. A `/tf` lists 27 bodies;
    /// the others are skipped undecoded.
    Parts,
    /// Every body.
    Every,
}

impl StreamOptions {
    /// Evaluations, generations and checkpoints only.
    pub const SUMMARY: StreamOptions = StreamOptions {
        steps: false,
        poses: PoseSet::None,
        images: false,
    };
    /// With valve commands and samples.
    pub const STEPS: StreamOptions = StreamOptions {
        steps: true,
        poses: PoseSet::None,
        images: false,
    };
    /// With valve commands, samples and the poses of the robot's parts.
    pub const PARTS: StreamOptions = StreamOptions {
        steps: true,
        poses: PoseSet::Parts,
        images: false,
    };
    /// The same, with the camera images.
    pub const fn with_images(self) -> StreamOptions {
        StreamOptions {
            images: true,
            ..self
        }
    }

    /// With valve commands, samples and every body's pose.
    pub const ALL: StreamOptions = StreamOptions {
        steps: true,
        poses: PoseSet::Every,
        images: false,
    };
}

/// A valve command with its log time.
#[derive(Debug, Clone, PartialEq)]
pub struct StampedCommand {
    pub log_time_ns: u64,
    pub command: proto::ValveCommand,
}

/// A sample with its log time.
#[derive(Debug, Clone, PartialEq)]
pub struct StampedSample {
    pub log_time_ns: u64,
    pub sample: StepSample,
}

/// One complete evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationRecord {
    pub evaluation: proto::Evaluation,
    /// Log time of its `/evaluation`.
    pub log_time_ns: u64,
    /// Its `/genome`, where the record has it.
    pub genome: Option<proto::Genome>,
    /// Its `/valves`, in record order (with [`StreamOptions::steps`]).
    pub commands: Vec<StampedCommand>,
    /// Its `/sensors`, in record order, each with the poses of its `/tf`
    /// (with [`StreamOptions::poses`]).
    pub samples: Vec<StampedSample>,
    /// Hardware: the marker found in each camera image of it and of its
    /// failed attempts, in record order.
    pub markers: Vec<proto::MarkerDetection>,
    /// Hardware: those images with their log times (with
    /// [`StreamOptions::images`]), each the image of the marker detection
    /// with the same `image_unix_ns`.
    pub images: Vec<(u64, foxglove::messages::CompressedImage)>,
}

/// What a record holds, in record order.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordEvent {
    /// `/robot`: the robot as built.
    Robot(proto::RobotDescription),
    /// An evaluation, once its `/evaluation` is read.
    Evaluation(Box<EvaluationRecord>),
    /// `/generation`.
    Generation(proto::Generation),
    /// `/checkpoint`.
    Checkpoint(proto::Checkpoint),
    /// `/attempt`: a hardware trial that gave no fitness.
    Attempt(proto::FailedAttempt),
    /// `/model`: a model-assisted run's choice of its next trial.
    Model(Box<proto::ModelStep>),
}

/// How the stream ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamEnd {
    pub completion: Completion,
    /// Messages read per topic name, including those not decoded.
    pub message_counts: BTreeMap<String, u64>,
    pub bytes_read: u64,
    /// Per-step messages of evaluations whose `/evaluation` never came:
    /// the tail of a trial cut off by a kill (counted with
    /// [`StreamOptions::steps`]).
    pub dropped_step_messages: u64,
    /// Every metadata record read, by name (the last of a name counts).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

impl StreamEnd {
    /// The run's wall-clock time, where the record says it.
    pub fn timing(&self) -> Option<crate::contract::RunTiming> {
        self.metadata
            .get(crate::contract::TIMING_METADATA_NAME)
            .and_then(crate::contract::RunTiming::from_metadata)
    }
}

/// An evaluation whose `/evaluation` has not come yet.
#[derive(Debug, Default)]
struct Open {
    commands: Vec<StampedCommand>,
    samples: Vec<StampedSample>,
    markers: Vec<proto::MarkerDetection>,
    images: Vec<(u64, foxglove::messages::CompressedImage)>,
}

/// Reads a record in one pass; see the module documentation.
#[derive(Debug)]
pub struct RecordStream {
    path: PathBuf,
    reader: RecordReader,
    options: StreamOptions,
    run: proto::Run,
    metadata: BTreeMap<String, String>,
    geometry: Option<RobotGeometry>,
    /// The bodies whose poses are read, in `/robot` order.
    wanted_poses: Vec<usize>,
    genomes: HashMap<u64, proto::Genome>,
    open: HashMap<u64, Open>,
    /// The last sample, waiting for the `/tf` of its log time.
    awaiting_poses: Option<(u64, u64)>,
    /// The last camera image, waiting for its `/camera/marker`.
    awaiting_marker: Option<(u64, foxglove::messages::CompressedImage)>,
    end: Option<StreamEnd>,
}

impl RecordStream {
    /// Opens a record and reads up to its `/run`, which must be its first
    /// message.
    pub fn open(path: &Path, options: StreamOptions) -> Result<RecordStream, ReadError> {
        RecordStream::from_reader(path, RecordReader::open(path)?, options)
    }

    /// The same over a reader already open (a record in memory, say);
    /// `path` names it in errors.
    pub fn from_reader(
        path: &Path,
        mut reader: RecordReader,
        options: StreamOptions,
    ) -> Result<RecordStream, ReadError> {
        let not_nonaped = |why: String| ReadError::NotNonaped {
            path: path.to_owned(),
            why,
        };
        let Some(first) = reader.next_message()? else {
            return Err(not_nonaped("no /run message".to_owned()));
        };
        if first.contract_topic() != Some(Topic::Run) {
            return Err(not_nonaped(format!(
                "its first message is on {}, not /run",
                first.topic()
            )));
        }
        let run = proto::Run::decode(first.data.clone()).map_err(|source| ReadError::Decode {
            path: path.to_owned(),
            topic: first.topic().to_owned(),
            schema: first.schema_name().to_owned(),
            source,
        })?;
        if run.schema_version > SCHEMA_VERSION {
            return Err(ReadError::NewerSchema {
                path: path.to_owned(),
                found: run.schema_version,
                supported: SCHEMA_VERSION,
            });
        }
        let metadata = reader
            .metadata()
            .get(RUN_METADATA_NAME)
            .cloned()
            .unwrap_or_default();
        Ok(RecordStream {
            path: path.to_owned(),
            reader,
            options,
            run,
            metadata,
            geometry: None,
            wanted_poses: Vec::new(),
            genomes: HashMap::new(),
            open: HashMap::new(),
            awaiting_poses: None,
            awaiting_marker: None,
            end: None,
        })
    }

    /// The record's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The record's `/run`.
    pub fn run(&self) -> &proto::Run {
        &self.run
    }

    /// The `nonaped.run` metadata record.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Bytes read from the file so far, for progress.
    pub fn bytes_read(&self) -> u64 {
        self.reader.bytes_read()
    }

    /// How the stream ended; `None` until it has.
    pub fn end(&self) -> Option<&StreamEnd> {
        self.end.as_ref()
    }

    /// Reads what is left (discarding it) and says how the record ended.
    pub fn into_end(mut self) -> StreamEnd {
        while self.next().is_some() {}
        self.end.take().unwrap_or_else(|| StreamEnd {
            completion: Completion::Truncated { offset: 0 },
            message_counts: BTreeMap::new(),
            bytes_read: 0,
            dropped_step_messages: 0,
            metadata: BTreeMap::new(),
        })
    }

    /// Reads on in a record still being written, once the stream has come
    /// to its end as it was (`Completion::Truncated`): the evaluations not
    /// yet whole stay open, and the reader goes on from the last whole
    /// record, so following a record costs the bytes it grows by, not its
    /// length. `Ok(false)` when there is nothing to read on from (finished,
    /// damaged).
    pub fn resume(&mut self) -> Result<bool, ReadError> {
        if !matches!(
            self.end.as_ref().map(|e| &e.completion),
            Some(Completion::Truncated { .. })
        ) {
            return Ok(false);
        }
        if !self.reader.resume()? {
            return Ok(false);
        }
        self.end = None;
        Ok(true)
    }

    /// Bytes read from the file in all, resumed readers included.
    pub fn total_bytes_read(&self) -> u64 {
        self.reader.total_bytes_read()
    }

    fn finish(&mut self, completion: Completion) {
        let dropped = self
            .open
            .values()
            .map(|open| (open.commands.len() + open.samples.len()) as u64)
            .sum();
        // A record cut where a writer is still at work: what is open stays
        // open for `resume`; the count of what would be dropped is given.
        if !matches!(completion, Completion::Truncated { .. }) {
            self.open.clear();
            self.genomes.clear();
        }
        self.end = Some(StreamEnd {
            completion,
            message_counts: self.reader.message_counts(),
            bytes_read: self.reader.bytes_read(),
            dropped_step_messages: dropped,
            metadata: self.reader.metadata().clone(),
        });
    }

    /// Damage found where the reader has got to.
    fn damaged(&self, what: String) -> Completion {
        Completion::Damaged {
            offset: self.reader.block_offset(),
            what,
        }
    }

    fn decode<M: Message + Default>(&self, message: &RawMessage) -> Result<M, Completion> {
        M::decode(message.data.clone()).map_err(|err| {
            self.damaged(format!(
                "cannot decode a {} message on {}: {err}",
                message.schema_name(),
                message.topic()
            ))
        })
    }

    /// Takes in one message; an event when it completes one, the damage
    /// when it breaks the record.
    fn take(&mut self, message: RawMessage) -> Result<Option<RecordEvent>, Completion> {
        let Some(topic) = message.contract_topic() else {
            return Ok(None);
        };
        let steps = self.options.steps;
        match topic {
            Topic::Robot => return self.take_robot(&message).map(Some),
            Topic::Genome => {
                let genome: proto::Genome = self.decode(&message)?;
                self.genomes.insert(genome.id, genome);
            }
            Topic::Valves if steps => self.take_command(&message)?,
            Topic::Sensors if steps => self.take_sample(&message)?,
            Topic::Tf if steps && self.options.poses != PoseSet::None => {
                self.take_poses(&message)?
            }
            Topic::Evaluation => return self.take_evaluation(&message).map(Some),
            Topic::CameraImage if self.options.images => {
                let image = self.decode(&message)?;
                self.awaiting_marker = Some((message.log_time_ns, image));
            }
            Topic::CameraMarker => {
                let marker: proto::MarkerDetection = self.decode(&message)?;
                let open = self.open.entry(marker.evaluation_id).or_default();
                if let Some((time_ns, image)) = self.awaiting_marker.take() {
                    open.images.push((time_ns, image));
                }
                open.markers.push(marker);
            }
            Topic::Attempt => return Ok(Some(RecordEvent::Attempt(self.decode(&message)?))),
            Topic::Model => return Ok(Some(RecordEvent::Model(Box::new(self.decode(&message)?)))),
            Topic::Generation => return Ok(Some(RecordEvent::Generation(self.decode(&message)?))),
            Topic::Checkpoint => return Ok(Some(RecordEvent::Checkpoint(self.decode(&message)?))),
            Topic::Run
            | Topic::Valves
            | Topic::Sensors
            | Topic::Tf
            | Topic::RobotDescription
            | Topic::RobotPoints
            | Topic::CameraImage => {}
        }
        Ok(None)
    }

    /// `/robot`: the robot's description, and from it the poses wanted.
    fn take_robot(&mut self, message: &RawMessage) -> Result<RecordEvent, Completion> {
        let robot: proto::RobotDescription = self.decode(message)?;
        let geometry = RobotGeometry::new(&robot);
        self.wanted_poses = match self.options.poses {
            PoseSet::None => Vec::new(),
            PoseSet::Parts => geometry.parts().to_vec(),
            PoseSet::Every => (0..robot.bodies.len()).collect(),
        };
        self.geometry = Some(geometry);
        Ok(RecordEvent::Robot(robot))
    }

    /// `/valves`: a command of its evaluation's.
    fn take_command(&mut self, message: &RawMessage) -> Result<(), Completion> {
        let command: proto::ValveCommand = self.decode(message)?;
        self.open
            .entry(command.evaluation_id)
            .or_default()
            .commands
            .push(StampedCommand {
                log_time_ns: message.log_time_ns,
                command,
            });
        Ok(())
    }

    /// `/sensors`: a sample of its evaluation's, its poses to come on `/tf`.
    fn take_sample(&mut self, message: &RawMessage) -> Result<(), Completion> {
        let sensors: proto::SensorSample = self.decode(message)?;
        let sample =
            StepSample::from_message(&sensors).map_err(|err| self.damaged(err.to_string()))?;
        self.open
            .entry(sensors.evaluation_id)
            .or_default()
            .samples
            .push(StampedSample {
                log_time_ns: message.log_time_ns,
                sample,
            });
        self.awaiting_poses = Some((sensors.evaluation_id, message.log_time_ns));
        Ok(())
    }

    /// `/evaluation`: the evaluation with everything of it read before.
    fn take_evaluation(&mut self, message: &RawMessage) -> Result<RecordEvent, Completion> {
        let evaluation: proto::Evaluation = self.decode(message)?;
        let open = self.open.remove(&evaluation.id).unwrap_or_default();
        let genome = self.genomes.remove(&evaluation.genome_id);
        Ok(RecordEvent::Evaluation(Box::new(EvaluationRecord {
            evaluation,
            log_time_ns: message.log_time_ns,
            genome,
            commands: open.commands,
            samples: open.samples,
            markers: open.markers,
            images: open.images,
        })))
    }

    /// A `/tf` gives its poses to the sample of the same log time.
    fn take_poses(&mut self, message: &RawMessage) -> Result<(), Completion> {
        let Some((evaluation_id, log_time_ns)) = self.awaiting_poses.take() else {
            return Ok(());
        };
        let Some(geometry) = self.geometry.as_ref() else {
            return Ok(());
        };
        if log_time_ns != message.log_time_ns {
            return Ok(());
        }
        let poses =
            contract::decode_poses(message.data.clone(), geometry.frames(), &self.wanted_poses)
                .map_err(|err| {
                    self.damaged(format!(
                        "cannot decode a foxglove.FrameTransforms on /tf: {err}"
                    ))
                })?;
        if let (Some(poses), Some(last)) = (
            poses,
            self.open
                .get_mut(&evaluation_id)
                .and_then(|open| open.samples.last_mut()),
        ) {
            last.sample.body_poses = poses;
        }
        Ok(())
    }
}

impl Iterator for RecordStream {
    type Item = RecordEvent;

    fn next(&mut self) -> Option<RecordEvent> {
        while self.end.is_none() {
            let message = match self.reader.next_message() {
                Ok(Some(message)) => message,
                Ok(None) => {
                    let completion =
                        self.reader
                            .completion()
                            .cloned()
                            .unwrap_or(Completion::Truncated {
                                offset: self.reader.bytes_read(),
                            });
                    self.finish(completion);
                    return None;
                }
                Err(err) => {
                    let offset = match &err {
                        ReadError::Corrupt { offset, .. } => *offset,
                        _ => self.reader.block_offset(),
                    };
                    self.finish(Completion::Damaged {
                        offset,
                        what: error_chain(&err),
                    });
                    return None;
                }
            };
            match self.take(message) {
                Ok(Some(event)) => return Some(event),
                Ok(None) => {}
                Err(damage) => {
                    self.finish(damage);
                    return None;
                }
            }
        }
        None
    }
}

/// An error with its causes, as one line.
fn error_chain(err: &dyn std::error::Error) -> String {
    let mut text = err.to_string();
    let mut source = err.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}
