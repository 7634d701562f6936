// Shared declarations of the soft rasterizer (dpod-render, src/soft.rs mirrors these layouts):
// Liu et al.'s Soft Rasterizer for the silhouette and NOCS of one mesh in several views.
//
// Conventions as in raster_common.wgsl: OpenCV camera, mm, u = fx X / Z + cx, the centre of
// pixel (px, py) at (px, py). A "slot" is one (view, triangle) pair, slot = view * n_tris + tri.

const SOFT_TILE: u32 = 16u;
// Per slot: (s0.xy, s1.xy), (s2.xy, Z0, Z1), (Z2, valid, tri, 0), pixel box (x0, y0, x1, y1
// as i32 bits, inclusive, clamped to the image).
const SOFT_SLOT_VEC4S: u32 = 4u;
// Screen triangles with |twice the area| below this (px²) are skipped.
const SOFT_MIN_AREA2: f32 = 1.0e-6;
// Triangles with a vertex closer than this (camera z, mm) are skipped.
const SOFT_NEAR: f32 = 1.0;

struct SoftParams {
    n_views: u32,
    n_tris: u32,
    n_tiles: u32,
    n_entries: u32,
    inv_sigma: f32,
    inv_gamma: f32,
    bg_logit: f32,   // eps / gamma
    cutoff: f32,     // a triangle contributes where delta d² / sigma >= -cutoff
    radius: f32,     // sqrt(cutoff sigma), px
    _p0: f32, _p1: f32, _p2: f32,
}

struct SoftView {
    fx: f32, fy: f32, cx: f32, cy: f32,
    width: u32, height: u32,
    pixel_offset: u32,
    tile_offset: u32,
    tiles_x: u32, tiles_y: u32,
    slot_offset: u32,
    _pad0: u32,
    r0: vec4<f32>,  // row 0 of R (model -> camera) and t.x in w
    r1: vec4<f32>,
    r2: vec4<f32>,
    z_near: f32,
    inv_range: f32, // 1 / (z_far - z_near)
    z_far: f32,
    _pad1: f32,
}

// Twice the signed area of (a, b, p): positive when p is left of a->b in a y-down image.
fn soft_edge(a: vec2<f32>, b: vec2<f32>, p: vec2<f32>) -> f32 {
    return (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x);
}

// Squared distance from p to the segment a-b and the parameter t of the nearest point.
fn seg_d2(p: vec2<f32>, a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    let ab = b - a;
    let l2 = dot(ab, ab);
    var t = 0.0;
    if (l2 > 0.0) {
        t = clamp(dot(p - a, ab) / l2, 0.0, 1.0);
    }
    let d = p - (a + t * ab);
    return vec2<f32>(dot(d, d), t);
}

// Geometry of one screen triangle at one pixel.
struct TriGeom {
    x: f32,         // delta d² / sigma
    inside: bool,
    edge: u32,      // nearest edge k (opposite vertex k)
    t: f32,         // its nearest-point parameter
    e: vec3<f32>,   // edge functions E_k (opposite vertex k)
    esum: f32,
}

fn tri_geom(p: vec2<f32>, s0: vec2<f32>, s1: vec2<f32>, s2: vec2<f32>, inv_sigma: f32) -> TriGeom {
    var g: TriGeom;
    let d0 = seg_d2(p, s1, s2);
    let d1 = seg_d2(p, s2, s0);
    let d2 = seg_d2(p, s0, s1);
    var best = d0;
    g.edge = 0u;
    if (d1.x < best.x) {
        best = d1;
        g.edge = 1u;
    }
    if (d2.x < best.x) {
        best = d2;
        g.edge = 2u;
    }
    g.t = best.y;
    g.e = vec3<f32>(soft_edge(s1, s2, p), soft_edge(s2, s0, p), soft_edge(s0, s1, p));
    g.esum = g.e.x + g.e.y + g.e.z;
    if (g.esum > 0.0) {
        g.inside = all(g.e >= vec3<f32>(0.0));
    } else {
        g.inside = all(g.e <= vec3<f32>(0.0));
    }
    g.x = select(-best.x, best.x, g.inside) * inv_sigma;
    return g;
}

fn softplus(x: f32) -> f32 {
    return max(x, 0.0) + log(1.0 + exp(-abs(x)));
}

fn sigmoid(x: f32) -> f32 {
    if (x >= 0.0) {
        return 1.0 / (1.0 + exp(-x));
    }
    let e = exp(x);
    return e / (1.0 + e);
}

// Perspective-correct interpolation at clamped screen barycentrics.
struct TriInterp {
    lam: vec3<f32>,   // unclamped screen barycentrics
    lc: vec3<f32>,    // clamped, renormalised
    msum: f32,        // sum of max(lam, 0)
    b: vec3<f32>,     // perspective-correct barycentrics
    zp: f32,          // camera z of the point
    z: f32,           // normalised inverse depth (z_far - zp) / (z_far - z_near)
}

fn tri_interp(g: TriGeom, zs: vec3<f32>, view: SoftView) -> TriInterp {
    var r: TriInterp;
    r.lam = g.e / g.esum;
    let m = max(r.lam, vec3<f32>(0.0));
    r.msum = m.x + m.y + m.z;
    r.lc = m / r.msum;
    let u = r.lc / zs;
    let us = u.x + u.y + u.z;
    r.zp = 1.0 / us;
    r.b = u * r.zp;
    r.z = (view.z_far - r.zp) * view.inv_range;
    return r;
}
