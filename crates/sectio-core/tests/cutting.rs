//! The cut: the three searches agree bit for bit on deformed lattices; the cut does not
//! depend on Δs; retracting never cuts; a stroke through a resting box cuts exactly the
//! springs between particles it passed on opposite sides; the two bits of a spring
//! always agree; a particle's side, once the blade passed it, does not change with motion.

use glam::{DVec3, Vec3};
use proptest::prelude::*;
use sectio_core::bench::SplitMix64;
use sectio_core::blade::Blade;
use sectio_core::cut::{BladeMove, CutAlgorithm, SideLabels, advance_and_cut, cut};
use sectio_core::lattice::BITS;
use sectio_core::{Lattice, State};

fn bits_agree(lattice: &Lattice, s: &State) {
    for i in 0..lattice.len() {
        for b in 0..BITS {
            if let Some(j) = lattice.neighbour(i, b) {
                assert_eq!(
                    s.alive[i] >> b & 1,
                    s.alive[j] >> (b ^ 1) & 1,
                    "spring {i} bit {b} disagrees with {j}"
                );
            } else {
                assert_eq!(s.alive[i] >> b & 1, 0);
            }
        }
    }
}

/// A lattice deformed by up to `amount`·p, stretched along x by `stretch`, with a few
/// springs already cut.
fn deformed(seed: u64, amount: f32, stretch: f32) -> (Lattice, State) {
    let lattice = Lattice::new([6, 5, 7], 0.1, Vec3::new(-0.25, 0.0, -0.3));
    let mut s = State::at_rest(&lattice, 1.0);
    let mut rng = SplitMix64(seed);
    let a = amount * lattice.spacing;
    for i in 0..lattice.len() {
        let r = lattice.rest_position(i);
        let j = Vec3::new(rng.uniform(-a, a), rng.uniform(-a, a), rng.uniform(-a, a));
        s.pos.set(i, Vec3::new(r.x * stretch, r.y, r.z) + j);
    }
    for _ in 0..20 {
        let i = (rng.next_u64() % lattice.len() as u64) as usize;
        let b = (rng.next_u64() % BITS as u64) as usize;
        if let Some(j) = lattice.neighbour(i, b) {
            s.alive[i] &= !(1 << b);
            s.alive[j] &= !(1 << (b ^ 1));
        }
    }
    s.refresh_bounds(&lattice);
    (lattice, s)
}

fn v3(a: [f32; 3]) -> Vec3 {
    Vec3::from_array(a)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn the_three_searches_break_the_same_springs(
        seed in any::<u64>(),
        amount in 0.0f32..0.45,
        stretch in 0.8f32..1.6,
        a in prop::array::uniform3(-0.5f32..0.5),
        b in prop::array::uniform3(-0.5f32..0.5),
        d in prop::array::uniform3(-0.5f32..0.5),
        width in 0.02f32..0.4,
        steps in 1usize..6,
    ) {
        let Ok(mut blade) = Blade::new(v3(a), v3(b), v3(d), width, width * 0.5) else {
            return Ok(()); // degenerate blades are tested elsewhere
        };
        let (lattice, s0) = deformed(seed, amount, stretch);
        let mut states = [s0.clone(), s0.clone(), s0];
        let mut sides: [SideLabels; 3] = Default::default();
        for _ in 0..steps {
            let (from, to) = blade.advance(blade.ds());
            let step = BladeMove { blade: &blade, from, to };
            let reports: Vec<_> = CutAlgorithm::ALL
                .iter()
                .zip(states.iter_mut().zip(sides.iter_mut()))
                .map(|(&alg, (s, l))| cut(&lattice, s, step, l, alg))
                .collect();
            for k in 1..3 {
                prop_assert_eq!(&reports[0].broken, &reports[k].broken);
                prop_assert_eq!(&states[0].alive, &states[k].alive);
                prop_assert_eq!(sides[0].sides(), sides[k].sides());
            }
        }
        bits_agree(&lattice, &states[2]);
    }

    #[test]
    fn swept_breaks_the_same_springs_whatever_the_step(
        a in prop::array::uniform3(-0.5f32..0.5),
        b in prop::array::uniform3(-0.5f32..0.5),
        n_steps in 2usize..40,
    ) {
        // A resting lattice, a blade starting above it and cutting down.
        let lattice = Lattice::new([6, 5, 7], 0.1, Vec3::new(-0.25, 0.0, -0.3));
        let top = Vec3::new(0.0, 0.55, 0.0);
        let (a, b) = (v3(a) * Vec3::new(1.0, 0.0, 1.0) + top, v3(b) * Vec3::new(1.0, 0.0, 1.0) + top);
        let Ok(template) = Blade::new(a, b, a + Vec3::Y, 0.2, 0.05) else { return Ok(()); };
        let total = 0.3f32;
        let ds = total / n_steps as f32;
        let mut many = State::at_rest(&lattice, 1.0);
        let mut blade = template;
        let mut sides = SideLabels::default();
        while blade.travel() < total {
            let d = ds.min(total - blade.travel());
            advance_and_cut(&lattice, &mut many, &mut blade, &mut sides, d, CutAlgorithm::Swept);
        }
        // One step over the same travel.
        let travelled = blade.travel();
        let mut one = State::at_rest(&lattice, 1.0);
        let mut blade = template;
        blade.set_travel(travelled);
        let mut sides = SideLabels::default();
        cut(&lattice, &mut one, BladeMove { blade: &blade, from: 0.0, to: travelled }, &mut sides, CutAlgorithm::Swept);
        prop_assert_eq!(&many.alive, &one.alive);
        bits_agree(&lattice, &one);
    }
}

