//! A memory allocator for the programs that run the step (`sectio`, the Python module):
//! the system's, except that each large block starts at its own cache-line offset within
//! a page, so that the struct-of-arrays streams of the step do not all fall into the same
//! cache sets.
//!
//! # Decision: stagger the large blocks (the one unsafe module, for a measured gain)
//!
//! Every per-particle array (x, y, z, vx, …, and the back buffers) is one large block,
//! which the system allocator maps as fresh pages: all of them start at the same offset
//! in a page. The spring loop (`step.rs`) reads a particle's six arrays and its
//! neighbour's six at once, so a dozen streams whose addresses agree modulo 4 KiB share
//! one set of the 8-way L1 cache, and where the lattice's slab is itself a multiple of
//! 4 KiB (nx, ny, nz powers of two) the neighbours' streams land there too and evict each
//! other on every iteration. Measured on the project's 2-core AMD EPYC (Zen 2), 22
//! December 2026, `sectio bench --size N --threads 1 --steps 30`, the binaries without
//! and with this allocator taking turns, three rounds: 64³ 20.6 / 24.4 / 17.8 M
//! particle-steps/s without, 27.6 / 34.8 / 38.4 with; 128³ 22.6 / 22.2 / 26.4 without,
//! 37.0 / 37.0 / 38.1 with; 128³ on two threads (`--steps 15`) 57.6 / 56.1 / 55.7
//! without, 70.6 / 74.4 / 61.7 with. At 100³, whose slab of 40,000 bytes already spreads
//! the neighbours, the prototype gave 25.5 / 35.9 / 35.9 without and 36.8 / 37.6 / 34.1
//! with: within the machine's noise. The results are bit-identical: only where the
//! arrays lie changes (`sectio run` of a 64 × 33 × 33 box cut for 60 steps writes the
//! same summary with either binary).
//!
//! # Method
//!
//! A block of at least [`LARGE`] bytes (and an alignment of at most a cache line) is
//! allocated [`OFFSETS`] + 1 lines longer and handed out k lines in, k = 1, 2, …,
//! [`OFFSETS`] in turn (61 is prime, so consecutive arrays take 61 different sets); the
//! word before the handed-out address records k, so that freeing finds the block's start.
//! Small blocks and over-aligned ones go to the system allocator unchanged. Zeroed large
//! blocks stay the system's zeroed ones (fresh pages, zeroed lazily).
//!
//! This is the only unsafe code of the core; it is what a global allocator is. The
//! `sectio` binary and the Python module install it with `#[global_allocator]`; a
//! program that embeds `sectio-core` may do the same.

#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The allocator (module docs). Install with
/// `#[global_allocator] static ALLOC: sectio_core::alloc::Staggered = sectio_core::alloc::Staggered;`.
pub struct Staggered;

/// Blocks of at least this many bytes are staggered (a row of 65,536 particles).
pub const LARGE: usize = 1 << 18;
/// Bytes of a cache line: the unit of the offsets, and the alignment of a staggered block.
pub const LINE: usize = 64;
/// The number of different offsets, in lines (less than a page's 64).
pub const OFFSETS: usize = 61;

/// The offset the next large block takes, counted up and taken modulo [`OFFSETS`].
static NEXT: AtomicUsize = AtomicUsize::new(0);

/// Whether a block of `layout` is staggered.
fn staggers(layout: Layout) -> bool {
    layout.size() >= LARGE && layout.align() <= LINE
}

/// The system block that holds a staggered block of `layout`: [`OFFSETS`] + 1 lines
/// longer, aligned to a line.
fn outer(layout: Layout) -> Layout {
    Layout::from_size_align(layout.size() + (OFFSETS + 1) * LINE, LINE)
        .expect("a block that fits in memory, plus 62 lines, is a valid layout")
}

/// Hand out the block `base` (from the system, of [`outer`]'s layout) `k` lines in, with
/// `k` recorded in the word before.
///
/// # Safety
///
/// `base` is null or the start of a live system block of `outer(layout)`.
unsafe fn hand_out(base: *mut u8) -> *mut u8 {
    if base.is_null() {
        return base;
    }
    let k = 1 + NEXT.fetch_add(1, Ordering::Relaxed) % OFFSETS;
    // SAFETY: k ≤ OFFSETS lines lie inside the block (it has OFFSETS + 1 lines more than
    // the caller's size), and the word before p lies in its first k ≥ 1 lines; p is
    // line-aligned, so that word is aligned for a usize.
    unsafe {
        let p = base.add(k * LINE);
        p.cast::<usize>().sub(1).write(k);
        p
    }
}

// SAFETY: every block comes from `System`; a staggered one is handed out inside a system
// block of its `outer` layout, line-aligned (at least the caller's alignment), with at
// least the caller's size after it, and freed through the same layout from the offset it
// recorded. The caller's layout decides both ways whether a block is staggered, and
// `GlobalAlloc` passes the same layout to `dealloc` as to `alloc`.
unsafe impl GlobalAlloc for Staggered {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !staggers(layout) {
            // SAFETY: the caller's contract, passed on.
            return unsafe { System.alloc(layout) };
        }
        // SAFETY: `outer` has a non-zero size; its block is what `hand_out` expects.
        unsafe { hand_out(System.alloc(outer(layout))) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !staggers(layout) {
            // SAFETY: the caller's contract, passed on.
            return unsafe { System.alloc_zeroed(layout) };
        }
        // SAFETY: as in `alloc`; the block is zeroed but for the recorded word, which
        // lies before the handed-out address.
        unsafe { hand_out(System.alloc_zeroed(outer(layout))) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if !staggers(layout) {
            // SAFETY: the caller's contract, passed on.
            return unsafe { System.dealloc(ptr, layout) };
        }
        // SAFETY: `ptr` was handed out by `hand_out` for this layout: the word before it
        // holds k, and k lines before it starts the system block of `outer(layout)`.
        unsafe {
            let k = ptr.cast::<usize>().sub(1).read();
            System.dealloc(ptr.sub(k * LINE), outer(layout));
        }
    }
}
