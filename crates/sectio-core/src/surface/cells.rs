//! Building the surface cell by cell (the method is in the module docs of `super`).

use std::collections::{BTreeMap, HashMap, HashSet};

use glam::{Mat3, Vec3};

use super::{SurfaceMesh, Term};
use crate::lattice::{BITS, Lattice};
use crate::surface::Crossings;

/// What a vertex key names (bits 61-63).
const PARTICLE: u64 = 0;
const CROSSING: u64 = 1;
const DIAGONAL: u64 = 2;
const CENTRE: u64 = 3;
const TIP: u64 = 4;
/// The smoothing group of a vertex (bits 58-60): 0-5 an outer face's side (2·axis, +1 on
/// the high side), [`CUT`] a cut face. The same point in two groups is two vertices with
/// one weld: normals do not blend across a corner or between a cut and the outside.
const CUT: u64 = 6;
/// The smoothing group of a shape's surface: the mesh's crossings with the lattice's
/// edges (`crate::shape`).
const MESH: u64 = 7;
const GROUP_SHIFT: u32 = 58;

fn key(kind: u64, group: u64, data: u64) -> u64 {
    (kind << 61) | (group << GROUP_SHIFT) | data
}

fn weld_of(key: u64) -> u64 {
    key & !(7 << GROUP_SHIFT)
}

fn group_of(key: u64) -> u64 {
    (key >> GROUP_SHIFT) & 7
}

/// The six tetrahedra of a cell (Kuhn's): corner 0 to corner 7 through one corner on
/// each of the axes in the order of a permutation. Corner `k` is offset by bit `a` of `k`
/// along axis `a`. Every cube face is split along the diagonal from its lowest corner, in
/// every cell alike, so the tetrahedra of neighbouring cells share their faces.
const PERMUTATIONS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

/// The spring bit from corner `a` to corner `b` of a cell (an edge or a face diagonal),
/// `NO_SPRING` for the body diagonals and a corner with itself.
const NO_SPRING: u8 = u8::MAX;
const CORNER_BITS: [[u8; 8]; 8] = corner_bits();

const fn corner_bits() -> [[u8; 8]; 8] {
    let mut t = [[NO_SPRING; 8]; 8];
    let mut a = 0;
    while a < 8 {
        let mut b = 0;
        while b < 8 {
            let d = [
                ((b & 1) as i32) - ((a & 1) as i32),
                (((b >> 1) & 1) as i32) - (((a >> 1) & 1) as i32),
                (((b >> 2) & 1) as i32) - (((a >> 2) & 1) as i32),
            ];
            let mut bit = 0;
            while bit < 18 {
                let o = crate::lattice::OFFSETS[bit];
                if o[0] == d[0] && o[1] == d[1] && o[2] == d[2] {
                    t[a][b] = bit as u8;
                }
                bit += 1;
            }
            b += 1;
        }
        a += 1;
    }
    t
}

/// Each tetrahedron's four faces, outward and counter-clockwise seen from outside, and
/// which cube face (group) each lies on, if any.
struct Tet {
    faces: [[usize; 3]; 4],
    on_cube: [Option<u64>; 4],
}

fn corner_offset(k: usize) -> Vec3 {
    Vec3::new((k & 1) as f32, ((k >> 1) & 1) as f32, ((k >> 2) & 1) as f32)
}

fn tets() -> [Tet; 6] {
    PERMUTATIONS.map(|p| {
        let v0 = 0;
        let v1 = 1 << p[0];
        let v2 = v1 | (1 << p[1]);
        let v3 = 7;
        let [a, b, c, d] = [v0, v1, v2, v3].map(corner_offset);
        let positive = (b - a).cross(c - a).dot(d - a) > 0.0;
        let mut faces = [[v1, v2, v3], [v0, v3, v2], [v0, v1, v3], [v0, v2, v1]];
        if !positive {
            faces.iter_mut().for_each(|f| f.swap(1, 2));
        }
        // Face 0 (v1 v2 v3) lies on the high side of axis p[0]; face 3 (v0 v1 v2) on the
        // low side of axis p[2]; the other two hold the cell's diagonal 0–7.
        let on_cube = [Some(2 * p[0] as u64 + 1), None, None, Some(2 * p[2] as u64)];
        Tet { faces, on_cube }
    })
}

/// The vertex slots: each point of the surface once per smoothing group.
#[derive(Debug, Default)]
struct Slots {
    by_key: HashMap<u64, u32>,
    welds: HashMap<u64, u32>,
    /// Per slot: the update that last computed it, the particle it moves with.
    epoch: Vec<u64>,
    base: Vec<u32>,
    /// Terms no slot uses any more (replaced by a recomputation).
    orphaned: usize,
}

