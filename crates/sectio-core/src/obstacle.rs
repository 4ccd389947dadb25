//! The blade as an obstacle: while a blade is inside a body, no particle the blade has
//! passed crosses the blade's body (the rectangle between the edge and A'B') to the other
//! side.
//!
//! # Method: a projection onto the side each particle was labelled with
//!
//! The cut gives every particle the blade passes a side label (`cut.rs`). After the walls,
//! once per integration (the tool slot of [`crate::step::Slot::Collisions`]), each
//! labelled particle whose motion in the integration crossed the plane to the wrong side
//! at a point inside the blade's body (laterally on the edge, between the edge and the
//! back in travel) is put back on the plane, and its velocity toward the wrong side is
//! taken out; Coulomb friction (μ times
//! that change of normal velocity) slows its motion along the blade, never reversing it.
//! With a compliance α > 0 [m/N] the correction is the XPBD one for a contact of that
//! compliance: the fraction w/(w + α/h²) of the way, for inverse mass w and integration
//! length h; α = 0 (the default) is a rigid blade.
//!
//! # Decision: a projection, not a penalty spring
//!
//! A penalty force stiff enough to hold a stiff material back limits the step like the
//! stiffest spring; a projection holds any material at any step the lattice allows and has
//! no stiffness to tune. The labels say which side is a particle's own, so the test is
//! one dot product per labelled particle, and a particle that drifted across the plane
//! before the blade caught it is not pushed the wrong way. Particles the blade has not
//! passed (beside the edge, or not reached yet) are not held: the edge, not the blade's
//! flat, is where material meets the blade first.

use glam::Vec3;
use rayon::prelude::*;

use crate::blade::Blade;
use crate::cut::SideLabels;
use crate::params::Room;
use crate::state::{State, Vec3s};

/// How a blade touches the material ([`Obstacle`]): scene keys `blades[i].friction` and
/// `blades[i].compliance`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BladeContact {
    /// Whether the blade holds the material back at all. Default true.
    pub enabled: bool,
    /// Coulomb friction coefficient between blade and material, ≥ 0. Default 0.1 (a
    /// smooth steel blade on soft tissue).
    pub friction: f32,
    /// Compliance α of the contact [m/N], ≥ 0. Default 0 (rigid).
    pub compliance: f32,
}

impl Default for BladeContact {
    fn default() -> Self {
        BladeContact {
            enabled: true,
            friction: 0.1,
            compliance: 0.0,
        }
    }
}

/// One blade holding the material back during a step: the blade where it is, the sides
/// of the particles it has passed, and how it touches them.
#[derive(Clone, Copy, Debug)]
pub struct Obstacle<'a> {
    pub blade: Blade,
    pub sides: &'a SideLabels,
    pub contact: BladeContact,
    /// The room: a correction never puts a particle outside it.
    pub room: Room,
}

impl Obstacle<'_> {
    /// The correction of one particle that moved from `x0` to `x` (velocity `v`) in an
    /// integration of length `h`, with side label `side` and inverse mass `inv_mass`;
    /// None if it needs none: it crossed the plane to the wrong side through the blade's
    /// body. A particle already on the wrong side went around the blade (past its edge or
    /// its ends) and is left alone, so no correction is ever larger than one
    /// integration's motion.
    #[inline]
    pub fn correct(
        &self,
        x0: Vec3,
        x: Vec3,
        v: Vec3,
        side: i8,
        inv_mass: f32,
        h: f32,
    ) -> Option<(Vec3, Vec3)> {
        let b = &self.blade;
        let s = f32::from(side);
        let f = b.frame(x);
        if side == 0 || s * f.z >= 0.0 {
            return None;
        }
        let f0 = b.frame(x0);
        if s * f0.z < 0.0 {
            return None;
        }
        // Where the motion crossed the plane, in the blade's frame.
        let t = f0.z / (f0.z - f.z);
        let c = f0 + (f - f0) * t;
        let through =
            c.x >= 0.0 && c.x <= b.length() && c.y <= b.travel() && c.y >= b.travel() - b.width();
        if !through {
            return None;
        }
        let n = b.normal();
        let fraction = inv_mass / (inv_mass + self.contact.compliance / (h * h));
        let x1 = (x - n * (f.z * fraction)).clamp(self.room.min, self.room.max);
        // Take out the velocity toward the wrong side, then friction along the blade.
        let vn = v.dot(n);
        let mut v1 = v;
        if s * vn < 0.0 {
            let dv = vn * fraction;
            v1 -= n * dv;
            let tangential = v1 - n * v1.dot(n);
            let speed = tangential.length();
            let loss = self.contact.friction * dv.abs();
            let keep = if speed > loss {
                1.0 - loss / speed
            } else {
                0.0
            };
            v1 = n * v1.dot(n) + tangential * keep;
        }
        Some((x1, v1))
    }
}

/// Apply every obstacle to the new positions and velocities, in order: each labelled
/// particle (pinned ones keep their place) that crossed through a blade's body to the
/// wrong side is corrected ([`Obstacle::correct`]), and kept inside the room. The
/// corrections are found in parallel and applied in the order the blade passed the
/// particles, so the result does not depend on the number of threads. Returns the
/// particles corrected, in that order.
///
/// No correction moves a particle farther from where the integration started than the
/// integration did (the projection onto the side it started on cannot), so the step's
/// bound of the springs' reach holds after it.
pub fn apply_obstacles(
    obstacles: &[Obstacle<'_>],
    state: &State,
    h: f32,
    pos: &mut Vec3s,
    vel: &mut Vec3s,
) -> Vec<usize> {
    let mut corrected = Vec::new();
    let inv_mass = state.inv_mass();
    for o in obstacles.iter().filter(|o| o.contact.enabled) {
        let sides = o.sides.sides();
        let list = o.sides.passed();
        let fixes: Vec<(usize, Vec3, Vec3)> = list
            .par_iter()
            .filter_map(|&i| {
                let i = i as usize;
                if state.is_held(i) {
                    return None;
                }
                let x0 = state.pos.get(i);
                o.correct(x0, pos.get(i), vel.get(i), sides[i], inv_mass[i], h)
                    .map(|(x, v)| (i, x, v))
            })
            .collect();
        for (i, x, v) in fixes {
            pos.set(i, x);
            vel.set(i, v);
            corrected.push(i);
        }
    }
    corrected
}
