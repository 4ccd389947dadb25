//! The material against continuum mechanics, measured on the simulated lattice: a bar in
//! uniaxial tension gives back the E and ν it was given, a hanging bar stretches by
//! ρ·g·L²/(2E), a cantilever bends as Timoshenko's beam theory says (closer as p is
//! refined), and a body weighs ρ·V. Each static case is reached by running the real step
//! with air drag until the motion has died out.
//!
//! `cargo test -p sectio-core --test materials -- --nocapture` prints the measured
//! figures (the README's tables come from there).

use glam::Vec3;
use sectio_core::scene::Scene;
use sectio_core::sim::Simulation;
use sectio_core::step::ExternalForce;
use sectio_core::{Lattice, MaterialPreset};

/// A scene with one box: `object` and `material` are TOML lines of those tables.
fn scene(object: &str, material: &str, world: &str) -> Scene {
    let text = format!(
        "[object]\n{object}\n[material]\n{material}\n[world]\nroom = {{ min = [-2.0, 0.0, -2.0], max = [2.0, 2.0, 2.0] }}\nrestitution = 0.0\n{world}\n[solver]\ndt = \"auto\"\n"
    );
    Scene::parse(&text, std::path::Path::new("materials.toml"), "materials")
        .unwrap_or_else(|e| panic!("{e}\n{text}"))
}

/// Air drag per particle that damps a mode of angular frequency `omega` about
/// critically, for particles of interior mass `m`.
fn drag_for(omega: f64, m: f32) -> f64 {
    2.0 * omega * f64::from(m)
}

fn run(sim: &mut Simulation, seconds: f64) {
    let steps = (seconds / f64::from(sim.params.solver.dt)).ceil() as u64;
    for _ in 0..steps {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
    }
}

/// Mean of `f` over the particles whose rest coordinate on `axis` is `index`.
fn mean_over_layer(lattice: &Lattice, axis: usize, index: usize, f: impl Fn(usize) -> f64) -> f64 {
    let layer: Vec<usize> = (0..lattice.len())
        .filter(|&i| lattice.coords(i)[axis] == index)
        .collect();
    layer.iter().map(|&i| f(i)).sum::<f64>() / layer.len() as f64
}

/// Pull the x = L face of a bar pinned at x = 0 with traction `sigma` and measure E and ν
/// in its middle third (away from the clamp and the load).
fn tension(spacing: f64, e: f64, nu: f64) -> (f64, f64) {
    let (length, width) = (0.6f64, 0.1f64);
    let s = scene(
        &format!(
            "size = [{length}, {width}, {width}]\nstep = {spacing}\norigin = [0.0, 0.5, 0.0]\npin = [{{ face = \"left\" }}]"
        ),
        &format!("youngs_modulus = {e}\npoisson_ratio = {nu}"),
        // The slowest axial mode, ω = π/(2L)·√(E/ρ), damped about critically.
        &format!(
            "gravity = [0.0, 0.0, 0.0]\ndrag = {}",
            drag_for(
                std::f64::consts::PI / (2.0 * length) * (e / 1000.0).sqrt(),
                (1000.0 * spacing.powi(3)) as f32
            )
        ),
    );
    let lattice = s.lattice.clone();
    let mut sim = s.simulation(None).expect("pool");
    let strain = 1e-3;
    let sigma = e * strain;
    // Each particle of the loaded face carries the traction over its share of the face.
    let [nx, ny, nz] = lattice.dims;
    let p = f64::from(lattice.spacing);
    sim.external = (0..lattice.len())
        .filter(|&i| lattice.coords(i)[0] == nx - 1)
        .map(|i| {
            let [_, iy, iz] = lattice.coords(i);
            let area = p
                * p
                * f64::from(sectio_core::lattice::axis_cover(iy, ny))
                * f64::from(sectio_core::lattice::axis_cover(iz, nz));
            ExternalForce::constant(i as u32, Vec3::new((sigma * area) as f32, 0.0, 0.0))
        })
        .collect();
    run(&mut sim, 1.5);
    let rest = |i: usize| lattice.rest_position(i).as_dvec3();
    let pos = |i: usize| sim.state.pos.get(i).as_dvec3();
    let (a, b) = (nx / 3, 2 * nx / 3);
    let u = |layer: usize| mean_over_layer(&lattice, 0, layer, |i| pos(i).x - rest(i).x);
    let axial = (u(b) - u(a)) / ((b - a) as f64 * p);
    // The width in y of the middle cross-section, from its two faces.
    let mid = nx / 2;
    let width_now = |axis: usize, n: usize| {
        let face = |k: usize| {
            let list: Vec<usize> = (0..lattice.len())
                .filter(|&i| lattice.coords(i)[0] == mid && lattice.coords(i)[axis] == k)
                .collect();
            list.iter().map(|&i| pos(i)[axis]).sum::<f64>() / list.len() as f64
        };
        face(n - 1) - face(0)
    };
    let lateral = (width_now(1, ny) / width - 1.0 + width_now(2, nz) / width - 1.0) / 2.0;
    (sigma / axial, -lateral / axial)
}

