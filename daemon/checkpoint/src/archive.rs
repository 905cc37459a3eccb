//! A `torch.save` zip archive: `<prefix>/data.pkl` (the pickled object) plus one raw member
//! `<prefix>/data/<key>` per storage. torch writes every member uncompressed ("stored"), so the
//! zip crate is used without any decompressor; a compressed member is reported as unsupported.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::Path;

use zip::result::ZipError;
use zip::ZipArchive;

use crate::error::CheckpointError;
use crate::pickle::unpickle;
use crate::tensor::{StorageRef, Tensor, TensorRef, MAX_EXPANDED_BYTES};
use crate::value::Value;

/// One load may materialise this many bytes per archive byte (plus [`MAX_EXPANDED_BYTES`]):
/// views of distinct storages never exceed the archive, and a storage shared by two names
/// (tied weights) doubles it; only views with more elements than their storage go further.
const MATERIALISED_BYTES_PER_ARCHIVE_BYTE: u64 = 2;

/// Largest `data.pkl` an archive may hold, in bytes, checked before it is read. Every opcode
/// byte may add a 104-byte arena node and a stack slot: measured, the VM then peaks at 160
/// bytes per stream byte, so this bounds unpickling near 640 MiB. torch writes ~130 bytes per
/// tensor (the fixture checkpoint's 369 storages take 46 KB, the adapter's 6 tensors 772
/// bytes), so 4 MiB still holds some 30 000 tensors.
pub const MAX_PICKLE_BYTES: u64 = 4 << 20;

/// An opened checkpoint: the unpickled object tree plus lazy access to storage bytes.
pub struct TorchArchive<R: Read + Seek = BufReader<File>> {
    zip: ZipArchive<R>,
    /// Total archive length in bytes; no member may claim more (guards allocations).
    archive_len: u64,
    /// Folder inside the zip holding `data.pkl` (e.g. `checkpoint/`), with trailing slash or empty.
    prefix: String,
    root: Value,
}

impl TorchArchive<BufReader<File>> {
    /// Opens a checkpoint file, reads its zip directory and unpickles `data.pkl`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, CheckpointError> {
        let path = path.as_ref();
        let io = |source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        Self::from_reader(BufReader::new(file), len)
    }
}

impl TorchArchive<std::io::Cursor<Vec<u8>>> {
    /// Reads a checkpoint held in memory (tests, embedded weights).
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Self, CheckpointError> {
        let len = bytes.len() as u64;
        Self::from_reader(std::io::Cursor::new(bytes), len)
    }
}

fn zip_err(e: ZipError) -> CheckpointError {
    CheckpointError::Zip {
        detail: e.to_string(),
    }
}

impl<R: Read + Seek> TorchArchive<R> {
    /// Opens an archive from any seekable reader of `archive_len` bytes.
    pub fn from_reader(reader: R, archive_len: u64) -> Result<Self, CheckpointError> {
        Self::from_reader_limited(reader, archive_len, MAX_PICKLE_BYTES)
    }

    /// [`Self::from_reader`] with `data.pkl` capped at `max_pickle_bytes`.
    pub(crate) fn from_reader_limited(
        reader: R,
        archive_len: u64,
        max_pickle_bytes: u64,
    ) -> Result<Self, CheckpointError> {
        let zip = ZipArchive::new(reader).map_err(|e| match e {
            ZipError::InvalidArchive(_) => CheckpointError::Zip {
                detail: format!(
                    "{e}; the file is truncated or corrupted, or is a legacy (pre-1.6) torch.save file"
                ),
            },
            other => zip_err(other),
        })?;
        let mut zip = crate::zip_directory::check(zip)?;
        let prefix = find_prefix(&zip)?;
        let pkl_name = format!("{prefix}data.pkl");
        let pkl = read_member(&mut zip, &pkl_name, archive_len.min(max_pickle_bytes))?;
        match read_member(&mut zip, &format!("{prefix}byteorder"), archive_len) {
            Ok(b) if b == b"little" => {}
            Ok(b) => {
                return Err(CheckpointError::ByteOrder(
                    String::from_utf8_lossy(&b).into_owned(),
                ))
            }
            // Archives from torch < 1.10 carry no byteorder record and are little-endian.
            Err(CheckpointError::MissingMember { .. }) => {}
            Err(e) => return Err(e),
        }
        let root = unpickle(&pkl)?;
        Ok(TorchArchive {
            zip,
            archive_len,
            prefix,
            root,
        })
    }

