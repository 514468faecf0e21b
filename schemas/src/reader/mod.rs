//! The raw message stream of a record, with bounded memory.
//!
//! It reads linearly from the start, so a file whose writer was killed (no
//! summary, no footer, perhaps half a chunk at the end) is read up to the
//! last complete chunk; [`Completion`] says which kind of file it was.
//!
//! In two parts, as the `mcap` crate splits its own: [`core`], which knows
//! what the bytes mean (records, chunks, decompression, channels) and does
//! no I/O, and here the threads that read the file and decompress its
//! chunks ahead of the caller.

mod core;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::thread::JoinHandle;

use bytes::Bytes;

use self::core::{
    Catalog, Channel, CompressedChunk, Scanned, Scanner, Step, decompress, next_record,
};
use crate::contract::Topic;

/// Errors of reading a record.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot open {path}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("reading {path} failed")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file")]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path} is corrupt at byte {offset}")]
    Corrupt {
        path: PathBuf,
        offset: u64,
        source: mcap::McapError,
    },
    #[error("{path}: cannot decode a {schema} message on {topic}")]
    Decode {
        path: PathBuf,
        topic: String,
        schema: String,
        source: prost::DecodeError,
    },
    #[error("{path} is not a Nonaped record ({why})")]
    NotNonaped { path: PathBuf, why: String },
    #[error(
        "{path} is a record of schema version {found}, newer than this build reads ({supported}); upgrade nonaped"
    )]
    NewerSchema {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
}

/// How a record ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Completion {
    /// Footer and end magic present: the writer finished the file.
    Finished,
    /// The file ends before its footer: the writer was killed or the file was
    /// cut. Everything up to the last complete chunk was read; the bytes after
    /// it are lost.
    Truncated {
        /// Where the last complete record ends, in bytes: what follows is lost.
        offset: u64,
    },
    /// Reading stopped at damaged bytes: everything before them was read.
    Damaged {
        /// Where in the file, in bytes: the start of the record (a chunk, or
        /// a record outside chunks) found damaged.
        offset: u64,
        /// What is wrong there.
        what: String,
    },
}

impl Completion {
    /// True when the writer finished the file and all of it was read.
    pub fn is_finished(&self) -> bool {
        matches!(self, Completion::Finished)
    }
}

impl std::fmt::Display for Completion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Completion::Finished => write!(f, "finished"),
            Completion::Truncated { offset } => write!(
                f,
                "not finished by its writer (read up to the cut at byte {offset})"
            ),
            Completion::Damaged { offset, what } => {
                write!(
                    f,
                    "damaged at byte {offset} ({what}; read up to the damage)"
                )
            }
        }
    }
}

/// One message as recorded.
#[derive(Debug, Clone)]
pub struct RawMessage {
    channel: Arc<Channel>,
    pub log_time_ns: u64,
    /// The serialized message: a slice of its chunk, not a copy.
    pub data: Bytes,
}

impl RawMessage {
    /// Its channel's topic.
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }

    /// Its channel's schema name.
    pub fn schema_name(&self) -> &str {
        &self.channel.schema_name
    }

    /// The contract topic of this message, if it is one.
    pub fn contract_topic(&self) -> Option<Topic> {
        self.channel.contract
    }
}

/// What the reading thread hands over, in file order.
enum Block {
    /// A record of the data section outside any chunk (schema, channel,
    /// metadata, or a message of an unchunked file).
    Record {
        opcode: u8,
        /// Where it starts in the file.
        offset: u64,
        body: Vec<u8>,
    },
    /// A chunk's records, decompressed and checked against its CRC by a
    /// worker; `offset` is where the chunk starts in the file.
    Chunk {
        offset: u64,
        records: Receiver<Result<Vec<u8>, mcap::McapError>>,
    },
    /// The end of the file: after its footer, or cut off before it.
    End {
        saw_footer: bool,
        /// Where the last complete record ends.
        offset: u64,
    },
    Failed(ReadError),
}

/// Chunks read ahead of the consumer: enough to keep every thread busy, few
/// enough that memory stays a handful of chunks.
const BLOCKS_AHEAD: usize = 4;

