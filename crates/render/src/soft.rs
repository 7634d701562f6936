//! A differentiable soft rasterizer (Liu et al., "Soft Rasterizer", as used by DPODv2's
//! multi-view refiner): the silhouette and NOCS image of one mesh in several views, and the
//! gradient of a loss on them with respect to the camera-space vertex positions.
//!
//! Per pixel p and screen triangle j: d_j(p) is the distance (px) from p to the boundary of the
//! triangle's closed projection, δ = +1 inside and −1 outside, D_j = sigmoid(δ d_j² / σ).
//! * Silhouette: A = 1 − Π_j (1 − D_j).
//! * NOCS: I = Σ_j w_j C_j + w_b C_b with C_b = 0, w_j = D_j exp(z_j/γ) / Z,
//!   w_b = exp(ε/γ) / Z (Z the normaliser), z_j = (z_far − z)/(z_far − z_near) the normalised
//!   inverse depth of the triangle's point at p, and C_j its NOCS. That point has the
//!   barycentrics of p with respect to the screen triangle, clamped (negative ones set to 0 and
//!   the rest renormalised, as in SoftRas) and made perspective-correct.
//! * Triangles farther than `sqrt(cutoff σ)` px outside a pixel contribute nothing there.
//! * Triangles with a vertex closer than 1 mm to the camera plane (or behind it) are skipped,
//!   and so are screen triangles of (twice the) area below 1e-6 px². Back faces are kept: the
//!   silhouette needs them and the depth weighting hides them in the NOCS image.
//!
//! On the GPU (shaders/render/soft_*.wgsl), every (view, triangle) pair is set up and binned
//! into 16×16-pixel tiles (its box grown by the cutoff radius); the lists are filled per tile in
//! triangle order, so the results are deterministic. The backward pass writes a partial
//! gradient per (tile, triangle) list entry and the host adds them per vertex in list order.
//!
//! `z_near`/`z_far` (mm) only normalise the depth; when not given they come per view from the
//! camera-space depth range of the mesh's vertices with a margin of a tenth of that range plus
//! 1 mm (see [`resolve_depth_range`]). The gradients treat them as constants.
use std::sync::Arc;

use dpod_gpu::{BufferPool, GpuBuffer, GpuContext, UniformBuffer};
use dpod_mesh::Mesh;

use crate::gpu_types::GpuParams;
use crate::scene::{Intrinsics, NocsFrame};
use crate::RenderError;

/// Side of the soft rasterizer's square screen tiles (`SOFT_TILE` of soft_common.wgsl).
pub const SOFT_TILE: u32 = 16;
/// Most triangles a [`SoftMesh`] may have.
pub const SOFT_MAX_TRIANGLES: usize = 1 << 21;
/// Triangles with a vertex at camera z below this (mm) are skipped.
pub const SOFT_NEAR: f64 = 1.0;
/// Screen triangles with |twice the signed area| below this (px²) are skipped.
pub const SOFT_MIN_AREA2: f64 = 1.0e-6;
const SLOT_VEC4S: usize = 4;

/// Parameters of the soft rasterizer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftParams {
    /// Sharpness of the silhouette (px²): D = sigmoid(δ d² / σ).
    pub sigma: f32,
    /// Depth temperature of the NOCS aggregation.
    pub gamma: f32,
    /// Normalised depth of the background.
    pub eps: f32,
    /// Depth normalisation range (camera z, mm); `None`: per view from the vertices.
    pub z_near: Option<f32>,
    pub z_far: Option<f32>,
    /// Triangles with δ d² / σ < −cutoff at a pixel do not contribute there. The default,
    /// 9.21 = ln 10⁴, drops D < 10⁻⁴ (SoftRas's `dist_eps`): a radius of 3 px at σ = 1.
    pub cutoff: f32,
}

impl Default for SoftParams {
    fn default() -> Self {
        Self {
            sigma: 1.0,
            gamma: 1e-2,
            eps: 1e-3,
            z_near: None,
            z_far: None,
            cutoff: 9.21,
        }
    }
}

/// One camera looking at the mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftView {
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
    /// Rotation model → camera, row-major.
    pub rotation: [f64; 9],
    /// Translation model → camera, mm.
    pub translation: [f64; 3],
}

