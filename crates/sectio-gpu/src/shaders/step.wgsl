// One integration of the lattice, one invocation per particle (the paper's OpenCL work
// item): gather the particle's alive springs, add gravity, air drag and its external
// force, integrate (symplectic Euler or the paper's scheme), keep pinned particles in
// place, then put it back inside the room with restitution and Coulomb friction.
// The same formulas, in the same order per particle, as the CPU stepper (step.rs); only
// the order the 24 spring terms are summed in differs.
//
// Positions and velocities are struct-of-arrays in one buffer each: x at [i], y at
// [n + i], z at [2n + i]. They are read from the front buffers and written to the back
// ones (Jacobi style); the host swaps them after each integration.

struct StepParams {
    // nx, ny, nz, n
    dims: vec4<u32>,
    // invocations per dispatch row (grid stride), integrator (0 symplectic Euler,
    // 1 paper), friction on (1) or off (0), unused
    mode: vec4<u32>,
    // gravity.xyz, h (one integration [s])
    gravity_h: vec4<f32>,
    // wind.xyz, drag / mass
    wind_drag: vec4<f32>,
    // room min.xyz, restitution
    room_min: vec4<f32>,
    // room max.xyz, friction coefficient
    room_max: vec4<f32>,
    // 1 / mass, unused ×3
    inv_mass: vec4<f32>,
    // per bit: offset dx, dy, dz and the index offset
    bit_offset: array<vec4<i32>, 24>,
    // per bit: stiffness, damping, rest length, unused
    bit_spring: array<vec4<f32>, 24>,
}

@group(0) @binding(0) var<uniform> P: StepParams;
@group(0) @binding(1) var<storage, read> pos_in: array<f32>;
@group(0) @binding(2) var<storage, read> vel_in: array<f32>;
@group(0) @binding(3) var<storage, read> alive: array<u32>;
// bit 0: pinned; bits 8..31: 1 + the particle's slot in `forces`, or 0 for none
@group(0) @binding(4) var<storage, read> flags: array<u32>;
// Two vec4 per slot: (constant force.xyz, Σ stiffness), (Σ stiffness·target.xyz,
// Σ damping); the force is F + Σk·t − Σk·x − Σc·v, evaluated every integration.
@group(0) @binding(5) var<storage, read> forces: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> pos_out: array<f32>;
@group(0) @binding(7) var<storage, read_write> vel_out: array<f32>;
// [0] bits of the longest alive spring, [1] bits of the largest squared move (both since
// the step began), [2] non-zero once anything became non-finite (sticky), [3] unused
@group(0) @binding(8) var<storage, read_write> stats: array<atomic<u32>, 4>;

var<workgroup> wg_longest: atomic<u32>;
var<workgroup> wg_moved: atomic<u32>;
var<workgroup> wg_bad: atomic<u32>;

const WORKGROUP: u32 = 256u;
const EXPONENT: u32 = 0x7f800000u;

fn load_pos(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(pos_in[i], pos_in[n + i], pos_in[2u * n + i]);
}

fn load_vel(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(vel_in[i], vel_in[n + i], vel_in[2u * n + i]);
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
fn spring_force(i: u32, n: u32, x: vec3<f32>, v: vec3<f32>) -> vec4<f32> {
    var f = vec3<f32>(0.0);
    var longest = 0.0;
    var bits = alive[i];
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
        let dv = load_vel(j, n) - v;
        let closing = dv.x * d.x + dv.y * d.y + dv.z * d.z;
        let s = P.bit_spring[b];
        let along = (s.x * (len - s.z) + s.y * (closing * inv)) * inv;
        f += along * d;
        longest = max(longest, len);
    }
    return vec4<f32>(f, longest);
}

@compute @workgroup_size(256)
fn integrate(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    if local == 0u {
        atomicStore(&wg_longest, 0u);
        atomicStore(&wg_moved, 0u);
        atomicStore(&wg_bad, 0u);
    }
    workgroupBarrier();
    let n = P.dims.w;
    let h = P.gravity_h.w;
    let lo = P.room_min.xyz;
    let hi = P.room_max.xyz;
    let e = P.room_min.w;
    let mu = P.room_max.w;
    var longest_bits = 0u;
    var moved_bits = 0u;
    var bad = 0u;
    for (var i = gid.x; i < n; i += P.mode.x) {
        let x = load_pos(i, n);
        let v = load_vel(i, n);
        let sf = spring_force(i, n, x, v);
        var f = sf.xyz;
        let fl = flags[i];
        let slot = fl >> 8u;
        if slot != 0u {
            let a = forces[2u * (slot - 1u)];
            let b = forces[2u * (slot - 1u) + 1u];
            f += a.xyz + (b.xyz - a.w * x) - b.w * v;
        }
        let a = f * P.inv_mass.x + P.gravity_h.xyz - P.wind_drag.w * (v - P.wind_drag.xyz);
        var x1: vec3<f32>;
        var v1: vec3<f32>;
        if P.mode.y == 0u {
            v1 = v + a * h;
            x1 = x + v1 * h;
        } else {
            x1 = x + v * h + a * (0.5 * h * h);
            v1 = v + a * h;
        }
        if (fl & 1u) != 0u {
            x1 = x;
            v1 = vec3<f32>(0.0);
        }
        // Walls: clamp, reflect the normal velocity, remember the impulse for friction.
        var impulse = vec3<f32>(0.0);
        for (var k = 0u; k < 3u; k++) {
            let p = x1[k];
            let hit = (p < lo[k] && v1[k] < 0.0) || (p > hi[k] && v1[k] > 0.0);
            x1[k] = min(max(p, lo[k]), hi[k]);
            if hit {
                impulse[k] = (1.0 + e) * abs(v1[k]);
                v1[k] = -e * v1[k];
            }
        }
        if P.mode.z != 0u {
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
        pos_out[i] = x1.x;
        pos_out[n + i] = x1.y;
        pos_out[2u * n + i] = x1.z;
        vel_out[i] = v1.x;
        vel_out[n + i] = v1.y;
        vel_out[2u * n + i] = v1.z;
        let dx = x1 - x;
        let moved2 = dx.x * dx.x + dx.y * dx.y + dx.z * dx.z;
        longest_bits = max(longest_bits, bitcast<u32>(sf.w));
        moved_bits = max(moved_bits, bitcast<u32>(moved2));
        if non_finite(moved2) || non_finite(v1.x) || non_finite(v1.y) || non_finite(v1.z) {
            bad = 1u;
        }
    }
    // One global atomic per workgroup, not per particle.
    atomicMax(&wg_longest, longest_bits);
    atomicMax(&wg_moved, moved_bits);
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
