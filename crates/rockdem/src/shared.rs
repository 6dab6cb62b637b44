//! Particle arrays that the blocks of one step read in common while each block
//! moves its own discs.
//!
//! In a step each block of discs applies the contact law to its pairs and then
//! moves those of its discs that no other block reads (see `engine.rs`): a
//! block's pairs read its own discs and the j discs of its cross pairs, which
//! lie in other blocks' *deferred* chunks, moved only after every block is done.
//! So while one thread writes the discs of its block, another may read other
//! elements of the same arrays, never the same ones. Plain `&[f64]` slices
//! would promise that nobody writes any element while they live; a slice of
//! [`SharedF64`] promises nothing of the kind (each element is an
//! [`UnsafeCell`]), and the one place that writes through it,
//! [`exclusive`], states what its caller must guarantee.

use std::cell::UnsafeCell;

/// One `f64` of an array shared between the blocks of a step.
#[repr(transparent)]
pub(crate) struct SharedF64(UnsafeCell<f64>);

// SAFETY: the only access is `get` (a read) and `exclusive` (a write through a
// `&mut` its caller guarantees nobody else reads or writes at the same time), so
// no element is ever written by one thread while another accesses it.
unsafe impl Sync for SharedF64 {}

impl SharedF64 {
    /// The value.
    #[inline(always)]
    pub(crate) fn get(&self) -> f64 {
        // SAFETY: no thread writes this element while others may read it (the
        // contract of `exclusive`)
        unsafe { *self.0.get() }
    }
}

/// `s` as an array the blocks of a step share (for as long as the borrow lasts).
pub(crate) fn share(s: &mut [f64]) -> &[SharedF64] {
    // SAFETY: SharedF64 is a transparent UnsafeCell<f64>, which has the layout
    // of f64; the exclusive borrow of `s` is handed on to the shared cells
    unsafe { &*(s as *mut [f64] as *const [SharedF64]) }
}

/// The elements `s` as a plain mutable slice.
///
/// # Safety
/// While the result lives, no other thread may read or write these elements
/// (through `get` or another `exclusive`), and this thread only through the
/// result.
#[allow(clippy::mut_from_ref)]
#[inline(always)]
pub(crate) unsafe fn exclusive(s: &[SharedF64]) -> &mut [f64] {
    // a pointer to an UnsafeCell's contents may be written through
    unsafe { std::slice::from_raw_parts_mut(UnsafeCell::raw_get(s.as_ptr().cast()), s.len()) }
}
