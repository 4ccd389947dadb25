//! Tests that prove the scheme (on the plain lattice, every particle the same mass and
//! every spring whole, unless said otherwise): exact discrete free fall, the spring's frequency, bounded
//! energy, conserved momentum, settling on the floor, never leaving the room, and
//! bit-identical results for any number of threads.

use glam::Vec3;
use sectio_core::bench::SplitMix64;
use sectio_core::lattice::BITS;
use sectio_core::params::{Integrator, Material, Params, Room, Solver, SpringParams, World};
use sectio_core::{Lattice, MaterialPreset, State, Stepper};

fn quiet_world(room: Room) -> World {
    World {
        gravity: Vec3::ZERO,
        wind: Vec3::ZERO,
        drag: 0.0,
        room,
        restitution: 0.5,
        friction: 0.0,
    }
}

fn big_room() -> Room {
    Room {
        min: Vec3::splat(-1e3),
        max: Vec3::splat(1e3),
    }
}

fn params(material: Material, world: World, integrator: Integrator, dt: f32) -> Params {
    Params {
        material,
        interior_mass: 0.1,
        world,
        solver: Solver {
            integrator,
            dt,
            auto_dt: false,
            integrations: 1,
            ..Solver::default()
        },
        contacts: Default::default(),
    }
}

fn uniform(k: f32, c: f32) -> Material {
    let s = SpringParams {
        stiffness: k,
        damping: c,
    };
    Material {
        structural: s,
        shear: s,
        bend: s,
    }
}

#[test]
fn free_fall_follows_each_integrator_exactly() {
    let g = Vec3::new(0.3, -9.81, 0.1);
    for integrator in [Integrator::SymplecticEuler, Integrator::Paper] {
        let lattice = Lattice::new([1, 1, 1], 0.1, Vec3::new(0.0, 50.0, 0.0));
        let mut world = quiet_world(big_room());
        world.gravity = g;
        let h = 1e-3f32;
        let p = params(uniform(0.0, 0.0), world, integrator, h);
        let mut state = State::uniform(&lattice, p.interior_mass);
        state.vel.set(0, Vec3::new(1.0, 2.0, -0.5));
        let (mut x, mut v) = (state.pos.get(0), state.vel.get(0));
        let mut stepper = Stepper::new();
        for _ in 0..2000 {
            stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
            // The same arithmetic, component by component, in the same order.
            for k in 0..3 {
                let a = g[k];
                match integrator {
                    Integrator::SymplecticEuler => {
                        v[k] += a * h;
                        x[k] += v[k] * h;
                    }
                    Integrator::Paper => {
                        x[k] = x[k] + v[k] * h + a * (0.5 * h * h);
                        v[k] += a * h;
                    }
                    Integrator::Vbd => unreachable!("tests/vbd.rs has its free fall"),
                }
            }
            assert_eq!(state.pos.get(0), x, "{integrator:?}");
            assert_eq!(state.vel.get(0), v, "{integrator:?}");
        }
        // And the closed form, to rounding: x = x0 + v0 t + ½ g t² (+ the scheme's O(h) term).
        let t = 2.0f32;
        let closed = Vec3::new(0.0, 50.0, 0.0) + Vec3::new(1.0, 2.0, -0.5) * t + 0.5 * g * t * t;
        let drift = match integrator {
            Integrator::SymplecticEuler => 0.5 * g * h * t, // x_n = closed + ½ g h t
            Integrator::Paper => Vec3::ZERO,
            Integrator::Vbd => unreachable!(),
        };
        assert!(
            (state.pos.get(0) - (closed + drift)).length() < 1e-2,
            "{integrator:?}"
        );
    }
}

