// Soft rasterizer setup: transform, projection and pixel box (expanded by the cutoff radius) of
// every (view, triangle) slot, counting the slot in each screen tile its box touches. The
// counts use atomics, but only their totals matter; the lists are filled in triangle order by
// soft_fill.wgsl.
#include "render/soft_common.wgsl"

@group(0) @binding(0) var<uniform> params: SoftParams;
@group(0) @binding(1) var<storage, read> views: array<SoftView>;
@group(0) @binding(2) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> triangles: array<u32>;
@group(0) @binding(4) var<storage, read_write> slots: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> tile_count: array<atomic<u32>>;

fn invalidate(slot: u32) {
    let base = slot * SOFT_SLOT_VEC4S;
    slots[base + 2u] = vec4<f32>(0.0, bitcast<f32>(0u), 0.0, 0.0);
    slots[base + 3u] = vec4<f32>(bitcast<f32>(1i), bitcast<f32>(1i), bitcast<f32>(0i), bitcast<f32>(0i));
}

@compute @workgroup_size(64)
fn setup(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let slot = gid.x + gid.y * nwg.x * 64u;
    if (slot >= params.n_views * params.n_tris) {
        return;
    }
    let vi = slot / params.n_tris;
    let tri = slot % params.n_tris;
    let view = views[vi];
    var p: array<vec3<f32>, 3>;
    var s: array<vec2<f32>, 3>;
    var near = false;
    for (var k = 0u; k < 3u; k++) {
        let v = positions[triangles[tri * 3u + k]].xyz;
        let c = vec3<f32>(dot(view.r0.xyz, v) + view.r0.w, dot(view.r1.xyz, v) + view.r1.w,
                          dot(view.r2.xyz, v) + view.r2.w);
        p[k] = c;
        near = near || !(c.z >= SOFT_NEAR);
        s[k] = vec2<f32>(view.fx * c.x / c.z + view.cx, view.fy * c.y / c.z + view.cy);
    }
    if (near) {
        invalidate(slot);
        return;
    }
    let area2 = soft_edge(s[0], s[1], s[2]);
    if (!(abs(area2) >= SOFT_MIN_AREA2)) {
        invalidate(slot);
        return;
    }
    let lo = min(min(s[0], s[1]), s[2]) - vec2<f32>(params.radius);
    let hi = max(max(s[0], s[1]), s[2]) + vec2<f32>(params.radius);
    // Pixel centres in [lo, hi], clamped to the image (as floats first: no i32 overflow).
    let fx0 = max(ceil(lo.x), 0.0);
    let fy0 = max(ceil(lo.y), 0.0);
    let fx1 = min(floor(hi.x), f32(view.width) - 1.0);
    let fy1 = min(floor(hi.y), f32(view.height) - 1.0);
    if (!(fx0 <= fx1 && fy0 <= fy1)) {
        invalidate(slot);
        return;
    }
    let x0 = i32(fx0);
    let y0 = i32(fy0);
    let x1 = i32(fx1);
    let y1 = i32(fy1);
    let t = i32(SOFT_TILE);
    for (var ty = y0 / t; ty <= y1 / t; ty++) {
        for (var tx = x0 / t; tx <= x1 / t; tx++) {
            atomicAdd(&tile_count[view.tile_offset + u32(ty) * view.tiles_x + u32(tx)], 1u);
        }
    }
    let base = slot * SOFT_SLOT_VEC4S;
    slots[base] = vec4<f32>(s[0], s[1]);
    slots[base + 1u] = vec4<f32>(s[2], p[0].z, p[1].z);
    slots[base + 2u] = vec4<f32>(p[2].z, bitcast<f32>(1u), bitcast<f32>(tri), 0.0);
    slots[base + 3u] = vec4<f32>(bitcast<f32>(x0), bitcast<f32>(y0), bitcast<f32>(x1), bitcast<f32>(y1));
}
