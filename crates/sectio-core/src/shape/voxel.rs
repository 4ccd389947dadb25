//! The inside of a mesh on the lattice: which particles lie inside, how much of each
//! cell does, and where the surface crosses the lattice's edges.
//!
//! # Method: crossings along lattice rows
//!
//! Everything is worked out along rows parallel to z, in grid coordinates (the body's
//! particle (0, 0, 0) at the origin, one spacing a unit). The triangles are binned by
//! the columns of cells their xy box overlaps; a row meets only the triangles of its
//! column. A row meets a triangle where its xy point lies in the triangle's xy
//! projection, and then the crossing's z follows from the barycentric weights.
//!
//! The point-in-triangle test is *watertight* (Woop, Benthin and Wald 2013): each edge's
//! function is computed from its two ends in one fixed order (the lower point first),
//! so two triangles that share an edge get bit-for-bit opposite values, and a point that
//! lies exactly on an edge or a vertex is given to exactly one side by the rasterizers'
//! top-left rule. A row through a mesh vertex or along an edge (common: meshes are often
//! built on grids) is neither lost nor counted twice.
//!
//! Along a row, the crossings say where the row is inside ([`Closure`]): for an oriented
//! closed mesh where the running winding number (each crossing counts ±1 by the sign of
//! its triangle's z normal) is not zero; for a closed mesh of mixed orientation where
//! the count of crossings is odd; for an open mesh the crossings split the row into
//! pieces, and each piece is inside when the generalized winding number at its middle is
//! at least ½ (Jacobson, Kavan and Sorkine-Hornung 2013: the solid angle of every
//! triangle, summed; it jumps by one across the surface and varies smoothly elsewhere,
//! so one value per piece decides it).
//!
//! - A particle is inside when its own row (at its x, y) is inside at its z.
//! - A cell's inside fraction is the mean over `s × s` rows through the cell (at the
//!   centres of an `s × s` grid over its xy square) of the inside length of each row
//!   within the cell: exact along z, a midpoint rule across.
//! - Where the surface crosses an edge from an inside particle to an outside one is the
//!   nearest crossing to the inside end (a segment-triangle test on the edge's column).

use glam::DVec3;
use rayon::prelude::*;

use super::mesh::{Closure, TriMesh};

/// The mesh in grid coordinates, with its triangles binned by column of cells.
pub struct Caster {
    vertices: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    closure: Closure,
    /// Cells along x, y, z (particles less one).
    cells: [usize; 3],
    /// Per column (cx * cells[1] + cy): its triangles, `start[c]..start[c + 1]` of `list`.
    start: Vec<usize>,
    list: Vec<u32>,
}

/// Most entries the columns' lists of triangles may hold in all (a triangle is filed in
/// every column its box covers): 4 bytes each.
pub const MAX_COLUMN_ENTRIES: u64 = 400_000_000;

/// The columns of cells (x range, y range, inclusive) that the xy box of triangle `t`
/// covers, on a grid of `cells`.
fn columns_of(p: [DVec3; 3], cells: [usize; 3]) -> ([usize; 2], [usize; 2]) {
    let lo = p[0].min(p[1]).min(p[2]);
    let hi = p[0].max(p[1]).max(p[2]);
    let clamp = |v: f64, n: usize| (v.floor().max(0.0) as usize).min(n - 1);
    (
        [clamp(lo.x, cells[0]), clamp(hi.x, cells[0])],
        [clamp(lo.y, cells[1]), clamp(hi.y, cells[1])],
    )
}

/// How many entries the columns' lists of `mesh`'s triangles would hold on the grid of
/// `dims` particles at `spacing` from `origin` (see [`MAX_COLUMN_ENTRIES`]).
pub fn column_entries(mesh: &TriMesh, origin: DVec3, spacing: f64, dims: [usize; 3]) -> u64 {
    let cells = dims.map(|d| d.saturating_sub(1).max(1));
    mesh.triangles
        .iter()
        .map(|t| {
            let p = t.map(|v| (mesh.vertices[v as usize] - origin) / spacing);
            let (xs, ys) = columns_of(p, cells);
            ((xs[1] - xs[0] + 1) * (ys[1] - ys[0] + 1)) as u64
        })
        .sum()
}