    /// The whole unpickled object.
    pub fn root(&self) -> &Value {
        &self.root
    }

    /// The folder name torch used inside the zip (the file stem at save time), without slash.
    pub fn archive_name(&self) -> &str {
        self.prefix.trim_end_matches('/')
    }

    /// Reads one tensor's storage and materialises it contiguous.
    pub fn load(&mut self, t: &TensorRef) -> Result<Tensor, CheckpointError> {
        let bytes = self.storage_bytes(t)?;
        t.materialise(&bytes)
    }

    fn storage_bytes(&mut self, t: &TensorRef) -> Result<Vec<u8>, CheckpointError> {
        let name = format!("{}data/{}", self.prefix, t.storage.key);
        let bytes = read_member(&mut self.zip, &name, self.archive_len)?;
        let es = t.dtype().size_bytes() as u64;
        let claimed = t.storage.numel.saturating_mul(es);
        let have = bytes.len() as u64;
        if have < claimed {
            return Err(CheckpointError::StorageTooShort {
                key: t.storage.key.to_string(),
                have,
                need: claimed,
            });
        }
        if have > claimed {
            return Err(CheckpointError::bad_tensor(
                format!("storage {}", t.storage.key),
                format!("member holds {have} bytes but the pickle declares {claimed}"),
            ));
        }
        Ok(bytes)
    }

    /// The value at a key path (`[]` = root), or a [`CheckpointError::Structure`] naming the path.
    pub fn value_at(&self, path: &[&str]) -> Result<&Value, CheckpointError> {
        self.root.get_path(path).ok_or_else(|| {
            CheckpointError::Structure(format!("no dict entry at key path {path:?}"))
        })
    }

    /// All tensors of the state dict at `path`, in pickle order, as (name, tensor).
    pub fn state_dict(&mut self, path: &[&str]) -> Result<Vec<(String, Tensor)>, CheckpointError> {
        self.state_dict_filtered(path, |_| true)
    }

    /// Like [`Self::state_dict`] but loads only entries whose name passes `keep` (skips frozen
    /// encoders of a multi-GB checkpoint without reading their storages).
    pub fn state_dict_filtered(
        &mut self,
        path: &[&str],
        keep: impl Fn(&str) -> bool,
    ) -> Result<Vec<(String, Tensor)>, CheckpointError> {
        self.state_dict_observed(path, keep, &mut |_| {})
    }

    /// [`Self::state_dict_filtered`], reporting each loaded tensor to `on_loaded`.
    pub fn state_dict_observed(
        &mut self,
        path: &[&str],
        keep: impl Fn(&str) -> bool,
        on_loaded: &mut dyn FnMut(LoadProgress),
    ) -> Result<Vec<(String, Tensor)>, CheckpointError> {
        let entries = self.named_tensor_refs(path)?;
        let refs: Vec<(String, TensorRef)> = entries.into_iter().filter(|(n, _)| keep(n)).collect();
        let tensors = self.load_many_observed(refs.iter().map(|(_, t)| t), on_loaded)?;
        Ok(refs.into_iter().map(|(n, _)| n).zip(tensors).collect())
    }

    /// (name, tensor reference) pairs of the state dict at `path`, without reading any storage.
    pub fn named_tensor_refs(
        &self,
        path: &[&str],
    ) -> Result<Vec<(String, TensorRef)>, CheckpointError> {
        let v = self.value_at(path)?;
        let dict = v.as_dict().ok_or_else(|| {
            CheckpointError::Structure(format!("{path:?} is a {}, not a state dict", v.kind()))
        })?;
        dict.iter()
            .map(|(k, v)| {
                let name = k.as_str().ok_or_else(|| {
                    CheckpointError::Structure(format!(
                        "state dict {path:?} has a {} key",
                        k.kind()
                    ))
                })?;
                let t = v.as_tensor().ok_or_else(|| {
                    CheckpointError::Structure(format!(
                        "state dict entry {name} is a {}, not a tensor",
                        v.kind()
                    ))
                })?;
                Ok((name.to_string(), t.clone()))
            })
            .collect()
    }

