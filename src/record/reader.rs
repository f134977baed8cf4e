//! Reading recordings: [`open`] (streaming iteration with checks), [`replay`] (through a
//! [`Hub`], as online) and [`info`] (a summary of a file).
//!
//! The reader makes one linear pass over the file with the sans-io MCAP reader, fed in blocks
//! of at most 4 MiB, so memory stays bounded by the largest chunk (about 1 MiB plus one message)
//! whatever the file size. Messages come in file order, which for granflow recordings is
//! log-time order (checked per channel). Checks:
//! - chunk CRCs are verified before any message of the chunk is returned (a chunk is used
//!   whole or not at all); the data section CRC, summary CRC, footer and end magic are verified
//!   when the iteration reaches them; unknown opcodes, unknown channels, undecodable or
//!   malformed messages are errors ([`RecordError::Corrupt`], never a panic);
//! - the header, frame and contact topics must carry the `granflow.v1` schemas and the header
//!   must have [`proto::SCHEMA_VERSION`] ([`RecordError::WrongSchema`] otherwise);
//! - a file without the final MCAP magic (a killed run) is read up to its last complete chunk;
//!   reaching its end is not an error but yields a warning ([`Recording::warnings`]) and
//!   [`Recording::recovered`] says how much was read.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::fmt;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{op, Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::{McapError, MAGIC};

use super::{
    sim_time_ns, RecordError, CONFIG_ATTACHMENT, ENCODING, METADATA_NAME, TOPIC_CONTACTS,
    TOPIC_FRAME, TOPIC_HEADER,
};
use crate::stream::proto;
use crate::stream::{Consumer, Hub, HubReport, Message, DEFAULT_CAPACITY};

/// Largest amount of file data handed to the MCAP reader at once. Unit: bytes.
const READ_BLOCK: usize = 4 << 20;
/// Largest record (and decompressed chunk) accepted. Unit: bytes.
const MAX_RECORD: usize = 1 << 30;

/// How much of a truncated recording (no summary or footer, e.g. a killed run) was usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovered {
    /// MCAP messages read (all topics, header included).
    pub messages: u64,
    /// Frames among them.
    pub frames: u64,
    /// Bytes up to the end of the last complete record. Unit: bytes.
    pub bytes_read: u64,
    /// File size. Unit: bytes.
    pub bytes_total: u64,
}

impl fmt::Display for Recovered {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let pct = if self.bytes_total > 0 {
            100.0 * self.bytes_read as f64 / self.bytes_total as f64
        } else {
            0.0
        };
        write!(
            f,
            "recovered {} messages ({} frames) from the first {} of {} bytes ({pct:.1} %)",
            self.messages, self.frames, self.bytes_read, self.bytes_total
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Header,
    Frame,
    Contacts,
    Other,
}

#[derive(Debug, Clone)]
struct SchemaInfo {
    name: String,
    encoding: String,
}

#[derive(Debug, Clone)]
struct ChannelInfo {
    topic: String,
    schema_id: u16,
    schema_name: String,
    kind: Kind,
}

enum Item {
    Message {
        kind: Kind,
        log_time: u64,
        data: Vec<u8>,
    },
    Metadata(Metadata),
    Attachment {
        name: String,
        data: Vec<u8>,
    },
}

/// A problem found while handling one record (turned into a [`RecordError`] with the context).
enum Problem {
    Corrupt(String),
    WrongSchema { found: String, expected: String },
}

impl From<McapError> for Problem {
    fn from(e: McapError) -> Self {
        Problem::Corrupt(describe(&e))
    }
}

fn describe(e: &McapError) -> String {
    match e {
        McapError::Parse(p) => format!("record parse failed: {p}"),
        other => other.to_string(),
    }
}

fn corrupt(detail: impl Into<String>) -> Problem {
    Problem::Corrupt(detail.into())
}

fn opcode_name(opcode: u8) -> String {
    let name = match opcode {
        op::HEADER => "Header",
        op::FOOTER => "Footer",
        op::SCHEMA => "Schema",
        op::CHANNEL => "Channel",
        op::MESSAGE => "Message",
        op::CHUNK => "Chunk",
        op::MESSAGE_INDEX => "MessageIndex",
        op::CHUNK_INDEX => "ChunkIndex",
        op::ATTACHMENT => "Attachment",
        op::ATTACHMENT_INDEX => "AttachmentIndex",
        op::STATISTICS => "Statistics",
        op::METADATA => "Metadata",
        op::METADATA_INDEX => "MetadataIndex",
        op::SUMMARY_OFFSET => "SummaryOffset",
        op::DATA_END => "DataEnd",
        _ => return format!("unknown opcode {opcode:#04x}"),
    };
    format!("{name} ({opcode:#04x})")
}

/// Counters gathered during the pass (for [`info`]).
#[derive(Debug, Default, Clone)]
struct Stats {
    library: String,
    chunks: u64,
    compressions: BTreeSet<String>,
    chunk_compressed: u64,
    chunk_uncompressed: u64,
    message_indexes: u64,
    chunk_indexes: u64,
    data_end: bool,
    footer: bool,
    statistics: bool,
    messages: u64,
    frames: u64,
    per_channel: BTreeMap<u16, u64>,
    attachments: Vec<String>,
    metadata: Vec<String>,
}

#[derive(Default)]
struct State {
    records: u64,
    schemas: HashMap<u16, SchemaInfo>,
    channels: HashMap<u16, ChannelInfo>,
    last_log_time: HashMap<u16, u64>,
    pending: VecDeque<Item>,
    in_summary: bool,
    stats: Stats,
}

/// A field of an MCAP record body (the MCAP specification's primitive types).
#[derive(Clone, Copy)]
enum Field {
    U16,
    U32,
    U64,
    /// uint32 byte length, then UTF-8 bytes.
    Str,
    /// uint32 byte length, then (Str, Str) entries filling it exactly.
    Map,
    /// uint32 length, then bytes.
    Bytes32,
    /// uint64 length, then bytes.
    Bytes64,
    /// The rest of the body.
    Rest,
}

/// The body layout of each record that `mcap::parse_record` is asked to parse.
fn layout(opcode: u8) -> Option<&'static [Field]> {
    use Field::*;
    Some(match opcode {
        op::HEADER => &[Str, Str],
        op::SCHEMA => &[U16, Str, Str, Bytes32],
        op::CHANNEL => &[U16, U16, Str, Str, Map],
        op::MESSAGE => &[U16, U32, U64, U64, Rest],
        op::CHUNK => &[U64, U64, U64, U32, Str, Bytes64],
        op::ATTACHMENT => &[U64, U64, Str, Str, Bytes64, U32],
        op::METADATA => &[Str, Map],
        _ => return None,
    })
}

