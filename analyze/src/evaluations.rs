//! Per-evaluation metrics recomputed from a record's samples, read as a
//! stream: only the evaluations' small summaries are kept, so memory stays
//! bounded however large the file.
//!
//! Never from values the recorder computed: the dynamic fraction comes from
//! `/sensors` foot contacts, the support rule from `/sensors` (centre of
//! mass) with `/tf` (section poses) and `/robot` (foot positions).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use nonaped_schemas::{
    Completion, INIT_STEPS, ReadError, RecordReader, SCHEMA_VERSION, Topic, proto,
};
use prost::Message;

use crate::geometry::RobotGeometry;
use crate::stability::{self, GROUND_FEET, Stability};

/// One evaluation's recomputed metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationMetrics {
    pub run: String,
    pub evaluation_id: u64,
    pub generation: u32,
    pub genome_id: u64,
    pub fitness: f64,
    pub ok: bool,
    pub cycle_period: Option<u32>,
    /// Section 3's rule on the six ground feet, over the gait steps.
    pub dynamic_fraction: Option<f64>,
    /// Centre of mass outside the support polygon of the touching feet.
    pub dynamic_fraction_support: Option<f64>,
    pub gait_steps: u32,
    /// Per gait step, the contact bits of the nine feet (bit i = foot i).
    pub contacts: Vec<u16>,
}

impl EvaluationMetrics {
    /// Fig. 8's class of each gait step.
    pub fn stabilities(&self) -> impl Iterator<Item = Stability> + '_ {
        self.contacts
            .iter()
            .map(|&bits| stability::classify(ground_feet(bits)))
    }
}

/// A sample's foot contacts as a word (bit i = foot i, order of `/sensors`).
pub fn contact_bits(foot_contact: &[bool]) -> u16 {
    foot_contact
        .iter()
        .enumerate()
        .fold(0u16, |bits, (i, &c)| bits | (u16::from(c) << i))
}

/// The six ground feet of a contact word.
pub fn ground_feet(bits: u16) -> [bool; GROUND_FEET] {
    std::array::from_fn(|i| bits >> i & 1 == 1)
}

/// What a record says, analysed.
#[derive(Debug, Clone)]
pub struct RecordAnalysis {
    pub path: PathBuf,
    pub completion: Completion,
    pub run: proto::Run,
    pub robot: Option<proto::RobotDescription>,
    pub evaluations: Vec<EvaluationMetrics>,
    pub genomes: BTreeMap<u64, proto::Genome>,
    pub generations: Vec<proto::Generation>,
    pub message_counts: BTreeMap<String, u64>,
    pub bytes_read: u64,
}

/// Errors of analysing a record.
#[derive(Debug, thiserror::Error)]
pub enum AnalyzeError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{path}: cannot decode a message on {topic}: {source}")]
    Decode {
        path: PathBuf,
        topic: &'static str,
        source: prost::DecodeError,
    },
    #[error("{path} is not a Nonaped record: its first message is on {topic}, not /run")]
    NotNonaped { path: PathBuf, topic: String },
    #[error("{path}: cannot decode a message on /tf: {source}")]
    Transforms {
        path: PathBuf,
        source: crate::geometry::DecodeError,
    },
    #[error("{path} is not a Nonaped record (no /run message)")]
    Empty { path: PathBuf },
    #[error(
        "{path} is a record of schema version {found}, newer than this analyze reads ({SCHEMA_VERSION}); upgrade nonaped"
    )]
    NewerSchema { path: PathBuf, found: u32 },
}

#[derive(Default)]
struct Accumulator {
    gait_steps: u32,
    unstable: u32,
    support_steps: u32,
    support_unstable: u32,
    contacts: Vec<u16>,
}

/// The sample waiting for the `/tf` of its step (same log time).
struct PendingSample {
    log_time_ns: u64,
    evaluation_id: u64,
    contact_bits: u16,
    com_xy: [f64; 2],
}

pub(crate) fn decode<M: Message + Default>(
    path: &Path,
    topic: Topic,
    data: &[u8],
) -> Result<M, AnalyzeError> {
    M::decode(data).map_err(|source| AnalyzeError::Decode {
        path: path.to_owned(),
        topic: topic.name(),
        source,
    })
}

/// The poses `geometry` needs out of one encoded `/tf` message.
pub(crate) fn read_poses(
    geometry: &RobotGeometry,
    path: &Path,
    data: &[u8],
    poses: &mut [Option<crate::geometry::Pose>],
) -> Result<(), AnalyzeError> {
    geometry
        .pose_reader()
        .read(data, poses)
        .map_err(|source| AnalyzeError::Transforms {
            path: path.to_owned(),
            source,
        })
}

