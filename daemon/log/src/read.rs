//! Reading decision logs back: every record of a file, decoded and checked, with a typed error for
//! anything malformed (corrupt bytes, a torn tail, a wrong record size), never a panic.
//!
//! Two modes: *strict* (audit of a finished file: end magic, chunk and section CRCs required) and
//! *lenient* (a crashed `.partial`: read up to the first unreadable record and report where it
//! stopped).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use shm_types::{LatentFrame, TaskEmbedding};

use super::record::{DecisionRecord, RecordError};
use super::schema::{
    TOPIC_DECISION, TOPIC_DECISION_RECORD, TOPIC_LATENTS, TOPIC_LOG_STATS, TOPIC_STATUS, TOPIC_TASK,
};
use shm_types::wire::{boxed_from_bytes, boxed_zeroed};

/// Largest record the reader accepts [bytes]: far above any record we write, low enough that a
/// corrupted length field cannot make the reader allocate the machine's memory.
pub(crate) const RECORD_LENGTH_LIMIT: usize = 256 << 20;

/// Most bytes handed to the parser per read request [bytes].
const READ_STEP: usize = 1 << 20;

/// Why a log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("reading the log: {0}")]
    Read(std::io::Error),
    #[error("unfinished or truncated MCAP file (no summary/end magic; crashed writer?): try `weaver-audit recover`")]
    Unfinished,
    #[error("corrupt MCAP data: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("message on unknown channel {0}")]
    UnknownChannel(u16),
    #[error("{topic}: message of {found} bytes, the schema's struct has {expected}")]
    RecordSize {
        topic: String,
        expected: usize,
        found: usize,
    },
    #[error("{topic}: invalid JSON message: {message}")]
    Json { topic: String, message: String },
    #[error("decision record #{index}: {source}")]
    Record { index: usize, source: RecordError },
    #[error("reading stopped by the consumer: {0}")]
    Aborted(String),
    #[error("the MCAP parser failed on malformed input (panic caught)")]
    ParserPanic,
}

/// Which records to keep in memory (frames are ~120 KiB each).
#[derive(Debug, Clone, Copy)]
pub struct ReadOptions {
    /// Require a finished file and check every CRC.
    pub strict: bool,
    /// Keep `/camera/latents` frames (replay needs them; summaries do not).
    pub frames: bool,
    /// Keep `/planner/task` embeddings.
    pub tasks: bool,
}

impl ReadOptions {
    /// Strict, decisions only.
    pub fn strict() -> Self {
        Self {
            strict: true,
            frames: false,
            tasks: false,
        }
    }
}

/// A frame or task message with its place in the file relative to the decision records.
///
/// Sequence numbers alone do not identify a record: a restarted publisher counts from 1 again,
/// so one file can hold two frames with the same `header.seq`. Replay matches a decision with
/// the record it used by where each was logged (see [`super::replay::InputIndex`]).
#[derive(Debug)]
pub struct Logged<T> {
    /// Decision records that precede this message in the file: it was logged after decision
    /// `decisions_before - 1` and before decision `decisions_before` (of [`LogFile::decisions`]).
    pub decisions_before: usize,
    pub record: Box<T>,
}

/// Everything read from one log file.
#[derive(Debug, Default)]
pub struct LogFile {
    pub path: Option<PathBuf>,
    /// Decision records in file order (each validated).
    pub decisions: Vec<Box<DecisionRecord>>,
    /// `batch_seq` of each `/planner/decision` summary, in file order, kept with the records
    /// ([`read_log`]; [`stream_log`] keeps none): replay tells by them which decisions the log
    /// has a summary of but no record. A summary without a readable `batch_seq` is not listed
    /// (`topic_counts` counts it).
    pub decision_summary_seqs: Vec<u64>,
    /// Latent frames in file order (with `ReadOptions::frames`); seqs may repeat.
    pub frames: Vec<Logged<LatentFrame>>,
    /// Task embeddings in file order (with `ReadOptions::tasks`); seqs may repeat.
    pub tasks: Vec<Logged<TaskEmbedding>>,
    /// Messages per topic (all topics, kept or not).
    pub topic_counts: BTreeMap<String, u64>,
    /// Metadata records: name, key/values.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Attachments: name, media type, bytes.
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// The last `/log/stats` message (logger counters: written and dropped per kind).
    pub last_log_stats: Option<serde_json::Value>,
    /// The last `/planner/status` message.
    pub last_status: Option<serde_json::Value>,
    /// Lenient mode: the error that ended reading early (a torn tail), if any.
    pub tail_error: Option<String>,
}