#[test]
fn two_particles_oscillate_at_the_analytic_frequency() {
    let (k, m) = (50.0f32, 0.1f32);
    let lattice = Lattice::new([2, 1, 1], 0.1, Vec3::ZERO);
    let h = 1e-4;
    let mut p = params(
        uniform(k, 0.0),
        quiet_world(big_room()),
        Integrator::SymplecticEuler,
        h,
    );
    p.interior_mass = m;
    let mut state = State::uniform(&lattice, p.interior_mass);
    state
        .pos
        .set(1, lattice.rest_position(1) + Vec3::new(0.01, 0.0, 0.0));
    let mut stepper = Stepper::new();
    // Time the upward zero crossings of the stretch.
    let mut crossings = Vec::new();
    let mut prev = 0.01f32;
    for n in 0..200_000 {
        stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
        let stretch = state.pos.get(1).x - state.pos.get(0).x - 0.1;
        if prev < 0.0 && stretch >= 0.0 {
            crossings.push(n as f64 * f64::from(h));
        }
        prev = stretch;
    }
    let periods = (crossings.len() - 1) as f64;
    let measured = (crossings[crossings.len() - 1] - crossings[0]) / periods;
    // Relative motion of two masses m joined by k: ω = √(2k/m).
    let expected = 2.0 * std::f64::consts::PI / (2.0 * f64::from(k) / f64::from(m)).sqrt();
    assert!(periods > 50.0);
    assert!(
        (measured / expected - 1.0).abs() < 2e-3,
        "period {measured} vs {expected}"
    );
}

/// Kinetic plus spring energy.
fn energy(lattice: &Lattice, p: &Params, s: &State) -> f64 {
    let mut e = s.kinetic_energy();
    for i in 0..s.len() {
        for b in (0..BITS).step_by(2) {
            if s.alive[i] & (1 << b) != 0 {
                let j = (i as isize + lattice.index_offset(b)) as usize;
                let k = p
                    .material
                    .of_kind(sectio_core::lattice::kind_of_bit(b))
                    .stiffness;
                let stretch =
                    f64::from(s.pos.get(i).distance(s.pos.get(j)) - lattice.rest_length(b));
                let k = f64::from(k) * f64::from(s.shares.get(i, b));
                e += 0.5 * k * stretch * stretch;
            }
        }
    }
    e
}

fn jitter(lattice: &Lattice, state: &mut State, amount: f32, speed: f32, seed: u64) {
    let mut rng = SplitMix64(seed);
    for i in 0..lattice.len() {
        let r = |rng: &mut SplitMix64, a: f32| {
            Vec3::new(rng.uniform(-a, a), rng.uniform(-a, a), rng.uniform(-a, a))
        };
        let x = lattice.rest_position(i) + r(&mut rng, amount);
        let v = r(&mut rng, speed);
        state.pos.set(i, x);
        state.vel.set(i, v);
    }
    state.refresh_bounds(lattice);
}

#[test]
fn undamped_symplectic_euler_keeps_energy_bounded() {
    let lattice = Lattice::new([3, 3, 3], 0.1, Vec3::ZERO);
    let p = params(
        uniform(100.0, 0.0),
        quiet_world(big_room()),
        Integrator::SymplecticEuler,
        1e-3,
    );
    let mut state = State::uniform(&lattice, p.interior_mass);
    jitter(&lattice, &mut state, 0.01, 0.1, 7);
    let e0 = energy(&lattice, &p, &state);
    let mut stepper = Stepper::new();
    let (mut lo, mut hi) = (e0, e0);
    for n in 0..100_000 {
        stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
        if n % 100 == 0 {
            let e = energy(&lattice, &p, &state);
            lo = lo.min(e);
            hi = hi.max(e);
        }
    }
    assert!(
        hi < 1.05 * e0 && lo > 0.95 * e0,
        "energy wandered from {e0} to [{lo}, {hi}]"
    );
}

#[test]
fn the_paper_integrator_needs_damping() {
    // Without damping the paper's scheme gains energy (growth 1 + ½ω²h² per step);
    // with the damping `Params::stability` asks for, it does not.
    let lattice = Lattice::new([3, 3, 3], 0.1, Vec3::ZERO);
    let run = |c: f32| {
        let p = params(
            uniform(100.0, c),
            quiet_world(big_room()),
            Integrator::Paper,
            2e-3,
        );
        let mut state = State::uniform(&lattice, p.interior_mass);
        jitter(&lattice, &mut state, 0.01, 0.1, 3);
        let e0 = energy(&lattice, &p, &state);
        // The scheme itself is under test: no safety net for the energy it gains.
        let mut stepper = Stepper::unchecked();
        for _ in 0..20_000 {
            stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
        }
        (energy(&lattice, &p, &state) / e0, p)
    };
    let (undamped, _) = run(0.0);
    let (damped, p) = run(0.5);
    assert!(
        undamped > 1.5,
        "undamped paper integrator kept its energy: ×{undamped}"
    );
    assert!(
        damped < 1.0,
        "damped paper integrator gained energy: ×{damped}"
    );
    assert!(
        p.solver.h() <= p.stability().max_h,
        "the damped case is inside the estimate"
    );
}

