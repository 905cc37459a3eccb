//! Checks of the zip directory against the raw records, for what zip 2.6.1 does not refuse.
//!
//! It indexes members by name (`IndexMap::insert`), so of two central records with one name it
//! silently keeps the last: the archive would read another `data.pkl` or storage than a tool
//! that takes the first. It bounds a member only by its own sizes, so central records may point
//! at one local entry (or into another member): an S-byte file then serves any number of
//! S-byte storages. And it never compares a local header's name with its central record's.

use std::collections::HashSet;
use std::io::{Read, Seek, SeekFrom};

use zip::ZipArchive;

use crate::error::CheckpointError;

const CENTRAL_HEADER_SIGNATURE: u32 = 0x0201_4b50;
/// Fixed part of a central directory record; the name, extra field and comment follow it.
const CENTRAL_HEADER_LEN: usize = 46;
/// Fixed part of a local header; the name starts right after it.
const LOCAL_HEADER_LEN: usize = 30;

fn io_err(e: std::io::Error) -> CheckpointError {
    CheckpointError::Zip {
        detail: format!("reading the zip directory: {e}"),
    }
}

fn zip_err(e: zip::result::ZipError) -> CheckpointError {
    CheckpointError::Zip {
        detail: e.to_string(),
    }
}

/// Refuses a repeated member name, a central record whose local header carries another name,
/// and members that share bytes with each other or with the central directory, then indexes the
/// archive again from the same reader. Past this, every member is bytes of its own, so the
/// members together never exceed the archive.
pub(crate) fn check<R: Read + Seek>(
    mut zip: ZipArchive<R>,
) -> Result<ZipArchive<R>, CheckpointError> {
    let mut spans = Vec::with_capacity(zip.len());
    for i in 0..zip.len() {
        let f = zip.by_index_raw(i).map_err(|e| CheckpointError::Zip {
            detail: format!("member #{i}: {e}"),
        })?;
        let name = f.name_raw().to_vec();
        let end = f
            .data_start()
            .checked_add(f.compressed_size())
            .ok_or_else(|| CheckpointError::Zip {
                detail: format!("member {} ends past 2^64", display(&name)),
            })?;
        spans.push(Span {
            start: f.header_start(),
            end,
            name,
        });
    }
    let (dir_start, unique_names) = (zip.central_directory_start(), zip.len());
    let mut reader = zip.into_inner();
    refuse_duplicate_names(&mut reader, dir_start, unique_names)?;
    for s in &spans {
        let local = local_name(&mut reader, s.start)?;
        if local != s.name {
            return Err(CheckpointError::Zip {
                detail: format!(
                    "member {} points at a local header named {}",
                    display(&s.name),
                    display(&local)
                ),
            });
        }
    }
    refuse_overlaps(spans, dir_start)?;
    ZipArchive::new(reader).map_err(zip_err)
}

/// Refuses a central directory (starting at `dir_start`) holding more records than the
/// `unique_names` the zip crate kept, naming the first repeated raw name.
fn refuse_duplicate_names<R: Read + Seek>(
    reader: &mut R,
    dir_start: u64,
    unique_names: usize,
) -> Result<(), CheckpointError> {
    reader.seek(SeekFrom::Start(dir_start)).map_err(io_err)?;
    let mut seen: HashSet<Vec<u8>> = HashSet::with_capacity(unique_names);
    let mut records = 0usize;
    let mut fixed = [0u8; CENTRAL_HEADER_LEN];
    // The records the zip crate read are contiguous from dir_start; whatever follows them (the
    // end-of-directory records) has another signature.
    loop {
        match reader.read_exact(&mut fixed) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(io_err(e)),
        }
        if u32::from_le_bytes([fixed[0], fixed[1], fixed[2], fixed[3]]) != CENTRAL_HEADER_SIGNATURE
        {
            break;
        }
        let u16_at = |i: usize| u16::from_le_bytes([fixed[i], fixed[i + 1]]) as usize;
        let (name_len, extra_len, comment_len) = (u16_at(28), u16_at(30), u16_at(32));
        let mut name = vec![0u8; name_len];
        reader.read_exact(&mut name).map_err(io_err)?;
        reader
            .seek(SeekFrom::Current((extra_len + comment_len) as i64))
            .map_err(io_err)?;
        records += 1;
        if seen.contains(&name) {
            return Err(CheckpointError::DuplicateName {
                what: "zip member",
                name: String::from_utf8_lossy(&name).into_owned(),
            });
        }
        seen.insert(name);
    }
    if records > unique_names {
        // Distinct raw bytes that decode to one name (e.g. CP437 and UTF-8 spellings).
        return Err(CheckpointError::DuplicateName {
            what: "zip member",
            name: format!("({records} records, {unique_names} distinct names)"),
        });
    }
    Ok(())
}

/// The bytes one member occupies, from its local header to the end of its data.
struct Span {
    name: Vec<u8>,
    start: u64,
    end: u64,
}

fn display(name: &[u8]) -> String {
    String::from_utf8_lossy(name).into_owned()
}

fn refuse_overlaps(mut spans: Vec<Span>, dir_start: u64) -> Result<(), CheckpointError> {
    spans.sort_by_key(|s| s.start);
    for pair in spans.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        if b.start < a.end {
            return Err(CheckpointError::Zip {
                detail: format!(
                    "members {} (bytes {}..{}) and {} (bytes {}..{}) overlap",
                    display(&a.name),
                    a.start,
                    a.end,
                    display(&b.name),
                    b.start,
                    b.end
                ),
            });
        }
    }
    match spans.last() {
        Some(last) if last.end > dir_start => Err(CheckpointError::Zip {
            detail: format!(
                "member {} ends at byte {}, inside the central directory at {dir_start}",
                display(&last.name),
                last.end
            ),
        }),
        _ => Ok(()),
    }
}

/// The raw name in the local header at `start` (whose signature the zip crate checked).
fn local_name<R: Read + Seek>(reader: &mut R, start: u64) -> Result<Vec<u8>, CheckpointError> {
    let mut fixed = [0u8; LOCAL_HEADER_LEN];
    reader.seek(SeekFrom::Start(start)).map_err(io_err)?;
    reader.read_exact(&mut fixed).map_err(io_err)?;
    // At most 64 KiB, the field's range.
    let mut name = vec![0u8; u16::from_le_bytes([fixed[26], fixed[27]]) as usize];
    reader.read_exact(&mut name).map_err(io_err)?;
    Ok(name)
}
