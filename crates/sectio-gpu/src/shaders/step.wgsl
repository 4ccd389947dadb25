// One integration of the lattice, one invocation per particle (the paper's OpenCL work
// item), in the stages of step.rs (`Stage::ORDER`):
// 1. forces: gather the particle's alive springs, add gravity, air drag and its external
//    force (`forces`);
// 2. integrate: symplectic Euler or the paper's scheme; pinned particles keep their place
//    (`integrate_particle`);
// 3. constraints and contacts: kernels of their own, recorded between `integrate_free`
//    and `collide` (none yet);
// 4. collisions: back inside the room with restitution and Coulomb friction
//    (`collide_walls`), then tools: kernels recorded between `collide` and `measure`.
// `integrate` runs 1, 2 and 4 fused in one dispatch (the fast path); `integrate_free`,
// `collide` and `measure` run them split, with the same result, so that stages fit
// between.
// The same formulas, in the same order per particle, as the CPU stepper (step.rs); only
// the order the spring terms are summed in differs.
//
// Positions and velocities are struct-of-arrays in one buffer each: x at [i], y at
// [n + i], z at [2n + i]. They are read from the front buffers and written to the back
// ones (Jacobi style); the host swaps them after each integration.

// The constants in capitals (BITS, STRUCTURAL_BITS, WORKGROUP, INTEGRATOR_*, FLAG_PINNED,
// UNSTABLE_*) come from the
// prelude that uniforms.rs writes from sectio-core's definitions.

// The same members, in the same order, as `StepParams` in uniforms.rs (a test compares
// the two layouts through naga).
struct StepParams {
    nx: u32,
    ny: u32,
    nz: u32,
    n: u32,
    // invocations per dispatch (grid stride)
    stride: u32,
    integrator: u32,
    friction_on: u32,
    // how many bodies the lattice holds
    bodies: u32,
    gravity: vec3<f32>,
    // one integration [s]
    h: f32,
    wind: vec3<f32>,
    // air drag per particle [N s/m]
    drag: f32,
    room_min: vec3<f32>,
    restitution: f32,
    room_max: vec3<f32>,
    friction: f32,
    // wall hits slower than this have no restitution (step.rs `resting_speed`)
    resting_speed: f32,
    // the fastest rate a spring's ends may close in or separate [m/s] and the longest
    // alive spring [m] before the step counts as unstable
    max_rate: f32,
    max_length: f32,
    // the squared farthest a particle may travel in one integration
    max_travel2: f32,
    // the largest rate drag damps a velocity at [1/s] (lattice.rs `max_drag_rate`)
    max_drag_rate: f32,
    // per bit: offset dx, dy, dz and the index offset
    bit_offset: array<vec4<i32>, BITS>,
    // the x-slab each body ends at, four per vector
    body_end: array<vec4<u32>, MAX_BODIES / 4u>,
    // per body, per bit (body * BITS + bit): stiffness, damping, rest length, unused
    bit_spring: array<vec4<f32>, BITS * MAX_BODIES>,
}

// The body that holds particle i (springs never join two bodies).
fn body_of(i: u32) -> u32 {
    let slab = i / (P.ny * P.nz);
    var k = 0u;
    while k + 1u < P.bodies && slab >= P.body_end[k / 4u][k % 4u] {
        k += 1u;
    }
    return k;
}