/// Whether every length inside a record body fits the body. The mcap crate allocates the length a
/// string or byte field declares before it reads the bytes, so a damaged length (a flipped bit)
/// would otherwise ask for gigabytes; checked here, by hand, before `mcap::parse_record`.
fn layout_ok(opcode: u8, body: &[u8]) -> bool {
    let Some(fields) = layout(opcode) else {
        return true;
    };
    let len_at = |p: usize, w: usize| -> Option<usize> {
        let b = body.get(p..p.checked_add(w)?)?;
        let mut v = [0u8; 8];
        v[..w].copy_from_slice(b);
        usize::try_from(u64::from_le_bytes(v)).ok()
    };
    // the end of a field starting at p, within `end`
    let skip = |p: usize, w: usize, end: usize| -> Option<usize> {
        let n = len_at(p, w)?;
        let e = p.checked_add(w)?.checked_add(n)?;
        (e <= end).then_some(e)
    };
    let walk = || -> Option<bool> {
        let mut p = 0usize;
        for f in fields {
            p = match f {
                Field::U16 => p + 2,
                Field::U32 => p + 4,
                Field::U64 => p + 8,
                Field::Str | Field::Bytes32 => skip(p, 4, body.len())?,
                Field::Bytes64 => skip(p, 8, body.len())?,
                Field::Rest => body.len(),
                Field::Map => {
                    let end = skip(p, 4, body.len())?;
                    let mut q = p + 4;
                    while q < end {
                        q = skip(skip(q, 4, end)?, 4, end)?;
                    }
                    end
                }
            };
            if p > body.len() {
                return Some(false);
            }
        }
        Some(true)
    };
    walk().unwrap_or(false)
}

/// `mcap::parse_record`, after [`layout_ok`].
fn parse_checked(opcode: u8, body: &[u8]) -> Result<Record<'_>, Problem> {
    if !layout_ok(opcode, body) {
        return Err(corrupt(format!(
            "{} record with inconsistent lengths",
            opcode_name(opcode)
        )));
    }
    Ok(mcap::parse_record(opcode, body)?)
}

impl State {
    fn schema(&mut self, body: &[u8]) -> Result<(), Problem> {
        let Record::Schema { header, .. } = parse_checked(op::SCHEMA, body)? else {
            return Err(corrupt("schema record did not parse as a schema"));
        };
        if header.id == 0 {
            return Err(corrupt("schema with id 0"));
        }
        if let Some(old) = self.schemas.get(&header.id) {
            if old.name != header.name || old.encoding != header.encoding {
                return Err(corrupt(format!(
                    "schema {} redefined ({} then {})",
                    header.id, old.name, header.name
                )));
            }
            return Ok(());
        }
        self.schemas.insert(
            header.id,
            SchemaInfo {
                name: header.name,
                encoding: header.encoding,
            },
        );
        Ok(())
    }

    fn channel(&mut self, body: &[u8]) -> Result<(), Problem> {
        let Record::Channel(ch) = parse_checked(op::CHANNEL, body)? else {
            return Err(corrupt("channel record did not parse as a channel"));
        };
        if let Some(old) = self.channels.get(&ch.id) {
            if old.topic != ch.topic || old.schema_id != ch.schema_id {
                return Err(corrupt(format!("channel {} redefined", ch.id)));
            }
            return Ok(());
        }
        let schema = if ch.schema_id == 0 {
            None
        } else {
            Some(self.schemas.get(&ch.schema_id).ok_or_else(|| {
                corrupt(format!(
                    "channel {} refers to unknown schema {}",
                    ch.topic, ch.schema_id
                ))
            })?)
        };
        let (kind, expected) = match ch.topic.as_str() {
            TOPIC_HEADER => (Kind::Header, proto::RUN_HEADER_NAME),
            TOPIC_FRAME => (Kind::Frame, proto::FRAME_NAME),
            TOPIC_CONTACTS => (Kind::Contacts, proto::CONTACT_RECORD_NAME),
            _ => (Kind::Other, ""),
        };
        let schema_name = schema.map_or(String::new(), |s| s.name.clone());
        if kind != Kind::Other {
            let encoding = schema.map_or("", |s| s.encoding.as_str());
            if schema_name != expected || encoding != ENCODING || ch.message_encoding != ENCODING {
                return Err(Problem::WrongSchema {
                    found: format!(
                        "schema '{}' (schema encoding '{encoding}', message encoding '{}') on {}",
                        schema_name, ch.message_encoding, ch.topic
                    ),
                    expected: format!("schema '{expected}' ({ENCODING})"),
                });
            }
        }
        self.channels.insert(
            ch.id,
            ChannelInfo {
                topic: ch.topic,
                schema_id: ch.schema_id,
                schema_name,
                kind,
            },
        );
        Ok(())
    }