/// Builds and keeps each piece's surface, remaking only the cells whose springs changed.
#[derive(Debug, Default)]
pub struct SurfaceBuilder {
    /// The lattice built for (its bodies decide which cells exist).
    lattice: Option<Lattice>,
    dims: [usize; 3],
    cells_dims: [usize; 3],
    expected: Vec<u32>,
    /// Per particle: inside its body's surface (all of a box; a shape's particles inside
    /// its mesh). The others are not drawn: an edge from an inside particle to one that
    /// is not counts as cut, where the mesh crosses it.
    inside: Vec<bool>,
    /// Per cell: it holds material (its corners are of one body, and a shape has some
    /// of its inside in it).
    holds: Vec<bool>,
    slab_body: Vec<usize>,
    /// Cells with a face on the outside (no cell beyond it).
    outer: Vec<u32>,
    seen: Vec<u32>,
    /// The crossings' (store, version) last seen.
    seen_crossings: (u64, u64),
    cells: BTreeMap<u32, Vec<[u32; 3]>>,
    slots: Slots,
    /// Particles whose vertices' stencils reach their neighbours' neighbours (`stencil`):
    /// remade when a neighbour's springs change.
    wide: HashSet<u32>,
    epoch: u64,
    mesh: SurfaceMesh,
}

/// One cell's corners and springs, read once.
struct Cell {
    id: u32,
    corner: [u32; 8],
    /// Alive state of the spring between corners (a, b): `alive[a][b]`, for the 24
    /// springs of the cell (edges and face diagonals) and its 0–7 diagonal.
    alive: [[bool; 8]; 8],
    /// Where the 0–7 diagonal crosses the cut, from corner 0 (when it is cut).
    diagonal_t: f32,
    outer: [bool; 6],
    /// Some spring of the cell is broken.
    cut: bool,
}

