//! Typed GPU buffers with a shape.
use std::marker::PhantomData;

use bytemuck::Pod;

use crate::{GpuContext, GpuError};

/// A storage buffer of `len` elements of `T` with a logical shape (row-major, the last
/// dimension fastest). Usable as a storage binding, a copy source and a copy destination.
pub struct GpuBuffer<T: Pod> {
    buffer: wgpu::Buffer,
    len: usize,
    shape: Vec<usize>,
    label: String,
    _element: PhantomData<T>,
}

fn padded_bytes(bytes: u64) -> u64 {
    // Copies need multiples of 4 bytes; bindings of size 0 are invalid.
    bytes.div_ceil(16).max(1) * 16
}

impl<T: Pod> GpuBuffer<T> {
    fn allocate(ctx: &GpuContext, label: &str, shape: &[usize]) -> Result<Self, GpuError> {
        let len: usize = shape.iter().product();
        let bytes = (len as u64)
            .checked_mul(std::mem::size_of::<T>() as u64)
            .ok_or_else(|| GpuError::Shape {
                label: label.to_string(),
                message: format!("shape {shape:?} overflows"),
            })?;
        let size = padded_bytes(bytes);
        ctx.check_storage_size(label, size)?;
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Self {
            buffer,
            len,
            shape: shape.to_vec(),
            label: label.to_string(),
            _element: PhantomData,
        })
    }

    /// A zero-filled buffer of the given shape.
    pub fn zeros(ctx: &GpuContext, label: &str, shape: &[usize]) -> Result<Self, GpuError> {
        // wgpu zero-initialises new buffers.
        Self::allocate(ctx, label, shape)
    }

    /// A buffer holding `data`, whose length must equal the product of `shape`.
    pub fn from_slice(
        ctx: &GpuContext,
        label: &str,
        data: &[T],
        shape: &[usize],
    ) -> Result<Self, GpuError> {
        let buf = Self::allocate(ctx, label, shape)?;
        buf.write(ctx, data)?;
        Ok(buf)
    }

    /// A one-dimensional buffer holding `data`.
    pub fn from_vec(ctx: &GpuContext, label: &str, data: &[T]) -> Result<Self, GpuError> {
        Self::from_slice(ctx, label, data, &[data.len()])
    }

    /// A buffer with every element set to `value` (used to poison outputs in tests).
    pub fn filled(
        ctx: &GpuContext,
        label: &str,
        shape: &[usize],
        value: T,
    ) -> Result<Self, GpuError> {
        let buf = Self::allocate(ctx, label, shape)?;
        buf.fill(ctx, value);
        Ok(buf)
    }

    /// Overwrites the whole buffer with `data` (queued; ordered before later submissions).
    pub fn write(&self, ctx: &GpuContext, data: &[T]) -> Result<(), GpuError> {
        if data.len() != self.len {
            return Err(GpuError::Shape {
                label: self.label.clone(),
                message: format!(
                    "{} elements given for shape {:?} ({} elements)",
                    data.len(),
                    self.shape,
                    self.len
                ),
            });
        }
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len().is_multiple_of(4) {
            ctx.queue.write_buffer(&self.buffer, 0, bytes);
        } else {
            let mut padded = bytes.to_vec();
            padded.resize(bytes.len().next_multiple_of(4), 0);
            ctx.queue.write_buffer(&self.buffer, 0, &padded);
        }
        Ok(())
    }

    /// Sets every element to `value`.
    pub fn fill(&self, ctx: &GpuContext, value: T) {
        let data = vec![value; self.len];
        // Same length by construction.
        let _ = self.write(ctx, &data);
    }

    /// Copies the buffer back to the CPU, waiting for all work submitted before.
    pub fn read(&self, ctx: &GpuContext) -> Result<Vec<T>, GpuError> {
        let bytes = self.size_bytes();
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let data = ctx
            .batch("dpod readback")
            .submit_and_read(&[(&self.buffer, bytes)])
            .map_err(|e| match e {
                GpuError::Device(m) => GpuError::Device(format!("{:?}: {m}", self.label)),
                e => e,
            })?;
        Ok(bytemuck::pod_collect_to_vec(&data[0]))
    }

    /// The buffer's elements (padded to 16 bytes) as a binding resource.
    /// A second handle to the same GPU memory (e.g. an optimiser updating a layer's weights in
    /// place): writes through either are seen by both.
    pub fn alias(&self) -> Self {
        Self {
            buffer: self.buffer.clone(),
            len: self.len,
            shape: self.shape.clone(),
            label: self.label.clone(),
            _element: PhantomData,
        }
    }

    pub fn binding(&self) -> wgpu::BindingResource<'_> {
        wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: &self.buffer,
            offset: 0,
            size: std::num::NonZeroU64::new(padded_bytes(self.size_bytes())),
        })
    }

    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    pub fn label(&self) -> &str {
        &self.label
    }

    /// Size of the data in bytes (without padding).
    pub fn size_bytes(&self) -> u64 {
        (self.len * std::mem::size_of::<T>()) as u64
    }
}

