// Particle contacts (contact.rs): a sorted spatial hash of the particles that can touch,
// rebuilt every integration by a counting sort (integer atomics count the buckets, a
// prefix sum places them, each bucket is then put in candidate order so that the result
// does not depend on the order the atomics ran in), then every candidate's partners, then
// Jacobi passes that gather each candidate's corrections. The same formulas, in the same
// order, as `ContactSolver` and `pair_correction` in sectio-core.
//
// The constants in capitals (WORKGROUP, MAX_BODIES, MAX_PARTNERS) come from the prelude
// that uniforms.rs writes from sectio-core's definitions.

// The same members, in the same order, as `ContactParams` in uniforms.rs.
struct ContactParams {
    // candidates
    count: u32,
    // buckets: a power of two, and that minus one
    table: u32,
    mask: u32,
    // workgroups of 256 buckets (the prefix sum's blocks)
    blocks: u32,
    // invocations of a dispatch over the candidates (the kernels use their own)
    stride: u32,
    ny: u32,
    nz: u32,
    // particles
    n: u32,
    distance: f32,
    inv_cell: f32,
    alpha_tilde: f32,
    gamma: f32,
    friction: f32,
    h: f32,
    // the partner lists' reach, d (1 + skin); the cells are this big
    reach: f32,
    _pad1: u32,
    room_min: vec3<f32>,
    _pad2: u32,
    room_max: vec3<f32>,
    _pad3: u32,
    // the spacing of each body, four per vector
    spacing: array<vec4<f32>, MAX_BODIES / 4u>,
}

@group(0) @binding(0) var<uniform> C: ContactParams;
@group(0) @binding(1) var<storage, read_write> pos_out: array<f32>;
@group(0) @binding(2) var<storage, read_write> vel_out: array<f32>;
// The positions the integration started from.
@group(0) @binding(3) var<storage, read> pos_in: array<f32>;
@group(0) @binding(4) var<storage, read> inv_mass: array<f32>;
// Per candidate: particle, piece, body | held << 8, unused.
@group(0) @binding(5) var<storage, read> cand: array<vec4<u32>>;
// Per candidate, three vectors: cell xyz and bucket; position correction; velocity
// correction (f32 bits).
@group(0) @binding(6) var<storage, read_write> slot_data: array<vec4<u32>>;
// [0, table]: bucket counts, then starts (table + 1 of them); [table + 1, 2 table + 1):
// fill counters; then one sum per block of the prefix sum.
@group(0) @binding(7) var<storage, read_write> table: array<atomic<u32>>;
// [0, count): candidates in (bucket, candidate) order; [count, 2 count): partners per
// candidate; [2 count, 3 count): its contacts still overlapping.
@group(0) @binding(8) var<storage, read_write> order: array<u32>;
// MAX_PARTNERS per candidate: partner slot, limit and the pair's λ so far (f32 bits).
@group(0) @binding(9) var<storage, read_write> partner: array<vec4<u32>>;
// The step's statistics: [1] is the largest squared move of the integration.
@group(0) @binding(10) var<storage, read_write> stats: array<atomic<u32>, 4>;

fn load3(b: u32, i: u32) -> vec3<f32> {
    if b == 0u {
        return vec3<f32>(pos_out[i], pos_out[C.n + i], pos_out[2u * C.n + i]);
    }
    return vec3<f32>(pos_in[i], pos_in[C.n + i], pos_in[2u * C.n + i]);
}

fn cell_hash(c: vec3<i32>) -> u32 {
    let x = bitcast<u32>(c.x) * 0x8da6b343u;
    let y = bitcast<u32>(c.y) * 0xd8163841u;
    let z = bitcast<u32>(c.z) * 0xcb1ab31fu;
    return (x ^ y ^ z) & C.mask;
}

fn grid_coords(i: u32) -> vec3<i32> {
    return vec3<i32>(i32(i / (C.ny * C.nz)), i32((i / C.nz) % C.ny), i32(i % C.nz));
}

