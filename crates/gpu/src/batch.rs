//! The one place that records and submits GPU work.
use crate::{GpuBuffer, GpuContext, GpuError};

/// Dispatches and copies recorded into one command encoder and submitted together, so a whole
/// forward pass or render needs one submission and no CPU round-trips.
///
/// With `DPOD_GPU_PROFILE=1` every dispatch is submitted and waited for on its own, and its
/// wall time printed to stderr (slow; for finding the expensive kernel).
pub struct Batch<'a> {
    ctx: &'a GpuContext,
    encoder: wgpu::CommandEncoder,
    dispatches: usize,
    profile: bool,
}

fn profiling() -> bool {
    static PROFILE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PROFILE.get_or_init(|| std::env::var("DPOD_GPU_PROFILE").is_ok_and(|v| v == "1"))
}

impl<'a> Batch<'a> {
    pub(crate) fn new(ctx: &'a GpuContext, label: &str) -> Self {
        let encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
        Self {
            ctx,
            encoder,
            dispatches: 0,
            profile: profiling(),
        }
    }

    /// Records one dispatch of `entry` in the embedded shader `shader`; `bindings[i]` is bound
    /// at group 0, binding `i`.
    pub fn dispatch(
        &mut self,
        shader: &str,
        entry: &str,
        bindings: &[wgpu::BindingResource<'_>],
        workgroups: [u32; 3],
    ) -> Result<(), GpuError> {
        let pipeline = self.ctx.pipeline(shader, entry)?;
        let max = self.ctx.limits.max_compute_workgroups_per_dimension;
        if workgroups.iter().any(|&w| w > max) {
            return Err(GpuError::Device(format!(
                "{shader}:{entry}: workgroup count {workgroups:?} exceeds the device limit {max}"
            )));
        }
        if workgroups.contains(&0) {
            return Ok(());
        }
        let layout = pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry<'_>> = bindings
            .iter()
            .enumerate()
            .map(|(i, resource)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: resource.clone(),
            })
            .collect();
        let scope = self
            .ctx
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        let bind_group = self
            .ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(entry),
                layout: &layout,
                entries: &entries,
            });
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Pipeline {
                shader: shader.to_string(),
                entry: entry.to_string(),
                message: format!("binding resources: {err}"),
            });
        }
        let started = if self.profile {
            self.flush()?;
            Some(std::time::Instant::now())
        } else {
            None
        };
        {
            let mut pass = self
                .encoder
                .begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(entry),
                    timestamp_writes: None,
                });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(workgroups[0], workgroups[1], workgroups[2]);
        }
        self.dispatches += 1;
        if let Some(t) = started {
            self.flush()?;
            eprintln!(
                "[gpu profile] {shader}:{entry} {workgroups:?}: {:.3} ms",
                t.elapsed().as_secs_f64() * 1e3
            );
        }
        Ok(())
    }

    /// Submits what is recorded so far and waits for it (profiling only).
    fn flush(&mut self) -> Result<(), GpuError> {
        let encoder = std::mem::replace(
            &mut self.encoder,
            self.ctx
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None }),
        );
        self.ctx.queue.submit([encoder.finish()]);
        self.ctx.wait_idle()
    }

    /// Records a copy of all of `src` into `dst` (same length).
    pub fn copy<T: bytemuck::Pod>(
        &mut self,
        src: &GpuBuffer<T>,
        dst: &GpuBuffer<T>,
    ) -> Result<(), GpuError> {
        if src.len() != dst.len() {
            return Err(GpuError::Shape {
                label: dst.label().to_string(),
                message: format!("copy of {} elements into {}", src.len(), dst.len()),
            });
        }
        let bytes = src.size_bytes().next_multiple_of(4);
        if bytes > 0 {
            self.encoder
                .copy_buffer_to_buffer(src.buffer(), 0, dst.buffer(), 0, bytes);
        }
        Ok(())
    }

    /// Records a copy of the first `width * height` vec4s of `src` into the rgba32float texture
    /// `dst`, row-major (texel (x, y) = vec4 `y * width + x`). A transfer copy where the rows meet
    /// the copy alignment (256 bytes), else a compute copy (`dst` then needs
    /// `STORAGE_BINDING`).
    pub fn copy_to_texture(
        &mut self,
        src: &GpuBuffer<f32>,
        dst: &wgpu::Texture,
        width: u32,
        height: u32,
    ) -> Result<(), GpuError> {
        let texels = width as u64 * height as u64;
        if (src.len() as u64) < 4 * texels
            || dst.width() < width
            || dst.height() < height
            || dst.format() != wgpu::TextureFormat::Rgba32Float
        {
            return Err(GpuError::Shape {
                label: src.label().to_string(),
                message: format!(
                    "copy of {width}x{height} vec4 from {} floats into a {}x{} {:?} texture",
                    src.len(),
                    dst.width(),
                    dst.height(),
                    dst.format()
                ),
            });
        }
        if texels == 0 {
            return Ok(());
        }
        let row_bytes = width * 16;
        if row_bytes.is_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) {
            self.encoder.copy_buffer_to_texture(
                wgpu::TexelCopyBufferInfo {
                    buffer: src.buffer(),
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(row_bytes),
                        rows_per_image: None,
                    },
                },
                wgpu::TexelCopyTextureInfo {
                    texture: dst,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
            );
            return Ok(());
        }
        let params = crate::UniformBuffer::new(self.ctx, "texture copy", &[width, height, 0, 0]);
        let view = dst.create_view(&wgpu::TextureViewDescriptor::default());
        let grid = self.ctx.grid_1d(texels, 64);
        self.dispatch(
            "gpu/buffer_to_texture.wgsl",
            "main",
            &[
                src.binding(),
                wgpu::BindingResource::TextureView(&view),
                params.binding(),
            ],
            grid,
        )
    }

    /// Records zeroing the elements of `buf`.
    pub fn clear<T: bytemuck::Pod>(&mut self, buf: &GpuBuffer<T>) {
        let bytes = buf.size_bytes().next_multiple_of(4);
        if bytes > 0 {
            self.encoder.clear_buffer(buf.buffer(), 0, Some(bytes));
        }
    }

    /// Number of dispatches recorded so far.
    pub fn dispatch_count(&self) -> usize {
        self.dispatches
    }

    /// Submits everything recorded; does not wait.
    pub fn submit(self) -> wgpu::SubmissionIndex {
        self.ctx.queue.submit([self.encoder.finish()])
    }

    /// Submits everything recorded together with copies of `buffers` (buffer, bytes) into one
    /// staging buffer, waits, and returns each buffer's first `bytes` bytes: one round trip for
    /// all of a pass's outputs instead of one per output ([`GpuBuffer::read`]).
    pub fn submit_and_read(
        mut self,
        buffers: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>, GpuError> {
        let mut offsets = Vec::with_capacity(buffers.len());
        let mut total = 0u64;
        for &(_, bytes) in buffers {
            offsets.push(total);
            total += bytes.next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
        }
        if total == 0 {
            self.submit();
            return Ok(vec![Vec::new(); buffers.len()]);
        }
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dpod readback"),
            size: total,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        for (&(buf, bytes), &off) in buffers.iter().zip(&offsets) {
            let size = bytes.next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
            if size > 0 {
                self.encoder
                    .copy_buffer_to_buffer(buf, 0, &staging, off, size);
            }
        }
        let ctx = self.ctx;
        self.submit();
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        ctx.wait_idle()?;
        rx.recv()
            .map_err(|e| GpuError::Device(e.to_string()))?
            .map_err(|e| GpuError::Device(format!("mapping the readback: {e}")))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| GpuError::Device(format!("mapping the readback: {e}")))?;
        let out = buffers
            .iter()
            .zip(&offsets)
            .map(|(&(_, bytes), &off)| data[off as usize..(off + bytes) as usize].to_vec())
            .collect();
        drop(data);
        staging.unmap();
        Ok(out)
    }
}