impl SurfaceBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The surface as last built.
    pub fn mesh(&self) -> &SurfaceMesh {
        &self.mesh
    }

    /// Bring the surface up to date with the alive masks and the crossings; returns
    /// whether it changed. Only cells with a corner whose springs changed are remade.
    pub fn update(&mut self, lattice: &Lattice, masks: &[u32], crossings: &Crossings) -> bool {
        if self.lattice.as_ref() != Some(lattice) || self.expected.len() != masks.len() {
            self.rebuild(lattice, masks, crossings, true);
            return true;
        }
        if self.slots.orphaned > self.mesh.terms.len() / 2 + 65_536 {
            self.compact_terms();
        }
        let recorded = (crossings.id(), crossings.version());
        if self.seen == masks && self.seen_crossings == recorded {
            return false;
        }
        if self.seen_crossings.0 != crossings.id() {
            // Another simulation's crossings (a reset, a rebuild): a spring cut again where
            // one was cut before would keep the old crossing. Start afresh.
            self.rebuild(lattice, masks, crossings, false);
            return true;
        }
        let changed: Vec<u32> = (0..masks.len())
            .filter(|&i| masks[i] != self.seen[i])
            .map(|i| i as u32)
            .collect();
        self.seen.copy_from_slice(masks);
        self.seen_crossings = recorded;
        if changed.is_empty() {
            return false;
        }
        let mut changed = changed;
        if !self.wide.is_empty() {
            let reached: Vec<u32> = changed
                .iter()
                .flat_map(|&i| (0..BITS).filter_map(move |b| lattice.neighbour(i as usize, b)))
                .map(|j| j as u32)
                .filter(|j| self.wide.contains(j))
                .collect();
            changed.extend(reached);
            changed.sort_unstable();
            changed.dedup();
        }
        // A vertex's weights depend on its particle's springs only: the cells around the
        // particles whose springs changed are all that change.
        let mut dirty: Vec<u32> = changed
            .iter()
            .flat_map(|&i| self.cells_around(i as usize))
            .collect();
        dirty.sort_unstable();
        dirty.dedup();
        let changed: HashSet<u32> = changed.into_iter().collect();
        self.remake(lattice, masks, crossings, &dirty, Some(&changed));
        true
    }

    /// Drop the terms no vertex uses any more (recomputed vertices leave their old ones).
    fn compact_terms(&mut self) {
        let mesh = &mut self.mesh;
        let mut terms = Vec::with_capacity(mesh.terms.len() - self.slots.orphaned);
        for r in &mut mesh.vertex_terms {
            let [start, count] = *r;
            *r = [terms.len() as u32, count];
            terms.extend_from_slice(&mesh.terms[start as usize..(start + count) as usize]);
        }
        mesh.terms = terms;
        self.slots.orphaned = 0;
    }

    fn rebuild(&mut self, lattice: &Lattice, masks: &[u32], crossings: &Crossings, fresh: bool) {
        if fresh {
            self.lattice = Some(lattice.clone());
            self.dims = lattice.dims;
            self.cells_dims = lattice.dims.map(|n| n.saturating_sub(1));
            self.expected = rest_masks(lattice);
            self.inside = (0..lattice.len()).map(|i| lattice.is_inside(i)).collect();
            self.slab_body = (0..lattice.dims[0])
                .map(|x| lattice.body_of_slab(x))
                .collect();
            self.holds = self.find_cells_with_material(lattice);
            self.outer = self.find_outer_cells();
        }
        self.seen = masks.to_vec();
        self.seen_crossings = (crossings.id(), crossings.version());
        self.cells.clear();
        self.wide.clear();
        self.slots = Slots::default();
        self.mesh = SurfaceMesh {
            version: self.mesh.version,
            ..SurfaceMesh::default()
        };
        let mut dirty = self.outer.clone();
        for i in 0..masks.len() {
            if masks[i] != self.expected[i] {
                dirty.extend(self.cells_around(i));
            }
        }
        dirty.sort_unstable();
        dirty.dedup();
        self.remake(lattice, masks, crossings, &dirty, None);
    }

    fn cell_id(&self, c: [usize; 3]) -> u32 {
        let [_, cy, cz] = self.cells_dims;
        ((c[0] * cy + c[1]) * cz + c[2]) as u32
    }

    fn cell_coords(&self, id: u32) -> [usize; 3] {
        let [_, cy, cz] = self.cells_dims;
        let id = id as usize;
        [id / (cy * cz), (id / cz) % cy, id % cz]
    }

    fn particle(&self, c: [usize; 3]) -> u32 {
        let [_, ny, nz] = self.dims;
        ((c[0] * ny + c[1]) * nz + c[2]) as u32
    }

    /// Whether cell `c` holds material (see [`SurfaceBuilder::holds`]).
    fn cell_present(&self, c: [isize; 3]) -> bool {
        if (0..3).any(|a| c[a] < 0 || c[a] as usize >= self.cells_dims[a]) {
            return false;
        }
        self.holds[self.cell_id(c.map(|v| v as usize)) as usize]
    }

    /// Per cell: it lies in one body, and the body's cell there holds material
    /// ([`crate::lattice::Body::cell_fraction`]: a box's cells inside it, a shape's with
    /// some inside; their corners are then all particles).
    fn find_cells_with_material(&self, lattice: &Lattice) -> Vec<bool> {
        let [cx, cy, cz] = self.cells_dims;
        (0..(cx * cy * cz) as u32)
            .map(|id| {
                let c = self.cell_coords(id);
                if self.slab_body[c[0]] != self.slab_body[c[0] + 1] {
                    return false;
                }
                let body = &lattice.bodies()[self.slab_body[c[0]]];
                let local = [c[0] - body.slabs.start, c[1], c[2]].map(|v| v as i64);
                body.cell_fraction(local) > 0.0
            })
            .collect()
    }

    /// Whether the cell has a corner inside its body's surface and one outside it.
    fn is_mixed(&self, c: [usize; 3]) -> bool {
        let inside = (0..8).filter(|&k| {
            let p = self.particle([c[0] + (k & 1), c[1] + ((k >> 1) & 1), c[2] + (k >> 2)]);
            self.inside[p as usize]
        });
        !matches!(inside.count(), 0 | 8)
    }

    fn outer_sides(&self, c: [usize; 3]) -> [bool; 6] {
        let c = c.map(|v| v as isize);
        std::array::from_fn(|g| {
            let mut n = c;
            n[g / 2] += if g % 2 == 1 { 1 } else { -1 };
            !self.cell_present(n)
        })
    }

    fn find_outer_cells(&self) -> Vec<u32> {
        let [cx, cy, cz] = self.cells_dims;
        let present: Vec<bool> = (0..cx * cy * cz)
            .map(|id| self.cell_present(self.cell_coords(id as u32).map(|v| v as isize)))
            .collect();
        let at = |c: [isize; 3]| {
            (0..3).all(|a| c[a] >= 0 && (c[a] as usize) < self.cells_dims[a])
                && present[self.cell_id(c.map(|v| v as usize)) as usize]
        };
        // A shape's surface runs through its mixed cells.
        (0..present.len() as u32)
            .filter(|&id| {
                let cu = self.cell_coords(id);
                let c = cu.map(|v| v as isize);
                present[id as usize]
                    && ((0..6).any(|g| {
                        let mut n = c;
                        n[g / 2] += if g % 2 == 1 { 1 } else { -1 };
                        !at(n)
                    }) || self.is_mixed(cu))
            })
            .collect()
    }

    /// The (up to 8) cells that have particle `i` as a corner.
    fn cells_around(&self, i: usize) -> impl Iterator<Item = u32> + '_ {
        let [_, ny, nz] = self.dims;
        let p = [i / (ny * nz), (i / nz) % ny, i % nz];
        (0..8).filter_map(move |k| {
            let c: [isize; 3] = std::array::from_fn(|a| p[a] as isize - ((k >> a) & 1) as isize);
            let inside = (0..3).all(|a| c[a] >= 0 && (c[a] as usize) < self.cells_dims[a]);
            inside.then(|| self.cell_id(c.map(|v| v as usize)))
        })
    }

    /// Remake the `dirty` cells; vertices moving with a particle in `changed` (every
    /// vertex when None) are recomputed, and the mesh is assembled again.
    fn remake(
        &mut self,
        lattice: &Lattice,
        masks: &[u32],
        crossings: &Crossings,
        dirty: &[u32],
        changed: Option<&HashSet<u32>>,
    ) {
        self.epoch += 1;
        let tets = tets();
        for &id in dirty {
            let c = self.cell_coords(id);
            let tris = if self.cell_present(c.map(|v| v as isize)) {
                let cell = self.read_cell(lattice, masks, crossings, id, c);
                cell.map(|cell| self.triangulate(lattice, crossings, &cell, &tets, changed))
            } else {
                None
            };
            match tris {
                Some(t) if !t.is_empty() => {
                    self.cells.insert(id, t);
                }
                _ => {
                    self.cells.remove(&id);
                }
            }
        }
        self.mesh.triangles = self.cells.values().flatten().copied().collect();
        self.mesh.version += 1;
    }

    /// The cell's corners and spring states, or None when it has neither a cut spring
    /// nor an outer face (it adds nothing to the surface).
    fn read_cell(
        &self,
        lattice: &Lattice,
        masks: &[u32],
        crossings: &Crossings,
        id: u32,
        c: [usize; 3],
    ) -> Option<Cell> {
        let corner: [u32; 8] = std::array::from_fn(|k| {
            self.particle([c[0] + (k & 1), c[1] + ((k >> 1) & 1), c[2] + (k >> 2)])
        });
        let mut alive = [[true; 8]; 8];
        let mut any_cut = false;
        let inside = corner.map(|p| self.inside[p as usize]);
        for a in 0..8 {
            let mask = masks[corner[a] as usize];
            for b in 0..8 {
                let bit = CORNER_BITS[a][b];
                if bit != NO_SPRING {
                    // From inside a shape's surface to outside it counts as cut.
                    alive[a][b] = mask & (1 << bit) != 0 && inside[a] == inside[b];
                    any_cut |= !alive[a][b];
                }
            }
        }
        let outer = self.outer_sides(c);
        if !any_cut {
            // Uncut: the 0–7 diagonal is joined, nothing crosses it.
            return outer.iter().any(|&o| o).then_some(Cell {
                id,
                corner,
                alive,
                diagonal_t: 0.5,
                outer,
                cut: false,
            });
        }
        // The 0–7 diagonal is no spring: it is cut when its ends are not joined inside the
        // cell, and crosses where the cell's recorded cut planes meet it.
        let mut group: [usize; 8] = std::array::from_fn(|k| k);
        for _ in 0..8 {
            let mut moved = false;
            for a in 0..8 {
                for b in 0..8 {
                    if alive[a][b] && CORNER_BITS[a][b] != NO_SPRING && group[a] != group[b] {
                        let m = group[a].min(group[b]);
                        group[a] = m;
                        group[b] = m;
                        moved = true;
                    }
                }
            }
            if !moved {
                break;
            }
        }
        let joined = group[0] == group[7] && inside[0] == inside[7];
        alive[0][7] = joined;
        alive[7][0] = joined;
        let diagonal_t = if joined {
            0.5
        } else if let Some(t) = lattice
            .outer_diagonal(corner[0] as usize)
            .filter(|_| inside[0] != inside[7])
        {
            t
        } else {
            self.diagonal_crossing(lattice, crossings, &corner, &alive)
        };
        Some(Cell {
            id,
            corner,
            alive,
            diagonal_t,
            outer,
            cut: true,
        })
    }

    /// Where the cell's 0–7 diagonal meets the planes of its recorded crossings (their
    /// mean, from corner 0), 0.5 when none says.
    fn diagonal_crossing(
        &self,
        lattice: &Lattice,
        crossings: &Crossings,
        corner: &[u32; 8],
        alive: &[[bool; 8]; 8],
    ) -> f32 {
        let x0 = lattice.rest_position(corner[0] as usize);
        let diagonal = lattice.rest_position(corner[7] as usize) - x0;
        // A diagonal from inside a shape's surface to outside it meets the mesh: the
        // planes of the mesh's crossings; any other meets the blade's.
        let inside = |k: usize| self.inside[corner[k] as usize];
        let through_mesh = inside(0) != inside(7);
        let (mut sum, mut count) = (0.0, 0);
        for a in 0..8 {
            for b in a + 1..8 {
                if alive[a][b]
                    || CORNER_BITS[a][b] == NO_SPRING
                    || (inside(a) != inside(b)) != through_mesh
                {
                    continue;
                }
                let (low, bit) = spring_of(corner, a, b);
                let (lo, hi) = (corner[low], corner[a + b - low]);
                let Some(c) = self.crossing_of(lattice, crossings, lo, hi, bit) else {
                    continue;
                };
                let (xl, xh) = (
                    lattice.rest_position(lo as usize),
                    lattice.rest_position(hi as usize),
                );
                let point = xl + (xh - xl) * c.t;
                let n = Vec3::from(c.normal);
                let along = n.dot(diagonal);
                if along.abs() > 1e-6 * diagonal.length() {
                    let t = n.dot(point - x0) / along;
                    if (0.0..=1.0).contains(&t) {
                        sum += t;
                        count += 1;
                    }
                }
            }
        }
        if count > 0 { sum / count as f32 } else { 0.5 }
    }

    /// The crossing of the spring from particle `lo` along `bit` to `hi`: the mesh's, on
    /// an edge from inside a shape's surface to outside it, else the blade's.
    fn crossing_of<'c>(
        &self,
        lattice: &'c Lattice,
        crossings: &'c Crossings,
        lo: u32,
        hi: u32,
        bit: u32,
    ) -> Option<&'c crate::cut::Crossing> {
        if self.inside[lo as usize] != self.inside[hi as usize] {
            lattice.outer_crossing(lo as usize, bit as usize)
        } else {
            crossings.of_spring(lo, bit)
        }
    }

    /// The cell's triangles (vertex slots): in every tetrahedron, the cut polygons, and
    /// on the outer faces, the material's part of each face.
    fn triangulate(
        &mut self,
        lattice: &Lattice,
        crossings: &Crossings,
        cell: &Cell,
        tets: &[Tet; 6],
        changed: Option<&HashSet<u32>>,
    ) -> Vec<[u32; 3]> {
        let mut tris = Vec::new();
        let mut ctx = Ctx {
            builder: self,
            lattice,
            crossings,
            cell,
            changed,
        };
        if !cell.cut {
            // An uncut cell: its outer faces' triangles, nothing inside.
            for tet in tets {
                for (f, face) in tet.faces.iter().enumerate() {
                    let drawn = face
                        .iter()
                        .all(|&k| ctx.builder.inside[cell.corner[k] as usize]);
                    if let Some(g) = tet.on_cube[f].filter(|&g| drawn && cell.outer[g as usize]) {
                        let keys = face.map(|k| ctx.particle_vertex(k, g));
                        tris.push(keys.map(|k| ctx.slot(k)));
                    }
                }
            }
            return tris;
        }
        for (t, tet) in tets.iter().enumerate() {
            let mut segments: Vec<(u64, u64)> = Vec::new();
            for (f, face) in tet.faces.iter().enumerate() {
                let outer = tet.on_cube[f].filter(|&g| cell.outer[g as usize]);
                ctx.face(*face, outer, (t * 4 + f) as u64, &mut segments, &mut tris);
            }
            // The cut polygons run along the faces' cut segments the other way round.
            let next: HashMap<u64, u64> = segments.iter().map(|&(a, b)| (b, a)).collect();
            let mut done: HashSet<u64> = HashSet::new();
            let mut cycle_no = 0;
            for &(_, start) in &segments {
                if done.contains(&start) {
                    continue;
                }
                let mut cycle = vec![start];
                done.insert(start);
                let mut at = start;
                while let Some(&n) = next.get(&at) {
                    if n == start || done.contains(&n) {
                        break;
                    }
                    cycle.push(n);
                    done.insert(n);
                    at = n;
                }
                let local = 192 + (t * 8 + cycle_no.min(7)) as u64;
                cycle_no += 1;
                // On a shape's surface where all of it is; a cut face where a cut is.
                let group = if cycle.iter().all(|&k| group_of(k) == MESH) {
                    MESH
                } else {
                    CUT
                };
                ctx.polygon(&cycle, group, local, &mut tris);
            }
        }
        tris
    }
}

