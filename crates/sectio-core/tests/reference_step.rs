//! The vectorized, chunked step against a plain per-particle reference written here in
//! f64: gather the 24 springs (each with its share of the cells, counted here from the
//! coordinates), add gravity and drag with each particle's lumped mass, symplectic Euler,
//! clamp and reflect at the walls. They must agree to float32 rounding. Then grids with
//! absent places (a sphere, boxes of different sections side by side) against the same
//! reference taken from the state's own shares and masses: every particle as the
//! reference moves it, every absent one held.

use glam::DVec3;
use sectio_core::lattice::{BITS, kind_of_bit};
use sectio_core::{Lattice, Params, State, Stepper};

/// The sum of the alive springs' forces on particle `i` in f64, each times `share(b, j)`
/// (spring `b` to particle `j`).
fn spring_force(
    lattice: &Lattice,
    p: &Params,
    s: &State,
    i: usize,
    share: impl Fn(usize, usize) -> f64,
) -> DVec3 {
    let (xi, vi) = (s.pos.get(i).as_dvec3(), s.vel.get(i).as_dvec3());
    let mut f = DVec3::ZERO;
    for b in 0..BITS {
        if s.alive[i] & (1 << b) == 0 {
            continue;
        }
        let j = lattice
            .neighbour(i, b)
            .expect("alive springs have both ends");
        let (xj, vj) = (s.pos.get(j).as_dvec3(), s.vel.get(j).as_dvec3());
        let d = xj - xi;
        let len = d.length();
        let dir = d / len;
        let sp = p.material.of_kind(kind_of_bit(b));
        let rest = f64::from(lattice.rest_length(b));
        f += share(b, j)
            * (f64::from(sp.stiffness) * (len - rest) + f64::from(sp.damping) * (vj - vi).dot(dir))
            * dir;
    }
    f
}

fn reference_step(lattice: &Lattice, p: &Params, s: &State) -> (Vec<DVec3>, Vec<DVec3>) {
    let h = f64::from(p.solver.h());
    // The share of the cells on both sides of coordinate c of n, counted here again.
    let cover = |c: usize, n: usize| -> f64 {
        if n == 1 {
            1.0
        } else {
            0.5 * f64::from(u8::from(c > 0)) + 0.5 * f64::from(u8::from(c + 1 < n))
        }
    };
    let (lo, hi) = (p.world.room.min.as_dvec3(), p.world.room.max.as_dvec3());
    let e = f64::from(p.world.restitution);
    let mut xs = Vec::new();
    let mut vs = Vec::new();
    for i in 0..lattice.len() {
        let c = lattice.coords(i);
        let mass_share: f64 = (0..3).map(|a| cover(c[a], lattice.dims[a])).product();
        let m = f64::from(p.interior_mass) * mass_share;
        let (xi, vi) = (s.pos.get(i).as_dvec3(), s.vel.get(i).as_dvec3());
        let f = spring_force(lattice, p, s, i, |b, _| {
            let o = sectio_core::lattice::OFFSETS[b];
            (0..3)
                .filter(|&a| o[a] == 0)
                .map(|a| cover(c[a], lattice.dims[a]))
                .product()
        });
        let a = f / m + p.world.gravity.as_dvec3()
            - f64::from(p.world.drag) / m * (vi - p.world.wind.as_dvec3());
        let mut v = vi + a * h;
        let mut x = xi + v * h;
        for k in 0..3 {
            if x[k] < lo[k] {
                x[k] = lo[k];
                if v[k] < 0.0 {
                    v[k] *= -e;
                }
            } else if x[k] > hi[k] {
                x[k] = hi[k];
                if v[k] > 0.0 {
                    v[k] *= -e;
                }
            }
        }
        xs.push(x);
        vs.push(v);
    }
    (xs, vs)
}

