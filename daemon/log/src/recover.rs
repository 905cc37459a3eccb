//! Recovery of a log whose writer died (SIGKILL, abort, power loss): rewrite every readable record
//! into a new, finished and indexed file.
//!
//! The killed writer leaves complete chunks up to its last `flush()`, then at most one open chunk
//! whose header still has placeholder lengths and no summary (the *torn tail*). Recovery walks
//! the file's top-level records by their length fields and re-writes what each holds with fresh
//! channel ids (schemas, channels, metadata and attachments included), then `finish()`es.
//!
//! Damage in the middle (a chunk failing its CRC, a zeroed or torn page) is not a torn tail: a
//! damaged record whose length field is intact is skipped and the walk goes on; damage to the
//! framing itself ends the walk there (a finished chunk whose length runs past the end included:
//! only an open chunk's placeholder or a cut message index is a crash's tail). Either way [`RecoverReport::lost_data`] says so, and
//! [`recover_partials`] keeps such an input (renamed `*.mcap.damaged`) instead of deleting it.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{op, MessageHeader, Record};
use mcap::{Attachment, Writer};

use super::durable;
use super::lock::{is_still_at, try_lock_exclusive};
use super::names::{log_file_kind, LogFileKind};
use super::read::{visit_one_record, LogReadError};
use super::writer::write_options;
use super::LogCompression;

/// What a recovery kept.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecoverReport {
    pub messages: u64,
    pub metadata: u64,
    pub attachments: u64,
    /// Why reading stopped before the end, `None` if the input was complete.
    pub stopped_by: Option<String>,
    /// Input bytes walked (records copied or skipped): how far recovery got.
    pub read_bytes: u64,
    /// Size of the input [bytes].
    pub input_bytes: u64,
    /// Reading stopped at damage, not at a torn tail: the bytes after `read_bytes` may hold
    /// records it could not reach.
    pub stopped_at_damage: bool,
    /// Damaged top-level records skipped (a chunk failing its CRC, say); the first one's error.
    pub skipped_records: u64,
    pub skipped_by: Option<String>,
    /// Messages dropped because the record declaring their channel was lost.
    pub orphan_messages: u64,
    /// Where [`recover_partials`] kept a damaged input instead of deleting it.
    pub kept_input: Option<PathBuf>,
}

impl RecoverReport {
    /// True when the input holds data the recovered file lacks (beyond a crash's torn tail).
    pub fn lost_data(&self) -> bool {
        self.stopped_at_damage || self.skipped_records > 0 || self.orphan_messages > 0
    }
}

/// Recovery failures (the input's own damage is not one: it ends the readable prefix).
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing the recovered file: {0}")]
    Write(#[from] mcap::McapError),
    #[error("refusing to overwrite the input {0}")]
    SameFile(PathBuf),
    #[error("input has no readable MCAP data: {0}")]
    Unreadable(String),
    /// A running logger (this process or another) holds the partial's lock: it is live, not a
    /// crash's leftover.
    #[error("{0} is the live file of a running logger")]
    InUse(PathBuf),
}

struct Rewriter<W: std::io::Write + std::io::Seek> {
    out: Writer<W>,
    /// Input schema id → (name, encoding, data), until a channel needs it.
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// Input channel id → output channel id.
    channels: BTreeMap<u16, u16>,
    report: RecoverReport,
}

impl<W: std::io::Write + std::io::Seek> Rewriter<W> {
    fn record(&mut self, record: Record<'_>) -> Result<(), mcap::McapError> {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                if self.channels.contains_key(&c.id) {
                    return Ok(());
                }
                let schema_id = match self.schemas.get(&c.schema_id) {
                    Some((name, encoding, data)) => self.out.add_schema(name, encoding, data)?,
                    None => 0,
                };
                let id =
                    self.out
                        .add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata)?;
                self.channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                // A message before its channel (a writer bug, or the channel's chunk was
                // damaged) cannot be re-indexed: skip it, counted.
                if let Some(&channel_id) = self.channels.get(&header.channel_id) {
                    let header = MessageHeader {
                        channel_id,
                        ..header
                    };
                    self.out.write_to_known_channel(&header, &data)?;
                    self.report.messages += 1;
                } else {
                    self.report.orphan_messages += 1;
                }
            }
            Record::Metadata(m) => {
                self.out.write_metadata(&m)?;
                self.report.metadata += 1;
            }
            Record::Attachment { header, data, .. } => {
                self.out.attach(&Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data: Cow::Borrowed(&data),
                })?;
                self.report.attachments += 1;
            }
            _ => {}
        }
        Ok(())
    }
}