    /// The list of tensors at `path` (e.g. `["ema", "shadow_params"]`), loaded in order.
    pub fn tensor_list(&mut self, path: &[&str]) -> Result<Vec<Tensor>, CheckpointError> {
        let v = self.value_at(path)?;
        let list = v.as_list().ok_or_else(|| {
            CheckpointError::Structure(format!("{path:?} is a {}, not a list", v.kind()))
        })?;
        let refs = list
            .iter()
            .enumerate()
            .map(|(i, v)| {
                v.as_tensor().cloned().ok_or_else(|| {
                    CheckpointError::Structure(format!(
                        "{path:?}[{i}] is a {}, not a tensor",
                        v.kind()
                    ))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        self.load_many(refs.iter())
    }

    /// Loads tensors in order, reading each shared storage member once.
    pub fn load_many<'t>(
        &mut self,
        refs: impl Iterator<Item = &'t TensorRef>,
    ) -> Result<Vec<Tensor>, CheckpointError> {
        self.load_many_observed(refs, &mut |_| {})
    }

    /// [`Self::load_many`], calling `on_loaded` after each tensor (progress of a multi-GB
    /// checkpoint, whose reading takes minutes).
    ///
    /// Memory, for any archive of `len` bytes: the tensors returned take at most 2 × `len` +
    /// 64 MiB, and the storages read while loading at most `len` more (their distinct declared
    /// sizes; each is dropped after its last view). A load that would need more is refused
    /// before any storage is read.
    pub fn load_many_observed<'t>(
        &mut self,
        refs: impl Iterator<Item = &'t TensorRef>,
        on_loaded: &mut dyn FnMut(LoadProgress),
    ) -> Result<Vec<Tensor>, CheckpointError> {
        let refs: Vec<&TensorRef> = refs.collect();
        let total = refs.len();
        // Every view of one small storage, or one expanded view per name, passes its own
        // checks; summed over a 200 KB pickle they asked for a TiB.
        let requested = refs.iter().try_fold(0u64, |sum, r| {
            let numel = r
                .shape
                .iter()
                .try_fold(1u64, |n, &d| n.checked_mul(d as u64))?;
            sum.checked_add(numel.checked_mul(r.dtype().size_bytes() as u64)?)
        });
        let cap = self
            .archive_len
            .saturating_mul(MATERIALISED_BYTES_PER_ARCHIVE_BYTE)
            .saturating_add(MAX_EXPANDED_BYTES);
        if requested.is_none_or(|b| b > cap) {
            return Err(CheckpointError::bad_tensor(
                format!("views of this {}-byte archive", self.archive_len),
                format!(
                    "{total} tensors would materialise {} bytes, more than {cap} \
                     ({MATERIALISED_BYTES_PER_ARCHIVE_BYTE}x the archive + {MAX_EXPANDED_BYTES})",
                    requested.map_or_else(|| "more than 2^64".into(), |b| b.to_string())
                ),
            ));
        }
        let mut uses = self.storage_uses(&refs)?;
        let mut cache: HashMap<&str, Vec<u8>> = HashMap::new();
        let mut bytes = 0u64;
        let mut out = Vec::with_capacity(refs.len());
        for r in refs {
            let key = &*r.storage.key;
            let storage = match cache.remove(key) {
                Some(b) => b,
                None => self.storage_bytes(r)?,
            };
            let t = r.materialise(&storage)?;
            // Held only until the last view of it, so the load holds at most the storages it
            // still needs, not every shared one it has read.
            if let Some(left) = uses.get_mut(key) {
                *left -= 1;
                if *left > 0 {
                    cache.insert(key, storage);
                }
            }
            bytes += t.data.len() as u64;
            out.push(t);
            on_loaded(LoadProgress {
                done: out.len(),
                total,
                bytes,
            });
        }
        Ok(out)
    }

    /// How many of `refs` view each storage, after refusing views that disagree on a storage's
    /// dtype or size and storages that together declare more bytes than the archive holds:
    /// members never share bytes, so such storages cannot all be there, and the check comes
    /// before any is read.
    fn storage_uses<'t>(
        &self,
        refs: &[&'t TensorRef],
    ) -> Result<HashMap<&'t str, usize>, CheckpointError> {
        let mut first: HashMap<&str, (&StorageRef, usize)> = HashMap::new();
        for r in refs {
            let s = &r.storage;
            let (seen, uses) = first.entry(&*s.key).or_insert((s, 0));
            if (seen.dtype, seen.numel) != (s.dtype, s.numel) {
                return Err(CheckpointError::bad_tensor(
                    format!("storage {}", s.key),
                    format!(
                        "tensors sharing it disagree on its dtype or size ({} x {} and {} x {})",
                        seen.dtype.name(),
                        seen.numel,
                        s.dtype.name(),
                        s.numel
                    ),
                ));
            }
            *uses += 1;
        }
        let declared = first.values().try_fold(0u64, |sum, (s, _)| {
            sum.checked_add(s.numel.checked_mul(s.dtype.size_bytes() as u64)?)
        });
        if declared.is_none_or(|b| b > self.archive_len) {
            return Err(CheckpointError::bad_tensor(
                "storages of the archive",
                format!(
                    "{} distinct storages declare {} bytes, more than the {}-byte archive holds",
                    first.len(),
                    declared.map_or_else(|| "more than 2^64".into(), |b| b.to_string()),
                    self.archive_len
                ),
            ));
        }
        Ok(first.into_iter().map(|(k, (_, n))| (k, n)).collect())
    }
}

/// Finds the folder holding `data.pkl` (torch uses the file stem at save time).
fn find_prefix<R: Read + Seek>(zip: &ZipArchive<R>) -> Result<String, CheckpointError> {
    let mut roots = zip.file_names().filter_map(|n| {
        let p = n.strip_suffix("data.pkl")?;
        // Only the top-level record: "data.pkl" or "<folder>/data.pkl".
        let ok = p.is_empty() || (p.ends_with('/') && p.matches('/').count() == 1);
        ok.then(|| p.to_string())
    });
    let first = roots.next().ok_or(CheckpointError::MissingDataPkl)?;
    // torch reads the folder of the first member, other readers another: with two roots the
    // archive holds two objects and which one loads depends on the tool.
    match roots.next() {
        None => Ok(first),
        Some(second) => Err(CheckpointError::MultipleDataPkl { first, second }),
    }
}

/// Reads a member of at most `limit` bytes (the archive length for storages: a member is
/// bytes of its own, see [`crate::zip_directory::check`]), refusing a larger one before
/// allocating for it.
fn read_member<R: Read + Seek>(
    zip: &mut ZipArchive<R>,
    name: &str,
    limit: u64,
) -> Result<Vec<u8>, CheckpointError> {
    let mut f = zip.by_name(name).map_err(|e| match e {
        ZipError::FileNotFound => CheckpointError::MissingMember {
            name: name.to_string(),
        },
        other => CheckpointError::Zip {
            detail: format!("member {name}: {other}"),
        },
    })?;
    let size = f.size();
    if size > limit {
        return Err(CheckpointError::TooLarge {
            what: name.to_string(),
            size,
            limit,
        });
    }
    let mut buf = Vec::with_capacity(size as usize);
    // Reading to EOF (the zip reader stops at the directory's size) is what triggers its CRC check.
    f.read_to_end(&mut buf).map_err(|e| CheckpointError::Zip {
        detail: format!("reading member {name}: {e}"),
    })?;
    if (buf.len() as u64) != size {
        return Err(CheckpointError::Zip {
            detail: format!("member {name} is truncated ({} of {size} bytes)", buf.len()),
        });
    }
    Ok(buf)
}

/// Where a [`TorchArchive::load_many_observed`] is: `done` of `total` tensors loaded, `bytes` of
/// tensor data [bytes] so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadProgress {
    pub done: usize,
    pub total: usize,
    pub bytes: u64,
}

#[cfg(test)]
mod tests;
