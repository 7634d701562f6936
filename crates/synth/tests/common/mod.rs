//! What the synth crate's tests share.
use dpod_geometry::Symmetries;
use dpod_mesh::{primitives::demo_object, ModelInfo};
use dpod_render::NocsFrame;
use dpod_synth::SynthModel;

/// The demo object with its bounding-box NOCS frame and no symmetry.
pub fn model() -> SynthModel {
    let mesh = demo_object();
    let info = ModelInfo::from_mesh(&mesh);
    SynthModel {
        mesh,
        frame: NocsFrame {
            min: info.min,
            size: info.size,
        },
        symmetries: Symmetries::none(),
    }
}
