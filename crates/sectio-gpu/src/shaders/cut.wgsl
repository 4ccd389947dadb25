// One blade move on the GPU: the same three algorithms and predicates as cut.rs.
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

// The constants in capitals (BITS, WORKGROUP, MAX_GROUPS, CUT_*, REACH_*) come from the
// prelude that uniforms.rs writes from sectio-core's definitions.

// The same members, in the same order, as `CutParams` in uniforms.rs (a test compares
// the two layouts through naga).
struct CutParams {
    nx: u32,
    ny: u32,
    nz: u32,
    n: u32,
    // invocations per dispatch (grid stride)
    stride: u32,
    algorithm: u32,
    // capacity of `broken` in springs
    capacity: u32,
    _pad0: u32,
    anchor: vec3<f32>,
    // edge length
    length: f32,
    // along the edge
    u: vec3<f32>,
    width: f32,
    // blade direction
    d: vec3<f32>,
    travel_from: f32,
    // plane normal
    normal: vec3<f32>,
    travel_to: f32,
    // query box before growing by the reach; start of the swept range
    box_lo: vec3<f32>,
    swept_start: f32,
    box_hi: vec3<f32>,
    // rounding margin added to the reach
    margin: f32,
    // paper: start of the blade rectangle (travel_to − width)
    paper_start: f32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
    bit_offset: array<vec4<i32>, BITS>,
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
    let r = p - C.anchor;
    let u = C.u;
    let d = C.d;
    let nn = C.normal;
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
    return f.x >= 0.0 && f.x <= C.length && f.y <= C.travel_to && f.y >= C.paper_start;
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
    return x.x >= 0.0 && x.x <= C.length && x.y >= C.swept_start && x.y < C.travel_to;
}

fn reach() -> f32 {
    // reach_bound and padded_reach of cut.rs
    let r = bitcast<f32>(stats[0]) + REACH_MOVE_FACTOR * sqrt(bitcast<f32>(stats[1]));
    return r * (1.0 + REACH_GROWTH) + C.margin;
}

@compute @workgroup_size(WORKGROUP)
fn prefilter(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let n = C.n;
    let r = reach();
    let lo = C.box_lo - vec3<f32>(r);
    let hi = C.box_hi + vec3<f32>(r);
    // The grid-stride loop runs the same number of rounds in every invocation of a
    // workgroup, so the barriers stay in uniform control flow.
    let rounds = (n + C.stride - 1u) / C.stride;
    for (var round = 0u; round < rounds; round++) {
        if local == 0u {
            atomicStore(&wg_count, 0u);
        }
        workgroupBarrier();
        let i = gid.x + round * C.stride;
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
    indirect[0] = min((count + WORKGROUP - 1u) / WORKGROUP, MAX_GROUPS);
    indirect[1] = 1u;
    indirect[2] = 1u;
}

@compute @workgroup_size(WORKGROUP)
fn cut_springs(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = C.n;
    let brute = C.algorithm == CUT_BRUTE;
    var count = n;
    if !brute {
        count = atomicLoad(&candidates[0]);
    }
    let stride = select(WORKGROUP * min((count + WORKGROUP - 1u) / WORKGROUP, MAX_GROUPS), C.stride, brute);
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
            if C.algorithm == CUT_SWEPT {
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
                    if s < C.capacity {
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