/// A crossing of the surface along a row: its z and the sign of its triangle's normal z.
#[derive(Clone, Copy, Debug)]
struct RowHit {
    z: f64,
    up: bool,
}

impl Caster {
    /// `mesh` (world coordinates) on the grid of `dims` particles at `spacing` from
    /// `origin`.
    pub fn new(
        mesh: &TriMesh,
        closure: Closure,
        origin: DVec3,
        spacing: f64,
        dims: [usize; 3],
    ) -> Caster {
        let vertices: Vec<DVec3> = mesh
            .vertices
            .iter()
            .map(|&v| (v - origin) / spacing)
            .collect();
        let cells = dims.map(|d| d.saturating_sub(1).max(1));
        let columns = cells[0] * cells[1];
        let span = |t: &[u32; 3]| columns_of(t.map(|v| vertices[v as usize]), cells);
        let mut count = vec![0usize; columns + 1];
        for t in &mesh.triangles {
            let (xs, ys) = span(t);
            for x in xs[0]..=xs[1] {
                for y in ys[0]..=ys[1] {
                    count[x * cells[1] + y + 1] += 1;
                }
            }
        }
        for c in 0..columns {
            count[c + 1] += count[c];
        }
        let mut fill = count.clone();
        let mut list = vec![0u32; count[columns]];
        for (k, t) in mesh.triangles.iter().enumerate() {
            let (xs, ys) = span(t);
            for x in xs[0]..=xs[1] {
                for y in ys[0]..=ys[1] {
                    let c = x * cells[1] + y;
                    list[fill[c]] = k as u32;
                    fill[c] += 1;
                }
            }
        }
        Caster {
            vertices,
            triangles: mesh.triangles.clone(),
            closure,
            cells,
            start: count,
            list,
        }
    }

    fn column_of(&self, x: f64, y: f64) -> &[u32] {
        let clamp = |v: f64, n: usize| (v.floor().max(0.0) as usize).min(n - 1);
        self.column(clamp(x, self.cells[0]), clamp(y, self.cells[1]))
    }

    fn column(&self, cx: usize, cy: usize) -> &[u32] {
        let c = cx * self.cells[1] + cy;
        &self.list[self.start[c]..self.start[c + 1]]
    }

    /// The row at (x, y)'s crossings, in order of z.
    fn row_hits(&self, x: f64, y: f64) -> Vec<RowHit> {
        let mut hits: Vec<RowHit> = self
            .column_of(x, y)
            .iter()
            .filter_map(|&t| {
                let [a, b, c] = self.triangles[t as usize].map(|v| self.vertices[v as usize]);
                row_hit(a, b, c, x, y)
            })
            .collect();
        hits.sort_by(|a, b| a.z.total_cmp(&b.z));
        hits
    }

