//! Reading a record back: a streaming [`RecordReader`] of raw messages with
//! bounded memory, and [`Recording`], the decoded contents of a run.
//!
//! Both read linearly from the start, so a file whose writer was killed (no
//! summary, no footer, perhaps half a chunk at the end) is read up to the last
//! complete chunk; [`Completion`] says which kind of file it was.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use prost::Message;

use crate::proto;
use crate::topics::Topic;

/// Errors of reading a record.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot open {path}: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("reading {path} failed: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file ({source})")]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path} is corrupt at byte {offset}: {source}")]
    Corrupt {
        path: PathBuf,
        offset: u64,
        source: mcap::McapError,
    },
    #[error("{path}: cannot decode a {schema} message on {topic}: {source}")]
    Decode {
        path: PathBuf,
        topic: String,
        schema: String,
        source: prost::DecodeError,
    },
    #[error("{path} is not a Nonaped record (no /run message)")]
    NotNonaped { path: PathBuf },
    #[error(
        "{path} is a record of schema version {found}, newer than this build reads ({supported}); upgrade nonaped"
    )]
    NewerSchema {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
}

/// Whether the record was finalised by its writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// Footer and end magic present: the writer finished the file.
    Finished,
    /// The file ends before its footer: the writer was killed or the file was
    /// cut. Everything up to the last complete chunk was read; the bytes after
    /// it are lost.
    Truncated,
}

impl Completion {
    /// True when the writer finished the file.
    pub fn is_finished(self) -> bool {
        matches!(self, Completion::Finished)
    }
}

/// One message as recorded.
#[derive(Debug, Clone)]
pub struct RawMessage {
    pub topic: Arc<str>,
    pub schema_name: Arc<str>,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

impl RawMessage {
    /// The contract topic of this message, if it is one.
    pub fn contract_topic(&self) -> Option<Topic> {
        Topic::from_name(&self.topic)
    }
}

#[derive(Debug)]
struct ChannelInfo {
    topic: Arc<str>,
    schema_name: Arc<str>,
}

/// Streams the messages of a record in file order, holding one chunk at a time.
pub struct RecordReader {
    path: PathBuf,
    file: File,
    reader: LinearReader,
    schemas: HashMap<u16, Arc<str>>,
    channels: HashMap<u16, ChannelInfo>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    bytes_read: u64,
    completion: Option<Completion>,
    saw_footer: bool,
    failed: bool,
}

impl std::fmt::Debug for RecordReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordReader")
            .field("path", &self.path)
            .field("bytes_read", &self.bytes_read)
            .field("completion", &self.completion)
            .finish_non_exhaustive()
    }
}