/// Every particle's alive mask at rest, body by body (what `Lattice::full_mask` says,
/// without a body lookup per spring).
fn rest_masks(lattice: &Lattice) -> Vec<u32> {
    let [_, ny, nz] = lattice.dims;
    let mut masks = vec![0u32; lattice.len()];
    for body in lattice.bodies() {
        if body.shape.is_some() {
            for x in 0..body.dims[0] {
                for y in 0..body.dims[1] {
                    for z in 0..body.dims[2] {
                        let i = ((body.slabs.start + x) * ny + y) * nz + z;
                        masks[i] = lattice.full_mask(i);
                    }
                }
            }
            continue;
        }
        let d = body.dims.map(|v| v as i32);
        for x in 0..body.dims[0] {
            for y in 0..body.dims[1] {
                for z in 0..body.dims[2] {
                    let i = ((body.slabs.start + x) * ny + y) * nz + z;
                    let c = [x as i32, y as i32, z as i32];
                    masks[i] = (0..BITS)
                        .filter(|&b| {
                            let o = crate::lattice::OFFSETS[b];
                            (0..3).all(|k| (0..d[k]).contains(&(c[k] + o[k])))
                        })
                        .fold(0, |m, b| m | (1 << b));
                }
            }
        }
    }
    masks
}