// One of the 24 spring offsets: ±1 on one or two axes, or ±2 on one.
fn rest_neighbours(d: vec3<i32>) -> bool {
    let a = abs(d);
    var ones = 0u;
    var twos = 0u;
    var more = 0u;
    for (var k = 0u; k < 3u; k++) {
        if a[k] == 1 {
            ones += 1u;
        } else if a[k] == 2 {
            twos += 1u;
        } else if a[k] > 2 {
            more += 1u;
        }
    }
    return more == 0u && ((twos == 0u && (ones == 1u || ones == 2u)) || (twos == 1u && ones == 0u));
}

fn inverse_mass(c: vec4<u32>) -> f32 {
    if (c.z >> 8u) != 0u {
        return 0.0;
    }
    return inv_mass[c.x];
}

// Zero the bucket counts, the fill counters and the block sums.
@compute @workgroup_size(WORKGROUP)
fn clear(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    let total = 2u * C.table + 1u + C.blocks;
    for (var e = gid.x; e < total; e += stride) {
        atomicStore(&table[e], 0u);
    }
}

@compute @workgroup_size(WORKGROUP)
fn cells(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    for (var a = gid.x; a < C.count; a += stride) {
        let x = load3(0u, cand[a].x);
        let c = vec3<i32>(floor(x * C.inv_cell));
        let b = cell_hash(c);
        slot_data[3u * a] = vec4<u32>(bitcast<vec3<u32>>(c), b);
        atomicAdd(&table[b], 1u);
    }
}

var<workgroup> scan: array<u32, WORKGROUP>;

// Inclusive scan of `scan` across the workgroup (Hillis-Steele).
fn scan_workgroup(local: u32) {
    for (var off = 1u; off < WORKGROUP; off *= 2u) {
        workgroupBarrier();
        var add = 0u;
        if local >= off {
            add = scan[local - off];
        }
        workgroupBarrier();
        scan[local] += add;
    }
    workgroupBarrier();
}

// Exclusive prefix sum of each block of 256 bucket counts; the block's sum aside.
@compute @workgroup_size(WORKGROUP)
fn scan_blocks(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let e = wid.x * WORKGROUP + local;
    var v = 0u;
    if e < C.table {
        v = atomicLoad(&table[e]);
    }
    scan[local] = v;
    scan_workgroup(local);
    if e < C.table {
        atomicStore(&table[e], scan[local] - v);
    }
    if local == WORKGROUP - 1u {
        atomicStore(&table[2u * C.table + 1u + wid.x], scan[local]);
    }
}

// Exclusive prefix sum of the block sums, in one workgroup: each invocation adds up a
// run of blocks, the runs are scanned together, then each run is written out.
@compute @workgroup_size(WORKGROUP)
fn scan_sums(@builtin(local_invocation_index) local: u32) {
    let base = 2u * C.table + 1u;
    let per = (C.blocks + WORKGROUP - 1u) / WORKGROUP;
    let lo = min(local * per, C.blocks);
    let hi = min(lo + per, C.blocks);
    var run = 0u;
    for (var k = lo; k < hi; k++) {
        run += atomicLoad(&table[base + k]);
    }
    scan[local] = run;
    scan_workgroup(local);
    var at = scan[local] - run;
    for (var k = lo; k < hi; k++) {
        let s = atomicLoad(&table[base + k]);
        atomicStore(&table[base + k], at);
        at += s;
    }
    if local == WORKGROUP - 1u {
        atomicStore(&table[C.table], scan[local]);
    }
}

@compute @workgroup_size(WORKGROUP)
fn scan_add(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let e = wid.x * WORKGROUP + local;
    if e < C.table {
        let offset = atomicLoad(&table[2u * C.table + 1u + wid.x]);
        atomicAdd(&table[e], offset);
    }
}

