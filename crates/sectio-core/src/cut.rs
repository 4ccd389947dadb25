//! Cutting (SPEC §4): which springs a blade move breaks, three ways.
//!
//! - [`CutAlgorithm::Brute`], the paper's test over every particle: particle i is
//!   *analysed* when its projection on the blade plane falls inside the blade rectangle
//!   A B B' A' (at the move's end); a spring is broken when one of its ends is analysed and
//!   its two ends lie in different half-spaces of the plane.
//! - [`CutAlgorithm::BoundingVolume`], the paper's optimisation, breaking exactly the same
//!   springs: only particles inside an axis-aligned box around the blade are looked at,
//!   then only those close enough to the plane. The paper's thresholds (p√2 for shear,
//!   p/2 for the others) miss bend springs (length 2p) and stretched springs; ours is the
//!   *reach*, a bound of every alive spring's current length that the simulation step maintains
//!   (an analysed end of a broken spring is never farther from the plane than the spring
//!   is long). Rows whose bounds miss the box are skipped without touching their particles.
//! - [`CutAlgorithm::Swept`] (the default), exact: a spring is broken iff it crosses the
//!   plane at a point inside the area the edge swept during the move, or inside the blade
//!   itself (the rectangle between the edge and the back A'B') at the move's end. It does
//!   not depend on Δs: on a resting lattice, with the blade starting outside the object,
//!   one move or many give the same cut, every spring crossing the stroke's rectangle.
//!
//! # Decision: the blade's body cuts too
//!
//! The first version tested only the strip the edge swept in the move, which is exact for
//! a body at rest. A soft body moves while it is cut: a crossing point that moves against
//! the blade across the boundary between two moves' strips escapes both, and the halves
//! stay joined by one spring (seen on `paper-soft`, where crossing points of shear
//! springs sit at half-rows that fall on move boundaries). A spring cannot pass through
//! steel either, so a crossing point behind the edge, within the width w, is cut as well.
//!
//! Every predicate is a function of the two end positions evaluated in a fixed order (the
//! lower particle index first), so both ends of a spring reach the same verdict, and a
//! broken spring's two bits are always cleared together. A retracting move (travel going
//! down) never cuts.

use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::blade::Blade;
use crate::lattice::{BITS, Lattice, break_spring};
use crate::state::State;

/// Which test decides the broken springs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CutAlgorithm {
    Brute,
    BoundingVolume,
    #[default]
    Swept,
}

impl CutAlgorithm {
    pub const NAMES: [&'static str; 3] = ["brute", "bounding-volume", "swept"];
    pub const ALL: [CutAlgorithm; 3] = [
        CutAlgorithm::Brute,
        CutAlgorithm::BoundingVolume,
        CutAlgorithm::Swept,
    ];

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "brute" => Some(Self::Brute),
            "bounding-volume" => Some(Self::BoundingVolume),
            "swept" => Some(Self::Swept),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The number the GPU kernels know this algorithm by (`CUT_*` in the WGSL prelude).
    pub const fn code(self) -> u32 {
        self as u32
    }
}

/// What one blade move did.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct CutReport {
    /// Springs broken by this move.
    pub springs_cut: u64,
    /// Particles whose springs were tested.
    pub particles_analysed: u64,
    /// The broken springs, each once as (lower particle, higher particle), in order.
    #[serde(skip)]
    pub broken: Vec<(u32, u32)>,
}

/// One blade move: the blade and the travel interval it covered.
#[derive(Clone, Copy, Debug)]
pub struct BladeMove<'a> {
    pub blade: &'a Blade,
    pub from: f32,
    pub to: f32,
}

