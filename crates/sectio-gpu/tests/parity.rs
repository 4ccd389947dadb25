//! The GPU engine against the CPU engine: positions after K steps on several scenes, and
//! identical cut masks and pieces on the paper's three experiments and on direct cuts.
//!
//! Runs on any adapter that does compute (lavapipe in CI). Without one the tests say so
//! and pass, unless `SECTIO_REQUIRE_GPU=1`, which makes a missing adapter a failure.

use std::path::PathBuf;

use glam::Vec3;
use sectio_core::bench::peer_setup;
use sectio_core::blade::Blade;
use sectio_core::cut::{BladeMove, CutAlgorithm, SideLabels};
use sectio_core::engine::{CpuEngine, Engine};
use sectio_core::scene::Scene;
use sectio_core::sim::{NamedBlade, Simulation};
use sectio_core::step::ExternalForce;
use sectio_core::{Lattice, Params, State};
use sectio_gpu::GpuEngine;

/// The GPU engine, or `None` (test passes) when there is no adapter and none is required.
fn gpu() -> Option<GpuEngine> {
    let adapter = sectio_gpu::test_adapter().unwrap_or_else(|e| panic!("{e}"))?;
    Some(GpuEngine::new(&adapter).unwrap_or_else(|e| panic!("{e}")))
}

/// A shipped scene: from `SECTIO_SCENES` when set (the GPU bundle carries them beside the
/// test executable, `scripts/gpu-bundle.sh`), else from the repository.
fn scene(name: &str) -> Scene {
    let dir = std::env::var_os("SECTIO_SCENES").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scenes"),
        PathBuf::from,
    );
    let path = dir.join(name);
    Scene::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Largest distance between the two engines' particles, relative to the body's size.
fn relative_gap(a: &State, b: &State, size: f32) -> f32 {
    (0..a.len())
        .map(|i| a.pos.get(i).distance(b.pos.get(i)))
        .fold(0.0, f32::max)
        / size
}

/// Positions after K steps agree within this fraction of the body's size (measured on
/// lavapipe: at most 1.5e-7; the sums of the spring terms go in another order).
const POSITION_TOLERANCE: f32 = 1e-5;

/// A simulation of a state with these blades and no scripted actions, on the CPU.
fn plain_sim(
    lattice: &Lattice,
    params: Params,
    state: State,
    blades: Vec<NamedBlade>,
) -> Simulation {
    Simulation::new(
        lattice.clone(),
        params,
        state,
        blades,
        Vec::new(),
        CutAlgorithm::Swept,
        None,
    )
    .expect("threads")
}

/// A second simulation of the same scene state (the scenes build them fresh).
fn cpu_clone(sim: &Simulation) -> Simulation {
    let mut c = plain_sim(
        &sim.lattice,
        sim.params,
        sim.state.clone(),
        sim.blades.clone(),
    );
    c.cut_algorithm = sim.cut_algorithm;
    c
}

