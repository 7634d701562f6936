//! What to render: cameras, instances, lights.

/// Pinhole intrinsics (pixels), OpenCV convention.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// From a row-major 3×3 K (skew ignored).
    pub fn from_k(k: &[f64; 9]) -> Self {
        Self {
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
        }
    }
}

/// A directional light plus ambient term: colour = albedo · (ambient + color · max(0, n·(−direction)))
/// + color · specular · max(0, n·h)^shininess.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Direction the light travels, in camera coordinates (normalised when rendering).
    pub direction: [f64; 3],
    /// Diffuse colour times intensity.
    pub color: [f64; 3],
    pub ambient: f64,
    /// Strength of a Blinn-Phong highlight of the light's colour, `specular · max(0,
    /// n·h)^shininess` with `h` halfway between the directions to the light and to the camera,
    /// added to the diffuse colour, not tinted by the albedo (0: none, the default; the glossy
    /// plastic and metal of real objects shows such highlights).
    pub specular: f64,
    /// Blinn-Phong exponent of the highlight (larger: smaller, sharper).
    pub shininess: f64,
}

impl Default for Light {
    /// A headlight: light travelling along the viewing direction.
    fn default() -> Self {
        Self {
            direction: [0.0, 0.0, 1.0],
            color: [0.7, 0.7, 0.7],
            ambient: 0.3,
            specular: 0.0,
            shininess: 32.0,
        }
    }
}

/// The NOCS frame of a model: its bounding box (paper eq. 1–2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NocsFrame {
    pub min: [f64; 3],
    pub size: [f64; 3],
}

/// One object instance in a view.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderInstance {
    /// Index into the [`crate::MeshStore`].
    pub mesh: usize,
    /// Rotation model → camera, row-major.
    pub rotation: [f64; 9],
    /// Translation model → camera, mm.
    pub translation: [f64; 3],
    /// The NOCS frame; `None` uses the mesh's bounding box.
    pub nocs: Option<NocsFrame>,
}

/// One image to render.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
    pub instances: Vec<RenderInstance>,
    pub light: Light,
    /// Near clipping plane (camera z, mm).
    pub z_near: f64,
    /// Only the coverage bitmask is produced (no depth, ids, NOCS, normals or colour).
    pub coverage_only: bool,
}

impl View {
    pub fn new(intrinsics: Intrinsics, width: u32, height: u32) -> Self {
        Self {
            intrinsics,
            width,
            height,
            instances: Vec::new(),
            light: Light::default(),
            z_near: 10.0,
            coverage_only: false,
        }
    }
}

/// Switches that apply to a whole batch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RenderOptions {
    /// Drop triangles facing away from the camera (counter-clockwise front faces, i.e.
    /// outward normals by the right-hand rule). Does not change the image of closed meshes.
    pub cull_back_faces: bool,
    /// Fill the outputs with garbage before rasterizing (tests use it to catch unwritten pixels).
    pub poison_outputs: bool,
}
