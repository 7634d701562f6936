// Shared declarations of the NOCS rasterizer (dpod-render, src/raster.rs mirrors these layouts).
//
// Conventions: OpenCV camera (x right, y down, z forward), millimetres. A point (X, Y, Z) in
// camera coordinates projects to u = fx X / Z + cx, v = fy Y / Z + cy; the centre of pixel
// (px, py) is at (u, v) = (px, py). Depth is the camera Z of the surface.

const TILE: u32 = 8u;
const NO_HIT: u32 = 0xffffffffu;
const MAX_COVER_WORDS: u32 = 4u;
const SLOT_VEC4S: u32 = 5u;
// Per vertex: position xyz (mm), normal xyz, texture u v, colour (rgba8 bits).
const VERTEX_STRIDE: u32 = 9u;

struct Params {
    n_views: u32,
    n_instances: u32,
    n_tris: u32,        // input triangles over all instances
    n_tiles: u32,       // tiles over all views
    cover_words: u32,   // u32 words of the per-pixel coverage bitmask
    cull_back: u32,     // 1: drop triangles facing away from the camera
    _pad0: u32,
    _pad1: u32,
}

struct View {
    fx: f32, fy: f32, cx: f32, cy: f32,
    width: u32, height: u32,
    pixel_offset: u32,  // first pixel of this view in the attribute images (NO_HIT: none)
    tile_offset: u32,
    tiles_x: u32, tiles_y: u32,
    inst_begin: u32, inst_count: u32,
    light_dir: vec3<f32>,   // direction the light travels, camera frame, unit
    ambient: f32,
    light_color: vec3<f32>, // diffuse colour times intensity
    z_near: f32,
    cover_offset: u32,  // first pixel of this view in the coverage image
    specular: f32,      // strength of the white Blinn-Phong highlight (0: none)
    shininess: f32,     // its exponent
    _pad0: u32,
}

struct Instance {
    r0: vec4<f32>,  // row 0 of R (model -> camera) and t.x in w
    r1: vec4<f32>,
    r2: vec4<f32>,
    nocs_min: vec4<f32>,
    nocs_inv_size: vec4<f32>,
    view: u32,
    local: u32,       // index of the instance within its view
    mesh: u32,
    tri_prefix: u32,  // index of this instance's first triangle among all instances
}

struct MeshInfo {
    vert_offset: u32,
    tri_offset: u32,
    tri_count: u32,
    flags: u32,       // 1: normals, 2: colours, 4: texture
    tex_offset: u32,
    tex_width: u32,
    tex_height: u32,
    vert_count: u32,
}

fn to_camera(inst: Instance, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        dot(inst.r0.xyz, v) + inst.r0.w,
        dot(inst.r1.xyz, v) + inst.r1.w,
        dot(inst.r2.xyz, v) + inst.r2.w,
    );
}

fn rotate(inst: Instance, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(inst.r0.xyz, v), dot(inst.r1.xyz, v), dot(inst.r2.xyz, v));
}

// Twice the signed area of (a, b, p): positive when p is left of a->b in a y-down image.
fn edge(a: vec2<f32>, b: vec2<f32>, p: vec2<f32>) -> f32 {
    return (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x);
}

// Inclusive range of pixel-centre coordinates covered by [lo, hi], clamped to [0, size - 1];
// empty when x > y.
fn pixel_range(lo: f32, hi: f32, size: u32) -> vec2<i32> {
    let a = max(i32(ceil(lo)), 0);
    let b = min(i32(floor(hi)), i32(size) - 1);
    return vec2<i32>(a, b);
}