impl SoftView {
    /// Camera-space position of a model point.
    pub fn to_camera(&self, v: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0] * v[0] + r[1] * v[1] + r[2] * v[2] + t[0],
            r[3] * v[0] + r[4] * v[1] + r[5] * v[2] + t[1],
            r[6] * v[0] + r[7] * v[1] + r[8] * v[2] + t[2],
        ]
    }
}

/// The soft images of one view, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SoftOutput {
    pub width: u32,
    pub height: u32,
    pub silhouette: Vec<f32>,
    pub nocs: Vec<[f32; 3]>,
}

/// A mesh resident on the GPU for the soft rasterizer.
pub struct SoftMesh {
    /// Distinguishes meshes for [`SoftFrame`]'s check.
    id: u64,
    positions: GpuBuffer<[f32; 4]>,
    triangles: GpuBuffer<u32>,
    nocs: GpuBuffer<[f32; 4]>,
    cpu_positions: Vec<[f32; 3]>,
    cpu_triangles: Vec<[u32; 3]>,
    frame: NocsFrame,
}

impl SoftMesh {
    pub fn triangle_count(&self) -> usize {
        self.cpu_triangles.len()
    }
    pub fn vertex_count(&self) -> usize {
        self.cpu_positions.len()
    }
    pub fn nocs_frame(&self) -> NocsFrame {
        self.frame
    }
}

/// The NOCS of every vertex of `mesh` in `frame`: (x − min) / size.
pub fn vertex_nocs(mesh: &Mesh, frame: NocsFrame) -> Vec<[f64; 3]> {
    mesh.positions
        .iter()
        .map(|p| std::array::from_fn(|d| (p[d] as f64 - frame.min[d]) / frame.size[d]))
        .collect()
}

/// The depth range (z_near, z_far) used for one view: the given values, or the camera-space
/// depth range of the vertices grown by a tenth of its size plus 1 mm on each side.
pub fn resolve_depth_range(
    params: &SoftParams,
    view: &SoftView,
    positions: &[[f32; 3]],
) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    if params.z_near.is_none() || params.z_far.is_none() {
        for p in positions {
            let z = view.to_camera([p[0] as f64, p[1] as f64, p[2] as f64])[2];
            lo = lo.min(z);
            hi = hi.max(z);
        }
        if !lo.is_finite() || !hi.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
    }
    let margin = 0.1 * (hi - lo) + 1.0;
    let near = params.z_near.map_or(lo - margin, f64::from);
    let far = params.z_far.map_or(hi + margin, f64::from);
    (near, far)
}

fn check_params(params: &SoftParams) -> Result<(), RenderError> {
    let bad = |message: String| RenderError::InvalidView { view: 0, message };
    let pos = |v: f32| v.is_finite() && v > 0.0;
    if !pos(params.sigma) || !pos(params.gamma) || !pos(params.cutoff) || !params.eps.is_finite() {
        return Err(bad(format!(
            "invalid soft parameters (sigma, gamma and cutoff must be finite and positive, eps \
             finite): {params:?}"
        )));
    }
    if let (Some(n), Some(f)) = (params.z_near, params.z_far) {
        if !(n.is_finite() && f.is_finite() && f > n) {
            return Err(bad(format!("invalid depth range z_near {n}, z_far {f}")));
        }
    }
    Ok(())
}

fn check_view(index: usize, view: &SoftView) -> Result<(), RenderError> {
    let bad = |message: String| RenderError::InvalidView {
        view: index,
        message,
    };
    if view.width == 0 || view.height == 0 {
        return Err(bad(format!("size {}x{}", view.width, view.height)));
    }
    if view.width > 1 << 14 || view.height > 1 << 14 {
        return Err(bad(format!(
            "size {}x{}; at most 16384 px per side",
            view.width, view.height
        )));
    }
    let k = view.intrinsics;
    if ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) || k.fx == 0.0 || k.fy == 0.0 {
        return Err(bad(format!("invalid intrinsics {k:?}")));
    }
    if !view
        .rotation
        .iter()
        .chain(&view.translation)
        .all(|v| v.is_finite())
    {
        return Err(bad("non-finite pose".into()));
    }
    Ok(())
}

