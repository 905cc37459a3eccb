//! Plain-data records: zeroed heap allocation and byte views, without building the large values
//! (up to 160 KiB) on a thread stack.

use shm_types::{LatentFrame, RobotState, Status, TaskEmbedding};

/// A fixed-size record made only of fixed-width numbers (and arrays of them) with no padding, so
/// every bit pattern, the all-zero one included, is a valid value and its bytes are its encoding.
///
/// # Safety
/// Implementors must have no padding, no pointers and no invariants beyond their bytes.
pub unsafe trait PlainRecord: Copy + Send + 'static {}

// SAFETY: the shm_types messages are `WireMessage`s (same contract, layout-tested there).
unsafe impl PlainRecord for LatentFrame {}
// SAFETY: as above.
unsafe impl PlainRecord for RobotState {}
// SAFETY: as above.
unsafe impl PlainRecord for Status {}
// SAFETY: as above.
unsafe impl PlainRecord for TaskEmbedding {}

#[cfg(test)]
// SAFETY: plain integers (ring unit tests).
unsafe impl PlainRecord for u64 {}
#[cfg(test)]
// SAFETY: plain integers (ring unit tests).
unsafe impl PlainRecord for [u64; 4] {}

/// A zeroed `T` on the heap.
pub fn boxed_zeroed<T: PlainRecord>() -> Box<T> {
    let layout = std::alloc::Layout::new::<T>();
    // SAFETY: every PlainRecord is non-zero-sized; all-zero is a valid value (trait contract).
    unsafe {
        let ptr = std::alloc::alloc_zeroed(layout) as *mut T;
        if ptr.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(ptr)
    }
}

/// `n` zeroed `T`s on the heap (queue slots).
pub(crate) fn boxed_zeroed_slice<T: PlainRecord>(n: usize) -> Box<[T]> {
    assert!(n > 0, "a queue needs at least one slot");
    let layout = std::alloc::Layout::array::<T>(n).expect("queue capacity overflows memory");
    // SAFETY: non-zero size; all-zero is a valid value (trait contract).
    unsafe {
        let ptr = std::alloc::alloc_zeroed(layout) as *mut T;
        if ptr.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(core::ptr::slice_from_raw_parts_mut(ptr, n))
    }
}

/// The record's bytes.
pub fn bytes_of<T: PlainRecord>(value: &T) -> &[u8] {
    // SAFETY: no padding, plain data (trait contract).
    unsafe {
        core::slice::from_raw_parts(value as *const T as *const u8, core::mem::size_of::<T>())
    }
}

/// Decodes a record from exactly `size_of::<T>()` bytes; `Err(len)` for any other length.
pub fn boxed_from_bytes<T: PlainRecord>(bytes: &[u8]) -> Result<Box<T>, usize> {
    if bytes.len() != core::mem::size_of::<T>() {
        return Err(bytes.len());
    }
    let mut value = boxed_zeroed::<T>();
    // SAFETY: any bit pattern is a valid T (trait contract); lengths checked above. Copying as
    // bytes also handles a source buffer that is not aligned for T.
    unsafe {
        core::ptr::copy_nonoverlapping(
            bytes.as_ptr(),
            &mut *value as *mut T as *mut u8,
            bytes.len(),
        )
    };
    Ok(value)
}
