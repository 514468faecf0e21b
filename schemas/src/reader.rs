//! The raw message stream of a record, with bounded memory.
//!
//! It reads linearly from the start, so a file whose writer was killed (no
//! summary, no footer, perhaps half a chunk at the end) is read up to the
//! last complete chunk; [`Completion`] says which kind of file it was.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::thread::JoinHandle;

use bytes::Bytes;

use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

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

/// A channel of the record, as its messages refer to it.
#[derive(Debug)]
struct Channel {
    topic: String,
    schema_name: String,
    /// The record contract's topic of that name, looked up once.
    contract: Option<Topic>,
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

/// The longest record a writer makes, as far as telling a cut from damage
/// goes: chunks are megabytes (ours 4 MiB); a camera image a few.
const PLAUSIBLE_RECORD_BYTES: u64 = 1 << 30;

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
    schemas: HashMap<u16, String>,
    /// By channel id.
    channels: Vec<Option<Arc<Channel>>>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Messages handed out so far, by channel id.
    counts: Vec<u64>,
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
    reader: LinearReader,
    bytes_read: Arc<AtomicU64>,
    saw_record: bool,
    saw_footer: bool,
    /// Where the next record starts: the end of the last complete one.
    consumed: u64,
    decompressors: SyncSender<Job>,
    /// The file's length when it was opened: what is read of a file still
    /// being written, and the most any record in it can be.
    file_len: u64,
}