#[test]
fn positions_agree_with_the_cpu_after_k_steps() {
    let Some(_) = gpu() else { return };
    // The paper's materials (no cut in the first 60 steps), the peers' benchmark model
    // (walls hit from the first step, a cut lattice), and a pinned, pushed, windy box on
    // the paper's integrator with substeps.
    let pushed = Scene::parse(
        r#"
        [object]
        size = [0.2, 0.1, 0.15]
        step = 0.025
        pin = [{ face = "left" }]
        [material]
        preset = "soft"
        [world]
        wind = [1.0, 0.0, 0.5]
        drag = 0.05
        friction = 0.0
        [solver]
        integrator = "paper"
        dt = 3e-4
        substeps = 3
        "#,
        std::path::Path::new("pushed.toml"),
        "pushed",
    )
    .expect("scene");
    let mut cases: Vec<(String, Simulation, usize)> = Vec::new();
    for name in [
        "paper-rigid.toml",
        "paper-soft.toml",
        "paper-very-soft.toml",
    ] {
        let sim = scene(name).simulation(None).expect("sim");
        cases.push((name.into(), sim, 60));
    }
    // Three objects falling onto each other: the particle contacts from about step 250.
    let stack = scene("stack.toml").simulation(None).expect("sim");
    cases.push(("stack (contacts)".into(), stack, 600));
    let mut soft = scene("stack.toml");
    soft.params.contacts.compliance = 5e-3;
    soft.params.contacts.damping = 1.0;
    let soft = soft.simulation(None).expect("sim");
    cases.push(("stack (compliant contacts)".into(), soft, 600));
    let (lattice, params, state) = peer_setup(12, 7);
    let peers = plain_sim(&lattice, params, state, vec![]);
    cases.push(("peers n = 12".into(), peers, 200));
    let mut sim = pushed.simulation(None).expect("sim");
    let last = sim.lattice.len() as u32 - 1;
    let pulled = sim.state.pos.get(last as usize - 40) + Vec3::new(0.05, 0.03, 0.0);
    sim.external = vec![
        ExternalForce::constant(last, Vec3::new(0.0, 2.0, 0.0)),
        ExternalForce::constant(last - 3, Vec3::new(0.5, 0.0, -1.0)),
        // The grab tool's pull, twice on one particle (they add up).
        ExternalForce::pull(last - 40, pulled, 30.0, 0.5),
        ExternalForce::pull(last - 40, pulled + Vec3::Y * 0.02, 10.0, 0.2),
    ];
    cases.push((
        "pinned, pushed, paper integrator, 3 substeps".into(),
        sim,
        200,
    ));
    for (name, cpu, steps) in cases {
        let external = cpu.external.clone();
        let engine = gpu().expect("adapter");
        let mut g = cpu_clone(&cpu)
            .with_engine(Box::new(engine))
            .expect("upload");
        g.external = external;
        let mut cpu = cpu;
        step_side_by_side(&name, &mut cpu, &mut g, steps, POSITION_TOLERANCE);
    }
}

/// Steps both simulations `steps` times, then checks that the body moved, that their
/// positions agree within `tolerance` of the body's size, that they count the same steps
/// and time, and that pinned particles are exactly where they were pinned on both.
fn step_side_by_side(
    name: &str,
    cpu: &mut Simulation,
    g: &mut Simulation,
    steps: usize,
    tolerance: f32,
) {
    let size = cpu.lattice.size().max_element();
    for _ in 0..steps {
        cpu.step().expect("cpu step");
        g.step().expect("gpu step");
    }
    g.sync().expect("read-back");
    // The CPU engine may hold them too (a shape, packed).
    cpu.sync().expect("write-back");
    let gap = relative_gap(&cpu.state, &g.state, size);
    let moved = relative_gap(&cpu.state, &State::at_rest(&cpu.lattice, 1.0), size);
    eprintln!(
        "{name}: after {steps} steps of {:.2e} s the engines differ by {gap:.2e} of the size (the body moved {moved:.2e}); springs cut {} / {}",
        cpu.params.solver.dt, cpu.totals.springs_cut, g.totals.springs_cut
    );
    assert!(moved > 1e-3, "{name}: the body should move");
    assert!(gap <= tolerance, "{name}: gap {gap:e}");
    assert_eq!(cpu.state.steps, g.state.steps);
    assert!((cpu.state.time - g.state.time).abs() < 1e-12);
    for i in (0..cpu.state.len()).filter(|&i| cpu.state.is_pinned(i)) {
        assert_eq!(
            cpu.state.pos.get(i),
            g.state.pos.get(i),
            "{name}: pinned {i}"
        );
    }
}

#[test]
fn cut_masks_and_pieces_are_identical_on_the_paper_experiments() {
    let Some(_) = gpu() else { return };
    for name in [
        "paper-rigid.toml",
        "paper-soft.toml",
        "paper-very-soft.toml",
    ] {
        for algorithm in CutAlgorithm::ALL {
            // Cut early, before the two engines' states drift apart in their last bits.
            let mut s = scene(name);
            s.actions[0].at = 0.02;
            let mut cpu = s.simulation(None).expect("sim");
            cpu.cut_algorithm = algorithm;
            let mut g = s
                .simulation(None)
                .expect("sim")
                .with_engine(Box::new(gpu().expect("adapter")))
                .expect("upload");
            g.cut_algorithm = algorithm;
            // The stroke starts at t = 0.02 s and takes 90 blade moves of 5 steps each.
            let mut steps = 0;
            while cpu.stroke_in_progress() || steps < 120 {
                cpu.step().expect("cpu step");
                g.step().expect("gpu step");
                steps += 1;
                assert!(steps < 5000, "the stroke never ended");
            }
            let label = format!("{name}, {}", algorithm.name());
            assert_cut_in_two_alike(&label, &cpu, &mut g);
        }
    }
}

