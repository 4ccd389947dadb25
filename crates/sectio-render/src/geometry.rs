//! What the renderer draws besides particles, derived from the alive masks: the object's
//! surface and the spring lines. Both are index lists into the particle positions, so
//! they change only when springs break, and the positions can come straight from the
//! simulation's buffers.
//!
//! # The surface
//!
//! A lattice *cell* is the cube of 8 neighbouring particles; it is solid while all 12 of
//! its structural edges are alive. A cell face is drawn when exactly one of the two cells
//! it separates is solid (outside the lattice counts as not solid). The outer faces of an
//! uncut box are its six sides; a cut breaks the structural edges of the cells the blade
//! passes through, and the faces of the solid cells beside them appear: the cut shows.

use sectio_core::Lattice;
use sectio_core::pieces::NO_PIECE;

/// Structural bits toward +x, +y, +z (see `lattice::OFFSETS`).
const PLUS: [u32; 3] = [0, 2, 4];

fn alive(masks: &[u32], i: usize, bit: u32) -> bool {
    masks[i] & (1 << bit) != 0
}

/// Whether each cell is solid, indexed like particles of a lattice one smaller per axis.
fn solid_cells(lattice: &Lattice, masks: &[u32]) -> Vec<bool> {
    let [nx, ny, nz] = lattice.dims;
    let (cx, cy, cz) = (
        nx.saturating_sub(1),
        ny.saturating_sub(1),
        nz.saturating_sub(1),
    );
    let idx = |x: usize, y: usize, z: usize| (x * ny + y) * nz + z;
    let mut solid = vec![false; cx * cy * cz];
    for x in 0..cx {
        for y in 0..cy {
            for z in 0..cz {
                let edges = [
                    (idx(x, y, z), 0),
                    (idx(x, y + 1, z), 0),
                    (idx(x, y, z + 1), 0),
                    (idx(x, y + 1, z + 1), 0),
                    (idx(x, y, z), 1),
                    (idx(x + 1, y, z), 1),
                    (idx(x, y, z + 1), 1),
                    (idx(x + 1, y, z + 1), 1),
                    (idx(x, y, z), 2),
                    (idx(x + 1, y, z), 2),
                    (idx(x, y + 1, z), 2),
                    (idx(x + 1, y + 1, z), 2),
                ];
                solid[(x * cy + y) * cz + z] = edges.iter().all(|&(i, a)| alive(masks, i, PLUS[a]));
            }
        }
    }
    solid
}

/// Triangles (three particle indices each) of the surface described in the module docs.
pub fn surface_triangles(lattice: &Lattice, masks: &[u32]) -> Vec<u32> {
    let [nx, ny, nz] = lattice.dims;
    if nx < 2 || ny < 2 || nz < 2 {
        return Vec::new();
    }
    let solid = solid_cells(lattice, masks);
    let (cx, cy, cz) = (nx - 1, ny - 1, nz - 1);
    let cell = |c: [isize; 3]| -> bool {
        if c.iter()
            .zip([cx, cy, cz])
            .any(|(&v, n)| v < 0 || v as usize >= n)
        {
            return false;
        }
        solid[(c[0] as usize * cy + c[1] as usize) * cz + c[2] as usize]
    };
    let idx = |p: [usize; 3]| ((p[0] * ny + p[1]) * nz + p[2]) as u32;
    let cells = [cx, cy, cz];
    let mut tris = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let planes = lattice.dims[axis];
        for k in 0..planes {
            for a in 0..cells[u] {
                for b in 0..cells[v] {
                    let mut lo = [0isize; 3];
                    lo[axis] = k as isize - 1;
                    lo[u] = a as isize;
                    lo[v] = b as isize;
                    let mut hi = lo;
                    hi[axis] = k as isize;
                    if cell(lo) == cell(hi) {
                        continue;
                    }
                    let corner = |da: usize, db: usize| {
                        let mut p = [0usize; 3];
                        p[axis] = k;
                        p[u] = a + da;
                        p[v] = b + db;
                        idx(p)
                    };
                    let (p00, p10, p11, p01) =
                        (corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1));
                    tris.extend([p00, p10, p11, p00, p11, p01]);
                }
            }
        }
    }
    tris
}

/// Spring lines as index pairs for the kinds switched on (`[structural, shear, bend]`);
/// the kind is in the top two bits of the first index.
pub fn spring_lines(lattice: &Lattice, masks: &[u32], kinds: [bool; 3]) -> Vec<u32> {
    let mut out = Vec::new();
    let kind_of = |b: usize| match b {
        0..6 => 0u32,
        6..18 => 1,
        _ => 2,
    };
    for (i, &m) in masks.iter().enumerate() {
        let mut bits = m;
        while bits != 0 {
            let b = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let off = lattice.index_offset(b);
            let k = kind_of(b);
            if off > 0 && kinds[k as usize] {
                out.push((i as u32) | (k << 30));
                out.push((i as isize + off) as u32);
            }
        }
    }
    out
}

/// A piece's colour, linear RGB: the same golden-ratio hues as `piece_colour` in
/// scene.wgsl (the panel's swatches use it), mixed with grey so that they shade.
pub fn piece_colour(piece: u32) -> [f32; 3] {
    let h = (piece as f32 * 0.618_034 + 0.58).fract();
    let k = [0.0, 2.0 / 3.0, 1.0 / 3.0];
    k.map(|k| {
        let c = (((h + k).fract() * 6.0 - 3.0).abs() - 1.0).clamp(0.0, 1.0);
        0.55 + (c - 0.55) * 0.75
    })
}