/// Streams the messages of a record in file order, holding a few chunks at
/// a time.
///
/// A reading thread reads the file and hands each chunk to a few
/// decompressing threads, which also check its CRC, while the caller decodes
/// the messages of an earlier one; chunks come back in file order and
/// messages are slices of their chunk, never copied. Decompression is most
/// of the work of reading a record: on two cores, two decompressing threads
/// read one in half the time one does.
pub struct RecordReader {
    path: PathBuf,
    blocks: Receiver<Block>,
    /// The reading thread, then the decompressing ones: joined on drop, so
    /// that none outlives its reader.
    threads: Vec<JoinHandle<()>>,
    chunk: Bytes,
    position: usize,
    catalog: Catalog,
    bytes_read: Arc<AtomicU64>,
    /// Bytes the readers before the last `resume` read, and where the
    /// current one started.
    earlier_bytes: u64,
    start_offset: u64,
    /// Where the chunk or record being read starts in the file.
    block_offset: u64,
    completion: Option<Completion>,
    failed: bool,
}

impl std::fmt::Debug for RecordReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordReader")
            .field("path", &self.path)
            .field("bytes_read", &self.bytes_read())
            .field("completion", &self.completion)
            .finish_non_exhaustive()
    }
}

/// The reading thread: the file's records in order, chunks sent to be
/// decompressed.
struct Producer {
    path: PathBuf,
    file: Box<dyn Read + Send>,
    scanner: Scanner,
    bytes_read: Arc<AtomicU64>,
    decompressors: SyncSender<Job>,
}

/// A chunk for a decompressing thread, and where its records go.
struct Job {
    chunk: CompressedChunk,
    /// The file's length: a chunk claiming to be larger is decompressed as
    /// it goes, never into a buffer of the size it claims.
    file_len: u64,
    done: SyncSender<Result<Vec<u8>, mcap::McapError>>,
}

/// Decompressing threads: as many as the machine has cores, up to four.
/// They end when the reading thread drops its end of `jobs`.
fn start_decompressors(path: &Path) -> Result<(SyncSender<Job>, Vec<JoinHandle<()>>), ReadError> {
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get().clamp(1, 4));
    let (sender, jobs) = std::sync::mpsc::sync_channel::<Job>(BLOCKS_AHEAD);
    let jobs = Arc::new(std::sync::Mutex::new(jobs));
    let mut threads = Vec::with_capacity(workers);
    for _ in 0..workers {
        let jobs = jobs.clone();
        let thread = std::thread::Builder::new()
            .name("nonaped-unzstd".into())
            .spawn(move || {
                let mut zstd = zstd::bulk::Decompressor::new().ok();
                loop {
                    let job = match jobs.lock() {
                        Ok(jobs) => jobs.recv(),
                        Err(_) => return,
                    };
                    let Ok(job) = job else { return };
                    // A reader that went away no longer wants the records.
                    let _ = job
                        .done
                        .send(decompress(&job.chunk, job.file_len, zstd.as_mut()));
                }
            })
            .map_err(|source| ReadError::Io {
                path: path.to_owned(),
                source,
            })?;
        threads.push(thread);
    }
    Ok((sender, threads))
}

impl Producer {
    /// The next block: the scanner fed from the file until it finds one.
    fn next_block(&mut self) -> Block {
        loop {
            let scanned = match self.scanner.step() {
                Step::Found(scanned) => scanned,
                Step::Need(want) => {
                    let buf = self.scanner.buffer(want);
                    let n = match read_some(&mut self.file, buf) {
                        Ok(n) => n,
                        Err(source) => {
                            return Block::Failed(ReadError::Io {
                                path: self.path.clone(),
                                source,
                            });
                        }
                    };
                    self.bytes_read.fetch_add(n as u64, Ordering::Relaxed);
                    match self.scanner.filled(n) {
                        Some(end) => end,
                        None => continue,
                    }
                }
            };
            return self.block(scanned);
        }
    }

    /// The block of what the scanner found: a chunk is sent to be
    /// decompressed.
    fn block(&mut self, scanned: Scanned) -> Block {
        match scanned {
            Scanned::Record {
                opcode,
                offset,
                body,
            } => Block::Record {
                opcode,
                offset,
                body,
            },
            Scanned::Chunk { offset, chunk } => {
                let (done, records) = std::sync::mpsc::sync_channel(1);
                let job = Job {
                    chunk,
                    file_len: self.scanner.file_len(),
                    done,
                };
                if self.decompressors.send(job).is_err() {
                    return Block::Failed(ReadError::Io {
                        path: self.path.clone(),
                        source: std::io::Error::other("the decompressing threads stopped"),
                    });
                }
                Block::Chunk { offset, records }
            }
            Scanned::End { saw_footer, offset } => Block::End { saw_footer, offset },
            Scanned::Corrupt { offset, source } => Block::Failed(ReadError::Corrupt {
                path: self.path.clone(),
                offset,
                source,
            }),
            Scanned::NotMcap(source) => Block::Failed(ReadError::NotMcap {
                path: self.path.clone(),
                source,
            }),
        }
    }

