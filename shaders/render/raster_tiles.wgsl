// Per-tile rasterization into outputs cleared to zero beforehand. Each pixel walks its tile's
// triangle list, keeps the nearest hit (ties broken by instance, triangle and slot so the result
// does not depend on list order) and the bitmask of instances covering it, then writes depth,
// ids (instance + 1, triangle; 0 = background), NOCS (paper eq. 2), normal and Lambert-shaded
// colour.
#include "render/raster_common.wgsl"

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> views: array<View>;
@group(0) @binding(2) var<storage, read> instances: array<Instance>;
@group(0) @binding(3) var<storage, read> meshes: array<MeshInfo>;
@group(0) @binding(4) var<storage, read> vertex_data: array<f32>;
@group(0) @binding(5) var<storage, read> triangles: array<u32>;
@group(0) @binding(6) var<storage, read> texels: array<u32>;
@group(0) @binding(7) var<storage, read> slots: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read> tile_start: array<u32>;
@group(0) @binding(9) var<storage, read> tile_list: array<u32>;
@group(0) @binding(10) var<storage, read_write> depth_out: array<f32>;
@group(0) @binding(11) var<storage, read_write> ids_out: array<vec2<u32>>;
@group(0) @binding(12) var<storage, read_write> nocs_out: array<vec4<f32>>;
@group(0) @binding(13) var<storage, read_write> normal_out: array<vec4<f32>>;
@group(0) @binding(14) var<storage, read_write> rgb_out: array<u32>;
@group(0) @binding(15) var<storage, read_write> cover_out: array<u32>;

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

fn vertex_vec3(v: u32, at: u32) -> vec3<f32> {
    let b = v * VERTEX_STRIDE + at;
    return vec3<f32>(vertex_data[b], vertex_data[b + 1u], vertex_data[b + 2u]);
}

fn texel(mesh: MeshInfo, x: i32, y: i32) -> vec3<f32> {
    let w = i32(mesh.tex_width);
    let h = i32(mesh.tex_height);
    let xx = ((x % w) + w) % w;
    let yy = ((y % h) + h) % h;
    return unpack4x8unorm(texels[mesh.tex_offset + u32(yy * w + xx)]).rgb;
}

// Bilinear, repeating; v = 0 is the bottom row of the image (PLY/OpenGL texture convention).
fn sample_texture(mesh: MeshInfo, uv: vec2<f32>) -> vec3<f32> {
    let x = uv.x * f32(mesh.tex_width) - 0.5;
    let y = (1.0 - uv.y) * f32(mesh.tex_height) - 0.5;
    let x0 = floor(x);
    let y0 = floor(y);
    let fx = x - x0;
    let fy = y - y0;
    let ix = i32(x0);
    let iy = i32(y0);
    let top = mix(texel(mesh, ix, iy), texel(mesh, ix + 1, iy), fx);
    let bottom = mix(texel(mesh, ix, iy + 1), texel(mesh, ix + 1, iy + 1), fx);
    return mix(top, bottom, fy);
}

// Tiles one workgroup walks through in turn.
const TILES_PER_GROUP: u32 = 4u;
// Each invocation owns ROWS pixels of one tile column (rows ly, ly + 2, ...): a triangle loaded
// once is tested against all of them, which matters where loads are expensive (CPU Vulkan).
const ROWS: u32 = 4u;

// The nearest hit at one pixel so far, and the instances covering it.
struct PixelState {
    z: f32,
    slot: u32,
    inst: u32,
    tri: u32,
    l: vec3<f32>,
    cover0: u32,
    cover1: u32,
    cover2: u32,
    cover3: u32,
}

fn empty_state() -> PixelState {
    return PixelState(3.0e38, NO_HIT, NO_HIT, NO_HIT, vec3<f32>(0.0), 0u, 0u, 0u, 0u);
}

