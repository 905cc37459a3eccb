//! Tensor metadata as pickled by torch, and materialisation of (possibly strided) views into
//! contiguous row-major little-endian bytes.

use std::sync::Arc;

use crate::error::CheckpointError;

/// Largest tensor (bytes) a view may materialise when it has more elements than its storage.
pub(crate) const MAX_EXPANDED_BYTES: u64 = 64 << 20;

/// Element types of torch storages we can read. All are stored little-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    BF16,
    F16,
    F64,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl DType {
    /// Bytes per element.
    pub fn size_bytes(self) -> usize {
        match self {
            DType::F64 | DType::I64 => 8,
            DType::F32 | DType::I32 => 4,
            DType::BF16 | DType::F16 | DType::I16 => 2,
            DType::I8 | DType::U8 | DType::Bool => 1,
        }
    }

    /// Maps torch's legacy typed-storage class names (what `torch.save` pickles) to a dtype.
    pub fn from_storage_name(name: &str) -> Option<DType> {
        Some(match name {
            "FloatStorage" => DType::F32,
            "BFloat16Storage" => DType::BF16,
            "HalfStorage" => DType::F16,
            "DoubleStorage" => DType::F64,
            "LongStorage" => DType::I64,
            "IntStorage" => DType::I32,
            "ShortStorage" => DType::I16,
            "CharStorage" => DType::I8,
            "ByteStorage" => DType::U8,
            "BoolStorage" => DType::Bool,
            _ => return None,
        })
    }

    /// The dtype of a safetensors view (`None` for the ones no reference file uses).
    pub fn from_safetensors(dtype: safetensors::Dtype) -> Option<DType> {
        use safetensors::Dtype as S;
        Some(match dtype {
            S::F32 => DType::F32,
            S::BF16 => DType::BF16,
            S::F16 => DType::F16,
            S::F64 => DType::F64,
            S::I64 => DType::I64,
            S::I32 => DType::I32,
            S::I16 => DType::I16,
            S::I8 => DType::I8,
            S::U8 => DType::U8,
            S::BOOL => DType::Bool,
            _ => return None,
        })
    }

    pub fn is_float(self) -> bool {
        matches!(self, DType::F32 | DType::BF16 | DType::F16 | DType::F64)
    }

    /// safetensors' spelling, for messages and headers.
    pub fn name(self) -> &'static str {
        match self {
            DType::F32 => "F32",
            DType::BF16 => "BF16",
            DType::F16 => "F16",
            DType::F64 => "F64",
            DType::I64 => "I64",
            DType::I32 => "I32",
            DType::I16 => "I16",
            DType::I8 => "I8",
            DType::U8 => "U8",
            DType::Bool => "BOOL",
        }
    }
}

/// A storage as named by a persistent id: archive member `data/<key>`, `numel` elements of `dtype`.
#[derive(Debug, Clone, PartialEq)]
pub struct StorageRef {
    /// Shared with the pickle VM's string (a memo reference to it is not a copy).
    pub key: Arc<str>,
    pub dtype: DType,
    /// Element count the pickle claims; checked against the member's byte length when loaded.
    pub numel: u64,
    /// Device tag at save time (e.g. `cuda:0`); informational, data is always read to host memory.
    pub location: Arc<str>,
}

/// A tensor view into a storage (`_rebuild_tensor_v2` arguments), validated against the storage's
/// claimed element count when the pickle is read.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorRef {
    pub storage: StorageRef,
    /// Offset into the storage, in elements.
    pub offset: u64,
    pub shape: Vec<usize>,
    /// Strides in elements.
    pub stride: Vec<u64>,
}

impl TensorRef {
    pub fn dtype(&self) -> DType {
        self.storage.dtype
    }