/// A chunk for a decompressing thread, and where its records go.
struct Job {
    compression: String,
    uncompressed_size: u64,
    /// The file's length: a chunk claiming to be larger is decompressed as
    /// it goes, never into a buffer of the size it claims.
    file_len: u64,
    uncompressed_crc: u32,
    data: Vec<u8>,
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
                    let _ = job.done.send(decompress(&job, zstd.as_mut()));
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
    fn offset(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    fn corrupt(&self, source: mcap::McapError) -> ReadError {
        if self.saw_record {
            ReadError::Corrupt {
                path: self.path.clone(),
                offset: self.consumed,
                source,
            }
        } else {
            ReadError::NotMcap {
                path: self.path.clone(),
                source,
            }
        }
    }

    /// The next block, `None` once the end or a failure has been sent.
    fn next_block(&mut self) -> Block {
        loop {
            let event = match self.reader.next_event() {
                None => {
                    return Block::End {
                        saw_footer: self.saw_footer,
                        offset: self.consumed,
                    };
                }
                // The writer streams a chunk out behind a header of length
                // !0 and writes the length when the chunk is done: a chunk
                // with that length is the one a killed writer was in.
                Some(Err(mcap::McapError::RecordTooLarge {
                    opcode: mcap::records::op::CHUNK,
                    len: u64::MAX,
                })) if self.saw_record => {
                    return Block::End {
                        saw_footer: self.saw_footer,
                        offset: self.consumed,
                    };
                }
                // A record running past the end of the file, of a length a
                // writer makes: the file was cut inside it. (A length no
                // writer makes is damage.)
                Some(Err(mcap::McapError::RecordTooLarge { len, .. }))
                    if self.saw_record && len <= PLAUSIBLE_RECORD_BYTES =>
                {
                    return Block::End {
                        saw_footer: self.saw_footer,
                        offset: self.consumed,
                    };
                }
                Some(Err(source)) => return Block::Failed(self.corrupt(source)),
                Some(Ok(event)) => event,
            };
            match event {
                LinearReadEvent::ReadRequest(hint) => {
                    // Never more than the file holds: a length field that
                    // claims gigabytes does not make a buffer that large.
                    let left = self.file_len.saturating_sub(self.offset());
                    let want = usize::try_from(left)
                        .unwrap_or(usize::MAX)
                        .min(hint.max(256 * 1024));
                    let buf = self.reader.insert(want);
                    let n = match read_some(&mut self.file, buf) {
                        Ok(n) => n,
                        Err(source) => {
                            return Block::Failed(ReadError::Io {
                                path: self.path.clone(),
                                source,
                            });
                        }
                    };
                    self.reader.notify_read(n);
                    self.bytes_read.fetch_add(n as u64, Ordering::Relaxed);
                    if n == 0 {
                        // End of file before the reader was done: the
                        // writer never finished this file.
                        if !self.saw_record {
                            return Block::Failed(self.corrupt(mcap::McapError::UnexpectedEof));
                        }
                        return Block::End {
                            saw_footer: self.saw_footer,
                            offset: self.consumed,
                        };
                    }
                }
                LinearReadEvent::Record { data, opcode } => {
                    self.saw_record = true;
                    let start = self.consumed;
                    self.consumed += 9 + data.len() as u64;
                    match opcode {
                        mcap::records::op::CHUNK => {
                            let chunk = match ChunkFields::parse(data) {
                                Ok(chunk) => chunk,
                                Err(source) => {
                                    self.consumed = start;
                                    return Block::Failed(self.corrupt(source));
                                }
                            };
                            let (done, records) = std::sync::mpsc::sync_channel(1);
                            let job = Job {
                                compression: chunk.compression,
                                uncompressed_size: chunk.uncompressed_size,
                                file_len: self.file_len,
                                uncompressed_crc: chunk.uncompressed_crc,
                                data: chunk.records.to_vec(),
                                done,
                            };
                            if self.decompressors.send(job).is_err() {
                                return Block::Failed(ReadError::Io {
                                    path: self.path.clone(),
                                    source: std::io::Error::other(
                                        "the decompressing threads stopped",
                                    ),
                                });
                            }
                            return Block::Chunk {
                                offset: start,
                                records,
                            };
                        }
                        mcap::records::op::FOOTER => self.saw_footer = true,
                        mcap::records::op::SCHEMA
                        | mcap::records::op::CHANNEL
                        | mcap::records::op::METADATA
                        | mcap::records::op::MESSAGE => {
                            return Block::Record {
                                opcode,
                                offset: start,
                                body: data.to_vec(),
                            };
                        }
                        _ => {}
                    }
                }
            }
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

/// A chunk's records: decompressed and, when the writer stored one, checked
/// against the CRC of the uncompressed bytes. A chunk's claimed size is
/// trusted for a buffer only up to the file's length; beyond it the chunk
/// is decompressed into a buffer that grows with what actually comes out,
/// and refused as soon as that passes the claim.
fn decompress(
    job: &Job,
    zstd: Option<&mut zstd::bulk::Decompressor<'static>>,
) -> Result<Vec<u8>, mcap::McapError> {
    let size = job.uncompressed_size;
    let bad = |e: std::io::Error| mcap::McapError::DecompressionError(e.to_string());
    let believable = size <= job.file_len;
    let records = match (job.compression.as_str(), zstd) {
        ("", _) => job.data.clone(),
        ("zstd", Some(zstd)) if believable => {
            zstd.decompress(&job.data, size as usize).map_err(bad)?
        }
        ("zstd", _) => {
            let decoder = zstd::stream::read::Decoder::with_buffer(&job.data[..]).map_err(bad)?;
            read_at_most(decoder, size, job.data.len())?
        }
        ("lz4", _) => read_at_most(
            lz4_flex::frame::FrameDecoder::new(&job.data[..]),
            size,
            job.data.len(),
        )?,
        (other, _) => return Err(mcap::McapError::UnsupportedCompression(other.to_owned())),
    };
    if records.len() as u64 != size {
        return Err(mcap::McapError::UnexpectedEoc);
    }
    if job.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&records);
        if crc != job.uncompressed_crc {
            return Err(mcap::McapError::BadChunkCrc {
                saved: job.uncompressed_crc,
                calculated: crc,
            });
        }
    }
    Ok(records)
}

/// Everything `source` gives, up to one byte more than `limit` (so that too
/// much shows), in a buffer that starts at `hint` bytes and grows with the
/// data.
fn read_at_most(source: impl Read, limit: u64, hint: usize) -> Result<Vec<u8>, mcap::McapError> {
    let mut out = Vec::with_capacity(hint.min(usize::try_from(limit).unwrap_or(usize::MAX)));
    source
        .take(limit.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(|e| mcap::McapError::DecompressionError(e.to_string()))?;
    Ok(out)
}

/// The fields of a record's body, read in order, each length checked
/// against what is left (the `mcap` crate's parser reserves whatever a
/// string's length claims).
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
}

/// A field that runs past the end of its record.
fn overrun(at: usize, message: String) -> mcap::McapError {
    mcap::McapError::Parse(binrw::Error::AssertFail {
        pos: at as u64,
        message,
    })
}

impl<'a> Fields<'a> {
    fn new(body: &'a [u8]) -> Fields<'a> {
        Fields { body, at: 0 }
    }

    fn take(&mut self, n: u64) -> Result<&'a [u8], mcap::McapError> {
        let left = self.body.len() - self.at;
        match usize::try_from(n) {
            Ok(n) if n <= left => {
                let field = &self.body[self.at..self.at + n];
                self.at += n;
                Ok(field)
            }
            _ => Err(overrun(
                self.at,
                format!("a field of {n} bytes runs past the end of its record ({left} bytes left)"),
            )),
        }
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], mcap::McapError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N as u64)?);
        Ok(out)
    }

    fn u16(&mut self) -> Result<u16, mcap::McapError> {
        Ok(u16::from_le_bytes(self.array()?))
    }

    fn u32(&mut self) -> Result<u32, mcap::McapError> {
        Ok(u32::from_le_bytes(self.array()?))
    }

    fn u64(&mut self) -> Result<u64, mcap::McapError> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    fn string(&mut self) -> Result<String, mcap::McapError> {
        let at = self.at;
        let n = self.u32()?;
        let bytes = self.take(u64::from(n))?;
        String::from_utf8(bytes.to_vec())
            .map_err(|_| overrun(at, "a string that is not UTF-8".into()))
    }

    fn map(&mut self) -> Result<BTreeMap<String, String>, mcap::McapError> {
        let n = self.u32()?;
        let mut entries = Fields::new(self.take(u64::from(n))?);
        let mut map = BTreeMap::new();
        while entries.at < entries.body.len() {
            let key = entries.string()?;
            let value = entries.string()?;
            map.insert(key, value);
        }
        Ok(map)
    }
}