#[test]
fn the_step_matches_a_plain_reference() {
    // The peers' scene: jittered, moving, partly cut, every wall hit; with the lumped
    // masses and spring shares of a body.
    let (lattice, params, mut state) = sectio_core::bench::peer_setup(11, 4);
    let body = State::at_rest(&lattice, params.interior_mass);
    state.set_masses(body.mass().to_vec());
    state.shares = body.shares.clone();
    step_on_threads(&lattice, &params, &state, 20, |before, s| {
        let (x_ref, v_ref) = reference_step(&lattice, &params, before);
        let (lo, hi) = (
            params.world.room.min.as_dvec3(),
            params.world.room.max.as_dvec3(),
        );
        let mut compared = 0;
        for i in 0..lattice.len() {
            let dx = (s.pos.get(i).as_dvec3() - x_ref[i]).length();
            assert!(dx < 1e-6, "particle {i}: position off by {dx}");
            // On a wall, one rounding can decide whether a slow particle bounces.
            let on_wall = (0..3)
                .any(|k| (x_ref[i][k] - lo[k]).abs() < 1e-6 || (x_ref[i][k] - hi[k]).abs() < 1e-6);
            if !on_wall {
                let dv = (s.vel.get(i).as_dvec3() - v_ref[i]).length();
                assert!(
                    dv < 1e-4 * (1.0 + v_ref[i].length()),
                    "particle {i}: velocity off by {dv}: {:?} vs {:?}, x {:?} vs {:?}",
                    s.vel.get(i),
                    v_ref[i],
                    s.pos.get(i),
                    x_ref[i]
                );
                compared += 1;
            }
        }
        assert!(
            compared > lattice.len() / 4,
            "only {compared} particles away from the walls"
        );
    });
}

/// One explicit step in f64 from the state's own masses and spring shares (whatever the
/// body's shape), held particles (pinned, absent) left where they are, at rest; drag at
/// the rate the step caps it at. No walls: the room is far away.
fn reference_of_state(lattice: &Lattice, p: &Params, s: &State) -> (Vec<DVec3>, Vec<DVec3>) {
    let h = f64::from(p.solver.h());
    let cap = f64::from(lattice.max_drag_rate(p));
    (0..lattice.len())
        .map(|i| {
            let (xi, vi) = (s.pos.get(i).as_dvec3(), s.vel.get(i).as_dvec3());
            if s.is_held(i) {
                return (xi, DVec3::ZERO);
            }
            // Shares are kept at the spring's end with the even bit.
            let f = spring_force(lattice, p, s, i, |b, j| {
                f64::from(match b % 2 {
                    0 => s.shares.get(i, b),
                    _ => s.shares.get(j, b - 1),
                })
            });
            let inv_m = 1.0 / f64::from(s.mass()[i]);
            let drag = (f64::from(p.world.drag) * inv_m).min(cap);
            let a = f * inv_m + p.world.gravity.as_dvec3() - drag * (vi - p.world.wind.as_dvec3());
            let v = vi + a * h;
            (xi + v * h, v)
        })
        .unzip()
}

/// Jitter and push the particles of `state` (deterministically) and cut one spring in
/// ten; returns how many particles there are.
fn shake_and_cut(lattice: &Lattice, state: &mut State, p: f32) -> usize {
    let mut seed = 7u64;
    let mut uniform = |lo: f32, hi: f32| {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((seed >> 40) as f32 / (1u64 << 24) as f32)
    };
    let mut present = 0;
    for i in 0..lattice.len() {
        if state.is_held(i) {
            continue;
        }
        present += 1;
        let jitter = glam::Vec3::new(uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-1.0, 1.0));
        state.pos.set(i, state.pos.get(i) + 0.05 * p * jitter);
        let v = glam::Vec3::new(uniform(-0.2, 0.2), uniform(-0.2, 0.2), uniform(-0.2, 0.2));
        state.vel.set(i, v);
        for b in 0..BITS {
            if uniform(0.0, 1.0) < 0.1
                && let Some(j) = lattice.neighbour(i, b)
            {
                state.alive[i] &= !(1 << b);
                state.alive[j] &= !(1 << (b ^ 1));
            }
        }
    }
    present
}

