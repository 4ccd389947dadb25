//! Where each row's particles lie in a state's arrays: the lattice's own order, or packed.
//!
//! The step (`step.rs`) walks a lattice row by row, slab by slab; it needs to know only,
//! for every row (ix, iy), the stretch of the arrays it owns and the z of its places
//! there. Two layouts answer that:
//!
//! - [`Layout::dense`], the lattice's own: row `r` owns `r·nz .. (r + 1)·nz`, every grid
//!   place. Every other part of the program (the cut, the pieces, the contacts, outputs,
//!   the GPU) indexes particles so, and a [`State`] is stored so.
//! - [`Layout::packed`]: each row holds only its places ([`row_places`]: the span of its
//!   particles, widened to whole chunks of `LANES`), one row after the other, so a shape's
//!   absent places around its rows are neither stored nor read. The CPU engine keeps a
//!   shape's particles so between steps ([`PackedState`]) and writes them back into the
//!   caller's [`State`] only when it asks (`Engine::sync`).
//!
//! # Decision: pack in the engine, not in the particle index
//!
//! A shape's rows are short and scattered through its grid (a sphere's 55 % of it), and
//! a step that reads them where they lie pays for every row start as if it were a new
//! stream: 1.4× a box per present particle (measured, `step.rs`). Packing the rows inside
//! every step moved that cost into the gather. Stored packed, the rows are read as
//! contiguously as a box's, and the gather happens once, when the engine takes the state,
//! and the write-back once per `sync`. The shared particle index (cut, pieces, contacts,
//! surfaces, outputs, GPU shaders, Python) stays the lattice's own; only the step and the
//! engine know the packed order, and it maps nothing but the grab tool's particles.
//!
//! The step's terms reach every particle in the same order in both layouts (tiles are
//! whole rows counted by their places, not by the memory they span), so a packed step
//! gives the same numbers as a dense one (tested).

use std::ops::Range;

use rayon::prelude::*;

use crate::lattice::Lattice;
use crate::state::{SpringShares, State, Vec3s};

use super::{EVEN_BITS, LANES};
use crate::lattice::OFFSETS;

/// One row's stretch of a state's arrays.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct RowSlot {
    /// The array indices the row owns: the step writes all of them.
    pub slot: Range<usize>,
    /// The z of the places the step runs over (its particles, widened to `LANES`).
    pub z: Range<usize>,
    /// The z of the place at `slot.start`.
    pub z0: usize,
    /// How many places the row's particles span (the same in every layout: the step's
    /// tiles count them).
    pub span: usize,
}

impl RowSlot {
    /// The array indices of the row's places `z`.
    pub fn places(&self) -> Range<usize> {
        self.index(self.z.start)..self.index(self.z.end)
    }

    /// The array index of the row's place `z`.
    #[inline]
    pub fn index(&self, z: usize) -> usize {
        self.slot.start + z - self.z0
    }
}

/// Every row's stretch of the arrays, and where each slab starts (module docs).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Layout {
    /// Row `ix·ny + iy`.
    pub rows: Vec<RowSlot>,
    /// Slab `s` owns `slab_start[s] .. slab_start[s + 1]`.
    pub slab_start: Vec<usize>,
    /// Slab `s` has every row's places whole and its rows one after the other.
    pub full_slab: Vec<bool>,
    pub dims: [usize; 3],
    /// The lattice's own order.
    pub dense: bool,
    /// Every slab's runs of springs, made once (a packed layout); None: the step finds
    /// them as it goes.
    pub runs: Option<SlabRuns>,
}

impl Layout {
    /// The lattice's own order: row `r` owns `r·nz .. (r + 1)·nz`.
    pub fn dense(lattice: &Lattice) -> Self {
        Self::build(lattice, true)
    }

    /// Each row only its places, one row after the other, with its runs of springs made
    /// once ([`SlabRuns`]).
    pub fn packed(lattice: &Lattice) -> Self {
        let mut layout = Self::build(lattice, false);
        layout.runs = Some(SlabRuns::of(&layout));
        layout
    }