/// Checks parameters and views as the GPU rasterizer does (the CPU reference uses it too).
pub fn validate(params: &SoftParams, views: &[SoftView]) -> Result<(), RenderError> {
    check_params(params)?;
    for (i, v) in views.iter().enumerate() {
        check_view(i, v)?;
    }
    Ok(())
}

/// CPU mirror of `SoftParams` in soft_common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuSoftParams {
    n_views: u32,
    n_tris: u32,
    n_tiles: u32,
    n_entries: u32,
    inv_sigma: f32,
    inv_gamma: f32,
    bg_logit: f32,
    cutoff: f32,
    radius: f32,
    _pad: [f32; 3],
}

/// CPU mirror of `SoftView` in soft_common.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuSoftView {
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    width: u32,
    height: u32,
    pixel_offset: u32,
    tile_offset: u32,
    tiles_x: u32,
    tiles_y: u32,
    slot_offset: u32,
    _pad0: u32,
    r: [[f32; 4]; 3],
    z_near: f32,
    inv_range: f32,
    z_far: f32,
    _pad1: f32,
}

/// Draws soft silhouettes and NOCS images and their gradients. Scratch buffers are pooled.
pub struct SoftRasterizer {
    ctx: Arc<GpuContext>,
    pool: BufferPool,
    poison: bool,
    /// Counts forward passes; a [`SoftFrame`] is valid only until the next one.
    generation: u64,
}

/// Upstream gradients of a backward call.
struct Upstream<'a> {
    silhouette: &'a [Vec<f32>],
    nocs: &'a [Vec<[f32; 3]>],
}

/// The GPU state of one forward pass (triangle setup, tile lists, per-pixel aggregates), kept
/// so that the backward pass at the same poses needs none of it again
/// ([`SoftRasterizer::forward_for_backward`], [`SoftRasterizer::backward_from`]). Valid until
/// the rasterizer's next forward pass.
pub struct SoftFrame {
    generation: u64,
    mesh_id: u64,
    sizes: Vec<(u32, u32)>,
    chunks: Vec<FrameChunk>,
}

/// One submission's worth of views of a [`SoftFrame`].
struct FrameChunk {
    range: std::ops::Range<usize>,
    pixels: usize,
    entries: usize,
    params: UniformBuffer<GpuSoftParams>,
    views: GpuBuffer<GpuSoftView>,
    slots: GpuBuffer<[f32; 4]>,
    list: GpuBuffer<u32>,
    entry_tile: GpuBuffer<u32>,
    out: GpuBuffer<[f32; 4]>,
    aux: GpuBuffer<[f32; 4]>,
}