#[test]
fn uniaxial_tension_gives_back_the_requested_modulus_and_poisson_ratio() {
    for spacing in [0.025, 0.0125] {
        for nu in [0.1, 0.25, 0.3] {
            let e = 1e5;
            let (e_measured, nu_measured) = tension(spacing, e, nu);
            println!(
                "tension p = {spacing} m, E = {e:e} Pa, ν = {nu}: measured E = {e_measured:.5e} Pa ({:+.3} %), ν = {nu_measured:.4}",
                100.0 * (e_measured / e - 1.0)
            );
            assert!(
                (e_measured / e - 1.0).abs() < 0.02,
                "p = {spacing}, ν = {nu}: E {e_measured} against {e}"
            );
            assert!(
                (nu_measured - nu).abs() < 0.02,
                "p = {spacing}: ν {nu_measured} against {nu}"
            );
        }
    }
}

#[test]
fn a_bar_hanging_from_its_top_face_stretches_by_rho_g_l2_over_2e() {
    let (length, width, spacing, e) = (0.5f64, 0.1f64, 0.025f64, 1e6f64);
    let rho = 1000.0f64;
    let g = 9.81f64;
    // The slowest axial mode of a bar fixed at one end: ω = π/(2L)·√(E/ρ).
    let omega = std::f64::consts::PI / (2.0 * length) * (e / rho).sqrt();
    let s = scene(
        &format!(
            "size = [{width}, {length}, {width}]\nstep = {spacing}\norigin = [0.0, 0.5, 0.0]\ndensity = {rho}\npin = [{{ face = \"top\" }}]"
        ),
        &format!("youngs_modulus = {e}"),
        &format!(
            "gravity = [0.0, -{g}, 0.0]\ndrag = {}",
            drag_for(omega, (rho * spacing.powi(3)) as f32)
        ),
    );
    let lattice = s.lattice.clone();
    let mut sim = s.simulation(None).expect("pool");
    run(&mut sim, 1.0);
    let bottom = mean_over_layer(&lattice, 1, 0, |i| {
        f64::from(lattice.rest_position(i).y - sim.state.pos.get(i).y)
    });
    let expected = rho * g * length * length / (2.0 * e);
    println!(
        "hanging bar 4 × 4 cells across: stretch {bottom:.6e} m, ρgL²/(2E) = {expected:.6e} m ({:+.2} %)",
        100.0 * (bottom / expected - 1.0)
    );
    assert!(
        (bottom / expected - 1.0).abs() < 0.05,
        "stretch {bottom} against {expected}"
    );
}