/// A Chunk record's header and its (compressed) records.
struct ChunkFields<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: String,
    records: &'a [u8],
}

impl<'a> ChunkFields<'a> {
    fn parse(body: &'a [u8]) -> Result<ChunkFields<'a>, mcap::McapError> {
        let mut fields = Fields::new(body);
        let _message_start_time = fields.u64()?;
        let _message_end_time = fields.u64()?;
        let uncompressed_size = fields.u64()?;
        let uncompressed_crc = fields.u32()?;
        let compression = fields.string()?;
        let n = fields.u64()?;
        let records = fields.take(n)?;
        Ok(ChunkFields {
            uncompressed_size,
            uncompressed_crc,
            compression,
            records,
        })
    }
}

/// Bytes of a Message record before its data: channel id, sequence, log
/// time, publish time.
const MESSAGE_HEADER_LEN: usize = 2 + 4 + 8 + 8;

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
            schemas: HashMap::new(),
            channels: Vec::new(),
            metadata: BTreeMap::new(),
            counts: Vec::new(),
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
        // Chunks come whole, to be decompressed by threads of our own; no
        // record is longer than the file.
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_skip_start_magic(from > 0)
            .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX));
        bytes_read.store(from, Ordering::Relaxed);
        let (decompressors, mut threads) = start_decompressors(path)?;
        let producer = Producer {
            path: path.to_owned(),
            file,
            reader: LinearReader::new_with_options(options),
            bytes_read: bytes_read.clone(),
            saw_record: from > 0,
            saw_footer: false,
            // After the magic, or where asked.
            consumed: from.max(8),
            decompressors,
            file_len,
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
        &self.metadata
    }

    /// Messages handed out so far, per topic.
    pub fn message_counts(&self) -> BTreeMap<String, u64> {
        let mut counts = BTreeMap::new();
        for (channel, &n) in self.channels.iter().zip(&self.counts) {
            if let Some(channel) = channel.as_ref().filter(|_| n > 0) {
                *counts.entry(channel.topic.clone()).or_insert(0) += n;
            }
        }
        counts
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

    /// The message of a Message record's `body`: its data a slice of
    /// `whole` when the body is one (a chunk's), else a copy. `None` for a
    /// channel the record never defined.
    fn message(
        &mut self,
        body: &[u8],
        whole: Option<(&Bytes, usize)>,
    ) -> Result<Option<RawMessage>, ReadError> {
        if body.len() < MESSAGE_HEADER_LEN {
            return Err(self.corrupt(mcap::McapError::UnexpectedEoc));
        }
        let id = usize::from(u16::from_le_bytes([body[0], body[1]]));
        let mut log_time = [0u8; 8];
        log_time.copy_from_slice(&body[6..14]);
        let Some(Some(channel)) = self.channels.get(id) else {
            return Ok(None);
        };
        self.counts[id] += 1;
        let data = match whole {
            Some((bytes, start)) => bytes.slice(start + MESSAGE_HEADER_LEN..start + body.len()),
            None => Bytes::copy_from_slice(&body[MESSAGE_HEADER_LEN..]),
        };
        Ok(Some(RawMessage {
            channel: channel.clone(),
            log_time_ns: u64::from_le_bytes(log_time),
            data,
        }))
    }

    /// Takes in one record other than a message: schemas, channels and
    /// metadata are kept, the rest passed over.
    fn other(&mut self, opcode: u8, body: &[u8]) -> Result<(), ReadError> {
        let corrupt = |source| self.corrupt(source);
        let mut fields = Fields::new(body);
        match opcode {
            mcap::records::op::SCHEMA => {
                let id = fields.u16().map_err(corrupt)?;
                let name = fields.string().map_err(corrupt)?;
                self.schemas.insert(id, name);
            }
            mcap::records::op::CHANNEL => {
                let id = fields.u16().map_err(corrupt)?;
                let schema_id = fields.u16().map_err(corrupt)?;
                let topic = fields.string().map_err(corrupt)?;
                let id = usize::from(id);
                if self.channels.len() <= id {
                    self.channels.resize(id + 1, None);
                    self.counts.resize(id + 1, 0);
                }
                self.channels[id] = Some(Arc::new(Channel {
                    contract: Topic::from_name(&topic),
                    schema_name: self.schemas.get(&schema_id).cloned().unwrap_or_default(),
                    topic,
                }));
            }
            mcap::records::op::METADATA => {
                let name = fields.string().map_err(corrupt)?;
                let metadata = fields.map().map_err(corrupt)?;
                self.metadata.insert(name, metadata);
            }
            _ => {}
        }
        Ok(())
    }

    /// The next message of the current chunk, `None` when it is used up.
    fn next_in_chunk(&mut self) -> Result<Option<RawMessage>, ReadError> {
        while self.position < self.chunk.len() {
            let rest = &self.chunk[self.position..];
            if rest.len() < 9 {
                return Err(self.corrupt(mcap::McapError::UnexpectedEoc));
            }
            let opcode = rest[0];
            let mut len = [0u8; 8];
            len.copy_from_slice(&rest[1..9]);
            let len = usize::try_from(u64::from_le_bytes(len)).unwrap_or(usize::MAX);
            if len > rest.len() - 9 {
                return Err(self.corrupt(mcap::McapError::UnexpectedEoc));
            }
            let start = self.position + 9;
            self.position = start + len;
            // The chunk is taken out while its records are read, so that
            // its messages are slices of it without another reference.
            let chunk = std::mem::take(&mut self.chunk);
            let body = &chunk[start..start + len];
            let result = if opcode == mcap::records::op::MESSAGE {
                self.message(body, Some((&chunk, start)))
            } else {
                self.other(opcode, body).map(|()| None)
            };
            self.chunk = chunk;
            if let Some(message) = result? {
                return Ok(Some(message));
            }
        }
        Ok(None)
    }

    /// The next message, or `None` at the end of the file (finished or cut).
    pub fn next_message(&mut self) -> Result<Option<RawMessage>, ReadError> {
        if self.failed || self.completion.is_some() {
            return Ok(None);
        }
        loop {
            match self.next_in_chunk() {
                Ok(Some(message)) => return Ok(Some(message)),
                Ok(None) => {}
                Err(err) => {
                    self.failed = true;
                    return Err(err);
                }
            }
            let block = match self.blocks.recv() {
                Ok(block) => block,
                Err(_) => {
                    self.failed = true;
                    return Err(ReadError::Io {
                        path: self.path.clone(),
                        source: std::io::Error::other("the reading thread stopped"),
                    });
                }
            };
            match block {
                Block::Chunk { offset, records } => match records.recv() {
                    Ok(Ok(records)) => {
                        self.block_offset = offset;
                        self.chunk = Bytes::from(records);
                        self.position = 0;
                    }
                    Ok(Err(source)) => {
                        self.failed = true;
                        return Err(ReadError::Corrupt {
                            path: self.path.clone(),
                            offset,
                            source,
                        });
                    }
                    Err(_) => {
                        self.failed = true;
                        return Err(ReadError::Io {
                            path: self.path.clone(),
                            source: std::io::Error::other("a decompressing thread stopped"),
                        });
                    }
                },
                Block::Record {
                    opcode,
                    offset,
                    body,
                } => {
                    self.block_offset = offset;
                    let result = if opcode == mcap::records::op::MESSAGE {
                        self.message(&body, None)
                    } else {
                        self.other(opcode, &body).map(|()| None)
                    };
                    match result {
                        Ok(Some(message)) => return Ok(Some(message)),
                        Ok(None) => {}
                        Err(err) => {
                            self.failed = true;
                            return Err(err);
                        }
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
                Block::Failed(err) => {
                    self.failed = true;
                    return Err(err);
                }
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