@group(0) @binding(0) var<uniform> P: StepParams;
@group(0) @binding(1) var<storage, read> pos_in: array<f32>;
@group(0) @binding(2) var<storage, read> vel_in: array<f32>;
@group(0) @binding(3) var<storage, read> alive: array<u32>;
// bit 0 (FLAG_PINNED): pinned; bits 8..31: 1 + the particle's slot in `forces`, or 0 for none
@group(0) @binding(4) var<storage, read> flags: array<u32>;
// Two vec4 per slot: (constant force.xyz, Σ stiffness), (Σ stiffness·target.xyz,
// Σ damping); the force is F + Σk·t − Σk·x − Σc·v, evaluated every integration.
@group(0) @binding(5) var<storage, read> forces_in: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> pos_out: array<f32>;
@group(0) @binding(7) var<storage, read_write> vel_out: array<f32>;
// [0] bits of the longest alive spring, [1] bits of the largest squared move (both since
// the step began), [2] UNSTABLE_* bits of what made the state unphysical since the
// engine's last check (sticky), [3] unused
@group(0) @binding(8) var<storage, read_write> stats: array<atomic<u32>, 4>;
// Each particle's 1 / mass (its share of the cells times the interior mass).
@group(0) @binding(9) var<storage, read> inv_mass: array<f32>;
// The shares of the springs' cells, in 1/128: particle i's even bit b is byte (b/2) % 4
// of word 3i + (b/2) / 4; an odd bit is its neighbour's even bit b ^ 1.
@group(0) @binding(10) var<storage, read> shares: array<u32>;

var<workgroup> wg_longest: atomic<u32>;
var<workgroup> wg_moved: atomic<u32>;
var<workgroup> wg_bad: atomic<u32>;

const EXPONENT: u32 = 0x7f800000u;

fn load_pos(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(pos_in[i], pos_in[n + i], pos_in[2u * n + i]);
}

fn load_vel(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(vel_in[i], vel_in[n + i], vel_in[2u * n + i]);
}

// The share of spring (i, b) whose other end is j, as a factor.
fn spring_share(i: u32, j: u32, b: u32) -> f32 {
    var owner = i;
    let e = b >> 1u;
    if (b & 1u) != 0u {
        owner = j;
    }
    let word = shares[3u * owner + e / 4u];
    return f32((word >> (8u * (e % 4u))) & 0xffu) * (1.0 / 128.0);
}

fn non_finite(v: f32) -> bool {
    return (bitcast<u32>(v) & EXPONENT) == EXPONENT;
}

// Coulomb friction of one bounce: the tangential velocity (a, b) shrinks by mu times the
// normal impulse and stops rather than reverses. Returns the factor to keep.
fn friction_keep(mu: f32, impulse: f32, a: f32, b: f32) -> f32 {
    if impulse <= 0.0 {
        return 1.0;
    }
    let tangential = sqrt(a * a + b * b);
    let loss = mu * impulse;
    if tangential > loss {
        return 1.0 - loss / tangential;
    }
    return 0.0;
}

// Spring forces on particle i and the length of its longest alive spring.
// The fastest rate at which the ends of one of this invocation's structural springs close
// in or separate, set by `spring_force` for `spring_bits`.
var<private> fastest_rate: f32;

fn spring_force(i: u32, n: u32, x: vec3<f32>, v: vec3<f32>) -> vec4<f32> {
    var f = vec3<f32>(0.0);
    var longest = 0.0;
    fastest_rate = 0.0;
    var bits = alive[i];
    let table = body_of(i) * BITS;
    while bits != 0u {
        let b = firstTrailingBit(bits);
        bits = bits & (bits - 1u);
        let j = u32(i32(i) + P.bit_offset[b].w);
        let d = load_pos(j, n) - x;
        let len = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
        var inv = 0.0;
        if len > 0.0 {
            inv = 1.0 / len;
        }
        let weighted = inv * spring_share(i, j, b);
        let dv = load_vel(j, n) - v;
        let closing = dv.x * d.x + dv.y * d.y + dv.z * d.z;
        let s = P.bit_spring[table + b];
        let rate = closing * inv;
        let along = (s.x * (len - s.z) + s.y * rate) * weighted;
        f += along * d;
        longest = max(longest, len);
        if ((STRUCTURAL_BITS >> b) & 1u) != 0u {
            // Structural springs only, as step.rs watches them.
            fastest_rate = max(fastest_rate, abs(rate));
        }
    }
    return vec4<f32>(f, longest);
}

struct Moved {
    x: vec3<f32>,
    v: vec3<f32>,
}

