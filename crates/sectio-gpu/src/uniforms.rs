//! The kernels' uniform blocks as `#[repr(C)]` Pod structs with named fields, one per
//! WGSL struct (`StepParams` in step.wgsl, `CutParams` in cut.wgsl), and the WGSL prelude
//! of constants every kernel starts with.
//!
//! # Decision: layout checked against naga, constants generated
//!
//! A field added on one side only, or moved, would shift every member after it without
//! an error from anyone. So the tests parse each WGSL module with naga and compare the
//! struct's members (names, offsets, size) with the Rust struct's (`offset_of!`). The
//! codes and rules the kernels share with `sectio-core` (the integrator and algorithm
//! codes, the number of spring bits, the reach's constants, the flag bits) are not
//! written in WGSL at all: [`prelude`] writes them as WGSL `const`s from the Rust values
//! in front of each module, so there is one definition.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use sectio_core::contact::{ContactConstants, MAX_PARTNERS};
use sectio_core::cut::{BladeMove, CutAlgorithm, REACH_GROWTH, REACH_MOVE_FACTOR};
use sectio_core::lattice::{
    BITS, Lattice, MAX_BODIES, OFFSETS, SpringKind, kind_bits, kind_of_bit, rest_factor,
};
use sectio_core::obstacle::Obstacle;
use sectio_core::params::{Integrator, Params};
use sectio_core::step::{instability_bounds, resting_speed, travel_bound, vbd_travel_bound};

/// Invocations per workgroup of every kernel.
pub const WORKGROUP: u32 = 256;
/// The most workgroups one dispatch dimension may have (WebGPU's guaranteed limit).
pub const MAX_GROUPS: u32 = 65_535;
/// Flag word bit of a pinned particle (bits 8..31 hold the force slot).
pub const FLAG_PINNED: u32 = 1;
/// Bits of the step's sticky "unstable" word (`stats[2]`).
pub const UNSTABLE_NON_FINITE: u32 = 1;
pub const UNSTABLE_TOO_FAST: u32 = 2;
pub const UNSTABLE_OVERSTRETCHED: u32 = 4;
pub const UNSTABLE_RUNAWAY: u32 = 8;

/// `StepParams` of step.wgsl: one integration.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct StepParams {
    pub nx: u32,
    pub ny: u32,
    pub nz: u32,
    pub n: u32,
    /// Invocations a dispatch launches (the grid stride).
    pub stride: u32,
    /// [`Integrator::code`].
    pub integrator: u32,
    /// 1 when the walls have friction.
    pub friction_on: u32,
    /// How many bodies the lattice holds (`Lattice::bodies`).
    pub bodies: u32,
    pub gravity: [f32; 3],
    /// One integration \[s\].
    pub h: f32,
    pub wind: [f32; 3],
    /// Air drag per particle [N·s/m].
    pub drag: f32,
    pub room_min: [f32; 3],
    pub restitution: f32,
    pub room_max: [f32; 3],
    pub friction: f32,
    /// Wall hits slower than this have no restitution (`sectio_core::step::resting_speed`).
    pub resting_speed: f32,
    /// The fastest rate a spring's ends may close in or separate [m/s] and the longest
    /// alive spring \[m\] before the step counts as unstable
    /// (`sectio_core::step::instability_bounds`).
    pub max_rate: f32,
    pub max_length: f32,
    /// The squared farthest a particle may travel in one integration \[m²\].
    pub max_travel2: f32,
    /// The largest rate drag damps a velocity at [1/s] (`Lattice::max_drag_rate`).
    pub max_drag_rate: f32,
    pub _pad: [u32; 3],
    /// Per bit: offset dx, dy, dz and the index offset.
    pub bit_offset: [[i32; 4]; BITS],
    /// The x-slab each body ends at (its `slabs.end`), four per vector.
    pub body_end: [[u32; 4]; MAX_BODIES / 4],
    /// Per body, per bit (index body·BITS + bit): stiffness, damping, rest length, unused.
    pub bit_spring: [[f32; 4]; BITS * MAX_BODIES],
}