#[test]
fn retracting_never_cuts() {
    for alg in CutAlgorithm::ALL {
        let (lattice, mut s) = deformed(9, 0.2, 1.0);
        let before = s.alive.clone();
        let mut blade = Blade::new(
            Vec3::new(-0.5, 0.2, 0.0),
            Vec3::new(0.5, 0.2, 0.0),
            Vec3::new(0.0, 0.5, 0.0),
            0.3,
            0.1,
        )
        .expect("valid");
        let mut sides = SideLabels::default();
        for _ in 0..10 {
            let back = -blade.ds();
            let r = advance_and_cut(&lattice, &mut s, &mut blade, &mut sides, back, alg);
            assert_eq!(r.springs_cut, 0, "{alg:?}");
        }
        assert_eq!(before, s.alive, "{alg:?}");
    }
}

/// An independent computation in f64 from the definition: the springs whose two ends
/// both lie in the rectangle the stroke covers (edge length × travel, seen along the
/// plane's normal) on opposite sides of the plane.
fn crossing_the_rectangle(
    lattice: &Lattice,
    s: &State,
    a: DVec3,
    b: DVec3,
    d: DVec3,
    travel: f64,
) -> Vec<(usize, usize)> {
    let u = (b - a).normalize();
    let n = u.cross(d).normalize();
    let len = (b - a).length();
    let mut out = Vec::new();
    for i in 0..lattice.len() {
        for bit in 0..BITS {
            let Some(j) = lattice.neighbour(i, bit) else {
                continue;
            };
            if i > j {
                continue;
            }
            let (pi, pj) = (s.pos.get(i).as_dvec3(), s.pos.get(j).as_dvec3());
            let (si, sj) = ((pi - a).dot(n), (pj - a).dot(n));
            if si.signum() == sj.signum() {
                continue;
            }
            let inside = |x: DVec3| {
                let (along, down) = ((x - a).dot(u), -(x - a).dot(d));
                (0.0..=len).contains(&along) && (0.0..=travel).contains(&down)
            };
            if inside(pi) && inside(pj) {
                out.push((i, bit));
            }
        }
    }
    out
}