impl LogFile {
    /// The attachment called `name`.
    pub fn attachment(&self, name: &str) -> Option<&[u8]> {
        self.attachments
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, _, d)| d.as_slice())
    }

    /// Messages on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.topic_counts.get(topic).copied().unwrap_or(0)
    }

    /// The last frame logged with `header.seq == seq`, if frames were kept.
    pub fn frame(&self, seq: u64) -> Option<&LatentFrame> {
        self.frames
            .iter()
            .rev()
            .find(|f| f.record.header.seq == seq)
            .map(|f| &*f.record)
    }

    /// A key of metadata record `weaver.log` (written by the logger at the head of every file).
    fn log_info(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(name, _)| name == "weaver.log")
            .and_then(|(_, m)| m.get(key))
            .map(String::as_str)
    }

    /// The daemon run (session) that wrote the file: `weaver.log` metadata `session`.
    pub fn session(&self) -> Option<&str> {
        self.log_info("session")
    }

    /// The file's place in its session's rotation: `weaver.log` metadata `file_index`.
    pub fn file_index(&self) -> Option<u32> {
        self.log_info("file_index").and_then(|i| i.parse().ok())
    }
}

/// Calls `visit` with every record of `bytes` in file order, chunks decompressed. Stops at the
/// first error (corrupt or truncated data, or an error from `visit`) and returns it.
pub fn visit_records(
    bytes: &[u8],
    strict: bool,
    visit: &mut dyn FnMut(Record<'_>) -> Result<(), LogReadError>,
) -> Result<(), LogReadError> {
    visit_reader(&mut &bytes[..], strict, visit)
}

/// [`visit_records`] on a stream: the file is read as the parser asks for it, so memory holds
/// about one chunk at a time however long the file is.
pub fn visit_reader(
    source: &mut dyn Read,
    strict: bool,
    visit: &mut dyn FnMut(Record<'_>) -> Result<(), LogReadError>,
) -> Result<(), LogReadError> {
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(!strict)
        .with_validate_chunk_crcs(true)
        // Check a chunk's CRC before yielding its records: otherwise the records of a damaged
        // chunk reach `visit` before the error at its end, and a lenient read keeps them.
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(strict)
        .with_validate_summary_section_crc(strict)
        .with_record_length_limit(RECORD_LENGTH_LIMIT);
    visit_with(source, options, strict, visit)
}

/// Calls `visit` with what one top-level record (opcode, length and body, no magic) holds: the
/// record itself, or a chunk's records (its CRC checked). Recovery walks a damaged file record
/// by record with it, so one bad chunk does not end the walk.
pub(crate) fn visit_one_record(
    record: &[u8],
    visit: &mut dyn FnMut(Record<'_>) -> Result<(), LogReadError>,
) -> Result<(), LogReadError> {
    let options = LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_validate_chunk_crcs(true)
        // Check a chunk's CRC before yielding its records: a damaged chunk yields none.
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(RECORD_LENGTH_LIMIT);
    visit_with(&mut &record[..], options, false, visit)
}

fn visit_with(
    source: &mut dyn Read,
    options: LinearReaderOptions,
    strict: bool,
    visit: &mut dyn FnMut(Record<'_>) -> Result<(), LogReadError>,
) -> Result<(), LogReadError> {
    let body = || -> Result<(), LogReadError> {
        let mut reader = LinearReader::new_with_options(options);
        while let Some(event) = reader.next_event() {
            match event {
                Err(mcap::McapError::UnexpectedEof) if strict => {
                    return Err(LogReadError::Unfinished)
                }
                Err(err) => return Err(err.into()),
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    // At most READ_STEP at a time (the parser asks again for the rest), so a
                    // corrupt length field cannot make it allocate more than the file holds;
                    // 0 bytes only at the end of the input, which is how the parser sees EOF.
                    let step = need.min(READ_STEP);
                    let buf = reader.insert(step);
                    let mut n = 0;
                    while n < step {
                        match source.read(&mut buf[n..]) {
                            Ok(0) => break,
                            Ok(k) => n += k,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => return Err(LogReadError::Read(e)),
                        }
                    }
                    reader.notify_read(n);
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    visit(mcap::parse_record(opcode, data)?)?;
                }
            }
        }
        Ok(())
    };
    // The parser is third-party code fed with untrusted bytes: turn a panic inside it into an
    // error so a corrupt file never takes the audit tool (or the daemon's recovery) down.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(body))
        .unwrap_or(Err(LogReadError::ParserPanic))
}

/// What the reader does with the decision records it decodes.
enum Decisions<'a> {
    /// Keeps every one in [`LogFile::decisions`].
    Keep,
    /// Decodes each into one reused buffer, hands it to `visit` and keeps none.
    Stream {
        scratch: Box<DecisionRecord>,
        visit: &'a mut dyn FnMut(&DecisionRecord),
    },
}

/// The decoder's state while it reads one file.
struct Decoding<'a> {
    file: LogFile,
    options: ReadOptions,
    decisions: Decisions<'a>,
    /// Decision records decoded so far (kept or streamed).
    decisions_seen: usize,
}

/// Decodes a log held in memory.
pub fn read_log_bytes(bytes: &[u8], options: ReadOptions) -> Result<LogFile, LogReadError> {
    read_from(&mut &bytes[..], options, Decisions::Keep)
}

fn read_from(
    source: &mut dyn Read,
    options: ReadOptions,
    decisions: Decisions<'_>,
) -> Result<LogFile, LogReadError> {
    let mut state = Decoding {
        file: LogFile::default(),
        options,
        decisions,
        decisions_seen: 0,
    };
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut visit = |record: Record<'_>| -> Result<(), LogReadError> {
        let file = &mut state.file;
        match record {
            Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            Record::Metadata(m) => file.metadata.push((m.name, m.metadata)),
            Record::Attachment { header, data, .. } => {
                file.attachments
                    .push((header.name, header.media_type, data.into_owned()))
            }
            Record::Message { header, data } => {
                let topic = topics
                    .get(&header.channel_id)
                    .ok_or(LogReadError::UnknownChannel(header.channel_id))?;
                *file.topic_counts.entry(topic.clone()).or_default() += 1;
                decode_message(&mut state, topic, &data)?;
            }
            _ => {}
        }
        Ok(())
    };
    match visit_reader(source, options.strict, &mut visit) {
        Ok(()) => {}
        Err(err) if !options.strict => state.file.tail_error = Some(err.to_string()),
        Err(err) => return Err(err),
    }
    Ok(state.file)
}

