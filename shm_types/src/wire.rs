//! Plain-old-data support shared by every message.

use core::mem::MaybeUninit;

use iceoryx2::prelude::ZeroCopySend;

/// A fixed-size wire message whose every field is a fixed-width integer or float (or an array of
/// them), so the all-zero bit pattern is a valid value.
///
/// # Safety
/// Implementors must consist only of such fields, with no padding and no invariants beyond their
/// bytes. All messages of this crate are checked for that by the layout tests.
pub unsafe trait WireMessage: ZeroCopySend + Copy + Sized + 'static {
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
        let layout = std::alloc::Layout::new::<Self>();
        // SAFETY: layout is non-zero-sized; the all-zero pattern is a valid `Self`.
        unsafe {
            let ptr = std::alloc::alloc_zeroed(layout) as *mut Self;
            if ptr.is_null() {
                std::alloc::handle_alloc_error(layout);
            }
            Box::from_raw(ptr)
        }
    }

    /// The message's bytes (for logging, hashing and byte-exact comparisons).
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: no padding, plain data (trait contract).
        unsafe {
            core::slice::from_raw_parts(
                self as *const Self as *const u8,
                core::mem::size_of::<Self>(),
            )
        }
    }

    /// Copies `bytes` (exactly `size_of::<Self>()` long) into `self`.
    fn copy_from_bytes(&mut self, bytes: &[u8]) -> Result<(), usize> {
        if bytes.len() != core::mem::size_of::<Self>() {
            return Err(bytes.len());
        }
        // SAFETY: any bit pattern of plain numbers is a valid `Self` (trait contract).
        unsafe {
            core::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                self as *mut Self as *mut u8,
                bytes.len(),
            )
        };
        Ok(())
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