// One triangle (screen corners s0..s2, inverse depths iz) against one pixel centre p.
fn consider(st: ptr<function, PixelState>, p: vec2<f32>, s0: vec2<f32>, s1: vec2<f32>,
            s2: vec2<f32>, area: f32, iz: vec3<f32>, slot: u32, inst: u32, tri: u32, local: u32) {
    let w = vec3<f32>(edge(s1, s2, p), edge(s2, s0, p), edge(s0, s1, p));
    let inside = select(all(w <= vec3<f32>(0.0)), all(w >= vec3<f32>(0.0)), area > 0.0);
    if (!inside) {
        return;
    }
    let l = w / area;
    let z = 1.0 / dot(l, iz);
    // Coverage words as separate fields: a dynamically indexed array spills to memory on CPU
    // implementations.
    let bit = 1u << (local % 32u);
    let word = local / 32u;
    (*st).cover0 |= select(0u, bit, word == 0u);
    (*st).cover1 |= select(0u, bit, word == 1u);
    (*st).cover2 |= select(0u, bit, word == 2u);
    (*st).cover3 |= select(0u, bit, word == 3u);
    var better = z < (*st).z;
    if (z == (*st).z) {
        better = inst < (*st).inst || (inst == (*st).inst &&
            (tri < (*st).tri || (tri == (*st).tri && slot < (*st).slot)));
    }
    if (better) {
        (*st).z = z;
        (*st).slot = slot;
        (*st).inst = inst;
        (*st).tri = tri;
        (*st).l = l;
    }
}

@compute @workgroup_size(8, 2)
fn raster(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_id) lid: vec3<u32>) {
    let first = (wid.x + wid.y * nwg.x) * TILES_PER_GROUP;
    for (var g = 0u; g < TILES_PER_GROUP; g++) {
        raster_tile(first + g, lid);
    }
}

fn raster_tile(tile: u32, lid: vec3<u32>) {
    if (tile >= params.n_tiles) {
        return;
    }
    let view = views[view_of_tile(tile)];
    let lt = tile - view.tile_offset;
    let px = (lt % view.tiles_x) * TILE + lid.x;
    let py0 = (lt / view.tiles_x) * TILE + lid.y;
    if (px >= view.width || py0 >= view.height) {
        return;
    }
    let x = f32(px);
    let p0 = vec2<f32>(x, f32(py0));
    let p1 = vec2<f32>(x, f32(py0 + 2u));
    let p2 = vec2<f32>(x, f32(py0 + 4u));
    let p3 = vec2<f32>(x, f32(py0 + 6u));
    var st0 = empty_state();
    var st1 = empty_state();
    var st2 = empty_state();
    var st3 = empty_state();
    let begin = tile_start[tile];
    let end = tile_start[tile + 1u];
    if (begin == end) {
        // Empty tile (most tiles of a typical image): the cleared outputs are background.
        return;
    }
    for (var e = begin; e < end; e++) {
        let slot = tile_list[e];
        let base = slot * SLOT_VEC4S;
        let a = slots[base];
        let b = slots[base + 1u];
        let c = slots[base + 2u];
        let m = slots[base + 4u];
        let s0 = a.xy;
        let s1 = a.zw;
        let s2 = b.xy;
        let area = edge(s0, s1, s2);
        let iz = vec3<f32>(b.z, b.w, c.x);
        let inst = bitcast<u32>(m.x);
        let tri = bitcast<u32>(m.y);
        let local = bitcast<u32>(m.w);
        consider(&st0, p0, s0, s1, s2, area, iz, slot, inst, tri, local);
        consider(&st1, p1, s0, s1, s2, area, iz, slot, inst, tri, local);
        consider(&st2, p2, s0, s1, s2, area, iz, slot, inst, tri, local);
        consider(&st3, p3, s0, s1, s2, area, iz, slot, inst, tri, local);
    }
    write_pixel(view, px, py0, st0);
    write_pixel(view, px, py0 + 2u, st1);
    write_pixel(view, px, py0 + 4u, st2);
    write_pixel(view, px, py0 + 6u, st3);
}