    fn message(&mut self, body: &[u8], out: &mut Vec<Item>) -> Result<(), Problem> {
        let Record::Message { header, data } = parse_checked(op::MESSAGE, body)? else {
            return Err(corrupt("message record did not parse as a message"));
        };
        let ch = self
            .channels
            .get(&header.channel_id)
            .ok_or_else(|| corrupt(format!("message on unknown channel {}", header.channel_id)))?;
        if let Some(&last) = self.last_log_time.get(&header.channel_id) {
            if header.log_time < last {
                return Err(corrupt(format!(
                    "log time goes backwards on {} ({} ns after {} ns)",
                    ch.topic, header.log_time, last
                )));
            }
        }
        self.last_log_time
            .insert(header.channel_id, header.log_time);
        self.stats.messages += 1;
        *self.stats.per_channel.entry(header.channel_id).or_default() += 1;
        if ch.kind == Kind::Frame {
            self.stats.frames += 1;
        }
        if ch.kind != Kind::Other {
            out.push(Item::Message {
                kind: ch.kind,
                log_time: header.log_time,
                data: data.into_owned(),
            });
        }
        Ok(())
    }

    /// Reads the records of one chunk (CRC checked before any record is used).
    fn chunk(&mut self, body: &[u8]) -> Result<(), Problem> {
        let Record::Chunk { header, data } = parse_checked(op::CHUNK, body)? else {
            return Err(corrupt("chunk record did not parse as a chunk"));
        };
        self.stats.chunks += 1;
        self.stats.chunk_compressed += data.len() as u64;
        self.stats.chunk_uncompressed += header.uncompressed_size;
        self.stats
            .compressions
            .insert(if header.compression.is_empty() {
                "none".to_string()
            } else {
                header.compression.clone()
            });

        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_prevalidate_chunk_crcs(true)
                .with_validate_chunk_crcs(true)
                .with_record_length_limit(MAX_RECORD),
        );
        let mut prefix = [0u8; 9];
        prefix[0] = op::CHUNK;
        prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
        let total = prefix.len() + body.len();
        let mut pos = 0usize;
        let mut out = Vec::new();
        loop {
            let need = match reader.next_event() {
                None => break,
                Some(Err(e)) => return Err(corrupt(format!("in chunk: {}", describe(&e)))),
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    match opcode {
                        op::SCHEMA => self.schema(data)?,
                        op::CHANNEL => self.channel(data)?,
                        op::MESSAGE => self.message(data, &mut out)?,
                        other => {
                            return Err(corrupt(format!(
                                "unexpected record {} inside a chunk",
                                opcode_name(other)
                            )))
                        }
                    }
                    continue;
                }
                Some(Ok(LinearReadEvent::ReadRequest(n))) => n,
            };
            let n = need.min(total - pos);
            if n == 0 {
                reader.notify_read(0);
                continue;
            }
            let dst = reader.insert(n);
            let mut done = 0;
            while done < n {
                let p = pos + done;
                let (src, at) = if p < prefix.len() {
                    (&prefix[..], p)
                } else {
                    (body, p - prefix.len())
                };
                let k = (src.len() - at).min(n - done);
                dst[done..done + k].copy_from_slice(&src[at..at + k]);
                done += k;
            }
            reader.notify_read(n);
            pos += n;
        }
        self.pending.extend(out);
        Ok(())
    }

    /// One top-level record: the first must be the Header; after DataEnd the record belongs to
    /// the summary section.
    fn handle(&mut self, opcode: u8, body: &[u8]) -> Result<(), Problem> {
        self.records += 1;
        if self.records == 1 && opcode != op::HEADER {
            return Err(corrupt(format!(
                "the first record is {}, not a Header",
                opcode_name(opcode)
            )));
        }
        if self.in_summary {
            self.summary_record(opcode, body)
        } else {
            self.data_record(opcode, body)
        }
    }

    /// A record of the summary section (after DataEnd): indexes are counted, the statistics
    /// checked against the data section, the footer noted; anything else is corrupt.
    fn summary_record(&mut self, opcode: u8, body: &[u8]) -> Result<(), Problem> {
        match opcode {
            op::SCHEMA
            | op::CHANNEL
            | op::ATTACHMENT_INDEX
            | op::METADATA_INDEX
            | op::SUMMARY_OFFSET => {}
            op::CHUNK_INDEX => self.stats.chunk_indexes += 1,
            op::STATISTICS => self.statistics(body)?,
            op::FOOTER => self.stats.footer = true,
            other => {
                return Err(corrupt(format!(
                    "unexpected record {} in the summary section",
                    opcode_name(other)
                )))
            }
        }
        Ok(())
    }

    /// The Statistics record: its message and chunk counts must be those of the data section.
    fn statistics(&mut self, body: &[u8]) -> Result<(), Problem> {
        let Record::Statistics(s) = parse_checked(op::STATISTICS, body)? else {
            return Err(corrupt("statistics record did not parse"));
        };
        if s.message_count != self.stats.messages || u64::from(s.chunk_count) != self.stats.chunks {
            return Err(corrupt(format!(
                "statistics say {} messages in {} chunks, the data section has {} in {}",
                s.message_count, s.chunk_count, self.stats.messages, self.stats.chunks
            )));
        }
        self.stats.statistics = true;
        Ok(())
    }

    /// A record of the data section (up to and including DataEnd).
    fn data_record(&mut self, opcode: u8, body: &[u8]) -> Result<(), Problem> {
        match opcode {
            op::HEADER => self.header(body)?,
            op::SCHEMA => self.schema(body)?,
            op::CHANNEL => self.channel(body)?,
            op::MESSAGE => {
                let mut out = Vec::new();
                self.message(body, &mut out)?;
                self.pending.extend(out);
            }
            op::CHUNK => self.chunk(body)?,
            op::MESSAGE_INDEX => self.stats.message_indexes += 1,
            op::ATTACHMENT => self.attachment(body)?,
            op::METADATA => self.metadata(body)?,
            op::DATA_END => {
                self.stats.data_end = true;
                self.in_summary = true;
            }
            other => {
                return Err(corrupt(format!(
                    "unexpected record {} in the data section",
                    opcode_name(other)
                )))
            }
        }
        Ok(())
    }

    /// The MCAP Header record (only as the first record): the writer's library.
    fn header(&mut self, body: &[u8]) -> Result<(), Problem> {
        if self.records != 1 {
            return Err(corrupt("a second Header record"));
        }
        let Record::Header(h) = parse_checked(op::HEADER, body)? else {
            return Err(corrupt("header record did not parse"));
        };
        self.stats.library = h.library;
        Ok(())
    }

    /// An Attachment record: its name noted, its data queued.
    fn attachment(&mut self, body: &[u8]) -> Result<(), Problem> {
        let Record::Attachment { header, data, .. } = parse_checked(op::ATTACHMENT, body)? else {
            return Err(corrupt("attachment record did not parse"));
        };
        self.stats.attachments.push(header.name.clone());
        self.pending.push_back(Item::Attachment {
            name: header.name,
            data: data.into_owned(),
        });
        Ok(())
    }

    /// A Metadata record: its name noted, the record queued.
    fn metadata(&mut self, body: &[u8]) -> Result<(), Problem> {
        let Record::Metadata(m) = parse_checked(op::METADATA, body)? else {
            return Err(corrupt("metadata record did not parse"));
        };
        self.stats.metadata.push(m.name.clone());
        self.pending.push_back(Item::Metadata(m));
        Ok(())
    }
}