fn size_error(topic: &str, expected: usize, found: usize) -> LogReadError {
    LogReadError::RecordSize {
        topic: topic.to_string(),
        expected,
        found,
    }
}

fn decode_message(state: &mut Decoding<'_>, topic: &str, data: &[u8]) -> Result<(), LogReadError> {
    let (file, options) = (&mut state.file, state.options);
    match topic {
        TOPIC_DECISION_RECORD => {
            let index = state.decisions_seen;
            let invalid = |source| LogReadError::Record { index, source };
            let wrong_size = |n| size_error(topic, size_of::<DecisionRecord>(), n);
            match &mut state.decisions {
                Decisions::Keep => {
                    let mut record = boxed_zeroed::<DecisionRecord>();
                    record.copy_from_file_bytes(data).map_err(wrong_size)?;
                    record.validate().map_err(invalid)?;
                    file.decisions.push(record);
                }
                Decisions::Stream { scratch, visit } => {
                    scratch.copy_from_file_bytes(data).map_err(wrong_size)?;
                    scratch.validate().map_err(invalid)?;
                    visit(scratch);
                }
            }
            state.decisions_seen += 1;
        }
        TOPIC_DECISION if matches!(state.decisions, Decisions::Keep) => {
            #[derive(serde::Deserialize)]
            struct Seq {
                batch_seq: u64,
            }
            // Read for replay's count only: the summary repeats the record, which is checked.
            if let Ok(Seq { batch_seq }) = serde_json::from_slice(data) {
                file.decision_summary_seqs.push(batch_seq);
            }
        }
        TOPIC_LATENTS => {
            if data.len() != size_of::<LatentFrame>() {
                return Err(size_error(topic, size_of::<LatentFrame>(), data.len()));
            }
            if options.frames {
                let frame = boxed_from_bytes::<LatentFrame>(data)
                    .map_err(|n| size_error(topic, size_of::<LatentFrame>(), n))?;
                file.frames.push(Logged {
                    decisions_before: state.decisions_seen,
                    record: frame,
                });
            }
        }
        TOPIC_TASK => {
            if data.len() != size_of::<TaskEmbedding>() {
                return Err(size_error(topic, size_of::<TaskEmbedding>(), data.len()));
            }
            if options.tasks {
                let task = boxed_from_bytes::<TaskEmbedding>(data)
                    .map_err(|n| size_error(topic, size_of::<TaskEmbedding>(), n))?;
                file.tasks.push(Logged {
                    decisions_before: state.decisions_seen,
                    record: task,
                });
            }
        }
        TOPIC_LOG_STATS | TOPIC_STATUS => {
            let value: serde_json::Value =
                serde_json::from_slice(data).map_err(|e| LogReadError::Json {
                    topic: topic.to_string(),
                    message: e.to_string(),
                })?;
            if topic == TOPIC_LOG_STATS {
                file.last_log_stats = Some(value);
            } else {
                file.last_status = Some(value);
            }
        }
        _ => {}
    }
    Ok(())
}

