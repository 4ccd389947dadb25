//! Particle contacts and several objects per scene (issue 13): a stack of boxes comes to
//! rest without interpenetrating, cut halves never pass through each other, a very soft
//! body does not pass through itself, contacts add no energy and conserve momentum, and
//! the whole thing is bit-identical on 1 and 2 threads.
//!
//! `cargo test -p sectio-core --test contacts -- --nocapture` prints the figures.

use std::path::{Path, PathBuf};

use glam::{DVec3, IVec3, Vec3};
use sectio_core::contact::rest_neighbours;
use sectio_core::pieces::NO_PIECE;
use sectio_core::scene::Scene;
use sectio_core::sim::Simulation;

fn scenes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes")
}

fn load(name: &str) -> Scene {
    Scene::load(&scenes_dir().join(format!("{name}.toml"))).unwrap_or_else(|e| panic!("{e}"))
}

fn parse(text: &str) -> Scene {
    Scene::parse(text, Path::new("test.toml"), "test").unwrap_or_else(|e| panic!("{e}"))
}

/// The closest two particles that belong to different pieces (objects are pieces of
/// their own) [m], over every pair (the scenes here are small).
fn closest_between_pieces(sim: &mut Simulation) -> f32 {
    // The engine may hold the positions (a packed CPU copy, the GPU): read them back.
    sim.sync().expect("sync");
    let s = &sim.state;
    let live: Vec<usize> = (0..s.len()).filter(|&i| s.piece[i] != NO_PIECE).collect();
    let mut best = f32::INFINITY;
    for (k, &i) in live.iter().enumerate() {
        let xi = s.pos.get(i);
        for &j in &live[k + 1..] {
            if s.piece[i] != s.piece[j] {
                best = best.min(xi.distance(s.pos.get(j)));
            }
        }
    }
    best
}

/// The closest two particles of one piece that are not lattice neighbours at rest, in
/// units of their body's spacing.
fn closest_within_a_piece(sim: &Simulation) -> f32 {
    let (s, l) = (&sim.state, &sim.lattice);
    let live: Vec<usize> = (0..s.len()).filter(|&i| s.piece[i] != NO_PIECE).collect();
    let mut best = f32::INFINITY;
    for (k, &i) in live.iter().enumerate() {
        let (body, ci) = l.body_coords(i).expect("present");
        let p = l.bodies()[body].spacing;
        let ci = IVec3::from_array(ci.map(|v| v as i32));
        for &j in &live[k + 1..] {
            if s.piece[i] != s.piece[j] {
                continue;
            }
            let (_, cj) = l.body_coords(j).expect("present");
            if rest_neighbours(IVec3::from_array(cj.map(|v| v as i32)) - ci) {
                continue;
            }
            best = best.min(s.pos.get(i).distance(s.pos.get(j)) / p);
        }
    }
    best
}

/// Potential energy of the bodies' weight above the floor [J].
fn potential_energy(sim: &mut Simulation) -> f64 {
    sim.sync().expect("sync");
    let s = &sim.state;
    let g = f64::from(-sim.params.world.gravity.y);
    let floor = f64::from(sim.params.world.room.min.y);
    (0..s.len())
        .map(|i| f64::from(s.mass()[i]) * g * (f64::from(s.pos.get(i).y) - floor))
        .sum()
}

#[test]
fn the_stack_scene_lists_its_objects_and_keeps_them_apart() {
    let scene = load("stack");
    assert_eq!(scene.lattice.bodies().len(), 3);
    let names: Vec<&str> = scene.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["base", "middle", "top"]);
    let mut sim = scene.simulation(Some(2)).expect("pool");
    assert_eq!(sim.pieces().len(), 3, "each object is a piece");
    let d = 2.0 * sim.params.contacts.radius_on(&sim.lattice);
    let start = potential_energy(&mut sim);
    let mut closest = f32::INFINITY;
    let steps = (1.4 / sim.params.solver.dt) as usize;
    for k in 0..steps {
        sim.step().expect("stable");
        if k % 10 == 0 {
            closest = closest.min(closest_between_pieces(&mut sim));
        }
    }
    let settled = potential_energy(&mut sim);
    let fall = start - settled;
    let kinetic = sim.state.kinetic_energy();
    println!(
        "stack: closest particles of different objects {:.4} of the contact distance {d} m; potential energy lost {fall:.4} J; kinetic energy at 1.4 s {kinetic:.3e} J ({:.2e} of the drop's)",
        closest / d,
        kinetic / fall
    );
    assert!(fall > 0.0);
    assert!(
        closest > 0.8 * d,
        "objects came within {closest} m (d = {d} m)"
    );
    assert!(
        kinetic < 1e-6 * fall,
        "the stack still moves: {kinetic} J of {fall} J"
    );
}

