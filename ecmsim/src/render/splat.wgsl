// Point splatting for the wgpu backend; the rules are those of `render/mod.rs` and the arithmetic
// mirrors `cpu.rs` operation by operation so that both backends pick the same points.
//
// The z-buffer is the CPU's u64 key split in two u32 planes, depth bits and point index. Positive
// f32 depths order like their bit patterns, so atomicMin on the bits finds the nearest depth; a
// second pass then takes the lowest index among the points at exactly that depth. Together they
// give the CPU's minimum key without needing 64-bit atomics.
//
// Each plane is declared twice, atomic and plain, and every entry point uses one of the two: a
// pass that only reads or only overwrites a plane has no need for atomics, which software
// adapters such as lavapipe execute one lane at a time.
//
// Adapters with 64-bit atomic min get the section after the INT64 marker as well, and use a
// single splat pass on whole u64 keys instead (`packed_keys`).

// Output size in pixels, the z-buffer's (the output plus a one-pixel guard band all round, so
// points just outside the image still fill its border), and the fill threshold.
override image_width: u32;
override image_height: u32;
override zbuf_width: u32;
override zbuf_height: u32;
override guard: u32;
override fill_ratio: f32;
// Keys are one u64 per pixel in binding 2 (low word index, high word depth), binding 4 unused.
override packed_keys: bool = false;
// Level of detail (`render/lod.rs`): each view's chunks carry a stride in binding 5, and a point
// is drawn only when its place in its chunk is a multiple of it (0: the chunk is culled).
override lod: bool = false;
override chunk_points: u32 = 512u;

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
    // Slot of this view's image in the z-buffer and `outputs` (views are sorted by scene, slots are
    // not).
    frame: u32,
    // First of this view's chunk strides in `strides` (LOD only).
    stride_base: u32,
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
@group(0) @binding(2) var<storage, read_write> depth_atomic: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read_write> depth_plain: array<u32>;
// Per pixel: packed rgb, depth bits (0 = empty).
@group(0) @binding(3) var<storage, read_write> outputs: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> index_atomic: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> index_plain: array<u32>;

@group(0) @binding(5) var<storage, read> strides: array<u32>;

@group(1) @binding(0) var<storage, read> points: array<Point>;

// Whether point i is drawn in `view` (always without LOD).
fn drawn(view: View, i: u32) -> bool {
    if !lod {
        return true;
    }
    let s = strides[view.stride_base + i / chunk_points];
    return s != 0u && (i % chunk_points) % s == 0u;
}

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
    if x >= zbuf_width || y >= zbuf_height {
        return vec2<u32>(EMPTY, 0u);
    }
    return vec2<u32>(y * zbuf_width + x, bitcast<u32>(w));
}

// First z-buffer pixel of the image slot of view `v` of the current run.
fn frame_base(v: u32) -> u32 {
    return views[batch.view_base + v].frame * zbuf_width * zbuf_height;
}

// First output pixel of the image slot of view `v` of the current run.
fn output_base(v: u32) -> u32 {
    return views[batch.view_base + v].frame * image_width * image_height;
}

@compute @workgroup_size(16, 16, 1)
fn clear(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= zbuf_width || gid.y >= zbuf_height {
        return;
    }
    let k = (gid.z * zbuf_height + gid.y) * zbuf_width + gid.x;
    if packed_keys {
        depth_plain[2u * k] = EMPTY;
        depth_plain[2u * k + 1u] = EMPTY;
    } else {
        depth_plain[k] = EMPTY;
        index_plain[k] = EMPTY;
    }
}

// x runs over points, grid-stride: any cloud fits the workgroup limit, and a thread that handles
// several points loads its view once for all of them. y runs over views.
@compute @workgroup_size(256, 1, 1)
fn splat_depth(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let view = views[batch.view_base + gid.y];
    let base = frame_base(gid.y);
    let stride = groups.x * SPLAT_GROUP;
    for (var i = gid.x; i < batch.point_count; i += stride) {
        if !drawn(view, i) {
            continue;
        }
        let hit = project(view.proj, points[i].pos);
        if hit.x != EMPTY {
            let k = base + hit.x;
            // Most points land behind one already stored; the load spares them the atomic.
            if hit.y < atomicLoad(&depth_atomic[k]) {
                atomicMin(&depth_atomic[k], hit.y);
            }
        }
    }
}

@compute @workgroup_size(256, 1, 1)
fn splat_index(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let view = views[batch.view_base + gid.y];
    let base = frame_base(gid.y);
    let stride = groups.x * SPLAT_GROUP;
    for (var i = gid.x; i < batch.point_count; i += stride) {
        if !drawn(view, i) {
            continue;
        }
        let hit = project(view.proj, points[i].pos);
        if hit.x != EMPTY {
            let k = base + hit.x;
            if depth_plain[k] == hit.y {
                atomicMin(&index_atomic[k], i);
            }
        }
    }
}

// (depth bits, index) of pixel k.
fn key_at(k: u32) -> vec2<u32> {
    if packed_keys {
        return vec2<u32>(depth_plain[2u * k + 1u], depth_plain[2u * k]);
    }
    return vec2<u32>(depth_plain[k], index_plain[k]);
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
    // Output pixel (x, y) is z-buffer pixel (x + guard, y + guard); its 5×5 neighbourhood
    // always lies inside the guard band, so no load is ever clamped.
    let base = frame_base(gid.z);
    let cx = x + guard;
    let cy = y + guard;
    let own = key_at(base + cy * zbuf_width + cx);
    var best = own;
    for (var j = cy - 1u; j <= cy + 1u; j++) {
        for (var i = cx - 1u; i <= cx + 1u; i++) {
            let k = key_at(base + j * zbuf_width + i);
            if key_less(k, best) {
                best = k;
            }
        }
    }
    var key = own;
    if own.x == EMPTY || bitcast<f32>(own.x) > bitcast<f32>(best.x) * fill_ratio {
        key = best;
    }
    // Still empty: the nearest point of the 5×5 window (as `cpu::filled_key`).
    if key.x == EMPTY {
        for (var j = cy - 2u; j <= cy + 2u; j++) {
            for (var i = cx - 2u; i <= cx + 2u; i++) {
                let k = key_at(base + j * zbuf_width + i);
                if key_less(k, key) {
                    key = k;
                }
            }
        }
    }
    var result = vec2<u32>(0u, 0u);
    // The index test also catches a depth whose index pass found no match, which exact
    // re-projection rules out but a miscompiled driver might not.
    if key.x != EMPTY && key.y < batch.point_count {
        result = vec2<u32>(points[key.y].rgb, key.x);
    }
    outputs[output_base(gid.z) + y * image_width + x] = result;
}

// INT64: needs SHADER_INT64 and SHADER_INT64_ATOMIC_MIN_MAX; `gpu.rs` cuts the source here for
// adapters without them.

@group(0) @binding(2) var<storage, read_write> key_atomic: array<atomic<u64>>;

// The whole CPU key in one atomic: `splat_depth` and `splat_index` in a single pass.
@compute @workgroup_size(256, 1, 1)
fn splat_key(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
) {
    let view = views[batch.view_base + gid.y];
    let base = frame_base(gid.y);
    let stride = groups.x * SPLAT_GROUP;
    for (var i = gid.x; i < batch.point_count; i += stride) {
        if !drawn(view, i) {
            continue;
        }
        let hit = project(view.proj, points[i].pos);
        if hit.x != EMPTY {
            atomicMin(&key_atomic[base + hit.x], (u64(hit.y) << 32u) | u64(i));
        }
    }
}