/// One linear pass over the file.
struct Scanner {
    path: PathBuf,
    file: File,
    total: u64,
    reader: LinearReader,
    /// End of the last complete top-level record. Unit: bytes.
    offset: u64,
    ends_with_magic: bool,
    done: bool,
    truncated: bool,
    /// The pass reached the end magic with every check passed.
    complete: bool,
    st: State,
}

enum Step {
    Read(usize),
    Handled(u64, Result<(), Problem>),
    End,
    Failed(McapError),
}

impl Scanner {
    fn new(path: &Path) -> Result<Scanner, RecordError> {
        let io = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = File::open(path).map_err(io)?;
        let total = file.metadata().map_err(io)?.len();
        let mut ends_with_magic = false;
        if total >= 2 * MAGIC.len() as u64 {
            let mut tail = [0u8; 8];
            file.seek(SeekFrom::End(-(MAGIC.len() as i64)))
                .map_err(io)?;
            file.read_exact(&mut tail).map_err(io)?;
            ends_with_magic = tail[..] == *MAGIC;
            file.seek(SeekFrom::Start(0)).map_err(io)?;
        }
        let limit = usize::try_from(total)
            .unwrap_or(usize::MAX)
            .clamp(64, MAX_RECORD);
        let reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_emit_chunks(true)
                .with_validate_data_section_crc(true)
                .with_validate_summary_section_crc(true)
                .with_check_finishes_after_end_magic(true)
                .with_record_length_limit(limit),
        );
        Ok(Scanner {
            path: path.to_path_buf(),
            file,
            total,
            reader,
            offset: MAGIC.len() as u64,
            ends_with_magic,
            done: false,
            truncated: false,
            complete: false,
            st: State::default(),
        })
    }

    fn error(&self, p: Problem) -> RecordError {
        match p {
            Problem::Corrupt(detail) => RecordError::Corrupt {
                path: self.path.clone(),
                offset: self.offset,
                detail,
            },
            Problem::WrongSchema { found, expected } => {
                RecordError::WrongSchema { found, expected }
            }
        }
    }

    fn advance(&mut self) -> Result<(), RecordError> {
        let step = match self.reader.next_event() {
            None => Step::End,
            Some(Ok(LinearReadEvent::ReadRequest(n))) => Step::Read(n),
            Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                Step::Handled(9 + data.len() as u64, self.st.handle(opcode, data))
            }
            Some(Err(e)) => Step::Failed(e),
        };
        match step {
            Step::Read(n) => {
                let want = n.clamp(1, READ_BLOCK);
                let buf = self.reader.insert(want);
                let got = loop {
                    match self.file.read(buf) {
                        Ok(k) => break k,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(source) => {
                            return Err(RecordError::Io {
                                path: self.path.clone(),
                                source,
                            })
                        }
                    }
                };
                self.reader.notify_read(got);
                Ok(())
            }
            Step::Handled(len, result) => {
                result.map_err(|p| self.error(p))?;
                self.offset += len;
                Ok(())
            }
            Step::End => {
                self.done = true;
                if !(self.st.stats.data_end && self.st.stats.footer) {
                    return Err(
                        self.error(corrupt("the file ends without DataEnd and Footer records"))
                    );
                }
                self.complete = true;
                Ok(())
            }
            // Without the end magic the file was not finished: a record running past the end of
            // the file (an interrupted chunk has the writer's length placeholder u64::MAX) is
            // the cut, not damage.
            Step::Failed(McapError::UnexpectedEof) if !self.ends_with_magic => {
                self.done = true;
                self.truncated = true;
                Ok(())
            }
            Step::Failed(McapError::RecordTooLarge { len, .. })
                if !self.ends_with_magic
                    && self.offset.saturating_add(9).saturating_add(len) > self.total =>
            {
                self.done = true;
                self.truncated = true;
                Ok(())
            }
            Step::Failed(e) => Err(self.error(e.into())),
        }
    }

    fn next_item(&mut self) -> Option<Result<Item, RecordError>> {
        loop {
            if let Some(item) = self.st.pending.pop_front() {
                return Some(Ok(item));
            }
            if self.done {
                return None;
            }
            if let Err(e) = self.advance() {
                self.done = true;
                self.st.pending.clear();
                return Some(Err(e));
            }
        }
    }

    fn recovered(&self) -> Recovered {
        Recovered {
            messages: self.st.stats.messages,
            frames: self.st.stats.frames,
            bytes_read: self.offset,
            bytes_total: self.total,
        }
    }
}

/// An open recording: the run header, then a single streaming pass over the messages.
pub struct Recording {
    scanner: Scanner,
    header: proto::RunHeader,
    run_config: BTreeMap<String, String>,
    config_attachment: Option<Vec<u8>>,
    warnings: Vec<String>,
    end_handled: bool,
    time_warned: bool,
}