/// After a cut on both engines: something was cut, into two pieces, and the totals, the
/// masks (the mirror's and the device's) and the pieces are identical.
fn assert_cut_in_two_alike(label: &str, cpu: &Simulation, g: &mut Simulation) {
    assert!(cpu.totals.springs_cut > 0, "{label}: nothing was cut");
    assert_eq!(cpu.totals, g.totals, "{label}: totals");
    assert!(cpu.state.alive == g.state.alive, "{label}: masks differ");
    let device = g
        .device_masks()
        .expect("read-back")
        .expect("gpu keeps masks");
    assert!(
        device == g.state.alive,
        "{label}: the device masks differ from the mirror"
    );
    assert_eq!(cpu.state.piece, g.state.piece, "{label}: pieces differ");
    assert_eq!(cpu.pieces().len(), 2, "{label}: two pieces");
    eprintln!(
        "{label}: {} springs cut in {} blade moves, {} pieces, identical",
        cpu.totals.springs_cut,
        cpu.totals.blade_moves,
        cpu.pieces().len()
    );
}

/// One blade move on the same deformed, partly cut state, for each algorithm and several
/// blades: the GPU breaks exactly the springs the CPU breaks, and reports them the same way.
#[test]
fn one_blade_move_breaks_the_same_springs() {
    let Some(mut engine) = gpu() else { return };
    let (lattice, params, state) = peer_setup(14, 3);
    // Deform it a little with the physics so the lattice is not regular.
    let mut cpu = CpuEngine::new(None);
    let mut state = state;
    for _ in 0..20 {
        cpu.step(&lattice, &params, &mut state, &[], &[], None)
            .expect("step");
    }
    let blades = blades(&lattice);
    for algorithm in CutAlgorithm::ALL {
        for (k, blade) in blades.iter().enumerate() {
            let mut a = state.clone();
            let mut b = state.clone();
            engine.upload(&b).expect("upload");
            let mut bl = *blade;
            let (from, to) = bl.advance(lattice.size().y);
            let step = BladeMove {
                blade: &bl,
                from,
                to,
            };
            let (mut sides_a, mut sides_b) = (SideLabels::default(), SideLabels::default());
            let ra = cpu
                .cut(&lattice, &mut a, step, &mut sides_a, algorithm)
                .expect("cpu cut");
            let rb = engine
                .cut(&lattice, &mut b, step, &mut sides_b, algorithm)
                .expect("gpu cut");
            assert!(
                sides_a.sides() == sides_b.sides() && sides_a.passed() == sides_b.passed(),
                "side labels"
            );
            let label = format!("{} blade {k}", algorithm.name());
            assert!(ra.springs_cut > 0, "{label}: the blade should cut");
            assert_eq!(ra.springs_cut, rb.springs_cut, "{label}");
            assert_eq!(ra.broken, rb.broken, "{label}: broken springs");
            // Where each spring crossed the blade (the cut surface's vertices): the GPU's
            // distances to the blade are the CPU's to rounding.
            for (ca, cb) in ra.crossings.iter().zip(&rb.crossings) {
                assert!(
                    (ca.t - cb.t).abs() < 1e-4,
                    "{label}: crossing {ca:?} vs {cb:?}"
                );
                assert_eq!(ca.normal, cb.normal, "{label}");
            }
            assert!(a.alive == b.alive, "{label}: masks");
            let device = engine.device_masks().expect("read").expect("masks");
            assert!(device == b.alive, "{label}: device masks");
            // Both find the particles the move passes, the same ones whatever the search.
            assert_eq!(ra.particles_analysed, rb.particles_analysed, "{label}");
        }
    }
}