impl SoftRasterizer {
    pub fn new(ctx: Arc<GpuContext>) -> Self {
        Self {
            ctx,
            pool: BufferPool::new(),
            poison: false,
            generation: 0,
        }
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Fill the GPU outputs with NaN before each pass (tests use it to catch unwritten pixels).
    pub fn set_poison_outputs(&mut self, poison: bool) {
        self.poison = poison;
    }

    /// Uploads `mesh` with its vertices' NOCS in `frame`. Empty meshes, invalid ones and ones of
    /// more than [`SOFT_MAX_TRIANGLES`] triangles are errors.
    pub fn upload(&self, mesh: &Mesh, frame: NocsFrame) -> Result<SoftMesh, RenderError> {
        let bad = |message: String| RenderError::InvalidMesh { index: 0, message };
        mesh.validate().map_err(|e| bad(e.to_string()))?;
        if mesh.triangles.is_empty() || mesh.positions.is_empty() {
            return Err(bad("the soft rasterizer needs a non-empty mesh".into()));
        }
        if mesh.triangles.len() > SOFT_MAX_TRIANGLES {
            return Err(bad(format!(
                "{} triangles; the soft rasterizer allows at most {SOFT_MAX_TRIANGLES}",
                mesh.triangles.len()
            )));
        }
        if !frame.min.iter().chain(&frame.size).all(|v| v.is_finite()) || frame.size.contains(&0.0)
        {
            return Err(bad(format!("invalid NOCS frame {frame:?}")));
        }
        let ctx = &*self.ctx;
        let positions: Vec<[f32; 4]> = mesh
            .positions
            .iter()
            .map(|p| [p[0], p[1], p[2], 1.0])
            .collect();
        let nocs: Vec<[f32; 4]> = vertex_nocs(mesh, frame)
            .iter()
            .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32, 0.0])
            .collect();
        let tris: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        let err = |what: &str, e: dpod_gpu::GpuError| {
            bad(format!("the mesh's {what} do not fit on the device: {e}"))
        };
        static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        Ok(SoftMesh {
            id: NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            positions: GpuBuffer::from_vec(ctx, "soft positions", &positions)
                .map_err(|e| err("vertices", e))?,
            triangles: GpuBuffer::from_vec(ctx, "soft triangles", &tris)
                .map_err(|e| err("triangles", e))?,
            nocs: GpuBuffer::from_vec(ctx, "soft vertex nocs", &nocs)
                .map_err(|e| err("vertex NOCS", e))?,
            cpu_positions: mesh.positions.clone(),
            cpu_triangles: mesh.triangles.clone(),
            frame,
        })
    }

    /// Soft silhouettes and NOCS images of `mesh` in `views`.
    pub fn forward(
        &mut self,
        mesh: &SoftMesh,
        views: &[SoftView],
        params: &SoftParams,
    ) -> Result<Vec<SoftOutput>, RenderError> {
        Ok(self.forward_for_backward(mesh, views, params)?.0)
    }

    /// [`Self::forward`], and the pass's GPU state for [`Self::backward_from`].
    pub fn forward_for_backward(
        &mut self,
        mesh: &SoftMesh,
        views: &[SoftView],
        params: &SoftParams,
    ) -> Result<(Vec<SoftOutput>, SoftFrame), RenderError> {
        validate(params, views)?;
        self.generation += 1;
        let chunks = self.chunks(mesh, views)?;
        let mut outputs = Vec::with_capacity(views.len());
        let mut frame = SoftFrame {
            generation: self.generation,
            mesh_id: mesh.id,
            sizes: views.iter().map(|v| (v.width, v.height)).collect(),
            chunks: Vec::with_capacity(chunks.len()),
        };
        for (c, range) in chunks.into_iter().enumerate() {
            let (o, state) = self.forward_chunk(c, mesh, views, params, range)?;
            outputs.extend(o);
            frame.chunks.push(state);
        }
        Ok((outputs, frame))
    }

    /// dL/d(camera-space vertex position) per view: `result[view][vertex]`, for upstream
    /// gradients dL/dA (`grad_silhouette[view][pixel]`) and dL/dI (`grad_nocs[view][pixel]`),
    /// row-major pixels. The depth range is held constant.
    pub fn backward(
        &mut self,
        mesh: &SoftMesh,
        views: &[SoftView],
        params: &SoftParams,
        grad_silhouette: &[Vec<f32>],
        grad_nocs: &[Vec<[f32; 3]>],
    ) -> Result<Vec<Vec<[f64; 3]>>, RenderError> {
        check_gradients(
            views.iter().map(|v| (v.width, v.height)),
            grad_silhouette,
            grad_nocs,
        )?;
        let (_, frame) = self.forward_for_backward(mesh, views, params)?;
        self.backward_from(mesh, &frame, grad_silhouette, grad_nocs)
    }

    /// [`Self::backward`] at the poses of the forward pass that made `frame` (no setup, tile
    /// lists or forward pass again): bit for bit the same gradients.
    pub fn backward_from(
        &mut self,
        mesh: &SoftMesh,
        frame: &SoftFrame,
        grad_silhouette: &[Vec<f32>],
        grad_nocs: &[Vec<[f32; 3]>],
    ) -> Result<Vec<Vec<[f64; 3]>>, RenderError> {
        if frame.generation != self.generation || frame.mesh_id != mesh.id {
            return Err(RenderError::InvalidView {
                view: 0,
                message: "the soft frame is stale: a forward pass ran after it, or it is of \
                          another mesh"
                    .into(),
            });
        }
        check_gradients(frame.sizes.iter().copied(), grad_silhouette, grad_nocs)?;
        let up = Upstream {
            silhouette: grad_silhouette,
            nocs: grad_nocs,
        };
        let mut grads = Vec::with_capacity(frame.sizes.len());
        for (c, chunk) in frame.chunks.iter().enumerate() {
            grads.extend(self.backward_chunk(c, mesh, chunk, &up)?);
        }
        Ok(grads)
    }

    /// Consecutive views whose triangle slots and pixels fit one storage binding each.
    fn chunks(
        &self,
        mesh: &SoftMesh,
        views: &[SoftView],
    ) -> Result<Vec<std::ops::Range<usize>>, RenderError> {
        let limit = self.binding_limit();
        let n_tris = mesh.triangle_count();
        let slot_bytes = (n_tris * SLOT_VEC4S * 16) as u64;
        if slot_bytes > limit {
            return Err(RenderError::InvalidMesh {
                index: 0,
                message: format!(
                    "{n_tris} triangles need {slot_bytes} bytes of setup per view; the device's \
                     storage-buffer limit is {limit}"
                ),
            });
        }
        let mut chunks: Vec<std::ops::Range<usize>> = Vec::new();
        let (mut slots, mut pixels) = (0u64, 0u64);
        for (i, v) in views.iter().enumerate() {
            let px = v.width as u64 * v.height as u64 * 16;
            if px > limit {
                return Err(RenderError::InvalidView {
                    view: i,
                    message: format!(
                        "{}x{} px need {px} bytes per image; the device's storage-buffer limit \
                         is {limit}",
                        v.width, v.height
                    ),
                });
            }
            match chunks.last_mut() {
                Some(c) if slots + slot_bytes <= limit && pixels + px <= limit => {
                    c.end = i + 1;
                    slots += slot_bytes;
                    pixels += px;
                }
                _ => {
                    chunks.push(i..i + 1);
                    slots = slot_bytes;
                    pixels = px;
                }
            }
        }
        Ok(chunks)
    }

    fn binding_limit(&self) -> u64 {
        self.ctx
            .limits
            .max_storage_buffer_binding_size
            .min(self.ctx.limits.max_buffer_size)
    }

    /// Setup, tile lists and the forward pass of the views `range` (chunk `c`).
    fn forward_chunk(
        &mut self,
        c: usize,
        mesh: &SoftMesh,
        all_views: &[SoftView],
        params: &SoftParams,
        range: std::ops::Range<usize>,
    ) -> Result<(Vec<SoftOutput>, FrameChunk), RenderError> {
        let views = &all_views[range.clone()];
        let ctx = &*self.ctx;
        let pool = &self.pool;
        let label = |what: &str| format!("soft {what} {c}");
        let n_tris = mesh.triangle_count();
        let mut gviews = Vec::with_capacity(views.len());
        let (mut tiles, mut pixels) = (0usize, 0usize);
        for (i, v) in views.iter().enumerate() {
            let (near, far) = resolve_depth_range(params, v, &mesh.cpu_positions);
            let tiles_x = v.width.div_ceil(SOFT_TILE);
            let tiles_y = v.height.div_ceil(SOFT_TILE);
            let r = &v.rotation;
            let t = &v.translation;
            let k = v.intrinsics;
            gviews.push(GpuSoftView {
                fx: k.fx as f32,
                fy: k.fy as f32,
                cx: k.cx as f32,
                cy: k.cy as f32,
                width: v.width,
                height: v.height,
                pixel_offset: pixels as u32,
                tile_offset: tiles as u32,
                tiles_x,
                tiles_y,
                slot_offset: (i * n_tris) as u32,
                _pad0: 0,
                r: std::array::from_fn(|row| {
                    [
                        r[3 * row] as f32,
                        r[3 * row + 1] as f32,
                        r[3 * row + 2] as f32,
                        t[row] as f32,
                    ]
                }),
                z_near: near as f32,
                inv_range: (1.0 / (far - near)) as f32,
                z_far: far as f32,
                _pad1: 0.0,
            });
            tiles += (tiles_x * tiles_y) as usize;
            pixels += (v.width * v.height) as usize;
        }
        let n_slots = views.len() * n_tris;
        if n_slots > u32::MAX as usize / 4 || pixels > u32::MAX as usize / 4 {
            return Err(RenderError::InvalidView {
                view: range.start,
                message: format!("batch too large: {n_slots} triangle slots, {pixels} pixels"),
            });
        }
        let mut gp = GpuSoftParams {
            n_views: views.len() as u32,
            n_tris: n_tris as u32,
            n_tiles: tiles as u32,
            n_entries: 0,
            inv_sigma: 1.0 / params.sigma,
            inv_gamma: 1.0 / params.gamma,
            bg_logit: params.eps / params.gamma,
            cutoff: params.cutoff,
            radius: (params.cutoff * params.sigma).sqrt(),
            _pad: [0.0; 3],
        };
        let scan_params = UniformBuffer::new(
            ctx,
            "soft scan params",
            &GpuParams {
                n_views: 0,
                n_instances: 0,
                n_tris: 0,
                n_tiles: tiles as u32,
                cover_words: 0,
                cull_back: 0,
                _pad: [0; 2],
            },
        );
        let params_buf = UniformBuffer::new(ctx, "soft params", &gp);
        let views_buf = pool.get::<GpuSoftView>(ctx, &label("views"), &[views.len()])?;
        views_buf.write(ctx, &gviews)?;
        let slots = pool.get::<[f32; 4]>(ctx, &label("slots"), &[n_slots * SLOT_VEC4S])?;
        let counts = pool.get::<u32>(ctx, "soft tile counts", &[tiles])?;
        let starts = pool.get::<u32>(ctx, "soft tile starts", &[tiles + 1])?;
        let cursor = pool.get::<u32>(ctx, "soft tile cursor", &[tiles])?;

        let mut b = ctx.batch("soft setup");
        b.clear(&counts);
        b.dispatch(
            "render/soft_setup.wgsl",
            "setup",
            &[
                params_buf.binding(),
                views_buf.binding(),
                mesh.positions.binding(),
                mesh.triangles.binding(),
                slots.binding(),
                counts.binding(),
            ],
            ctx.grid_1d(n_slots as u64, 64),
        )?;
        b.dispatch(
            "render/raster_scan.wgsl",
            "scan",
            &[
                scan_params.binding(),
                counts.binding(),
                starts.binding(),
                cursor.binding(),
            ],
            [1, 1, 1],
        )?;
        b.submit();
        // The one CPU round trip: the size of the tile lists.
        let entries = starts.read(ctx)?[tiles] as usize;
        let limit = self.binding_limit();
        if (entries as u64) * 48 > limit {
            return Err(RenderError::InvalidView {
                view: range.start,
                message: format!(
                    "{entries} (tile, triangle) pairs need {} bytes of gradients; the device's \
                     storage-buffer limit is {limit} (use fewer views per call, a smaller \
                     cutoff or sigma)",
                    entries as u64 * 48
                ),
            });
        }
        gp.n_entries = entries as u32;
        params_buf.write(ctx, &gp);
        let list = pool.get::<u32>(ctx, &label("tile list"), &[entries.max(1)])?;
        let entry_tile = pool.get::<u32>(ctx, &label("entry tile"), &[entries.max(1)])?;
        let out = pool.get::<[f32; 4]>(ctx, &label("out"), &[pixels])?;
        let aux = pool.get::<[f32; 4]>(ctx, &label("aux"), &[pixels])?;
        if self.poison {
            out.fill(ctx, [f32::NAN; 4]);
            aux.fill(ctx, [f32::NAN; 4]);
        }
        let mut b = ctx.batch("soft raster");
        b.dispatch(
            "render/soft_fill.wgsl",
            "fill",
            &[
                params_buf.binding(),
                views_buf.binding(),
                slots.binding(),
                starts.binding(),
                list.binding(),
                entry_tile.binding(),
            ],
            ctx.grid_1d(tiles as u64, 64),
        )?;
        b.dispatch(
            "render/soft_forward.wgsl",
            "forward",
            &[
                params_buf.binding(),
                views_buf.binding(),
                slots.binding(),
                starts.binding(),
                list.binding(),
                mesh.triangles.binding(),
                mesh.nocs.binding(),
                out.binding(),
                aux.binding(),
            ],
            ctx.grid_1d(tiles as u64, 1),
        )?;
        b.submit();
        let images = out.read(ctx)?;
        let mut outputs = Vec::with_capacity(views.len());
        let mut at = 0;
        for v in views {
            let n = (v.width * v.height) as usize;
            let px = &images[at..at + n];
            outputs.push(SoftOutput {
                width: v.width,
                height: v.height,
                silhouette: px.iter().map(|p| p[3]).collect(),
                nocs: px.iter().map(|p| [p[0], p[1], p[2]]).collect(),
            });
            at += n;
        }
        let state = FrameChunk {
            range,
            pixels,
            entries,
            params: params_buf,
            views: views_buf,
            slots,
            list,
            entry_tile,
            out,
            aux,
        };
        Ok((outputs, state))
    }

    /// The backward pass of chunk `c` of a frame: per-vertex gradients of its views.
    fn backward_chunk(
        &mut self,
        c: usize,
        mesh: &SoftMesh,
        chunk: &FrameChunk,
        up: &Upstream<'_>,
    ) -> Result<Vec<Vec<[f64; 3]>>, RenderError> {
        let ctx = &*self.ctx;
        let n_tris = mesh.triangle_count();
        let entries = chunk.entries;
        let mut grads = vec![vec![[0.0f64; 3]; mesh.vertex_count()]; chunk.range.len()];
        if entries == 0 {
            return Ok(grads);
        }
        let grad_in =
            self.pool
                .get::<[f32; 4]>(ctx, &format!("soft grad in {c}"), &[chunk.pixels])?;
        let grad_out =
            self.pool
                .get::<[f32; 4]>(ctx, &format!("soft grad out {c}"), &[entries * 3])?;
        if self.poison {
            grad_out.fill(ctx, [f32::NAN; 4]);
        }
        let mut data = Vec::with_capacity(chunk.pixels);
        for vi in chunk.range.clone() {
            for (s, n) in up.silhouette[vi].iter().zip(&up.nocs[vi]) {
                data.push([n[0], n[1], n[2], *s]);
            }
        }
        grad_in.write(ctx, &data)?;
        let mut b = ctx.batch("soft backward");
        b.dispatch(
            "render/soft_backward.wgsl",
            "backward",
            &[
                chunk.params.binding(),
                chunk.views.binding(),
                chunk.slots.binding(),
                chunk.list.binding(),
                chunk.entry_tile.binding(),
                mesh.triangles.binding(),
                mesh.nocs.binding(),
                chunk.out.binding(),
                chunk.aux.binding(),
                grad_in.binding(),
                grad_out.binding(),
            ],
            ctx.grid_1d(entries as u64, 64),
        )?;
        b.submit();
        let list = chunk.list.read(ctx)?;
        let partial = grad_out.read(ctx)?;
        for (e, &slot) in list[..entries].iter().enumerate() {
            // Slots are numbered within the chunk (its views' `slot_offset` start at 0).
            let slot = slot as usize;
            let (v, tri) = (slot / n_tris, slot % n_tris);
            for (k, &vertex) in mesh.cpu_triangles[tri].iter().enumerate() {
                let g = partial[e * 3 + k];
                let acc = &mut grads[v][vertex as usize];
                for d in 0..3 {
                    acc[d] += g[d] as f64;
                }
            }
        }
        Ok(grads)
    }
}

/// Upstream gradients must match the views' sizes.
fn check_gradients(
    sizes: impl ExactSizeIterator<Item = (u32, u32)>,
    grad_silhouette: &[Vec<f32>],
    grad_nocs: &[Vec<[f32; 3]>],
) -> Result<(), RenderError> {
    let n_views = sizes.len();
    if grad_silhouette.len() != n_views || grad_nocs.len() != n_views {
        return Err(RenderError::InvalidView {
            view: 0,
            message: format!(
                "{n_views} views but gradients for {} silhouettes and {} NOCS images",
                grad_silhouette.len(),
                grad_nocs.len()
            ),
        });
    }
    for (i, (w, h)) in sizes.enumerate() {
        let n = w as usize * h as usize;
        if grad_silhouette[i].len() != n || grad_nocs[i].len() != n {
            return Err(RenderError::InvalidView {
                view: i,
                message: format!(
                    "{w}x{h} view but gradients of {} silhouette and {} NOCS pixels",
                    grad_silhouette[i].len(),
                    grad_nocs[i].len()
                ),
            });
        }
    }
    Ok(())
}