/// Opens a recording: reads up to the run header and checks the schemas and schema version.
/// The frames are then read, streaming, with [`Recording::frames`] or [`Recording::messages`].
pub fn open(path: impl AsRef<Path>) -> Result<Recording, RecordError> {
    let path = path.as_ref();
    let mut scanner = Scanner::new(path)?;
    let Preamble {
        header,
        run_config,
        config_attachment,
    } = read_preamble(&mut scanner, path)?;
    check_schema_version(&header)?;
    if let Err(e) = header.validate() {
        return Err(scanner.error(corrupt(format!("malformed run header: {e}"))));
    }
    let header = complete_version_1(header);
    let mut warnings = Vec::new();
    if !scanner.ends_with_magic {
        warnings.push(format!(
            "{} does not end with the MCAP magic: the run was not finished (killed?); reading up to the last complete chunk",
            path.display()
        ));
    }
    Ok(Recording {
        scanner,
        header,
        run_config,
        config_attachment,
        warnings,
        end_handled: false,
        time_warned: false,
    })
}

/// What a recording holds up to and including its run header.
struct Preamble {
    /// The decoded (not yet validated) run header.
    header: proto::RunHeader,
    /// The `run_config` metadata, if it came before the header.
    run_config: BTreeMap<String, String>,
    /// The `config.toml` attachment, if it came before the header.
    config_attachment: Option<Vec<u8>>,
}

/// Reads up to the run header message (which must be the first message), keeping the
/// `run_config` metadata and the `config.toml` attachment met on the way.
fn read_preamble(scanner: &mut Scanner, path: &Path) -> Result<Preamble, RecordError> {
    let mut run_config = BTreeMap::new();
    let mut config_attachment = None;
    loop {
        match scanner.next_item() {
            None => return Err(no_run_header(scanner, path)),
            Some(Err(e)) => return Err(e),
            Some(Ok(Item::Metadata(m))) => {
                if m.name == METADATA_NAME {
                    run_config = m.metadata;
                }
            }
            Some(Ok(Item::Attachment { name, data })) => {
                if name == CONFIG_ATTACHMENT {
                    config_attachment = Some(data);
                }
            }
            Some(Ok(Item::Message {
                kind: Kind::Header,
                data,
                ..
            })) => {
                let header: proto::RunHeader =
                    prost::Message::decode(data.as_slice()).map_err(|e| {
                        scanner.error(corrupt(format!(
                            "cannot decode the {}: {e}",
                            proto::RUN_HEADER_NAME
                        )))
                    })?;
                return Ok(Preamble {
                    header,
                    run_config,
                    config_attachment,
                });
            }
            Some(Ok(Item::Message { .. })) => {
                return Err(RecordError::NotGranflow {
                    path: path.to_path_buf(),
                    detail: format!("the first message is not on {TOPIC_HEADER}"),
                })
            }
        }
    }
}

/// The error for a pass that ended before any run header: a cut file, or not a granflow
/// recording.
fn no_run_header(scanner: &Scanner, path: &Path) -> RecordError {
    if scanner.truncated {
        RecordError::Truncated {
            path: path.to_path_buf(),
            detail: format!(
                "the file ({} bytes) ends before the run header is complete",
                scanner.total
            ),
        }
    } else {
        RecordError::NotGranflow {
            path: path.to_path_buf(),
            detail: format!("no message on {TOPIC_HEADER}"),
        }
    }
}

/// The header's schema version is one this reader reads
/// ([`proto::OLDEST_SCHEMA_VERSION`] to [`proto::SCHEMA_VERSION`]).
fn check_schema_version(header: &proto::RunHeader) -> Result<(), RecordError> {
    if !(proto::OLDEST_SCHEMA_VERSION..=proto::SCHEMA_VERSION).contains(&header.schema_version) {
        return Err(RecordError::WrongSchema {
            found: format!(
                "{} schema version {}",
                proto::PACKAGE,
                header.schema_version
            ),
            expected: format!(
                "{} schema version {} to {}",
                proto::PACKAGE,
                proto::OLDEST_SCHEMA_VERSION,
                proto::SCHEMA_VERSION
            ),
        });
    }
    Ok(())
}

impl Recording {
    /// The file.
    pub fn path(&self) -> &Path {
        &self.scanner.path
    }

    /// The run header.
    pub fn header(&self) -> &proto::RunHeader {
        &self.header
    }

    /// The `run_config` metadata (key scalars as strings), if present before the header.
    pub fn run_config(&self) -> &BTreeMap<String, String> {
        &self.run_config
    }

    /// The `config.toml` attachment, if present before the header.
    pub fn config_attachment(&self) -> Option<&[u8]> {
        self.config_attachment.as_deref()
    }

    /// File size. Unit: bytes.
    pub fn bytes_total(&self) -> u64 {
        self.scanner.total
    }

    /// How far the pass has read: the end of the last complete top-level record (a chunk, for
    /// the frames), for progress. Unit: bytes.
    pub fn bytes_read(&self) -> u64 {
        self.scanner.offset
    }

    /// Warnings so far (incomplete file, how much was recovered, clock mismatches).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// After the end of a truncated file was reached: how much was recovered.
    pub fn recovered(&self) -> Option<Recovered> {
        self.scanner.truncated.then(|| self.scanner.recovered())
    }

    /// True once the pass has reached the end of a complete file (summary, footer, CRCs and end
    /// magic verified).
    pub fn is_complete(&self) -> bool {
        self.scanner.complete
    }

    fn on_end(&mut self) {
        if self.end_handled {
            return;
        }
        self.end_handled = true;
        if self.scanner.truncated {
            let r = self.scanner.recovered();
            let what = if self.scanner.st.stats.data_end {
                "all data, but the summary/footer is cut"
            } else {
                "the data section is cut after the last complete chunk"
            };
            self.warnings
                .push(format!("truncated recording: {r}; {what}"));
        }
    }

    fn decode<M: prost::Message + Default>(
        &self,
        data: &[u8],
        name: &str,
    ) -> Result<M, RecordError> {
        M::decode(data).map_err(|e| {
            self.scanner
                .error(corrupt(format!("cannot decode a {name}: {e}")))
        })
    }