// Stage 1 for particle i at (x, v): the force on it and its longest alive spring.
fn forces(i: u32, n: u32, x: vec3<f32>, v: vec3<f32>) -> vec4<f32> {
    let sf = spring_force(i, n, x, v);
    var f = sf.xyz;
    let slot = flags[i] >> 8u;
    if slot != 0u {
        let a = forces_in[2u * (slot - 1u)];
        let b = forces_in[2u * (slot - 1u) + 1u];
        f += a.xyz + (b.xyz - a.w * x) - b.w * v;
    }
    return vec4<f32>(f, sf.w);
}

// Stage 2: the integrator; a pinned particle stays where it is, at rest.
fn integrate_particle(i: u32, x: vec3<f32>, v: vec3<f32>, f: vec3<f32>) -> Moved {
    let h = P.h;
    let im = inv_mass[i];
    let a = f * im + P.gravity - min(P.drag * im, P.max_drag_rate) * (v - P.wind);
    var out: Moved;
    if P.integrator == INTEGRATOR_SYMPLECTIC_EULER {
        out.v = v + a * h;
        out.x = x + out.v * h;
    } else {
        out.x = x + v * h + a * (0.5 * h * h);
        out.v = v + a * h;
    }
    if (flags[i] & FLAG_PINNED) != 0u {
        out.x = x;
        out.v = vec3<f32>(0.0);
    }
    return out;
}

// Stage 4: clamp into the room, reflect the normal velocity, then friction from the
// bounce's normal impulse.
// Whether a hit on axis k's wall, arriving with normal velocity v from `start` (where the
// integration began), is an impact (off the wall before, faster than the resting speed:
// it bounces) rather than a resting contact: step.rs's `Motion::is_impact`, the one rule
// of both solvers' walls.
fn is_impact(v: f32, start: f32, k: u32) -> bool {
    let was_off = start > P.room_min[k] && start < P.room_max[k];
    return was_off && abs(v) > P.resting_speed;
}

// `x0`: where the particle started the integration; one already on a wall rests on it
// and does not bounce off it.
fn collide_walls(m: Moved, x0: vec3<f32>) -> Moved {
    let lo = P.room_min;
    let hi = P.room_max;
    let e = P.restitution;
    let mu = P.friction;
    var x1 = m.x;
    var v1 = m.v;
    var impulse = vec3<f32>(0.0);
    for (var k = 0u; k < 3u; k++) {
        let p = x1[k];
        let hit = (p < lo[k] && v1[k] < 0.0) || (p > hi[k] && v1[k] > 0.0);
        x1[k] = min(max(p, lo[k]), hi[k]);
        if hit {
            let ek = select(0.0, e, is_impact(v1[k], x0[k], k));
            impulse[k] = (1.0 + ek) * abs(v1[k]);
            v1[k] = -ek * v1[k];
        }
    }
    if P.friction_on != 0u {
        let kx = friction_keep(mu, impulse.x, v1.y, v1.z);
        v1.y *= kx;
        v1.z *= kx;
        let ky = friction_keep(mu, impulse.y, v1.x, v1.z);
        v1.x *= ky;
        v1.z *= ky;
        let kz = friction_keep(mu, impulse.z, v1.x, v1.y);
        v1.x *= kz;
        v1.y *= kz;
    }
    return Moved(x1, v1);
}

fn store(i: u32, n: u32, m: Moved) {
    pos_out[i] = m.x.x;
    pos_out[n + i] = m.x.y;
    pos_out[2u * n + i] = m.x.z;
    vel_out[i] = m.v.x;
    vel_out[n + i] = m.v.y;
    vel_out[2u * n + i] = m.v.z;
}

fn load_out(i: u32, n: u32) -> Moved {
    return Moved(
        vec3<f32>(pos_out[i], pos_out[n + i], pos_out[2u * n + i]),
        vec3<f32>(vel_out[i], vel_out[n + i], vel_out[2u * n + i]),
    );
}