/// Opcode and length in front of every top-level record [bytes].
const RECORD_HEAD: usize = 9;

/// How the walk over the top-level records ended early.
enum Stop {
    /// The last record runs past the end of the input: what a crash leaves.
    TornTail(String),
    /// The framing is broken before the end: what follows cannot be reached.
    Damage(String),
}

/// Rewrites every readable record of `input` (bytes of an MCAP file, finished or not) into `out`.
pub fn recover_bytes<W: std::io::Write + std::io::Seek>(
    input: &[u8],
    out: W,
) -> Result<RecoverReport, RecoverError> {
    recover_stream(&mut &input[..], input.len() as u64, out)
        .map_err(|e| e.unwrap_or_else(|io| unreachable!("reading a slice failed: {io}")))
}

/// Rewrites every readable record of the `input_bytes` long MCAP stream `input` into `out`,
/// reading one top-level record at a time (a chunk, ~`chunk_bytes`): a partial of a GiB costs
/// its largest record in memory, not its size. `Err(Err(io))` is a read error of the input.
fn recover_stream<W: std::io::Write + std::io::Seek>(
    input: &mut dyn std::io::Read,
    input_bytes: u64,
    out: W,
) -> Result<RecoverReport, Result<RecoverError, std::io::Error>> {
    let mut magic = [0u8; 8];
    let magic_len = read_up_to(input, &mut magic).map_err(Err)?;
    if magic[..magic_len] != *mcap::MAGIC {
        return Err(Ok(RecoverError::Unreadable("no MCAP magic".into())));
    }
    let writer = write_options(LogCompression::Lz4, 128 * 1024)
        .create(out)
        .map_err(|e| Ok(e.into()))?;
    let mut rw = Rewriter {
        out: writer,
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        report: RecoverReport {
            input_bytes,
            ..RecoverReport::default()
        },
    };
    let mut write_error: Option<mcap::McapError> = None;
    let mut pos = mcap::MAGIC.len() as u64;
    let mut stop = None;
    // One record at a time, reused: grows to the largest record read (≤ RECORD_LENGTH_LIMIT).
    let mut record: Vec<u8> = Vec::new();
    while pos < input_bytes {
        let left = input_bytes - pos;
        let mut head = [0u8; RECORD_HEAD];
        let got = read_up_to(input, &mut head).map_err(Err)?;
        if got < RECORD_HEAD {
            stop = Some(Stop::TornTail(format!(
                "torn tail: {got} bytes of a record head at byte {pos}"
            )));
            break;
        }
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        let body = left - RECORD_HEAD as u64;
        if len > body {
            // An open chunk keeps the writer's placeholder length (all ones). A finished chunk's
            // length is patched in after its data were written, so a real one that runs past the
            // end is a damaged length field (or a power loss that kept the patch, not the data):
            // the input is kept. Outside chunks the writer only appends message indexes after
            // the file's head: one cut by the crash declares a length a record can have.
            let torn = len == u64::MAX
                || (opcode != op::CHUNK && len <= super::read::RECORD_LENGTH_LIMIT as u64);
            let why =
                format!("record 0x{opcode:02x} at byte {pos} declares {len} bytes, {body} left");
            stop = Some(if torn {
                Stop::TornTail(format!("torn tail: {why}"))
            } else {
                Stop::Damage(format!("damaged record length: {why}"))
            });
            break;
        }
        if opcode == op::DATA_END || opcode == op::FOOTER {
            // The summary only repeats (and indexes) what the data section holds.
            pos = input_bytes;
            break;
        }
        if !(op::HEADER..=op::DATA_END).contains(&opcode) {
            stop = Some(Stop::Damage(format!(
                "damaged data: no record starts at byte {pos} (opcode 0x{opcode:02x})"
            )));
            break;
        }
        let whole = RECORD_HEAD as u64 + len;
        if len > super::read::RECORD_LENGTH_LIMIT as u64 {
            // Larger than the reader takes: skipped unread, like a record that fails to parse.
            std::io::copy(
                &mut std::io::Read::take(&mut *input, len),
                &mut std::io::sink(),
            )
            .map_err(Err)?;
            rw.report.skipped_records += 1;
            rw.report.skipped_by.get_or_insert_with(|| {
                format!("record 0x{opcode:02x} at byte {pos}: {len} bytes, over the record limit")
            });
            pos += whole;
            continue;
        }
        record.clear();
        record.extend_from_slice(&head);
        record.resize(whole as usize, 0);
        input.read_exact(&mut record[RECORD_HEAD..]).map_err(Err)?;
        let mut visit = |record: Record<'_>| -> Result<(), LogReadError> {
            rw.record(record).map_err(|e| {
                let msg = e.to_string();
                write_error = Some(e);
                LogReadError::Aborted(msg)
            })
        };
        let read = visit_one_record(&record, &mut visit);
        if let Some(err) = write_error {
            return Err(Ok(RecoverError::Write(err)));
        }
        if let Err(err) = read {
            rw.report.skipped_records += 1;
            rw.report
                .skipped_by
                .get_or_insert_with(|| format!("record 0x{opcode:02x} at byte {pos}: {err}"));
        }
        pos += whole;
    }
    rw.report.read_bytes = pos;
    if let Some(stop) = stop {
        let why = match stop {
            Stop::TornTail(why) => why,
            Stop::Damage(why) => {
                rw.report.stopped_at_damage = true;
                why
            }
        };
        if rw.report.messages == 0 && rw.channels.is_empty() && rw.report.metadata == 0 {
            return Err(Ok(RecoverError::Unreadable(why)));
        }
        rw.report.stopped_by = Some(why);
    }
    rw.out.finish().map_err(|e| Ok(e.into()))?;
    Ok(rw.report)
}