fn blades(lattice: &Lattice) -> Vec<Blade> {
    let size = lattice.size();
    let c = lattice.origin + size * 0.5;
    let top = c.y + size.y;
    vec![
        // Straight down through the middle, across x.
        Blade::new(
            Vec3::new(c.x - size.x, top, c.z + 0.013),
            Vec3::new(c.x + size.x, top, c.z + 0.013),
            Vec3::new(c.x, top + 1.0, c.z + 0.013),
            0.1,
            0.01,
        )
        .expect("blade"),
        // Tilted, diagonal edge.
        Blade::new(
            Vec3::new(c.x - size.x, top, c.z - size.z),
            Vec3::new(c.x + size.x, top - 0.1, c.z + size.z),
            Vec3::new(c.x + 0.2, top + 1.0, c.z - 0.1),
            0.2,
            0.05,
        )
        .expect("blade"),
        // A short blade that cuts only part of the body.
        Blade::new(
            Vec3::new(c.x - 0.1, top, c.z - 0.05),
            Vec3::new(c.x + 0.1, top, c.z + 0.07),
            Vec3::new(c.x, top + 1.0, c.z),
            0.05,
            0.02,
        )
        .expect("blade"),
    ]
}

#[test]
fn a_blow_up_is_reported_at_the_next_read_back() {
    let Some(engine) = gpu() else { return };
    // Far beyond the stable step, undamped, in a room too large to hold it back.
    let (lattice, mut params, state) = peer_setup(4, 1);
    for kind in sectio_core::SpringKind::ALL {
        *params.material.of_kind_mut(kind) = sectio_core::SpringParams {
            stiffness: 1e6,
            damping: 0.0,
        };
    }
    params.world.room = sectio_core::Room {
        min: Vec3::splat(-1e30),
        max: Vec3::splat(1e30),
    };
    params.solver.dt = 0.05;
    let build = || plain_sim(&lattice, params, state.clone(), vec![]);
    let mut cpu = build();
    let cpu_err = (0..1000).find_map(|_| cpu.step().err());
    assert!(cpu_err.is_some(), "the CPU engine must blow up");
    let mut sim = build().with_engine(Box::new(engine)).expect("upload");
    // Within CHECK_EVERY steps of the blow-up, or at the read-back after.
    let err = (0..1000)
        .find_map(|_| sim.step().err())
        .or_else(|| sim.sync().err())
        .expect("the GPU engine must report it");
    assert!(err.to_string().contains("blew up"), "{err}");
}

/// The split order of the GPU step (`integrate_free`, then `collide`: where constraint and
/// contact kernels go) gives exactly the fused kernel's result.
#[test]
fn the_split_stages_give_the_fused_kernels_result() {
    let Some(_) = gpu() else { return };
    let (lattice, params, state) = peer_setup(12, 7);
    let sim = |split: bool| {
        let mut engine = gpu().expect("adapter");
        engine.split_stages(split);
        let mut sim = plain_sim(&lattice, params, state.clone(), vec![])
            .with_engine(Box::new(engine))
            .expect("upload");
        for _ in 0..200 {
            sim.step().expect("step");
        }
        sim.sync().expect("read-back");
        sim.state
    };
    let (fused, split) = (sim(false), sim(true));
    assert_ne!(fused.pos, state.pos, "the body moved");
    assert_eq!(fused.pos, split.pos);
    assert_eq!(fused.vel, split.vel);
    assert_eq!(fused.reach.to_bits(), split.reach.to_bits());
}

/// The viewer's continuous cut on the GPU engine: "the blade is through" comes from the
/// engine's bounds (the last read-back), with no downcast, and the stroke ends.
#[test]
fn a_stroke_until_through_ends_on_the_gpu_too() {
    let Some(engine) = gpu() else { return };
    let s = scene("paper-soft.toml");
    // The scene's blade without its scripted stroke.
    let mut g = plain_sim(&s.lattice, s.params, s.initial_state(), s.blades.clone())
        .with_engine(Box::new(engine))
        .expect("upload");
    g.sync().expect("read-back");
    g.start_stroke(sectio_core::sim::Stroke::cut_through(0).every(1))
        .expect("blade 0");
    let mut steps = 0;
    while g.stroke(0).is_some() {
        g.step().expect("step");
        if steps % 10 == 0 {
            g.sync().expect("read-back");
        }
        steps += 1;
        assert!(steps < 2000, "the stroke never ended");
    }
    assert!(g.blade_through(0));
    assert_eq!(g.pieces().len(), 2);
}