// Bits of the squared move from x to the new position, and the UNSTABLE_* bits it sets:
// non-finite (the springs' bounds are `spring_bits`).
fn moved_bits(x: vec3<f32>, m: Moved) -> vec2<u32> {
    let dx = m.x - x;
    let moved2 = dx.x * dx.x + dx.y * dx.y + dx.z * dx.z;
    let bad = non_finite(moved2) || non_finite(m.v.x) || non_finite(m.v.y) || non_finite(m.v.z);
    let unstable = select(0u, UNSTABLE_NON_FINITE, bad)
        | select(0u, UNSTABLE_RUNAWAY, moved2 > P.max_travel2);
    return vec2<u32>(bitcast<u32>(moved2), unstable);
}

// The bits of the springs' bounds (step.rs: `instability_bounds`): ends closing in or
// separating too fast, a spring stretched too far.
fn spring_bits(longest: f32) -> u32 {
    return select(0u, UNSTABLE_TOO_FAST, fastest_rate > P.max_rate)
        | select(0u, UNSTABLE_OVERSTRETCHED, longest > P.max_length);
}

fn begin_stats(local: u32) {
    if local == 0u {
        atomicStore(&wg_longest, 0u);
        atomicStore(&wg_moved, 0u);
        atomicStore(&wg_bad, 0u);
    }
    workgroupBarrier();
}

// One global atomic per workgroup, not per particle.
fn end_stats(local: u32, longest_bits: u32, moved: u32, bad: u32) {
    atomicMax(&wg_longest, longest_bits);
    atomicMax(&wg_moved, moved);
    atomicOr(&wg_bad, bad);
    workgroupBarrier();
    if local == 0u {
        atomicMax(&stats[0], atomicLoad(&wg_longest));
        atomicMax(&stats[1], atomicLoad(&wg_moved));
        let b = atomicLoad(&wg_bad);
        if b != 0u {
            atomicOr(&stats[2], b);
        }
    }
}

// Stages 1, 2 and 4 fused: the fast path.
@compute @workgroup_size(WORKGROUP)
fn integrate(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    begin_stats(local);
    let n = P.n;
    var longest_bits = 0u;
    var moved = 0u;
    var bad = 0u;
    for (var i = gid.x; i < n; i += P.stride) {
        let x = load_pos(i, n);
        let v = load_vel(i, n);
        let f = forces(i, n, x, v);
        let m = collide_walls(integrate_particle(i, x, v, f.xyz), x);
        store(i, n, m);
        let mb = moved_bits(x, m);
        longest_bits = max(longest_bits, bitcast<u32>(f.w));
        moved = max(moved, mb.x);
        bad |= mb.y | spring_bits(f.w);
    }
    end_stats(local, longest_bits, moved, bad);
}

// Stages 1 and 2 only; `collide` finishes the integration.
@compute @workgroup_size(WORKGROUP)
fn integrate_free(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    begin_stats(local);
    let n = P.n;
    var longest_bits = 0u;
    var bad = 0u;
    for (var i = gid.x; i < n; i += P.stride) {
        let x = load_pos(i, n);
        let v = load_vel(i, n);
        let f = forces(i, n, x, v);
        store(i, n, integrate_particle(i, x, v, f.xyz));
        longest_bits = max(longest_bits, bitcast<u32>(f.w));
        bad |= spring_bits(f.w);
    }
    end_stats(local, longest_bits, 0u, bad);
}

// Stage 4, the walls, on the back buffers in place.
@compute @workgroup_size(WORKGROUP)
fn collide(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = P.n;
    for (var i = gid.x; i < n; i += P.stride) {
        store(i, n, collide_walls(load_out(i, n), load_pos(i, n)));
    }
}

// The move and finiteness statistics of the split order, after the tools.
@compute @workgroup_size(WORKGROUP)
fn measure(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    begin_stats(local);
    let n = P.n;
    var moved = 0u;
    var bad = 0u;
    for (var i = gid.x; i < n; i += P.stride) {
        let mb = moved_bits(load_pos(i, n), load_out(i, n));
        moved = max(moved, mb.x);
        bad |= mb.y;
    }
    end_stats(local, 0u, moved, bad);
}

