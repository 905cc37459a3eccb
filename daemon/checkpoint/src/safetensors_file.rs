//! The one entry point for parsing a safetensors buffer: a pre-check of the header's names and
//! data offsets, then `safetensors` itself.
//!
//! safetensors 0.8.0 validates each tensor's offsets against its own shape and their
//! contiguity, but then adds the last end to the header size unchecked
//! (`read_metadata`: `buffer_end + N_LEN + n`). A 917-byte header whose contiguous offsets end
//! at 2^64 − 8 overflows that sum: a panic in builds with overflow checks (tests, debug), a
//! wrapped comparison in release. Every end is checked against the bytes the buffer really
//! holds first, so the sum cannot overflow.
//!
//! It also reads the header into a map, keeping the last of two entries with one name: a
//! header naming `w` as F32 and then as BF16 loads as BF16, where a tool that takes the first
//! reads F32. The pre-check walks the entries as written and refuses a repeated name, as the
//! zip and pickle readers do.

use std::collections::HashSet;
use std::fmt;

use safetensors::SafeTensors;
use serde::de::{Deserializer, IgnoredAny, MapAccess, Visitor};

/// Largest header the pre-check parses; the same limit safetensors applies (larger headers are
/// left to it, and it refuses them).
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// Parses a safetensors buffer after checking that no name repeats and no tensor's data ends
/// past the buffer.
pub fn deserialize(bytes: &[u8]) -> Result<SafeTensors<'_>, String> {
    check_header(bytes)?;
    SafeTensors::deserialize(bytes).map_err(|e| e.to_string())
}

/// Refuses a header that names an entry twice or whose `data_offsets` end beyond the data
/// section. Headers that do not parse are left to safetensors, which reports them.
fn check_header(bytes: &[u8]) -> Result<(), String> {
    let Some(len) = bytes.first_chunk::<8>().map(|b| u64::from_le_bytes(*b)) else {
        return Ok(());
    };
    if len > MAX_HEADER_BYTES {
        return Ok(());
    }
    let Some(header) = bytes.get(8..8 + len as usize) else {
        return Ok(());
    };
    let data_bytes = (bytes.len() - 8 - header.len()) as u64;
    let mut de = serde_json::Deserializer::from_slice(header);
    match de.deserialize_map(HeaderCheck { data_bytes }) {
        Ok(verdict) if de.end().is_ok() => verdict,
        _ => Ok(()),
    }
}

/// Visits the header's entries in order; its value is the first problem found. The walk goes
/// on past it so that only a header that parses as a whole is judged.
struct HeaderCheck {
    data_bytes: u64,
}

impl<'de> Visitor<'de> for HeaderCheck {
    type Value = Result<(), String>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a safetensors header object")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut names = HashSet::new();
        let mut verdict = Ok(());
        while let Some(name) = map.next_key::<String>()? {
            if verdict.is_err() || names.contains(&name) {
                map.next_value::<IgnoredAny>()?;
                if verdict.is_ok() {
                    verdict = Err(format!("header entry {name:?} appears more than once"));
                }
                continue;
            }
            let entry = map.next_value::<serde_json::Value>()?;
            let end = entry
                .get("data_offsets")
                .and_then(|o| o.as_array())
                .and_then(|o| o.get(1))
                .and_then(|e| e.as_u64());
            if let Some(end) = end.filter(|&e| e > self.data_bytes) {
                verdict = Err(format!(
                    "tensor {name}: data_offsets end at byte {end} of a {}-byte data section",
                    self.data_bytes
                ));
            }
            names.insert(name);
        }
        Ok(verdict)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eight U8 tensors of 2^61 − 1 elements with contiguous offsets ending at 2^64 − 8, no
    /// data: each passes safetensors' own checks, and their sum overflows.
    fn overflowing_header() -> Vec<u8> {
        let size = (1u64 << 61) - 1;
        let entries: Vec<String> = (0..8)
            .map(|i| {
                format!(
                    "\"t{i}\":{{\"dtype\":\"U8\",\"shape\":[{size}],\"data_offsets\":[{},{}]}}",
                    i * size,
                    (i + 1) * size
                )
            })
            .collect();
        let header = format!("{{{}}}", entries.join(","));
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header.as_bytes());
        bytes
    }

    #[test]
    fn offsets_past_the_buffer_are_refused_before_safetensors_sums_them() {
        let e = deserialize(&overflowing_header()).err().unwrap();
        assert!(e.contains("data_offsets end at byte"), "{e}");
    }

    #[test]
    fn a_well_formed_buffer_still_parses() {
        let header = br#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header);
        bytes.extend(1.5f32.to_le_bytes());
        let st = deserialize(&bytes).unwrap();
        assert_eq!(st.tensor("a").unwrap().data(), 1.5f32.to_le_bytes());
        let short = &bytes[..bytes.len() - 1];
        assert!(deserialize(short).err().unwrap().contains("data_offsets"));
    }

    fn file(header: &str, data: &[u8]) -> Vec<u8> {
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header.as_bytes());
        bytes.extend(data);
        bytes
    }

    // safetensors keeps the last of two entries with one name: the header below loaded as BF16
    // although a tool that takes the first reads F32, and duplicates with overflowing offsets
    // hid those offsets from the pre-check behind a clean entry of the same name.
    #[test]
    fn a_tensor_name_twice_in_the_header_is_refused() {
        let header = r#"{"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"w":{"dtype":"BF16","shape":[4],"data_offsets":[0,8]}}"#;
        let e = deserialize(&file(header, &[0; 8])).err().unwrap();
        assert!(e.contains("\"w\"") && e.contains("more than once"), "{e}");
        let once =
            r#"{"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"__metadata__":{"w":"x"}}"#;
        assert!(deserialize(&file(once, &[0; 8])).is_ok());

        let mut bytes = overflowing_header();
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut header = String::from_utf8(bytes[8..8 + len].to_vec()).unwrap();
        header.pop();
        for i in 0..8 {
            header += &format!(r#","t{i}":{{"dtype":"U8","shape":[0],"data_offsets":[0,0]}}"#);
        }
        header.push('}');
        bytes = file(&header, &[]);
        let e = deserialize(&bytes).err().unwrap();
        assert!(e.starts_with("tensor t0: data_offsets end at byte"), "{e}");
    }
}
