//! A plain CPU reference of the NOCS rasterizer in f64: the same conventions (pixel centres at
//! integer coordinates, closed triangles, near-plane clipping, nearest hit with ties broken by
//! instance, triangle and clipped part), computed per triangle over its pixel box with no tiling.
//! Tests compare the GPU rasterizer against it.
use dpod_mesh::Mesh;

use crate::output::{RenderedView, NO_HIT};
use crate::scene::{RenderOptions, View};
use crate::store::mesh_nocs_frame;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn mat_vec(r: &[f64; 9], v: V3) -> V3 {
    [
        r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
        r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
        r[6] * v[0] + r[7] * v[1] + r[8] * v[2],
    ]
}
fn edge(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}
fn v3(p: [f32; 3]) -> V3 {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

/// The winner so far at one pixel.
#[derive(Clone, Copy)]
struct Hit {
    z: f64,
    inst: usize,
    tri: usize,
    part: usize,
    bary: V3,
}

fn better(a: &Hit, b: &Option<Hit>) -> bool {
    match b {
        None => true,
        Some(b) => (a.z, a.inst, a.tri, a.part) < (b.z, b.inst, b.tri, b.part),
    }
}

fn pixel_range(lo: f64, hi: f64, size: u32) -> (i64, i64) {
    (
        (lo.ceil() as i64).max(0),
        (hi.floor() as i64).min(size as i64 - 1),
    )
}

fn texel(tex: &dpod_mesh::Texture, x: i64, y: i64) -> V3 {
    let (w, h) = (tex.width as i64, tex.height as i64);
    let (xx, yy) = (x.rem_euclid(w), y.rem_euclid(h));
    let i = ((yy * w + xx) * 4) as usize;
    [
        tex.rgba[i] as f64 / 255.0,
        tex.rgba[i + 1] as f64 / 255.0,
        tex.rgba[i + 2] as f64 / 255.0,
    ]
}

fn sample(tex: &dpod_mesh::Texture, uv: [f64; 2]) -> V3 {
    let x = uv[0] * tex.width as f64 - 0.5;
    let y = (1.0 - uv[1]) * tex.height as f64 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let mix = |a: V3, b: V3, t: f64| add(scale(a, 1.0 - t), scale(b, t));
    let top = mix(texel(tex, ix, iy), texel(tex, ix + 1, iy), fx);
    let bottom = mix(texel(tex, ix, iy + 1), texel(tex, ix + 1, iy + 1), fx);
    mix(top, bottom, fy)
}

/// Renders `views` of `meshes` on the CPU. Outputs have the layout of [`crate::Renderer::render`].
pub fn render(meshes: &[&Mesh], views: &[View], opts: &RenderOptions) -> Vec<RenderedView> {
    let max_instances = views.iter().map(|v| v.instances.len()).max().unwrap_or(0);
    let cover_words = max_instances.div_ceil(32).max(1);
    let mut global_inst = 0usize;
    let mut out = Vec::new();
    for view in views {
        let (w, h) = (view.width, view.height);
        let n = (w * h) as usize;
        let k = view.intrinsics;
        let mut hits: Vec<Option<Hit>> = vec![None; n];
        let mut coverage = vec![0u32; n * cover_words];
        for (local, inst) in view.instances.iter().enumerate() {
            let mesh = meshes[inst.mesh];
            for (ti, tri) in mesh.triangles.iter().enumerate() {
                let p: [V3; 3] = std::array::from_fn(|c| {
                    add(
                        mat_vec(&inst.rotation, v3(mesh.positions[tri[c] as usize])),
                        inst.translation,
                    )
                });
                if opts.cull_back_faces && dot(cross(sub(p[1], p[0]), sub(p[2], p[0])), p[0]) >= 0.0
                {
                    continue;
                }
                // Sutherland–Hodgman against z = z_near, carrying barycentrics.
                let bc = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
                let zn = view.z_near;
                let mut poly: Vec<(V3, V3)> = Vec::with_capacity(4);
                for c in 0..3 {
                    let (a, b) = (p[c], p[(c + 1) % 3]);
                    let (ba, bb) = (bc[c], bc[(c + 1) % 3]);
                    let (ain, bin) = (a[2] >= zn, b[2] >= zn);
                    if ain {
                        poly.push((a, ba));
                    }
                    if ain != bin {
                        let s = (zn - a[2]) / (b[2] - a[2]);
                        let mut q = add(a, scale(sub(b, a), s));
                        q[2] = zn;
                        poly.push((q, add(ba, scale(sub(bb, ba), s))));
                    }
                }
                if poly.len() < 3 {
                    continue;
                }
                let parts: &[[usize; 3]] = if poly.len() == 4 {
                    &[[0, 1, 2], [0, 2, 3]]
                } else {
                    &[[0, 1, 2]]
                };
                for (part, idx) in parts.iter().enumerate() {
                    let q: [(V3, V3); 3] = std::array::from_fn(|c| poly[idx[c]]);
                    let s: [[f64; 2]; 3] = std::array::from_fn(|c| {
                        let v = q[c].0;
                        [k.fx * v[0] / v[2] + k.cx, k.fy * v[1] / v[2] + k.cy]
                    });
                    let area = edge(s[0], s[1], s[2]);
                    if area == 0.0 {
                        continue;
                    }
                    let lo = [0, 1].map(|d| s[0][d].min(s[1][d]).min(s[2][d]));
                    let hi = [0, 1].map(|d| s[0][d].max(s[1][d]).max(s[2][d]));
                    let (x0, x1) = pixel_range(lo[0], hi[0], w);
                    let (y0, y1) = pixel_range(lo[1], hi[1], h);
                    for py in y0..=y1 {
                        for px in x0..=x1 {
                            let pp = [px as f64, py as f64];
                            let wv = [
                                edge(s[1], s[2], pp),
                                edge(s[2], s[0], pp),
                                edge(s[0], s[1], pp),
                            ];
                            let inside = if area > 0.0 {
                                wv.iter().all(|&x| x >= 0.0)
                            } else {
                                wv.iter().all(|&x| x <= 0.0)
                            };
                            if !inside {
                                continue;
                            }
                            let l = wv.map(|x| x / area);
                            let iz: f64 = (0..3).map(|c| l[c] / q[c].0[2]).sum();
                            let z = 1.0 / iz;
                            let pix = (py as u32 * w + px as u32) as usize;
                            coverage[pix * cover_words + local / 32] |= 1 << (local % 32);
                            let mut bary = [0.0; 3];
                            for c in 0..3 {
                                bary = add(bary, scale(q[c].1, l[c] / q[c].0[2] * z));
                            }
                            let hit = Hit {
                                z,
                                inst: global_inst + local,
                                tri: ti,
                                part,
                                bary,
                            };
                            if better(&hit, &hits[pix]) {
                                hits[pix] = Some(hit);
                            }
                        }
                    }
                }
            }
        }
        let mut rv = RenderedView {
            width: w,
            height: h,
            cover_words,
            coverage,
            n_instances: view.instances.len(),
            ..Default::default()
        };
        if !view.coverage_only {
            let dl = view.light.direction;
            let dn = dot(dl, dl).sqrt();
            let light_dir = if dn > 0.0 {
                scale(dl, 1.0 / dn)
            } else {
                [0.0, 0.0, 1.0]
            };
            rv.depth = vec![0.0; n];
            rv.instance = vec![NO_HIT; n];
            rv.triangle = vec![NO_HIT; n];
            rv.nocs = vec![[0.0; 3]; n];
            rv.normal = vec![[0.0; 3]; n];
            rv.rgb = vec![[0; 3]; n];
            for (pix, hit) in hits.iter().enumerate() {
                let Some(hit) = hit else { continue };
                let local = hit.inst - global_inst;
                let inst = &view.instances[local];
                let mesh = meshes[inst.mesh];
                let frame = inst.nocs.unwrap_or_else(|| mesh_nocs_frame(mesh));
                let tri = mesh.triangles[hit.tri];
                let m: [V3; 3] = std::array::from_fn(|c| v3(mesh.positions[tri[c] as usize]));
                let b = hit.bary;
                let model = add(add(scale(m[0], b[0]), scale(m[1], b[1])), scale(m[2], b[2]));
                let nocs: [f64; 3] =
                    std::array::from_fn(|d| (model[d] - frame.min[d]) / frame.size[d]);
                let mut nrm = match &mesh.normals {
                    Some(ns) => {
                        let nn: [V3; 3] = std::array::from_fn(|c| v3(ns[tri[c] as usize]));
                        mat_vec(
                            &inst.rotation,
                            add(
                                add(scale(nn[0], b[0]), scale(nn[1], b[1])),
                                scale(nn[2], b[2]),
                            ),
                        )
                    }
                    None => mat_vec(&inst.rotation, cross(sub(m[1], m[0]), sub(m[2], m[0]))),
                };
                let len = dot(nrm, nrm).sqrt();
                if len > 0.0 {
                    nrm = scale(nrm, 1.0 / len);
                }
                let (px, py) = ((pix % w as usize) as f64, (pix / w as usize) as f64);
                let ray = [(px - k.cx) / k.fx, (py - k.cy) / k.fy, 1.0];
                if dot(nrm, ray) > 0.0 {
                    nrm = scale(nrm, -1.0);
                }
                let albedo = if let (Some(uvs), Some(tex)) = (&mesh.uvs, &mesh.texture) {
                    let uv = (0..3).fold([0.0, 0.0], |acc, c| {
                        let t = uvs[tri[c] as usize];
                        [acc[0] + b[c] * t[0] as f64, acc[1] + b[c] * t[1] as f64]
                    });
                    sample(tex, uv)
                } else if let Some(cs) = &mesh.colors {
                    // Colours go through the same 8-bit quantisation as on the GPU.
                    (0..3).fold([0.0; 3], |acc, c| {
                        let q = crate::store::pack_rgba8(cs[tri[c] as usize]).to_le_bytes();
                        add(
                            acc,
                            scale([q[0] as f64, q[1] as f64, q[2] as f64], b[c] / 255.0),
                        )
                    })
                } else {
                    [0.7; 3]
                };
                let diffuse = dot(nrm, scale(light_dir, -1.0)).max(0.0);
                let highlight = if view.light.specular > 0.0 {
                    let to_camera = scale(ray, -1.0 / dot(ray, ray).sqrt());
                    let h = add(scale(light_dir, -1.0), to_camera);
                    let h = scale(h, 1.0 / dot(h, h).sqrt());
                    view.light.specular * dot(nrm, h).max(0.0).powf(view.light.shininess)
                } else {
                    0.0
                };
                let shade: [u8; 3] = std::array::from_fn(|d| {
                    let v = albedo[d] * (view.light.ambient + view.light.color[d] * diffuse)
                        + view.light.color[d] * highlight;
                    (v.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u8
                });
                rv.depth[pix] = hit.z as f32;
                rv.instance[pix] = local as u32;
                rv.triangle[pix] = hit.tri as u32;
                rv.nocs[pix] = nocs.map(|v| v as f32);
                rv.normal[pix] = nrm.map(|v| v as f32);
                rv.rgb[pix] = shade;
            }
        }
        global_inst += view.instances.len();
        out.push(rv);
    }
    out
}