/// Scratch buffers kept between calls, one per label, grown when a call needs more: reusing them
/// saves allocating, zero-filling and first-touching large buffers on every call. A buffer
/// handed out stays valid until the next [`BufferPool::get`] with the same label.
#[derive(Default)]
pub struct BufferPool {
    buffers: std::sync::Mutex<std::collections::HashMap<String, wgpu::Buffer>>,
}

impl BufferPool {
    pub fn new() -> Self {
        Self::default()
    }

    /// A buffer of `shape` for `label`, reusing the pooled one when it is large enough. Its
    /// contents are whatever the last user left (zero when newly allocated).
    pub fn get<T: Pod>(
        &self,
        ctx: &GpuContext,
        label: &str,
        shape: &[usize],
    ) -> Result<GpuBuffer<T>, GpuError> {
        let len: usize = shape.iter().product();
        let bytes = padded_bytes((len * std::mem::size_of::<T>()) as u64);
        let mut map = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(buffer) = map.get(label) {
            if buffer.size() >= bytes {
                return Ok(GpuBuffer {
                    buffer: buffer.clone(),
                    len,
                    shape: shape.to_vec(),
                    label: label.to_string(),
                    _element: PhantomData,
                });
            }
        }
        // Grow by a quarter beyond the request so slowly growing batches do not reallocate
        // every call, without exceeding the device limits.
        let limit = ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size);
        let grown = (bytes + bytes / 4)
            .next_multiple_of(16)
            .min(limit.max(bytes));
        let elements = (grown as usize / std::mem::size_of::<T>()).max(len);
        let fresh = GpuBuffer::<T>::allocate(ctx, label, &[elements])?;
        map.insert(label.to_string(), fresh.buffer.clone());
        Ok(GpuBuffer {
            buffer: fresh.buffer,
            len,
            shape: shape.to_vec(),
            label: label.to_string(),
            _element: PhantomData,
        })
    }
}

/// A small uniform buffer holding one `T` (its size padded to 16 bytes).
pub struct UniformBuffer<T: Pod> {
    buffer: wgpu::Buffer,
    _value: PhantomData<T>,
}

impl<T: Pod> UniformBuffer<T> {
    pub fn new(ctx: &GpuContext, label: &str, value: &T) -> Self {
        let bytes = bytemuck::bytes_of(value);
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: padded_bytes(bytes.len() as u64),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let u = Self {
            buffer,
            _value: PhantomData,
        };
        u.write(ctx, value);
        u
    }

    pub fn write(&self, ctx: &GpuContext, value: &T) {
        let mut bytes = bytemuck::bytes_of(value).to_vec();
        bytes.resize(bytes.len().next_multiple_of(4), 0);
        ctx.queue.write_buffer(&self.buffer, 0, &bytes);
    }

    pub fn binding(&self) -> wgpu::BindingResource<'_> {
        self.buffer.as_entire_binding()
    }
}