/// Regression (issue 10): on the GPU a blow-up left the blown-up state behind, and the
/// summary's pieces were computed from it. Now the engine rolls back to its last check,
/// like the CPU engine, and cuts made while the state was unphysical are not kept.
#[test]
fn issue_10_a_gpu_blow_up_rolls_back_to_the_last_physical_state() {
    let Some(engine) = gpu() else { return };
    let mut s = scene("paper-soft.toml");
    s.params.solver.dt = 0.01; // 5× past the stable estimate; the stroke starts at 0.02 s
    let mut sim = s
        .simulation(None)
        .expect("sim")
        .with_engine(Box::new(engine))
        .expect("upload");
    let err = (0..2000)
        .find_map(|_| sim.step().err())
        .or_else(|| sim.sync().err())
        .expect("the GPU engine must report it");
    let text = err.to_string();
    assert!(text.contains("blew up between"), "{text}");
    sim.sync()
        .expect("the rolled-back state reads back as physical");
    assert!(sim.state.is_finite());
    let (max_move, _) = sectio_core::step::instability_bounds(sim.lattice.spacing);
    let dt = sim.params.solver.dt;
    assert!(
        sim.state.max_speed() * f64::from(dt) <= f64::from(max_move),
        "the state after the roll-back moves {} m per step",
        sim.state.max_speed() * f64::from(dt)
    );
    let device = sim.device_masks().expect("read").expect("gpu masks");
    assert!(
        device == sim.state.alive,
        "the device and the mirror agree on the masks"
    );
}

/// The steps of a run at which some particle the blade passed crossed the blade's body to
/// the wrong side (within rounding of the plane).
fn crossed(sim: &Simulation, before: &[Vec3]) -> bool {
    let blade = sim.blades[0].blade;
    let Some(sides) = sim.side_labels(0) else {
        return false;
    };
    sides.passed().iter().any(|&i| {
        let i = i as usize;
        let s = f32::from(sides.sides()[i]);
        let (f0, f1) = (blade.frame(before[i]), blade.frame(sim.state.pos.get(i)));
        if s * f1.z >= -1e-6 || s * f0.z < 0.0 {
            return false;
        }
        let c = f0 + (f1 - f0) * (f0.z / (f0.z - f1.z));
        c.x >= 0.0
            && c.x <= blade.length()
            && c.y <= blade.travel()
            && c.y >= blade.travel() - blade.width()
    })
}

/// The blade as an obstacle on the GPU: a blade cuts halfway into a soft box and stays,
/// the box pushed against it; the GPU keeps the same masks as the CPU, and on neither
/// does a particle cross the blade's body at any step.
#[test]
fn the_blade_holds_the_material_back_on_the_gpu_too() {
    let Some(engine) = gpu() else { return };
    let text = "[object]\nsize = [0.2, 0.2, 0.15]\nstep = 0.025\n[material]\npreset = \"soft\"\n[solver]\ndt = \"auto\"\n[[blades]]\nname = \"k\"\na = [-0.3, 0.25, -0.01]\nb = [0.3, 0.25, 0.02]\nd = [0.0, 1.0, 0.2]\nwidth = 0.05\nstep = 0.005\n[[actions]]\nat = 0.0\nblade = \"k\"\ncut = 0.15\nevery = 2\n";
    let s = Scene::parse(text, std::path::Path::new("hold.toml"), "hold").expect("scene");
    let mut cpu = s.simulation(None).expect("sim");
    let mut g = s
        .simulation(None)
        .expect("sim")
        .with_engine(Box::new(engine))
        .expect("upload");
    let steps = (0.4 / f64::from(s.params.solver.dt)) as usize;
    let n = cpu.state.len();
    let mut crossings = (0, 0);
    for k in 0..steps {
        if k == steps / 2 {
            // Push the positive side toward the blade.
            let normal = cpu.blades[0].blade.normal();
            let sides = cpu.side_labels(0).expect("labels").sides().to_vec();
            let push: Vec<ExternalForce> = (0..n)
                .filter(|&i| sides[i] == 1)
                .map(|i| ExternalForce::constant(i as u32, -normal * 5.0 * cpu.state.mass()[i]))
                .collect();
            cpu.external = push.clone();
            g.external = push;
        }
        let before: Vec<Vec3> = (0..n).map(|i| cpu.state.pos.get(i)).collect();
        cpu.step().expect("cpu");
        crossings.0 += usize::from(crossed(&cpu, &before));
        let before: Vec<Vec3> = (0..n).map(|i| g.state.pos.get(i)).collect();
        g.step().expect("gpu");
        g.sync().expect("sync");
        crossings.1 += usize::from(crossed(&g, &before));
    }
    assert!(cpu.totals.springs_cut > 0);
    assert_eq!(cpu.totals, g.totals);
    assert!(cpu.state.alive == g.state.alive, "masks");
    assert_eq!(crossings, (0, 0), "steps with a crossing (cpu, gpu)");
    // A contact is a switch: one rounding can decide whether a particle is held this
    // integration or the next, so the states part a little faster than without one
    // (measured on lavapipe: 1.5e-4 of the size after 0.4 s, against 1e-7 without).
    let gap = relative_gap(&cpu.state, &g.state, 0.2);
    assert!(gap < 1e-3, "positions differ by {gap}");
    eprintln!("obstacle on the GPU: relative gap {gap:.2e}, no crossing in {steps} steps");
}