/// `CutParams` of cut.wgsl: one blade move.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct CutParams {
    pub nx: u32,
    pub ny: u32,
    pub nz: u32,
    pub n: u32,
    /// Invocations a dispatch launches (the grid stride).
    pub stride: u32,
    /// [`CutAlgorithm::code`].
    pub algorithm: u32,
    /// How many broken springs the list holds.
    pub capacity: u32,
    pub _pad0: u32,
    pub anchor: [f32; 3],
    /// Edge length.
    pub length: f32,
    /// Unit vector along the edge.
    pub u: [f32; 3],
    pub width: f32,
    /// Unit blade direction d.
    pub d: [f32; 3],
    /// Travel at the move's start.
    pub travel_from: f32,
    pub normal: [f32; 3],
    /// Travel at the move's end.
    pub travel_to: f32,
    /// Query box before growing by the reach.
    pub box_lo: [f32; 3],
    /// Start of the swept test's travel range.
    pub swept_start: f32,
    pub box_hi: [f32; 3],
    /// Rounding margin added to the reach ([`BladeMove::rounding_margin`]).
    pub margin: f32,
    /// 1: test the query box first (bounding volume, swept); 0: brute force.
    pub use_box: u32,
    pub _pad1: u32,
    pub _pad2: u32,
    pub _pad3: u32,
    pub bit_offset: [[i32; 4]; BITS],
}

/// `ObstacleParams` of obstacle.wgsl: one blade holding the material back.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ObstacleParams {
    pub anchor: [f32; 3],
    pub length: f32,
    pub u: [f32; 3],
    pub width: f32,
    pub d: [f32; 3],
    /// The blade's travel now: its edge.
    pub travel: f32,
    pub normal: [f32; 3],
    pub friction: f32,
    pub n: u32,
    pub stride: u32,
    pub compliance: f32,
    /// One integration \[s\].
    pub h: f32,
    /// Particles the blade passed (the kernel's list).
    pub count: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
    /// The room: no correction puts a particle outside it.
    pub room_min: [f32; 3],
    pub _pad3: u32,
    pub room_max: [f32; 3],
    pub _pad4: u32,
}

/// `ContactParams` of contact.wgsl: one contact solve.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ContactParams {
    /// Candidates.
    pub count: u32,
    /// Buckets (a power of two) and that minus one.
    pub table: u32,
    pub mask: u32,
    /// Blocks of 256 buckets (the prefix sum's workgroups).
    pub blocks: u32,
    /// Invocations a dispatch launches (the grid stride).
    pub stride: u32,
    pub ny: u32,
    pub nz: u32,
    /// Particles.
    pub n: u32,
    pub distance: f32,
    pub inv_cell: f32,
    pub alpha_tilde: f32,
    pub gamma: f32,
    pub friction: f32,
    pub h: f32,
    /// The partner lists' reach (`ContactConstants::reach`).
    pub reach: f32,
    pub _pad1: u32,
    pub room_min: [f32; 3],
    pub _pad2: u32,
    pub room_max: [f32; 3],
    pub _pad3: u32,
    /// Each body's spacing, four per vector.
    pub spacing: [[f32; 4]; MAX_BODIES / 4],
}

impl ContactParams {
    /// The solve of `count` candidates in a table of `table` buckets.
    pub fn new(
        lattice: &Lattice,
        params: &Params,
        count: usize,
        table: usize,
        stride: u32,
    ) -> Self {
        let k = ContactConstants::new(&params.contacts, lattice, params.solver.h());
        let room = params.world.room;
        ContactParams {
            count: count as u32,
            table: table as u32,
            mask: table as u32 - 1,
            blocks: (table as u32).div_ceil(WORKGROUP),
            stride,
            ny: lattice.dims[1] as u32,
            nz: lattice.dims[2] as u32,
            n: lattice.len() as u32,
            distance: k.distance,
            inv_cell: k.inv_cell,
            alpha_tilde: k.alpha_tilde,
            gamma: k.gamma,
            friction: k.friction,
            h: k.h,
            reach: k.reach,
            _pad1: 0,
            room_min: xyz(room.min),
            _pad2: 0,
            room_max: xyz(room.max),
            _pad3: 0,
            spacing: std::array::from_fn(|q| {
                std::array::from_fn(|r| lattice.bodies().get(4 * q + r).map_or(0.0, |b| b.spacing))
            }),
        }
    }
}