impl BladeMove<'_> {
    /// Paper: is a point (in blade frame coordinates) inside the blade rectangle at the
    /// move's end?
    #[inline]
    fn analysed(&self, f: Vec3) -> bool {
        f.x >= 0.0
            && f.x <= self.blade.length()
            && f.y <= self.to
            && f.y >= self.to - self.blade.width()
    }

    /// Paper's predicate for a spring whose ends have frame coordinates `fi`, `fj`.
    #[inline]
    fn paper_cuts(&self, fi: Vec3, fj: Vec3) -> bool {
        opposite(fi.z, fj.z) && (self.analysed(fi) || self.analysed(fj))
    }

    /// Exact predicate; `lo` is the end with the lower particle index.
    #[inline]
    fn swept_cuts(&self, lo: Vec3, hi: Vec3) -> bool {
        if !opposite(lo.z, hi.z) {
            return false;
        }
        let t = lo.z / (lo.z - hi.z);
        let x = lo + (hi - lo) * t;
        x.x >= 0.0 && x.x <= self.blade.length() && x.y >= self.swept_start() && x.y < self.to
    }

    /// Start of the travel range the exact test covers: the strip swept in this move and
    /// the blade's own width behind the edge.
    #[inline]
    pub fn swept_start(&self) -> f32 {
        self.from.min(self.to - self.blade.width())
    }

    fn cuts(&self, algorithm: CutAlgorithm, i: usize, fi: Vec3, j: usize, fj: Vec3) -> bool {
        match algorithm {
            CutAlgorithm::Swept if i < j => self.swept_cuts(fi, fj),
            CutAlgorithm::Swept => self.swept_cuts(fj, fi),
            _ => self.paper_cuts(fi, fj),
        }
    }

    /// Absolute rounding margin of this move's frame coordinates: they are differences of
    /// numbers up to `scale` metres.
    pub fn rounding_margin(&self) -> f32 {
        let scale =
            self.blade.anchor().abs().max_element() + self.blade.length() + self.to.abs() + 1.0;
        ROUNDING_MARGIN * scale
    }

    /// Region the tested particles can lie in: the blade rectangle at the move's end
    /// (paper) or the swept area (swept), as a box grown by `reach`.
    pub fn query_box(&self, algorithm: CutAlgorithm, reach: f32) -> (Vec3, Vec3) {
        let (from, to) = match algorithm {
            CutAlgorithm::Swept => (self.swept_start(), self.to),
            _ => (self.to - self.blade.width(), self.to),
        };
        let corners = self.blade.swept_corners(from, to);
        let mut lo = corners[0];
        let mut hi = corners[0];
        for c in corners {
            lo = lo.min(c);
            hi = hi.max(c);
        }
        let grow = Vec3::splat(reach);
        (lo - grow, hi + grow)
    }
}

/// Whether a blade move over the travel interval `from` → `to` cuts: only a forward move
/// does (a retraction, no move or a NaN never cuts). Both engines ask this.
#[inline]
pub fn moves_cut(from: f32, to: f32) -> bool {
    to.partial_cmp(&from) == Some(std::cmp::Ordering::Greater)
}

/// The reach grows by this fraction, so rounding never excludes a particle the exact test
/// would take (the tests compare with brute force bit for bit). The GPU kernels get it as
/// a WGSL constant.
pub const REACH_GROWTH: f32 = 1e-4;
/// Each end of a spring measured before the last move moved at most the largest move, so
/// the spring can have grown by twice that.
pub const REACH_MOVE_FACTOR: f32 = 2.0;
/// Rounding margin per metre of the blade's coordinates.
pub const ROUNDING_MARGIN: f32 = 1e-6;

/// A bound of every alive spring's length after a simulation step whose springs were at most
/// `longest` long before its last integration, which moved no particle farther than
/// `largest_move`.
#[inline]
pub fn reach_bound(longest: f32, largest_move: f32) -> f32 {
    longest + REACH_MOVE_FACTOR * largest_move
}

/// The reach the bounded tests use: `reach` grown against rounding, plus the move's margin
/// ([`BladeMove::rounding_margin`]).
#[inline]
pub fn padded_reach(reach: f32, margin: f32) -> f32 {
    reach * (1.0 + REACH_GROWTH) + margin
}

/// Both ends on different sides (a point on the plane counts as the positive side).
#[inline]
fn opposite(si: f32, sj: f32) -> bool {
    (si >= 0.0) != (sj >= 0.0)
}

/// Break the springs that one blade move cuts. A move with `to <= from` (a retraction or no
/// move) cuts nothing.
pub fn cut(
    lattice: &Lattice,
    state: &mut State,
    mv: BladeMove<'_>,
    algorithm: CutAlgorithm,
) -> CutReport {
    if !moves_cut(mv.from, mv.to) {
        return CutReport::default();
    }
    match algorithm {
        CutAlgorithm::Brute => cut_brute(lattice, state, mv),
        _ => cut_bounded(lattice, state, mv, algorithm),
    }
}