/// Fills `buf` from `input` as far as it goes: fewer bytes only at the end of the input.
fn read_up_to(input: &mut dyn std::io::Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// Recovers the file at `input` into a new file at `output` (which must differ from `input`),
/// with `input`'s modification time. `Ok` only once `output` is durable: its data synced, then
/// renamed into place, then its directory synced, so the caller may remove `input` after it.
pub fn recover_file(input: &Path, output: &Path) -> Result<RecoverReport, RecoverError> {
    fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecoverError + '_ {
        move |source| RecoverError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        return Err(RecoverError::SameFile(input.to_path_buf()));
    }
    let file = File::open(input).map_err(io(input))?;
    let input_bytes = file.metadata().map_err(io(input))?.len();
    let mut reader = std::io::BufReader::with_capacity(256 * 1024, file);
    // Write next to the target and rename, so a failed recovery leaves no half-written output.
    let tmp = output.with_extension("mcap.recovering");
    let file = File::create(&tmp).map_err(io(&tmp))?;
    let mut out = BufWriter::new(file);
    let report = match recover_stream(&mut reader, input_bytes, &mut out) {
        Ok(report) => report,
        Err(err) => {
            let err = err.unwrap_or_else(|source| RecoverError::Io {
                path: input.to_path_buf(),
                source,
            });
            drop(out);
            let _ = std::fs::remove_file(&tmp);
            return Err(err);
        }
    };
    let file = out.into_inner().map_err(|e| io(&tmp)(e.into_error()))?;
    // Retention orders files by modification time: the recovered file is the crash's data, so
    // it takes the input's time, not the recovery's (a best effort: it is only an order).
    if let Ok(modified) = std::fs::metadata(input).and_then(|m| m.modified()) {
        let _ = file.set_modified(modified);
    }
    // Durable, data and name, before the caller may remove the input (see `durable`).
    durable::sync_file(&file, &tmp).map_err(io(&tmp))?;
    drop(file);
    durable::rename(&tmp, output).map_err(io(output))?;
    if let Err(e) = durable::sync_dir(output) {
        // The output is complete and named. As an error, the partial would be kept and
        // recovered again at every start (`.recovered-1.mcap`, `-2`, …) on a file system that
        // cannot sync a directory (EINVAL on some FUSE and network mounts).
        tracing::warn!(file = %output.display(), "could not sync the log directory: {e}");
    }
    Ok(report)
}

