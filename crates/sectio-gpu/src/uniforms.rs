//! The uniform blocks of the kernels, as 32-bit words in the order of the WGSL structs
//! (`StepParams` in step.wgsl, `CutParams` in cut.wgsl). Every member is a vec4 or an
//! array of vec4, so there is no padding to get wrong.

use glam::Vec3;
use sectio_core::cut::{BladeStep, CutAlgorithm};
use sectio_core::lattice::{Lattice, OFFSETS, kind_of_bit};
use sectio_core::params::{Integrator, Params};

/// Words of `StepParams`: 7 vec4, then 2 × 24 vec4.
pub const STEP_WORDS: usize = 4 * (7 + 48);
/// Words of `CutParams`: 9 vec4, then 24 vec4.
pub const CUT_WORDS: usize = 4 * (9 + 24);

fn f(v: f32) -> u32 {
    v.to_bits()
}

fn vec4f(words: &mut Vec<u32>, v: Vec3, w: f32) {
    words.extend([f(v.x), f(v.y), f(v.z), f(w)]);
}

fn dims(words: &mut Vec<u32>, lattice: &Lattice) {
    let [nx, ny, nz] = lattice.dims.map(|d| d as u32);
    words.extend([nx, ny, nz, lattice.len() as u32]);
}

fn bit_offsets(words: &mut Vec<u32>, lattice: &Lattice) {
    for (b, o) in OFFSETS.iter().enumerate() {
        let off = lattice.index_offset(b) as i32;
        words.extend([o[0], o[1], o[2], off].map(|v| v as u32));
    }
}

/// `StepParams` for one integration of `params` on `lattice`; `stride` is the number of
/// invocations a dispatch launches.
pub fn step_words(lattice: &Lattice, params: &Params, stride: u32) -> Vec<u32> {
    let mut w = Vec::with_capacity(STEP_WORDS);
    dims(&mut w, lattice);
    let integrator = match params.solver.integrator {
        Integrator::SymplecticEuler => 0,
        Integrator::Paper => 1,
    };
    let world = &params.world;
    w.extend([stride, integrator, u32::from(world.friction > 0.0), 0]);
    let inv_mass = 1.0 / params.particle_mass;
    vec4f(&mut w, world.gravity, params.solver.h());
    vec4f(&mut w, world.wind, world.drag * inv_mass);
    vec4f(&mut w, world.room.min, world.restitution);
    vec4f(&mut w, world.room.max, world.friction);
    w.extend([f(inv_mass), 0, 0, 0]);
    bit_offsets(&mut w, lattice);
    for b in 0..24 {
        let s = params.material.of_kind(kind_of_bit(b));
        w.extend([f(s.stiffness), f(s.damping), f(lattice.rest_length(b)), 0]);
    }
    debug_assert_eq!(w.len(), STEP_WORDS);
    w
}

/// `CutParams` for one blade step. `capacity` is how many broken springs the list holds.
pub fn cut_words(
    lattice: &Lattice,
    step: &BladeStep<'_>,
    algorithm: CutAlgorithm,
    stride: u32,
    capacity: u32,
) -> Vec<u32> {
    let mut w = Vec::with_capacity(CUT_WORDS);
    dims(&mut w, lattice);
    let (alg, brute) = match algorithm {
        CutAlgorithm::Brute => (0, 1),
        CutAlgorithm::BoundingVolume => (1, 0),
        CutAlgorithm::Swept => (2, 0),
    };
    w.extend([stride, alg, capacity, brute]);
    let blade = step.blade;
    vec4f(&mut w, blade.anchor(), blade.length());
    vec4f(&mut w, blade.edge_dir(), blade.width());
    vec4f(&mut w, blade.direction(), step.from);
    vec4f(&mut w, blade.normal(), step.to);
    // The same box and rounding margin as the CPU's bounded cut (cut.rs).
    let (lo, hi) = step.query_box(algorithm, 0.0);
    let scale = blade.anchor().abs().max_element() + blade.length() + step.to.abs() + 1.0;
    vec4f(&mut w, lo, step.swept_start());
    vec4f(&mut w, hi, 1e-6 * scale);
    w.extend([f(step.to - blade.width()), 0, 0, 0]);
    bit_offsets(&mut w, lattice);
    debug_assert_eq!(w.len(), CUT_WORDS);
    w
}

/// Little-endian bytes of words, for `write_buffer`.
pub fn bytes(words: &[u32]) -> Vec<u8> {
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}