#[test]
fn a_stroke_through_a_resting_box_cuts_exactly_the_springs_crossing_it() {
    let lattice = Lattice::new([9, 6, 8], 0.05, Vec3::ZERO);
    // A slanted blade whose edge covers part of the box, starting above it.
    let (a, b) = (Vec3::new(-0.013, 0.31, 0.07), Vec3::new(0.29, 0.33, 0.283));
    let dp = Vec3::new(0.1, 0.9, 0.05);
    for alg in [
        CutAlgorithm::Swept,
        CutAlgorithm::BoundingVolume,
        CutAlgorithm::Brute,
    ] {
        let mut s = State::at_rest(&lattice, 1.0);
        let mut blade = Blade::new(a, b, dp, 0.06, 0.02).expect("valid");
        let mut sides = SideLabels::default();
        let travel = 0.2f32;
        while blade.travel() < travel {
            let d = blade.ds().min(travel - blade.travel());
            advance_and_cut(&lattice, &mut s, &mut blade, &mut sides, d, alg);
        }
        bits_agree(&lattice, &s);
        let expected = crossing_the_rectangle(
            &lattice,
            &State::at_rest(&lattice, 1.0),
            a.as_dvec3(),
            b.as_dvec3(),
            blade.direction().as_dvec3(),
            f64::from(travel),
        );
        assert!(!expected.is_empty());
        let mut got = Vec::new();
        for i in 0..lattice.len() {
            for bit in 0..BITS {
                if let Some(j) = lattice.neighbour(i, bit)
                    && i < j
                    && s.alive[i] & (1 << bit) == 0
                {
                    got.push((i, bit));
                }
            }
        }
        assert_eq!(got, expected);
    }
}

#[test]
fn a_blade_that_misses_cuts_nothing() {
    let (lattice, mut s) = deformed(1, 0.1, 1.0);
    let before = s.alive.clone();
    let mut blade = Blade::new(
        Vec3::new(5.0, 5.0, 5.0),
        Vec3::new(6.0, 5.0, 5.0),
        Vec3::new(5.0, 6.0, 5.0),
        0.2,
        0.1,
    )
    .expect("valid");
    for alg in CutAlgorithm::ALL {
        let mut sides = SideLabels::default();
        let r = advance_and_cut(&lattice, &mut s, &mut blade, &mut sides, 0.1, alg);
        assert_eq!(r.springs_cut, 0);
    }
    assert_eq!(before, s.alive);
}

/// A layer of particles lying exactly on the blade's plane, jittered across it by a
/// rounding's worth between blade moves, as a body at rest is: each keeps the side it had
/// when the blade passed it, so the stroke leaves two pieces and no stray particle (the
/// decision by current positions left single particles here).
#[test]
fn motion_after_the_blade_passed_does_not_flip_a_side() {
    let lattice = Lattice::new([9, 5, 5], 0.025, Vec3::new(-0.1, 0.0, -0.05));
    for alg in CutAlgorithm::ALL {
        let mut s = State::at_rest(&lattice, 1.0);
        let mut rng = SplitMix64(5);
        // Edge along x in the plane z = 0, a lattice plane, cutting down from above.
        let mut blade = Blade::new(
            Vec3::new(-0.2, 0.15, 0.0),
            Vec3::new(0.2, 0.15, 0.0),
            Vec3::new(0.0, 0.5, 0.0),
            0.05,
            0.01,
        )
        .expect("valid");
        let mut sides = SideLabels::default();
        while blade.travel() < 0.3 {
            for i in 0..lattice.len() {
                let r = lattice.rest_position(i);
                let jitter = Vec3::new(0.0, 0.0, rng.uniform(-1e-6, 1e-6));
                s.pos.set(i, r + jitter);
            }
            s.refresh_bounds(&lattice);
            advance_and_cut(&lattice, &mut s, &mut blade, &mut sides, 0.01, alg);
        }
        bits_agree(&lattice, &s);
        let roots = sectio_core::pieces::component_roots(&lattice, &s.alive);
        let mut sizes = std::collections::HashMap::new();
        for r in roots {
            *sizes.entry(r).or_insert(0usize) += 1;
        }
        let mut sizes: Vec<usize> = sizes.into_values().collect();
        sizes.sort_unstable();
        // Two pieces: the 2 × 45 particles off the plane and each on-plane particle with
        // the side it had when the blade passed it.
        assert_eq!(sizes.len(), 2, "{alg:?}: pieces {sizes:?}");
        assert!(
            sizes[0] >= 90 && sizes.iter().sum::<usize>() == 225,
            "{alg:?}: {sizes:?}"
        );
    }
}
