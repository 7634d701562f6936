//! A plain f64 CPU reference of the soft rasterizer ([`crate::soft`]): the same math, every
//! pixel against every triangle, no tiling. Tests compare the GPU rasterizer with it and take
//! finite differences of [`render_camera`] to check the GPU gradients.
use dpod_mesh::Mesh;

use crate::soft::{
    resolve_depth_range, validate, vertex_nocs, SoftOutput, SoftParams, SoftView, SOFT_MIN_AREA2,
    SOFT_NEAR,
};
use crate::{Intrinsics, NocsFrame, RenderError};

type V2 = [f64; 2];

fn edge(a: V2, b: V2, p: V2) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

fn seg_d2(p: V2, a: V2, b: V2) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let l2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let d = [p[0] - a[0] - t * ab[0], p[1] - a[1] - t * ab[1]];
    d[0] * d[0] + d[1] * d[1]
}

fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// Soft silhouette and NOCS image of a mesh given by camera-space `vertices` (mm),
/// `triangles` and per-vertex NOCS, with the depth range `z_range` = (z_near, z_far).
#[allow(clippy::too_many_arguments)]
pub fn render_camera(
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
    nocs: &[[f64; 3]],
    intrinsics: Intrinsics,
    width: u32,
    height: u32,
    params: &SoftParams,
    z_range: (f64, f64),
) -> (Vec<f64>, Vec<[f64; 3]>) {
    let k = intrinsics;
    let sigma = params.sigma as f64;
    let gamma = params.gamma as f64;
    let cutoff = params.cutoff as f64;
    let radius = (cutoff * sigma).sqrt();
    let (z_near, z_far) = z_range;
    struct Screen {
        s: [V2; 3],
        z: [f64; 3],
        c: [[f64; 3]; 3],
        lo: V2,
        hi: V2,
    }
    let mut screen = Vec::new();
    for t in triangles {
        let p = t.map(|i| vertices[i as usize]);
        if p.iter().any(|v| v[2].is_nan() || v[2] < SOFT_NEAR) {
            continue;
        }
        let s = p.map(|v| [k.fx * v[0] / v[2] + k.cx, k.fy * v[1] / v[2] + k.cy]);
        let area2 = edge(s[0], s[1], s[2]).abs();
        if area2.is_nan() || area2 < SOFT_MIN_AREA2 {
            continue;
        }
        let lo = [0, 1].map(|d| s[0][d].min(s[1][d]).min(s[2][d]) - radius);
        let hi = [0, 1].map(|d| s[0][d].max(s[1][d]).max(s[2][d]) + radius);
        screen.push(Screen {
            s,
            z: p.map(|v| v[2]),
            c: t.map(|i| nocs[i as usize]),
            lo,
            hi,
        });
    }
    let n = (width * height) as usize;
    let mut sil = vec![0.0; n];
    let mut img = vec![[0.0; 3]; n];
    let mut logits: Vec<(f64, [f64; 3])> = Vec::new();
    for py in 0..height {
        for px in 0..width {
            let p = [px as f64, py as f64];
            let mut log_t = 0.0;
            logits.clear();
            for tri in &screen {
                if p[0] < tri.lo[0] || p[0] > tri.hi[0] || p[1] < tri.lo[1] || p[1] > tri.hi[1] {
                    continue;
                }
                let s = tri.s;
                let d2 = seg_d2(p, s[1], s[2])
                    .min(seg_d2(p, s[2], s[0]))
                    .min(seg_d2(p, s[0], s[1]));
                let e = [
                    edge(s[1], s[2], p),
                    edge(s[2], s[0], p),
                    edge(s[0], s[1], p),
                ];
                let esum = e[0] + e[1] + e[2];
                let inside = if esum > 0.0 {
                    e.iter().all(|&v| v >= 0.0)
                } else {
                    e.iter().all(|&v| v <= 0.0)
                };
                let x = if inside { d2 } else { -d2 } / sigma;
                if x < -cutoff {
                    continue;
                }
                let m = e.map(|v| (v / esum).max(0.0));
                let msum = m[0] + m[1] + m[2];
                let u: [f64; 3] = std::array::from_fn(|i| m[i] / msum / tri.z[i]);
                let zp = 1.0 / (u[0] + u[1] + u[2]);
                let b = u.map(|v| v * zp);
                let z = (z_far - zp) / (z_far - z_near);
                let c: [f64; 3] = std::array::from_fn(|d| {
                    b[0] * tri.c[0][d] + b[1] * tri.c[1][d] + b[2] * tri.c[2][d]
                });
                log_t -= softplus(x);
                logits.push((-softplus(-x) + z / gamma, c));
            }
            let bg = params.eps as f64 / gamma;
            let m = logits.iter().fold(bg, |m, l| m.max(l.0));
            let mut s = (bg - m).exp();
            let mut acc = [0.0; 3];
            for (a, c) in &logits {
                let w = (a - m).exp();
                s += w;
                for d in 0..3 {
                    acc[d] += w * c[d];
                }
            }
            let i = (py * width + px) as usize;
            sil[i] = 1.0 - log_t.exp();
            img[i] = acc.map(|v| v / s);
        }
    }
    (sil, img)
}

/// The soft images of `mesh` (vertex NOCS in `frame`) in `views`, as
/// [`crate::soft::SoftRasterizer::forward`] computes them.
pub fn forward(
    mesh: &Mesh,
    frame: NocsFrame,
    views: &[SoftView],
    params: &SoftParams,
) -> Result<Vec<SoftOutput>, RenderError> {
    validate(params, views)?;
    let nocs = vertex_nocs(mesh, frame);
    Ok(views
        .iter()
        .map(|v| {
            let cam: Vec<[f64; 3]> = mesh
                .positions
                .iter()
                .map(|p| v.to_camera(p.map(f64::from)))
                .collect();
            let range = resolve_depth_range(params, v, &mesh.positions);
            let (sil, img) = render_camera(
                &cam,
                &mesh.triangles,
                &nocs,
                v.intrinsics,
                v.width,
                v.height,
                params,
                range,
            );
            SoftOutput {
                width: v.width,
                height: v.height,
                silhouette: sil.iter().map(|&a| a as f32).collect(),
                nocs: img.iter().map(|c| c.map(|x| x as f32)).collect(),
            }
        })
        .collect())
}
