//! What the synth crate's tests share.
use dpod_geometry::Symmetries;
use dpod_mesh::{primitives::demo_object, ModelInfo, Texture};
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

/// A checkerboard of two colours, `n × n` texels.
pub fn checker(n: u32, a: [u8; 3], b: [u8; 3]) -> Texture {
    let mut rgba = Vec::new();
    for y in 0..n {
        for x in 0..n {
            let c = if (x / 4 + y / 4) % 2 == 0 { a } else { b };
            rgba.extend_from_slice(&[c[0], c[1], c[2], 255]);
        }
    }
    Texture {
        width: n,
        height: n,
        rgba,
    }
}