    fn run(mut self, blocks: SyncSender<Block>) {
        loop {
            let block = self.next_block();
            let last = matches!(block, Block::End { .. } | Block::Failed(_));
            // A dropped reader hangs up: stop reading.
            if blocks.send(block).is_err() || last {
                return;
            }
        }
    }
}

impl RecordReader {
    /// Opens a record for streaming.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let file = File::open(path).map_err(|source| ReadError::Open {
            path: path.to_owned(),
            source,
        })?;
        let file_len = file
            .metadata()
            .map_err(|source| ReadError::Open {
                path: path.to_owned(),
                source,
            })?
            .len();
        RecordReader::start(path, Box::new(file), file_len)
    }

    /// Reads a record held in memory; `name` stands for its path in errors.
    pub fn from_bytes(name: &Path, bytes: Vec<u8>) -> Result<Self, ReadError> {
        let len = bytes.len() as u64;
        RecordReader::start(name, Box::new(std::io::Cursor::new(bytes)), len)
    }

    fn start(path: &Path, file: Box<dyn Read + Send>, file_len: u64) -> Result<Self, ReadError> {
        let bytes_read = Arc::new(AtomicU64::new(0));
        let (threads, blocks) = RecordReader::produce(path, file, file_len, 0, &bytes_read)?;
        Ok(RecordReader {
            threads,
            path: path.to_owned(),
            blocks,
            chunk: Bytes::new(),
            position: 0,
            catalog: Catalog::default(),
            bytes_read,
            earlier_bytes: 0,
            start_offset: 0,
            block_offset: 0,
            completion: None,
            failed: false,
        })
    }

    /// The reading thread and the decompressing ones over `file`, read
    /// from byte `from` (0: the start, its magic checked; else the start of
    /// a record, the record after the last one read before).
    fn produce(
        path: &Path,
        file: Box<dyn Read + Send>,
        file_len: u64,
        from: u64,
        bytes_read: &Arc<AtomicU64>,
    ) -> Result<(Vec<JoinHandle<()>>, Receiver<Block>), ReadError> {
        bytes_read.store(from, Ordering::Relaxed);
        let (decompressors, mut threads) = start_decompressors(path)?;
        let producer = Producer {
            path: path.to_owned(),
            file,
            scanner: Scanner::new(file_len, from),
            bytes_read: bytes_read.clone(),
            decompressors,
        };
        let (sender, blocks) = std::sync::mpsc::sync_channel(BLOCKS_AHEAD);
        let reading = std::thread::Builder::new()
            .name("nonaped-read".into())
            .spawn(move || producer.run(sender))
            .map_err(|source| ReadError::Io {
                path: path.to_owned(),
                source,
            })?;
        threads.insert(0, reading);
        Ok((threads, blocks))
    }

    /// Reads on in a file still being written, after its reader found it
    /// cut (`Completion::Truncated`): from the end of the last whole
    /// record, so that nothing read before is read again (but the record
    /// the cut was in), with the schemas and channels already known.
    /// `Ok(false)` when there is nothing to read on from (a finished or a
    /// damaged file).
    pub fn resume(&mut self) -> Result<bool, ReadError> {
        let Some(Completion::Truncated { offset }) = self.completion.clone() else {
            return Ok(false);
        };
        if self.failed {
            return Ok(false);
        }
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
        let open = |source| ReadError::Open {
            path: self.path.clone(),
            source,
        };
        let mut file = File::open(&self.path).map_err(open)?;
        let file_len = file.metadata().map_err(open)?.len();
        std::io::Seek::seek(&mut file, std::io::SeekFrom::Start(offset)).map_err(open)?;
        self.earlier_bytes += self.bytes_read().saturating_sub(self.start_offset);
        self.start_offset = offset;
        let (threads, blocks) = RecordReader::produce(
            &self.path,
            Box::new(file),
            file_len,
            offset,
            &self.bytes_read,
        )?;
        self.threads = threads;
        self.blocks = blocks;
        self.chunk = Bytes::new();
        self.position = 0;
        self.completion = None;
        Ok(true)
    }

    /// Bytes read from the file in all, by every reader since it was
    /// opened (what `resume` saves is what this does not count).
    pub fn total_bytes_read(&self) -> u64 {
        self.earlier_bytes + self.bytes_read().saturating_sub(self.start_offset)
    }

    /// How the file ended; `None` until the stream is exhausted.
    pub fn completion(&self) -> Option<&Completion> {
        self.completion.as_ref()
    }

    /// Metadata records seen so far, by name.
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.catalog.metadata
    }

    /// Messages handed out so far, per topic.
    pub fn message_counts(&self) -> BTreeMap<String, u64> {
        self.catalog.message_counts()
    }

    /// Bytes read from the file so far (the reading thread runs a few
    /// chunks ahead of the messages handed out).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    fn corrupt(&self, source: mcap::McapError) -> ReadError {
        ReadError::Corrupt {
            path: self.path.clone(),
            offset: self.block_offset,
            source,
        }
    }

    /// Where the chunk or record being read starts in the file: where
    /// damage found in it is reported.
    pub fn block_offset(&self) -> u64 {
        self.block_offset
    }

    /// The next message of the current chunk, `None` when it is used up.
    fn next_in_chunk(&mut self) -> Result<Option<RawMessage>, ReadError> {
        // The chunk is taken out while its records are read, so that its
        // messages are slices of it without another reference.
        let chunk = std::mem::take(&mut self.chunk);
        let mut result = Ok(None);
        while let Some(record) = next_record(&chunk, &mut self.position).transpose() {
            result = record.and_then(|(opcode, range)| {
                let body = &chunk[range.clone()];
                self.catalog.record(opcode, body, Some((&chunk, range)))
            });
            if !matches!(result, Ok(None)) {
                break;
            }
        }
        self.chunk = chunk;
        result.map_err(|source| self.corrupt(source))
    }

    /// The next message, or `None` at the end of the file (finished or cut).
    pub fn next_message(&mut self) -> Result<Option<RawMessage>, ReadError> {
        if self.failed || self.completion.is_some() {
            return Ok(None);
        }
        let result = self.next_or_fail();
        if result.is_err() {
            self.failed = true;
        }
        result
    }

    fn next_or_fail(&mut self) -> Result<Option<RawMessage>, ReadError> {
        loop {
            if let Some(message) = self.next_in_chunk()? {
                return Ok(Some(message));
            }
            let block = self.blocks.recv().map_err(|_| ReadError::Io {
                path: self.path.clone(),
                source: std::io::Error::other("the reading thread stopped"),
            })?;
            match block {
                Block::Chunk { offset, records } => {
                    let records = records.recv().map_err(|_| ReadError::Io {
                        path: self.path.clone(),
                        source: std::io::Error::other("a decompressing thread stopped"),
                    })?;
                    let records = records.map_err(|source| ReadError::Corrupt {
                        path: self.path.clone(),
                        offset,
                        source,
                    })?;
                    self.block_offset = offset;
                    self.chunk = Bytes::from(records);
                    self.position = 0;
                }
                Block::Record {
                    opcode,
                    offset,
                    body,
                } => {
                    self.block_offset = offset;
                    let message = self
                        .catalog
                        .record(opcode, &body, None)
                        .map_err(|source| self.corrupt(source))?;
                    if message.is_some() {
                        return Ok(message);
                    }
                }
                Block::End { saw_footer, offset } => {
                    self.completion = Some(if saw_footer {
                        Completion::Finished
                    } else {
                        Completion::Truncated { offset }
                    });
                    return Ok(None);
                }
                Block::Failed(err) => return Err(err),
            }
        }
    }
}