/// Cut a paper box after it settled; the halves never come closer than 0.8·d, and no two
/// particles of a piece that are not neighbours at rest come closer than `within` p.
fn cut_after_settling(name: &str, within: f32) {
    let mut scene = load(name);
    scene.output.duration = None;
    let mut sim = scene.simulation(Some(2)).expect("pool");
    let d = 2.0 * sim.params.contacts.radius_on(&sim.lattice);
    let (mut apart, mut inside) = (f32::INFINITY, f32::INFINITY);
    let steps = (2.5 / sim.params.solver.dt) as usize;
    for k in 0..steps {
        sim.step().expect("stable");
        if k % 50 == 0 {
            inside = inside.min(closest_within_a_piece(&sim));
            if sim.pieces().len() > 1 {
                apart = apart.min(closest_between_pieces(&mut sim));
            }
        }
    }
    println!(
        "{name}: {} pieces; halves at least {:.3} d apart; non-neighbours of a piece at least {inside:.3} p apart",
        sim.pieces().len(),
        apart / d
    );
    assert!(sim.pieces().len() >= 2, "{name} was not cut through");
    assert!(apart > 0.8 * d, "{name}: the halves came within {apart} m");
    assert!(
        inside > within,
        "{name}: a piece folded into itself ({inside} p)"
    );
}

#[test]
fn the_halves_of_a_cut_soft_box_never_interpenetrate() {
    cut_after_settling("paper-soft", 0.5);
}

#[test]
fn a_very_soft_box_does_not_pass_through_itself() {
    cut_after_settling("paper-very-soft", 0.5);
}

const TWO_BOXES: &str = r#"
[[objects]]
name = "floor box"
size = [0.2, 0.1, 0.2]
step = 0.025
origin = [-0.1, 0.0, -0.1]
material = { preset = "rigid" }

[[objects]]
name = "falling box"
size = [0.1, 0.05, 0.1]
step = 0.025
origin = [-0.05, HEIGHT, -0.05]
material = { preset = "soft" }

[world]
drag = 0.0
friction = 0.5
room = { min = [-0.5, 0.0, -0.5], max = [0.5, 0.8, 0.5] }

[solver]
dt = "auto"
"#;

#[test]
fn a_box_resting_on_another_keeps_its_energy_bounded() {
    let mut sim = parse(&TWO_BOXES.replace("HEIGHT", "0.13"))
        .simulation(Some(2))
        .expect("pool");
    let start = potential_energy(&mut sim);
    let mut largest = 0.0f64;
    let steps = (2.0 / sim.params.solver.dt) as usize;
    for k in 0..steps {
        sim.step().expect("stable");
        if k > steps / 2 {
            sim.sync().expect("sync");
            largest = largest.max(sim.state.kinetic_energy());
        }
    }
    let lost = start - potential_energy(&mut sim);
    println!(
        "resting box: potential energy lost settling {lost:.4} J; largest kinetic energy in the second second {largest:.3e} J"
    );
    // Resting, nothing pumps energy in: the kinetic energy stays a tiny fraction of what
    // the settling released.
    assert!(lost > 0.0);
    assert!(largest < 1e-6 * lost, "{largest} J");
}

#[test]
fn a_fall_onto_a_box_conserves_momentum_through_the_impact() {
    let mut scene = parse(&TWO_BOXES.replace("HEIGHT", "0.5"));
    // No gravity after the release: the box flies at the other with its own speed, so
    // the only forces between the two bodies are the contacts (the walls are not
    // touched: the floor box floats too).
    scene.params.world.gravity = Vec3::ZERO;
    let mut sim = scene.simulation(Some(2)).expect("pool");
    let falling = sim.lattice.bodies()[1].slabs.clone();
    let slab = sim.lattice.dims[1] * sim.lattice.dims[2];
    let lift = 0.3;
    for i in falling.start * slab..falling.end * slab {
        if !sim.state.is_absent(i) {
            sim.state.vel.set(i, Vec3::new(0.0, -1.0, 0.0));
        }
    }
    // The floor box floats a little above the floor, so that no wall takes part.
    for i in 0..falling.start * slab {
        if !sim.state.is_absent(i) {
            let p = sim.state.pos.get(i);
            sim.state.pos.set(i, p + Vec3::new(0.0, lift, 0.0));
        }
    }
    sim.state_changed().expect("cpu");
    let momentum = |sim: &mut Simulation| -> DVec3 {
        sim.sync().expect("sync");
        sim.state.momentum()
    };
    let before = momentum(&mut sim);
    let mut touched = false;
    // Contact at 0.1 s; the floor box, pushed down at a ninth of the speed, stays above
    // the floor.
    let steps = (0.25 / sim.params.solver.dt) as usize;
    for _ in 0..steps {
        sim.step().expect("stable");
        touched |= closest_between_pieces(&mut sim)
            < 1.01 * 2.0 * sim.params.contacts.radius_on(&sim.lattice);
    }
    let after = momentum(&mut sim);
    let error = (after - before).length() / before.length();
    println!("impact: momentum before {before:?}, after {after:?}: relative change {error:.2e}");
    assert!(touched, "the boxes never met");
    assert!(error < 1e-3, "momentum changed by {error}");
}