/// Tip deflection of a cantilever of length `length` and square section `side`, pinned
/// at x = 0 and bent by its own weight, against Timoshenko's beam theory. Returns the
/// relative error.
fn cantilever(spacing: f64) -> f64 {
    let (length, side, rho, e, nu, g): (f64, f64, f64, f64, f64, f64) =
        (0.4, 0.05, 1000.0, 7.5e7, 0.25, 9.81);
    let area = side * side;
    let inertia = side.powi(4) / 12.0;
    // The first bending mode, ω = 1.875²·√(EI/(ρA·L⁴)), damped about critically.
    let omega = 1.875f64.powi(2) * (e * inertia / (rho * area * length.powi(4))).sqrt();
    let s = scene(
        &format!(
            "size = [{length}, {side}, {side}]\nstep = {spacing}\norigin = [0.0, 0.5, 0.0]\ndensity = {rho}\npin = [{{ face = \"left\" }}]"
        ),
        &format!("youngs_modulus = {e}\npoisson_ratio = {nu}"),
        &format!(
            "gravity = [0.0, -{g}, 0.0]\ndrag = {}",
            drag_for(omega, (rho * spacing.powi(3)) as f32)
        ),
    );
    let lattice = s.lattice.clone();
    let mut sim = s.simulation(None).expect("pool");
    run(&mut sim, 12.0 / omega);
    let nx = lattice.dims[0];
    let tip = mean_over_layer(&lattice, 0, nx - 1, |i| {
        f64::from(lattice.rest_position(i).y - sim.state.pos.get(i).y)
    });
    // Uniform load q = ρgA: bending qL⁴/(8EI) plus shear qL²/(2κGA), with the
    // rectangular section's κ = 10(1 + ν)/(12 + 11ν) and G = E/(2(1 + ν)) (ν = 0.25 is
    // the lattice's isotropic point).
    let q = rho * g * area;
    let shear_modulus = e / (2.0 * (1.0 + nu));
    let kappa = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu);
    let theory = q * length.powi(4) / (8.0 * e * inertia)
        + q * length * length / (2.0 * kappa * shear_modulus * area);
    let error = tip / theory - 1.0;
    println!(
        "cantilever L/h = {}, {} cells across (p = {spacing} m): tip {tip:.6e} m, Timoshenko {theory:.6e} m, error {:+.2} %",
        length / side,
        (side / spacing).round(),
        100.0 * error
    );
    error
}

#[test]
fn a_cantilever_bends_as_timoshenko_says_and_converges_as_p_is_refined() {
    let errors: Vec<f64> = [0.025, 0.0125, 0.00625]
        .into_iter()
        .map(cantilever)
        .collect();
    assert!(
        errors[2].abs() < errors[0].abs(),
        "no convergence: errors {errors:?}"
    );
    assert!(errors[2].abs() < 0.03, "errors {errors:?}");
}

#[test]
fn a_body_weighs_rho_v_whatever_its_lattice() {
    let mut rng = sectio_core::bench::SplitMix64(11);
    for _ in 0..40 {
        let spacing: f64 = [0.01, 0.02, 0.025, 0.05][(rng.next_u64() % 4) as usize];
        let cells = [0; 3].map(|_| 1 + rng.next_u64() % 12);
        let size = cells.map(|c| c as f64 * spacing);
        let rho = f64::from(rng.uniform(10.0, 5000.0));
        let volume: f64 = size.iter().product();
        let by_density = scene(
            &format!(
                "size = [{}, {}, {}]\nstep = {spacing}\ndensity = {rho}",
                size[0], size[1], size[2]
            ),
            "preset = \"soft\"",
            "",
        );
        let mass = rho * volume;
        let by_mass = scene(
            &format!(
                "size = [{}, {}, {}]\nstep = {spacing}\nmass = {mass}",
                size[0], size[1], size[2]
            ),
            "preset = \"soft\"",
            "",
        );
        for s in [by_density, by_mass] {
            let total = s.initial_state().total_mass();
            assert!(
                (total / mass - 1.0).abs() < 1e-6,
                "{cells:?} cells of {spacing} m at ρ = {rho}: {total} kg against ρV = {mass} kg"
            );
        }
    }
}