impl Drop for RecordReader {
    fn drop(&mut self) {
        // Hang up: the reading thread stops at its next block and drops
        // the decompressors' queue, which ends them.
        let (_, hung_up) = std::sync::mpsc::sync_channel(0);
        drop(std::mem::replace(&mut self.blocks, hung_up));
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

impl Iterator for RecordReader {
    type Item = Result<RawMessage, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_message().transpose()
    }
}

fn read_some(file: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match file.read(buf) {
            Err(err) if err.kind() == std::io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Recorder, proto};
    use prost::Message;

    /// A record of three chunks of valve commands (evaluation = chunk).
    fn write_record(path: &Path) -> Vec<(u64, Vec<u8>)> {
        let mut recorder = Recorder::create(path, false, &BTreeMap::new()).unwrap();
        let mut written = Vec::new();
        for evaluation in 0..3u64 {
            for step in 0..210u32 {
                let message = proto::ValveCommand {
                    evaluation_id: evaluation,
                    step,
                    valves: step * 7919 % (1 << 24),
                    time_ns: u64::from(step) * 25_000_000,
                    applied: false,
                };
                let t = evaluation * 1_000_000_000 + u64::from(step);
                recorder.write(Topic::Valves, t, &message).unwrap();
                written.push((t, message.encode_to_vec()));
            }
            recorder.flush().unwrap();
        }
        recorder.finish().unwrap();
        written
    }

    #[test]
    fn messages_come_back_in_order_with_their_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let written = write_record(&path);
        let mut reader = RecordReader::open(&path).unwrap();
        let mut read = Vec::new();
        while let Some(message) = reader.next_message().unwrap() {
            assert_eq!(message.topic(), "/valves");
            assert_eq!(message.schema_name(), "nonaped.v1.ValveCommand");
            read.push((message.log_time_ns, message.data.to_vec()));
        }
        assert_eq!(read, written);
        assert_eq!(
            reader.message_counts(),
            BTreeMap::from([("/valves".to_owned(), 3 * 210)])
        );
        assert_eq!(reader.completion(), Some(&Completion::Finished));
        assert_eq!(reader.bytes_read(), std::fs::metadata(&path).unwrap().len());
        // Exhausted stays exhausted.
        assert!(reader.next_message().unwrap().is_none());
    }