    fn check_time(&mut self, step: u64, log_time: u64) {
        if !self.time_warned && sim_time_ns(step, self.header.dt) != Some(log_time) {
            self.time_warned = true;
            self.warnings.push(format!(
                "log time {log_time} ns of step {step} differs from round(step * dt * 1e9) (dt = {})",
                self.header.dt
            ));
        }
    }

    /// The next frame or contact record, in file (= log time) order; `None` at the end (also
    /// the end of a truncated file, see [`Recording::recovered`]) and after an error.
    pub fn next_message(&mut self) -> Option<Result<Message, RecordError>> {
        loop {
            let item = match self.scanner.next_item() {
                None => {
                    self.on_end();
                    return None;
                }
                Some(Err(e)) => return Some(Err(e)),
                Some(Ok(item)) => item,
            };
            match item {
                Item::Message {
                    kind: Kind::Frame,
                    log_time,
                    data,
                } => {
                    let r = self
                        .decode::<proto::Frame>(&data, proto::FRAME_NAME)
                        .and_then(|f| {
                            f.validate().map_err(|e| {
                                self.scanner.error(corrupt(format!("malformed frame: {e}")))
                            })?;
                            Ok(f)
                        });
                    return Some(r.map(|f| {
                        self.check_time(f.step, log_time);
                        Message::Frame(Arc::new(f))
                    }));
                }
                Item::Message {
                    kind: Kind::Contacts,
                    log_time,
                    data,
                } => {
                    let r = self
                        .decode::<proto::ContactRecord>(&data, proto::CONTACT_RECORD_NAME)
                        .and_then(|c| {
                            c.validate().map_err(|e| {
                                self.scanner
                                    .error(corrupt(format!("malformed contact record: {e}")))
                            })?;
                            Ok(c)
                        });
                    return Some(r.map(|c| {
                        self.check_time(c.step, log_time);
                        Message::Contacts(Arc::new(c))
                    }));
                }
                Item::Message {
                    kind: Kind::Header, ..
                } => {
                    self.scanner.done = true;
                    return Some(Err(self
                        .scanner
                        .error(corrupt("a second run header message"))));
                }
                Item::Message {
                    kind: Kind::Other, ..
                } => {}
                Item::Metadata(m) => {
                    if m.name == METADATA_NAME && self.run_config.is_empty() {
                        self.run_config = m.metadata;
                    }
                }
                Item::Attachment { name, data } => {
                    if name == CONFIG_ATTACHMENT && self.config_attachment.is_none() {
                        self.config_attachment = Some(data);
                    }
                }
            }
        }
    }

    /// Iterates over frames and contact records (see [`Recording::next_message`]).
    pub fn messages(&mut self) -> impl Iterator<Item = Result<Message, RecordError>> + '_ {
        std::iter::from_fn(move || self.next_message())
    }

    /// Iterates over the frames only (contact records are skipped).
    pub fn frames(&mut self) -> impl Iterator<Item = Result<proto::Frame, RecordError>> + '_ {
        std::iter::from_fn(move || loop {
            match self.next_message()? {
                Ok(Message::Frame(f)) => {
                    return Some(Ok(Arc::try_unwrap(f).unwrap_or_else(|f| (*f).clone())))
                }
                Ok(Message::Contacts(_)) | Ok(Message::Thermo(_)) => continue,
                Err(e) => return Some(Err(e)),
            }
        })
    }
}

/// Result of [`replay`].
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// The hub's report (per-consumer summaries).
    pub hub: HubReport,
    /// Frames replayed.
    pub frames: u64,
    /// Contact records replayed.
    pub contacts: u64,
    /// The recording's warnings.
    pub warnings: Vec<String>,
    /// Set if the file was truncated.
    pub recovered: Option<Recovered>,
}

/// Feeds the recorded header and messages through a [`Hub`] to `consumers`, exactly as online.
/// Every consumer is finished, also on errors; a read error (corrupt file) is returned after
/// the consumers have been finished.
pub fn replay(
    path: impl AsRef<Path>,
    consumers: Vec<Box<dyn Consumer>>,
) -> Result<ReplayReport, RecordError> {
    replay_segments(&[path.as_ref().to_path_buf()], &[], consumers)
}

/// Replays the recordings of one run that was interrupted and resumed, as one stream: the
/// header of the first segment, then the messages of each segment `k` up to and including step
/// `until[k]` (the step the next segment resumed from; the last segment is read to its end).
/// Messages a killed segment wrote after its last checkpoint, which the next segment
/// recomputed, are thereby skipped. `until` has one entry fewer than `paths`.
pub fn replay_segments(
    paths: &[std::path::PathBuf],
    until: &[u64],
    consumers: Vec<Box<dyn Consumer>>,
) -> Result<ReplayReport, RecordError> {
    assert!(!paths.is_empty() && until.len() + 1 == paths.len());
    let mut rec = open(&paths[0])?;
    let mut hub = Hub::start(Arc::new(rec.header().clone()), consumers, DEFAULT_CAPACITY)?;
    let mut read_error = None;
    let (mut frames, mut contacts) = (0, 0);
    let mut warnings = Vec::new();
    let mut recovered = None;
    'segments: for (k, path) in paths.iter().enumerate() {
        if k > 0 {
            match open(path) {
                Ok(r) => rec = r,
                Err(e) => {
                    read_error = Some(e);
                    break;
                }
            }
        }
        let limit = until.get(k).copied().unwrap_or(u64::MAX);
        while let Some(m) = rec.next_message() {
            match m {
                Ok(msg) => {
                    if msg.step() > limit {
                        break;
                    }
                    let is_frame = matches!(msg, Message::Frame(_));
                    if hub.publish(msg).is_err() {
                        break 'segments; // reported by finish
                    }
                    if is_frame {
                        frames += 1;
                    } else {
                        contacts += 1;
                    }
                }
                Err(e) => {
                    read_error = Some(e);
                    break 'segments;
                }
            }
        }
        warnings.extend(rec.warnings().iter().cloned());
        if rec.recovered().is_some() {
            recovered = rec.recovered();
        }
    }
    let report = hub.finish();
    if let Some(e) = read_error {
        return Err(e);
    }
    if let Some(e) = report.first_error.clone() {
        return Err(RecordError::Stream(e));
    }
    Ok(ReplayReport {
        hub: report,
        frames,
        contacts,
        warnings,
        recovered,
    })
}

