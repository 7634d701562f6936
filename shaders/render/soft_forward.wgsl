// Soft rasterizer forward: one workgroup per tile, one invocation per pixel, walking the tile's
// list in triangle order. Per pixel: silhouette A = 1 - prod (1 - D_j) with D_j =
// sigmoid(delta d_j² / sigma), and the NOCS aggregate I = sum_j w_j C_j (background colour 0),
// w_j ∝ D_j exp(z_j / gamma), w_b ∝ exp(eps / gamma), by an online log-sum-exp over the logits
// a_j = log D_j + z_j / gamma. Writes out = (I, A) and aux = (log prod (1 - D_j), max logit m,
// sum exp(a - m) including the background, 0) for the backward pass.
#include "render/soft_common.wgsl"

@group(0) @binding(0) var<uniform> params: SoftParams;
@group(0) @binding(1) var<storage, read> views: array<SoftView>;
@group(0) @binding(2) var<storage, read> slots: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> tile_start: array<u32>;
@group(0) @binding(4) var<storage, read> tile_list: array<u32>;
@group(0) @binding(5) var<storage, read> triangles: array<u32>;
@group(0) @binding(6) var<storage, read> vertex_nocs: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> aux: array<vec4<f32>>;

fn view_of_tile(tile: u32) -> u32 {
    var lo = 0u;
    var hi = params.n_views;
    while (hi - lo > 1u) {
        let mid = (lo + hi) / 2u;
        if (views[mid].tile_offset <= tile) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

@compute @workgroup_size(16, 16)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_id) lid: vec3<u32>) {
    let tile = wid.x + wid.y * nwg.x;
    if (tile >= params.n_tiles) {
        return;
    }
    let view = views[view_of_tile(tile)];
    let lt = tile - view.tile_offset;
    let px = (lt % view.tiles_x) * SOFT_TILE + lid.x;
    let py = (lt / view.tiles_x) * SOFT_TILE + lid.y;
    if (px >= view.width || py >= view.height) {
        return;
    }
    let p = vec2<f32>(f32(px), f32(py));
    var log_t = 0.0;
    var m = params.bg_logit;
    var s = 1.0;
    var acc = vec3<f32>(0.0);
    let end = tile_start[tile + 1u];
    for (var e = tile_start[tile]; e < end; e++) {
        let base = tile_list[e] * SOFT_SLOT_VEC4S;
        let bb = bitcast<vec4<i32>>(slots[base + 3u]);
        if (i32(px) < bb.x || i32(px) > bb.z || i32(py) < bb.y || i32(py) > bb.w) {
            continue;
        }
        let a0 = slots[base];
        let a1 = slots[base + 1u];
        let a2 = slots[base + 2u];
        let g = tri_geom(p, a0.xy, a0.zw, a1.xy, params.inv_sigma);
        if (g.x < -params.cutoff) {
            continue;
        }
        let it = tri_interp(g, vec3<f32>(a1.z, a1.w, a2.x), view);
        let tri = bitcast<u32>(a2.z);
        let c = it.b.x * vertex_nocs[triangles[tri * 3u]].xyz
            + it.b.y * vertex_nocs[triangles[tri * 3u + 1u]].xyz
            + it.b.z * vertex_nocs[triangles[tri * 3u + 2u]].xyz;
        log_t -= softplus(g.x);
        let a = -softplus(-g.x) + it.z * params.inv_gamma;
        if (a > m) {
            let k = exp(m - a);
            s = s * k + 1.0;
            acc = acc * k + c;
            m = a;
        } else {
            let k = exp(a - m);
            s += k;
            acc += k * c;
        }
    }
    let pix = view.pixel_offset + py * view.width + px;
    out[pix] = vec4<f32>(acc / s, 1.0 - exp(log_t));
    aux[pix] = vec4<f32>(log_t, m, s, 0.0);
}