    /// Element count (product of the shape); validated not to overflow at construction.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Builds a view, rejecting shapes that overflow or address elements past `storage.numel`.
    pub fn new(
        storage: StorageRef,
        offset: u64,
        shape: Vec<usize>,
        stride: Vec<u64>,
    ) -> Result<Self, CheckpointError> {
        let ctx = || format!("on storage {}", storage.key);
        if shape.len() != stride.len() {
            return Err(CheckpointError::bad_tensor(
                ctx(),
                format!(
                    "size has {} dims but stride has {}",
                    shape.len(),
                    stride.len()
                ),
            ));
        }
        let numel = shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| CheckpointError::bad_tensor(ctx(), "element count overflows"))?;
        let bytes = (numel as u64).checked_mul(storage.dtype.size_bytes() as u64);
        if bytes.is_none_or(|b| b > isize::MAX as u64) {
            return Err(CheckpointError::bad_tensor(ctx(), "tensor too large"));
        }
        // Zero/overlapping strides let a tiny storage describe a huge tensor; state dicts never
        // hold such views beyond small broadcasts, so cap what materialising may allocate.
        if numel as u64 > storage.numel && bytes.unwrap_or(u64::MAX) > MAX_EXPANDED_BYTES {
            return Err(CheckpointError::bad_tensor(
                ctx(),
                format!(
                    "overlapping view expands {} stored elements to {numel}",
                    storage.numel
                ),
            ));
        }
        if numel > 0 {
            let last = max_index(offset, &shape, &stride)
                .ok_or_else(|| CheckpointError::bad_tensor(ctx(), "stride arithmetic overflows"))?;
            if last >= storage.numel {
                return Err(CheckpointError::bad_tensor(
                    ctx(),
                    format!(
                        "view (offset {offset}, size {shape:?}, stride {stride:?}) reaches element {last} \
                         but the storage has {} elements",
                        storage.numel
                    ),
                ));
            }
        }
        Ok(TensorRef {
            storage,
            offset,
            shape,
            stride,
        })
    }

    /// Whether the view is the plain row-major layout, so its bytes are one contiguous slice.
    pub fn is_contiguous(&self) -> bool {
        let mut expected = 1u64;
        for (&d, &s) in self.shape.iter().zip(&self.stride).rev() {
            // Size-1 dims may carry any stride without changing the layout.
            if d != 1 && s != expected {
                return false;
            }
            expected = expected.saturating_mul(d as u64);
        }
        true
    }

    /// Copies the view out of the raw storage bytes into a contiguous tensor.
    pub fn materialise(&self, storage_bytes: &[u8]) -> Result<Tensor, CheckpointError> {
        let es = self.dtype().size_bytes();
        let numel = self.numel();
        let out_len = numel * es;
        if numel == 0 {
            return Ok(Tensor {
                dtype: self.dtype(),
                shape: self.shape.clone(),
                data: Vec::new(),
            });
        }
        // Validated in `new`: max_index < storage.numel, so this cannot overflow.
        let need = (max_index(self.offset, &self.shape, &self.stride).unwrap_or(u64::MAX))
            .saturating_add(1)
            .saturating_mul(es as u64);
        if (storage_bytes.len() as u64) < need {
            return Err(CheckpointError::StorageTooShort {
                key: self.storage.key.to_string(),
                have: storage_bytes.len() as u64,
                need,
            });
        }
        if self.is_contiguous() {
            let start = self.offset as usize * es;
            return Ok(Tensor {
                dtype: self.dtype(),
                shape: self.shape.clone(),
                data: storage_bytes[start..start + out_len].to_vec(),
            });
        }
        let mut data = Vec::with_capacity(out_len);
        let mut idx = vec![0usize; self.shape.len()];
        let mut pos = self.offset as usize;
        for _ in 0..numel {
            let b = pos * es;
            data.extend_from_slice(&storage_bytes[b..b + es]);
            // Odometer increment over the multi-index; `pos` tracks the strided element position.
            for d in (0..idx.len()).rev() {
                // Wrapping: a size-1 dim may carry an absurd stride; the wrap is undone at once
                // and every position actually read is ≤ max_index (checked above).
                idx[d] += 1;
                pos = pos.wrapping_add(self.stride[d] as usize);
                if idx[d] < self.shape[d] {
                    break;
                }
                pos = pos.wrapping_sub((self.stride[d] as usize).wrapping_mul(self.shape[d]));
                idx[d] = 0;
            }
        }
        Ok(Tensor {
            dtype: self.dtype(),
            shape: self.shape.clone(),
            data,
        })
    }
}

/// Largest storage element index a view touches (assumes no zero-size dim), or None on overflow.
fn max_index(offset: u64, shape: &[usize], stride: &[u64]) -> Option<u64> {
    shape.iter().zip(stride).try_fold(offset, |acc, (&d, &s)| {
        (d as u64)
            .checked_sub(1)
            .and_then(|m| m.checked_mul(s))
            .and_then(|x| acc.checked_add(x))
    })
}

/// A materialised tensor: contiguous, row-major, little-endian bytes of `dtype`.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub dtype: DType,
    pub shape: Vec<usize>,
    /// `numel() * dtype.size_bytes()` raw bytes.
    pub data: Vec<u8>,
}

impl Tensor {
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Values as f32 (bf16/f16 widened exactly, f64 rounded); integer tensors are an error.
    pub fn to_f32_vec(&self) -> Result<Vec<f32>, CheckpointError> {
        if !self.dtype.is_float() {
            return Err(CheckpointError::bad_tensor(
                "conversion",
                format!("{} tensor is not floating point", self.dtype.name()),
            ));
        }
        Ok(decode_le_f32(self.dtype, &self.data).expect("float dtypes decode"))
    }

    /// The same values as bf16 (round to nearest even, NaN kept quiet), for `--dtype bf16`.
    pub fn to_bf16(&self) -> Result<Tensor, CheckpointError> {
        if self.dtype == DType::BF16 {
            return Ok(self.clone());
        }
        let vals = self.to_f32_vec()?;
        let mut data = Vec::with_capacity(vals.len() * 2);
        for v in vals {
            data.extend_from_slice(&f32_to_bf16_bits(v).to_le_bytes());
        }
        Ok(Tensor {
            dtype: DType::BF16,
            shape: self.shape.clone(),
            data,
        })
    }

