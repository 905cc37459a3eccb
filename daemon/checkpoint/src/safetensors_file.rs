//! The one entry point for parsing a safetensors buffer: a pre-check of the header's data
//! offsets, then `safetensors` itself.
//!
//! safetensors 0.8.0 validates each tensor's offsets against its own shape and their
//! contiguity, but then adds the last end to the header size unchecked
//! (`read_metadata`: `buffer_end + N_LEN + n`). A 917-byte header whose contiguous offsets end
//! at 2^64 − 8 overflows that sum: a panic in builds with overflow checks (tests, debug), a
//! wrapped comparison in release. Every end is checked against the bytes the buffer really
//! holds first, so the sum cannot overflow.

use std::collections::HashMap;

use safetensors::SafeTensors;

/// Largest header the pre-check parses; the same limit safetensors applies (larger headers are
/// left to it, and it refuses them).
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// Parses a safetensors buffer after checking that no tensor's data ends past the buffer.
pub fn deserialize(bytes: &[u8]) -> Result<SafeTensors<'_>, String> {
    check_data_offsets(bytes)?;
    SafeTensors::deserialize(bytes).map_err(|e| e.to_string())
}

/// Refuses a header whose `data_offsets` end beyond the data section. Headers that do not
/// parse are left to safetensors, which reports them.
fn check_data_offsets(bytes: &[u8]) -> Result<(), String> {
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
    let Ok(entries) = serde_json::from_slice::<HashMap<String, serde_json::Value>>(header) else {
        return Ok(());
    };
    for (name, entry) in &entries {
        let end = entry
            .get("data_offsets")
            .and_then(|o| o.as_array())
            .and_then(|o| o.get(1))
            .and_then(|e| e.as_u64());
        if let Some(end) = end.filter(|&e| e > data_bytes) {
            return Err(format!(
                "tensor {name}: data_offsets end at byte {end} of a {data_bytes}-byte data section"
            ));
        }
    }
    Ok(())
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
}
