//! The synthetic data of a run: models from a BOP models folder and the crop sampler settings.
use std::collections::BTreeMap;
use std::path::Path;

use dpod_cenet::TrainTargets;
use dpod_geometry::Symmetries;
use dpod_mesh::ModelInfo;
use dpod_render::{Intrinsics, NocsFrame};
use dpod_synth::{CropSample, CropSamplerConfig, Modality, SynthModel};

use crate::{TrainConfig, TrainError};

/// One object of a models folder: its mesh, `models_info.json` entry and sampler model.
pub struct LoadedModel {
    pub id: u32,
    pub info: ModelInfo,
    pub model: SynthModel,
}

/// Loads `obj_{id:06}.ply` for each id of `ids` from `dir` with its `models_info.json` entry
/// (computed from the mesh when the file or the entry is missing).
pub fn load_synth_models(dir: &Path, ids: &[u32]) -> Result<Vec<LoadedModel>, TrainError> {
    let info_path = dir.join("models_info.json");
    let infos: BTreeMap<u32, ModelInfo> = if info_path.exists() {
        dpod_mesh::load_models_info(&info_path).map_err(|e| TrainError::io(&info_path, e))?
    } else {
        BTreeMap::new()
    };
    let mut out = Vec::new();
    for &id in ids {
        let path = dir.join(format!("obj_{id:06}.ply"));
        let mesh = dpod_mesh::load_mesh(&path).map_err(|e| TrainError::io(&path, e))?;
        let info = infos
            .get(&id)
            .cloned()
            .unwrap_or_else(|| ModelInfo::from_mesh(&mesh));
        let cont = info.continuous_symmetry_pairs();
        let symmetries = Symmetries::from_bop(&info.symmetries_discrete, &cont)
            .map_err(|e| TrainError::io(&info_path, format!("symmetries of object {id}: {e}")))?;
        let model = SynthModel {
            mesh,
            frame: NocsFrame {
                min: info.min,
                size: info.size.map(|s| if s > 0.0 { s } else { 1.0 }),
            },
            symmetries,
        };
        out.push(LoadedModel { id, info, model });
    }
    Ok(out)
}

/// Every `obj_NNNNNN.ply` id in `dir`, ascending.
pub(crate) fn model_ids(dir: &Path) -> Result<Vec<u32>, TrainError> {
    dpod_mesh::model_ids(dir).map_err(|e| TrainError::io(dir, e))
}

/// The crop sampler settings of a run, the table's textures (if any) loaded.
pub fn sampler_config(cfg: &TrainConfig) -> Result<CropSamplerConfig, TrainError> {
    let s = &cfg.sampler;
    Ok(CropSamplerConfig {
        size: cfg.network.input_size as u32,
        intrinsics: Intrinsics {
            fx: s.camera.fx,
            fy: s.camera.fy,
            cx: s.camera.cx,
            cy: s.camera.cy,
        },
        image_size: (s.camera.width, s.camera.height),
        distance: (s.distance[0], s.distance[1]),
        box_jitter: s.box_jitter,
        occluder_probability: s.occluder_probability,
        max_occlusion: s.max_occlusion,
        modality: if cfg.network.in_channels == 1 {
            Modality::Depth
        } else {
            Modality::Rgb
        },
        // The run's object is model 0 (see `trainer`); the others only occlude.
        targets: vec![0],
        rotations: s.rotations.prior(),
        mesh_tolerance: s.mesh_tolerance,
        framing: s.framing.framing(),
        photometric: s.photometric,
        camera_resolution: s.camera_resolution,
        table: s.table.as_ref().map(|t| t.table(cfg.seed)).transpose()?,
    })
}

/// The crops of one training step laid out as [`dpod_cenet::TrainableCenet::train_step`] takes
/// them: inputs NCHW, masks and NOCS targets crop-major.
pub struct CropBatch {
    pub input: Vec<f32>,
    pub mask: Vec<bool>,
    pub nocs: Vec<[f32; 3]>,
}

impl CropBatch {
    pub fn new(samples: &[CropSample]) -> Self {
        Self {
            input: samples
                .iter()
                .flat_map(|s| s.input.iter().copied())
                .collect(),
            mask: samples
                .iter()
                .flat_map(|s| s.mask.iter().copied())
                .collect(),
            nocs: samples
                .iter()
                .flat_map(|s| s.nocs.iter().copied())
                .collect(),
        }
    }

    pub fn targets(&self) -> TrainTargets<'_> {
        TrainTargets {
            mask: &self.mask,
            nocs: &self.nocs,
        }
    }
}