/// The spring between corners `a` and `b` of a cell (an edge or a face diagonal, not the
/// 0–7 diagonal): which of the two corners has the lower particle index, and the bit from
/// it to the other (the store of crossings names springs so).
fn spring_of(corner: &[u32; 8], a: usize, b: usize) -> (usize, u32) {
    let low = if corner[a] < corner[b] { a } else { b };
    let bit = CORNER_BITS[low][a + b - low];
    debug_assert!(
        bit != NO_SPRING,
        "corners {a} and {b} are joined by no spring"
    );
    (low, u32::from(bit))
}

struct Ctx<'a> {
    builder: &'a mut SurfaceBuilder,
    lattice: &'a Lattice,
    crossings: &'a Crossings,
    cell: &'a Cell,
    changed: Option<&'a HashSet<u32>>,
}

#[derive(Clone, Copy)]
struct Event {
    exit: bool,
    /// The face's edge (from corner `edge` to `edge + 1`).
    edge: usize,
    /// The corner on this event's side of the crossing.
    at: usize,
}

impl Ctx<'_> {
    /// One tetrahedron face (corners counter-clockwise from outside): its cut segments go
    /// to `segments` (from where a region's boundary leaves the face's edges to where it
    /// comes back); when it lies on the outside, the material's regions of it are drawn.
    fn face(
        &mut self,
        corners: [usize; 3],
        outer: Option<u64>,
        local: u64,
        segments: &mut Vec<(u64, u64)>,
        tris: &mut Vec<[u32; 3]>,
    ) {
        let alive: [bool; 3] =
            std::array::from_fn(|e| self.cell.alive[corners[e]][corners[(e + 1) % 3]]);
        let inside = corners.map(|k| self.builder.inside[self.cell.corner[k] as usize]);
        if alive.iter().all(|&a| a) {
            // Outside a shape's surface nothing is drawn.
            if let Some(g) = outer.filter(|_| inside.iter().all(|&i| i)) {
                let keys = corners.map(|k| self.particle_vertex(k, g));
                tris.push(keys.map(|k| self.slot(k)));
            }
            return;
        }
        // Regions: corners joined by the face's alive edges.
        let mut region = [0, 1, 2];
        for _ in 0..2 {
            for e in 0..3 {
                if alive[e] {
                    let (i, j) = (e, (e + 1) % 3);
                    let m = region[i].min(region[j]);
                    let (ri, rj) = (region[i], region[j]);
                    region
                        .iter_mut()
                        .filter(|r| **r == ri || **r == rj)
                        .for_each(|r| *r = m);
                }
            }
        }
        let mut events = Vec::with_capacity(6);
        for e in 0..3 {
            if !alive[e] {
                events.push(Event {
                    exit: true,
                    edge: e,
                    at: e,
                });
                events.push(Event {
                    exit: false,
                    edge: e,
                    at: (e + 1) % 3,
                });
            }
        }
        // Each exit meets the next entry of its own region.
        let mut entry_of = [usize::MAX; 6];
        for (k, ev) in events.iter().enumerate() {
            if !ev.exit {
                continue;
            }
            for step in 1..events.len() {
                let j = (k + step) % events.len();
                let en = events[j];
                if !en.exit && region[en.at] == region[ev.at] {
                    entry_of[k] = j;
                    break;
                }
            }
        }
        // The face corner at the other end of an event's edge.
        let other = |ev: Event| if ev.exit { (ev.edge + 1) % 3 } else { ev.edge };
        let crossing = |s: &mut Self, ev: Event, group: u64| {
            s.crossing_vertex(corners[ev.at], corners[other(ev)], group)
        };
        // A cut segment's vertices: on a shape's surface where the edge leaves it.
        let cut_group = |ev: Event| {
            if inside[ev.at] != inside[other(ev)] {
                MESH
            } else {
                CUT
            }
        };
        // A crack that ends in this face (one cut edge, its ends still joined) turns at a
        // tip of the face's own: the crack's two sides meet there, and no edge of the
        // surface is shared by more than this face's two tetrahedra.
        let tip = |s: &mut Self, exit: Event, entry: Event, group: u64| {
            (exit.edge == entry.edge).then(|| {
                let (a, b) = (crossing(s, exit, group), crossing(s, entry, group));
                let third = corners[(exit.edge + 2) % 3];
                s.tip_vertex(
                    corners[exit.edge],
                    corners[(exit.edge + 1) % 3],
                    third,
                    [a, b],
                    group,
                )
            })
        };
        for (k, ev) in events.iter().enumerate() {
            // Outside a shape's surface nothing is drawn.
            if ev.exit && entry_of[k] != usize::MAX && inside[ev.at] {
                let en = events[entry_of[k]];
                let a = crossing(self, *ev, cut_group(*ev));
                let b = crossing(self, en, cut_group(en));
                match tip(self, *ev, en, CUT) {
                    Some(t) => segments.extend([(a, t), (t, b)]),
                    None => segments.push((a, b)),
                }
            }
        }
        let Some(g) = outer else { return };
        let mut drawn = [false; 3];
        for s in 0..3 {
            if drawn[region[s]] || !inside[s] {
                continue;
            }
            drawn[region[s]] = true;
            let mut poly = Vec::new();
            let mut at = s;
            for _ in 0..6 {
                poly.push(self.particle_vertex(corners[at], g));
                if alive[at] {
                    at = (at + 1) % 3;
                } else {
                    let Some(k) = events.iter().position(|ev| ev.exit && ev.edge == at) else {
                        break;
                    };
                    let Some(&j) = entry_of.get(k).filter(|&&j| j != usize::MAX) else {
                        break;
                    };
                    poly.push(crossing(self, events[k], g));
                    if let Some(t) = tip(self, events[k], events[j], g) {
                        poly.push(t);
                    }
                    poly.push(crossing(self, events[j], g));
                    at = events[j].at;
                }
                if at == s {
                    break;
                }
            }
            self.polygon(&poly, g, local * 4 + region[s] as u64, tris);
        }
    }

    /// Triangles of a polygon (vertex keys in order): itself when a triangle, else a fan
    /// about a vertex of its own at the mean of its corners.
    fn polygon(&mut self, poly: &[u64], group: u64, local: u64, tris: &mut Vec<[u32; 3]>) {
        match poly.len() {
            0..=2 => {}
            3 => tris.push([poly[0], poly[1], poly[2]].map(|k| self.slot(k))),
            n => {
                let centre = self.centre_vertex(poly, group, local);
                for i in 0..n {
                    let (a, b) = (self.slot(poly[i]), self.slot(poly[(i + 1) % n]));
                    tris.push([centre, a, b]);
                }
            }
        }
    }

    fn slot(&self, key: u64) -> u32 {
        self.builder.slots.by_key[&key]
    }

    fn particle_vertex(&mut self, corner: usize, group: u64) -> u64 {
        let p = self.cell.corner[corner];
        let k = key(PARTICLE, group, u64::from(p));
        let lattice = self.lattice;
        self.ensure(k, p, true, |_| {
            (
                lattice.rest_position(p as usize),
                vec![Term {
                    particle: p,
                    weight: 1.0,
                }],
                false,
            )
        });
        k
    }

    /// The vertex where the cell's edge from corner `x` to corner `y` was cut, on `x`'s
    /// side.
    fn crossing_vertex(&mut self, x: usize, y: usize, group: u64) -> u64 {
        let (px, py) = (self.cell.corner[x], self.cell.corner[y]);
        let (k, t) = if (x == 0 && y == 7) || (x == 7 && y == 0) {
            let t = if x == 0 {
                self.cell.diagonal_t
            } else {
                1.0 - self.cell.diagonal_t
            };
            (
                key(
                    DIAGONAL,
                    group,
                    (u64::from(self.cell.id) << 1) | u64::from(x == 7),
                ),
                t,
            )
        } else {
            let (low, bit) = spring_of(&self.cell.corner, x, y);
            let lo = self.cell.corner[low];
            let hi = self.cell.corner[x + y - low];
            let t = self
                .builder
                .crossing_of(self.lattice, self.crossings, lo, hi, bit)
                .map_or(0.5, |c| c.t);
            let t = if px == lo { t } else { 1.0 - t };
            let data = ((u64::from(lo) * 24 + u64::from(bit)) << 1) | u64::from(px != lo);
            (key(CROSSING, group, data), t)
        };
        let cell_local = k >> 61 == DIAGONAL;
        let lattice = self.lattice;
        let (xp, yp) = (
            lattice.rest_position(px as usize),
            lattice.rest_position(py as usize),
        );
        let rest = xp + (yp - xp) * t;
        self.ensure(k, px, !cell_local, |b| {
            let (terms, wide) = stencil(lattice, &b.seen, px, rest);
            (rest, terms, wide)
        });
        k
    }

    /// The tip of a crack that ends in the face with corners `x`, `y` (the cut edge) and
    /// `third`: at the crossing at rest, moving with the mean of its two sides.
    fn tip_vertex(&mut self, x: usize, y: usize, third: usize, sides: [u64; 2], group: u64) -> u64 {
        let (low, bit) = spring_of(&self.cell.corner, x, y);
        let lo = self.cell.corner[low];
        // The third corner's offset from the low one, each axis −1, 0 or 1: the face.
        let (a, c) = (corner_offset(low), corner_offset(third));
        let code = (0..3).fold(0, |code, k| code * 3 + (c[k] + 1.0 - a[k]) as u64);
        let k = key(
            TIP,
            group,
            (u64::from(lo) * 24 + u64::from(bit)) * 27 + code,
        );
        self.mean_vertex(k, &sides, false);
        k
    }

    fn centre_vertex(&mut self, poly: &[u64], group: u64, local: u64) -> u32 {
        let k = key(CENTRE, group, (u64::from(self.cell.id) << 9) | local);
        self.mean_vertex(k, poly, false);
        self.slot(k)
    }

    /// Vertex `k` at the mean of vertices `of` (their rest points and their terms).
    fn mean_vertex(&mut self, k: u64, of: &[u64], reuse: bool) {
        let slots: Vec<u32> = of.iter().map(|&p| self.slot(p)).collect();
        let base = self.builder.slots.base[slots[0] as usize];
        self.ensure(k, base, reuse, |b| {
            let mesh = &b.mesh;
            let n = slots.len() as f32;
            let rest = slots.iter().map(|&s| mesh.rest[s as usize]).sum::<Vec3>() / n;
            let mut terms: Vec<Term> = Vec::new();
            for &s in &slots {
                for t in mesh.terms_of(s as usize) {
                    match terms.iter_mut().find(|u| u.particle == t.particle) {
                        Some(u) => u.weight += t.weight / n,
                        None => terms.push(Term {
                            particle: t.particle,
                            weight: t.weight / n,
                        }),
                    }
                }
            }
            (rest, terms, false)
        });
    }

    /// Make sure vertex `key` has a slot with current data: computed when new, when it
    /// is cell-local (`reuse` false: remade with its cell) or when the particle it moves
    /// with changed its springs; at most once per update.
    fn ensure(
        &mut self,
        key: u64,
        base: u32,
        reuse: bool,
        make: impl FnOnce(&SurfaceBuilder) -> (Vec3, Vec<Term>, bool),
    ) {
        let b = &mut *self.builder;
        let epoch = b.epoch;
        if let Some(&s) = b.slots.by_key.get(&key) {
            let current = b.slots.epoch[s as usize] == epoch
                || (reuse && self.changed.is_some_and(|c| !c.contains(&base)));
            if current {
                return;
            }
            let (rest, terms, wide) = make(b);
            let b = &mut *self.builder;
            if wide {
                b.wide.insert(base);
            }
            b.slots.orphaned += b.mesh.vertex_terms[s as usize][1] as usize;
            b.mesh.rest[s as usize] = rest;
            b.mesh.vertex_terms[s as usize] = [b.mesh.terms.len() as u32, terms.len() as u32];
            b.mesh.terms.extend(terms);
            b.slots.epoch[s as usize] = epoch;
            return;
        }
        let (rest, terms, wide) = make(b);
        let b = &mut *self.builder;
        if wide {
            b.wide.insert(base);
        }
        let weld_key = weld_of(key);
        let next_weld = b.slots.welds.len() as u32;
        let weld = *b.slots.welds.entry(weld_key).or_insert(next_weld);
        let s = b.mesh.rest.len() as u32;
        b.slots.by_key.insert(key, s);
        b.slots.epoch.push(epoch);
        b.slots.base.push(base);
        b.mesh.rest.push(rest);
        b.mesh
            .vertex_terms
            .push([b.mesh.terms.len() as u32, terms.len() as u32]);
        b.mesh.terms.extend(terms);
        b.mesh.particle.push(base);
        b.mesh.weld.push(weld);
        b.mesh.cut.push(group_of(key) == CUT);
    }
}