    /// The parts of the row at (x, y) that are inside, as (from, to) in z, in order.
    fn inside_spans(&self, x: f64, y: f64) -> Vec<(f64, f64)> {
        let hits = self.row_hits(x, y);
        let mut spans: Vec<(f64, f64)> = Vec::new();
        let mut push = |from: f64, to: f64| match spans.last_mut() {
            Some(last) if last.1 >= from => last.1 = to,
            _ => spans.push((from, to)),
        };
        match self.closure {
            Closure::Oriented | Closure::Closed => {
                let mut winding = 0i32;
                for pair in 0..hits.len() {
                    let h = hits[pair];
                    winding = match self.closure {
                        Closure::Oriented => winding + if h.up { -1 } else { 1 },
                        _ => winding ^ 1,
                    };
                    if winding != 0
                        && let Some(next) = hits.get(pair + 1)
                    {
                        push(h.z, next.z);
                    }
                }
            }
            Closure::Open => {
                // Pieces between the crossings (and beyond them, within the grid and a
                // spacing around it), each judged at its middle.
                let (below, above): (f64, f64) = (-1.0, self.cells[2] as f64 + 1.0);
                let mut bounds = vec![below.min(hits.first().map_or(below, |h| h.z - 1.0))];
                bounds.extend(hits.iter().map(|h| h.z));
                bounds.push(above.max(hits.last().map_or(above, |h| h.z + 1.0)));
                for w in bounds.windows(2) {
                    let middle = DVec3::new(x, y, 0.5 * (w[0] + w[1]));
                    // Either orientation: a mesh facing inward winds −1 around its inside.
                    if w[1] > w[0] && self.winding_number(middle).abs() >= 0.5 {
                        push(w[0], w[1]);
                    }
                }
            }
        }
        spans
    }

    /// The generalized winding number at `p` (grid coordinates): the triangles' solid
    /// angles over 4π (Van Oosterom and Strackee's formula).
    pub fn winding_number(&self, p: DVec3) -> f64 {
        let total: f64 = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| self.vertices[v as usize] - p);
                let (la, lb, lc) = (a.length(), b.length(), c.length());
                let det = a.dot(b.cross(c));
                let div = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
                2.0 * det.atan2(div)
            })
            .sum();
        total / (4.0 * std::f64::consts::PI)
    }

    /// Whether each particle of the grid is inside (z fastest, then y, then x).
    pub fn inside_particles(&self, dims: [usize; 3]) -> Vec<bool> {
        (0..dims[0] * dims[1])
            .into_par_iter()
            .flat_map_iter(|row| {
                let (x, y) = ((row / dims[1]) as f64, (row % dims[1]) as f64);
                let spans = self.inside_spans(x, y);
                (0..dims[2]).map(move |z| {
                    let z = z as f64;
                    spans.iter().any(|&(a, b)| a <= z && z < b)
                })
            })
            .collect()
    }

    /// Each cell's inside fraction, from `samples × samples` rows per cell (cell
    /// (cx, cy, cz) at `(cx * cells_y + cy) * cells_z + cz`).
    pub fn cell_fractions(&self, samples: usize) -> Vec<f32> {
        let [cx, cy, cz] = self.cells;
        let s = samples.max(1);
        let weight = 1.0 / (s * s) as f64;
        (0..cx * cy)
            .into_par_iter()
            .flat_map_iter(|column| {
                let (x0, y0) = ((column / cy) as f64, (column % cy) as f64);
                let mut sum = vec![0.0f64; cz];
                for i in 0..s {
                    for j in 0..s {
                        let x = x0 + (i as f64 + 0.5) / s as f64;
                        let y = y0 + (j as f64 + 0.5) / s as f64;
                        for (a, b) in self.inside_spans(x, y) {
                            let first = a.floor().max(0.0) as usize;
                            let last = (b.ceil().max(0.0) as usize).min(cz);
                            for (z, v) in sum.iter_mut().enumerate().take(last).skip(first) {
                                let z = z as f64;
                                *v += (b.min(z + 1.0) - a.max(z)).max(0.0);
                            }
                        }
                    }
                }
                sum.into_iter().map(move |v| (v * weight).min(1.0) as f32)
            })
            .collect()
    }

    /// Where the surface crosses the segment from `inside` to `outside` (grid
    /// coordinates): the parameter from `inside`, and the triangle's unit normal; None
    /// when no triangle meets it (the inside test and the segment disagree only where
    /// the surface grazes the segment's ends).
    pub fn segment_crossing(&self, inside: DVec3, outside: DVec3) -> Option<(f64, DVec3)> {
        // Every column the segment's xy box touches, its ends included: a triangle that
        // meets the segment has a box that overlaps the segment's, so it is filed in one
        // of them.
        let (xs, ys) = columns_of([inside, outside, outside], self.cells);
        let mut candidates: Vec<u32> = Vec::new();
        for cx in xs[0]..=xs[1] {
            for cy in ys[0]..=ys[1] {
                candidates.extend_from_slice(self.column(cx, cy));
            }
        }
        candidates.sort_unstable();
        candidates.dedup();
        candidates
            .iter()
            .filter_map(|&t| {
                let [a, b, c] = self.triangles[t as usize].map(|v| self.vertices[v as usize]);
                segment_hit(a, b, c, inside, outside).map(|s| (s, (b - a).cross(c - a)))
            })
            .min_by(|p, q| p.0.total_cmp(&q.0))
            .map(|(s, n)| (s, n.normalize()))
    }
}