    #[test]
    fn a_damaged_chunk_is_reported_not_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        write_record(&path);
        let mut bytes = std::fs::read(&path).unwrap();
        // Flip bits in the middle of the first chunk's compressed data.
        let chunk = bytes
            .windows(5)
            .position(|w| w[0] == mcap::records::op::CHUNK && w[1..5] != [0; 4])
            .unwrap();
        // Chunk body: start, end, uncompressed size, CRC, compression
        // string, compressed size, data.
        let header = chunk + 9;
        let word = |at: usize, n: usize| {
            bytes[at..at + n]
                .iter()
                .rev()
                .fold(0usize, |v, &b| v << 8 | usize::from(b))
        };
        let compression_len = word(header + 28, 4);
        let size_at = header + 32 + compression_len;
        let compressed = word(size_at, 8);
        let at = size_at + 8 + compressed / 2;
        bytes[at] ^= 0x5A;
        bytes[at + 1] ^= 0xA5;
        std::fs::write(&path, &bytes).unwrap();
        let mut reader = RecordReader::open(&path).unwrap();
        let err = loop {
            match reader.next_message() {
                Ok(Some(_)) => continue,
                Ok(None) => panic!("a damaged chunk read as if whole"),
                Err(err) => break err,
            }
        };
        assert!(matches!(err, ReadError::Corrupt { .. }), "{err}");
        assert!(reader.next_message().unwrap().is_none());
    }

    /// The chunk a killed writer was in: streamed out behind a length of
    /// !0 that was never filled in, and cut off.
    #[test]
    fn a_chunk_cut_off_while_written_ends_the_record_as_truncated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let written = write_record(&path);
        let mut bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let last = summary.chunk_indexes.last().unwrap();
        let start = last.chunk_start_offset as usize;
        assert_eq!(bytes[start], mcap::records::op::CHUNK);
        bytes[start + 1..start + 9].copy_from_slice(&u64::MAX.to_le_bytes());
        bytes.truncate(start + last.chunk_length as usize / 2);
        std::fs::write(&path, &bytes).unwrap();
        let mut reader = RecordReader::open(&path).unwrap();
        let mut read = Vec::new();
        while let Some(message) = reader.next_message().unwrap() {
            read.push((message.log_time_ns, message.data.to_vec()));
        }
        assert_eq!(read, written[..2 * 210]);
        assert!(matches!(
            reader.completion(),
            Some(Completion::Truncated { .. })
        ));
    }

    /// A length that claims more than the file holds is damage, reported,
    /// and never a buffer that large.
    #[test]
    fn a_length_beyond_the_file_is_damage() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        write_record(&path);
        let mut bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        // The chunk of the second evaluation (log times from 1 s).
        let second = summary
            .chunk_indexes
            .iter()
            .find(|c| c.message_start_time == 1_000_000_000)
            .unwrap();
        let start = second.chunk_start_offset as usize;
        bytes[start + 1..start + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let mut reader = RecordReader::open(&path).unwrap();
        let mut messages = 0;
        let err = loop {
            match reader.next_message() {
                Ok(Some(_)) => messages += 1,
                Ok(None) => panic!("a damaged record read as whole"),
                Err(err) => break err,
            }
        };
        assert_eq!(messages, 210);
        assert!(matches!(err, ReadError::Corrupt { .. }), "{err}");
    }

    #[test]
    fn dropping_a_reader_early_stops_its_thread() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        write_record(&path);
        for _ in 0..50 {
            let mut reader = RecordReader::open(&path).unwrap();
            assert!(reader.next_message().unwrap().is_some());
        }
    }
}
