//! CPU mirrors of the structs in `shaders/render/raster_common.wgsl`.
use bytemuck::{Pod, Zeroable};

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct GpuParams {
    pub n_views: u32,
    pub n_instances: u32,
    pub n_tris: u32,
    pub n_tiles: u32,
    pub cover_words: u32,
    pub cull_back: u32,
    pub _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct GpuView {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
    pub pixel_offset: u32,
    pub tile_offset: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    pub inst_begin: u32,
    pub inst_count: u32,
    pub light_dir: [f32; 3],
    pub ambient: f32,
    pub light_color: [f32; 3],
    pub z_near: f32,
    pub cover_offset: u32,
    pub specular: f32,
    pub shininess: f32,
    pub _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct GpuInstance {
    pub r: [[f32; 4]; 3],
    pub nocs_min: [f32; 4],
    pub nocs_inv_size: [f32; 4],
    pub view: u32,
    pub local: u32,
    pub mesh: u32,
    pub tri_prefix: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct GpuMesh {
    pub vert_offset: u32,
    pub tri_offset: u32,
    pub tri_count: u32,
    pub flags: u32,
    pub tex_offset: u32,
    pub tex_width: u32,
    pub tex_height: u32,
    pub vert_count: u32,
}

/// Floats per vertex in the packed vertex buffer (`VERTEX_STRIDE` in the shader).
pub(crate) const VERTEX_STRIDE: usize = 9;
/// vec4s per triangle slot (`SLOT_VEC4S`).
pub(crate) const SLOT_VEC4S: usize = 5;

#[cfg(test)]
mod tests {
    #[test]
    fn layouts_match_the_wgsl_structs() {
        // Sizes from the WGSL layout rules (vec3 aligned to 16 bytes).
        assert_eq!(std::mem::size_of::<super::GpuParams>(), 32);
        assert_eq!(std::mem::size_of::<super::GpuView>(), 96);
        assert_eq!(std::mem::offset_of!(super::GpuView, light_dir), 48);
        assert_eq!(std::mem::offset_of!(super::GpuView, light_color), 64);
        assert_eq!(std::mem::offset_of!(super::GpuView, cover_offset), 80);
        assert_eq!(std::mem::size_of::<super::GpuInstance>(), 96);
        assert_eq!(std::mem::size_of::<super::GpuMesh>(), 32);
    }
}
