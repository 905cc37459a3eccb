//! The limits of opening an archive, with small values standing in for the real ones.

use std::io::{Cursor, Write};

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

use super::*;

fn zip_of(members: &[(&str, &[u8])]) -> Vec<u8> {
    let mut z = ZipWriter::new(Cursor::new(Vec::new()));
    let opts = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    for (name, bytes) in members {
        z.start_file(*name, opts).unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap().into_inner()
}

#[test]
fn data_pkl_is_capped_by_its_declared_size_before_it_is_read() {
    let pkl = b"\x80\x02}.";
    let zip = zip_of(&[("c/data.pkl", pkl), ("c/byteorder", b"little")]);
    let open =
        |cap| TorchArchive::from_reader_limited(Cursor::new(zip.clone()), zip.len() as u64, cap);
    assert!(open(4).is_ok());
    match open(3) {
        Err(CheckpointError::TooLarge { what, size, limit }) => {
            assert_eq!((what.as_str(), size, limit), ("c/data.pkl", 4, 3))
        }
        Err(e) => panic!("expected TooLarge, got {e}"),
        Ok(_) => panic!("a 4-byte data.pkl passed a 3-byte cap"),
    }
}