#[test]
fn springs_conserve_momentum() {
    let lattice = Lattice::new([4, 3, 5], 0.1, Vec3::ZERO);
    let p = params(
        uniform(200.0, 0.5),
        quiet_world(big_room()),
        Integrator::SymplecticEuler,
        5e-4,
    );
    let mut state = State::uniform(&lattice, p.interior_mass);
    jitter(&lattice, &mut state, 0.02, 0.5, 11);
    // Cut a few springs (both bits) so that the mask is not trivial.
    for i in (0..lattice.len()).step_by(7) {
        let b = i % BITS;
        if let Some(j) = lattice.neighbour(i, b) {
            state.alive[i] &= !(1 << b);
            state.alive[j] &= !(1 << (b ^ 1));
        }
    }
    let momentum = |s: &State| {
        s.vel
            .iter()
            .fold(glam::DVec3::ZERO, |a, v| a + v.as_dvec3())
    };
    let p0 = momentum(&state);
    let mut stepper = Stepper::new();
    for _ in 0..5000 {
        stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
    }
    let scale: f64 = state.vel.iter().map(|v| f64::from(v.length())).sum();
    assert!(
        (momentum(&state) - p0).length() < 1e-4 * scale.max(1.0),
        "{:?} vs {:?}",
        momentum(&state),
        p0
    );
}

#[test]
fn a_dropped_box_settles_on_the_floor() {
    let lattice = Lattice::new([5, 4, 5], 0.025, Vec3::new(-0.05, 0.3, -0.05));
    let mass = 1000.0 * 0.025f32.powi(3);
    let world = World {
        room: Room {
            min: Vec3::new(-0.5, 0.0, -0.5),
            max: Vec3::new(0.5, 1.0, 0.5),
        },
        ..World::default()
    };
    let p = Params {
        material: MaterialPreset::Rigid.material(0.025, mass),
        interior_mass: mass,
        world,
        solver: Solver {
            integrator: Integrator::SymplecticEuler,
            dt: 1e-4,
            auto_dt: false,
            integrations: 2,
            ..Solver::default()
        },
        contacts: Default::default(),
    };
    let mut state = State::at_rest(&lattice, p.interior_mass);
    let mut stepper = Stepper::new();
    for _ in 0..30_000 {
        stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
    }
    let min_y = state.pos.y.iter().copied().fold(f32::INFINITY, f32::min);
    let max_y = state
        .pos
        .y
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    assert!((0.0..1e-3).contains(&min_y), "lowest particle at {min_y}");
    assert!(
        (max_y - 0.075).abs() < 0.005,
        "top at {max_y}, the box is 0.075 m tall"
    );
    assert!(
        state.max_speed() < 0.02,
        "still moving at {}",
        state.max_speed()
    );
}

#[test]
fn fast_particles_never_end_a_step_outside_the_room() {
    let lattice = Lattice::new([4, 4, 4], 0.05, Vec3::new(0.0, 0.0, 0.0));
    let room = Room {
        min: Vec3::ZERO,
        max: Vec3::splat(0.2),
    };
    let mut world = quiet_world(room);
    world.gravity = Vec3::new(0.0, -9.81, 0.0);
    world.friction = 0.7;
    world.restitution = 0.9;
    let p = params(uniform(500.0, 0.2), world, Integrator::Paper, 1e-3);
    let mut state = State::uniform(&lattice, p.interior_mass);
    let mut rng = SplitMix64(5);
    for i in 0..lattice.len() {
        let v = Vec3::new(
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
        );
        state.vel.set(i, v.normalize_or(Vec3::X) * 50.0);
    }
    // Neighbours flying apart at up to 100 m/s are past the step's bounds of physics on
    // purpose: the walls must hold them anyway.
    let mut stepper = Stepper::unchecked();
    for n in 0..3000 {
        stepper.step(&lattice, &p, &mut state, &[]).expect("finite");
        for (i, x) in state.pos.iter().enumerate() {
            assert!(
                room.contains(x),
                "step {n}: particle {i} at {x:?} is outside the room"
            );
        }
    }
}