impl ObstacleParams {
    pub fn new(o: &Obstacle<'_>, n: usize, stride: u32, h: f32) -> Self {
        let b = &o.blade;
        ObstacleParams {
            anchor: xyz(b.anchor()),
            length: b.length(),
            u: xyz(b.edge_dir()),
            width: b.width(),
            d: xyz(b.direction()),
            travel: b.travel(),
            normal: xyz(b.normal()),
            friction: o.contact.friction,
            n: n as u32,
            stride,
            compliance: o.contact.compliance,
            h,
            count: o.sides.labelled() as u32,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
            room_min: xyz(o.room.min),
            _pad3: 0,
            room_max: xyz(o.room.max),
            _pad4: 0,
        }
    }
}

fn bit_offsets(lattice: &Lattice) -> [[i32; 4]; BITS] {
    std::array::from_fn(|b| {
        let o = OFFSETS[b];
        [o[0], o[1], o[2], lattice.index_offset(b) as i32]
    })
}

fn dims(lattice: &Lattice) -> [u32; 4] {
    let [nx, ny, nz] = lattice.dims.map(|d| d as u32);
    [nx, ny, nz, lattice.len() as u32]
}

fn xyz(v: Vec3) -> [f32; 3] {
    v.to_array()
}

impl StepParams {
    /// One integration of `params` on `lattice`; `stride` is the number of invocations a
    /// dispatch launches.
    pub fn new(lattice: &Lattice, params: &Params, stride: u32) -> Self {
        let [nx, ny, nz, n] = dims(lattice);
        let world = &params.world;
        let (max_move, max_length) = instability_bounds(lattice.largest_spacing());
        StepParams {
            nx,
            ny,
            nz,
            n,
            stride,
            integrator: params.solver.integrator.code(),
            friction_on: u32::from(world.friction > 0.0),
            bodies: lattice.bodies().len() as u32,
            gravity: xyz(world.gravity),
            h: params.solver.h(),
            wind: xyz(world.wind),
            drag: world.drag,
            max_drag_rate: lattice.max_drag_rate(params),
            _pad: [0; 3],
            room_min: xyz(world.room.min),
            restitution: world.restitution,
            room_max: xyz(world.room.max),
            friction: world.friction,
            resting_speed: resting_speed(world.gravity, params.solver.h()),
            max_rate: max_move / params.solver.h(),
            max_length,
            max_travel2: if params.solver.integrator.is_explicit() {
                travel_bound(lattice.largest_spacing())
            } else {
                vbd_travel_bound(lattice.largest_spacing(), params.solver.h())
            }
            .powi(2),
            bit_offset: bit_offsets(lattice),
            body_end: std::array::from_fn(|q| {
                std::array::from_fn(|r| {
                    let bodies = lattice.bodies();
                    bodies
                        .get(4 * q + r)
                        .map_or(u32::MAX, |b| b.slabs.end as u32)
                })
            }),
            bit_spring: std::array::from_fn(|e| {
                let (k, b) = (e / BITS, e % BITS);
                let Some(body) = lattice.bodies().get(k) else {
                    return [0.0; 4];
                };
                let material = lattice.body_params(k, params).material;
                let s = material.of_kind(kind_of_bit(b));
                [s.stiffness, s.damping, rest_factor(b) * body.spacing, 0.0]
            }),
        }
    }
}

