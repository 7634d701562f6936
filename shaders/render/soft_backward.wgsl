// Soft rasterizer backward: one invocation per tile-list entry (a triangle in one tile) sums,
// over the tile's pixels in its box in a fixed order, the gradient of the loss with respect to
// the triangle's camera-space vertices, from the upstream gradients dL/dA, dL/dI and the
// forward pass's per-pixel aggregates. The host adds the entries' partial gradients per vertex.
//
// Per pixel, with T = prod (1 - D_k), w_j the NOCS weights and g = dL/dI:
//   dL/dx_j = dL/dA T D_j + w_j (g.C_j - g.I) (1 - D_j)   (x_j = delta d² / sigma)
//   dL/dz_j = w_j (g.C_j - g.I) / gamma,   dL/dC_j = w_j g.
#include "render/soft_common.wgsl"

@group(0) @binding(0) var<uniform> params: SoftParams;
@group(0) @binding(1) var<storage, read> views: array<SoftView>;
@group(0) @binding(2) var<storage, read> slots: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> tile_list: array<u32>;
@group(0) @binding(4) var<storage, read> entry_tile: array<u32>;
@group(0) @binding(5) var<storage, read> triangles: array<u32>;
@group(0) @binding(6) var<storage, read> vertex_nocs: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> out: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read> aux: array<vec4<f32>>;
// Upstream gradients per pixel: (dL/dI, dL/dA).
@group(0) @binding(9) var<storage, read> grad_in: array<vec4<f32>>;
// Per entry: dL/d(camera-space vertex k), k = 0..2 (xyz, 0).
@group(0) @binding(10) var<storage, read_write> grad_out: array<vec4<f32>>;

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

// d edge(a, b, p) / da and / db.
fn edge_da(b: vec2<f32>, p: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(b.y - p.y, p.x - b.x);
}
fn edge_db(a: vec2<f32>, p: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(p.y - a.y, a.x - p.x);
}

@compute @workgroup_size(64)
fn backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let entry = gid.x + gid.y * nwg.x * 64u;
    if (entry >= params.n_entries) {
        return;
    }
    let tile = entry_tile[entry];
    let slot = tile_list[entry];
    let view = views[view_of_tile(tile)];
    let lt = tile - view.tile_offset;
    let tx0 = i32((lt % view.tiles_x) * SOFT_TILE);
    let ty0 = i32((lt / view.tiles_x) * SOFT_TILE);
    let base = slot * SOFT_SLOT_VEC4S;
    let a0 = slots[base];
    let a1 = slots[base + 1u];
    let a2 = slots[base + 2u];
    let bb = bitcast<vec4<i32>>(slots[base + 3u]);
    var s = array<vec2<f32>, 3>(a0.xy, a0.zw, a1.xy);
    let zs = vec3<f32>(a1.z, a1.w, a2.x);
    let tri = bitcast<u32>(a2.z);
    let c0 = vertex_nocs[triangles[tri * 3u]].xyz;
    let c1 = vertex_nocs[triangles[tri * 3u + 1u]].xyz;
    let c2 = vertex_nocs[triangles[tri * 3u + 2u]].xyz;
    let x0 = max(bb.x, tx0);
    let x1 = min(bb.z, min(tx0 + i32(SOFT_TILE), i32(view.width)) - 1);
    let y0 = max(bb.y, ty0);
    let y1 = min(bb.w, min(ty0 + i32(SOFT_TILE), i32(view.height)) - 1);
    var gs0 = vec2<f32>(0.0);
    var gs1 = vec2<f32>(0.0);
    var gs2 = vec2<f32>(0.0);
    var gz = vec3<f32>(0.0);
    for (var py = y0; py <= y1; py++) {
        for (var px = x0; px <= x1; px++) {
            let p = vec2<f32>(f32(px), f32(py));
            let g = tri_geom(p, s[0], s[1], s[2], params.inv_sigma);
            if (g.x < -params.cutoff) {
                continue;
            }
            let pix = view.pixel_offset + u32(py) * view.width + u32(px);
            let up = grad_in[pix];
            let o = out[pix];
            let ax = aux[pix];
            let it = tri_interp(g, zs, view);
            let c = it.b.x * c0 + it.b.y * c1 + it.b.z * c2;
            let d = sigmoid(g.x);
            let omd = sigmoid(-g.x);
            let a = -softplus(-g.x) + it.z * params.inv_gamma;
            let w = exp(a - ax.y) / ax.z;
            let rel = w * (dot(up.xyz, c) - dot(up.xyz, o.xyz));
            let g_x = up.w * exp(ax.x) * d + rel * omd;
            let g_z = rel * params.inv_gamma;
            let g_c = w * up.xyz;
            // Distance: x = delta d² / sigma; d² = |p - q|², q = a + t (b - a) on edge k.
            let gd2 = g_x * select(-1.0, 1.0, g.inside) * params.inv_sigma;
            let k = g.edge;
            let ea = s[(k + 1u) % 3u];
            let eb = s[(k + 2u) % 3u];
            let diff = p - (ea + g.t * (eb - ea));
            let ga = gd2 * -2.0 * (1.0 - g.t) * diff;
            let gb = gd2 * -2.0 * g.t * diff;
            let ia = (k + 1u) % 3u;
            let ib = (k + 2u) % 3u;
            gs0 += select(vec2<f32>(0.0), ga, ia == 0u) + select(vec2<f32>(0.0), gb, ib == 0u);
            gs1 += select(vec2<f32>(0.0), ga, ia == 1u) + select(vec2<f32>(0.0), gb, ib == 1u);
            gs2 += select(vec2<f32>(0.0), ga, ia == 2u) + select(vec2<f32>(0.0), gb, ib == 2u);
            // Interpolation: b = u / U, u = lc / Z, zp = 1 / U, z = (z_far - zp) inv_range.
            let gbary = vec3<f32>(dot(g_c, c0), dot(g_c, c1), dot(g_c, c2));
            let us = 1.0 / it.zp;
            let gu = (gbary - vec3<f32>(dot(gbary, it.b))) / us
                + vec3<f32>(g_z * view.inv_range * it.zp * it.zp);
            let glc = gu / zs;
            gz -= gu * it.lc / (zs * zs);
            let gm = (glc - vec3<f32>(dot(glc, it.lc))) / it.msum;
            let glam = select(vec3<f32>(0.0), gm, it.lam > vec3<f32>(0.0));
            let ge = (glam - vec3<f32>(dot(glam, it.lam))) / g.esum;
            // E0 = edge(s1, s2, p), E1 = edge(s2, s0, p), E2 = edge(s0, s1, p).
            gs1 += ge.x * edge_da(s[2], p);
            gs2 += ge.x * edge_db(s[1], p);
            gs2 += ge.y * edge_da(s[0], p);
            gs0 += ge.y * edge_db(s[2], p);
            gs0 += ge.z * edge_da(s[1], p);
            gs1 += ge.z * edge_db(s[0], p);
        }
    }
    // Projection: s = (fx X / Z + cx, fy Y / Z + cy).
    var gsa = array<vec2<f32>, 3>(gs0, gs1, gs2);
    for (var k = 0u; k < 3u; k++) {
        let z = zs[k];
        let gk = gsa[k];
        let gx = gk.x * view.fx / z;
        let gy = gk.y * view.fy / z;
        let gzk = gz[k] - (gk.x * (s[k].x - view.cx) + gk.y * (s[k].y - view.cy)) / z;
        grad_out[entry * 3u + k] = vec4<f32>(gx, gy, gzk, 0.0);
    }
}
