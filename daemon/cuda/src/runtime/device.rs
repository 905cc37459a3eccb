//! Allocation of the buffer plan (device and pinned host), weight and table upload.

use std::collections::HashMap;
use std::ffi::c_void;

use cudarc::driver::{result, sys};

use super::{drv, CudaError};
use crate::buffers::{BufferKind, BufferPlan, BufferSpec, DType};
use crate::kernels::f32_to_bf16_bits;

/// One allocation of the plan.
pub(crate) struct Allocation {
    pub spec: BufferSpec,
    /// Device pointer (device kinds) or host pointer (pinned) as an address.
    pub addr: u64,
}

/// Every buffer of a [`BufferPlan`], allocated once; freed on drop.
pub(crate) struct DeviceBuffers {
    pub allocs: Vec<Allocation>,
    index: HashMap<String, usize>,
}

impl DeviceBuffers {
    /// Allocates every buffer (device memory zeroed; pinned host memory zeroed).
    pub fn allocate(plan: &BufferPlan) -> Result<Self, CudaError> {
        Self::allocate_specs(&plan.buffers)
    }

    /// Allocates the given buffers.
    pub fn allocate_specs(specs: &[BufferSpec]) -> Result<Self, CudaError> {
        // Built in place: if an allocation fails, dropping `out` frees the earlier ones.
        let mut out = Self {
            allocs: Vec::with_capacity(specs.len()),
            index: HashMap::new(),
        };
        for spec in specs {
            let bytes = spec.padded_bytes().max(256);
            // SAFETY: plain allocations, zero-filled before use; freed in Drop.
            let addr = unsafe {
                if spec.kind == BufferKind::PinnedHost {
                    let p = result::malloc_host(bytes, 0).map_err(drv)?;
                    std::ptr::write_bytes(p as *mut u8, 0, bytes);
                    p as u64
                } else {
                    let p = result::malloc_sync(bytes).map_err(drv)?;
                    sys::cuMemsetD8_v2(p, 0, bytes).result().map_err(drv)?;
                    p
                }
            };
            out.index.insert(spec.name.clone(), out.allocs.len());
            out.allocs.push(Allocation {
                spec: spec.clone(),
                addr,
            });
        }
        Ok(out)
    }

    /// The allocation called `name`.
    pub fn get(&self, name: &str) -> Option<&Allocation> {
        self.index.get(name).map(|&i| &self.allocs[i])
    }

    /// Address of element `off` of `name` (bytes scaled by its element type).
    pub fn addr(&self, name: &str, off: usize) -> Result<u64, CudaError> {
        let a = self.get(name).ok_or_else(|| CudaError::Weight {
            name: name.to_string(),
            why: "not in the buffer plan".into(),
        })?;
        Ok(a.addr + (off * a.spec.dtype.bytes()) as u64)
    }

    /// Synchronous upload of f32 host values into `name`, converted to its element type.
    pub fn upload_f32(&self, name: &str, values: &[f32]) -> Result<(), CudaError> {
        let a = self.get(name).ok_or_else(|| CudaError::Weight {
            name: name.to_string(),
            why: "not in the buffer plan".into(),
        })?;
        if values.len() != a.spec.elems {
            return Err(CudaError::Weight {
                name: name.to_string(),
                why: format!("{} values, the plan has {}", values.len(), a.spec.elems),
            });
        }
        // SAFETY: the allocation holds ≥ elems elements of its type; synchronous copies.
        unsafe {
            match a.spec.dtype {
                DType::F32 => result::memcpy_htod_sync(a.addr, values).map_err(drv)?,
                DType::Bf16 => {
                    let bits: Vec<u16> = values.iter().map(|&v| f32_to_bf16_bits(v)).collect();
                    result::memcpy_htod_sync(a.addr, &bits).map_err(drv)?
                }
                DType::U32 => {
                    return Err(CudaError::Weight {
                        name: name.to_string(),
                        why: "u32 buffers are not uploaded from f32".into(),
                    })
                }
            }
        }
        Ok(())
    }

    /// The pinned host buffer `name` as a mutable f32 slice.
    pub fn pinned_mut(&mut self, name: &str) -> &mut [f32] {
        let a = self.get(name).expect("pinned buffer of the plan");
        debug_assert_eq!(a.spec.kind, BufferKind::PinnedHost);
        // SAFETY: a live page-locked allocation of `elems` f32, owned by self.
        unsafe { std::slice::from_raw_parts_mut(a.addr as *mut f32, a.spec.elems) }
    }
}

impl Drop for DeviceBuffers {
    fn drop(&mut self) {
        for a in &self.allocs {
            // SAFETY: each address came from the matching allocator and is freed once.
            unsafe {
                if a.spec.kind == BufferKind::PinnedHost {
                    let _ = result::free_host(a.addr as *mut c_void);
                } else {
                    let _ = result::free_sync(a.addr);
                }
            }
        }
    }
}