impl CutParams {
    /// One blade move; `capacity` is how many broken springs the list holds.
    pub fn new(
        lattice: &Lattice,
        mv: &BladeMove<'_>,
        algorithm: CutAlgorithm,
        stride: u32,
        capacity: u32,
    ) -> Self {
        let [nx, ny, nz, n] = dims(lattice);
        let blade = mv.blade;
        // The same box and rounding margin as the CPU's bounded cut (cut.rs).
        let (lo, hi) = mv.query_box(0.0);
        CutParams {
            nx,
            ny,
            nz,
            n,
            stride,
            algorithm: algorithm.code(),
            capacity,
            _pad0: 0,
            anchor: xyz(blade.anchor()),
            length: blade.length(),
            u: xyz(blade.edge_dir()),
            width: blade.width(),
            d: xyz(blade.direction()),
            travel_from: mv.from,
            normal: xyz(blade.normal()),
            travel_to: mv.to,
            box_lo: xyz(lo),
            swept_start: mv.swept_start(),
            box_hi: xyz(hi),
            margin: mv.rounding_margin(),
            use_box: u32::from(algorithm != CutAlgorithm::Brute),
            _pad1: 0,
            _pad2: 0,
            _pad3: 0,
            bit_offset: bit_offsets(lattice),
        }
    }
}

/// A float as a WGSL literal that converts back to exactly this f32 (Rust prints the
/// shortest decimal that round-trips).
fn wgsl_f32(v: f32) -> String {
    format!("{v:e}")
}