/// A topic of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Messages on the topic.
    pub messages: u64,
}

/// Bodies per species.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeciesCount {
    /// Species id.
    pub id: u32,
    /// Species name.
    pub name: String,
    /// Mobile bodies of this species in the first frame.
    pub mobile: u64,
    /// Frozen base bodies of this species.
    pub frozen: u64,
}

/// Summary of a recording (from one full, checked pass).
#[derive(Debug, Clone)]
pub struct Info {
    /// The file.
    pub path: PathBuf,
    /// File size. Unit: bytes.
    pub file_bytes: u64,
    /// The file has DataEnd, summary, footer and end magic, all verified.
    pub complete: bool,
    /// Every chunk has message indexes and a chunk index in the summary.
    pub indexed: bool,
    /// MCAP `library` string of the writer.
    pub library: String,
    /// Chunk compressions used ("zstd", "none", ...).
    pub compression: Vec<String>,
    /// Number of chunks.
    pub chunks: u64,
    /// Compressed bytes of all chunks. Unit: bytes.
    pub chunk_bytes_compressed: u64,
    /// Uncompressed bytes of all chunks. Unit: bytes.
    pub chunk_bytes_uncompressed: u64,
    /// Topics, sorted by name.
    pub topics: Vec<TopicInfo>,
    /// Frames.
    pub frames: u64,
    /// Step of the first and last frame.
    pub steps: Option<(u64, u64)>,
    /// Simulation time of the first and last frame. Unit: tau = sqrt(d/g).
    pub times: Option<(f64, f64)>,
    /// Duration, last minus first frame time. Unit: tau.
    pub duration: f64,
    /// Mobile bodies (header's count).
    pub mobile_bodies: u32,
    /// Bodies in the first frame.
    pub first_frame_bodies: Option<usize>,
    /// Frozen base bodies.
    pub base_bodies: usize,
    /// Bodies per species.
    pub species: Vec<SpeciesCount>,
    /// granflow version that wrote the file.
    pub granflow_version: String,
    /// Schema version of the header.
    pub schema_version: u32,
    /// Time step. Unit: tau.
    pub dt: f64,
    /// Steps between frames.
    pub sample_every: u64,
    /// Attachment names.
    pub attachments: Vec<String>,
    /// Metadata record names.
    pub metadata: Vec<String>,
    /// Set if the file was truncated.
    pub recovered: Option<Recovered>,
    /// Warnings of the pass.
    pub warnings: Vec<String>,
}

/// Reads the whole file once (streaming, every CRC checked, the first and last frames decoded)
/// and summarises it.
pub fn info(path: impl AsRef<Path>) -> Result<Info, RecordError> {
    let mut rec = open(path)?;
    let (first, last) = first_and_last_frames(&mut rec)?;
    let sc = &rec.scanner;
    let stats = &sc.st.stats;
    let h = &rec.header;
    let steps = first
        .as_ref()
        .zip(last.as_ref())
        .map(|(a, b)| (a.step, b.step));
    let times = first
        .as_ref()
        .zip(last.as_ref())
        .map(|(a, b)| (a.time, b.time));
    Ok(Info {
        path: sc.path.clone(),
        file_bytes: sc.total,
        complete: sc.complete,
        indexed: sc.complete
            && stats.chunk_indexes == stats.chunks
            && (stats.chunks == 0 || stats.message_indexes > 0),
        library: stats.library.clone(),
        compression: stats.compressions.iter().cloned().collect(),
        chunks: stats.chunks,
        chunk_bytes_compressed: stats.chunk_compressed,
        chunk_bytes_uncompressed: stats.chunk_uncompressed,
        topics: topic_infos(&sc.st),
        frames: stats.frames,
        steps,
        times,
        duration: times.map_or(0.0, |(a, b)| b - a),
        mobile_bodies: h.mobile_count,
        first_frame_bodies: first.as_ref().map(|f| f.len()),
        base_bodies: h.base_count(),
        species: species_counts(h, first.as_ref()),
        granflow_version: h.granflow_version.clone(),
        schema_version: h.schema_version,
        dt: h.dt,
        sample_every: h.sample_every,
        attachments: stats.attachments.clone(),
        metadata: stats.metadata.clone(),
        recovered: rec.recovered(),
        warnings: rec.warnings.clone(),
    })
}

/// Reads the rest of the file, every record checked, and decodes only its first and last
/// frames (the first also as the last when there is one frame; none without frames).
fn first_and_last_frames(
    rec: &mut Recording,
) -> Result<(Option<proto::Frame>, Option<proto::Frame>), RecordError> {
    let mut first: Option<proto::Frame> = None;
    let mut last_raw: Option<Vec<u8>> = None;
    while let Some(item) = rec.scanner.next_item() {
        if let Item::Message {
            kind: Kind::Frame,
            data,
            ..
        } = item?
        {
            if first.is_none() {
                first = Some(rec.decode(&data, proto::FRAME_NAME)?);
            } else {
                last_raw = Some(data);
            }
        }
    }
    rec.on_end();
    let last: Option<proto::Frame> = match &last_raw {
        Some(d) => Some(rec.decode(d, proto::FRAME_NAME)?),
        None => first.clone(),
    };
    Ok((first, last))
}

/// Every channel's topic, schema and message count, sorted by topic.
fn topic_infos(st: &State) -> Vec<TopicInfo> {
    let mut topics: Vec<TopicInfo> = st
        .channels
        .iter()
        .map(|(id, ch)| TopicInfo {
            topic: ch.topic.clone(),
            schema: ch.schema_name.clone(),
            messages: st.stats.per_channel.get(id).copied().unwrap_or(0),
        })
        .collect();
    topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    topics
}