/// Recovers every partial of `prefix` in `dir` (left by a crashed daemon) into
/// `*.recovered.mcap`: [`recover_partial`] on each of [`crashed_partials`]. Returns (partial,
/// report or error) per file that was still there.
pub fn recover_partials(
    dir: &Path,
    prefix: &str,
) -> Vec<(PathBuf, Result<RecoverReport, RecoverError>)> {
    crashed_partials(dir, prefix)
        .into_iter()
        .filter_map(|partial| recover_partial(&partial).map(|result| (partial, result)))
        .collect()
}

/// The `.mcap.partial` files of the logger with `prefix` in `dir` (its name grammar: another
/// daemon's partials in a shared directory, or another program's, are theirs to recover), sorted
/// by name (oldest session first); none if `dir` cannot be read. Live ones among them are told
/// apart only by [`recover_partial`] (their lock).
pub fn crashed_partials(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut partials: Vec<PathBuf> = entries
        .filter_map(|e| {
            let e = e.ok()?;
            let kind = log_file_kind(e.file_name().to_str()?, prefix)?;
            (kind == LogFileKind::Partial).then(|| e.path())
        })
        .collect();
    partials.sort();
    partials
}

/// Recovers the partial at `partial` into `*.recovered.mcap`. One whose recovery kept everything
/// it holds is removed; one that lost data to damage ([`RecoverReport::lost_data`]) is renamed
/// `*.mcap.damaged` (see `kept_input`), so nothing is deleted that was not recovered and it is
/// not recovered again at the next start; one that could not be recovered stays. A partial whose
/// lock a running logger holds is live and left alone ([`RecoverError::InUse`]); `None` if it
/// vanished since it was listed (finished by its writer).
pub fn recover_partial(partial: &Path) -> Option<Result<RecoverReport, RecoverError>> {
    let io = |source| RecoverError::Io {
        path: partial.to_path_buf(),
        source,
    };
    // Held until the partial is removed or renamed, so its writer cannot be live then.
    let held = match File::open(partial) {
        Ok(held) => held,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
        Err(source) => return Some(Err(io(source))),
    };
    match try_lock_exclusive(&held) {
        Ok(true) if is_still_at(&held, partial) => {}
        Ok(true) => return None,
        Ok(false) => return Some(Err(RecoverError::InUse(partial.to_path_buf()))),
        Err(source) => return Some(Err(io(source))),
    }
    let result = recover_crashed(partial);
    drop(held);
    Some(result)
}

/// Recovers one partial no writer holds (see [`recover_partials`]).
fn recover_crashed(partial: &Path) -> Result<RecoverReport, RecoverError> {
    let name = partial.to_string_lossy();
    let stem = name.trim_end_matches(".mcap.partial");
    // An earlier recovery's output is never replaced.
    let output = std::iter::once(format!("{stem}.recovered.mcap"))
        .chain((1u32..).map(|n| format!("{stem}.recovered-{n}.mcap")))
        .map(PathBuf::from)
        .find(|p| !p.exists())
        .expect("a free name");
    let mut result = recover_file(partial, &output);
    match &mut result {
        Ok(report) if report.lost_data() => {
            let kept = PathBuf::from(format!("{stem}.mcap.damaged"));
            if !kept.exists() && durable::rename(partial, &kept).is_ok() {
                report.kept_input = Some(kept);
            } else {
                // Left as it is: recovered again at the next start, never deleted.
                report.kept_input = Some(partial.to_path_buf());
            }
        }
        Ok(_) => {
            // Synced after the unlink too: a power loss must not bring the partial back to be
            // recovered into a second copy.
            if durable::remove_file(partial).is_ok() {
                let _ = durable::sync_dir(partial);
            }
        }
        Err(_) => {}
    }
    result
}
