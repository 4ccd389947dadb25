//! N and spring counts by kind for small boxes, counted independently of the lattice code:
//! every pair of grid points is classified by its integer offset.

use glam::Vec3;
use sectio_core::lattice::BITS;
use sectio_core::{Lattice, SpringCounts, State};

/// (structural, shear, bend) by brute force over all pairs of grid points.
fn count_pairs(dims: [usize; 3]) -> (u64, u64, u64) {
    let pts: Vec<[i64; 3]> = (0..dims[0])
        .flat_map(|x| {
            (0..dims[1])
                .flat_map(move |y| (0..dims[2]).map(move |z| [x as i64, y as i64, z as i64]))
        })
        .collect();
    let (mut st, mut sh, mut be) = (0, 0, 0);
    for (a, p) in pts.iter().enumerate() {
        for q in &pts[a + 1..] {
            let d: Vec<i64> = (0..3).map(|k| (p[k] - q[k]).abs()).collect();
            let ones = d.iter().filter(|&&v| v == 1).count();
            let twos = d.iter().filter(|&&v| v == 2).count();
            let zeros = d.iter().filter(|&&v| v == 0).count();
            match (ones, twos, zeros) {
                (1, 0, 2) => st += 1,
                (2, 0, 1) => sh += 1,
                (0, 1, 2) => be += 1,
                _ => {}
            }
        }
    }
    (st, sh, be)
}

#[test]
fn particle_and_spring_counts_match_an_independent_count() {
    // (cells per axis) → particles = cells + 1.
    for cells in [
        [2, 2, 2],
        [3, 1, 4],
        [1, 1, 1],
        [4, 0, 3],
        [5, 0, 0],
        [0, 0, 0],
    ] {
        let dims = cells.map(|c| c + 1);
        let lattice = Lattice::new(dims, 0.1, Vec3::ZERO);
        assert_eq!(
            lattice.len(),
            dims.iter().product::<usize>(),
            "N for {cells:?}"
        );
        let state = State::at_rest(&lattice, 1.0);
        let counts = SpringCounts::of_masks(&state.alive);
        let (st, sh, be) = count_pairs(dims);
        assert_eq!(
            (counts.structural, counts.shear, counts.bend),
            (st, sh, be),
            "springs for {cells:?}"
        );
    }
    // A hand check of the counter: 2×2×2 cells = 27 particles, 54 structural springs
    // (3 axes × 2 per line × 9 lines) and 27 bend springs (3 axes × 1 per line × 9 lines).
    let (st, _, be) = count_pairs([3, 3, 3]);
    assert_eq!(st, 54);
    assert_eq!(be, 27);
}

#[test]
fn rest_lengths_by_kind() {
    let lattice = Lattice::new([3, 3, 3], 0.05, Vec3::ZERO);
    let state = State::at_rest(&lattice, 1.0);
    for i in 0..lattice.len() {
        for b in 0..BITS {
            if let Some(j) = lattice.neighbour(i, b) {
                let d = state.pos.get(i).distance(state.pos.get(j));
                assert!((d - lattice.rest_length(b)).abs() < 1e-6, "bit {b}: {d}");
            }
        }
    }
    assert!((lattice.rest_length(6) - 0.05 * 2f32.sqrt()).abs() < 1e-7);
    assert_eq!(lattice.rest_length(20), 0.1);
}

#[test]
fn masks_are_symmetric_at_rest() {
    let lattice = Lattice::new([4, 2, 5], 0.1, Vec3::ZERO);
    let state = State::at_rest(&lattice, 1.0);
    for i in 0..lattice.len() {
        for b in 0..BITS {
            match lattice.neighbour(i, b) {
                Some(j) => {
                    assert_ne!(state.alive[i] & (1 << b), 0);
                    assert_ne!(state.alive[j] & (1 << (b ^ 1)), 0);
                }
                None => assert_eq!(state.alive[i] & (1 << b), 0),
            }
        }
    }
}