/// The edge function of (p) against the edge from `a` to `b` in xy, computed from the
/// edge's ends in one fixed order so that the edge seen from its other triangle gives
/// exactly the opposite value; and whether a point on the edge belongs to the triangle
/// left of it (the top-left rule).
fn edge(a: DVec3, b: DVec3, x: f64, y: f64) -> (f64, bool) {
    let forward = (a.x, a.y) < (b.x, b.y);
    let (p, q) = if forward { (a, b) } else { (b, a) };
    let e = (q.x - p.x) * (y - p.y) - (q.y - p.y) * (x - p.x);
    let e = if forward { e } else { -e };
    // With the interior on the left (counter-clockwise), a "left" edge runs down and a
    // "top" edge runs in −x.
    let owns = b.y < a.y || (b.y == a.y && b.x < a.x);
    (e, owns)
}

/// Where the row at (x, y) crosses triangle (a, b, c), if it does. The orientation is
/// the sign of the edge functions' sum (twice the signed area, from the same numbers the
/// test uses, as Woop et al. do), so a nearly edge-on triangle is never judged by one sign
/// and tested by another.
fn row_hit(a: DVec3, b: DVec3, c: DVec3, x: f64, y: f64) -> Option<RowHit> {
    let edges = [(b, c), (c, a), (a, b)];
    let e = edges.map(|(p, q)| edge(p, q, x, y));
    let sum = e[0].0 + e[1].0 + e[2].0;
    if sum == 0.0 {
        // Seen edge-on (or no area): the triangles around it give the crossing.
        return None;
    }
    let up = sum > 0.0;
    for (k, &(value, owns)) in e.iter().enumerate() {
        // Clockwise, the same test with every edge reversed: the value negated, and the
        // top-left rule asked of the reversed edge.
        let (value, owns) = if up {
            (value, owns)
        } else {
            let (p, q) = edges[k];
            (-value, edge(q, p, x, y).1)
        };
        // Written so that a NaN (a mesh past f64's range) is no hit.
        if !(value > 0.0 || (value == 0.0 && owns)) {
            return None;
        }
    }
    let z = (e[0].0 * a.z + e[1].0 * b.z + e[2].0 * c.z) / sum;
    Some(RowHit { z, up })
}