/// The floor holds up exactly the body's weight: over two seconds at rest, the floor's
/// mean force (the momentum the walls gave, Δp − M·g·T) equals ρ·V·g.
#[test]
fn the_floor_carries_the_weight_of_rho_v() {
    let (rho, g) = (1000.0f64, 9.81f64);
    let s = scene(
        "size = [0.25, 0.2, 0.2]\nstep = 0.025",
        "preset = \"soft\"",
        &format!("gravity = [0.0, -{g}, 0.0]\ndrag = 0.0"),
    );
    let volume = s.lattice.volume();
    let mut sim = s.simulation(None).expect("pool");
    run(&mut sim, 2.0);
    let (p0, t0) = (sim.state.momentum(), sim.state.time);
    run(&mut sim, 2.0);
    let (p1, t1) = (sim.state.momentum(), sim.state.time);
    let weight = sim.state.total_mass() * g;
    let floor = (p1.y - p0.y) / (t1 - t0) + weight;
    let expected = rho * volume * g;
    println!(
        "floor force {floor:.6} N, ρVg = {expected:.6} N ({:+.2e} relative); Σm·g = {weight:.6} N",
        floor / expected - 1.0
    );
    assert!((weight / expected - 1.0).abs() < 1e-6);
    assert!((floor / expected - 1.0).abs() < 1e-3, "{floor} N");
}

/// `dt = "auto"` is stable for every preset through a drop, a cut and a hard landing.
#[test]
fn auto_dt_is_stable_on_every_preset_dropped_and_cut() {
    for preset in MaterialPreset::ALL {
        let text = format!(
            "[object]\nsize = [0.25, 0.2, 0.2]\nstep = 0.025\norigin = [-0.125, 0.3, -0.1]\n[material]\npreset = \"{}\"\n[solver]\ndt = \"auto\"\n[[blades]]\nname = \"k\"\npreset = \"above-diagonal\"\nwidth = 0.05\nstep = 0.005\n[[actions]]\nat = 0.4\nblade = \"k\"\ncut = 0.8\nevery = 2\n",
            preset.name()
        );
        let s = Scene::parse(&text, std::path::Path::new("auto.toml"), "auto")
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(s.params.solver.auto_dt);
        assert!(s.params.inside_stability_estimate(&s.lattice));
        let mut sim = s.simulation(None).expect("pool");
        println!(
            "{}: auto dt = {:.3e} s",
            preset.label(),
            sim.params.solver.dt
        );
        run(&mut sim, 1.5);
        assert!(sim.state.is_finite());
        assert!(sim.totals.springs_cut > 0, "{}", preset.name());
    }
}

/// The centre of mass's upward speed after a box's first impact on the floor over its
/// downward speed before, for a scene's `[material]` lines and a restitution.
fn rebound(material: &str, restitution: f64) -> f64 {
    let text = format!(
        "[object]\nsize = [0.25, 0.2, 0.2]\nstep = 0.025\norigin = [-0.125, 0.2, -0.1]\n[material]\n{material}\n[world]\nrestitution = {restitution}\nfriction = 0.0\ndrag = 0.0\n[solver]\ndt = \"auto\"\n"
    );
    let s = Scene::parse(&text, std::path::Path::new("bounce.toml"), "bounce")
        .unwrap_or_else(|e| panic!("{e}"));
    let mut sim = s.simulation(None).expect("pool");
    let m = sim.state.total_mass();
    let (mut impact, mut rebound, mut landed) = (0.0f64, 0.0f64, false);
    let steps = (0.6 / f64::from(sim.params.solver.dt)) as usize;
    for _ in 0..steps {
        sim.step().unwrap_or_else(|e| panic!("{e}"));
        let v = sim.state.momentum().y / m;
        if !landed {
            impact = impact.min(v);
            landed = v > impact + 0.05 * impact.abs() && impact < -0.5;
        } else {
            rebound = rebound.max(v);
        }
    }
    rebound / -impact
}