// ---------------------------------------------------------------------------------------
// The large-step solver, `integrator = "vbd"` (sectio-core's step/vbd.rs, which has the
// method): one integration is `vbd_begin`, `solver.iterations` sweeps of 27 `vbd_sweep`
// dispatches (one per colour (ix, iy, iz) mod 3, in the CPU's order), `vbd_springs` and
// `vbd_finish`. During the sweeps the back position buffer holds each particle's
// displacement d from x(t) (the front buffer) and the back velocity buffer the walls'
// reaction on it in its last update (the friction's lagged normal force, zero at the
// start of each integration, as on the CPU); `vbd_finish` turns them into x(t) + d and
// v = d/h with the walls' bounce.

struct Colour {
    // ix, iy, iz mod 3 of this dispatch's particles
    a: vec3<u32>,
    _pad: u32,
}

@group(1) @binding(0) var<uniform> colour: Colour;

const VBD_STICK_SPEED: f32 = 1e-3;

fn load_d(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(pos_out[i], pos_out[n + i], pos_out[2u * n + i]);
}

fn store_d(i: u32, n: u32, d: vec3<f32>) {
    pos_out[i] = d.x;
    pos_out[n + i] = d.y;
    pos_out[2u * n + i] = d.z;
}

fn load_reaction(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(vel_out[i], vel_out[n + i], vel_out[2u * n + i]);
}

fn store_reaction(i: u32, n: u32, r: vec3<f32>) {
    vel_out[i] = r.x;
    vel_out[n + i] = r.y;
    vel_out[2u * n + i] = r.z;
}

fn is_finite3(v: vec3<f32>) -> bool {
    return !(non_finite(v.x) || non_finite(v.y) || non_finite(v.z));
}

// d shortened on each axis where x(t) + d would leave the room, so that it ends on the wall.
fn vbd_in_room(xt: vec3<f32>, d: vec3<f32>) -> vec3<f32> {
    if !is_finite3(d) {
        return d;
    }
    let x = xt + d;
    let c = clamp(x, P.room_min, P.room_max);
    return select(c - xt, d, x == c);
}

// A symmetric 3x3 matrix as (xx, yy, zz) and (xy, xz, yz).
struct Sym3 {
    d: vec3<f32>,
    o: vec3<f32>,
}

fn sym_mul(h: Sym3, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        h.d.x * v.x + h.o.x * v.y + h.o.y * v.z,
        h.o.x * v.x + h.d.y * v.y + h.o.z * v.z,
        h.o.y * v.x + h.o.z * v.y + h.d.z * v.z,
    );
}

// H⁻¹ f by the adjugate, H scaled by its largest diagonal entry first (its determinant is
// cubic in the entries, which f32 could not hold for the stiffest materials).
fn sym_solve(h: Sym3, f: vec3<f32>) -> vec3<f32> {
    let s = 1.0 / max(max(h.d.x, h.d.y), h.d.z);
    let a = h.d.x * s;
    let d = h.d.y * s;
    let g = h.d.z * s;
    let b = h.o.x * s;
    let c = h.o.y * s;
    let e = h.o.z * s;
    let fs = f * s;
    let ca = d * g - e * e;
    let cb = c * e - b * g;
    let cc = b * e - c * d;
    let det = a * ca + b * cb + c * cc;
    let cd = a * g - c * c;
    let ce = b * c - a * e;
    let cg = a * d - b * b;
    return vec3<f32>(
        ca * fs.x + cb * fs.y + cc * fs.z,
        cb * fs.x + cd * fs.y + ce * fs.z,
        cc * fs.x + ce * fs.y + cg * fs.z,
    ) / det;
}

// The matrix with axis k's row and column replaced by the identity's.
fn sym_fixing(h: Sym3, k: u32) -> Sym3 {
    var r = h;
    r.d[k] = 1.0;
    if k == 0u {
        r.o.x = 0.0;
        r.o.y = 0.0;
    } else if k == 1u {
        r.o.x = 0.0;
        r.o.z = 0.0;
    } else {
        r.o.y = 0.0;
        r.o.z = 0.0;
    }
    return r;
}