    /// The same values as f32 (exact for bf16/f16), for `--dtype f32`.
    pub fn to_f32(&self) -> Result<Tensor, CheckpointError> {
        if self.dtype == DType::F32 {
            return Ok(self.clone());
        }
        let vals = self.to_f32_vec()?;
        let data = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        Ok(Tensor {
            dtype: DType::F32,
            shape: self.shape.clone(),
            data,
        })
    }
}

/// f32 → bf16 bits, round-to-nearest-even like `torch.Tensor.to(torch.bfloat16)`.
pub fn f32_to_bf16_bits(v: f32) -> u16 {
    let bits = v.to_bits();
    if v.is_nan() {
        return ((bits >> 16) as u16) | 0x0040;
    }
    let round = 0x7FFF + ((bits >> 16) & 1);
    (bits.wrapping_add(round) >> 16) as u16
}

/// Little-endian f32 tensor bytes as values (a trailing partial element is ignored).
pub fn f32s_from_le(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Little-endian tensor bytes of `dtype` as f32: bf16/f16 widened exactly, f64 rounded, i64
/// converted (index tensors of fixtures); `None` for the other integer types and bool. The one
/// byte decoder of every reader (checkpoints, safetensors weights, fixtures).
pub fn decode_le_f32(dtype: DType, bytes: &[u8]) -> Option<Vec<f32>> {
    Some(match dtype {
        DType::F32 => f32s_from_le(bytes),
        DType::BF16 => bytes
            .chunks_exact(2)
            .map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16))
            .collect(),
        DType::F16 => bytes
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        DType::F64 => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        DType::I64 => bytes
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        DType::I32 | DType::I16 | DType::I8 | DType::U8 | DType::Bool => return None,
    })
}

/// IEEE half → f32, exact (including subnormals, inf, NaN).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h as u32) & 0x8000) << 16;
    let exp = ((h >> 10) & 0x1F) as u32;
    let mant = (h & 0x3FF) as u32;
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: value = m · 2^-24; normalise into an f32 exponent.
            let shift = m.leading_zeros() - 21;
            let m = (m << shift) & 0x3FF;
            let e = 127 - 15 + 1 - shift;
            sign | (e << 23) | (m << 13)
        }
        (0x1F, m) => sign | 0x7F80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sref(numel: u64) -> StorageRef {
        StorageRef {
            key: "0".into(),
            dtype: DType::F32,
            numel,
            location: "cpu".into(),
        }
    }

    fn bytes(vals: &[f32]) -> Vec<u8> {
        vals.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn transposed_view_is_materialised_row_major() {
        // Storage holds a 2x3 matrix [[0,1,2],[3,4,5]]; the view is its transpose (3x2).
        let st = bytes(&[0., 1., 2., 3., 4., 5.]);
        let t = TensorRef::new(sref(6), 0, vec![3, 2], vec![1, 3]).unwrap();
        assert!(!t.is_contiguous());
        let m = t.materialise(&st).unwrap();
        assert_eq!(m.to_f32_vec().unwrap(), vec![0., 3., 1., 4., 2., 5.]);
    }

    #[test]
    fn offset_view_reads_from_offset() {
        let st = bytes(&[9., 9., 1., 2.]);
        let t = TensorRef::new(sref(4), 2, vec![2], vec![1]).unwrap();
        assert_eq!(
            t.materialise(&st).unwrap().to_f32_vec().unwrap(),
            vec![1., 2.]
        );
    }

    #[test]
    fn view_past_storage_is_rejected() {
        assert!(TensorRef::new(sref(6), 1, vec![2, 3], vec![3, 1]).is_err());
        assert!(TensorRef::new(sref(6), 0, vec![usize::MAX, 2], vec![1, 1]).is_err());
        // A zero-stride view of one element may not expand into terabytes.
        assert!(TensorRef::new(sref(1), 0, vec![1 << 20, 1 << 20], vec![0, 0]).is_err());
        assert!(TensorRef::new(sref(1), 0, vec![4, 4], vec![0, 0]).is_ok());
    }

    #[test]
    fn short_storage_bytes_are_rejected() {
        let t = TensorRef::new(sref(4), 0, vec![4], vec![1]).unwrap();
        let err = t.materialise(&bytes(&[1., 2., 3.])).unwrap_err();
        assert!(matches!(
            err,
            CheckpointError::StorageTooShort {
                need: 16,
                have: 12,
                ..
            }
        ));
    }

    #[test]
    fn half_and_bf16_conversions_match_known_bit_patterns() {
        assert_eq!(f16_to_f32(0x3C00), 1.0);
        assert_eq!(f16_to_f32(0xC000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x7BFF), 65504.0);
        assert!(f16_to_f32(0x7C00).is_infinite());
        assert_eq!(f32_to_bf16_bits(1.0), 0x3F80);
        // 1 + 2^-8 is exactly halfway between two bf16 values: ties to even (down).
        assert_eq!(f32_to_bf16_bits(1.0 + 2f32.powi(-8)), 0x3F80);
        // 1 + 3·2^-8 ties up to the even neighbour.
        assert_eq!(f32_to_bf16_bits(1.0 + 3.0 * 2f32.powi(-8)), 0x3F82);
        assert!(f32::from_bits((f32_to_bf16_bits(f32::NAN) as u32) << 16).is_nan());
    }
}
