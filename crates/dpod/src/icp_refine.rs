//! `dpod estimate --refine icp`: point-to-plane ICP of each estimate against the depth image
//! (paper: the depth variants' refinement). The scene points are the valid depth pixels inside
//! the detection box within 0.6 × diameter of the estimated object centre's depth; the model
//! points are those facing the camera at the estimate.
use std::collections::BTreeMap;

use anyhow::{Context, Result};
use dpod_geometry::{front_facing_points, Camera, DVec3, DepthImage, IcpOptions, IcpTarget, Pose};
use dpod_mesh::ModelInfo;

/// Model points (subsampled) with normals, per object.
pub struct IcpModel {
    pub points: Vec<DVec3>,
    pub normals: Vec<DVec3>,
    /// Model-frame centre of the bounding box.
    pub centre: DVec3,
    pub diameter: f64,
}

/// Model points used by ICP.
const ICP_POINTS: usize = 3000;
/// Fewest scene points ICP runs with.
const MIN_SCENE_POINTS: usize = 50;

impl IcpModel {
    /// [`ICP_POINTS`] points spread over the surface by area (deterministic), with their
    /// triangles' normals: vertices alone would leave the flat faces of low-poly models empty.
    pub fn new(mesh: &dpod_mesh::Mesh, info: &ModelInfo) -> Self {
        let v = |i: u32| {
            let p = mesh.positions[i as usize];
            DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
        };
        let tris: Vec<[DVec3; 3]> = mesh
            .triangles
            .iter()
            .map(|t| [v(t[0]), v(t[1]), v(t[2])])
            .collect();
        let areas: Vec<f64> = tris
            .iter()
            .map(|t| 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length())
            .collect();
        let total: f64 = areas.iter().sum();
        let mut points = Vec::with_capacity(ICP_POINTS);
        let mut normals = Vec::with_capacity(ICP_POINTS);
        if total > 0.0 {
            // Stratified over the cumulative area, with a fixed low-discrepancy offset inside
            // each triangle: the same points every run.
            let mut acc = 0.0;
            let mut k = 0usize;
            for (t, a) in tris.iter().zip(&areas) {
                acc += a;
                let n = (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero();
                while k < ICP_POINTS && (k as f64 + 0.5) * total / ICP_POINTS as f64 <= acc {
                    let (mut r1, mut r2) = (
                        (k as f64 * 0.754_877_666).fract(),
                        (k as f64 * 0.569_840_291).fract(),
                    );
                    if r1 + r2 > 1.0 {
                        (r1, r2) = (1.0 - r1, 1.0 - r2);
                    }
                    points.push(t[0] + r1 * (t[1] - t[0]) + r2 * (t[2] - t[0]));
                    normals.push(n);
                    k += 1;
                }
            }
        }
        Self {
            points,
            normals,
            centre: DVec3::from_array(info.min) + 0.5 * DVec3::from_array(info.size),
            diameter: info.diameter,
        }
    }
}

/// ICP-refines `pose` of an object detected in `bbox` (`[x, y, w, h]`); `None` when the box
/// holds too few depth points near the estimate or ICP finds no fit (the estimate is then
/// kept; the reason is logged).
pub fn refine_with_depth(
    model: &IcpModel,
    pose: &Pose,
    bbox: [f64; 4],
    depth: &DepthImage,
    camera: &Camera,
) -> Result<Option<Pose>> {
    let z = pose.transform_point(model.centre).z;
    let band = 0.6 * model.diameter;
    let (w, h) = (depth.width, depth.height);
    let x0 = bbox[0].floor().max(0.0) as usize;
    let y0 = bbox[1].floor().max(0.0) as usize;
    let x1 = ((bbox[0] + bbox[2]).ceil().max(0.0) as usize).min(w);
    let y1 = ((bbox[1] + bbox[3]).ceil().max(0.0) as usize).min(h);
    let mut mask = vec![false; w * h];
    let mut count = 0;
    for y in y0..y1 {
        for x in x0..x1 {
            if let Some(d) = depth.get(x, y) {
                if (d - z).abs() < band {
                    mask[y * w + x] = true;
                    count += 1;
                }
            }
        }
    }
    if count < MIN_SCENE_POINTS {
        return Ok(None);
    }
    let target = match IcpTarget::from_depth(depth, camera, Some(&mask)) {
        Ok(t) => t,
        Err(e) => {
            log::info!("ICP at {bbox:?}: no scene points ({e})");
            return Ok(None);
        }
    };
    let source = front_facing_points(&model.points, &model.normals, pose)?;
    if source.len() < 3 {
        return Ok(None);
    }
    let opts = IcpOptions {
        max_correspondence_distance: (0.1 * model.diameter).clamp(5.0, 30.0),
        ..Default::default()
    };
    match dpod_refine::refine_icp(&source, &target, pose, &opts) {
        Ok(p) => Ok(Some(p)),
        Err(e) => {
            log::info!("ICP at {bbox:?}: no fit ({e}); the estimate is kept");
            Ok(None)
        }
    }
}

/// ICP models of `ids` from a BOP dataset.
pub fn icp_models(
    ds: &dpod_data::BopDataset,
    infos: &BTreeMap<u32, ModelInfo>,
    ids: impl IntoIterator<Item = u32>,
) -> Result<BTreeMap<u32, IcpModel>> {
    let mut out = BTreeMap::new();
    for id in ids {
        let info = infos
            .get(&id)
            .with_context(|| format!("object {id} is not in models_info.json"))?;
        let path = ds.model_path(id);
        let mesh =
            dpod_mesh::load_mesh(&path).with_context(|| format!("loading {}", path.display()))?;
        out.insert(id, IcpModel::new(&mesh, info));
    }
    Ok(out)
}
