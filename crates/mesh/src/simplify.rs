//! Simplification for renderers that do not need every triangle (the multi-view refiner's soft
//! rasterizer, issue 17): meshoptimizer's edge-collapse simplifier with quadric error metrics,
//! bounded by a geometric error in millimetres. The kept vertices are original ones, not
//! moved, so anything computed from a vertex position (its NOCS) stays exact.
use crate::{Mesh, ValidationError};

/// A simplified mesh and the simplifier's estimate of its distance from the original (mm).
#[derive(Debug, Clone)]
pub struct Simplified {
    pub mesh: Mesh,
    pub error_mm: f32,
}

/// The mesh with as few triangles as meshoptimizer reaches while its error stays below
/// `max_error_mm` (and never fewer than `min_triangles`). Vertices at the same position are
/// welded first; the result keeps only the vertices its triangles use, with their normals
/// and colours, and no texture coordinates (welding may join vertices of different UVs).
/// `max_error_mm = 0` returns the welded mesh unchanged.
pub fn simplify(
    mesh: &Mesh,
    max_error_mm: f32,
    min_triangles: usize,
) -> Result<Simplified, ValidationError> {
    simplify_impl(mesh, max_error_mm, None, min_triangles)
}

/// As [`simplify`], with the vertex colours kept too: a colour change of `max_color_error`
/// (colours in [0, 1] per channel) costs as much as a displacement of `max_error_mm`, so flat
/// but painted regions keep their vertices (meshoptimizer's attribute-weighted error). A mesh
/// without colours, or a `max_color_error` that is not positive and finite, simplifies as with
/// [`simplify`].
pub fn simplify_colored(
    mesh: &Mesh,
    max_error_mm: f32,
    max_color_error: f32,
    min_triangles: usize,
) -> Result<Simplified, ValidationError> {
    let tol = (max_color_error.is_finite() && max_color_error > 0.0).then_some(max_color_error);
    simplify_impl(mesh, max_error_mm, tol, min_triangles)
}