@compute @workgroup_size(WORKGROUP)
fn scatter(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    for (var a = gid.x; a < C.count; a += stride) {
        let b = slot_data[3u * a].w;
        let at = atomicLoad(&table[b]) + atomicAdd(&table[C.table + 1u + b], 1u);
        order[at] = a;
    }
}

// Each bucket in candidate order (insertion sort: buckets hold a few entries).
@compute @workgroup_size(WORKGROUP)
fn sort_buckets(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    for (var b = gid.x; b < C.table; b += stride) {
        let lo = atomicLoad(&table[b]);
        let hi = atomicLoad(&table[b + 1u]);
        for (var e = lo + 1u; e < hi; e++) {
            let v = order[e];
            var k = e;
            while k > lo && order[k - 1u] > v {
                order[k] = order[k - 1u];
                k -= 1u;
            }
            order[k] = v;
        }
    }
}

// Every candidate's partners: the candidates within the lists' reach (rebuilt every
// integration here, so they hold every pair that touches),
// in the order of the 27 cells around it and of their buckets (`ContactSolver::search`).
@compute @workgroup_size(WORKGROUP)
fn partners(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    let d2 = C.reach * C.reach;
    for (var a = gid.x; a < C.count; a += stride) {
        let me = cand[a];
        let xi = load3(0u, me.x);
        let home = bitcast<vec3<i32>>(slot_data[3u * a].xyz);
        let ci = grid_coords(me.x);
        var found = 0u;
        for (var dx = -1; dx <= 1; dx++) {
            for (var dy = -1; dy <= 1; dy++) {
                for (var dz = -1; dz <= 1; dz++) {
                    let cell = home + vec3<i32>(dx, dy, dz);
                    let b = cell_hash(cell);
                    let hi = atomicLoad(&table[b + 1u]);
                    for (var e = atomicLoad(&table[b]); e < hi; e++) {
                        let s = order[e];
                        if s == a || any(bitcast<vec3<i32>>(slot_data[3u * s].xyz) != cell) {
                            continue;
                        }
                        let other = cand[s];
                        let r = xi - load3(0u, other.x);
                        if dot(r, r) >= d2 {
                            continue;
                        }
                        var limit = C.distance;
                        let body = me.z & 0xffu;
                        if (other.z & 0xffu) == body && other.y == me.y {
                            let off = grid_coords(other.x) - ci;
                            if rest_neighbours(off) {
                                continue;
                            }
                            let p = C.spacing[body / 4u][body % 4u];
                            limit = min(limit, p * length(vec3<f32>(off)));
                        }
                        if found < MAX_PARTNERS {
                            partner[a * MAX_PARTNERS + found] = vec4<u32>(s, bitcast<u32>(limit), 0u, 0u);
                            found += 1u;
                        }
                    }
                }
            }
        }
        order[C.count + a] = found;
    }
}

// How many of each candidate's partners still overlap it.
@compute @workgroup_size(WORKGROUP)
fn overlaps(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    for (var a = gid.x; a < C.count; a += stride) {
        let xi = load3(0u, cand[a].x);
        var c = 0u;
        let m = order[C.count + a];
        for (var k = 0u; k < m; k++) {
            let p = partner[a * MAX_PARTNERS + k];
            let limit = bitcast<f32>(p.y);
            let r = xi - load3(0u, cand[p.x].x);
            if dot(r, r) < limit * limit {
                c += 1u;
            }
        }
        order[2u * C.count + a] = c;
    }
}

