//! Pictures of headless runs (`sectio run --png-every K`): the viewer's renderer, offscreen,
//! from a fixed camera that frames the object in its room.

use std::path::{Path, PathBuf};

use sectio_core::sim::{NamedBlade, Simulation};
use sectio_core::{Lattice, Room};
use sectio_render::geometry::{Cached, colour_codes};
use sectio_render::{Camera, Frame, Layers, PlainVertex, Positions, Renderer, shapes};

/// Background of the 3D view (sRGB-ish dark blue grey, linear values).
pub const BACKGROUND: [f64; 3] = [0.018, 0.020, 0.026];

/// What a picture shows besides the object: the room and the blades (`highlight` drawn
/// stronger), as opaque triangles, translucent triangles and lines.
pub fn decorations(
    room: &Room,
    blades: &[NamedBlade],
    highlight: Option<usize>,
) -> [Vec<PlainVertex>; 3] {
    let (opaque, mut lines) = shapes::room(room);
    let mut translucent = Vec::new();
    for (k, b) in blades.iter().enumerate() {
        let (t, l) = shapes::blade(&b.blade, [0.75, 0.8, 0.9], highlight == Some(k));
        translucent.extend(t);
        lines.extend(l);
    }
    [opaque, translucent, lines]
}

/// Radius of a particle's sphere in the pictures and the viewer: a third of the step.
pub fn particle_radius(lattice: &Lattice) -> f32 {
    lattice.step / 3.0
}

pub struct PngWriter {
    renderer: Renderer,
    geometry: Cached,
    camera: Camera,
    size: [u32; 2],
    dir: PathBuf,
}

impl PngWriter {
    pub fn new(sim: &Simulation, dir: &Path, size: [u32; 2]) -> Result<Self, String> {
        let (device, queue) = sectio_render::offscreen_device()?;
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        Ok(PngWriter {
            renderer: Renderer::new(&device, &queue),
            geometry: Cached::default(),
            camera: Camera::framing_lattice(&sim.lattice),
            size,
            dir: dir.to_path_buf(),
        })
    }

    /// Draw the simulation as it is now (call `sim.sync()` first) into `NNNNNN.png`.
    pub fn write(&mut self, sim: &Simulation) -> Result<PathBuf, String> {
        let s = &sim.state;
        let layers = Layers::default();
        self.geometry.update(
            &sim.lattice,
            &s.alive,
            sim.totals.springs_cut,
            layers.springs,
        );
        let codes = colour_codes(&s.piece, &s.flags, None, None);
        let [opaque, translucent, lines] = decorations(&sim.params.world.room, &sim.blades, None);
        self.renderer.render(&Frame {
            camera: &self.camera,
            size: self.size,
            positions: Positions::Cpu(&s.pos),
            particles: s.len(),
            codes: &codes,
            surface: &self.geometry.surface,
            springs: &self.geometry.springs,
            geometry_version: self.geometry.version,
            layers,
            particle_radius: particle_radius(&sim.lattice),
            opaque: &opaque,
            translucent: &translucent,
            lines: &lines,
            background: BACKGROUND,
        });
        let path = self.dir.join(format!("{:06}.png", s.steps));
        self.renderer.save_png(&path)?;
        Ok(path)
    }
}
