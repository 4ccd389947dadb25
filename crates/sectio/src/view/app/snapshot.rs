//! What a frame reads from the simulation: one short lock per frame, copies of what the
//! frame draws and shows, and the grab's pull handed over in the same lock.

use std::time::Instant;

use glam::Vec3;
use sectio_core::engine::Backend;
use sectio_core::sim::{NamedBlade, Stroke};
use sectio_core::step::ExternalForce;
use sectio_core::{Params, Vec3s};

use super::ViewerApp;

/// What the last frame read from the simulation.
#[derive(Default)]
pub struct Snapshot {
    pub pos: Vec3s,
    pub piece: Vec<u32>,
    pub alive: Vec<u32>,
    /// Where the blades crossed the springs they broke (the surface's cut faces).
    pub crossings: sectio_core::surface::Crossings,
    pub topology: u64,
    pub generation: u64,
    pub blades: Vec<NamedBlade>,
    pub params: Option<Params>,
    pub time: f64,
    pub steps: u64,
    pub springs: Option<sectio_core::SpringCounts>,
    pub pieces: usize,
    pub steps_per_s: f64,
    pub realtime: f64,
    pub running: bool,
    /// The strokes in progress.
    pub strokes: Vec<Stroke>,
    /// Per blade, the particles its current stroke has passed (0: it has not cut in).
    pub passed: Vec<usize>,
    pub error: Option<String>,
    pub engine: String,
    /// The GPU engine's positions buffer, when it runs the simulation.
    pub device_positions: Option<wgpu::Buffer>,
}

impl ViewerApp {
    /// Read what this frame draws; hand over the drag force.
    pub(super) fn exchange(&mut self) {
        let pulls: Vec<(usize, Vec3)> = self
            .input
            .drag
            .as_ref()
            .map(|d| {
                d.members
                    .iter()
                    .map(|&(i, off)| (i, d.target + off))
                    .collect()
            })
            .unwrap_or_default();
        let strength = self.settings.drag_strength;
        let mut s = self.thread.lock();
        let sim_gen = s.generation;
        let on_gpu = s.sim.engine().backend() == Backend::Gpu;
        // With the GPU engine the positions stay on the device; they are read back for
        // picking every few frames, and every frame while dragging.
        let want_cpu = !on_gpu
            || self.frames.is_multiple_of(6)
            || self.input.drag.is_some()
            || self.snap.pos.is_empty();
        if want_cpu {
            if let Err(e) = s.sim.sync() {
                s.error = Some(e.to_string());
            }
            self.snap.pos.clone_from(&s.sim.state.pos);
        }
        let mass = s.sim.state.mass();
        s.sim.external = pulls
            .into_iter()
            .filter(|&(i, _)| i < mass.len())
            .map(|(i, target)| ExternalForce::grab(i as u32, target, strength, mass[i]))
            .collect();
        let topology = s.sim.totals.springs_cut;
        if topology != self.snap.topology
            || sim_gen != self.snap.generation
            || self.snap.alive.is_empty()
        {
            // Masks and spring counts change only when springs break or the sim is replaced.
            self.snap.alive.clone_from(&s.sim.state.alive);
            self.snap.crossings.clone_from(s.sim.crossings());
            self.snap.springs = Some(s.sim.spring_counts());
        }
        self.snap.piece.clone_from(&s.sim.state.piece);
        self.snap.topology = topology;
        self.snap.generation = sim_gen;
        self.snap.blades.clone_from(&s.sim.blades);
        self.snap.params = Some(s.sim.params);
        self.snap.time = s.sim.state.time;
        self.snap.steps = s.sim.state.steps;
        self.snap.pieces = s.sim.pieces().len();
        self.snap.steps_per_s = s.steps_per_s;
        self.snap.realtime = s.realtime;
        self.snap.running = s.running;
        self.snap.strokes = s.sim.strokes().to_vec();
        self.snap.passed = (0..s.sim.blades.len())
            .map(|k| s.sim.side_labels(k).map_or(0, |l| l.labelled()))
            .collect();
        self.snap.error.clone_from(&s.error);
        self.snap.engine = s.sim.engine_description();
        self.snap.device_positions = match &self.feed {
            Some(feed) if on_gpu => feed.current(),
            _ => None,
        };
        // Twice a second, and at once when a cut made or joined pieces (the table
        // lists as many as the count above it says).
        let metrics_due = self
            .metrics_at
            .is_none_or(|t| t.elapsed().as_secs_f64() > 0.5)
            || self.metrics.len() != self.snap.pieces;
        if metrics_due && want_cpu {
            self.metrics = s.sim.piece_metrics();
            self.metrics_at = Some(Instant::now());
        }
    }
}

impl Snapshot {
    /// The stroke moving `blade`, if one is.
    pub fn stroke_of(&self, blade: usize) -> Option<&Stroke> {
        self.strokes.iter().find(|s| s.blade == blade)
    }
}
