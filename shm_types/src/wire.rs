//! Plain-old-data support shared by every message.

use core::mem::MaybeUninit;

use iceoryx2::prelude::ZeroCopySend;

/// A fixed-size value made only of fixed-width integers and floats (and arrays of them) with no
/// padding, so every bit pattern, the all-zero one included, is a valid value and its bytes are
/// its encoding. The one plain-data contract of the system: wire messages ([`WireMessage`]) and
/// the decision log's records build on it.
///
/// # Safety
/// Implementors must consist only of such fields, with no padding, no pointers and no invariants
/// beyond their bytes. All messages of this crate are checked for that by the layout tests.
pub unsafe trait PlainData: Copy + Send + 'static {}

macro_rules! plain_numbers {
    ($($t:ty),*) => {$(
        // SAFETY: a fixed-width number: no padding, every bit pattern valid.
        unsafe impl PlainData for $t {}
    )*};
}
plain_numbers!(u8, u16, u32, u64, i8, i16, i32, i64, f32, f64);
// SAFETY: an array of plain data has no padding between its elements and no invariants.
unsafe impl<T: PlainData, const N: usize> PlainData for [T; N] {}

/// A zeroed `T` on the heap, without building it on the stack (values up to 160 KiB).
pub fn boxed_zeroed<T: PlainData>() -> Box<T> {
    let layout = std::alloc::Layout::new::<T>();
    assert!(layout.size() > 0, "plain data is never zero-sized");
    // SAFETY: non-zero size (checked); the all-zero pattern is a valid `T` (trait contract).
    unsafe {
        let ptr = std::alloc::alloc_zeroed(layout) as *mut T;
        if ptr.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(ptr)
    }
}

/// `n` (≥ 1) zeroed `T`s on the heap (queue slots).
pub fn boxed_zeroed_slice<T: PlainData>(n: usize) -> Box<[T]> {
    assert!(n > 0, "a queue needs at least one slot");
    let layout = std::alloc::Layout::array::<T>(n).expect("capacity overflows memory");
    assert!(layout.size() > 0, "plain data is never zero-sized");
    // SAFETY: non-zero size (checked); the all-zero pattern is a valid `T` (trait contract).
    unsafe {
        let ptr = std::alloc::alloc_zeroed(layout) as *mut T;
        if ptr.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(core::ptr::slice_from_raw_parts_mut(ptr, n))
    }
}

/// The value's bytes (its encoding: for logging, hashing and byte-exact comparisons).
pub fn bytes_of<T: PlainData>(value: &T) -> &[u8] {
    // SAFETY: no padding, plain data (trait contract).
    unsafe {
        core::slice::from_raw_parts(value as *const T as *const u8, core::mem::size_of::<T>())
    }
}

/// Copies `bytes` (exactly `size_of::<T>()` long, any alignment) into `value`; `Err(len)` for any
/// other length.
pub fn copy_from_bytes<T: PlainData>(value: &mut T, bytes: &[u8]) -> Result<(), usize> {
    if bytes.len() != core::mem::size_of::<T>() {
        return Err(bytes.len());
    }
    // SAFETY: any bit pattern is a valid `T` (trait contract); lengths checked above. Copying as
    // bytes also handles a source buffer that is not aligned for `T`.
    unsafe {
        core::ptr::copy_nonoverlapping(bytes.as_ptr(), value as *mut T as *mut u8, bytes.len())
    };
    Ok(())
}

/// Decodes a value from exactly `size_of::<T>()` bytes onto the heap; `Err(len)` for any other
/// length.
pub fn boxed_from_bytes<T: PlainData>(bytes: &[u8]) -> Result<Box<T>, usize> {
    if bytes.len() != core::mem::size_of::<T>() {
        return Err(bytes.len());
    }
    let mut value = boxed_zeroed::<T>();
    copy_from_bytes(&mut *value, bytes)?;
    Ok(value)
}

/// A fixed-size wire message: [`PlainData`] that iceoryx2 may place in shared memory.
///
/// # Safety
/// As [`PlainData`] (its contract is the whole contract; `ZeroCopySend` adds the type name).
pub unsafe trait WireMessage: PlainData + ZeroCopySend {
    /// Zero-fills an uninitialised slot in place (a loaned shared-memory sample), without building
    /// the large value on the stack.
    fn zeroed_in(slot: &mut MaybeUninit<Self>) -> &mut Self {
        // SAFETY: the all-zero pattern is a valid `Self` per the trait contract.
        unsafe {
            core::ptr::write_bytes(slot.as_mut_ptr(), 0, 1);
            slot.assume_init_mut()
        }
    }

    /// A zeroed value on the heap (buffers and tests; messages are too big for thread stacks).
    fn boxed_zeroed() -> Box<Self> {
        boxed_zeroed::<Self>()
    }

    /// The message's bytes (for logging, hashing and byte-exact comparisons).
    fn as_bytes(&self) -> &[u8] {
        bytes_of(self)
    }

    /// Copies `bytes` (exactly `size_of::<Self>()` long) into `self`.
    fn copy_from_bytes(&mut self, bytes: &[u8]) -> Result<(), usize> {
        copy_from_bytes(self, bytes)
    }
}

/// Compile-time layout assertion: size and alignment as the C header states them.
#[macro_export]
macro_rules! assert_layout {
    ($ty:ty, size = $size:expr, align = $align:expr) => {
        const _: () = assert!(core::mem::size_of::<$ty>() == $size);
        const _: () = assert!(core::mem::align_of::<$ty>() == $align);
    };
}