// step/vbd.rs `add_friction`.
fn vbd_friction(k: u32, normal: f32, di: vec3<f32>, h: ptr<function, Sym3>, f: ptr<function, vec3<f32>>) {
    if P.friction <= 0.0 || normal <= 0.0 {
        return;
    }
    let a = (k + 1u) % 3u;
    let b = (k + 2u) % 3u;
    let slip = sqrt(di[a] * di[a] + di[b] * di[b]);
    let kappa = P.friction * normal / max(slip, VBD_STICK_SPEED * P.h);
    (*f)[a] -= kappa * di[a];
    (*f)[b] -= kappa * di[b];
    (*h).d[a] += kappa;
    (*h).d[b] += kappa;
}

// The Newton step of particle i (step/vbd.rs `Sweep::update` and `step_within_walls`).
fn vbd_update(i: u32, n: u32) {
    let h = P.h;
    let inv_h = 1.0 / h;
    let im = inv_mass[i];
    let mass = 1.0 / im;
    let xt = load_pos(i, n);
    let di = load_d(i, n);
    let xi = xt + di;
    let vi = di * inv_h;
    let inertia = mass * inv_h * inv_h;
    var f = inertia * (load_vel(i, n) * h - di) + mass * P.gravity - P.drag * (vi - P.wind);
    var hess = Sym3(vec3<f32>(inertia + P.drag * inv_h), vec3<f32>(0.0));
    var bits = alive[i];
    let table = body_of(i) * BITS;
    while bits != 0u {
        let b = firstTrailingBit(bits);
        bits = bits & (bits - 1u);
        let j = u32(i32(i) + P.bit_offset[b].w);
        let dj = load_d(j, n);
        let d = (load_pos(j, n) - xt) + (dj - di);
        let len = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
        if len <= 0.0 {
            continue;
        }
        let inv_len = 1.0 / len;
        let nn = d * inv_len;
        let share = spring_share(i, j, b);
        let s = P.bit_spring[table + b];
        let k = s.x * share;
        // c/h: the damping of the ends' relative velocity (dj − di)/h, as on the CPU.
        let ch = s.y * inv_h * share;
        let along = k * (len - s.z) + ch * dot(dj - di, nn);
        f += along * nn;
        let transverse = k * max(1.0 - s.z * inv_len, 0.0);
        let a = k + ch - transverse;
        hess.d += a * nn * nn + vec3<f32>(transverse);
        hess.o += a * vec3<f32>(nn.x * nn.y, nn.x * nn.z, nn.y * nn.z);
    }
    let slot = flags[i] >> 8u;
    if slot != 0u {
        let fa = forces_in[2u * (slot - 1u)];
        let fb = forces_in[2u * (slot - 1u) + 1u];
        f += fa.xyz + (fb.xyz - fa.w * xi) - fb.w * vi;
        hess.d += vec3<f32>(fa.w + fb.w * inv_h);
    }
    // The walls as constraints, with friction on the held axes.
    let last = load_reaction(i, n);
    var d = di + sym_solve(hess, f);
    var held = vec3<bool>(false);
    var on_wall = d;
    var rubbed = vec3<bool>(false);
    if is_finite3(d) {
        for (var pass_no = 0u; pass_no < 3u; pass_no++) {
            let clamped = vbd_in_room(xt, d);
            var more = false;
            for (var k = 0u; k < 3u; k++) {
                if clamped[k] != d[k] && !held[k] {
                    held[k] = true;
                    on_wall[k] = clamped[k];
                    more = true;
                }
            }
            if !more {
                break;
            }
            for (var k = 0u; k < 3u; k++) {
                if held[k] && !rubbed[k] {
                    rubbed[k] = true;
                    vbd_friction(k, abs(last[k]), di, &hess, &f);
                }
            }
            var prescribed = vec3<f32>(0.0);
            for (var k = 0u; k < 3u; k++) {
                if held[k] {
                    prescribed[k] = on_wall[k] - di[k];
                }
            }
            var rest = f - sym_mul(hess, prescribed);
            var reduced = hess;
            for (var k = 0u; k < 3u; k++) {
                if held[k] {
                    reduced = sym_fixing(reduced, k);
                    rest[k] = prescribed[k];
                }
            }
            d = di + sym_solve(reduced, rest);
            for (var k = 0u; k < 3u; k++) {
                if held[k] {
                    d[k] = on_wall[k];
                }
            }
        }
        d = vbd_in_room(xt, d);
    }
    let r = sym_mul(hess, d - di) - f;
    store_d(i, n, d);
    store_reaction(i, n, select(vec3<f32>(0.0), r, held));
}