/// The parameter along the segment from `p` to `q` where it meets triangle (a, b, c)
/// (Möller and Trumbore), if it does.
fn segment_hit(a: DVec3, b: DVec3, c: DVec3, p: DVec3, q: DVec3) -> Option<f64> {
    let d = q - p;
    let (e1, e2) = (b - a, c - a);
    let h = d.cross(e2);
    let det = e1.dot(h);
    if det.abs() < 1e-14 * e1.length() * e2.length() * d.length() {
        return None;
    }
    let s = p - a;
    let u = s.dot(h) / det;
    let qv = s.cross(e1);
    let v = d.dot(qv) / det;
    let t = e2.dot(qv) / det;
    let slack = 1e-9;
    (u >= -slack && v >= -slack && u + v <= 1.0 + slack && (-slack..=1.0 + slack).contains(&t))
        .then_some(t.clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid of squares in the plane z = h, each split along a diagonal, its vertices
    /// on integer points: rows through its vertices and along its edges.
    fn plane(n: usize, h: f64, up: bool) -> TriMesh {
        let mut m = TriMesh::default();
        for x in 0..=n {
            for y in 0..=n {
                m.vertices.push(DVec3::new(x as f64, y as f64, h));
            }
        }
        let id = |x: usize, y: usize| (x * (n + 1) + y) as u32;
        for x in 0..n {
            for y in 0..n {
                let (a, b, c, d) = (id(x, y), id(x + 1, y), id(x + 1, y + 1), id(x, y + 1));
                let mut t = [[a, b, c], [a, c, d]];
                if !up {
                    t.iter_mut().for_each(|t| t.swap(1, 2));
                }
                m.triangles.extend(t);
            }
        }
        m
    }

    #[test]
    fn rows_through_vertices_and_edges_cross_once() {
        let m = plane(4, 0.5, true);
        let caster = Caster::new(&m, Closure::Oriented, DVec3::ZERO, 1.0, [5, 5, 2]);
        for x in 0..=8 {
            for y in 0..=8 {
                let (x, y) = (x as f64 * 0.5, y as f64 * 0.5);
                let hits = caster.row_hits(x, y);
                // Inside the plane's square, its left and top sides included and its
                // right and bottom sides not (the top-left rule).
                let within = x < 4.0 && y > 0.0;
                assert_eq!(
                    hits.len(),
                    usize::from(within),
                    "row at ({x}, {y}): {hits:?}"
                );
                if within {
                    assert!(hits[0].up && (hits[0].z - 0.5).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn the_winding_number_of_a_closed_mesh_is_one_inside() {
        let mut m = plane(2, 0.25, false);
        let top = plane(2, 1.75, true);
        let base = m.vertices.len() as u32;
        m.vertices.extend(&top.vertices);
        m.triangles
            .extend(top.triangles.iter().map(|t| t.map(|v| v + base)));
        let caster = Caster::new(&m, Closure::Open, DVec3::ZERO, 1.0, [3, 3, 3]);
        // Two parallel 2 × 2 squares 0.75 above and below: each subtends the solid angle
        // 4·atan(ab / (d·√(a² + b² + d²))) with a = b = 1, d = 0.75; nearly 0 far away.
        let mid = caster.winding_number(DVec3::new(1.0, 1.0, 1.0));
        let each = 4.0 * (1.0f64 / (0.75 * (2.0f64 + 0.5625).sqrt())).atan();
        let expected = 2.0 * each / (4.0 * std::f64::consts::PI);
        assert!((mid - expected).abs() < 1e-12, "{mid} against {expected}");
        let far = caster.winding_number(DVec3::new(1.0, 1.0, 40.0));
        assert!(far.abs() < 0.01, "{far}");
    }

    #[test]
    fn segments_meet_the_plane_where_it_is() {
        let m = plane(2, 0.25, true);
        let caster = Caster::new(&m, Closure::Oriented, DVec3::ZERO, 1.0, [3, 3, 3]);
        let (t, n) = caster
            .segment_crossing(DVec3::new(1.0, 1.0, 0.0), DVec3::new(1.0, 1.0, 1.0))
            .expect("the segment crosses the plane");
        assert!((t - 0.25).abs() < 1e-12 && (n - DVec3::Z).length() < 1e-12);
        let (t, _) = caster
            .segment_crossing(DVec3::new(0.0, 0.0, 1.0), DVec3::new(1.0, 0.0, 0.0))
            .expect("the diagonal crosses the plane");
        assert!((t - 0.75).abs() < 1e-12, "{t}");
        assert!(
            caster
                .segment_crossing(DVec3::new(0.0, 0.0, 0.5), DVec3::new(1.0, 0.0, 0.5))
                .is_none()
        );
    }
}