    fn build(lattice: &Lattice, dense: bool) -> Self {
        let dims @ [nx, ny, nz] = lattice.dims;
        let mut rows = Vec::with_capacity(nx * ny);
        let mut slab_start = Vec::with_capacity(nx + 1);
        let mut full_slab = Vec::with_capacity(nx);
        let mut at = 0;
        for s in 0..nx {
            slab_start.push(at);
            let mut full = true;
            for iy in 0..ny {
                let span = row_span(lattice, s, iy);
                full &= span == (0..nz);
                // Widened to whole chunks of LANES within the row, in both layouts: the
                // same places are stepped, so the rows' bounds agree too (measured: rows
                // packed to their spans alone are no faster).
                let z = row_places(lattice, s, iy);
                let (slot, z0) = if dense {
                    let r = (s * ny + iy) * nz;
                    (r..r + nz, 0)
                } else {
                    (at..at + z.len(), z.start)
                };
                at = slot.end;
                rows.push(RowSlot {
                    slot,
                    z,
                    z0,
                    span: span.len(),
                });
            }
            full_slab.push(full);
        }
        slab_start.push(at);
        Layout {
            rows,
            slab_start,
            full_slab,
            dims,
            dense,
            runs: None,
        }
    }

    /// How many places the arrays hold.
    pub fn len(&self) -> usize {
        self.slab_start.last().copied().unwrap_or(0)
    }

    /// The array indices of slab `s`.
    pub fn slab(&self, s: usize) -> Range<usize> {
        self.slab_start[s]..self.slab_start[s + 1]
    }

    /// The rows of slab `s`.
    pub fn slab_rows(&self, s: usize) -> &[RowSlot] {
        let ny = self.dims[1];
        &self.rows[s * ny..(s + 1) * ny]
    }

    /// Whether packing `lattice` leaves out enough places to be worth a copy of its
    /// particles: a tenth of its grid, counting the places the packed copy holds.
    pub fn worth_packing(lattice: &Lattice) -> bool {
        let [nx, ny, _] = lattice.dims;
        let places: usize = (0..nx)
            .flat_map(|s| (0..ny).map(move |iy| (s, iy)))
            .map(|(s, iy)| row_places(lattice, s, iy).len())
            .sum();
        10 * places < 9 * lattice.len()
    }

    /// The array index of the lattice's particle `i`, where this layout stores it.
    pub fn index_of(&self, i: usize) -> Option<usize> {
        if self.dense {
            return (i < self.len()).then_some(i);
        }
        let nz = self.dims[2];
        let row = self.rows.get(i / nz)?;
        let z = i % nz;
        row.z.contains(&z).then(|| row.index(z))
    }

    /// `dense` (in the lattice's order) in this layout's order, into `to` (resized).
    fn gather<T: Copy + Default + Send + Sync>(&self, dense: &[T], to: &mut Vec<T>) {
        to.clear();
        to.resize(self.len(), T::default());
        let nz = self.dims[2];
        let ny = self.dims[1];
        self.split_slabs(to)
            .into_par_iter()
            .enumerate()
            .for_each(|(s, out)| {
                let base = self.slab_start[s];
                for (iy, row) in self.slab_rows(s).iter().enumerate() {
                    let from = (s * ny + iy) * nz;
                    let (d, p) = (row.slot.clone(), from + row.z0);
                    out[d.start - base..d.end - base].copy_from_slice(&dense[p..p + d.len()]);
                }
            });
    }

    /// `packed` (in this layout's order) back into `dense`, over each row's places.
    fn scatter(&self, packed: &[f32], dense: &mut [f32]) {
        let [_, ny, nz] = self.dims;
        if ny * nz == 0 {
            return;
        }
        dense
            .par_chunks_mut(ny * nz)
            .enumerate()
            .for_each(|(s, out)| {
                for (iy, row) in self.slab_rows(s).iter().enumerate() {
                    let places = row.places();
                    let to = iy * nz + row.z.start;
                    out[to..to + places.len()].copy_from_slice(&packed[places]);
                }
            });
    }

    /// `v` cut at the slab starts, one slice per slab.
    fn split_slabs<'a, T>(&self, mut v: &'a mut [T]) -> Vec<&'a mut [T]> {
        let mut slabs = Vec::with_capacity(self.slab_start.len());
        for s in 0..self.slab_start.len() - 1 {
            let (head, rest) = v.split_at_mut(self.slab(s).len());
            slabs.push(head);
            v = rest;
        }
        slabs
    }
}

/// The most places a tile of a slab's rows holds ([`tile_of`]): its particles' positions,
/// velocities, bits, shares and forces (~90 bytes each) stay within half of a 512 KiB L2
/// cache.
pub(crate) const TILE_PLACES: usize = 2048;

/// The rows of slab `s` from `first` on whose places number at most [`TILE_PLACES`] (at
/// least one row; a slab of whole rows is one tile). Counted by places, not by the memory
/// they span, so that a packed state has the same tiles as a dense one.
pub(crate) fn tile_of(layout: &Layout, s: usize, first: usize) -> std::ops::Range<usize> {
    let rows = layout.slab_rows(s);
    if layout.full_slab[s] {
        return first..rows.len();
    }
    let mut places = rows[first].span;
    let mut end = first + 1;
    while end < rows.len() && places + rows[end].span <= TILE_PLACES {
        places += rows[end].span;
        end += 1;
    }
    first..end
}