/// The WGSL constants every kernel module starts with, from their Rust definitions.
pub fn prelude() -> String {
    let u = |name: &str, v: u32| format!("const {name}: u32 = {v}u;\n");
    let f = |name: &str, v: f32| format!("const {name}: f32 = {};\n", wgsl_f32(v));
    let mut s = String::from("// Generated by uniforms.rs from sectio-core's definitions.\n");
    s += &u("BITS", BITS as u32);
    s += &u("MAX_BODIES", MAX_BODIES as u32);
    s += &u("MAX_PARTNERS", MAX_PARTNERS as u32);
    s += &u("WORKGROUP", WORKGROUP);
    s += &u("MAX_GROUPS", MAX_GROUPS);
    s += &u("FLAG_PINNED", FLAG_PINNED);
    s += &u("STRUCTURAL_BITS", kind_bits(SpringKind::Structural));
    s += &u("UNSTABLE_NON_FINITE", UNSTABLE_NON_FINITE);
    s += &u("UNSTABLE_TOO_FAST", UNSTABLE_TOO_FAST);
    s += &u("UNSTABLE_OVERSTRETCHED", UNSTABLE_OVERSTRETCHED);
    s += &u("UNSTABLE_RUNAWAY", UNSTABLE_RUNAWAY);
    for i in Integrator::ALL {
        let name = i.name().to_uppercase().replace('-', "_");
        s += &u(&format!("INTEGRATOR_{name}"), i.code());
    }
    for a in CutAlgorithm::ALL {
        let name = a.name().to_uppercase().replace('-', "_");
        s += &u(&format!("CUT_{name}"), a.code());
    }
    s += &f("REACH_GROWTH", REACH_GROWTH);
    s += &f("REACH_MOVE_FACTOR", REACH_MOVE_FACTOR);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (member name, byte offset) of a Rust struct, in declaration order.
    macro_rules! rust_layout {
        ($t:ty; $($field:ident),* $(,)?) => {
            vec![$((stringify!($field).to_string(), std::mem::offset_of!($t, $field))),*]
        };
    }

    /// Members (name, offset) and size of the WGSL struct `name` as naga reflects it.
    fn wgsl_layout(module: &naga::Module, name: &str) -> (Vec<(String, usize)>, usize) {
        let ty = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no struct {name}"))
            .1;
        match &ty.inner {
            naga::TypeInner::Struct { members, span } => (
                members
                    .iter()
                    .map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize))
                    .collect(),
                *span as usize,
            ),
            other => panic!("{name} is not a struct: {other:?}"),
        }
    }

    fn module(file: &str) -> naga::Module {
        let src = crate::shader_source(file);
        naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("{}", e.emit_to_string(&src)))
    }

    #[test]
    fn step_params_match_the_wgsl_struct_member_for_member() {
        let rust = rust_layout!(StepParams; nx, ny, nz, n, stride, integrator, friction_on,
            bodies, gravity, h, wind, drag, room_min, restitution, room_max, friction,
            resting_speed, max_rate, max_length, max_travel2, max_drag_rate, bit_offset, body_end,
            bit_spring);
        let (wgsl, size) = wgsl_layout(&module("step.wgsl"), "StepParams");
        assert_eq!(wgsl, rust);
        assert_eq!(size, std::mem::size_of::<StepParams>());
    }

    #[test]
    fn contact_params_match_the_wgsl_struct_member_for_member() {
        let rust = rust_layout!(ContactParams; count, table, mask, blocks, stride, ny, nz, n,
            distance, inv_cell, alpha_tilde, gamma, friction, h, reach, _pad1, room_min, _pad2,
            room_max, _pad3, spacing);
        let (wgsl, size) = wgsl_layout(&module("contact.wgsl"), "ContactParams");
        assert_eq!(wgsl, rust);
        assert_eq!(size, std::mem::size_of::<ContactParams>());
    }

    #[test]
    fn obstacle_params_match_the_wgsl_struct_member_for_member() {
        let rust = rust_layout!(ObstacleParams; anchor, length, u, width, d, travel, normal,
            friction, n, stride, compliance, h, count, _pad0, _pad1, _pad2, room_min, _pad3,
            room_max, _pad4);
        let (wgsl, size) = wgsl_layout(&module("obstacle.wgsl"), "ObstacleParams");
        assert_eq!(wgsl, rust);
        assert_eq!(size, std::mem::size_of::<ObstacleParams>());
    }

    #[test]
    fn cut_params_match_the_wgsl_struct_member_for_member() {
        let rust = rust_layout!(CutParams; nx, ny, nz, n, stride, algorithm, capacity, _pad0,
            anchor, length, u, width, d, travel_from, normal, travel_to, box_lo, swept_start,
            box_hi, margin, use_box, _pad1, _pad2, _pad3, bit_offset);
        let (wgsl, size) = wgsl_layout(&module("cut.wgsl"), "CutParams");
        assert_eq!(wgsl, rust);
        assert_eq!(size, std::mem::size_of::<CutParams>());
    }

    /// The prelude's constants, as naga evaluates them, equal the Rust values.
    #[test]
    fn the_wgsl_constants_are_the_cores_values() {
        let m = module("cut.wgsl");
        let value = |name: &str| -> naga::Literal {
            let (_, c) = m
                .constants
                .iter()
                .find(|(_, c)| c.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no constant {name}"));
            match m.global_expressions[c.init] {
                naga::Expression::Literal(l) => l,
                ref e => panic!("{name} is not a literal: {e:?}"),
            }
        };
        assert_eq!(value("BITS"), naga::Literal::U32(BITS as u32));
        assert_eq!(
            value("STRUCTURAL_BITS"),
            naga::Literal::U32(kind_bits(SpringKind::Structural))
        );
        assert_eq!(
            value("INTEGRATOR_PAPER"),
            naga::Literal::U32(Integrator::Paper.code())
        );
        assert_eq!(
            value("INTEGRATOR_SYMPLECTIC_EULER"),
            naga::Literal::U32(Integrator::SymplecticEuler.code())
        );
        for a in CutAlgorithm::ALL {
            let name = format!("CUT_{}", a.name().to_uppercase().replace('-', "_"));
            assert_eq!(value(&name), naga::Literal::U32(a.code()), "{name}");
        }
        assert_eq!(value("REACH_GROWTH"), naga::Literal::F32(REACH_GROWTH));
        assert_eq!(
            value("REACH_MOVE_FACTOR"),
            naga::Literal::F32(REACH_MOVE_FACTOR)
        );
    }
}
