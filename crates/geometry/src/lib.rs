//! `dpod-geometry`: the geometric core of DPODv2 (third stage and the CPU half of the fourth).
//!
//! Everything here is `f64`, CPU only, with glam types at the API and nalgebra for
//! decompositions. Conventions follow BOP / OpenCV: millimetres, camera x right, y down,
//! z forward, and poses map model to camera coordinates (`x_cam = R x_model + t`).
//!
//! * [`camera`], [`pose`], [`nocs`]: pinhole camera, rigid poses (incl. the 6D rotation
//!   representation of Zhou et al. 2019), NOCS mapping π_M (paper eq. 1–2).
//! * [`symmetry`]: BOP symmetry sets, their discretisation and the paper's pose disambiguation.
//! * [`epnp`], [`ransac`], [`pnp_ransac`], [`kabsch`]: pose from 2D–3D / 3D–3D correspondences
//!   (EPnP, Grunert's P3P as the default minimal solver, LO-RANSAC, Levenberg–Marquardt).
//! * [`object_space`]: PnP refinement on object-space residuals, for correspondences whose noise
//!   is in the 3D points (CENet's), where the reprojection error biases the depth.
//! * [`icp`], [`depth`]: ICP refinement against points back-projected from a depth image.
//! * [`metrics`]: pose errors as defined by the bop_toolkit and the paper's correspondence error.
//!
//! Bad input (too few points, degenerate configurations, NaN / infinite values,
//! mismatched lengths) returns a [`GeomError`]; nothing panics or loops forever.
#![deny(missing_docs)]
// `!(x > eps)` is used on purpose: it is also true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod camera;
pub mod correspondence;
pub mod depth;
pub mod epnp;
pub mod error;
pub mod icp;
pub mod kabsch;
mod linalg;
mod lm;
pub mod metrics;
pub mod nocs;
pub mod object_space;
mod p3p;
pub mod pnp_ransac;
pub mod pose;
pub mod ransac;
pub mod symmetry;

pub use camera::Camera;
pub use correspondence::{kabsch_pairs, pnp_pairs, Correspondence};
pub use depth::{backproject, normals_from_depth, BackProjected, DepthImage};
pub use epnp::epnp;
pub use error::{GeomError, Result};
pub use icp::{
    front_facing_points, icp, IcpMethod, IcpOptions, IcpResult, IcpTarget, RobustKernel,
};
pub use kabsch::{kabsch, kabsch_ransac, kabsch_weighted, KabschRansacOptions};
pub use linalg::MAX_COORDINATE;
pub use lm::refine_pnp_lm;
pub use metrics::{
    add, adds, correspondence_error, mspd, mssd, rotation_error_deg, translation_error, PointSet,
};
pub use nocs::NocsFrame;
pub use object_space::{refine_pnp_object_space, ObjectSpaceFit, ObjectSpaceOptions};
pub use p3p::p3p_solutions;
pub use pnp_ransac::{pnp_ransac, MinimalSolver, PnpRansacOptions, PnpRefit};
pub use pose::Pose;
pub use ransac::{RansacOptions, RansacResult};
pub use symmetry::{ContinuousSymmetry, SymTransform, Symmetries};

pub use glam::{DMat3, DQuat, DVec2, DVec3};