#[test]
fn blow_up_is_reported_not_hidden() {
    let lattice = Lattice::new([3, 3, 3], 0.1, Vec3::ZERO);
    // Far beyond the stable step, in a room too large to hold it back.
    let room = Room {
        min: Vec3::splat(-1e30),
        max: Vec3::splat(1e30),
    };
    let p = params(
        uniform(1e6, 0.0),
        quiet_world(room),
        Integrator::SymplecticEuler,
        0.05,
    );
    let mut state = State::uniform(&lattice, p.interior_mass);
    jitter(&lattice, &mut state, 0.02, 0.0, 1);
    let mut stepper = Stepper::new();
    let err = (0..1000).find_map(|_| stepper.step(&lattice, &p, &mut state, &[]).err());
    let err = err.expect("an unstable step must be reported");
    // Since issue 10 it is caught before anything becomes non-finite (the ends of a spring
    // fly apart by more than half a spacing in one integration).
    assert!(err.to_string().contains("blew up"), "{err}");
    assert!(
        state.is_finite(),
        "the state is left as it was before the failing step"
    );
}

#[test]
fn any_number_of_threads_gives_bit_identical_results() {
    let (lattice, params, state0) = sectio_core::bench::peer_setup(12, 3);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let mut state = state0.clone();
            let mut stepper = Stepper::new();
            for _ in 0..300 {
                stepper
                    .step(&lattice, &params, &mut state, &[])
                    .expect("finite");
            }
            state
        })
    };
    // 1, 2 and 3 threads split the 12 slabs into 2, 4 and 6 chunks.
    let (a, b, c) = (run(1), run(2), run(3));
    let bits = |s: &State| -> Vec<u32> {
        [&s.pos.x, &s.pos.y, &s.pos.z, &s.vel.x, &s.vel.y, &s.vel.z]
            .iter()
            .flat_map(|v| v.iter().map(|f| f.to_bits()))
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(bits(&a), bits(&c));
    assert_eq!(a.reach.to_bits(), b.reach.to_bits());
}

#[test]
fn pinned_particles_stay_and_forces_push() {
    let lattice = Lattice::new([3, 3, 3], 0.1, Vec3::new(0.0, 0.5, 0.0));
    let mut world = quiet_world(big_room());
    world.gravity = Vec3::new(0.0, -9.81, 0.0);
    let p = params(
        uniform(300.0, 0.5),
        world,
        Integrator::SymplecticEuler,
        1e-3,
    );
    let mut state = State::uniform(&lattice, p.interior_mass);
    for i in 0..lattice.len() {
        if lattice.coords(i)[1] == 2 {
            state.flags[i] |= sectio_core::state::flags::PINNED;
        }
    }
    let pinned_pos: Vec<Vec3> = (0..lattice.len())
        .filter(|&i| state.is_pinned(i))
        .map(|i| state.pos.get(i))
        .collect();
    let push = sectio_core::ExternalForce::constant(0, Vec3::new(5.0, 0.0, 0.0));
    let mut stepper = Stepper::new();
    for _ in 0..2000 {
        stepper
            .step(&lattice, &p, &mut state, &[push])
            .expect("finite");
    }
    let now: Vec<Vec3> = (0..lattice.len())
        .filter(|&i| state.is_pinned(i))
        .map(|i| state.pos.get(i))
        .collect();
    assert_eq!(pinned_pos, now);
    assert!(
        state.pos.get(0).x > lattice.rest_position(0).x + 0.005,
        "the pushed particle moved along +x"
    );
}