/// Reads a record and recomputes each evaluation's metrics.
pub fn analyze_record(path: &Path) -> Result<RecordAnalysis, AnalyzeError> {
    let mut reader = RecordReader::open(path)?;
    let mut run: Option<proto::Run> = None;
    let mut robot: Option<proto::RobotDescription> = None;
    let mut geometry: Option<RobotGeometry> = None;
    let mut poses = Vec::new();
    let mut genomes = BTreeMap::new();
    let mut generations = Vec::new();
    let mut evaluations = Vec::new();
    let mut open: HashMap<u64, Accumulator> = HashMap::new();
    let mut pending: Option<PendingSample> = None;
    let run_name = path.display().to_string();
    while let Some(message) = reader.next_message()? {
        let topic = message.contract_topic();
        if run.is_none() && topic != Some(Topic::Run) {
            return Err(AnalyzeError::NotNonaped {
                path: path.to_owned(),
                topic: message.topic.to_string(),
            });
        }
        let Some(topic) = topic else { continue };
        let data = &message.data[..];
        match topic {
            Topic::Run => {
                let decoded: proto::Run = decode(path, topic, data)?;
                if decoded.schema_version > SCHEMA_VERSION {
                    return Err(AnalyzeError::NewerSchema {
                        path: path.to_owned(),
                        found: decoded.schema_version,
                    });
                }
                run = Some(decoded);
            }
            Topic::Robot => {
                let description: proto::RobotDescription = decode(path, topic, data)?;
                let built = RobotGeometry::new(&description);
                poses = built.pose_buffer();
                geometry = Some(built);
                robot = Some(description);
            }
            Topic::Genome => {
                let genome: proto::Genome = decode(path, topic, data)?;
                genomes.insert(genome.id, genome);
            }
            Topic::Sensors => {
                let sample: proto::SensorSample = decode(path, topic, data)?;
                let bits = contact_bits(&sample.foot_contact);
                let com = sample.center_of_mass_m.unwrap_or_default();
                pending = None;
                if sample.step >= INIT_STEPS && sample.foot_contact.len() >= GROUND_FEET {
                    let acc = open.entry(sample.evaluation_id).or_default();
                    acc.gait_steps += 1;
                    acc.unstable += u32::from(stability::classify(ground_feet(bits)).is_unstable());
                    acc.contacts.push(bits);
                    pending = Some(PendingSample {
                        log_time_ns: message.log_time_ns,
                        evaluation_id: sample.evaluation_id,
                        contact_bits: bits,
                        com_xy: [com.x, com.y],
                    });
                }
            }
            Topic::Tf => {
                let (Some(sample), Some(geometry)) = (pending.take(), geometry.as_ref()) else {
                    continue;
                };
                if sample.log_time_ns != message.log_time_ns {
                    continue;
                }
                read_poses(geometry, path, data, &mut poses)?;
                let feet = geometry.touching_feet_xy(&poses, sample.contact_bits);
                let acc = open.entry(sample.evaluation_id).or_default();
                acc.support_steps += 1;
                acc.support_unstable +=
                    u32::from(stability::com_outside_support(sample.com_xy, &feet));
            }
            Topic::Evaluation => {
                let evaluation: proto::Evaluation = decode(path, topic, data)?;
                let acc = open.remove(&evaluation.id).unwrap_or_default();
                let share = |n: u32, d: u32| (d > 0).then(|| f64::from(n) / f64::from(d));
                evaluations.push(EvaluationMetrics {
                    run: run_name.clone(),
                    evaluation_id: evaluation.id,
                    generation: evaluation.generation,
                    genome_id: evaluation.genome_id,
                    fitness: evaluation.fitness,
                    ok: evaluation.status() == proto::EvaluationStatus::Ok,
                    cycle_period: genomes.get(&evaluation.genome_id).map(|g| g.cycle_period),
                    dynamic_fraction: share(acc.unstable, acc.gait_steps),
                    dynamic_fraction_support: share(acc.support_unstable, acc.support_steps)
                        .filter(|_| acc.support_steps == acc.gait_steps),
                    gait_steps: acc.gait_steps,
                    contacts: acc.contacts,
                });
            }
            Topic::Generation => generations.push(decode(path, topic, data)?),
            _ => {}
        }
    }
    let message_counts = reader.message_counts();
    let run = run.ok_or_else(|| AnalyzeError::Empty {
        path: path.to_owned(),
    })?;
    Ok(RecordAnalysis {
        path: path.to_owned(),
        completion: reader.completion().unwrap_or(Completion::Truncated),
        run,
        robot,
        evaluations,
        genomes,
        generations,
        message_counts,
        bytes_read: reader.bytes_read(),
    })
}