/// Move `blade` by `distance` along −d (one blade move: > 0 cuts, < 0 retracts) and break
/// the springs that move cuts.
pub fn advance_and_cut(
    lattice: &Lattice,
    state: &mut State,
    blade: &mut Blade,
    distance: f32,
    algorithm: CutAlgorithm,
) -> CutReport {
    let (from, to) = blade.advance(distance);
    cut(lattice, state, BladeMove { blade, from, to }, algorithm)
}

/// Every particle tests its own alive springs and clears its own bits; the predicate is
/// symmetric, so the other end clears the twin bit.
fn cut_brute(lattice: &Lattice, state: &mut State, mv: BladeMove<'_>) -> CutReport {
    let nz = lattice.row_len();
    let offsets: [isize; BITS] = std::array::from_fn(|b| lattice.index_offset(b));
    let pos = &state.pos;
    // Per row: bits cleared, and the broken springs seen from their lower end.
    let rows: Vec<(u64, Vec<(u32, u32)>)> = state
        .alive
        .par_chunks_mut(nz)
        .enumerate()
        .map(|(row, masks)| {
            let (mut cleared, mut broken) = (0u64, Vec::new());
            for (k, mask) in masks.iter_mut().enumerate() {
                let i = row * nz + k;
                let fi = mv.blade.frame(pos.get(i));
                let mut m = *mask;
                let mut bits = m;
                while bits != 0 {
                    let b = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let j = (i as isize + offsets[b]) as usize;
                    if mv.paper_cuts(fi, mv.blade.frame(pos.get(j))) {
                        m &= !(1 << b);
                        cleared += 1;
                        if i < j {
                            broken.push((i as u32, j as u32));
                        }
                    }
                }
                *mask = m;
            }
            (cleared, broken)
        })
        .collect();
    let mut report = CutReport {
        particles_analysed: state.len() as u64,
        ..CutReport::default()
    };
    for (cleared, broken) in rows {
        report.springs_cut += cleared;
        report.broken.extend(broken);
    }
    report.springs_cut /= 2;
    report
}

/// A spring found broken: particle, neighbour, bit.
type BrokenSpring = (u32, u32, u8);

/// Bounding volume (paper predicate) and swept (exact predicate): candidates from the box,
/// then the distance to the plane, then the predicate; broken springs are collected in
/// parallel and applied to both ends.
fn cut_bounded(
    lattice: &Lattice,
    state: &mut State,
    mv: BladeMove<'_>,
    algorithm: CutAlgorithm,
) -> CutReport {
    let nz = lattice.row_len();
    let offsets: [isize; BITS] = std::array::from_fn(|b| lattice.index_offset(b));
    let reach = padded_reach(state.reach, mv.rounding_margin());
    let (lo, hi) = mv.query_box(algorithm, reach);
    let (pos, alive, bounds) = (&state.pos, &state.alive, &state.row_bounds);
    // Per row that meets the box: particles analysed, and broken springs (i, j, bit).
    let rows: Vec<(u64, Vec<BrokenSpring>)> = (0..lattice.rows())
        .into_par_iter()
        .filter(|&r| bounds[r].max.cmpge(lo).all() && bounds[r].min.cmple(hi).all())
        .map(|r| {
            let (mut analysed, mut broken) = (0u64, Vec::new());
            for i in r * nz..(r + 1) * nz {
                let p = pos.get(i);
                if !(p.cmpge(lo).all() && p.cmple(hi).all()) {
                    continue;
                }
                let fi = mv.blade.frame(p);
                if fi.z.abs() > reach {
                    continue;
                }
                analysed += 1;
                let mut bits = alive[i];
                while bits != 0 {
                    let b = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let j = (i as isize + offsets[b]) as usize;
                    if mv.cuts(algorithm, i, fi, j, mv.blade.frame(pos.get(j))) {
                        broken.push((i as u32, j as u32, b as u8));
                    }
                }
            }
            (analysed, broken)
        })
        .collect();
    let mut report = CutReport::default();
    for (analysed, broken) in rows {
        report.particles_analysed += analysed;
        for (i, j, b) in broken {
            let (i, j, b) = (i as usize, j as usize, u32::from(b));
            if break_spring(&mut state.alive, i, j, b) {
                report.springs_cut += 1;
                report.broken.push((i.min(j) as u32, i.max(j) as u32));
            }
        }
    }
    report
}