// `pair_correction` of contact.rs: position in .xyz of the first, velocity of the second.
fn pair_correction(
    dx: vec3<f32>,
    dist: f32,
    before: f32,
    limit: f32,
    rel: vec3<f32>,
    wi: f32,
    wj: f32,
    lambda: f32,
    scale: f32,
    out: ptr<function, array<vec3<f32>, 2>>,
) -> f32 {
    let w = wi + wj;
    if w <= 0.0 {
        return 0.0;
    }
    let n = dx / dist;
    let depth = limit - dist;
    let along = dot(n, rel);
    let dlambda = (depth - C.alpha_tilde * lambda - C.gamma * along)
        / ((1.0 + C.gamma) * w + C.alpha_tilde);
    if dlambda <= 0.0 {
        return 0.0;
    }
    let normal = n * (wi * dlambda);
    let old = max(limit - before, 0.0);
    var fresh = 1.0;
    if C.alpha_tilde <= 0.0 {
        fresh = clamp((depth - old) / depth, 0.0, 1.0);
    }
    let tangential = rel - n * along;
    let t = length(tangential);
    let most = C.friction * dlambda * w;
    var keep = 1.0;
    if t > most {
        keep = most / t;
    }
    let friction = tangential * (-(wi / w) * keep);
    (*out)[0] += (normal + friction) * scale;
    (*out)[1] += (normal * fresh + friction) * scale;
    return dlambda * scale;
}

// One Jacobi pass: each candidate's corrections, gathered from its partners.
@compute @workgroup_size(WORKGROUP)
fn solve(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    for (var a = gid.x; a < C.count; a += stride) {
        var sum = array<vec3<f32>, 2>(vec3<f32>(0.0), vec3<f32>(0.0));
        let ca = order[2u * C.count + a];
        if ca != 0u {
            let me = cand[a];
            let xi = load3(0u, me.x);
            let xi0 = load3(1u, me.x);
            let wi = inverse_mass(me);
            let m = order[C.count + a];
            for (var k = 0u; k < m; k++) {
                let p = partner[a * MAX_PARTNERS + k];
                let limit = bitcast<f32>(p.y);
                let other = cand[p.x];
                let xj = load3(0u, other.x);
                let xj0 = load3(1u, other.x);
                let dx = xi - xj;
                let dist2 = dot(dx, dx);
                if dist2 >= limit * limit {
                    continue;
                }
                let dist = sqrt(dist2);
                if dist <= 1e-6 * limit {
                    continue;
                }
                let rel = (xi - xi0) - (xj - xj0);
                let before = distance(xi0, xj0);
                let scale = 1.0 / f32(max(ca, order[2u * C.count + p.x]));
                let lambda = bitcast<f32>(p.z);
                let grew = pair_correction(
                    dx, dist, before, limit, rel, wi, inverse_mass(other), lambda, scale, &sum,
                );
                partner[a * MAX_PARTNERS + k].z = bitcast<u32>(lambda + grew);
            }
        }
        slot_data[3u * a + 1u] = vec4<u32>(bitcast<vec3<u32>>(sum[0]), 0u);
        slot_data[3u * a + 2u] = vec4<u32>(bitcast<vec3<u32>>(sum[1]), 0u);
    }
}

// Apply each candidate's corrections; the largest move goes into the step's statistics.
@compute @workgroup_size(WORKGROUP)
fn apply(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let stride = groups.x * WORKGROUP;
    let n = C.n;
    for (var a = gid.x; a < C.count; a += stride) {
        let dp = bitcast<vec3<f32>>(slot_data[3u * a + 1u].xyz);
        if all(dp == vec3<f32>(0.0)) {
            continue;
        }
        let dv = bitcast<vec3<f32>>(slot_data[3u * a + 2u].xyz);
        let i = cand[a].x;
        let x = load3(0u, i);
        let wanted = x + dp;
        let clamped = min(max(wanted, C.room_min), C.room_max);
        let v = vec3<f32>(vel_out[i], vel_out[n + i], vel_out[2u * n + i])
            + (dv + (clamped - wanted)) / C.h;
        pos_out[i] = clamped.x;
        pos_out[n + i] = clamped.y;
        pos_out[2u * n + i] = clamped.z;
        vel_out[i] = v.x;
        vel_out[n + i] = v.y;
        vel_out[2u * n + i] = v.z;
        let moved = clamped - load3(1u, i);
        atomicMax(&stats[1], bitcast<u32>(dot(moved, moved)));
    }
}