// The start of the sweeps: d = h·v(t), on the walls where it would leave the room; none
// for a held particle.
@compute @workgroup_size(WORKGROUP)
fn vbd_begin(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = P.n;
    for (var i = gid.x; i < n; i += P.stride) {
        var d = vec3<f32>(0.0);
        if (flags[i] & FLAG_PINNED) == 0u {
            d = vbd_in_room(load_pos(i, n), load_vel(i, n) * P.h);
        }
        store_d(i, n, d);
        store_reaction(i, n, vec3<f32>(0.0));
    }
}

// One colour's Newton steps: the particles with (ix, iy, iz) = colour.a mod 3.
@compute @workgroup_size(WORKGROUP)
fn vbd_sweep(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = P.n;
    let a = colour.a;
    let cx = (P.nx + 2u - a.x) / 3u;
    let cy = (P.ny + 2u - a.y) / 3u;
    let cz = (P.nz + 2u - a.z) / 3u;
    let count = cx * cy * cz;
    for (var t = gid.x; t < count; t += P.stride) {
        let ez = t % cz;
        let ey = (t / cz) % cy;
        let ex = t / (cz * cy);
        let i = ((a.x + 3u * ex) * P.ny + (a.y + 3u * ey)) * P.nz + (a.z + 3u * ez);
        if (flags[i] & FLAG_PINNED) == 0u {
            vbd_update(i, n);
        }
    }
}

// The longest alive spring at the new positions (each spring once, from its even bit).
@compute @workgroup_size(WORKGROUP)
fn vbd_springs(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    begin_stats(local);
    let n = P.n;
    var longest = 0.0;
    for (var i = gid.x; i < n; i += P.stride) {
        var bits = alive[i] & 0x555555u;
        let xi = load_pos(i, n) + load_d(i, n);
        while bits != 0u {
            let b = firstTrailingBit(bits);
            bits = bits & (bits - 1u);
            let j = u32(i32(i) + P.bit_offset[b].w);
            let d = load_pos(j, n) + load_d(j, n) - xi;
            longest = max(longest, sqrt(d.x * d.x + d.y * d.y + d.z * d.z));
        }
    }
    let bad = select(0u, UNSTABLE_OVERSTRETCHED, longest > P.max_length);
    end_stats(local, bitcast<u32>(longest), 0u, bad);
}

// x = x(t) + d, v = d/h; on an axis a wall held, the bounce of the incoming velocity for
// an impact and 0 for a resting contact; pinned particles stay, at rest.
@compute @workgroup_size(WORKGROUP)
fn vbd_finish(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    begin_stats(local);
    let n = P.n;
    var moved = 0u;
    var bad = 0u;
    for (var i = gid.x; i < n; i += P.stride) {
        let xt = load_pos(i, n);
        let vt = load_vel(i, n);
        let d = load_d(i, n);
        var m = Moved(xt + d, d / P.h);
        let r = load_reaction(i, n);
        for (var k = 0u; k < 3u; k++) {
            if r[k] != 0.0 {
                let into = (r[k] > 0.0 && vt[k] < 0.0) || (r[k] < 0.0 && vt[k] > 0.0);
                if into && is_impact(vt[k], xt[k], k) {
                    m.v[k] = -P.restitution * vt[k];
                } else {
                    m.v[k] = 0.0;
                }
            }
        }
        if (flags[i] & FLAG_PINNED) != 0u {
            m = Moved(xt, vec3<f32>(0.0));
        }
        store(i, n, m);
        let mb = moved_bits(xt, m);
        moved = max(moved, mb.x);
        bad |= mb.y;
    }
    end_stats(local, 0u, moved, bad);
}
