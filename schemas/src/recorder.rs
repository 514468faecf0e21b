//! The MCAP writer of a run: chunked, zstd-compressed, fully indexed when
//! finished, with each channel's FileDescriptorSet embedded as its schema.
//!
//! Besides raw messages it writes the record contract's entries: the run,
//! the robot as built, an evaluation (its genome, the valve commands and
//! samples of every step, its outcome), a generation and a checkpoint.
//!
//! Crash safety: [`Recorder::flush`] closes the open chunk, flushes the
//! file and (for a record on disk) waits until its bytes are on the disk
//! (`fdatasync`), so that everything written before it can be read back
//! after a kill or a power cut (see [`crate::RecordStream`]); every
//! evaluation ends with a flush.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use crate::contract::StepSample;
use crate::contract::{
    CONTROL_STEP_NS, CameraShot, PoseGrid, RobotGeometry, TRIAL_NS, Topic, TrialEvidence,
    TrialFailure, TrialResult, ValveSchedule, urdf,
};
use crate::proto;

/// zstd's level for the chunks (measured on real records: docs/record.md,
/// "The file" and "Size").
const ZSTD_LEVEL: u32 = 1;

/// Chunks are closed at this size even between flushes.
const CHUNK_SIZE_BYTES: u64 = 4 << 20;

/// Errors of writing a record.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path} already exists (pass --force to overwrite it)")]
    Exists { path: PathBuf },
    #[error("{path} is being written by another process (an evolve still running?)")]
    Busy { path: PathBuf },
    #[error("cannot create {path}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing the record failed")]
    Mcap(#[from] mcap::McapError),
    #[error("writing the record failed")]
    Io(#[from] std::io::Error),
    #[error("cannot encode a message on {topic}")]
    Encode {
        topic: &'static str,
        source: prost::EncodeError,
    },
    #[error("the record is already finished")]
    Finished,
    #[error("an evaluation with poses needs the robot's description (/robot) before it")]
    NoRobot,
    #[error("cannot copy a message on {topic}: it is not a topic of the record contract")]
    Foreign { topic: String },
    #[error("cannot copy the record's /robot")]
    CopyRobot(#[source] prost::DecodeError),
    #[error("cannot copy the record's /run")]
    CopyRun(#[source] prost::DecodeError),
}

/// What was written, returned by [`Recorder::finish`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Messages written per topic.
    pub messages: BTreeMap<Topic, u64>,
    /// Bytes of the finished file.
    pub bytes: u64,
    /// Times the file was synced to disk, and the time that took.
    pub syncs: u64,
    pub sync_ns: u64,
}

/// One evaluation, as [`Recorder::write_evaluation`] puts it on the record.
#[derive(Debug, Clone, Copy)]
pub struct EvaluationEntry<'a> {
    /// Log time of its start (its `/genome`).
    pub start_ns: u64,
    pub evaluation_id: u64,
    /// Its `/genome` message, with id, generation, slot and lineage; the
    /// evaluation takes generation and slot from it.
    pub genome: &'a proto::Genome,
    /// The valve words of its steps.
    pub schedule: &'a ValveSchedule,
    /// What the robot reported.
    pub result: &'a TrialResult,
    /// Which attempt at the evaluation this was (1 unless a hardware trial
    /// failed before it), for its camera messages.
    pub attempt: u32,
}

/// A failed attempt at an evaluation, as [`Recorder::write_attempt`] puts it
/// on the record.
#[derive(Debug, Clone, Copy)]
pub struct AttemptEntry<'a> {
    pub log_time_ns: u64,
    /// The id the evaluation will have once an attempt succeeds.
    pub evaluation_id: u64,
    /// The `/genome` it was an attempt at (generation and slot).
    pub genome: &'a proto::Genome,
    /// 1 for the first attempt.
    pub attempt: u32,
    pub failure: &'a TrialFailure,
    /// It will be tried again.
    pub retried: bool,
}

