// One blade step on the GPU: the same three algorithms and predicates as cut.rs.
//
// - `prefilter` (bounding volume and swept): every particle inside the query box grown by
//   the reach, and no farther from the plane than the reach, is appended to `candidates`.
//   Both ends of any spring the step can cut pass it (an end of a cut spring is never
//   farther from the other end than the spring is long, and the reach bounds every
//   alive spring's length), so each end can decide for itself.
// - `prepare` turns the candidate count into the indirect dispatch of `cut_springs`.
// - `cut_springs`: each particle tests its own alive springs and clears its own bits; the
//   predicate is symmetric in the two ends, so the other end clears the twin bit, and no
//   two invocations ever write the same mask. The lower end appends the broken spring
//   (particle, bit) to `broken`. Brute force runs it over every particle, the others over
//   the candidates.

struct CutParams {
    // nx, ny, nz, n
    dims: vec4<u32>,
    // invocations per dispatch (grid stride), algorithm (0 brute, 1 bounding volume,
    // 2 swept), capacity of `broken` in springs, brute force (1) or candidates (0)
    mode: vec4<u32>,
    // anchor.xyz, edge length
    anchor_len: vec4<f32>,
    // u.xyz (along the edge), width
    u_width: vec4<f32>,
    // d.xyz (blade direction), travel at the step's start
    d_from: vec4<f32>,
    // n.xyz (plane normal), travel at the step's end
    n_to: vec4<f32>,
    // query box before growing by the reach; lo.w: start of the swept range,
    // hi.w: rounding margin added to the reach
    box_lo: vec4<f32>,
    box_hi: vec4<f32>,
    // paper: start of the blade rectangle (to − width), unused ×3
    paper: vec4<f32>,
    bit_offset: array<vec4<i32>, 24>,
}

@group(0) @binding(0) var<uniform> C: CutParams;
@group(0) @binding(1) var<storage, read> pos: array<f32>;
@group(0) @binding(2) var<storage, read_write> alive: array<u32>;
// the step's stats: [0] bits of the longest spring, [1] bits of the largest squared move
@group(0) @binding(3) var<storage, read> stats: array<u32, 4>;
// [0] count, then particle indices
@group(0) @binding(4) var<storage, read_write> candidates: array<atomic<u32>>;
// [0] count, [1] unused, then (lower particle, bit) pairs
@group(0) @binding(5) var<storage, read_write> broken: array<atomic<u32>>;
// In a group of its own: the cut kernel's indirect dispatch reads it, and a buffer may
// not be bound for writing in the dispatch that reads it as arguments.
@group(1) @binding(0) var<storage, read_write> indirect: array<u32, 4>;

var<workgroup> wg_count: atomic<u32>;
var<workgroup> wg_base: u32;

fn load_pos(i: u32, n: u32) -> vec3<f32> {
    return vec3<f32>(pos[i], pos[n + i], pos[2u * n + i]);
}

// Coordinates in the blade's frame, measured from the anchor: along the edge, along −d
// (the travel axis) and along n (signed distance to the plane).
fn frame(p: vec3<f32>) -> vec3<f32> {
    let r = p - C.anchor_len.xyz;
    let u = C.u_width.xyz;
    let d = C.d_from.xyz;
    let nn = C.n_to.xyz;
    return vec3<f32>(
        r.x * u.x + r.y * u.y + r.z * u.z,
        -(r.x * d.x + r.y * d.y + r.z * d.z),
        r.x * nn.x + r.y * nn.y + r.z * nn.z,
    );
}

fn opposite(si: f32, sj: f32) -> bool {
    return (si >= 0.0) != (sj >= 0.0);
}

fn analysed(f: vec3<f32>) -> bool {
    return f.x >= 0.0 && f.x <= C.anchor_len.w && f.y <= C.n_to.w && f.y >= C.paper.x;
}

fn paper_cuts(fi: vec3<f32>, fj: vec3<f32>) -> bool {
    return opposite(fi.z, fj.z) && (analysed(fi) || analysed(fj));
}

// Exact test; `lo` is the end with the lower particle index.
fn swept_cuts(lo: vec3<f32>, hi: vec3<f32>) -> bool {
    if !opposite(lo.z, hi.z) {
        return false;
    }
    let t = lo.z / (lo.z - hi.z);
    let x = lo + (hi - lo) * t;
    return x.x >= 0.0 && x.x <= C.anchor_len.w && x.y >= C.box_lo.w && x.y < C.n_to.w;
}

fn reach() -> f32 {
    let r = bitcast<f32>(stats[0]) + 2.0 * sqrt(bitcast<f32>(stats[1]));
    return r * (1.0 + 1e-4) + C.box_hi.w;
}

@compute @workgroup_size(256)
fn prefilter(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let n = C.dims.w;
    let r = reach();
    let lo = C.box_lo.xyz - vec3<f32>(r);
    let hi = C.box_hi.xyz + vec3<f32>(r);
    // The grid-stride loop runs the same number of rounds in every invocation of a
    // workgroup, so the barriers stay in uniform control flow.
    let rounds = (n + C.mode.x - 1u) / C.mode.x;
    for (var round = 0u; round < rounds; round++) {
        if local == 0u {
            atomicStore(&wg_count, 0u);
        }
        workgroupBarrier();
        let i = gid.x + round * C.mode.x;
        var slot = 0xffffffffu;
        if i < n {
            let p = load_pos(i, n);
            let inside = all(p >= lo) && all(p <= hi);
            if inside && abs(frame(p).z) <= r {
                slot = atomicAdd(&wg_count, 1u);
            }
        }
        workgroupBarrier();
        if local == 0u {
            wg_base = atomicAdd(&candidates[0], atomicLoad(&wg_count));
        }
        workgroupBarrier();
        if slot != 0xffffffffu {
            atomicStore(&candidates[1u + wg_base + slot], i);
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(1)
fn prepare() {
    let count = atomicLoad(&candidates[0]);
    indirect[0] = min((count + 255u) / 256u, 65535u);
    indirect[1] = 1u;
    indirect[2] = 1u;
}

@compute @workgroup_size(256)
fn cut_springs(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = C.dims.w;
    let brute = C.mode.w != 0u;
    var count = n;
    if !brute {
        count = atomicLoad(&candidates[0]);
    }
    let stride = select(256u * min((count + 255u) / 256u, 65535u), C.mode.x, brute);
    for (var k = gid.x; k < count; k += stride) {
        var i = k;
        if !brute {
            i = atomicLoad(&candidates[1u + k]);
        }
        let fi = frame(load_pos(i, n));
        let mask = alive[i];
        var keep = mask;
        var bits = mask;
        while bits != 0u {
            let b = firstTrailingBit(bits);
            bits = bits & (bits - 1u);
            let j = u32(i32(i) + C.bit_offset[b].w);
            let fj = frame(load_pos(j, n));
            var cuts: bool;
            if C.mode.y == 2u {
                if i < j {
                    cuts = swept_cuts(fi, fj);
                } else {
                    cuts = swept_cuts(fj, fi);
                }
            } else {
                cuts = paper_cuts(fi, fj);
            }
            if cuts {
                keep = keep & ~(1u << b);
                if i < j {
                    let s = atomicAdd(&broken[0], 1u);
                    if s < C.mode.z {
                        atomicStore(&broken[2u + 2u * s], i);
                        atomicStore(&broken[3u + 2u * s], b);
                    }
                }
            }
        }
        if keep != mask {
            alive[i] = keep;
        }
    }
}
