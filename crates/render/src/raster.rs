//! The GPU NOCS rasterizer: setup → bin → scan → fill → raster (shaders/render/raster_*.wgsl).
use std::sync::Arc;

use dpod_gpu::{BufferPool, GpuBuffer, GpuContext, UniformBuffer};

use crate::gpu_types::{GpuInstance, GpuParams, GpuView, SLOT_VEC4S};
use crate::output::{stats_from, InstanceStats, RenderedView, NO_HIT};
use crate::scene::{RenderOptions, View};
use crate::{MeshStore, RenderError, MAX_INSTANCES_PER_VIEW, TILE};

/// `TILES_PER_GROUP` of `raster_tiles.wgsl`.
const TILES_PER_GROUP: u32 = 4;

/// Draws batches of views with the NOCS rasterizer. Scratch and output buffers are kept between
/// calls (see [`BufferPool`]).
pub struct Renderer {
    ctx: Arc<GpuContext>,
    pool: BufferPool,
}

/// Where each view's pixels lie in the output images of a batch.
#[derive(Clone, Copy, Debug)]
struct ViewLayout {
    width: u32,
    height: u32,
    /// First pixel in the attribute images, `None` for coverage-only views.
    pixel_offset: Option<usize>,
    cover_offset: usize,
    n_instances: usize,
}

/// The outputs of one batch, still on the GPU (training and the refiner read them there).
/// They live in the renderer's pooled buffers, so they borrow the renderer: the next render
/// reuses the memory.
pub struct RenderTargets<'a> {
    /// Camera z (mm), 0 on background.
    pub depth: GpuBuffer<f32>,
    /// Per pixel (instance within view + 1, triangle); (0, 0) on background.
    pub ids: GpuBuffer<[u32; 2]>,
    /// NOCS xyz and 1 on foreground, 0 on background.
    pub nocs: GpuBuffer<[f32; 4]>,
    /// Camera-facing unit normal (xyz, 0).
    pub normal: GpuBuffer<[f32; 4]>,
    /// Shaded colour, rgba8.
    pub rgb: GpuBuffer<u32>,
    /// Coverage bitmask, `cover_words` per pixel.
    pub coverage: GpuBuffer<u32>,
    pub cover_words: usize,
    layouts: Vec<ViewLayout>,
    _renderer: std::marker::PhantomData<&'a mut Renderer>,
}

fn rotation_rows(r: &[f64; 9], t: &[f64; 3]) -> [[f32; 4]; 3] {
    let mut rows = [[0.0f32; 4]; 3];
    for i in 0..3 {
        rows[i] = [
            r[3 * i] as f32,
            r[3 * i + 1] as f32,
            r[3 * i + 2] as f32,
            t[i] as f32,
        ];
    }
    rows
}