// Writes every output of one pixel from its final state.
fn write_pixel(view: View, px: u32, py: u32, st: PixelState) {
    if (py >= view.height) {
        return;
    }
    let p = vec2<f32>(f32(px), f32(py));
    let best_z = st.z;
    let best_slot = st.slot;
    let best_inst = st.inst;
    let best_tri = st.tri;
    let best_l = st.l;
    // Outputs start cleared to zero (background); only covered pixels are written.
    if ((st.cover0 | st.cover1 | st.cover2 | st.cover3) != 0u) {
        let cover_base = (view.cover_offset + py * view.width + px) * params.cover_words;
        let cover = array<u32, 4>(st.cover0, st.cover1, st.cover2, st.cover3);
        for (var k = 0u; k < params.cover_words; k++) {
            cover_out[cover_base + k] = cover[k];
        }
    }
    if (view.pixel_offset == NO_HIT || best_slot == NO_HIT) {
        return;
    }
    let pix = view.pixel_offset + py * view.width + px;
    // Perspective-correct weights in the screen triangle, then in the original triangle.
    let base = best_slot * SLOT_VEC4S;
    let b = slots[base + 1u];
    let c = slots[base + 2u];
    let d = slots[base + 3u];
    let q = best_l * vec3<f32>(b.z, b.w, c.x) * best_z;
    let c0 = vec3<f32>(c.y, c.z, 1.0 - c.y - c.z);
    let c1 = vec3<f32>(c.w, d.x, 1.0 - c.w - d.x);
    let c2 = vec3<f32>(d.y, d.z, 1.0 - d.y - d.z);
    let bw = q.x * c0 + q.y * c1 + q.z * c2;
    let inst = instances[best_inst];
    let mesh = meshes[inst.mesh];
    let t = (mesh.tri_offset + best_tri) * 3u;
    let v0 = mesh.vert_offset + triangles[t];
    let v1 = mesh.vert_offset + triangles[t + 1u];
    let v2 = mesh.vert_offset + triangles[t + 2u];
    let m0 = vertex_vec3(v0, 0u);
    let m1 = vertex_vec3(v1, 0u);
    let m2 = vertex_vec3(v2, 0u);
    let model = bw.x * m0 + bw.y * m1 + bw.z * m2;
    let nocs = (model - inst.nocs_min.xyz) * inst.nocs_inv_size.xyz;
    var n: vec3<f32>;
    if ((mesh.flags & 1u) != 0u) {
        n = rotate(inst, bw.x * vertex_vec3(v0, 3u) + bw.y * vertex_vec3(v1, 3u) + bw.z * vertex_vec3(v2, 3u));
    } else {
        n = rotate(inst, cross(m1 - m0, m2 - m0));
    }
    let len_n = length(n);
    if (len_n > 0.0) {
        n = n / len_n;
    }
    // Face the camera: the surface point in camera coordinates is the viewing ray.
    let ray = vec3<f32>((p.x - view.cx) / view.fx, (p.y - view.cy) / view.fy, 1.0);
    if (dot(n, ray) > 0.0) {
        n = -n;
    }
    var albedo = vec3<f32>(0.7);
    if ((mesh.flags & 4u) != 0u) {
        let uv0 = vec2<f32>(vertex_data[v0 * VERTEX_STRIDE + 6u], vertex_data[v0 * VERTEX_STRIDE + 7u]);
        let uv1 = vec2<f32>(vertex_data[v1 * VERTEX_STRIDE + 6u], vertex_data[v1 * VERTEX_STRIDE + 7u]);
        let uv2 = vec2<f32>(vertex_data[v2 * VERTEX_STRIDE + 6u], vertex_data[v2 * VERTEX_STRIDE + 7u]);
        albedo = sample_texture(mesh, bw.x * uv0 + bw.y * uv1 + bw.z * uv2);
    } else if ((mesh.flags & 2u) != 0u) {
        let k0 = unpack4x8unorm(bitcast<u32>(vertex_data[v0 * VERTEX_STRIDE + 8u])).rgb;
        let k1 = unpack4x8unorm(bitcast<u32>(vertex_data[v1 * VERTEX_STRIDE + 8u])).rgb;
        let k2 = unpack4x8unorm(bitcast<u32>(vertex_data[v2 * VERTEX_STRIDE + 8u])).rgb;
        albedo = bw.x * k0 + bw.y * k1 + bw.z * k2;
    }
    let diffuse = max(dot(n, -view.light_dir), 0.0);
    var highlight = 0.0;
    if (view.specular > 0.0) {
        // Blinn-Phong: h halfway between the directions to the light and to the camera.
        let h = normalize(-view.light_dir - normalize(ray));
        highlight = view.specular * pow(max(dot(n, h), 0.0), view.shininess);
    }
    let shade = clamp(albedo * (view.ambient + view.light_color * diffuse) + view.light_color * highlight,
                      vec3<f32>(0.0), vec3<f32>(1.0));
    depth_out[pix] = best_z;
    ids_out[pix] = vec2<u32>(inst.local + 1u, best_tri);
    nocs_out[pix] = vec4<f32>(nocs, 1.0);
    normal_out[pix] = vec4<f32>(n, 0.0);
    rgb_out[pix] = pack4x8unorm(vec4<f32>(shade, 1.0));
}