impl RecordReader {
    /// Opens a record for streaming.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let file = File::open(path).map_err(|source| ReadError::Open {
            path: path.to_owned(),
            source,
        })?;
        let options = LinearReaderOptions::default().with_validate_chunk_crcs(true);
        Ok(RecordReader {
            path: path.to_owned(),
            file,
            reader: LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            metadata: BTreeMap::new(),
            bytes_read: 0,
            completion: None,
            saw_footer: false,
            failed: false,
        })
    }

    /// How the file ended; `None` until the stream is exhausted.
    pub fn completion(&self) -> Option<Completion> {
        self.completion
    }

    /// Metadata records seen so far, by name.
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.metadata
    }

    /// Bytes read from the file so far.
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read
    }

    /// The next message, or `None` at the end of the file (finished or cut).
    pub fn next_message(&mut self) -> Result<Option<RawMessage>, ReadError> {
        if self.failed || self.completion.is_some() {
            return Ok(None);
        }
        loop {
            let event = match self.reader.next_event() {
                None => {
                    self.completion = Some(if self.saw_footer {
                        Completion::Finished
                    } else {
                        Completion::Truncated
                    });
                    return Ok(None);
                }
                Some(Err(source)) => {
                    self.failed = true;
                    // Nothing valid at all: not an MCAP file.
                    if self.schemas.is_empty() && self.channels.is_empty() {
                        return Err(ReadError::NotMcap {
                            path: self.path.clone(),
                            source,
                        });
                    }
                    return Err(ReadError::Corrupt {
                        path: self.path.clone(),
                        offset: self.bytes_read,
                        source,
                    });
                }
                Some(Ok(event)) => event,
            };
            match event {
                LinearReadEvent::ReadRequest(hint) => {
                    let want = hint.max(64 * 1024);
                    let buf = self.reader.insert(want);
                    let n = read_some(&mut self.file, buf).map_err(|source| ReadError::Io {
                        path: self.path.clone(),
                        source,
                    })?;
                    self.reader.notify_read(n);
                    self.bytes_read += n as u64;
                    if n == 0 {
                        // End of file before the reader was done: the writer
                        // never finished this file.
                        self.completion = Some(if self.saw_footer {
                            Completion::Finished
                        } else {
                            Completion::Truncated
                        });
                        if self.schemas.is_empty() && self.channels.is_empty() {
                            self.failed = true;
                            return Err(ReadError::NotMcap {
                                path: self.path.clone(),
                                source: mcap::McapError::UnexpectedEof,
                            });
                        }
                        return Ok(None);
                    }
                }
                LinearReadEvent::Record { data, opcode } => {
                    let record =
                        mcap::parse_record(opcode, data).map_err(|source| ReadError::Corrupt {
                            path: self.path.clone(),
                            offset: self.bytes_read,
                            source,
                        })?;
                    match record {
                        mcap::records::Record::Schema { header, .. } => {
                            self.schemas
                                .insert(header.id, Arc::from(header.name.as_str()));
                        }
                        mcap::records::Record::Channel(channel) => {
                            let schema_name = self
                                .schemas
                                .get(&channel.schema_id)
                                .cloned()
                                .unwrap_or_else(|| Arc::from(""));
                            self.channels.insert(
                                channel.id,
                                ChannelInfo {
                                    topic: Arc::from(channel.topic.as_str()),
                                    schema_name,
                                },
                            );
                        }
                        mcap::records::Record::Metadata(metadata) => {
                            self.metadata.insert(metadata.name, metadata.metadata);
                        }
                        mcap::records::Record::Footer(_) => {
                            self.saw_footer = true;
                        }
                        mcap::records::Record::Message { header, data } => {
                            let Some(channel) = self.channels.get(&header.channel_id) else {
                                continue;
                            };
                            return Ok(Some(RawMessage {
                                topic: channel.topic.clone(),
                                schema_name: channel.schema_name.clone(),
                                log_time_ns: header.log_time,
                                data: data.into_owned(),
                            }));
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}

impl Iterator for RecordReader {
    type Item = Result<RawMessage, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_message().transpose()
    }
}

fn read_some(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match file.read(buf) {
            Err(err) if err.kind() == std::io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

/// Which topics [`Recording::read`] keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Keep the per-step `/valves` and `/sensors` messages.
    pub steps: bool,
    /// Keep the per-step `/tf` messages (large: 27 transforms a step).
    pub transforms: bool,
}

impl ReadOptions {
    /// Everything but the transforms.
    pub fn with_steps() -> Self {
        ReadOptions {
            steps: true,
            transforms: false,
        }
    }
}

/// The decoded contents of a Nonaped record.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub completion: Completion,
    /// The `nonaped.run` metadata record.
    pub metadata: BTreeMap<String, String>,
    pub run: proto::Run,
    pub robot: Option<proto::RobotDescription>,
    pub genomes: Vec<proto::Genome>,
    pub valves: Vec<proto::ValveCommand>,
    pub sensors: Vec<proto::SensorSample>,
    pub transforms: Vec<foxglove::messages::FrameTransforms>,
    pub evaluations: Vec<proto::Evaluation>,
    pub generations: Vec<proto::Generation>,
    pub checkpoints: Vec<proto::Checkpoint>,
    /// Messages read per topic name, including those not kept.
    pub message_counts: BTreeMap<String, u64>,
    /// Per-step messages whose evaluation has no `/evaluation` message: the
    /// tail of an evaluation cut off by a kill. They are not kept.
    pub dropped_step_messages: u64,
}

impl Recording {
    /// Reads and decodes a record, finished or cut off.
    ///
    /// Of a cut-off record, only evaluations whose `/evaluation` message was
    /// read are kept, with their per-step messages.
    pub fn read(path: &Path, options: ReadOptions) -> Result<Recording, ReadError> {
        let mut reader = RecordReader::open(path)?;
        let mut run = None;
        let mut robot = None;
        let mut genomes = Vec::new();
        let mut valves = Vec::new();
        let mut sensors = Vec::new();
        let mut transforms = Vec::new();
        let mut evaluations = Vec::new();
        let mut generations = Vec::new();
        let mut checkpoints = Vec::new();
        let mut message_counts = BTreeMap::new();
        while let Some(message) = reader.next_message()? {
            *message_counts
                .entry(message.topic.to_string())
                .or_insert(0u64) += 1;
            let Some(topic) = message.contract_topic() else {
                continue;
            };
            let decode_error = |source| ReadError::Decode {
                path: path.to_owned(),
                topic: message.topic.to_string(),
                schema: message.schema_name.to_string(),
                source,
            };
            let bytes = message.data.as_slice();
            match topic {
                Topic::Run => {
                    let decoded = proto::Run::decode(bytes).map_err(decode_error)?;
                    if decoded.schema_version > crate::SCHEMA_VERSION {
                        return Err(ReadError::NewerSchema {
                            path: path.to_owned(),
                            found: decoded.schema_version,
                            supported: crate::SCHEMA_VERSION,
                        });
                    }
                    run = Some(decoded);
                }
                Topic::Robot => {
                    robot = Some(proto::RobotDescription::decode(bytes).map_err(decode_error)?)
                }
                Topic::Genome => genomes.push(proto::Genome::decode(bytes).map_err(decode_error)?),
                Topic::Valves if options.steps => {
                    valves.push(proto::ValveCommand::decode(bytes).map_err(decode_error)?)
                }
                Topic::Sensors if options.steps => {
                    sensors.push(proto::SensorSample::decode(bytes).map_err(decode_error)?)
                }
                Topic::Tf if options.transforms => transforms.push(
                    foxglove::messages::FrameTransforms::decode(bytes).map_err(decode_error)?,
                ),
                Topic::Evaluation => {
                    evaluations.push(proto::Evaluation::decode(bytes).map_err(decode_error)?)
                }
                Topic::Generation => {
                    generations.push(proto::Generation::decode(bytes).map_err(decode_error)?)
                }
                Topic::Checkpoint => {
                    checkpoints.push(proto::Checkpoint::decode(bytes).map_err(decode_error)?)
                }
                Topic::Valves | Topic::Sensors | Topic::Tf => {}
                Topic::RobotDescription | Topic::RobotPoints => {}
            }
        }
        let completion = reader.completion().unwrap_or(Completion::Truncated);
        let run = run.ok_or_else(|| ReadError::NotNonaped {
            path: path.to_owned(),
        })?;
        let metadata = reader
            .metadata()
            .get(crate::RUN_METADATA_NAME)
            .cloned()
            .unwrap_or_default();

        // Keep only complete evaluations: per-step messages of an evaluation
        // whose /evaluation never made it to disk are dropped.
        let complete: std::collections::BTreeSet<u64> =
            evaluations.iter().map(|evaluation| evaluation.id).collect();
        let before = valves.len() + sensors.len();
        valves.retain(|v| complete.contains(&v.evaluation_id));
        sensors.retain(|s| complete.contains(&s.evaluation_id));
        let dropped_step_messages = (before - valves.len() - sensors.len()) as u64;

        Ok(Recording {
            path: path.to_owned(),
            completion,
            metadata,
            run,
            robot,
            genomes,
            valves,
            sensors,
            transforms,
            evaluations,
            generations,
            checkpoints,
            message_counts,
            dropped_step_messages,
        })
    }

    /// The evaluation with the highest fitness (the first of equals).
    pub fn best_evaluation(&self) -> Option<&proto::Evaluation> {
        self.evaluations
            .iter()
            .filter(|e| e.status() == proto::EvaluationStatus::Ok)
            .fold(None, |best: Option<&proto::Evaluation>, e| match best {
                Some(b) if b.fitness >= e.fitness => Some(b),
                _ => Some(e),
            })
    }

    /// The fittest genome the record knows of, with its fitness: the best
    /// completed evaluation on `/evaluation`, or a fitter genome of the last
    /// checkpoint's population (a resumed record starts with genomes that
    /// were evaluated in the record it resumed).
    pub fn best_genome(&self) -> Option<(&proto::Genome, f64)> {
        let evaluated = self
            .best_evaluation()
            .and_then(|e| self.genome(e.genome_id).map(|g| (g, e.fitness)));
        let carried = self.checkpoints.last().and_then(|checkpoint| {
            checkpoint
                .population
                .iter()
                .filter(|slot| slot.evaluated && slot.status() == proto::EvaluationStatus::Ok)
                .filter_map(|slot| slot.genome.as_ref().map(|g| (g, slot.fitness)))
                .fold(
                    None,
                    |best: Option<(&proto::Genome, f64)>, candidate| match best {
                        Some(b) if b.1 >= candidate.1 => Some(b),
                        _ => Some(candidate),
                    },
                )
        });
        match (evaluated, carried) {
            (Some(e), Some(c)) if c.1 > e.1 => Some(c),
            (Some(e), _) => Some(e),
            (None, c) => c,
        }
    }

    /// The genome of a given id.
    pub fn genome(&self, id: u64) -> Option<&proto::Genome> {
        self.genomes.iter().find(|genome| genome.id == id)
    }
}
