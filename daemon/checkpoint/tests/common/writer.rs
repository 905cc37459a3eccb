//! Builders for crafted checkpoints: a zip re-packer over real archives and a protocol-2 pickle
//! writer for [`Value`] trees (the inverse of the crate's reader, kept deliberately naive).

use std::io::{Cursor, Read, Write};

use weaver_checkpoint::tensor::DType;
use weaver_checkpoint::Value;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipArchive, ZipWriter};

/// Rewrites a zip member by member; `edit(name, bytes)` returns the new bytes or `None` to drop it.
pub fn repack(src: &[u8], edit: impl Fn(&str, Vec<u8>) -> Option<Vec<u8>>) -> Vec<u8> {
    let mut zin = ZipArchive::new(Cursor::new(src)).unwrap();
    let mut zout = ZipWriter::new(Cursor::new(Vec::new()));
    let opts = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    for i in 0..zin.len() {
        let mut f = zin.by_index(i).unwrap();
        let name = f.name().to_string();
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes).unwrap();
        if let Some(b) = edit(&name, bytes) {
            zout.start_file(name, opts).unwrap();
            zout.write_all(&b).unwrap();
        }
    }
    zout.finish().unwrap().into_inner()
}

/// A zip with the given members, stored.
pub fn zip_of(members: &[(&str, &[u8])]) -> Vec<u8> {
    let mut zout = ZipWriter::new(Cursor::new(Vec::new()));
    let opts = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    for (n, b) in members {
        zout.start_file(*n, opts).unwrap();
        zout.write_all(b).unwrap();
    }
    zout.finish().unwrap().into_inner()
}

/// Reads one member of a zip held in memory.
pub fn member(src: &[u8], name: &str) -> Vec<u8> {
    let mut z = ZipArchive::new(Cursor::new(src)).unwrap();
    let mut f = z.by_name(name).unwrap();
    let mut b = Vec::new();
    f.read_to_end(&mut b).unwrap();
    b
}

fn storage_class(d: DType) -> &'static str {
    match d {
        DType::F32 => "FloatStorage",
        DType::BF16 => "BFloat16Storage",
        DType::F16 => "HalfStorage",
        DType::F64 => "DoubleStorage",
        DType::I64 => "LongStorage",
        DType::I32 => "IntStorage",
        DType::I16 => "ShortStorage",
        DType::I8 => "CharStorage",
        DType::U8 => "ByteStorage",
        DType::Bool => "BoolStorage",
    }
}

/// Serialises a value the way `torch.save` would (dicts as `collections.OrderedDict`).
pub fn pickle(v: &Value) -> Vec<u8> {
    let mut out = vec![0x80, 2];
    write(v, &mut out);
    out.push(b'.');
    out
}

fn text(s: &str, out: &mut Vec<u8>) {
    out.push(b'X');
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn int(i: i64, out: &mut Vec<u8>) {
    if let Ok(i) = i32::try_from(i) {
        out.push(b'J');
        out.extend_from_slice(&i.to_le_bytes());
    } else {
        out.extend_from_slice(&[0x8a, 8]);
        out.extend_from_slice(&i.to_le_bytes());
    }
}

fn write(v: &Value, out: &mut Vec<u8>) {
    match v {
        Value::None => out.push(b'N'),
        Value::Bool(b) => out.push(if *b { 0x88 } else { 0x89 }),
        Value::Int(i) => int(*i, out),
        Value::Float(f) => {
            out.push(b'G');
            out.extend_from_slice(&f.to_be_bytes());
        }
        Value::Str(s) => text(s, out),
        Value::Bytes(b) => {
            out.push(b'B');
            out.extend_from_slice(&(b.len() as u32).to_le_bytes());
            out.extend_from_slice(b);
        }
        Value::List(items) => {
            out.extend_from_slice(b"](");
            items.iter().for_each(|i| write(i, out));
            out.push(b'e');
        }
        Value::Tuple(items) => {
            out.push(b'(');
            items.iter().for_each(|i| write(i, out));
            out.push(b't');
        }
        Value::Dict(entries) => {
            out.extend_from_slice(b"ccollections\nOrderedDict\n)R(");
            for (k, v) in entries {
                write(k, out);
                write(v, out);
            }
            out.push(b'u');
        }
        Value::Tensor(t) => {
            out.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n((");
            text("storage", out);
            out.extend_from_slice(format!("ctorch\n{}\n", storage_class(t.dtype())).as_bytes());
            text(&t.storage.key, out);
            text(&t.storage.location, out);
            int(t.storage.numel as i64, out);
            out.extend_from_slice(b"tQ");
            int(t.offset as i64, out);
            out.push(b'(');
            t.shape.iter().for_each(|&d| int(d as i64, out));
            out.extend_from_slice(b"t(");
            t.stride.iter().for_each(|&s| int(s as i64, out));
            out.extend_from_slice(b"t\x89ccollections\nOrderedDict\n)Rt");
            out.push(b'R');
        }
    }
}