/// What `world.restitution` does to a body: it acts per particle at the wall, so a
/// deformable body's rebound comes mostly from its elastic recoil, and the material's
/// damping ratio is what sets it. Measured (the README's tables): the rebound for each
/// preset at restitution 0, 0.5 and 1, and for the soft material at damping ratios from
/// 0.05 to 1. No rebound gains energy; more restitution never bounces much less; more
/// damping bounces less.
#[test]
fn restitution_acts_per_particle_and_damping_sets_the_rebound() {
    for preset in MaterialPreset::ALL {
        let material = format!("preset = \"{}\"", preset.name());
        let ratios: Vec<f64> = [0.0, 0.5, 1.0]
            .into_iter()
            .map(|e| rebound(&material, e))
            .collect();
        println!(
            "restitution {}: rebound / impact speed at e = 0, 0.5, 1: {:.2}, {:.2}, {:.2}",
            preset.label(),
            ratios[0],
            ratios[1],
            ratios[2]
        );
        assert!(ratios.iter().all(|r| (0.0..=1.0).contains(r)), "{ratios:?}");
        assert!(ratios.windows(2).all(|w| w[1] >= w[0] - 0.05), "{ratios:?}");
    }
    let zetas = [0.05, 0.2, 0.5, 1.0];
    let ratios: Vec<f64> = zetas
        .iter()
        .map(|z| rebound(&format!("youngs_modulus = 8e4\ndamping_ratio = {z}"), 0.3))
        .collect();
    println!(
        "damping: rebound / impact speed of E = 80 kPa at ζ = {zetas:?}, e = 0.3: {ratios:.2?}"
    );
    assert!(ratios.windows(2).all(|w| w[1] < w[0]), "{ratios:?}");
}

/// Bad materials and steps get errors that name the field, the value and what is allowed.
#[test]
fn bad_materials_and_steps_are_named() {
    let parse = |material: &str, solver: &str| {
        let text = format!(
            "[object]\nsize = [0.1, 0.1, 0.1]\nstep = 0.025\n[material]\n{material}\n[solver]\n{solver}\n"
        );
        Scene::parse(&text, std::path::Path::new("bad.toml"), "bad")
            .err()
            .map(|e| e.to_string())
    };
    let e = parse("youngs_modulus = 1e5\npoisson_ratio = 0.45", "").expect("refused");
    assert!(
        e.contains("material.poisson_ratio") && e.contains("0.45") && e.contains("1/3"),
        "{e}"
    );
    let e = parse("youngs_modulus = 1e5\npoisson_ratio = 0.0", "").expect("refused");
    assert!(e.contains("> 0"), "{e}");
    let e = parse("preset = \"soft\"\npoisson_ratio = 0.2", "").expect("refused");
    assert!(e.contains("goes with youngs_modulus"), "{e}");
    let e = parse("", "dt = \"fast\"").expect("refused");
    assert!(e.contains("solver.dt") && e.contains("\"auto\""), "{e}");
    assert!(parse("youngs_modulus = 1e5\npoisson_ratio = 0.3", "dt = \"auto\"").is_none());
    // Between 0.3 and the continuum's 1/3 the lattice would come apart: refused.
    let e = parse("youngs_modulus = 1e5\npoisson_ratio = 0.32", "").expect("refused");
    assert!(e.contains("<= 0.3") && e.contains("too weak"), "{e}");
}

/// The springs a scene sets by hand report the E and ν they amount to, and E and ν map
/// to springs and back.
#[test]
fn e_and_nu_round_trip_through_the_springs() {
    for nu in [0.01f32, 0.1, 0.25, 0.3, 1.0 / 3.0] {
        for p in [0.01f32, 0.025, 0.1] {
            let m = sectio_core::Material::from_elastic(2.5e5, nu, 0.05, p, 0.01);
            let back = m.elastic(p);
            assert!((back.youngs_modulus / 2.5e5 - 1.0).abs() < 1e-5, "{back:?}");
            assert!(
                (back.poisson_ratio - f64::from(nu)).abs() < 1e-5,
                "{back:?}"
            );
        }
    }
    // The old mapping (k, k/2, k/5 with k = E·p) is 2.65 times stiffer, ν ≈ 0.15.
    let k = 1e4f32 * 0.025;
    let spring = |k| sectio_core::SpringParams {
        stiffness: k,
        damping: 0.0,
    };
    let old = sectio_core::Material {
        structural: spring(k),
        shear: spring(k / 2.0),
        bend: spring(k / 5.0),
    };
    let e = old.elastic(0.025);
    assert!((e.youngs_modulus / 1e4 - 2.648).abs() < 1e-3, "{e:?}");
    assert!((e.poisson_ratio - 0.1515).abs() < 1e-3, "{e:?}");
}
