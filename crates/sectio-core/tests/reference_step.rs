//! The vectorized, chunked step against a plain per-particle reference written here in
//! f64: gather the 24 springs (each with its share of the cells, counted here from the
//! coordinates), add gravity and drag with each particle's lumped mass, symplectic Euler,
//! clamp and reflect at the walls. They must agree to float32 rounding.

use glam::DVec3;
use sectio_core::lattice::{BITS, kind_of_bit};
use sectio_core::{Lattice, Params, State, Stepper};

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
            let o = sectio_core::lattice::OFFSETS[b];
            let share: f64 = (0..3)
                .filter(|&a| o[a] == 0)
                .map(|a| cover(c[a], lattice.dims[a]))
                .product();
            f += share
                * (f64::from(sp.stiffness) * (len - rest)
                    + f64::from(sp.damping) * (vj - vi).dot(dir))
                * dir;
        }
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
    for threads in [1, 2, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let mut s = state.clone();
        let mut stepper = Stepper::new();
        for _ in 0..20 {
            let (x_ref, v_ref) = reference_step(&lattice, &params, &s);
            pool.install(|| stepper.step(&lattice, &params, &mut s, &[]))
                .expect("finite");
            let (lo, hi) = (
                params.world.room.min.as_dvec3(),
                params.world.room.max.as_dvec3(),
            );
            let mut compared = 0;
            for i in 0..lattice.len() {
                let dx = (s.pos.get(i).as_dvec3() - x_ref[i]).length();
                assert!(dx < 1e-6, "particle {i}: position off by {dx}");
                // On a wall, one rounding can decide whether a slow particle bounces.
                let on_wall = (0..3).any(|k| {
                    (x_ref[i][k] - lo[k]).abs() < 1e-6 || (x_ref[i][k] - hi[k]).abs() < 1e-6
                });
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
        }
    }
}