/// Weights that carry the rest point `rest` (near particle `x`) with particles joined
/// to `x`: `x` and its neighbours still joined to it (so none across a cut), the nearest
/// to the point first: seven of them, or as many more as it takes for them not to lie in
/// a plane, or, when all of them lie in a plane, their neighbours too (a *wide* stencil,
/// which depends on those neighbours' springs as well). They are the smallest weights that reproduce
/// the point exactly at rest and under any affine motion of those particles.
fn stencil(lattice: &Lattice, masks: &[u32], x: u32, rest: Vec3) -> (Vec<Term>, bool) {
    let xp = lattice.rest_position(x as usize);
    let target = rest - xp;
    let spacing = lattice.largest_spacing();
    if target.length() <= 1e-6 * spacing {
        return (
            vec![Term {
                particle: x,
                weight: 1.0,
            }],
            false,
        );
    }
    let joined = |i: u32| {
        (0..BITS)
            .filter(move |&b| masks[i as usize] & (1 << b) != 0)
            .map(move |b| (i as isize + lattice.index_offset(b)) as u32)
    };
    let well_posed = |m: &Mat3| {
        let scale = (m.x_axis.x + m.y_axis.y + m.z_axis.z) / 3.0;
        m.determinant() > 1e-3 * scale * scale * scale
    };
    // The nearest of `ids`, seven or as many more as it takes to span space.
    let nearest = |ids: Vec<u32>| {
        let mut near: Vec<(f32, u32, Vec3)> = ids
            .into_iter()
            .map(|y| {
                let d = lattice.rest_position(y as usize) - xp;
                ((d - target).length_squared(), y, d)
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut m = Mat3::ZERO;
        let mut used = 0;
        for &(_, _, d) in &near {
            if used >= 7 && well_posed(&m) {
                break;
            }
            m += Mat3::from_cols(d * d.x, d * d.y, d * d.z);
            used += 1;
        }
        near.truncate(used);
        (near, m)
    };
    let (mut near, mut m) = nearest(joined(x).collect());
    let mut wide = false;
    if !well_posed(&m) {
        // The joined neighbours lie in a plane (a particle of a sheet, or one whose
        // springs out of a face were cut): their neighbours too.
        let mut ids: Vec<u32> = joined(x)
            .flat_map(|y| std::iter::once(y).chain(joined(y)))
            .collect();
        ids.sort_unstable();
        ids.dedup();
        ids.retain(|&y| y != x);
        (near, m) = nearest(ids);
        wide = true;
    }
    if !well_posed(&m) {
        // Everything joined in one plane (or nothing): the best the plane allows.
        m += Mat3::from_diagonal(Vec3::splat(1e-4 * spacing * spacing));
    }
    let lambda = m.inverse() * target;
    let mut terms = vec![Term {
        particle: x,
        weight: 1.0,
    }];
    for &(_, y, d) in &near {
        let w = d.dot(lambda);
        if w.abs() > 1e-7 {
            terms[0].weight -= w;
            terms.push(Term {
                particle: y,
                weight: w,
            });
        }
    }
    (terms, wide)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::SplitMix64;
    use crate::lattice::break_spring;

    /// Random springs broken in a small block, however no blade would break them: the
    /// surface is closed whatever the pattern, since each face decides from its own edges.
    #[test]
    fn rest_masks_are_the_lattices() {
        let l = Lattice::of_bodies(&[
            ([3, 4, 2], 0.1, Vec3::ZERO),
            ([2, 2, 5], 0.05, Vec3::new(1.0, 0.0, 0.0)),
        ]);
        let masks = rest_masks(&l);
        for i in 0..l.len() {
            assert_eq!(masks[i], l.full_mask(i), "particle {i}");
        }
    }

    #[test]
    fn any_broken_springs_leave_a_closed_surface() {
        let mut rng = SplitMix64(7);
        for case in 0..1000 {
            let lattice = Lattice::new([3, 3, 3], 0.1, Vec3::ZERO);
            let mut masks: Vec<u32> = (0..lattice.len()).map(|i| lattice.full_mask(i)).collect();
            let cuts = 1 + rng.next_u64() % 40;
            for _ in 0..cuts {
                let i = (rng.next_u64() % lattice.len() as u64) as usize;
                let b = (rng.next_u64() % 18) as u32;
                if let Some(j) = lattice.neighbour(i, b as usize) {
                    break_spring(&mut masks, i, j, b);
                }
            }
            let mut builder = SurfaceBuilder::new();
            builder.update(&lattice, &masks, &Crossings::default());
            let open = builder.mesh().open_edges();
            if !open.is_empty() {
                let broken: Vec<(usize, usize)> = (0..lattice.len())
                    .flat_map(|i| {
                        let m = masks[i];
                        let full = lattice.full_mask(i);
                        (0..18)
                            .filter(move |&b| full & !m & (1 << b) != 0)
                            .map(move |b| (i, b))
                    })
                    .collect();
                panic!(
                    "case {case}: {} open edges; broken {:?}",
                    open.len(),
                    broken
                );
            }
        }
    }
}
