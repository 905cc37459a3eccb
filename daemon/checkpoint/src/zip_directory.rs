//! The zip central directory's member names, read from the raw records.
//!
//! zip 2.6.1 indexes members by name (`IndexMap::insert`), so of two central records with one
//! name it silently keeps the last: the archive would read another `data.pkl` or storage than a
//! tool that takes the first. The records are walked here to refuse that.

use std::collections::HashSet;
use std::io::{Read, Seek, SeekFrom};

use crate::error::CheckpointError;

const CENTRAL_HEADER_SIGNATURE: u32 = 0x0201_4b50;
/// Fixed part of a central directory record; the name, extra field and comment follow it.
const CENTRAL_HEADER_LEN: usize = 46;

fn io_err(e: std::io::Error) -> CheckpointError {
    CheckpointError::Zip {
        detail: format!("reading the central directory: {e}"),
    }
}

/// Refuses a central directory (starting at `dir_start`) holding more records than the
/// `unique_names` the zip crate kept, naming the first repeated raw name.
pub(crate) fn refuse_duplicate_names<R: Read + Seek>(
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