/// Registers `topic`'s schema and channel.
fn add_channel<W: Write + Seek>(
    writer: &mut mcap::Writer<W>,
    topic: Topic,
) -> Result<u16, RecordError> {
    let schema_id = writer.add_schema(
        topic.schema_name(),
        topic.schema_encoding(),
        &topic.schema_data(),
    )?;
    Ok(writer.add_channel(
        schema_id,
        topic.name(),
        topic.message_encoding(),
        &BTreeMap::new(),
    )?)
}

/// Writes a Nonaped record.
pub struct Recorder<W: Write + Seek> {
    writer: Option<mcap::Writer<W>>,
    channel_ids: BTreeMap<Topic, u16>,
    sequences: BTreeMap<Topic, u32>,
    stats: RecorderStats,
    buffer: Vec<u8>,
    /// The robot of the last `/robot`: frame names and foot positions.
    geometry: Option<RobotGeometry>,
    /// The grid of `/tf` and `/robot/points`, as the record's `/run` says
    /// (exact until one is written or copied).
    pose_grid: PoseGrid,
    /// The file, to sync at each flush (records on disk).
    sync: Option<File>,
    /// The last message's log time.
    last_log_ns: u64,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Recorder<BufWriter<File>> {
    /// Creates the record at `path`; refuses an existing file unless
    /// `overwrite`, and a file another recorder is writing (each holds an
    /// exclusive lock on its file while it is open).
    ///
    /// `metadata` goes into the `nonaped.run` Metadata record (configuration,
    /// seed, software version, robot kind).
    pub fn create(
        path: &Path,
        overwrite: bool,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let mut options = OpenOptions::new();
        options.write(true);
        if overwrite {
            // Truncated once it is ours (below), not before.
            options.create(true).truncate(false);
        } else {
            options.create_new(true);
        }
        let file = options.open(path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                RecordError::Exists {
                    path: path.to_owned(),
                }
            } else {
                RecordError::Create {
                    path: path.to_owned(),
                    source,
                }
            }
        })?;
        let create = |source| RecordError::Create {
            path: path.to_owned(),
            source,
        };
        // One writer at a time: the lock lasts as long as the file is open.
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(RecordError::Busy {
                    path: path.to_owned(),
                });
            }
            Err(std::fs::TryLockError::Error(source)) => return Err(create(source)),
        }
        if overwrite {
            file.set_len(0).map_err(create)?;
        }
        let sync = file.try_clone().map_err(create)?;
        let mut recorder = Recorder::new(BufWriter::with_capacity(1 << 20, file), metadata)?;
        recorder.sync = Some(sync);
        Ok(recorder)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a record on `sink`: header, schemas, channels and the metadata record.
    pub fn new(sink: W, metadata: &BTreeMap<String, String>) -> Result<Self, RecordError> {
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            // In the writing thread: a chunk is an evaluation (about 0.7 MB),
            // which zstd's worker pool (one per core, started again for each
            // chunk) only slows, and a study's runs have the cores already.
            .compression_threads(0)
            .compression_level(ZSTD_LEVEL)
            .profile("")
            .library(format!("nonaped-schemas {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(sink)?;
        let mut channel_ids = BTreeMap::new();
        for topic in Topic::ALL.into_iter().filter(|t| !t.hardware_only()) {
            channel_ids.insert(topic, add_channel(&mut writer, topic)?);
        }
        writer.write_metadata(&mcap::records::Metadata {
            name: crate::contract::RUN_METADATA_NAME.to_owned(),
            metadata: metadata.clone(),
        })?;
        Ok(Recorder {
            writer: Some(writer),
            channel_ids,
            sequences: BTreeMap::new(),
            stats: RecorderStats::default(),
            buffer: Vec::with_capacity(4096),
            geometry: None,
            pose_grid: PoseGrid::Exact,
            sync: None,
            last_log_ns: 0,
        })
    }

    /// Writes one protobuf message on `topic` at `log_time_ns` (also its
    /// publish time; never before the last message's).
    pub fn write<M: prost::Message>(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        message: &M,
    ) -> Result<(), RecordError> {
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        message
            .encode(&mut buffer)
            .map_err(|source| RecordError::Encode {
                topic: topic.name(),
                source,
            })?;
        let result = self.write_encoded(topic, log_time_ns, &buffer);
        self.buffer = buffer;
        result
    }

    /// Writes one message already in `topic`'s message encoding.
    pub fn write_encoded(
        &mut self,
        topic: Topic,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let writer = self.writer.as_mut().ok_or(RecordError::Finished)?;
        // Log times never go back (docs/record.md, "Time"): a time before
        // the last message's (a robot's clock stepped back) is written as
        // that one's; the message's own fields keep the times as measured.
        let log_time_ns = log_time_ns.max(self.last_log_ns);
        self.last_log_ns = log_time_ns;
        let channel_id = match self.channel_ids.get(&topic) {
            Some(&id) => id,
            None => {
                let id = add_channel(writer, topic)?;
                self.channel_ids.insert(topic, id);
                id
            }
        };
        let sequence = self.sequences.entry(topic).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            data,
        )?;
        *self.stats.messages.entry(topic).or_insert(0) += 1;
        Ok(())
    }

    /// The run, first: `/run`.
    ///
    /// The poses and points of the evaluations after it are kept on the
    /// grid its `pose_grid_bits` declares.
    pub fn write_run(&mut self, run: &proto::Run) -> Result<(), RecordError> {
        self.write(Topic::Run, 0, run)?;
        self.pose_grid = PoseGrid::from_bits(run.pose_grid_bits);
        Ok(())
    }

    /// The robot as built: `/robot` and its URDF on `/robot_description`.
    /// The evaluations after it name their poses by its bodies.
    pub fn write_robot(
        &mut self,
        log_time_ns: u64,
        robot: &proto::RobotDescription,
    ) -> Result<(), RecordError> {
        self.write(Topic::Robot, log_time_ns, robot)?;
        self.write_encoded(
            Topic::RobotDescription,
            log_time_ns,
            &urdf::ros2_string_cdr(&urdf::urdf(robot)),
        )?;
        self.geometry = Some(RobotGeometry::new(robot));
        Ok(())
    }

    /// One evaluation (docs/record.md, "Time"): its genome, then per step
    /// the valve command at the step's start and the sample (with its poses
    /// and points, where the robot reported poses) at its end, then the
    /// `/evaluation` of what the robot reported, which it returns. Flushes,
    /// so that the evaluation survives a kill.
    pub fn write_evaluation(
        &mut self,
        entry: &EvaluationEntry<'_>,
    ) -> Result<proto::Evaluation, RecordError> {
        let evaluation_id = entry.evaluation_id;
        self.write(Topic::Genome, entry.start_ns, entry.genome)?;
        let (samples, evidence) = match entry.result {
            Ok(trial) => (&trial.samples[..], trial.evidence.as_deref()),
            Err(failure) => (&[][..], failure.evidence.as_deref()),
        };
        // Steps at the robot's own times where it reported them (hardware).
        let start_ns = evidence.map_or(entry.start_ns, |e| e.start_unix_ns);
        let robot_times = evidence.map(|e| robot_step_times(samples, start_ns, e.end_unix_ns));
        let phase = proto::CameraPhase::Before as i32;
        self.write_camera(evidence, evaluation_id, entry.attempt, |shot| {
            shot.detection.phase == phase
        })?;
        // The marker followed during the trial, each at its time among the
        // steps'.
        let mut track = evidence.map_or(&[][..], |e| &e.track[..]).iter().peekable();
        for (step, &scheduled) in entry.schedule.steps().iter().enumerate() {
            let sample = samples.get(step);
            let step = step as u32;
            let command_ns = u64::from(step) * CONTROL_STEP_NS;
            let applied = sample.and_then(|s| s.applied_valves);
            let times = robot_times.as_ref().and_then(|t| t.get(step as usize));
            let command_log_ns = times.map_or(start_ns + command_ns, |&(valves, _)| valves);
            while let Some(point) = track.next_if(|p| p.image_unix_ns <= command_log_ns) {
                self.write_track_point(point, evaluation_id, entry.attempt)?;
            }
            self.write(
                Topic::Valves,
                command_log_ns,
                &proto::ValveCommand {
                    evaluation_id,
                    step,
                    valves: applied.unwrap_or(scheduled),
                    time_ns: command_ns,
                    applied: applied.is_some(),
                },
            )?;
            let Some(sample) = sample else {
                continue;
            };
            let sample_ns = times.map_or(start_ns + sample.time_ns, |&(_, sensors)| sensors);
            self.write(Topic::Sensors, sample_ns, &sample.to_message(evaluation_id))?;
            if sample.body_poses.is_empty() {
                continue;
            }
            let geometry = self.geometry.as_ref().ok_or(RecordError::NoRobot)?;
            let transforms = crate::contract::transforms_message(
                geometry.frames(),
                &sample.body_poses,
                self.pose_grid,
                sample_ns,
            );
            let points = geometry.points_message(sample, self.pose_grid, sample_ns);
            self.write(Topic::Tf, sample_ns, &transforms)?;
            if let Some(points) = points {
                self.write(Topic::RobotPoints, sample_ns, &points)?;
            }
        }
        for point in track {
            self.write_track_point(point, evaluation_id, entry.attempt)?;
        }
        self.write_camera(evidence, evaluation_id, entry.attempt, |shot| {
            shot.detection.phase != phase
        })?;
        let evaluation =
            crate::contract::evaluation_message(evaluation_id, entry.genome, entry.result);
        let end_ns = evidence.map_or(start_ns + TRIAL_NS, |e| e.finish_unix_ns);
        self.write(Topic::Evaluation, end_ns, &evaluation)?;
        self.flush()?;
        Ok(evaluation)
    }

    /// A hardware trial that gave no fitness (docs/record.md, "`/attempt`"):
    /// its camera images and markers, then its `/attempt`. Flushes.
    pub fn write_attempt(&mut self, attempt: &AttemptEntry<'_>) -> Result<(), RecordError> {
        let failure = attempt.failure;
        let evidence = failure.evidence.as_deref();
        self.write_camera(evidence, attempt.evaluation_id, attempt.attempt, |_| true)?;
        let message = proto::FailedAttempt {
            evaluation_id: attempt.evaluation_id,
            generation: attempt.genome.generation,
            slot: attempt.genome.slot,
            attempt: attempt.attempt,
            reason: failure.error.clone(),
            steps: failure.steps,
            start_unix_ns: evidence.map_or(0, |e| e.begin_unix_ns),
            end_unix_ns: evidence.map_or(0, |e| e.finish_unix_ns),
            retried: attempt.retried,
            fitness_kind: failure.kind as i32,
            skipped_steps: evidence.map_or(0, |e| e.skipped_steps),
            max_lateness_ns: evidence.map_or(0, |e| e.max_lateness_ns),
        };
        self.write(Topic::Attempt, attempt.log_time_ns, &message)?;
        self.flush()
    }

    /// The camera shots of `evidence` that `select` picks: each image on
    /// `/camera/image` and its detection on `/camera/marker`, at the time
    /// the image was taken.
    fn write_camera(
        &mut self,
        evidence: Option<&TrialEvidence>,
        evaluation_id: u64,
        attempt: u32,
        select: impl Fn(&CameraShot) -> bool,
    ) -> Result<(), RecordError> {
        for shot in evidence
            .iter()
            .flat_map(|e| &e.camera)
            .filter(|s| select(s))
        {
            let time_ns = shot.detection.image_unix_ns;
            self.write(Topic::CameraImage, time_ns, &shot.image)?;
            let detection = proto::MarkerDetection {
                evaluation_id,
                attempt,
                ..shot.detection.clone()
            };
            self.write(Topic::CameraMarker, time_ns, &detection)?;
        }
        Ok(())
    }

    /// A marker followed during a trial, on `/camera/marker` at its time.
    fn write_track_point(
        &mut self,
        point: &proto::MarkerDetection,
        evaluation_id: u64,
        attempt: u32,
    ) -> Result<(), RecordError> {
        let detection = proto::MarkerDetection {
            evaluation_id,
            attempt,
            ..point.clone()
        };
        self.write(Topic::CameraMarker, point.image_unix_ns, &detection)
    }

    /// Copies a message of another record of the contract as it is (the
    /// rest of a run continues it): same topic, log time and bytes. A
    /// `/robot` also names the poses of the evaluations written after it.
    pub fn copy(&mut self, message: &crate::RawMessage) -> Result<(), RecordError> {
        let Some(topic) = message.contract_topic() else {
            return Err(RecordError::Foreign {
                topic: message.topic().to_owned(),
            });
        };
        if topic == Topic::Robot {
            let robot = <proto::RobotDescription as prost::Message>::decode(message.data.clone())
                .map_err(RecordError::CopyRobot)?;
            self.geometry = Some(RobotGeometry::new(&robot));
        }
        if topic == Topic::Run {
            let run = <proto::Run as prost::Message>::decode(message.data.clone())
                .map_err(RecordError::CopyRun)?;
            self.pose_grid = PoseGrid::from_bits(run.pose_grid_bits);
        }
        self.write_encoded(topic, message.log_time_ns, &message.data)
    }

    /// True once the record holds a `/robot` (written or copied).
    pub fn has_robot(&self) -> bool {
        self.geometry.is_some()
    }

    /// Whether [`Recorder::flush`] syncs the file to disk (the default for a
    /// record [`Recorder::create`]d on disk). Without, a kill still loses
    /// nothing flushed, a power cut may.
    pub fn set_sync(&mut self, sync: bool) {
        if !sync {
            self.sync = None;
        }
    }

    /// Closes the open chunk, flushes the sink and syncs the file: everything
    /// written so far survives a kill and a power cut.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.as_mut().ok_or(RecordError::Finished)?.flush()?;
        if let Some(file) = &self.sync {
            let started = std::time::Instant::now();
            file.sync_data()?;
            self.stats.syncs += 1;
            self.stats.sync_ns += started.elapsed().as_nanos() as u64;
        }
        Ok(())
    }

    /// Messages written so far per topic.
    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    /// Writes a metadata record (besides the run's, which [`Recorder::new`]
    /// writes), such as [`crate::contract::TIMING_METADATA_NAME`]'s.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<(), RecordError> {
        let writer = self.writer.as_mut().ok_or(RecordError::Finished)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: name.to_owned(),
            metadata: metadata.clone(),
        })?;
        Ok(())
    }

    /// Writes the summary, indexes and footer, and returns the sink.
    pub fn finish(mut self) -> Result<(W, RecorderStats), RecordError> {
        let mut writer = self.writer.take().ok_or(RecordError::Finished)?;
        writer.finish()?;
        let mut sink = writer.into_inner();
        sink.flush()?;
        if let Some(file) = &self.sync {
            file.sync_all()?;
        }
        self.stats.bytes = sink.stream_position()?;
        Ok((sink, std::mem::take(&mut self.stats)))
    }
}

/// A hardware trial's log times, per step: `/valves` when the robot applied
/// the word, `/sensors` when it read the step's contacts (as it applied the
/// next word, or the next it applied after a skip; the last step's as it
/// retracted, at `end_ns`). A skipped step (nothing applied) takes the time
/// before it; none goes back. The step-0 deadline `start_ns` is the floor.
fn robot_step_times(samples: &[StepSample], start_ns: u64, end_ns: u64) -> Vec<(u64, u64)> {
    let applied: Vec<Option<u64>> = samples
        .iter()
        .map(|s| s.timing.map(|t| t.applied_unix_ns).filter(|&t| t > 0))
        .collect();
    let mut last = start_ns;
    let mut times = Vec::with_capacity(samples.len());
    for (k, sample) in samples.iter().enumerate() {
        let valves = applied[k].unwrap_or(last).max(last);
        let read = match applied[k + 1..].iter().flatten().next() {
            Some(&next) => next,
            None if end_ns > 0 => end_ns,
            None => start_ns + sample.time_ns,
        };
        let sensors = read.max(valves);
        times.push((valves, sensors));
        last = sensors;
    }
    times
}