/// Bodies per species, sorted by id: the header's species, the mobile bodies of the `first`
/// frame and the frozen base bodies counted in (an id the header lacks gets its own row).
fn species_counts(h: &proto::RunHeader, first: Option<&proto::Frame>) -> Vec<SpeciesCount> {
    let mut species: Vec<SpeciesCount> = h
        .species
        .iter()
        .map(|s| SpeciesCount {
            id: s.id,
            name: s.name.clone(),
            mobile: 0,
            frozen: 0,
        })
        .collect();
    species.sort_by_key(|s| s.id);
    let mut count = |id: u32, frozen: bool| {
        let i = match species.binary_search_by_key(&id, |s| s.id) {
            Ok(i) => i,
            Err(i) => {
                species.insert(
                    i,
                    SpeciesCount {
                        id,
                        name: "(not in header)".into(),
                        mobile: 0,
                        frozen: 0,
                    },
                );
                i
            }
        };
        if frozen {
            species[i].frozen += 1;
        } else {
            species[i].mobile += 1;
        }
    };
    if let Some(f) = first {
        f.species.iter().for_each(|&s| count(s, false));
    }
    if let Some(b) = &h.base {
        b.species.iter().for_each(|&s| count(s, true));
    }
    species
}

fn mb(bytes: u64) -> String {
    format!("{:.2} MB", bytes as f64 / 1e6)
}

impl fmt::Display for Info {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.fmt_file(f)?;
        self.fmt_run(f)?;
        self.fmt_tables(f)?;
        self.fmt_extras(f)
    }
}

impl Info {
    /// The file lines: size, completeness, writer and chunk compression (ratio =
    /// compressed / uncompressed bytes).
    fn fmt_file(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let yes = |b: bool| if b { "yes" } else { "NO" };
        writeln!(
            f,
            "file:        {} ({}, {} bytes)",
            self.path.display(),
            mb(self.file_bytes),
            self.file_bytes
        )?;
        writeln!(
            f,
            "complete:    {} (summary + footer){}; indexed: {}",
            yes(self.complete),
            if self.complete {
                ""
            } else {
                " -- truncated, recovered up to the last complete chunk"
            },
            yes(self.indexed)
        )?;
        writeln!(
            f,
            "written by:  {} (header: granflow {}); schema {} version {}",
            self.library,
            self.granflow_version,
            proto::PACKAGE,
            self.schema_version
        )?;
        let ratio = if self.chunk_bytes_uncompressed > 0 {
            self.chunk_bytes_compressed as f64 / self.chunk_bytes_uncompressed as f64
        } else {
            1.0
        };
        writeln!(
            f,
            "compression: {}, {} chunks, {} -> {} (ratio {ratio:.3})",
            self.compression.join(", "),
            self.chunks,
            mb(self.chunk_bytes_uncompressed),
            mb(self.chunk_bytes_compressed)
        )
    }

    /// The run lines: duration [tau] with the first and last frame's time and step, and the
    /// body counts.
    fn fmt_run(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.steps, self.times) {
            (Some((s0, s1)), Some((t0, t1))) => writeln!(
                f,
                "duration:    {} tau (t = {} .. {}, steps {s0} .. {s1}; {} frames; dt = {}, sample every {} steps)",
                crate::support::progress::fmt_time(self.duration),
                crate::support::progress::fmt_time(t0),
                crate::support::progress::fmt_time(t1),
                self.frames,
                self.dt,
                self.sample_every
            )?,
            _ => writeln!(f, "duration:    no frames (dt = {})", self.dt)?,
        }
        writeln!(
            f,
            "bodies:      {} mobile (first frame: {}), {} frozen base",
            self.mobile_bodies,
            self.first_frame_bodies
                .map_or("-".to_string(), |n| n.to_string()),
            self.base_bodies
        )
    }

    /// The species table (bodies per species) and the topic table (messages per topic).
    fn fmt_tables(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "species:")?;
        for s in &self.species {
            writeln!(
                f,
                "  {:>3} {:<20} {:>8} mobile {:>8} frozen",
                s.id, s.name, s.mobile, s.frozen
            )?;
        }
        writeln!(f, "topics:")?;
        for t in &self.topics {
            writeln!(
                f,
                "  {:<22} {:<28} {:>8} messages",
                t.topic, t.schema, t.messages
            )?;
        }
        Ok(())
    }

    /// Metadata and attachment names (if any), what a truncated file recovered, and warnings.
    fn fmt_extras(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.metadata.is_empty() || !self.attachments.is_empty() {
            writeln!(
                f,
                "metadata:    {}; attachments: {}",
                self.metadata.join(", "),
                self.attachments.join(", ")
            )?;
        }
        if let Some(r) = &self.recovered {
            writeln!(f, "recovered:   {r}")?;
        }
        for w in &self.warnings {
            writeln!(f, "warning:     {w}")?;
        }
        Ok(())
    }
}

/// A schema-1 header with the fields of schema 2 filled in, so that consumers read one kind of
/// header: the inclination from the embedded configuration's `chute.angle_deg` (the value the
/// run used; a version-1 file has no other exact record of it), else from the gravity vector
/// (β = atan2(g_x, −g_y)). Schema 1 had no slab bins; `bins` stays absent. The version field is
/// kept, so that a reader can tell a completed header from a written one.
pub fn complete_version_1(mut h: proto::RunHeader) -> proto::RunHeader {
    if h.schema_version != 1 {
        return h;
    }
    let from_config = toml::from_str::<toml::Table>(&h.config_toml)
        .ok()
        .and_then(|t| {
            let v = t.get("chute")?.as_table()?.get("angle_deg")?.clone();
            v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
        });
    h.inclination_deg = match (from_config, h.gravity.as_slice()) {
        (Some(a), _) => a,
        (None, [gx, gy, _]) => gx.atan2(-gy).to_degrees(),
        _ => f64::NAN,
    };
    h
}
