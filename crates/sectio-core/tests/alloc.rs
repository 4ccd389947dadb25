//! The staggered allocator (`sectio_core::alloc`) installed as this test binary's global
//! allocator: every block is aligned as asked and holds its bytes, zeroed blocks are
//! zero, growing vectors keep their contents, large blocks start at different cache
//! lines of a page, and a simulation steps on it as on the system's.

#![allow(unsafe_code)] // the raw allocation calls of the first test

use std::alloc::{Layout, alloc, alloc_zeroed, dealloc};

use sectio_core::alloc::{LARGE, LINE, OFFSETS, Staggered};

#[global_allocator]
static ALLOC: Staggered = Staggered;

fn every_block_is_aligned_and_holds_its_bytes() {
    for size in [1, 24, 4096, LARGE - 1, LARGE, LARGE + 3, 5 << 20] {
        for align in [1, 4, 8, 16, 64, 128, 4096] {
            let layout = Layout::from_size_align(size, align).expect("layout");
            // SAFETY: a non-zero size; the block is written within its size and freed
            // with its layout.
            unsafe {
                let p = alloc(layout);
                assert!(!p.is_null());
                assert_eq!(p as usize % align, 0, "size {size} align {align}");
                for at in [0, size / 2, size - 1] {
                    p.add(at).write((at % 251) as u8);
                }
                for at in [0, size / 2, size - 1] {
                    assert_eq!(p.add(at).read(), (at % 251) as u8);
                }
                dealloc(p, layout);
                let z = alloc_zeroed(layout);
                assert_eq!(z as usize % align, 0);
                assert!(
                    (0..size)
                        .step_by(997)
                        .chain([size - 1])
                        .all(|at| z.add(at).read() == 0)
                );
                dealloc(z, layout);
            }
        }
    }
}

fn growing_vectors_keep_their_contents() {
    let mut v: Vec<u32> = Vec::new();
    for k in 0..(3 * LARGE as u32 / 4) {
        v.push(k);
    }
    assert!(v.iter().enumerate().all(|(k, &x)| x == k as u32));
    v.shrink_to_fit();
    assert!(v.iter().enumerate().all(|(k, &x)| x == k as u32));
}

/// Consecutive large blocks are handed out at consecutive offsets from their system
/// blocks (the word before each holds its offset in lines).
fn large_blocks_start_at_different_lines() {
    let blocks: Vec<Vec<f32>> = (0..OFFSETS).map(|_| vec![0.0f32; 1 << 20]).collect();
    let mut offsets: Vec<usize> = blocks
        .iter()
        .map(|b| {
            let at = b.as_ptr();
            assert_eq!(at as usize % LINE, 0);
            // SAFETY: the allocator wrote the block's offset in the word before it.
            unsafe { at.cast::<usize>().sub(1).read() }
        })
        .collect();
    assert!(
        offsets.iter().all(|k| (1..=OFFSETS).contains(k)),
        "{offsets:?}"
    );
    offsets.sort_unstable();
    offsets.dedup();
    assert_eq!(offsets.len(), OFFSETS, "{offsets:?}");
}

/// One test, so that no other test's allocations take turns of the offsets' counter
/// while `large_blocks_start_at_different_lines` counts them.
#[test]
fn the_allocator_serves_the_step() {
    large_blocks_start_at_different_lines();
    every_block_is_aligned_and_holds_its_bytes();
    growing_vectors_keep_their_contents();
    // 64³ places: every per-particle array is staggered; the same on one and two threads.
    let text = "[object]\nsize = [1.575, 1.575, 1.575]\nstep = 0.025\n[material]\npreset = \"soft\"\n[world]\nroom = { min = [-1.0, 0.0, -1.0], max = [1.0, 2.0, 1.0] }\n[solver]\ndt = 2e-4\n";
    let scene = sectio_core::scene::Scene::parse(text, std::path::Path::new("alloc.toml"), "alloc")
        .expect("scene");
    assert_eq!(scene.lattice.len(), 64 * 64 * 64);
    let states: Vec<_> = [1, 2]
        .map(|threads| {
            let mut sim = scene.simulation(Some(threads)).expect("pool");
            for _ in 0..5 {
                sim.step().expect("finite");
            }
            (sim.state.pos.clone(), sim.state.vel.clone())
        })
        .into();
    assert!(states[0] == states[1]);
    assert!(states[0].0.y.iter().any(|&y| y != 0.0));
}