/// Colour code bits above the piece id (scene.wgsl reads the same bits).
pub const CODE_SELECTED: u32 = 1 << 24;
pub const CODE_HOVERED: u32 = 1 << 25;
pub const CODE_DRAGGED: u32 = 1 << 26;
/// A particle of a piece too small to have a cell, hence no faces: drawn as a sphere
/// even when particles are off, so that no piece is invisible.
pub const CODE_LONE: u32 = 1 << 27;
/// A grid position with no particle (an absent particle: `pieces::NO_PIECE`): never drawn.
pub const CODE_ABSENT: u32 = 1 << 28;
/// Pieces of fewer particles than this have no whole cell (`cut::MIN_PIECE`).
pub const LONE_PIECE: u32 = 8;
/// The piece id's bits.
pub const CODE_PIECE: u32 = CODE_SELECTED - 1;

/// Colour code of each particle for the shaders: piece id in the low 24 bits, then
/// [`CODE_SELECTED`], [`CODE_HOVERED`] (under the cursor), [`CODE_DRAGGED`] and
/// [`CODE_LONE`]; an absent particle is [`CODE_ABSENT`].
pub fn colour_codes(
    pieces: &[u32],
    selected: &[u32],
    hovered: Option<usize>,
    dragged: Option<usize>,
) -> Vec<u32> {
    // Piece sizes by id (ids are small: one per piece ever made).
    let present = || pieces.iter().filter(|&&p| p != NO_PIECE);
    let top = present().map(|&p| p & CODE_PIECE).max().unwrap_or(0) as usize;
    let mut sizes = vec![0u32; top + 1];
    for &p in present() {
        sizes[(p & CODE_PIECE) as usize] += 1;
    }
    let mut out: Vec<u32> = pieces
        .iter()
        .map(|&p| {
            if p == NO_PIECE {
                return CODE_ABSENT;
            }
            let id = p & CODE_PIECE;
            if sizes[id as usize] < LONE_PIECE {
                id | CODE_LONE
            } else {
                id
            }
        })
        .collect();
    for &i in selected {
        if let Some(c) = out.get_mut(i as usize) {
            *c |= CODE_SELECTED;
        }
    }
    if let Some(h) = hovered.filter(|&h| h < out.len()) {
        out[h] |= CODE_HOVERED;
    }
    if let Some(d) = dragged.filter(|&d| d < out.len()) {
        out[d] |= CODE_DRAGGED;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use sectio_core::State;

    #[test]
    fn an_uncut_box_shows_its_six_sides() {
        let l = Lattice::new([4, 3, 5], 0.1, Vec3::ZERO);
        let s = State::at_rest(&l, 1.0);
        let faces = surface_triangles(&l, &s.alive).len() / 6;
        // Cells 3 × 2 × 4: 2·(3·2 + 3·4 + 2·4) faces on the outside.
        assert_eq!(faces, 2 * (6 + 12 + 8));
    }

    #[test]
    fn a_cut_exposes_faces_inside() {
        let l = Lattice::new([6, 3, 3], 0.1, Vec3::ZERO);
        let mut s = State::at_rest(&l, 1.0);
        let before = surface_triangles(&l, &s.alive).len();
        // Cut every spring crossing the plane between ix = 2 and ix = 3.
        for i in 0..l.len() {
            for b in 0..sectio_core::lattice::BITS {
                let j = i as isize + l.index_offset(b);
                if s.alive[i] & (1 << b) == 0 {
                    continue;
                }
                let (xi, xj) = (l.coords(i)[0], l.coords(j as usize)[0]);
                if xi.min(xj) <= 2 && xi.max(xj) >= 3 {
                    s.alive[i] &= !(1 << b);
                    s.alive[j as usize] &= !(1 << (b ^ 1));
                }
            }
        }
        let after = surface_triangles(&l, &s.alive).len();
        // The cells between ix 2 and 3 go: the two cut faces (2 × 2 each) appear, the
        // outside loses those cells' 2·(2 + 2) faces.
        assert_eq!(after / 6, before / 6 + 2 * 4 - 2 * (2 + 2));
        let lines = spring_lines(&l, &s.alive, [true, true, true]);
        assert_eq!(
            lines.len() / 2,
            sectio_core::SpringCounts::of_masks(&s.alive).total() as usize
        );
    }

    #[test]
    fn colour_codes_carry_piece_selection_and_hover() {
        // Piece 3 has eight particles, piece 4 one: a piece without a cell.
        let pieces = [3, 4, 3, 3, 3, 3, 3, 3, 3];
        let c = colour_codes(&pieces, &[1], Some(0), None);
        assert_eq!(c[0], 3 | CODE_HOVERED);
        assert_eq!(c[1], 4 | CODE_SELECTED | CODE_LONE);
        assert_eq!(c[2], 3);
    }
}

/// The surface and spring lists of a lattice, rebuilt only when its topology changes.
#[derive(Debug, Default)]
pub struct Cached {
    pub surface: Vec<u32>,
    pub springs: Vec<u32>,
    /// Changes whenever the lists do (for [`crate::Frame::geometry_version`]).
    pub version: u64,
    key: Option<(u64, [bool; 3])>,
}

impl Cached {
    /// Rebuild if `topology` (any number that changes when the masks do, such as the
    /// count of springs cut so far) or the spring kinds shown changed.
    pub fn update(&mut self, lattice: &Lattice, masks: &[u32], topology: u64, kinds: [bool; 3]) {
        let key = (topology, kinds);
        if self.key == Some(key) {
            return;
        }
        self.surface = surface_triangles(lattice, masks);
        self.springs = if kinds.iter().any(|&k| k) {
            spring_lines(lattice, masks, kinds)
        } else {
            Vec::new()
        };
        self.version += 1;
        self.key = Some(key);
    }
}
