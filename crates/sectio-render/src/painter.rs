//! One way to draw a simulation: [`Painter::draw`] turns what a simulation shows (its
//! lattice, masks, pieces, positions, room and blades, and the marks a viewer adds) into a
//! [`Frame`] for the [`Renderer`]. The viewer, the PNG frames of headless runs and
//! `sectio bench --render` all draw through it, so they cannot disagree on what a frame
//! contains.
//!
//! # Decision: the painter owns the cached geometry, the caller owns the state
//!
//! The surface and the spring lines are rebuilt only when the masks change (the caller's
//! `topology` number says when), so the painter keeps them with the renderer. What it
//! draws comes in a [`Scene`] of borrowed slices, so a caller can draw from the live
//! simulation (headless runs) or from a snapshot it took under a lock (the viewer).

use sectio_core::sim::NamedBlade;
use sectio_core::{Lattice, Room};

use crate::geometry::{Cached, colour_codes};
use crate::{Camera, Frame, Layers, PlainVertex, Positions, Renderer, shapes};

/// Background of the 3D view (dark blue grey, linear values).
pub const BACKGROUND: [f64; 3] = [0.018, 0.020, 0.026];

/// Radius of a particle's sphere: a third of the spacing.
pub fn particle_radius(lattice: &Lattice) -> f32 {
    lattice.spacing / 3.0
}

/// What a picture shows besides the object: the room and the blades (`highlight` drawn
/// stronger), as opaque triangles, translucent triangles, lines, and the lines drawn over
/// everything: the blades' outlines, so that a blade inside the body stays in sight.
pub fn decorations(
    room: &Room,
    blades: &[NamedBlade],
    highlight: Option<usize>,
) -> [Vec<PlainVertex>; 4] {
    let (opaque, lines) = shapes::room(room);
    let (mut translucent, mut overlay) = (Vec::new(), Vec::new());
    for (k, b) in blades.iter().enumerate() {
        let (t, l) = shapes::blade(&b.blade, [0.75, 0.8, 0.9], highlight == Some(k));
        translucent.extend(t);
        overlay.extend(l);
    }
    [opaque, translucent, lines, overlay]
}

/// The marks a viewer puts on particles.
#[derive(Clone, Copy, Debug, Default)]
pub struct Marks<'a> {
    /// Selected particles (the viewer's selection, not the simulation's).
    pub selected: &'a [u32],
    pub hovered: Option<usize>,
    pub dragged: Option<usize>,
}

/// Everything one frame of a simulation shows.
pub struct Scene<'a> {
    pub lattice: &'a Lattice,
    pub alive: &'a [u32],
    /// Where the blades crossed the springs they broke (the cut faces go through there).
    pub crossings: &'a sectio_core::surface::Crossings,
    /// Any number that changes whenever `alive` does (springs cut so far, with the
    /// simulation's generation mixed in when it can be replaced).
    pub topology: u64,
    pub pieces: &'a [u32],
    pub positions: Positions<'a>,
    pub room: &'a Room,
    pub blades: &'a [NamedBlade],
    /// The blade drawn stronger.
    pub highlight: Option<usize>,
    pub marks: Marks<'a>,
    /// More translucent triangles, and lines drawn over everything (a tool's preview:
    /// a point clicked behind the body or below the floor stays in sight).
    pub translucent: Vec<PlainVertex>,
    pub lines: Vec<PlainVertex>,
    /// A blade whose path into the body to draw on the surface, with the positions to
    /// draw it on (the CPU's copy).
    pub trace: Option<(sectio_core::blade::Blade, &'a sectio_core::Vec3s)>,
}

/// The renderer and the geometry cached for it; see the module docs.
pub struct Painter {
    pub renderer: Renderer,
    geometry: Cached,
}

impl Painter {
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue) -> Self {
        Painter {
            renderer: Renderer::new(device, queue),
            geometry: Cached::default(),
        }
    }

    /// Draw `scene` from `camera` into the renderer's texture (`size` pixels).
    pub fn draw(&mut self, scene: Scene<'_>, camera: &Camera, size: [u32; 2], layers: Layers) {
        let n = scene.lattice.len();
        self.geometry.update(
            scene.lattice,
            scene.alive,
            scene.crossings,
            scene.topology,
            layers.springs,
        );
        let codes = colour_codes(
            scene.pieces,
            scene.marks.selected,
            scene.marks.hovered,
            scene.marks.dragged,
        );
        let [opaque, mut translucent, lines, mut overlay] =
            decorations(scene.room, scene.blades, scene.highlight);
        if let Some((blade, pos)) = scene.trace {
            overlay.extend(shapes::plane_trace(
                self.geometry.surface(),
                pos,
                &blade,
                [1.0, 0.55, 0.15, 1.0],
            ));
        }
        translucent.extend(scene.translucent);
        overlay.extend(scene.lines);
        self.renderer.render(&Frame {
            camera,
            size,
            positions: scene.positions,
            particles: n,
            codes: &codes,
            surface: self.geometry.surface(),
            springs: &self.geometry.springs,
            geometry_version: self.geometry.version,
            layers: Layers {
                // A sheet or a rod has no cells, hence no surface: show its particles.
                particles: layers.particles || self.geometry.surface().triangles.is_empty(),
                ..layers
            },
            particle_radius: particle_radius(scene.lattice),
            opaque: &opaque,
            translucent: &translucent,
            lines: &lines,
            overlay: &overlay,
            background: BACKGROUND,
            marked: !scene.marks.selected.is_empty()
                || scene.marks.hovered.is_some()
                || scene.marks.dragged.is_some(),
        });
    }
}