#[test]
fn a_stack_with_contacts_is_bit_identical_on_one_and_two_threads() {
    let scene = load("stack");
    let run = |threads| {
        let mut sim = scene.simulation(Some(threads)).expect("pool");
        for _ in 0..600 {
            sim.step().expect("stable");
        }
        sim.sync().expect("sync");
        (
            sim.state.pos.x.clone(),
            sim.state.pos.y.clone(),
            sim.state.vel.z.clone(),
        )
    };
    assert!(run(1) == run(2), "one and two threads differ");
}

const TWO: &str = r#"
[[objects]]
name = "a"
size = [0.1, 0.1, 0.1]
step = 0.025
origin = [-0.2, 0.0, -0.05]
mass = 2.0

[[objects]]
name = "b"
size = [0.2, 0.05, 0.1]
step = 0.05
origin = [0.0, 0.0, -0.05]
density = 500.0
material = { youngs_modulus = 2e5 }
pin = [{ face = "bottom" }]
"#;

fn refused(text: &str, field: &str, words: &[&str]) {
    let e = Scene::parse(text, Path::new("t.toml"), "t").expect_err(field);
    let msg = e.to_string();
    assert_eq!(e.field, field, "{msg}");
    for w in words {
        assert!(msg.contains(w), "{msg:?} should say {w:?}");
    }
}

#[test]
fn several_objects_keep_their_own_box_mass_material_and_pins() {
    let scene = parse(TWO);
    let l = &scene.lattice;
    assert_eq!(l.bodies().len(), 2);
    assert_eq!(l.bodies()[0].dims, [5, 5, 5]);
    assert_eq!(l.bodies()[1].dims, [5, 2, 3]);
    assert_eq!(l.present(), 125 + 30);
    let state = scene.initial_state();
    let mass_of = |k: usize| -> f64 {
        (0..state.len())
            .filter(|&i| l.body_coords(i).is_some_and(|(b, _)| b == k))
            .map(|i| f64::from(state.mass()[i]))
            .sum()
    };
    assert!((mass_of(0) - 2.0).abs() < 1e-5, "{}", mass_of(0));
    assert!((mass_of(1) - 500.0 * 0.2 * 0.05 * 0.1).abs() < 1e-5);
    // Body 1 has its own, softer material at its own spacing.
    let e1 = l.body_params(1, &scene.params).material.elastic(0.05);
    assert!((e1.youngs_modulus / 2e5 - 1.0).abs() < 1e-4, "{e1:?}");
    let e0 = scene.params.material.elastic(0.025);
    assert!(
        (e0.youngs_modulus / 8e4 - 1.0).abs() < 1e-4,
        "the scene's soft: {e0:?}"
    );
    // The pins are body 1's bottom face, 5 × 3 particles; no spring joins the bodies.
    assert_eq!(scene.pinned.len(), 15);
    assert!(
        scene
            .pinned
            .iter()
            .all(|&i| l.body_coords(i).is_some_and(|(b, c)| b == 1 && c[1] == 0))
    );
    for i in 0..l.len() {
        for b in 0..sectio_core::lattice::BITS {
            if let Some(j) = l.neighbour(i, b) {
                assert_eq!(l.body_coords(i).map(|c| c.0), l.body_coords(j).map(|c| c.0));
            }
        }
    }
    // Absent places have no mass, no springs and no piece.
    let mut sim = scene.simulation(Some(1)).expect("pool");
    assert_eq!(sim.pieces().len(), 2);
    for i in 0..l.len() {
        if l.is_absent(i) {
            assert_eq!(sim.state.alive[i], 0);
            assert_eq!(sim.state.mass()[i], 0.0);
            assert_eq!(sim.state.piece[i], NO_PIECE);
        }
    }
    let before: Vec<Vec3> = (0..l.len())
        .filter(|&i| l.is_absent(i))
        .map(|i| sim.state.pos.get(i))
        .collect();
    for _ in 0..50 {
        sim.step().expect("stable");
    }
    sim.sync().expect("sync");
    let after: Vec<Vec3> = (0..l.len())
        .filter(|&i| l.is_absent(i))
        .map(|i| sim.state.pos.get(i))
        .collect();
    assert_eq!(before, after, "absent places never move");
}