fn simplify_impl(
    mesh: &Mesh,
    max_error_mm: f32,
    max_color_error: Option<f32>,
    min_triangles: usize,
) -> Result<Simplified, ValidationError> {
    mesh.validate()?;
    let (unique, remap) = meshopt::generate_vertex_remap(&mesh.positions, None);
    let mut first = vec![u32::MAX; unique];
    for (i, &u) in remap.iter().enumerate() {
        if first[u as usize] == u32::MAX {
            first[u as usize] = i as u32;
        }
    }
    let welded: Vec<[f32; 3]> = first.iter().map(|&i| mesh.positions[i as usize]).collect();
    let indices: Vec<u32> = mesh
        .triangles
        .iter()
        .flatten()
        .map(|&v| remap[v as usize])
        .collect();
    let mut error = 0.0f32;
    let colors = max_color_error.and_then(|c| mesh.colors.as_ref().map(|col| (c, col)));
    let kept = if !(max_error_mm > 0.0 && max_error_mm.is_finite()) {
        indices
    } else if let Some((tol, col)) = colors {
        let attrs: Vec<f32> = first.iter().flat_map(|&i| col[i as usize]).collect();
        let weight = max_error_mm / tol;
        let no_locks = vec![false; unique];
        meshopt::simplify_with_attributes_and_locks_decoder(
            &indices,
            &welded,
            &attrs,
            &[weight; 3],
            3 * std::mem::size_of::<f32>(),
            &no_locks,
            min_triangles * 3,
            max_error_mm,
            meshopt::SimplifyOptions::ErrorAbsolute,
            Some(&mut error),
        )
    } else {
        meshopt::simplify_decoder(
            &indices,
            &welded,
            min_triangles * 3,
            max_error_mm,
            meshopt::SimplifyOptions::ErrorAbsolute,
            Some(&mut error),
        )
    };
    // Compact: the used vertices in order of first use.
    let mut new_index = vec![u32::MAX; unique];
    let mut source = Vec::new();
    let mut triangles = Vec::with_capacity(kept.len() / 3);
    for t in kept.chunks_exact(3) {
        let mut tri = [0u32; 3];
        for (k, &v) in t.iter().enumerate() {
            if new_index[v as usize] == u32::MAX {
                new_index[v as usize] = source.len() as u32;
                source.push(first[v as usize] as usize);
            }
            tri[k] = new_index[v as usize];
        }
        triangles.push(tri);
    }
    let pick =
        |a: &Option<Vec<[f32; 3]>>| a.as_ref().map(|a| source.iter().map(|&i| a[i]).collect());
    Ok(Simplified {
        mesh: Mesh {
            positions: source.iter().map(|&i| mesh.positions[i]).collect(),
            normals: pick(&mesh.normals),
            colors: pick(&mesh.colors),
            uvs: None,
            texture: None,
            triangles,
        },
        error_mm: error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::primitives;

    /// Distance from `p` to the triangle (a, b, c), by projection or to its edges.
    fn point_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
        let sub = |u: [f64; 3], v: [f64; 3]| [u[0] - v[0], u[1] - v[1], u[2] - v[2]];
        let dot = |u: [f64; 3], v: [f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
        let cross = |u: [f64; 3], v: [f64; 3]| {
            [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ]
        };
        let seg = |a: [f64; 3], b: [f64; 3]| {
            let ab = sub(b, a);
            let t = (dot(sub(p, a), ab) / dot(ab, ab).max(1e-30)).clamp(0.0, 1.0);
            let q = [a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]];
            dot(sub(p, q), sub(p, q)).sqrt()
        };
        let n = cross(sub(b, a), sub(c, a));
        let nn = dot(n, n);
        if nn > 1e-30 {
            let d = dot(sub(p, a), n) / nn;
            let q = [p[0] - d * n[0], p[1] - d * n[1], p[2] - d * n[2]];
            let inside = [(a, b), (b, c), (c, a)]
                .iter()
                .all(|&(u, v)| dot(cross(sub(v, u), sub(q, u)), n) >= 0.0);
            if inside {
                return d.abs() * nn.sqrt();
            }
        }
        seg(a, b).min(seg(b, c)).min(seg(c, a))
    }

    #[test]
    fn a_fine_sphere_simplifies_within_its_error_bound() {
        // 80 mm radius, 200 × 200 segments: 79,600 triangles of well under a millimetre.
        let sphere = primitives::sphere([0.0; 3], 80.0, 200, 200, [0.5; 3]);
        let s = simplify(&sphere, 0.5, 0).unwrap();
        s.mesh.validate().unwrap();
        assert!(
            s.mesh.triangles.len() * 10 < sphere.triangles.len(),
            "{} of {} triangles kept",
            s.mesh.triangles.len(),
            sphere.triangles.len()
        );
        assert!(s.error_mm <= 0.5, "reported error {}", s.error_mm);
        // Every kept vertex is an original one, and every original vertex is within the bound
        // (plus the meshoptimizer estimate's slack) of the simplified surface.
        let f64s = |p: [f32; 3]| p.map(f64::from);
        for p in &s.mesh.positions {
            assert!(sphere.positions.contains(p));
        }
        for p in sphere.positions.iter().step_by(97) {
            let d = s
                .mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| f64s(s.mesh.positions[i as usize]));
                    point_triangle(f64s(*p), a, b, c)
                })
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1.0, "vertex {p:?} is {d} mm from the simplified sphere");
        }
        // Normals and colours follow their vertices.
        assert_eq!(
            s.mesh.colors.as_ref().unwrap().len(),
            s.mesh.positions.len()
        );
    }

    #[test]
    fn zero_error_keeps_every_triangle_and_bad_meshes_are_refused() {
        let cube = primitives::cuboid([0.0; 3], [10.0; 3], [1.0; 3]);
        let s = simplify(&cube, 0.0, 0).unwrap();
        assert_eq!(s.mesh.triangles.len(), cube.triangles.len());
        let mut bad = cube.clone();
        bad.triangles.push([0, 1, 999]);
        assert!(simplify(&bad, 1.0, 0).is_err());
    }
}
