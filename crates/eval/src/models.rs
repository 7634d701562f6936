//! The object models used by the evaluation: bop_toolkit evaluates with the `models_eval`
//! models (`dataset_params.get_model_params(..., model_type='eval')`) for every error, VSD
//! renders included; their `models_info.json` gives the diameters and symmetries.
use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use dpod_data::BopDataset;
use dpod_geometry::{DVec3, SymTransform, Symmetries};
use dpod_mesh::{Mesh, ModelInfo};

/// One object's evaluation model.
pub struct EvalModel {
    pub obj_id: u32,
    /// `models_info.json` diameter (mm).
    pub diameter: f64,
    /// Model vertices (the points of MSSD, MSPD and ADD(-S)).
    pub points: Vec<DVec3>,
    /// bop_toolkit `get_symmetry_transformations(info, max_sym_disc_step=0.01)`, identity first.
    pub syms: Vec<SymTransform>,
    /// Has annotated symmetries: ADD-S instead of ADD (bop_toolkit's `symmetric_obj_ids`).
    pub symmetric: bool,
    /// The mesh VSD renders.
    pub mesh: Mesh,
}

/// The models of a dataset, by object id.
pub struct EvalModels {
    pub dir: PathBuf,
    pub models: BTreeMap<u32, EvalModel>,
}

impl EvalModels {
    /// Each model's diameter (mm), by object id.
    pub fn diameters(&self) -> BTreeMap<u32, f64> {
        self.models.iter().map(|(k, m)| (*k, m.diameter)).collect()
    }

    /// `models_eval/` when the dataset has it, else `models/`.
    pub fn models_dir(ds: &BopDataset) -> PathBuf {
        let eval = ds.root().join("models_eval");
        if eval.join("models_info.json").exists() {
            eval
        } else {
            ds.models_dir()
        }
    }

    /// Loads `obj_{id:06}.ply` and the `models_info.json` entry of each id.
    pub fn load(ds: &BopDataset, ids: &[u32]) -> Result<Self> {
        let dir = Self::models_dir(ds);
        let info_path = dir.join("models_info.json");
        let infos: BTreeMap<u32, ModelInfo> = if info_path.exists() {
            dpod_mesh::load_models_info(&info_path)?
        } else {
            dpod_mesh::load_models_info(&ds.models_info_path())?
        };
        let mut models = BTreeMap::new();
        for &id in ids {
            if models.contains_key(&id) {
                continue;
            }
            let path = dir.join(format!("obj_{id:06}.ply"));
            let mesh = dpod_mesh::load_mesh(&path).with_context(|| format!("object {id}"))?;
            let info = infos
                .get(&id)
                .with_context(|| format!("object {id} has no entry in {}", info_path.display()))?;
            let sym =
                Symmetries::from_bop(&info.symmetries_discrete, &info.continuous_symmetry_pairs())
                    .with_context(|| format!("symmetries of object {id}"))?;
            let points: Vec<DVec3> = mesh
                .positions
                .iter()
                .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                .collect();
            anyhow::ensure!(!points.is_empty(), "{} has no vertices", path.display());
            models.insert(
                id,
                EvalModel {
                    obj_id: id,
                    diameter: info.diameter,
                    points,
                    syms: sym.bop_transformations(),
                    symmetric: !sym.is_empty(),
                    mesh,
                },
            );
        }
        Ok(Self { dir, models })
    }

    /// The model of `obj_id`.
    pub fn get(&self, obj_id: u32) -> Result<&EvalModel> {
        self.models
            .get(&obj_id)
            .with_context(|| format!("object {obj_id} was not loaded"))
    }
}
