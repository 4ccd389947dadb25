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
const GOLDEN: u64 = 0xcf50_e495_6bd0_ffc3;
const STEPS: usize = 400;

/// The same scene under the large-step solver (`integrator = "vbd"`, 1/60 s, 10 sweeps)
/// after `VBD_STEPS` steps. Minted when the sweeps moved onto the layout by colour
/// (`step/vbd/classes.rs`), whose results matched the scalar sweeps before it bit for
/// bit on five scenes (dropped and cut in three materials, pinned and pulled, a
/// voxelised sphere cut); re-minted when a spring's damping came to be taken from its
/// ends' relative displacement, (c/h)·((d_j − d_i)·n) (the same force, rounded
/// otherwise: `step/vbd.rs`, `per_unit`).
const GOLDEN_VBD: u64 = 0xff79_f189_16b1_e886;
const VBD_STEPS: usize = 40;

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

/// `paper-soft.toml`, cut early so that the pinned run covers the cut, its labels and
/// the obstacle.
fn paper_soft() -> Scene {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/paper-soft.toml");
    let mut scene = Scene::load(&path).expect("scene");
    scene.actions[0].at = 0.02;
    scene
}

/// The state's hash after `steps` steps of `scene` on one thread and on two: they must
/// agree, and match `golden`.
fn check(scene: &Scene, steps: usize, golden: u64) {
    let mut hashes = Vec::new();
    for threads in [1, 2] {
        let mut sim = scene.simulation(Some(threads)).expect("pool");
        for _ in 0..steps {
            sim.step().expect("finite");
        }
        assert!(sim.totals.springs_cut > 0, "the run must cut");
        hashes.push(state_hash(&sim.state));
    }
    println!("state hash after {steps} steps: {:#018x}", hashes[0]);
    assert_eq!(hashes[0], hashes[1], "one and two threads differ");
    assert_eq!(
        hashes[0], golden,
        "the results changed (see the module docs to re-mint)"
    );
}

#[test]
fn the_state_hash_is_pinned_and_the_same_on_one_and_two_threads() {
    check(&paper_soft(), STEPS, GOLDEN);
}

#[test]
fn the_vbd_state_hash_is_pinned_and_the_same_on_one_and_two_threads() {
    let mut scene = paper_soft();
    let solver = &mut scene.params.solver;
    solver.integrator = sectio_core::params::Integrator::Vbd;
    solver.dt = sectio_core::params::VBD_AUTO_DT;
    solver.iterations = sectio_core::params::DEFAULT_VBD_ITERATIONS;
    check(&scene, VBD_STEPS, GOLDEN_VBD);
}