/// A stretch of `len` springs of one bit: from array index `i` of its slab (counted from
/// the slab's first) to `j` of the slab its other ends lie in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Run {
    pub i: usize,
    pub j: usize,
    pub len: usize,
}

/// The springs of bit `b` from the rows `tile` of slab `s` to their other ends in slab
/// s + ox, as runs, joined where both ends go on (a box's slab is one run per bit). A row's
/// run is all its places, as far as the other slab reaches: a place whose neighbour is
/// absent or across a row's end has the bit unset, so it adds exactly zero.
pub(crate) fn runs_of_bit(
    layout: &Layout,
    b: usize,
    s: usize,
    tile: std::ops::Range<usize>,
    runs: &mut Vec<Run>,
) {
    let [ox, oy, oz] = OFFSETS[b].map(|o| o as isize);
    runs.clear();
    let t = s + ox as usize;
    let (from, to) = (layout.slab(s), layout.slab(t));
    let other_rows = layout.slab_rows(t);
    let ny = other_rows.len() as isize;
    for (iy, row) in layout
        .slab_rows(s)
        .iter()
        .enumerate()
        .take(tile.end)
        .skip(tile.start)
    {
        let jy = iy as isize + oy;
        if row.z.is_empty() || jy < 0 || jy >= ny {
            continue;
        }
        let other = &other_rows[jy as usize];
        if other.z.is_empty() {
            continue;
        }
        // Place z of this row lies at row.index(z); its neighbour z + oz of the other row
        // at other.index(z + oz): a constant shift along the row.
        let shift = (other.slot.start as isize - other.z0 as isize + oz)
            - (row.slot.start as isize - row.z0 as isize);
        let places = row.places();
        let lo = (places.start as isize).max(to.start as isize - shift);
        let hi = (places.end as isize).min(to.end as isize - shift);
        if lo >= hi {
            continue;
        }
        let i = lo as usize - from.start;
        let j = (lo + shift) as usize - to.start;
        let len = (hi - lo) as usize;
        match runs.last_mut() {
            Some(last) if last.i + last.len == i && last.j + last.len == j => last.len += len,
            _ => runs.push(Run { i, j, len }),
        }
    }
}

/// The runs of springs ([`runs_of_bit`]) of every tile ([`tile_of`]) of every slab, per
/// even bit: they depend on the layout alone, and finding them each step cost a tenth of
/// a shape's step (perf, rows of ~55 places).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SlabRuns {
    /// Per slab, its tiles' range in `tiles`.
    slabs: Vec<Range<usize>>,
    /// Per tile, each even bit's range in `runs`.
    tiles: Vec<[Range<usize>; 12]>,
    runs: Vec<Run>,
}

impl SlabRuns {
    fn of(layout: &Layout) -> Self {
        let [nx, ny, _] = layout.dims;
        let mut r = SlabRuns {
            slabs: Vec::with_capacity(nx),
            tiles: Vec::new(),
            runs: Vec::new(),
        };
        let mut found = Vec::new();
        for s in 0..nx {
            let start = r.tiles.len();
            let mut first = 0;
            while first < ny {
                let tile = tile_of(layout, s, first);
                let bits = EVEN_BITS.map(|b| {
                    let from = r.runs.len();
                    if s + (OFFSETS[b][0] as usize) < nx {
                        runs_of_bit(layout, b, s, tile.clone(), &mut found);
                        r.runs.extend_from_slice(&found);
                    }
                    from..r.runs.len()
                });
                r.tiles.push(bits);
                first = tile.end;
            }
            r.slabs.push(start..r.tiles.len());
        }
        r
    }

    /// Slab `s`'s tiles, each its even bits' runs.
    pub fn tiles_of(&self, s: usize) -> &[[Range<usize>; 12]] {
        &self.tiles[self.slabs[s].clone()]
    }

    /// The runs a tile names.
    pub fn runs(&self, r: &Range<usize>) -> &[Run] {
        &self.runs[r.clone()]
    }
}

/// A copy of a [`State`] in a packed [`Layout`], as the CPU engine keeps a shape's
/// particles between steps.
#[derive(Debug)]
pub(crate) struct PackedState {
    pub layout: Layout,
    pub state: State,
    /// The packed positions and velocities are newer than those of the state it was
    /// taken from (stepped since the last [`PackedState::write_back`]).
    pub ahead: bool,
    /// The contact candidates' generation and their packed indices (the CPU engine's
    /// `place_candidates`).
    pub candidates_at: Option<(u64, Vec<u32>)>,
}

