//! The large-step solver (`integrator = "vbd"`, `step/vbd.rs`) against the explicit one:
//! stable at dt = 1/60 s on every preset and on a material 100× stiffer than `rigid`,
//! the same static equilibrium (a cantilever's tip within 1 %), its numerical damping
//! measured, the same result on any number of threads, and everything else working
//! with it: pins, the grab pull, walls, the cut and its pieces, contacts.
//!
//! `cargo test -p sectio-core --test vbd -- --nocapture` prints the measured figures.

use sectio_core::Lattice;
use sectio_core::scene::Scene;
use sectio_core::sim::Simulation;
use sectio_core::step::{DEFAULT_GRAB_STRENGTH, ExternalForce};

fn parse(text: &str) -> Scene {
    Scene::parse(text, std::path::Path::new("vbd.toml"), "vbd")
        .unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn run(sim: &mut Simulation, seconds: f64) {
    let steps = (seconds / f64::from(sim.params.solver.dt)).ceil() as u64;
    for _ in 0..steps {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
    }
}

fn tip_layer(lattice: &Lattice) -> Vec<usize> {
    let nx = lattice.dims[0];
    (0..lattice.len())
        .filter(|&i| lattice.coords(i)[0] == nx - 1)
        .collect()
}

/// The cantilever of tests/materials.rs (L = 0.4 m, 5 cm square, E = 75 MPa, pinned at
/// x = 0, bent by its weight) with `solver` lines; returns the mean tip deflection after
/// `seconds` and its history, one value per step.
fn cantilever(
    length: f64,
    spacing: f64,
    e: f64,
    solver: &str,
    drag: f64,
    seconds: f64,
) -> (f64, Vec<f64>) {
    let text = format!(
        "[object]\nsize = [{length}, 0.05, 0.05]\nstep = {spacing}\norigin = [0.0, 0.5, 0.0]\ndensity = 1000.0\npin = [{{ face = \"left\" }}]\n[material]\nyoungs_modulus = {e}\npoisson_ratio = 0.25\n[world]\nroom = {{ min = [-2.0, 0.0, -2.0], max = [2.0, 2.0, 2.0] }}\nrestitution = 0.0\ndrag = {drag}\n[solver]\n{solver}\n"
    );
    let s = parse(&text);
    let lattice = s.lattice.clone();
    let tip = tip_layer(&lattice);
    let mut sim = s.simulation(None).expect("pool");
    let steps = (seconds / f64::from(sim.params.solver.dt)).ceil() as u64;
    let mut history = Vec::new();
    let deflection = |sim: &Simulation| {
        tip.iter()
            .map(|&i| f64::from(lattice.rest_position(i).y - sim.state.pos.get(i).y))
            .sum::<f64>()
            / tip.len() as f64
    };
    for _ in 0..steps {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        history.push(deflection(&sim));
    }
    (deflection(&sim), history)
}

/// The first bending mode's angular frequency of the cantilever, ω = 1.875²·√(EI/(ρA·L⁴)).
fn bending_omega(length: f64, e: f64) -> f64 {
    let side: f64 = 0.05;
    1.875f64.powi(2) * (e * side.powi(4) / 12.0 / (1000.0 * side * side * length.powi(4))).sqrt()
}

/// Air drag per particle that damps the first bending mode about critically (p = 1.25 cm).
fn critical_drag(omega: f64) -> f64 {
    2.0 * omega * 1000.0 * 0.0125f64.powi(3)
}

const VBD_60: &str = "integrator = \"vbd\"\ndt = 0.016666667";

#[test]
fn with_a_small_step_vbd_follows_the_explicit_step() {
    // Implicit and explicit Euler agree to O(h); at h = 2e-5 s the histories of a stiff
    // cantilever (E = 10 MPa) falling from straight agree within 1 %.
    let (_, explicit) = cantilever(0.4, 0.0125, 1e7, "dt = 2e-5", 0.0, 0.06);
    let (_, vbd) = cantilever(
        0.4,
        0.0125,
        1e7,
        "integrator = \"vbd\"\ndt = 2e-5",
        0.0,
        0.06,
    );
    for k in [499, 999, 1999, 2999] {
        let error = vbd[k] / explicit[k] - 1.0;
        println!(
            "step {}: explicit {:.6e} m, vbd {:.6e} m ({:+.3} %)",
            k + 1,
            explicit[k],
            vbd[k],
            100.0 * error
        );
        assert!(
            error.abs() < 0.01,
            "step {k}: {} against {}",
            vbd[k],
            explicit[k]
        );
    }
}

#[test]
fn at_a_60th_of_a_second_the_cantilever_rests_where_the_explicit_one_does() {
    // The rigid preset's E, and 10× it with the default sweeps and with 20; the same
    // beam, damped about critically by the air in both.
    for (e, iterations, tolerance) in [(8e5, None, 0.01), (8e6, None, 0.03), (8e6, Some(20), 0.03)]
    {
        let (length, omega) = (0.2, bending_omega(0.2, 8e5f64.max(e)));
        let drag = critical_drag(omega);
        let (explicit, _) = cantilever(length, 0.0125, e, "dt = \"auto\"", drag, 24.0 / omega);
        let solver = match iterations {
            None => VBD_60.to_string(),
            Some(k) => format!("{VBD_60}\niterations = {k}"),
        };
        let (vbd, _) = cantilever(length, 0.0125, e, &solver, drag, 20.0);
        let error = vbd / explicit - 1.0;
        println!(
            "cantilever E = {e:.0e} Pa, vbd at 1/60 s, {} iterations: tip {vbd:.5e} m, explicit {explicit:.5e} m ({:+.2} %)",
            iterations.unwrap_or(sectio_core::params::DEFAULT_VBD_ITERATIONS),
            100.0 * error
        );
        assert!(error.abs() < tolerance, "E {e}: {vbd} against {explicit}");
    }
}

#[test]
fn the_numerical_damping_of_a_free_vibration_is_measured() {
    // The rigid cantilever released straight, no air: the tip swings about its rest, and
    // the largest swing in the second period over the first measures what a period keeps.
    let (length, e) = (0.2, 8e5);
    let omega = bending_omega(length, e);
    let period = std::f64::consts::TAU / omega;
    let (rest, _) = cantilever(
        length,
        0.0125,
        e,
        "dt = \"auto\"",
        critical_drag(omega),
        24.0 / omega,
    );
    for (solver, dt) in [("dt = 1e-4", 1e-4), (VBD_60, 1.0 / 60.0)] {
        let (_, h) = cantilever(length, 0.0125, e, solver, 0.0, 3.0 * period);
        let per = (period / dt).round() as usize;
        let swing = |k: std::ops::Range<usize>| {
            h[k].iter().map(|v| (v - rest).abs()).fold(0.0f64, f64::max)
        };
        let kept = swing(per..2 * per) / swing(0..per);
        println!(
            "free vibration ({solver:?}): period {period:.3} s ({per} steps), amplitude kept per period {kept:.3}"
        );
        assert!(kept < 1.0, "{solver}: the vibration grows ({kept})");
    }
}

/// A box dropped 0.3 m onto the floor, cut at 0.4 s, then left to rest, at 1/60 s.
fn drop_and_cut(material: &str, threads: Option<usize>, seconds: f64) -> Simulation {
    drop_and_cut_with(material, VBD_60, threads, seconds)
}

fn drop_and_cut_with(
    material: &str,
    solver: &str,
    threads: Option<usize>,
    seconds: f64,
) -> Simulation {
    let text = format!(
        "[object]\nsize = [0.25, 0.2, 0.2]\nstep = 0.025\norigin = [-0.125, 0.3, -0.1]\n[material]\n{material}\n[solver]\n{solver}\n[[blades]]\nname = \"k\"\npreset = \"above-diagonal\"\nwidth = 0.05\nstep = 0.02\n[[actions]]\nat = 0.4\nblade = \"k\"\ncut = 0.8\n"
    );
    let mut sim = parse(&text).simulation(threads).expect("pool");
    run(&mut sim, seconds);
    sim
}

#[test]
fn every_preset_and_a_material_100x_rigid_are_stable_at_a_60th_of_a_second() {
    let presets = [
        "preset = \"rigid\"",
        "preset = \"soft\"",
        "preset = \"very-soft\"",
        "youngs_modulus = 8e7",
    ];
    for material in presets {
        let sim = drop_and_cut(material, None, 3.0);
        let (lo, hi) = sim.state.pos.bounds().expect("particles");
        let explicit = drop_and_cut_with(material, "dt = \"auto\"", None, 3.0);
        println!(
            "{material}: {} steps, {} springs cut, max speed at 3 s {:.3} m/s (explicit {:.3}, {} cut), height {:.3} m, ke {:.3e} (explicit {:.3e})",
            sim.state.steps,
            sim.totals.springs_cut,
            sim.state.max_speed(),
            explicit.state.max_speed(),
            explicit.totals.springs_cut,
            hi.y - lo.y,
            sim.state.kinetic_energy(),
            explicit.state.kinetic_energy()
        );
        assert!(sim.state.is_finite(), "{material}");
        assert!(sim.totals.springs_cut > 0, "{material}: nothing cut");
        assert!(
            sim.state.max_speed() < 0.5,
            "{material}: still moving at 3 s"
        );
        assert!(hi.y - lo.y > 0.02, "{material}: flattened");
    }
}

/// A soft box resting on the floor, pushed along x at `speed`, run `seconds` under
/// `solver`: how far its centre of mass slid and its fastest particle at the end.
fn slide(solver: &str, speed: f32, seconds: f64) -> (f64, f64) {
    let text = format!(
        "[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\norigin = [-0.3, 0.0, -0.05]\n[material]\npreset = \"soft\"\n[world]\nfriction = 0.5\n[solver]\n{solver}\n"
    );
    let mut sim = parse(&text).simulation(None).expect("pool");
    run(&mut sim, 0.5); // settle on the floor
    let centre = |sim: &Simulation| {
        sim.state.pos.x.iter().map(|&x| f64::from(x)).sum::<f64>() / sim.state.len() as f64
    };
    let start = centre(&sim);
    for v in &mut sim.state.vel.x {
        *v += speed;
    }
    sim.state_changed().expect("state");
    run(&mut sim, seconds);
    (centre(&sim) - start, sim.state.max_speed())
}

#[test]
fn a_box_pushed_along_the_floor_slides_and_stops() {
    // Coulomb friction μ = 0.5 stops a box sliding at 1 m/s after v²/(2μg) ≈ 0.10 m. The
    // floor's friction reaches the bulk through the springs, which unconverged sweeps
    // carry only in part: at 1/60 s the box slides further with 10 sweeps than with 50,
    // and with 50 it comes near the explicit step.
    let (explicit, explicit_speed) = slide("dt = \"auto\"", 1.0, 2.0);
    let (ten, ten_speed) = slide(VBD_60, 1.0, 2.0);
    let (fifty, fifty_speed) = slide(&format!("{VBD_60}\niterations = 50"), 1.0, 2.0);
    println!(
        "slide at 1 m/s, μ = 0.5, 2 s: explicit {explicit:.4} m (then {explicit_speed:.4} m/s), vbd 10 sweeps {ten:.4} m ({ten_speed:.4} m/s), 50 sweeps {fifty:.4} m ({fifty_speed:.4} m/s); Coulomb 0.102 m"
    );
    for (name, speed) in [
        ("explicit", explicit_speed),
        ("10", ten_speed),
        ("50", fifty_speed),
    ] {
        assert!(speed < 0.05, "{name}: still sliding at {speed} m/s");
    }
    assert!(
        fifty < ten,
        "more sweeps, no less sliding: {fifty} against {ten}"
    );
    assert!(
        (fifty / explicit - 1.0).abs() < 0.6,
        "50 sweeps slid {fifty} m, explicit {explicit} m"
    );
}

#[test]
fn vbd_gives_the_same_state_on_any_number_of_threads() {
    let one = drop_and_cut("preset = \"soft\"", Some(1), 1.0);
    let three = drop_and_cut("preset = \"soft\"", Some(3), 1.0);
    assert!(one.totals.springs_cut > 0);
    assert_eq!(one.state.alive, three.state.alive);
    for (a, b) in [
        (&one.state.pos, &three.state.pos),
        (&one.state.vel, &three.state.vel),
    ] {
        assert!(
            a.x.iter()
                .zip(&b.x)
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
        assert!(
            a.y.iter()
                .zip(&b.y)
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
        assert!(
            a.z.iter()
                .zip(&b.z)
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
    }
}

#[test]
fn pins_hold_and_the_grab_pull_is_stable_at_a_60th_of_a_second() {
    let text = format!(
        "[object]\nsize = [0.2, 0.1, 0.1]\nstep = 0.025\norigin = [-0.1, 0.3, -0.05]\npin = [{{ face = \"left\" }}]\n[material]\npreset = \"soft\"\n[world]\ngravity = [0.0, 0.0, 0.0]\n[solver]\n{VBD_60}\n"
    );
    let s = parse(&text);
    let lattice = s.lattice.clone();
    let mut sim = s.simulation(None).expect("pool");
    let pinned: Vec<usize> = (0..lattice.len())
        .filter(|&i| sim.state.is_pinned(i))
        .collect();
    assert!(!pinned.is_empty());
    let corner = lattice.index([lattice.dims[0] - 1, lattice.dims[1] - 1, 0]);
    let target = lattice.rest_position(corner) + glam::Vec3::new(0.05, 0.1, 0.0);
    let mass = sim.state.mass()[corner];
    // A pull 500 times the viewer's default: k·h²/m ≈ 280, far past any explicit step.
    let strength = 500.0 * DEFAULT_GRAB_STRENGTH;
    sim.external = vec![ExternalForce::grab(corner as u32, target, strength, mass)];
    run(&mut sim, 2.0);
    for &i in &pinned {
        assert_eq!(
            sim.state.pos.get(i),
            lattice.rest_position(i),
            "pinned particle {i} moved"
        );
    }
    let reached = sim.state.pos.get(corner);
    let before = lattice.rest_position(corner).distance(target);
    println!(
        "grab at 1/60 s: the corner is {:.4} m from its target (was {before:.4} m)",
        reached.distance(target)
    );
    assert!(sim.state.is_finite());
    assert!(
        reached.distance(target) < 0.5 * before,
        "the pull did not pull: {reached}"
    );
}

#[test]
fn vbd_has_no_step_bound_and_its_sweeps_are_checked() {
    // The explicit schemes' stability estimate does not bound VBD; auto dt is one frame.
    let s = parse(
        "[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\n[solver]\nintegrator = \"vbd\"\ndt = \"auto\"\n",
    );
    assert_eq!(s.params.solver.dt, sectio_core::params::VBD_AUTO_DT);
    assert!(s.params.inside_stability_estimate(&s.lattice));
    let bad = Scene::parse("[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\n[solver]\nintegrator = \"vbd\"\niterations = 0\n", std::path::Path::new("bad.toml"), "bad")
        .expect_err("0 sweeps");
    assert!(bad.to_string().contains("solver.iterations"), "{bad}");
}
