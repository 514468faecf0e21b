//! The reader's sans-I/O core: what a record's bytes say, with no file and
//! no thread. [`Scanner`] turns the bytes it is given into the records of
//! the data section (chunks whole, still compressed), telling a cut (a
//! writer killed) from damage; [`decompress`] opens a chunk and checks its
//! CRC; [`Catalog`] keeps the schemas, channels and metadata and makes
//! messages of Message records; [`next_record`] walks a chunk's records.
//! The threaded reader ([`super::RecordReader`]) does the I/O around them;
//! the tests drive them from byte slices.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::sync::Arc;

use bytes::Bytes;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::RawMessage;
use crate::contract::Topic;

/// A channel of the record, as its messages refer to it.
#[derive(Debug)]
pub(crate) struct Channel {
    pub topic: String,
    pub schema_name: String,
    /// The record contract's topic of that name, looked up once.
    pub contract: Option<Topic>,
}

/// The longest record a writer makes, as far as telling a cut from damage
/// goes: chunks are megabytes (ours 4 MiB); a camera image a few.
const PLAUSIBLE_RECORD_BYTES: u64 = 1 << 30;

/// Bytes of a Message record before its data: channel id, sequence, log
/// time, publish time.
const MESSAGE_HEADER_LEN: usize = 2 + 4 + 8 + 8;

/// A chunk as the file holds it: compressed, with what its header says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct CompressedChunk {
    pub compression: String,
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub data: Vec<u8>,
}

/// What the scanner found next, in file order.
#[derive(Debug)]
pub(crate) enum Scanned {
    /// A record of the data section outside any chunk (schema, channel,
    /// metadata, or a message of an unchunked file), starting at `offset`.
    Record {
        opcode: u8,
        offset: u64,
        body: Vec<u8>,
    },
    /// A chunk, starting at `offset`.
    Chunk { offset: u64, chunk: CompressedChunk },
    /// The end: after the footer, or the file cut before it; `offset` is
    /// where the last complete record ends.
    End { saw_footer: bool, offset: u64 },
    /// Damage at `offset` (the start of the record found damaged).
    Corrupt {
        offset: u64,
        source: mcap::McapError,
    },
    /// Not an MCAP file at all (nothing in it read as a record).
    NotMcap(mcap::McapError),
}

/// What the scanner needs to go on.
#[derive(Debug)]
pub(crate) enum Step {
    /// Up to this many more bytes: [`Scanner::buffer`], then
    /// [`Scanner::filled`].
    Need(usize),
    /// The next item.
    Found(Scanned),
}

/// The data section's records from bytes fed in order.
pub(crate) struct Scanner {
    reader: LinearReader,
    saw_record: bool,
    saw_footer: bool,
    /// Where the next record starts: the end of the last complete one.
    consumed: u64,
    /// Bytes fed so far, counted from the start of the file.
    fed: u64,
    /// The file's length: no record is longer, no read asks for more.
    file_len: u64,
}