impl PackedState {
    /// `state` (of `lattice`), packed.
    pub fn of(lattice: &Lattice, state: &State) -> Self {
        let layout = Layout::packed(lattice);
        let n = layout.len();
        let mut packed = State {
            pos: Vec3s::default(),
            vel: Vec3s::default(),
            alive: Vec::new(),
            flags: Vec::new(),
            // The step reads no pieces.
            piece: Vec::new(),
            time: state.time,
            steps: state.steps,
            row_bounds: state.row_bounds.clone(),
            reach: state.reach,
            mass: Vec::new(),
            inv_mass: Vec::new(),
            shares: SpringShares::whole(0),
        };
        for (to, from) in [(&mut packed.pos, &state.pos), (&mut packed.vel, &state.vel)] {
            layout.gather(&from.x, &mut to.x);
            layout.gather(&from.y, &mut to.y);
            layout.gather(&from.z, &mut to.z);
        }
        layout.gather(&state.alive, &mut packed.alive);
        layout.gather(&state.flags, &mut packed.flags);
        layout.gather(&state.mass, &mut packed.mass);
        layout.gather(&state.inv_mass, &mut packed.inv_mass);
        let mut units = Vec::with_capacity(12 * n);
        let mut plane = Vec::new();
        for b in (0..24).step_by(2) {
            layout.gather(state.shares.of_bit(b), &mut plane);
            units.extend_from_slice(&plane);
        }
        packed.shares = SpringShares::from_units(n, units);
        PackedState {
            layout,
            state: packed,
            ahead: false,
            candidates_at: None,
        }
    }

    /// Whether this copy was taken from a state of `lattice` (a new lattice comes with a
    /// new state, which the engine is told of: this only guards against a mix-up).
    pub fn fits(&self, lattice: &Lattice) -> bool {
        self.layout.dims == lattice.dims
    }

    /// The positions and velocities into `state` (the one it was taken from), if newer.
    pub fn write_back(&mut self, state: &mut State) {
        if !self.ahead {
            return;
        }
        let (from, layout) = (&self.state, &self.layout);
        for (to, from) in [(&mut state.pos, &from.pos), (&mut state.vel, &from.vel)] {
            layout.scatter(&from.x, &mut to.x);
            layout.scatter(&from.y, &mut to.y);
            layout.scatter(&from.z, &mut to.z);
        }
        self.ahead = false;
    }

    /// What a step of the packed copy changed besides positions and velocities, into
    /// `state`: the clock, the rows' bounds and the springs' reach.
    pub fn report_to(&self, state: &mut State) {
        state.time = self.state.time;
        state.steps = self.state.steps;
        state.reach = self.state.reach;
        state.row_bounds.clone_from(&self.state.row_bounds);
    }

    /// `state`'s alive bits of `particles` (lattice indices), into the copy.
    pub fn take_alive(&mut self, state: &State, particles: impl IntoIterator<Item = usize>) {
        for i in particles {
            if let Some(k) = self.layout.index_of(i) {
                self.state.alive[k] = state.alive[i];
            }
        }
    }

    /// `state`'s flags (pins), into the copy.
    pub fn take_flags(&mut self, state: &State) {
        self.layout.gather(&state.flags, &mut self.state.flags);
    }
}

/// The places of row `iy` of slab `s` that the per-row stages run over: the span of its
/// particles ([`crate::lattice::Body::row_span`]) widened to whole chunks of [`LANES`]
/// within the row (so that their loops have no ragged ends), counted from its first
/// particle (or, near the row's end, back from the row's end); every place beyond it is
/// absent. Chunks aligned to multiples of `LANES` in z had widened both ends: the sphere
/// of `sectio bench --shapes --size 100` stepped 580,340 places for its 531,118
/// particles, 556,349 so.
pub(crate) fn row_places(lattice: &Lattice, s: usize, iy: usize) -> Range<usize> {
    let span = row_span(lattice, s, iy);
    if span.is_empty() {
        return 0..0;
    }
    // Whole chunks from the first particle on (memory has no alignment to keep: a packed
    // row starts where the one before ends); near the row's end, the chunks end there.
    let nz = lattice.row_len();
    let len = (span.len().div_ceil(LANES) * LANES).min(nz);
    let start = span.start.min(nz - len);
    start..start + len
}

/// The z of the first particle of row `iy` of slab `s` and one past its last
/// ([`crate::lattice::Body::row_span`]).
fn row_span(lattice: &Lattice, s: usize, iy: usize) -> Range<usize> {
    let body = &lattice.bodies()[lattice.body_of_slab(s)];
    body.row_span(s - body.slabs.start, iy)
}
