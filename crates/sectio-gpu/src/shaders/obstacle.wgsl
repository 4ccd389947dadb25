// The blade as an obstacle (obstacle.rs): after the walls, each particle the blade has
// passed whose motion crossed the plane to the wrong side through the blade's body is put
// back on the plane, its velocity toward the wrong side taken out and friction applied. The same
// formulas, in the same order, as `Obstacle::correct`.

// The constants in capitals (WORKGROUP, FLAG_PINNED) come from the prelude that
// uniforms.rs writes from sectio-core's definitions.

// The same members, in the same order, as `ObstacleParams` in uniforms.rs.
struct ObstacleParams {
    anchor: vec3<f32>,
    length: f32,
    u: vec3<f32>,
    width: f32,
    d: vec3<f32>,
    travel: f32,
    normal: vec3<f32>,
    friction: f32,
    n: u32,
    stride: u32,
    compliance: f32,
    h: f32,
    // particles in `passed`
    count: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    // the room: no correction puts a particle outside it
    room_min: vec3<f32>,
    _pad3: u32,
    room_max: vec3<f32>,
    _pad4: u32,
}

@group(0) @binding(0) var<uniform> O: ObstacleParams;
@group(0) @binding(1) var<storage, read_write> pos_out: array<f32>;
@group(0) @binding(2) var<storage, read_write> vel_out: array<f32>;
@group(0) @binding(3) var<storage, read> inv_mass: array<f32>;
@group(0) @binding(4) var<storage, read> flags: array<u32>;
// The particles the blade passed, in the order it passed them: the index, bit 31 set
// for the negative side (`SideLabels::passed_words`).
@group(0) @binding(5) var<storage, read> passed: array<u32>;
// The positions the integration started from (the front buffer).
@group(0) @binding(6) var<storage, read> pos_in: array<f32>;

fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

// Blade::frame of blade.rs: along the edge, along −d, along n.
fn frame(p: vec3<f32>) -> vec3<f32> {
    let r = p - O.anchor;
    return vec3<f32>(dot3(r, O.u), -dot3(r, O.d), dot3(r, O.normal));
}

@compute @workgroup_size(WORKGROUP)
fn hold_back(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = O.n;
    for (var k = gid.x; k < O.count; k += O.stride) {
        let word = passed[k];
        let i = word & 0x7fffffffu;
        if (flags[i] & FLAG_PINNED) != 0u {
            continue;
        }
        let s = select(1.0, -1.0, (word >> 31u) != 0u);
        let x = vec3<f32>(pos_out[i], pos_out[n + i], pos_out[2u * n + i]);
        let f = frame(x);
        if s * f.z >= 0.0 {
            continue;
        }
        let f0 = frame(vec3<f32>(pos_in[i], pos_in[n + i], pos_in[2u * n + i]));
        if s * f0.z < 0.0 {
            continue;
        }
        let t = f0.z / (f0.z - f.z);
        let c = f0 + (f - f0) * t;
        let through = c.x >= 0.0 && c.x <= O.length && c.y <= O.travel
            && c.y >= O.travel - O.width;
        if !through {
            continue;
        }
        let nn = O.normal;
        let w = inv_mass[i];
        let fraction = w / (w + O.compliance / (O.h * O.h));
        let x1 = clamp(x - nn * (f.z * fraction), O.room_min, O.room_max);
        let v = vec3<f32>(vel_out[i], vel_out[n + i], vel_out[2u * n + i]);
        let vn = dot3(v, nn);
        var v1 = v;
        if s * vn < 0.0 {
            let dv = vn * fraction;
            v1 = v1 - nn * dv;
            let along = dot3(v1, nn);
            let tangential = v1 - nn * along;
            let speed = sqrt(dot3(tangential, tangential));
            let loss = O.friction * abs(dv);
            var keep = 0.0;
            if speed > loss {
                keep = 1.0 - loss / speed;
            }
            v1 = nn * dot3(v1, nn) + tangential * keep;
        }
        pos_out[i] = x1.x;
        pos_out[n + i] = x1.y;
        pos_out[2u * n + i] = x1.z;
        vel_out[i] = v1.x;
        vel_out[n + i] = v1.y;
        vel_out[2u * n + i] = v1.z;
    }
}