impl Scanner {
    /// A scanner of a file of `file_len` bytes fed from byte `from` (0: the
    /// start, its magic checked; else the start of a record).
    pub fn new(file_len: u64, from: u64) -> Scanner {
        // Chunks come whole, to be decompressed by the caller; no record is
        // longer than the file.
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_skip_start_magic(from > 0)
            .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX));
        Scanner {
            reader: LinearReader::new_with_options(options),
            saw_record: from > 0,
            saw_footer: false,
            // After the magic, or where asked.
            consumed: from.max(8),
            fed: from,
            file_len,
        }
    }

    fn corrupt(&self, source: mcap::McapError) -> Scanned {
        if self.saw_record {
            Scanned::Corrupt {
                offset: self.consumed,
                source,
            }
        } else {
            Scanned::NotMcap(source)
        }
    }

    fn end(&self) -> Scanned {
        Scanned::End {
            saw_footer: self.saw_footer,
            offset: self.consumed,
        }
    }

    /// The file's length when it was opened: what is read of a file still
    /// being written, and the most any record in it can be.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// Room for up to `want` bytes to be fed.
    pub fn buffer(&mut self, want: usize) -> &mut [u8] {
        self.reader.insert(want)
    }

    /// `n` bytes were put in the buffer; 0 is the end of the file, which
    /// ends the scan (returned).
    pub fn filled(&mut self, n: usize) -> Option<Scanned> {
        self.reader.notify_read(n);
        self.fed += n as u64;
        if n > 0 {
            return None;
        }
        // End of file before the reader was done: the writer never
        // finished this file.
        Some(if self.saw_record {
            self.end()
        } else {
            self.corrupt(mcap::McapError::UnexpectedEof)
        })
    }

    /// What comes next, or how many bytes it needs first.
    pub fn step(&mut self) -> Step {
        loop {
            let event = match self.reader.next_event() {
                None => return Step::Found(self.end()),
                // The writer streams a chunk out behind a header of length
                // !0 and writes the length when the chunk is done: a chunk
                // with that length is the one a killed writer was in.
                Some(Err(mcap::McapError::RecordTooLarge {
                    opcode: mcap::records::op::CHUNK,
                    len: u64::MAX,
                })) if self.saw_record => return Step::Found(self.end()),
                // A record running past the end of the file, of a length a
                // writer makes: the file was cut inside it. (A length no
                // writer makes is damage.)
                Some(Err(mcap::McapError::RecordTooLarge { len, .. }))
                    if self.saw_record && len <= PLAUSIBLE_RECORD_BYTES =>
                {
                    return Step::Found(self.end());
                }
                Some(Err(source)) => return Step::Found(self.corrupt(source)),
                Some(Ok(event)) => event,
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(hint) => {
                    // Never more than the file holds: a length field that
                    // claims gigabytes does not make a buffer that large.
                    let left = self.file_len.saturating_sub(self.fed);
                    let want = usize::try_from(left)
                        .unwrap_or(usize::MAX)
                        .min(hint.max(256 * 1024));
                    return Step::Need(want);
                }
                LinearReadEvent::Record { data, opcode } => (opcode, data),
            };
            self.saw_record = true;
            let offset = self.consumed;
            let end = offset + 9 + data.len() as u64;
            match opcode {
                mcap::records::op::CHUNK => {
                    return Step::Found(match ChunkFields::parse(data) {
                        Ok(fields) => {
                            let chunk = fields.compressed();
                            self.consumed = end;
                            Scanned::Chunk { offset, chunk }
                        }
                        Err(source) => self.corrupt(source),
                    });
                }
                mcap::records::op::SCHEMA
                | mcap::records::op::CHANNEL
                | mcap::records::op::METADATA
                | mcap::records::op::MESSAGE => {
                    let body = data.to_vec();
                    self.consumed = end;
                    return Step::Found(Scanned::Record {
                        opcode,
                        offset,
                        body,
                    });
                }
                mcap::records::op::FOOTER => {
                    self.saw_footer = true;
                    self.consumed = end;
                }
                _ => self.consumed = end,
            }
        }
    }
}