/// The contacts on the GPU do what they are for: the stacked objects never come closer
/// than 0.8 of the contact distance, where without contacts they pass into each other.
#[test]
fn the_gpu_keeps_stacked_objects_apart() {
    let Some(engine) = gpu() else { return };
    let closest = |sim: &Simulation| {
        let s = &sim.state;
        let mut best = f32::INFINITY;
        for i in 0..s.len() {
            for j in i + 1..s.len() {
                let (a, b) = (s.piece[i], s.piece[j]);
                if a != b
                    && a != sectio_core::pieces::NO_PIECE
                    && b != sectio_core::pieces::NO_PIECE
                {
                    best = best.min(s.pos.get(i).distance(s.pos.get(j)));
                }
            }
        }
        best
    };
    let run = |contacts: bool, engine: GpuEngine| {
        let mut sc = scene("stack.toml");
        sc.params.contacts.enabled = contacts;
        let mut sim = sc
            .simulation(None)
            .expect("sim")
            .with_engine(Box::new(engine))
            .expect("upload");
        let mut best = f32::INFINITY;
        for k in 0..1200 {
            sim.step().expect("step");
            if k % 100 == 99 {
                sim.sync().expect("read-back");
                best = best.min(closest(&sim));
            }
        }
        (best, 2.0 * sim.params.contacts.radius_on(&sim.lattice))
    };
    let (with, d) = run(true, engine);
    let (without, _) = run(false, gpu().expect("adapter"));
    eprintln!(
        "stack on the GPU: closest objects {:.3} d with contacts, {:.3} d without",
        with / d,
        without / d
    );
    assert!(with > 0.8 * d, "{with} m");
    assert!(
        without < 0.5 * d,
        "without contacts the boxes should meet: {without} m"
    );
}

/// VBD positions after K steps agree within this fraction of the body's size: the same
/// sweeps in the same colour order, but the GPU solves each 3×3 system in f32 (scaled)
/// where the CPU uses f64 (measured on lavapipe: 3.3e-7 and less uncut; 6.1e-6 dropped
/// and cut).
const VBD_POSITION_TOLERANCE: f32 = 1e-5;

