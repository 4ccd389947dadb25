//! Determinism, pinned: the state's hash after a fixed run of a scene that steps, cuts and
//! follows its pieces, on one thread and on two. Any change to the numbers the step or the
//! cut produces changes the hash.
//!
//! When a change is *meant* to change the results (a new force term, a different
//! summation order), re-mint the hash: run
//! `cargo test -p sectio-core --test golden_hash -- --nocapture`, check that the other
//! tests (physics, parity, scenes) still pass, and paste the printed hash into `GOLDEN`
//! with a line in the commit message saying why the results changed. A change that is
//! *not* meant to change them (a refactor, a speed-up) must leave the hash alone.

use sectio_core::scene::Scene;

/// The hash of `paper-soft.toml` after `STEPS` steps (it cuts from t = 0.02 s on).
const GOLDEN: u64 = 0xc046_3854_806a_5417;
const STEPS: usize = 400;

/// FNV-1a over the bits of positions, velocities, masks and piece ids.
fn state_hash(s: &sectio_core::State) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |w: u32| {
        for b in w.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for a in [&s.pos.x, &s.pos.y, &s.pos.z, &s.vel.x, &s.vel.y, &s.vel.z] {
        a.iter().for_each(|v| eat(v.to_bits()));
    }
    s.alive.iter().for_each(|&m| eat(m));
    s.piece.iter().for_each(|&p| eat(p));
    h
}

#[test]
fn the_state_hash_is_pinned_and_the_same_on_one_and_two_threads() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/paper-soft.toml");
    let mut scene = Scene::load(&path).expect("scene");
    // Cut early, so that the pinned run covers the cut, its labels and the obstacle.
    scene.actions[0].at = 0.02;
    let mut hashes = Vec::new();
    for threads in [1, 2] {
        let mut sim = scene.simulation(Some(threads)).expect("pool");
        for _ in 0..STEPS {
            sim.step().expect("finite");
        }
        assert!(sim.totals.springs_cut > 0, "the run must cut");
        hashes.push(state_hash(&sim.state));
    }
    println!("state hash after {STEPS} steps: {:#018x}", hashes[0]);
    assert_eq!(hashes[0], hashes[1], "one and two threads differ");
    assert_eq!(
        hashes[0], GOLDEN,
        "the results changed (see the module docs to re-mint)"
    );
}