/// Opens `path` for reading, buffered (the parser asks for small headers and whole chunks).
fn open(path: &Path) -> Result<BufReader<File>, LogReadError> {
    let file = File::open(path).map_err(|source| LogReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(BufReader::with_capacity(1 << 20, file))
}

/// Reads and decodes the log at `path`, every decision record kept.
pub fn read_log(path: &Path, options: ReadOptions) -> Result<LogFile, LogReadError> {
    let mut file = read_from(&mut open(path)?, options, Decisions::Keep)?;
    file.path = Some(path.to_path_buf());
    Ok(file)
}

/// Reads the log at `path` as [`read_log`] does, but hands each decision record to `visit` as
/// it is decoded instead of keeping it: [`LogFile::decisions`] stays empty, and memory holds one
/// record (~160 KiB) and about one chunk at a time, however many decisions the file holds. What
/// aggregates over decisions (summary, report) reads this way.
pub fn stream_log(
    path: &Path,
    options: ReadOptions,
    visit: &mut dyn FnMut(&DecisionRecord),
) -> Result<LogFile, LogReadError> {
    let decisions = Decisions::Stream {
        scratch: shm_types::wire::boxed_zeroed(),
        visit,
    };
    let mut file = read_from(&mut open(path)?, options, decisions)?;
    file.path = Some(path.to_path_buf());
    Ok(file)
}
