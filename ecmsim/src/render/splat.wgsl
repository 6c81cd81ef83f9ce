// Point splatting for the wgpu backend; the rules are those of `render/mod.rs` and the arithmetic
// mirrors `cpu.rs` operation by operation so that both backends pick the same points.
//
// The z-buffer holds two u32 per pixel, (depth bits, point index): the CPU's u64 key split in two.
// Positive f32 depths order like their bit patterns, so atomicMin on the bits finds the nearest
// depth; a second pass then takes the lowest index among points at exactly that depth. Together
// they give the CPU's minimum key without needing 64-bit atomics.

// Output size in pixels and the fill threshold, fixed per renderer.
override image_width: u32;
override image_height: u32;
override fill_ratio: f32;

const EMPTY: u32 = 0xffffffffu;
const SPLAT_GROUP: u32 = 256u;

// `ViewParams` in view.rs, byte for byte.
struct Projection {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    near: f32,
    far: f32,
    width: f32,
    height: f32,
}

struct View {
    proj: Projection,
    // Slot of this view's image in `zbuf` and `outputs` (views are sorted by scene, slots are not).
    frame: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

// The run of views that share the bound scene.
struct Batch {
    view_base: u32,
    view_count: u32,
    point_count: u32,
    pad: u32,
}

struct Point {
    pos: vec3<f32>,
    rgb: u32,
}

@group(0) @binding(0) var<storage, read> views: array<View>;
@group(0) @binding(1) var<uniform> batch: Batch;
@group(0) @binding(2) var<storage, read_write> zbuf: array<atomic<u32>>;
// Per pixel: packed rgb, depth bits (0 = empty).
@group(0) @binding(3) var<storage, read_write> outputs: array<vec2<u32>>;

@group(1) @binding(0) var<storage, read> points: array<Point>;

// (pixel, depth bits) of a point, or pixel EMPTY when it is clipped. Same expressions, same
// evaluation order as `cpu::splat`.
fn project(v: Projection, p: vec3<f32>) -> vec2<u32> {
    let w = v.r2.x * p.x + v.r2.y * p.y + v.r2.z * p.z + v.r2.w;
    if !(w >= v.near && w <= v.far) {
        return vec2<u32>(EMPTY, 0u);
    }
    let u = (v.r0.x * p.x + v.r0.y * p.y + v.r0.z * p.z + v.r0.w) / w;
    let t = (v.r1.x * p.x + v.r1.y * p.y + v.r1.z * p.z + v.r1.w) / w;
    if !(u >= 0.0 && u < v.width && t >= 0.0 && t < v.height) {
        return vec2<u32>(EMPTY, 0u);
    }
    let x = u32(u);
    let y = u32(t);
    // Intrinsics larger than the output would otherwise write into the next row or frame.
    if x >= image_width || y >= image_height {
        return vec2<u32>(EMPTY, 0u);
    }
    return vec2<u32>(y * image_width + x, bitcast<u32>(w));
}

fn frame_base(view: View) -> u32 {
    return view.frame * image_width * image_height;
}

@compute @workgroup_size(16, 16, 1)
fn clear(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= image_width || gid.y >= image_height {
        return;
    }
    let k = 2u * ((gid.z * image_height + gid.y) * image_width + gid.x);
    atomicStore(&zbuf[k], EMPTY);
    atomicStore(&zbuf[k + 1u], EMPTY);
}

// x runs over points (grid-stride, so any cloud fits the 65535-workgroup limit), y over views.
@compute @workgroup_size(256, 1, 1)
fn splat_depth(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let view = views[batch.view_base + gid.y];
    let base = frame_base(view);
    let stride = groups.x * SPLAT_GROUP;
    for (var i = gid.x; i < batch.point_count; i += stride) {
        let hit = project(view.proj, points[i].pos);
        if hit.x != EMPTY {
            atomicMin(&zbuf[2u * (base + hit.x)], hit.y);
        }
    }
}

@compute @workgroup_size(256, 1, 1)
fn splat_index(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let view = views[batch.view_base + gid.y];
    let base = frame_base(view);
    let stride = groups.x * SPLAT_GROUP;
    for (var i = gid.x; i < batch.point_count; i += stride) {
        let hit = project(view.proj, points[i].pos);
        if hit.x != EMPTY {
            let k = 2u * (base + hit.x);
            if atomicLoad(&zbuf[k]) == hit.y {
                atomicMin(&zbuf[k + 1u], i);
            }
        }
    }
}

fn key_at(k: u32) -> vec2<u32> {
    return vec2<u32>(atomicLoad(&zbuf[2u * k]), atomicLoad(&zbuf[2u * k + 1u]));
}

// The CPU's u64 comparison: depth bits first, then index.
fn key_less(a: vec2<u32>, b: vec2<u32>) -> bool {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
}

// `cpu::filled_key` followed by the colour lookup of `cpu::resolve`; z runs over views.
@compute @workgroup_size(16, 16, 1)
fn resolve(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if x >= image_width || y >= image_height {
        return;
    }
    let view = views[batch.view_base + gid.z];
    let base = frame_base(view);
    let own = key_at(base + y * image_width + x);
    var best = own;
    let y1 = min(y + 1u, image_height - 1u);
    let x1 = min(x + 1u, image_width - 1u);
    for (var ny = max(y, 1u) - 1u; ny <= y1; ny++) {
        for (var nx = max(x, 1u) - 1u; nx <= x1; nx++) {
            let k = key_at(base + ny * image_width + nx);
            if key_less(k, best) {
                best = k;
            }
        }
    }
    var key = own;
    if own.x == EMPTY || bitcast<f32>(own.x) > bitcast<f32>(best.x) * fill_ratio {
        key = best;
    }
    var result = vec2<u32>(0u, 0u);
    // The index test also catches a depth whose index pass found no match, which exact
    // re-projection rules out but a miscompiled driver might not.
    if key.x != EMPTY && key.y < batch.point_count {
        result = vec2<u32>(points[key.y].rgb, key.x);
    }
    outputs[base + y * image_width + x] = result;
}