#[test]
fn bad_object_lists_get_clear_errors() {
    refused(
        &format!("[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.05\n{TWO}"),
        "objects",
        &["not both"],
    );
    refused("[solver]\ndt = 1e-4\n", "object", &["[[objects]]"]);
    refused(
        &TWO.replace("origin = [0.0, 0.0, -0.05]\n", ""),
        "objects[1]",
        &["origin is required"],
    );
    refused(
        &TWO.replace("origin = [0.0, 0.0, -0.05]", "origin = [-0.15, 0.0, -0.05]"),
        "objects[1].origin",
        &["overlaps objects[0]", "contact distance"],
    );
    refused(
        &TWO.replace("origin = [0.0, 0.0, -0.05]", "origin = [-0.09, 0.0, -0.05]"),
        "objects[1].origin",
        &["only 0.01 m from objects[0]"],
    );
    refused(
        &TWO.replace("youngs_modulus = 2e5", "preset = \"jelly\""),
        "objects[1].material.preset",
        &["jelly", "rigid"],
    );
    refused(
        &TWO.replace("density = 500.0", "density = 500.0\nmass = 3.0"),
        "objects[1].mass",
        &["not both"],
    );
    refused(
        &format!("{TWO}\n[contacts]\nradius = 0.03\n"),
        "contacts.radius",
        &["0.03", "√3"],
    );
    refused(
        &format!("{TWO}\n[contacts]\nradius = \"big\"\n"),
        "contacts.radius",
        &["\"big\"", "auto"],
    );
    let nine: String = (0..9)
        .map(|k| {
            format!(
                "[[objects]]\nsize = [0.05, 0.05, 0.05]\nstep = 0.05\norigin = [{}, 0.0, 0.0]\n",
                -0.45 + 0.1 * k as f64
            )
        })
        .collect();
    refused(&nine, "objects[8]", &["at most 8"]);
    // Overlapping objects are fine when nothing collides.
    let apart = TWO.replace("origin = [0.0, 0.0, -0.05]", "origin = [-0.15, 0.0, -0.05]");
    parse(&format!("{apart}\n[contacts]\nenabled = false\n"));
}

/// A compliant contact is a damped spring: a box resting on another sinks into it by
/// about its weight times the compliance (shared among the particles that carry it),
/// and comes to rest.
#[test]
fn a_compliant_contact_gives_way_and_settles() {
    let run = |compliance: f32, damping: f32| {
        let mut scene = parse(&TWO_BOXES.replace("HEIGHT", "0.13"));
        scene.params.contacts.compliance = compliance;
        scene.params.contacts.damping = damping;
        let mut sim = scene.simulation(Some(2)).expect("pool");
        let start = potential_energy(&mut sim);
        let steps = (2.0 / sim.params.solver.dt) as usize;
        let mut late = 0.0f64;
        for k in 0..steps {
            sim.step().expect("stable");
            if k > 3 * steps / 4 {
                sim.sync().expect("sync");
                late = late.max(sim.state.kinetic_energy());
            }
        }
        let d = 2.0 * sim.params.contacts.radius_on(&sim.lattice);
        (
            closest_between_pieces(&mut sim) / d,
            late / (start - potential_energy(&mut sim)),
        )
    };
    let (rigid_gap, rigid_ke) = run(0.0, 0.0);
    let (soft_gap, soft_ke) = run(5e-3, 1.0);
    println!(
        "compliant contact: closest objects {soft_gap:.3} d (rigid {rigid_gap:.3} d); kinetic energy in the last half second {soft_ke:.2e} of the settling energy (rigid {rigid_ke:.2e})"
    );
    assert!(soft_gap < rigid_gap - 0.02, "a compliant contact gives way");
    assert!(soft_gap > 0.5, "but holds");
    assert!(soft_ke < 1e-4, "and settles: {soft_ke}");
}

/// Contacts switched off while things move, then on again (the viewer's checkbox), find
/// the pairs that came close meanwhile: the partner lists are not kept across the gap
/// (the boxes start 0.1 m apart, farther than the lists reach).
#[test]
fn contacts_switched_back_on_see_what_moved_meanwhile() {
    let mut sim = parse(&TWO_BOXES.replace("HEIGHT", "0.2"))
        .simulation(Some(2))
        .expect("pool");
    let d = 2.0 * sim.params.contacts.radius_on(&sim.lattice);
    for _ in 0..20 {
        sim.step().expect("stable");
    }
    sim.params.contacts.enabled = false;
    while closest_between_pieces(&mut sim) > 0.95 * d {
        sim.step().expect("stable");
    }
    sim.params.contacts.enabled = true;
    let mut closest = f32::INFINITY;
    for k in 0..(0.5 / sim.params.solver.dt) as usize {
        sim.step().expect("stable");
        if k % 10 == 0 {
            closest = closest.min(closest_between_pieces(&mut sim));
        }
    }
    assert!(
        closest > 0.8 * d,
        "the boxes came within {closest} m (d = {d} m)"
    );
}