/// A chunk's records: decompressed and, when the writer stored one, checked
/// against the CRC of the uncompressed bytes. A chunk's claimed size is
/// trusted for a buffer only up to `file_len`; beyond it the chunk is
/// decompressed into a buffer that grows with what actually comes out, and
/// refused as soon as that passes the claim. `zstd` is a decompressor to
/// reuse, if the caller keeps one.
pub(crate) fn decompress(
    chunk: &CompressedChunk,
    file_len: u64,
    zstd: Option<&mut zstd::bulk::Decompressor<'static>>,
) -> Result<Vec<u8>, mcap::McapError> {
    let size = chunk.uncompressed_size;
    let bad = |e: std::io::Error| mcap::McapError::DecompressionError(e.to_string());
    let believable = size <= file_len;
    let data = &chunk.data[..];
    let records = match (chunk.compression.as_str(), zstd) {
        ("", _) => data.to_vec(),
        ("zstd", Some(zstd)) if believable => zstd.decompress(data, size as usize).map_err(bad)?,
        ("zstd", _) => {
            let decoder = zstd::stream::read::Decoder::with_buffer(data).map_err(bad)?;
            read_at_most(decoder, size, data.len())?
        }
        ("lz4", _) => read_at_most(lz4_flex::frame::FrameDecoder::new(data), size, data.len())?,
        (other, _) => return Err(mcap::McapError::UnsupportedCompression(other.to_owned())),
    };
    if records.len() as u64 != size {
        return Err(mcap::McapError::UnexpectedEoc);
    }
    if chunk.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&records);
        if crc != chunk.uncompressed_crc {
            return Err(mcap::McapError::BadChunkCrc {
                saved: chunk.uncompressed_crc,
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
    fn compressed(self) -> CompressedChunk {
        CompressedChunk {
            compression: self.compression,
            uncompressed_size: self.uncompressed_size,
            uncompressed_crc: self.uncompressed_crc,
            data: self.records.to_vec(),
        }
    }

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

/// The next record of a chunk's records from `*position`: its opcode and
/// where its body lies; `None` when the chunk is used up.
pub(crate) fn next_record(
    chunk: &[u8],
    position: &mut usize,
) -> Result<Option<(u8, std::ops::Range<usize>)>, mcap::McapError> {
    if *position >= chunk.len() {
        return Ok(None);
    }
    let rest = &chunk[*position..];
    if rest.len() < 9 {
        return Err(mcap::McapError::UnexpectedEoc);
    }
    let opcode = rest[0];
    let mut len = [0u8; 8];
    len.copy_from_slice(&rest[1..9]);
    let len = usize::try_from(u64::from_le_bytes(len)).unwrap_or(usize::MAX);
    if len > rest.len() - 9 {
        return Err(mcap::McapError::UnexpectedEoc);
    }
    let start = *position + 9;
    *position = start + len;
    Ok(Some((opcode, start..start + len)))
}

/// The schemas, channels and metadata of a record as they come, and the
/// messages handed out per channel.
#[derive(Debug, Default)]
pub(crate) struct Catalog {
    schemas: HashMap<u16, String>,
    /// By channel id.
    channels: Vec<Option<Arc<Channel>>>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Messages handed out so far, by channel id.
    counts: Vec<u64>,
}

impl Catalog {
    /// Takes in one record other than a message: schemas, channels and
    /// metadata are kept, the rest passed over.
    pub fn take(&mut self, opcode: u8, body: &[u8]) -> Result<(), mcap::McapError> {
        let mut fields = Fields::new(body);
        match opcode {
            mcap::records::op::SCHEMA => {
                let id = fields.u16()?;
                let name = fields.string()?;
                self.schemas.insert(id, name);
            }
            mcap::records::op::CHANNEL => {
                let id = fields.u16()?;
                let schema_id = fields.u16()?;
                let topic = fields.string()?;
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
                let name = fields.string()?;
                let metadata = fields.map()?;
                self.metadata.insert(name, metadata);
            }
            _ => {}
        }
        Ok(())
    }

    /// The message of a Message record's `body`: its data a slice of
    /// `whole` when the body is `whole[range]` (a chunk's), else a copy.
    /// `None` for a channel the record never defined.
    pub fn message(
        &mut self,
        body: &[u8],
        whole: Option<(&Bytes, std::ops::Range<usize>)>,
    ) -> Result<Option<RawMessage>, mcap::McapError> {
        if body.len() < MESSAGE_HEADER_LEN {
            return Err(mcap::McapError::UnexpectedEoc);
        }
        let id = usize::from(u16::from_le_bytes([body[0], body[1]]));
        let mut log_time = [0u8; 8];
        log_time.copy_from_slice(&body[6..14]);
        let Some(Some(channel)) = self.channels.get(id) else {
            return Ok(None);
        };
        self.counts[id] += 1;
        let data = match whole {
            Some((bytes, range)) => bytes.slice(range.start + MESSAGE_HEADER_LEN..range.end),
            None => Bytes::copy_from_slice(&body[MESSAGE_HEADER_LEN..]),
        };
        Ok(Some(RawMessage {
            channel: channel.clone(),
            log_time_ns: u64::from_le_bytes(log_time),
            data,
        }))
    }

    /// A record of a chunk or outside one: a message, or `None` (another
    /// record, taken in).
    pub fn record(
        &mut self,
        opcode: u8,
        body: &[u8],
        whole: Option<(&Bytes, std::ops::Range<usize>)>,
    ) -> Result<Option<RawMessage>, mcap::McapError> {
        if opcode == mcap::records::op::MESSAGE {
            self.message(body, whole)
        } else {
            self.take(opcode, body).map(|()| None)
        }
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
}

#[cfg(test)]
mod tests {
    use std::borrow::Cow;
    use std::io::Cursor;

    use super::*;

    /// How reading a byte slice ended.
    #[derive(Debug, PartialEq)]
    enum Ending {
        Finished,
        Truncated(u64),
        Corrupt(u64),
        NotMcap,
    }

    type Message = (String, u64, Vec<u8>);

    /// Reads `bytes` as a whole file with the core alone: scanner fed from
    /// the slice in small pieces, chunks decompressed, records walked.
    fn read_slice(bytes: &[u8]) -> (Vec<Message>, Catalog, Ending) {
        let mut scanner = Scanner::new(bytes.len() as u64, 0);
        let mut catalog = Catalog::default();
        let mut messages = Vec::new();
        let mut fed = 0;
        let keep = |message: Option<RawMessage>, messages: &mut Vec<Message>| {
            if let Some(m) = message {
                messages.push((m.topic().to_owned(), m.log_time_ns, m.data.to_vec()));
            }
        };
        loop {
            let scanned = match scanner.step() {
                Step::Found(scanned) => scanned,
                Step::Need(want) => {
                    // Seven bytes at a time: records straddle every feed.
                    let n = want.min(7).min(bytes.len() - fed);
                    scanner.buffer(n).copy_from_slice(&bytes[fed..fed + n]);
                    fed += n;
                    match scanner.filled(n) {
                        Some(end) => end,
                        None => continue,
                    }
                }
            };
            match scanned {
                Scanned::Record {
                    opcode,
                    body,
                    offset,
                } => match catalog.record(opcode, &body, None) {
                    Ok(message) => keep(message, &mut messages),
                    Err(_) => return (messages, catalog, Ending::Corrupt(offset)),
                },
                Scanned::Chunk { offset, chunk } => {
                    let Ok(records) = decompress(&chunk, bytes.len() as u64, None) else {
                        return (messages, catalog, Ending::Corrupt(offset));
                    };
                    let records = Bytes::from(records);
                    let mut position = 0;
                    loop {
                        match next_record(&records, &mut position) {
                            Ok(None) => break,
                            Ok(Some((opcode, range))) => {
                                let body = &records[range.clone()];
                                match catalog.record(opcode, body, Some((&records, range))) {
                                    Ok(message) => keep(message, &mut messages),
                                    Err(_) => return (messages, catalog, Ending::Corrupt(offset)),
                                }
                            }
                            Err(_) => return (messages, catalog, Ending::Corrupt(offset)),
                        }
                    }
                }
                Scanned::End { saw_footer, offset } => {
                    let ending = if saw_footer {
                        Ending::Finished
                    } else {
                        Ending::Truncated(offset)
                    };
                    return (messages, catalog, ending);
                }
                Scanned::Corrupt { offset, .. } => {
                    return (messages, catalog, Ending::Corrupt(offset));
                }
                Scanned::NotMcap(_) => return (messages, catalog, Ending::NotMcap),
            }
        }
    }

    /// A small record with every kind of record the format has: header,
    /// schema, channels, messages (in chunks, or not), metadata, an
    /// attachment, and the summary section's indexes, statistics and
    /// offsets, data end and footer. Its messages, as written.
    fn small_record(options: mcap::WriteOptions) -> (Vec<u8>, Vec<Message>) {
        let mut writer = options
            .chunk_size(Some(200))
            .create(Cursor::new(Vec::new()))
            .expect("writer");
        let schema = writer
            .add_schema("nonaped.v1.ValveCommand", "protobuf", b"descriptor")
            .expect("schema");
        let none = BTreeMap::new();
        let valves = writer
            .add_channel(schema, "/valves", "protobuf", &none)
            .expect("channel");
        let notes = writer
            .add_channel(0, "/notes", "json", &none)
            .expect("channel");
        let mut written = Vec::new();
        for i in 0..12u64 {
            let (channel, topic) = if i % 3 == 2 {
                (notes, "/notes")
            } else {
                (valves, "/valves")
            };
            let data: Vec<u8> = (0..(10 + i as u8 * 7)).map(|b| b ^ i as u8).collect();
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: i as u32,
                        log_time: 1_000 + i,
                        publish_time: 1_000 + i,
                    },
                    &data,
                )
                .expect("message");
            written.push((topic.to_owned(), 1_000 + i, data));
            if i == 5 {
                writer
                    .write_metadata(&mcap::records::Metadata {
                        name: "nonaped.run".into(),
                        metadata: BTreeMap::from([("seed".into(), "7".into())]),
                    })
                    .expect("metadata");
                writer
                    .attach(&mcap::Attachment {
                        log_time: 1,
                        create_time: 1,
                        name: "note.txt".into(),
                        media_type: "text/plain".into(),
                        data: Cow::Borrowed(b"an attachment"),
                    })
                    .expect("attachment");
            }
        }
        writer.finish().expect("finished");
        (writer.into_inner().into_inner(), written)
    }

    fn zstd() -> mcap::WriteOptions {
        mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd))
    }

    #[test]
    fn a_whole_record_gives_every_message_and_its_metadata() {
        for options in [
            zstd(),
            mcap::WriteOptions::new().compression(None),
            mcap::WriteOptions::new().use_chunks(false),
        ] {
            let (bytes, written) = small_record(options);
            let (messages, catalog, ending) = read_slice(&bytes);
            assert_eq!(ending, Ending::Finished);
            assert_eq!(messages, written);
            assert_eq!(catalog.metadata["nonaped.run"]["seed"], "7");
            assert_eq!(
                catalog.message_counts(),
                BTreeMap::from([("/notes".to_owned(), 4), ("/valves".to_owned(), 8)])
            );
        }
    }

    #[test]
    fn a_record_cut_at_any_byte_reads_a_prefix_and_says_where() {
        for options in [zstd(), mcap::WriteOptions::new().use_chunks(false)] {
            let (bytes, written) = small_record(options);
            let mut last_count = 0;
            for cut in 0..bytes.len() {
                let (messages, _, ending) = read_slice(&bytes[..cut]);
                assert_eq!(messages[..], written[..messages.len()], "cut at {cut}");
                assert!(
                    messages.len() >= last_count,
                    "cut at {cut}: fewer than before"
                );
                last_count = messages.len();
                match ending {
                    // Nothing that reads as a record yet: the magic and
                    // header, or less.
                    Ending::NotMcap => assert!(messages.is_empty(), "cut at {cut}"),
                    Ending::Truncated(offset) => {
                        assert!(offset <= cut as u64, "cut at {cut}: ends at {offset}")
                    }
                    // The footer whole, only the closing magic missing.
                    Ending::Finished => assert!(cut >= bytes.len() - 8, "cut at {cut}"),
                    other => panic!("cut at {cut}: {other:?}"),
                }
            }
            // Cut inside the summary (after the data end): every message is
            // there.
            assert_eq!(last_count, written.len());
        }
    }

    #[test]
    fn a_damaged_chunk_or_record_is_reported_where_it_starts() {
        let (bytes, _) = small_record(zstd());
        // A byte inside the first chunk's compressed records: the CRC (or
        // zstd itself) refuses it, at the chunk's start.
        let first_chunk = 8 + bytes[8..]
            .windows(1)
            .position(|w| w[0] == mcap::records::op::CHUNK)
            .expect("a chunk");
        let (_, _, whole) = read_slice(&bytes);
        assert_eq!(whole, Ending::Finished);
        let mut damaged = bytes.clone();
        let last = damaged.len() - 1;
        let inside = first_chunk + 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8 + 20;
        damaged[inside.min(last)] ^= 0x55;
        let (_, _, ending) = read_slice(&damaged);
        assert_eq!(ending, Ending::Corrupt(first_chunk as u64));
        // A length no writer makes, on the first record after the header.
        let mut huge = bytes.clone();
        let header_len = u64::from_le_bytes(bytes[9..17].try_into().expect("8 bytes"));
        let next = 8 + 9 + header_len as usize;
        huge[next + 1..next + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let (messages, _, ending) = read_slice(&huge);
        assert!(messages.is_empty());
        assert_eq!(ending, Ending::Corrupt(next as u64));
        // Not MCAP at all.
        assert_eq!(read_slice(b"not a record at all").2, Ending::NotMcap);
    }

    #[test]
    fn chunk_records_are_walked_and_a_cut_one_is_refused() {
        // Two records: opcode, length, body.
        let mut chunk = vec![mcap::records::op::MESSAGE];
        chunk.extend(3u64.to_le_bytes());
        chunk.extend([1, 2, 3]);
        chunk.push(mcap::records::op::CHANNEL);
        chunk.extend(0u64.to_le_bytes());
        let mut position = 0;
        assert_eq!(
            next_record(&chunk, &mut position).expect("ok"),
            Some((mcap::records::op::MESSAGE, 9..12))
        );
        assert_eq!(
            next_record(&chunk, &mut position).expect("ok"),
            Some((mcap::records::op::CHANNEL, 21..21))
        );
        assert_eq!(next_record(&chunk, &mut position).expect("ok"), None);
        for cut in 1..chunk.len() {
            let mut position = 0;
            let walked: Result<Vec<_>, _> =
                std::iter::from_fn(|| next_record(&chunk[..cut], &mut position).transpose())
                    .collect();
            // Whole records before the cut, then a refusal, unless the
            // cut falls between records.
            assert_eq!(walked.is_ok(), cut == 12, "cut at {cut}");
        }
        // A message shorter than its header, or on an unknown channel.
        let mut catalog = Catalog::default();
        assert!(catalog.message(&[0; 5], None).is_err());
        assert!(catalog.message(&[0; 22], None).expect("ok").is_none());
    }
}
