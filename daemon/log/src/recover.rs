//! Recovery of a log whose writer died (SIGKILL, abort, power loss): rewrite every readable record
//! into a new, finished and indexed file.
//!
//! The killed writer leaves complete chunks up to its last `flush()`, then at most one open chunk
//! whose header still has placeholder lengths and no summary. The lenient linear reader yields
//! everything before the first unreadable record; that prefix is re-written with fresh channel
//! ids (schemas, channels, metadata and attachments included) and `finish()`ed.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record};
use mcap::{Attachment, Writer};

use super::read::{visit_records, LogReadError};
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
                // A message before its channel is a writer bug; it cannot be re-indexed, skip it.
                if let Some(&channel_id) = self.channels.get(&header.channel_id) {
                    let header = MessageHeader {
                        channel_id,
                        ..header
                    };
                    self.out.write_to_known_channel(&header, &data)?;
                    self.report.messages += 1;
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

/// Rewrites the readable prefix of `input` (bytes of an MCAP file, finished or not) into `out`.
pub fn recover_bytes<W: std::io::Write + std::io::Seek>(
    input: &[u8],
    out: W,
) -> Result<RecoverReport, RecoverError> {
    let writer = write_options(LogCompression::Lz4, 128 * 1024).create(out)?;
    let mut rw = Rewriter {
        out: writer,
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        report: RecoverReport::default(),
    };
    let mut write_error: Option<mcap::McapError> = None;
    let mut visit = |record: Record<'_>| -> Result<(), LogReadError> {
        rw.record(record).map_err(|e| {
            let msg = e.to_string();
            write_error = Some(e);
            LogReadError::Aborted(msg)
        })
    };
    let read = visit_records(input, false, &mut visit);
    if let Some(err) = write_error {
        return Err(RecoverError::Write(err));
    }
    if let Err(err) = read {
        if rw.report.messages == 0 && rw.channels.is_empty() && rw.report.metadata == 0 {
            return Err(RecoverError::Unreadable(err.to_string()));
        }
        rw.report.stopped_by = Some(err.to_string());
    }
    rw.out.finish()?;
    Ok(rw.report)
}

/// Recovers the file at `input` into a new file at `output` (which must differ from `input`).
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
    let bytes = std::fs::read(input).map_err(io(input))?;
    // Write next to the target and rename, so a failed recovery leaves no half-written output.
    let tmp = output.with_extension("mcap.recovering");
    let file = File::create(&tmp).map_err(io(&tmp))?;
    let mut out = BufWriter::new(file);
    let report = match recover_bytes(&bytes, &mut out) {
        Ok(report) => report,
        Err(err) => {
            drop(out);
            let _ = std::fs::remove_file(&tmp);
            return Err(err);
        }
    };
    std::io::Write::flush(&mut out).map_err(io(&tmp))?;
    drop(out);
    std::fs::rename(&tmp, output).map_err(io(output))?;
    Ok(report)
}

/// Recovers every `*.mcap.partial` in `dir` (left by a crashed daemon) into `*.recovered.mcap`,
/// removing each partial once its recovery succeeded. Returns (partial, report or error) per file.
pub fn recover_partials(dir: &Path) -> Vec<(PathBuf, Result<RecoverReport, RecoverError>)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut partials: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_str().is_some_and(|s| s.ends_with(".mcap.partial")))
        .collect();
    partials.sort();
    partials
        .into_iter()
        .map(|partial| {
            let name = partial.to_string_lossy();
            let output = PathBuf::from(format!(
                "{}.recovered.mcap",
                name.trim_end_matches(".mcap.partial")
            ));
            let result = recover_file(&partial, &output);
            if result.is_ok() {
                let _ = std::fs::remove_file(&partial);
            }
            (partial, result)
        })
        .collect()
}
