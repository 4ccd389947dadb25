//! A shape stepped packed (the CPU engine's copy without the absent places around its
//! rows, `step/layout.rs`) gives the same numbers as stepped in the lattice's own order,
//! through grabs, pins and a cut.

use std::path::Path;

use glam::Vec3;
use sectio_core::blade::Blade;
use sectio_core::contact::Candidates;
use sectio_core::cut::{BladeMove, CutAlgorithm, CutReport, SideLabels, cut};
use sectio_core::engine::{Backend, Engine, EngineError};
use sectio_core::obstacle::Obstacle;
use sectio_core::scene::Scene;
use sectio_core::shape::mesh::TriMesh;
use sectio_core::sim::{NamedBlade, Simulation, Stroke};
use sectio_core::state::flags;
use sectio_core::step::{ExternalForce, Stepper};
use sectio_core::{Lattice, Params, State};

/// The step and the cut on the caller's `State`, in the lattice's order: the reference.
struct InLatticeOrder(Stepper);

impl Engine for InLatticeOrder {
    fn describe(&self) -> String {
        "in the lattice's order".into()
    }
    fn backend(&self) -> Backend {
        Backend::Cpu
    }
    fn step(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        obstacles: &[Obstacle<'_>],
        contacts: Option<&Candidates>,
    ) -> Result<(), EngineError> {
        self.0
            .step_with(lattice, params, state, external, obstacles, contacts)
            .map_err(EngineError::from)
    }
    fn cut(
        &mut self,
        lattice: &Lattice,
        state: &mut State,
        blade_move: BladeMove<'_>,
        sides: &mut SideLabels,
        algorithm: CutAlgorithm,
    ) -> Result<CutReport, EngineError> {
        Ok(cut(lattice, state, blade_move, sides, algorithm))
    }
    fn sync(&mut self, _: &mut State) -> Result<(), EngineError> {
        Ok(())
    }
    fn upload(&mut self, _: &State) -> Result<(), EngineError> {
        Ok(())
    }
    fn upload_flags(&mut self, _: &State) -> Result<(), EngineError> {
        Ok(())
    }
}

/// The sphere mesh at radius 0.1 m, p = r/8, falling in a room.
fn sphere(threads: usize) -> Simulation {
    let mesh = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/meshes/sphere.ply");
    let (lo, hi) = TriMesh::read(&mesh).expect("sphere.ply").bounds();
    let scale = 0.2 / (hi - lo).max_element();
    let text = format!(
        "[object]\nmesh = {:?}\nscale = {scale}\nstep = 0.0125\norigin = [0.0, 0.05, 0.0]\n[world]\nroom = {{ min = [-1.0, 0.0, -1.0], max = [1.0, 2.0, 1.0] }}\n",
        mesh.to_string_lossy()
    );
    Scene::parse(&text, Path::new("sphere.toml"), "sphere")
        .unwrap_or_else(|e| panic!("{e}"))
        .simulation(Some(threads))
        .expect("pool")
}

/// The same things done to a simulation: a pull, pins, a cut through, and steps between.
fn script(sim: &mut Simulation) {
    let n = sim.state.len();
    let present: Vec<usize> = (0..n).filter(|&i| !sim.state.is_absent(i)).collect();
    let top = *present
        .iter()
        .max_by(|&&a, &&b| sim.state.pos.get(a).y.total_cmp(&sim.state.pos.get(b).y))
        .expect("particles");
    let mass = sim.state.mass()[top];
    let target = sim.state.pos.get(top) + Vec3::new(0.05, 0.1, 0.0);
    sim.external = vec![ExternalForce::grab(top as u32, target, 2000.0, mass)];
    // An absent place pulled too: it stays where it is.
    if let Some(absent) = (0..n).find(|&i| sim.state.is_absent(i)) {
        sim.external
            .push(ExternalForce::constant(absent as u32, Vec3::X));
    }
    for _ in 0..40 {
        sim.step().expect("stable");
    }
    for &i in present.iter().step_by(97) {
        sim.state.flags[i] |= flags::PINNED;
    }
    sim.flags_changed().expect("pins");
    for _ in 0..30 {
        sim.step().expect("stable");
    }
    sim.sync().expect("sync");
    let (lo, hi) = sim.state.pos.bounds().expect("particles");
    let x = 0.5 * (lo.x + hi.x) + 0.0031;
    let top = hi.y + 0.05;
    let blade = Blade::new(
        Vec3::new(x, top, lo.z - 0.5),
        Vec3::new(x, top, hi.z + 0.5),
        Vec3::new(x, top + 0.5, 0.5 * (lo.z + hi.z)),
        0.05,
        0.004,
    )
    .expect("a blade");
    sim.blades = vec![NamedBlade::new("knife", blade)];
    // Half way down in one go, then on through in a stroke of one move per step: the
    // blade inside the body holds the material back meanwhile (the engine steps the
    // lattice's order then, and packs again after).
    sim.move_blade(0, 0.5 * (hi.y - lo.y) + 0.05).expect("cut");
    sim.start_stroke(Stroke::cut_through(0)).expect("stroke");
    for _ in 0..120 {
        sim.step().expect("stable");
    }
    assert!(!sim.stroke_in_progress(), "the blade went through");
    sim.blades.clear();
    for _ in 0..40 {
        sim.step().expect("stable");
    }
    sim.sync().expect("sync");
}

#[test]
fn a_shape_steps_packed_as_it_does_in_the_lattices_order() {
    let mut packed = sphere(2);
    let mut reference = sphere(2);
    reference
        .set_engine(Box::new(InLatticeOrder(Stepper::new())))
        .expect("engine");
    // The CPU engine keeps a shape's positions until asked: the state still has the start.
    let start = packed.state.pos.clone();
    packed.step().expect("stable");
    assert_eq!(packed.state.pos, start, "the engine holds them until sync");
    packed.sync().expect("sync");
    assert_ne!(packed.state.pos, start, "after sync the state has them");
    reference.step().expect("stable");
    script(&mut packed);
    script(&mut reference);
    let (a, b) = (&packed.state, &reference.state);
    assert!(packed.totals.springs_cut > 0, "the blade cut");
    assert_eq!(packed.pieces().len(), 2, "a sphere cut through");
    assert_eq!((a.time, a.steps), (b.time, b.steps));
    assert_eq!(a.alive, b.alive);
    assert_eq!(a.row_bounds, b.row_bounds);
    for i in 0..a.len() {
        assert_eq!(a.pos.get(i), b.pos.get(i), "position of particle {i}");
        assert_eq!(a.vel.get(i), b.vel.get(i), "velocity of particle {i}");
    }
}

#[test]
fn a_packed_shape_steps_the_same_on_one_and_two_threads() {
    let mut one = sphere(1);
    let mut two = sphere(2);
    script(&mut one);
    script(&mut two);
    assert_eq!(one.state.pos, two.state.pos);
    assert_eq!(one.state.vel, two.state.vel);
}