#[test]
fn vbd_agrees_with_the_cpu_after_k_steps() {
    let Some(_) = gpu() else { return };
    let vbd = |text: &str, name: &str| {
        let text = format!("{text}\n[solver]\nintegrator = \"vbd\"\ndt = 0.016666667\n");
        Scene::parse(&text, std::path::Path::new("vbd.toml"), name)
            .unwrap_or_else(|e| panic!("{e}"))
    };
    // A box dropped onto the floor (walls, friction, a bounce), and dropped and cut (at
    // 6 m/s in moves of 2 cm: 5 blade moves in each step of 1/60 s); the paper's soft
    // box settling on the floor; a pinned bar pulled by the grab tool.
    let dropped = vbd(
        "[object]\nsize = [0.2, 0.15, 0.1]\nstep = 0.025\norigin = [-0.1, 0.2, -0.05]\n[material]\npreset = \"soft\"",
        "dropped",
    );
    let pinned = vbd(
        "[object]\nsize = [0.25, 0.1, 0.1]\nstep = 0.025\norigin = [-0.1, 0.4, -0.05]\npin = [{ face = \"left\" }]\n[material]\npreset = \"rigid\"",
        "pinned",
    );
    let mut paper = scene("paper-soft.toml");
    paper.params.solver.integrator = sectio_core::Integrator::Vbd;
    paper.params.solver.dt = 1.0 / 60.0;
    let cut = vbd(
        "[object]\nsize = [0.25, 0.2, 0.2]\nstep = 0.025\norigin = [-0.125, 0.3, -0.1]\n[material]\npreset = \"soft\"\n[[blades]]\nname = \"k\"\npreset = \"above-diagonal\"\nwidth = 0.05\nstep = 0.02\n[[actions]]\nat = 0.4\nblade = \"k\"\ncut = 0.8\nspeed = 6.0",
        "dropped and cut",
    );
    // Each case twice from its scene (the scripted cut included), one on the GPU.
    let cases: Vec<(String, Scene, usize)> = vec![
        ("dropped".into(), dropped, 40),
        ("dropped and cut".into(), cut, 90),
        ("paper-soft at rest".into(), paper, 40),
        ("pinned, pulled".into(), pinned, 40),
    ];
    for (name, scene, steps) in cases {
        let mut cpu = scene.simulation(None).expect("sim");
        if name.starts_with("pinned") {
            let last = cpu.lattice.len() as u32 - 1;
            let target = cpu.state.pos.get(last as usize) + Vec3::new(0.0, 0.1, 0.0);
            let mass = cpu.state.mass()[last as usize];
            cpu.external = vec![ExternalForce::grab(last, target, 2000.0, mass)];
        }
        let engine = gpu().expect("adapter");
        let mut g = scene
            .simulation(None)
            .expect("sim")
            .with_engine(Box::new(engine))
            .expect("upload");
        g.external = cpu.external.clone();
        let label = format!("vbd {name}");
        step_side_by_side(&label, &mut cpu, &mut g, steps, VBD_POSITION_TOLERANCE);
        assert_eq!(cpu.state.alive, g.state.alive, "{name}: the cut differs");
        assert_eq!(cpu.totals.springs_cut, g.totals.springs_cut, "{name}");
    }
}

/// A mesh object (issue 18: `scenes/sphere-cut.toml`, a sphere voxelised with absent
/// particles around it and cells counted by their inside fractions) moves and is cut the
/// same on the GPU: positions within the tolerance, then identical masks and pieces.
#[test]
fn a_voxelised_sphere_moves_and_is_cut_the_same_on_the_gpu() {
    let Some(_) = gpu() else { return };
    let mut s = scene("sphere-cut.toml");
    assert!(s.lattice.bodies()[0].shape.is_some(), "a mesh object");
    let both = |s: &Scene| {
        let cpu = s.simulation(None).expect("sim");
        let on_gpu = s
            .simulation(None)
            .expect("sim")
            .with_engine(Box::new(gpu().expect("adapter")))
            .expect("upload");
        (cpu, on_gpu)
    };
    let (mut cpu, mut g) = both(&s);
    step_side_by_side("sphere-cut.toml", &mut cpu, &mut g, 300, POSITION_TOLERANCE);
    // Cut early, before the two engines' states drift apart in their last bits.
    s.actions[0].at = 0.0;
    let (mut cpu, mut g) = both(&s);
    let mut steps = 0;
    while cpu.stroke_in_progress() || steps < 20 {
        cpu.step().expect("cpu step");
        g.step().expect("gpu step");
        steps += 1;
        assert!(steps < 20_000, "the stroke never ended");
    }
    assert_cut_in_two_alike("sphere-cut.toml, cut", &cpu, &mut g);
}
