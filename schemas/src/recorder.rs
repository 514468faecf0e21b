//! The MCAP writer of a run: chunked, zstd-compressed, fully indexed when
//! finished, with each channel's FileDescriptorSet embedded as its schema.
//!
//! Crash safety: [`Recorder::flush`] closes the open chunk and flushes the
//! file, so that everything written before it can be read back after a kill
//! (see [`crate::RecordReader`]). The run loop flushes after every evaluation.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use crate::topics::Topic;

/// Chunks are closed at this size even between flushes.
const CHUNK_SIZE_BYTES: u64 = 4 << 20;

/// Errors of writing a record.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path} already exists (pass --force to overwrite it)")]
    Exists { path: PathBuf },
    #[error("cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing the record failed: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("writing the record failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("the record is already finished")]
    Finished,
}

/// What was written, returned by [`Recorder::finish`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Messages written per topic.
    pub messages: BTreeMap<Topic, u64>,
    /// Bytes of the finished file.
    pub bytes: u64,
}

/// Writes a Nonaped record.
pub struct Recorder<W: Write + Seek> {
    writer: Option<mcap::Writer<W>>,
    channel_ids: BTreeMap<Topic, u16>,
    sequences: BTreeMap<Topic, u32>,
    stats: RecorderStats,
    buffer: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Recorder<BufWriter<File>> {
    /// Creates the record at `path`; refuses an existing file unless `overwrite`.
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
            options.create(true).truncate(true);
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
        Recorder::new(BufWriter::with_capacity(1 << 20, file), metadata)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a record on `sink`: header, schemas, channels and the metadata record.
    pub fn new(sink: W, metadata: &BTreeMap<String, String>) -> Result<Self, RecordError> {
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .profile("")
            .library(format!("nonaped-schemas {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(sink)?;
        let mut channel_ids = BTreeMap::new();
        for topic in Topic::ALL {
            let schema_id = writer.add_schema(
                topic.schema_name(),
                topic.schema_encoding(),
                &topic.schema_data(),
            )?;
            let channel_id = writer.add_channel(
                schema_id,
                topic.name(),
                topic.message_encoding(),
                &BTreeMap::new(),
            )?;
            channel_ids.insert(topic, channel_id);
        }
        writer.write_metadata(&mcap::records::Metadata {
            name: crate::RUN_METADATA_NAME.to_owned(),
            metadata: metadata.clone(),
        })?;
        Ok(Recorder {
            writer: Some(writer),
            channel_ids,
            sequences: BTreeMap::new(),
            stats: RecorderStats::default(),
            buffer: Vec::with_capacity(4096),
        })
    }

    /// Writes one protobuf message on `topic` at `log_time_ns` (also its publish time).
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
            .map_err(|err| std::io::Error::other(err.to_string()))?;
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
        let sequence = self.sequences.entry(topic).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.channel_ids[&topic],
                sequence: *sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            data,
        )?;
        *self.stats.messages.entry(topic).or_insert(0) += 1;
        Ok(())
    }

    /// Closes the open chunk and flushes the sink: everything written so far
    /// survives a kill.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.as_mut().ok_or(RecordError::Finished)?.flush()?;
        Ok(())
    }

    /// Messages written so far per topic.
    pub fn stats(&self) -> &RecorderStats {
        &self.stats
    }

    /// Writes the summary, indexes and footer, and returns the sink.
    pub fn finish(mut self) -> Result<(W, RecorderStats), RecordError> {
        let mut writer = self.writer.take().ok_or(RecordError::Finished)?;
        writer.finish()?;
        let mut sink = writer.into_inner();
        sink.flush()?;
        self.stats.bytes = sink.stream_position()?;
        Ok((sink, std::mem::take(&mut self.stats)))
    }
}