/// Ten steps of `state` on 1, 2 and 3 threads, each against [`reference_of_state`]; the
/// absent and pinned particles held where they were, every row's bounds around its
/// particles.
fn steps_match_the_reference(lattice: &Lattice, params: &Params, state: &State) {
    step_on_threads(lattice, params, state, 10, |before, s| {
        let (x_ref, v_ref) = reference_of_state(lattice, params, before);
        for i in 0..lattice.len() {
            let (x, v) = (s.pos.get(i).as_dvec3(), s.vel.get(i).as_dvec3());
            let dx = (x - x_ref[i]).length();
            let at = lattice.coords(i);
            assert!(dx < 1e-6, "particle {i} ({at:?}): position off by {dx}");
            let dv = (v - v_ref[i]).length();
            assert!(
                dv < 1e-4 * (1.0 + v_ref[i].length()),
                "particle {i} ({at:?}): velocity off by {dv}: {v:?} vs {:?}",
                v_ref[i]
            );
            if state.is_held(i) {
                let (x, v) = (s.pos.get(i), s.vel.get(i));
                assert_eq!((x, v), (state.pos.get(i), glam::Vec3::ZERO));
            }
        }
        let nz = lattice.row_len();
        for (r, b) in s.row_bounds.iter().enumerate() {
            for i in r * nz..(r + 1) * nz {
                let x = s.pos.get(i);
                assert!(
                    s.is_held(i) || (x.cmpge(b.min).all() && x.cmple(b.max).all()),
                    "row {r}: particle {i} at {x:?} outside its bounds {b:?}"
                );
            }
        }
    });
}

/// `steps` steps of `state` on 1, 2 and 3 threads, `check(before, after)` after each.
fn step_on_threads(
    lattice: &Lattice,
    params: &Params,
    state: &State,
    steps: usize,
    mut check: impl FnMut(&State, &State),
) {
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut s = state.clone();
        let mut stepper = Stepper::new();
        for _ in 0..steps {
            let before = s.clone();
            pool.install(|| stepper.step(lattice, params, &mut s, &[]))
                .expect("finite");
            check(&before, &s);
        }
    }
}

/// The peers' parameters in a room far away, with drag (capped on light particles).
fn open_air(n: usize) -> Params {
    let mut params = sectio_core::bench::peer_params(n);
    params.world.room = sectio_core::params::Room {
        min: glam::Vec3::splat(-10.0),
        max: glam::Vec3::splat(10.0),
    };
    params.world.drag = 0.5;
    params
}

#[test]
fn a_shapes_step_matches_the_plain_reference_and_holds_its_absent_places() {
    // A sphere of radius 6.3 p: rows of every length, slabs with and without particles
    // near their ends, jittered, moving and partly cut.
    use sectio_core::shape::Shape;
    use sectio_core::shape::mesh::TriMesh;
    let p = 0.01;
    let mesh = TriMesh::uv_sphere(DVec3::splat(0.07), 6.3 * p, 40, 40);
    let shape = std::sync::Arc::new(Shape::of_mesh(&mesh, p));
    let mut lattice = Lattice::new(shape.dims, p as f32, shape.origin);
    lattice.set_shape(0, shape.clone());
    let params = open_air(shape.dims[0]);
    let mut state = State::at_rest(&lattice, params.interior_mass);
    let present = shake_and_cut(&lattice, &mut state, p as f32);
    assert!(
        present > 500 && present < lattice.len() * 3 / 4,
        "{present} of {} places hold particles",
        lattice.len()
    );
    steps_match_the_reference(&lattice, &params, &state);
}

#[test]
fn boxes_of_different_sections_in_one_grid_match_the_plain_reference() {
    // The second box is narrower in y and z than the grid: its slabs are padded with
    // absent places, its rows shorter than the grid's.
    let p = 0.01;
    let lattice = Lattice::of_bodies(&[
        ([5, 9, 13], p, glam::Vec3::ZERO),
        ([6, 4, 5], p, glam::Vec3::new(0.1, 0.0, 0.0)),
    ]);
    let params = open_air(13);
    let mut state = State::at_rest(&lattice, params.interior_mass);
    let present = shake_and_cut(&lattice, &mut state, p);
    assert_eq!(present, 5 * 9 * 13 + 6 * 4 * 5);
    steps_match_the_reference(&lattice, &params, &state);
}
