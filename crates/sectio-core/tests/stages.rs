//! The step's stage slots (`step.rs`): position stages in the constraint and collision
//! slots run in the documented order, the split order gives exactly the fused result when
//! the stages do nothing, and a stage runs on the simulation's own threads.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use sectio_core::engine::{CpuEngine, Engine};
use sectio_core::scene::Scene;
use sectio_core::step::{Kinematics, PositionStage, Slot, Stage, Stepper};
use sectio_core::{Lattice, Params, State};

/// A pinned, pushed box that hits the floor and a wall: every stage has work.
const SCENE: &str = r#"
[object]
size = [0.2, 0.1, 0.15]
step = 0.025
origin = [-0.2, 0.02, -0.1]
pin = [{ face = "left" }]
[material]
preset = "soft"
[world]
wind = [1.0, 0.0, 0.5]
room = { min = [-0.21, 0.0, -0.5], max = [0.5, 0.6, 0.5] }
[solver]
integrator = "paper"
dt = 3e-4
substeps = 3
"#;

fn scene() -> Scene {
    Scene::parse(SCENE, std::path::Path::new("stages.toml"), "stages").expect("scene")
}

/// Does nothing, and says when it ran.
struct Probe {
    name: &'static str,
    log: Arc<Mutex<Vec<&'static str>>>,
}

impl PositionStage for Probe {
    fn name(&self) -> &str {
        self.name
    }
    fn apply(&self, _: &Lattice, _: &Params, _: &State, _: Kinematics<'_>) {
        if let Ok(mut l) = self.log.lock() {
            l.push(self.name);
        }
    }
}

#[test]
fn the_stages_are_listed_once_in_order() {
    let names: Vec<&str> = Stage::ORDER.iter().map(|s| s.name()).collect();
    assert_eq!(names, ["forces", "integrate", "constraints", "collisions"]);
}

#[test]
fn the_split_order_gives_the_fused_result_bit_for_bit() {
    let s = scene();
    let (lattice, params) = (&s.lattice, &s.params);
    let (mut fused, mut split) = (s.initial_state(), s.initial_state());
    let mut a = Stepper::new();
    let mut b = Stepper::new();
    let log = Arc::new(Mutex::new(Vec::new()));
    for (slot, name) in [(Slot::Collisions, "tool"), (Slot::Constraints, "contacts")] {
        let log = Arc::clone(&log);
        b.add_stage(slot, Box::new(Probe { name, log }));
    }
    assert!(a.is_fused() && !b.is_fused());
    for _ in 0..200 {
        a.step(lattice, params, &mut fused, &[]).expect("finite");
        b.step(lattice, params, &mut split, &[]).expect("finite");
    }
    assert_eq!(fused.pos, split.pos);
    assert_eq!(fused.vel, split.vel);
    assert_eq!(fused.row_bounds, split.row_bounds);
    assert_eq!(fused.reach.to_bits(), split.reach.to_bits());
    // Constraints before collisions, once per integration (3 substeps per step).
    let log = log.lock().expect("log");
    assert_eq!(log.len(), 2 * 3 * 200);
    assert_eq!(&log[..2], ["contacts", "tool"]);
}

/// A horizontal shelf at `y`: a tool in the collision slot that puts particles below it
/// back on it and stops their fall, as a blade obstacle would.
struct Shelf {
    y: f32,
}

impl PositionStage for Shelf {
    fn name(&self) -> &str {
        "shelf"
    }
    fn apply(&self, _: &Lattice, _: &Params, _: &State, k: Kinematics<'_>) {
        for i in 0..k.pos.len() {
            if k.pos.y[i] < self.y {
                k.pos.y[i] = self.y;
                k.vel.y[i] = k.vel.y[i].max(0.0);
            }
        }
    }
}

#[test]
fn a_tool_in_the_collision_slot_holds_the_body_up() {
    let s = Scene::parse(
        "[object]\nsize = [0.1, 0.05, 0.1]\nstep = 0.025\norigin = [0.0, 0.3, 0.0]\n",
        std::path::Path::new("shelf.toml"),
        "shelf",
    )
    .expect("scene");
    let mut state = s.initial_state();
    let mut stepper = Stepper::new();
    stepper.add_stage(Slot::Collisions, Box::new(Shelf { y: 0.2 }));
    for _ in 0..3000 {
        stepper
            .step(&s.lattice, &s.params, &mut state, &[])
            .expect("finite");
    }
    let lowest = state.pos.y.iter().copied().fold(f32::INFINITY, f32::min);
    assert!(
        lowest >= 0.2,
        "lowest particle at {lowest}, the shelf at 0.2"
    );
    assert!(lowest < 0.2 + 1e-6, "the body rests on the shelf: {lowest}");
}

/// Records how many threads the step runs on.
struct Threads(Arc<AtomicUsize>);

impl PositionStage for Threads {
    fn name(&self) -> &str {
        "threads"
    }
    fn apply(&self, _: &Lattice, _: &Params, _: &State, _: Kinematics<'_>) {
        self.0
            .store(rayon::current_num_threads(), Ordering::Relaxed);
    }
}

/// Regression (issue 9): the simulation and its CPU engine each built a pool, and the
/// step ran nested in both; `summary.json` then named the outer one's thread count.
#[test]
fn issue_9_the_step_runs_on_the_simulations_one_pool() {
    for threads in [1, 3] {
        let mut sim = scene().simulation(Some(threads)).expect("pool");
        assert_eq!(sim.threads(), threads);
        assert_eq!(
            sim.engine_description(),
            format!("cpu, {threads} thread(s)")
        );
        let seen = Arc::new(AtomicUsize::new(0));
        let mut engine = CpuEngine::new(sim.thread_pool().cloned());
        engine
            .stepper_mut()
            .add_stage(Slot::Constraints, Box::new(Threads(Arc::clone(&seen))));
        assert_eq!(engine.describe(), format!("cpu, {threads} thread(s)"));
        sim.set_engine(Box::new(engine)).expect("switch");
        sim.step().expect("step");
        assert_eq!(seen.load(Ordering::Relaxed), threads);
    }
}