fn normalized(v: [f64; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > 0.0 {
        [(v[0] / n) as f32, (v[1] / n) as f32, (v[2] / n) as f32]
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Bytes of triangle slots per input triangle.
const SLOT_BYTES_PER_TRIANGLE: u64 = (2 * SLOT_VEC4S * 16) as u64;

/// A run of consecutive views rasterized with one set of scratch buffers.
struct Chunk {
    views: Vec<GpuView>,
    instances: Vec<GpuInstance>,
    tris: usize,
    tiles: usize,
}

impl Renderer {
    pub fn new(ctx: Arc<GpuContext>) -> Self {
        Self {
            ctx,
            pool: BufferPool::new(),
        }
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Renders `views` and leaves the images on the GPU. Views are rasterized in as few passes
    /// as the device's buffer limits allow (one for typical batches); a single view with more
    /// triangles than one pass can hold is an error.
    pub fn render_gpu(
        &mut self,
        store: &MeshStore,
        views: &[View],
        opts: &RenderOptions,
    ) -> Result<RenderTargets<'_>, RenderError> {
        let ctx = &*self.ctx;
        let max_tris_per_pass = ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size)
            / SLOT_BYTES_PER_TRIANGLE;
        let max_instances = views.iter().map(|v| v.instances.len()).max().unwrap_or(0);
        let cover_words = max_instances.div_ceil(32).max(1);
        let mut layouts = Vec::with_capacity(views.len());
        let mut chunks: Vec<Chunk> = Vec::new();
        let (mut pixels, mut cover_pixels) = (0usize, 0usize);
        for (vi, view) in views.iter().enumerate() {
            let bad = |message: String| RenderError::InvalidView { view: vi, message };
            if view.width == 0 || view.height == 0 {
                return Err(bad(format!("size {}x{}", view.width, view.height)));
            }
            if view.instances.len() > MAX_INSTANCES_PER_VIEW {
                return Err(bad(format!(
                    "{} instances; at most {MAX_INSTANCES_PER_VIEW} per view",
                    view.instances.len()
                )));
            }
            let k = view.intrinsics;
            if ![k.fx, k.fy, k.cx, k.cy, view.z_near]
                .iter()
                .all(|v| v.is_finite())
                || k.fx == 0.0
                || k.fy == 0.0
                || view.z_near <= 0.0
            {
                return Err(bad(format!(
                    "invalid intrinsics {k:?} or z_near {}",
                    view.z_near
                )));
            }
            let mut view_tris = 0usize;
            for (local, inst) in view.instances.iter().enumerate() {
                if inst.mesh >= store.len() {
                    return Err(bad(format!(
                        "instance {local} uses mesh {} of {}",
                        inst.mesh,
                        store.len()
                    )));
                }
                if !inst
                    .rotation
                    .iter()
                    .chain(&inst.translation)
                    .all(|v| v.is_finite())
                {
                    return Err(bad(format!("instance {local} has a non-finite pose")));
                }
                view_tris += store.infos[inst.mesh].tri_count as usize;
            }
            if view_tris as u64 > max_tris_per_pass {
                return Err(bad(format!(
                    "{view_tris} triangles; the device's storage-buffer limit allows at most \
                     {max_tris_per_pass} per view"
                )));
            }
            let fits = chunks
                .last()
                .is_some_and(|c| (c.tris + view_tris) as u64 <= max_tris_per_pass);
            if !fits {
                chunks.push(Chunk {
                    views: Vec::new(),
                    instances: Vec::new(),
                    tris: 0,
                    tiles: 0,
                });
            }
            let chunk = chunks.last_mut().expect("pushed above");
            let tiles_x = view.width.div_ceil(TILE);
            let tiles_y = view.height.div_ceil(TILE);
            let inst_begin = chunk.instances.len() as u32;
            for (local, inst) in view.instances.iter().enumerate() {
                let frame = inst.nocs.unwrap_or(store.frames[inst.mesh]);
                chunk.instances.push(GpuInstance {
                    r: rotation_rows(&inst.rotation, &inst.translation),
                    nocs_min: [
                        frame.min[0] as f32,
                        frame.min[1] as f32,
                        frame.min[2] as f32,
                        0.0,
                    ],
                    nocs_inv_size: [
                        (1.0 / frame.size[0]) as f32,
                        (1.0 / frame.size[1]) as f32,
                        (1.0 / frame.size[2]) as f32,
                        0.0,
                    ],
                    view: chunk.views.len() as u32,
                    local: local as u32,
                    mesh: inst.mesh as u32,
                    tri_prefix: chunk.tris as u32,
                });
                chunk.tris += store.infos[inst.mesh].tri_count as usize;
            }
            let n_px = (view.width * view.height) as usize;
            let pixel_offset = (!view.coverage_only).then_some(pixels);
            chunk.views.push(GpuView {
                fx: k.fx as f32,
                fy: k.fy as f32,
                cx: k.cx as f32,
                cy: k.cy as f32,
                width: view.width,
                height: view.height,
                pixel_offset: pixel_offset.map_or(NO_HIT, |p| p as u32),
                tile_offset: chunk.tiles as u32,
                tiles_x,
                tiles_y,
                inst_begin,
                inst_count: view.instances.len() as u32,
                light_dir: normalized(view.light.direction),
                ambient: view.light.ambient as f32,
                light_color: view.light.color.map(|c| c as f32),
                z_near: view.z_near as f32,
                cover_offset: cover_pixels as u32,
                specular: view.light.specular as f32,
                shininess: view.light.shininess as f32,
                _pad: 0,
            });
            chunk.tiles += (tiles_x * tiles_y) as usize;
            layouts.push(ViewLayout {
                width: view.width,
                height: view.height,
                pixel_offset,
                cover_offset: cover_pixels,
                n_instances: view.instances.len(),
            });
            if !view.coverage_only {
                pixels += n_px;
            }
            cover_pixels += n_px;
        }
        if pixels > u32::MAX as usize || cover_pixels > u32::MAX as usize {
            return Err(RenderError::InvalidView {
                view: views.len().saturating_sub(1),
                message: format!("batch too large: {cover_pixels} pixels"),
            });
        }
        let pool = &self.pool;
        let targets = RenderTargets {
            depth: pool.get(ctx, "depth", &[pixels])?,
            ids: pool.get(ctx, "ids", &[pixels])?,
            nocs: pool.get(ctx, "nocs", &[pixels])?,
            normal: pool.get(ctx, "normal", &[pixels])?,
            rgb: pool.get(ctx, "rgb", &[pixels])?,
            coverage: pool.get(ctx, "coverage", &[cover_pixels * cover_words])?,
            cover_words,
            layouts,
            _renderer: std::marker::PhantomData,
        };
        if opts.poison_outputs {
            targets.depth.fill(ctx, f32::NAN);
            targets.ids.fill(ctx, [0xdead_beef; 2]);
            targets.nocs.fill(ctx, [f32::NAN; 4]);
            targets.normal.fill(ctx, [f32::NAN; 4]);
            targets.rgb.fill(ctx, 0xdead_beef);
            targets.coverage.fill(ctx, 0xdead_beef);
        }
        for (i, chunk) in chunks.iter().enumerate() {
            rasterize_chunk(ctx, pool, store, chunk, cover_words, opts, &targets, i == 0)?;
        }
        Ok(targets)
    }

    /// Renders `views` and reads the images back.
    pub fn render(
        &mut self,
        store: &MeshStore,
        views: &[View],
        opts: &RenderOptions,
    ) -> Result<Vec<RenderedView>, RenderError> {
        let ctx = self.ctx.clone();
        self.render_gpu(store, views, opts)?.read(&ctx)
    }
}

/// Setup, binning and rasterization of one chunk of views into the batch's outputs (cleared
/// first by the first chunk).
#[allow(clippy::too_many_arguments)]
fn rasterize_chunk(
    ctx: &GpuContext,
    pool: &BufferPool,
    store: &MeshStore,
    chunk: &Chunk,
    cover_words: usize,
    opts: &RenderOptions,
    targets: &RenderTargets<'_>,
    first: bool,
) -> Result<(), RenderError> {
    let (tris, tiles) = (chunk.tris, chunk.tiles);
    let params = GpuParams {
        n_views: chunk.views.len() as u32,
        n_instances: chunk.instances.len() as u32,
        n_tris: tris as u32,
        n_tiles: tiles as u32,
        cover_words: cover_words as u32,
        cull_back: opts.cull_back_faces as u32,
        _pad: [0; 2],
    };
    let params_buf = UniformBuffer::new(ctx, "raster params", &params);
    let views_buf = pool.get(ctx, "raster views", &[chunk.views.len()])?;
    views_buf.write(ctx, &chunk.views)?;
    let insts_buf = pool.get(ctx, "raster instances", &[chunk.instances.len()])?;
    insts_buf.write(ctx, &chunk.instances)?;
    let slots = pool.get::<[f32; 4]>(ctx, "raster slots", &[tris * 2 * SLOT_VEC4S])?;
    let counts = pool.get::<u32>(ctx, "tile counts", &[tiles])?;
    let starts = pool.get::<u32>(ctx, "tile starts", &[tiles + 1])?;
    let cursor = pool.get::<u32>(ctx, "tile cursor", &[tiles])?;

    let mut batch = ctx.batch("raster setup");
    batch.clear(&counts);
    if tris > 0 {
        batch.dispatch(
            "render/raster_setup.wgsl",
            "setup",
            &[
                params_buf.binding(),
                views_buf.binding(),
                insts_buf.binding(),
                store.meshes.binding(),
                store.vertex_data.binding(),
                store.triangles.binding(),
                slots.binding(),
                counts.binding(),
            ],
            ctx.grid_1d(tris as u64, 64),
        )?;
    }
    batch.dispatch(
        "render/raster_scan.wgsl",
        "scan",
        &[
            params_buf.binding(),
            counts.binding(),
            starts.binding(),
            cursor.binding(),
        ],
        [1, 1, 1],
    )?;
    batch.submit();
    // The one CPU round trip of a pass: the size of the tile lists.
    let entries = starts.read(ctx)?[tiles] as usize;
    let list = pool.get::<u32>(ctx, "tile lists", &[entries.max(1)])?;
    let mut batch = ctx.batch("raster");
    if first {
        // Background everywhere; the raster pass writes covered pixels only.
        batch.clear(&targets.depth);
        batch.clear(&targets.ids);
        batch.clear(&targets.nocs);
        batch.clear(&targets.normal);
        batch.clear(&targets.rgb);
        batch.clear(&targets.coverage);
    }
    if tris > 0 {
        batch.dispatch(
            "render/raster_bin.wgsl",
            "bin_fill",
            &[
                params_buf.binding(),
                views_buf.binding(),
                insts_buf.binding(),
                slots.binding(),
                cursor.binding(),
                list.binding(),
            ],
            ctx.grid_1d(tris as u64 * 2, 64),
        )?;
    }
    batch.dispatch(
        "render/raster_tiles.wgsl",
        "raster",
        &[
            params_buf.binding(),
            views_buf.binding(),
            insts_buf.binding(),
            store.meshes.binding(),
            store.vertex_data.binding(),
            store.triangles.binding(),
            store.texels.binding(),
            slots.binding(),
            starts.binding(),
            list.binding(),
            targets.depth.binding(),
            targets.ids.binding(),
            targets.nocs.binding(),
            targets.normal.binding(),
            targets.rgb.binding(),
            targets.coverage.binding(),
        ],
        ctx.grid_1d(tiles as u64, TILES_PER_GROUP),
    )?;
    batch.submit();
    Ok(())
}

impl RenderTargets<'_> {
    /// Reads every view's images back to the CPU.
    pub fn read(&self, ctx: &GpuContext) -> Result<Vec<RenderedView>, RenderError> {
        let depth = self.depth.read(ctx)?;
        let ids = self.ids.read(ctx)?;
        let nocs = self.nocs.read(ctx)?;
        let normal = self.normal.read(ctx)?;
        let rgb = self.rgb.read(ctx)?;
        let coverage = self.coverage.read(ctx)?;
        let w = self.cover_words;
        Ok(self
            .layouts
            .iter()
            .map(|l| {
                let n = (l.width * l.height) as usize;
                let mut view = RenderedView {
                    width: l.width,
                    height: l.height,
                    cover_words: w,
                    coverage: coverage[l.cover_offset * w..(l.cover_offset + n) * w].to_vec(),
                    n_instances: l.n_instances,
                    ..Default::default()
                };
                if let Some(o) = l.pixel_offset {
                    let r = o..o + n;
                    view.depth = depth[r.clone()].to_vec();
                    view.instance = ids[r.clone()]
                        .iter()
                        .map(|i| i[0].checked_sub(1).unwrap_or(NO_HIT))
                        .collect();
                    view.triangle = ids[r.clone()]
                        .iter()
                        .map(|i| if i[0] == 0 { NO_HIT } else { i[1] })
                        .collect();
                    view.nocs = nocs[r.clone()].iter().map(|c| [c[0], c[1], c[2]]).collect();
                    view.normal = normal[r.clone()]
                        .iter()
                        .map(|c| [c[0], c[1], c[2]])
                        .collect();
                    view.rgb = rgb[r]
                        .iter()
                        .map(|&c| {
                            let b = c.to_le_bytes();
                            [b[0], b[1], b[2]]
                        })
                        .collect();
                }
                view
            })
            .collect())
    }
}

/// Renders one image and computes BOP's `scene_gt_info` quantities for each instance, as
/// bop_toolkit's `calc_gt_info.py` does: the full silhouette (`px_count_all`, `bbox_obj`) from
/// each object alone on a canvas three times the image size, so truncated parts count; the
/// visible part from the z-buffered image (no sensor depth: visibility is by occlusion between
/// the rendered instances only).
pub fn gt_info(
    renderer: &mut Renderer,
    store: &MeshStore,
    view: &View,
    opts: &RenderOptions,
) -> Result<(RenderedView, Vec<InstanceStats>), RenderError> {
    let mut large = view.clone();
    large.width = view.width * 3;
    large.height = view.height * 3;
    large.intrinsics.cx += view.width as f64;
    large.intrinsics.cy += view.height as f64;
    large.coverage_only = true;
    let mut out = renderer.render(store, &[view.clone(), large], opts)?;
    let large = out.pop().expect("two views rendered");
    let image = out.pop().expect("two views rendered");
    let stats = (0..view.instances.len())
        .map(|k| {
            stats_from(
                large.coverage_box(k, view.width as i64, view.height as i64),
                image.visible_box(k),
            )
        })
        .collect();
    Ok((image, stats))
}
