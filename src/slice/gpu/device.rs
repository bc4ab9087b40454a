//! wgpu plumbing: the device and pipeline, the buffers reused from batch to
//! batch, one batch's submission and its readback.

use std::num::NonZeroU64;
use std::sync::{Arc, mpsc};

use wgpu::{BufferUsages, ErrorFilter};

use super::GpuError;
use super::plan::{Params, Prepared};

/// Bytes at the start of the readback buffer that hold the uncertain-pair count.
const COUNT_BYTES: u64 = 256;

/// The opened device with its compute pipeline.
pub(super) struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    /// Bytes between two dispatches' uniform blocks (the dynamic-offset alignment).
    params_stride: u64,
}

impl Gpu {
    /// Open the first high-performance adapter of the Vulkan backend (the only
    /// backend compiled in) and build the pipeline.
    pub fn open() -> Result<Self, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN,
            ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
        });
        let options = wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        };
        let adapter =
            pollster::block_on(instance.request_adapter(&options)).map_err(GpuError::NoAdapter)?;
        let info = adapter.get_info();
        let descriptor = wgpu::DeviceDescriptor {
            label: Some("qvis slicer"),
            required_limits: adapter.limits(),
            ..Default::default()
        };
        let (device, queue) =
            pollster::block_on(adapter.request_device(&descriptor)).map_err(|source| {
                GpuError::Device {
                    adapter: describe(&info),
                    source,
                }
            })?;
        device.on_uncaptured_error(Arc::new(|e| tracing::error!("wgpu: {e}")));
        let scope = Scope::push(&device);
        let layout = bind_group_layout(&device);
        let pipeline = pipeline(&device, &layout);
        scope.check(&info)?;
        let params_stride = u64::from(device.limits().min_uniform_buffer_offset_alignment)
            .max(size_of::<Params>() as u64);
        Ok(Self {
            device,
            queue,
            info,
            pipeline,
            layout,
            params_stride,
        })
    }

    /// Catch the device's errors until [`Scope::check`].
    pub fn scope(&self) -> Scope {
        Scope::push(&self.device)
    }
}

/// The adapter in words, for error messages.
pub(super) fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)
}

/// Error scopes for out-of-memory, validation and internal errors.
pub(super) struct Scope([wgpu::ErrorScopeGuard; 3]);

impl Scope {
    fn push(device: &wgpu::Device) -> Self {
        Self(
            [
                ErrorFilter::OutOfMemory,
                ErrorFilter::Validation,
                ErrorFilter::Internal,
            ]
            .map(|filter| device.push_error_scope(filter)),
        )
    }

    /// Pop the scopes (innermost first); the first error caught, if any.
    pub fn check(self, info: &wgpu::AdapterInfo) -> Result<(), GpuError> {
        let [oom, validation, internal] = self.0;
        let errors = [internal, validation, oom].map(|guard| pollster::block_on(guard.pop()));
        match errors.into_iter().flatten().next() {
            Some(e) => Err(GpuError::Gpu {
                adapter: describe(info),
                message: e.to_string(),
            }),
            None => Ok(()),
        }
    }
}

fn bind_group_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let storage = |binding, read_only| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    let params = wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: true,
            min_binding_size: NonZeroU64::new(size_of::<Params>() as u64),
        },
        count: None,
    };
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("qvis slicer"),
        entries: &[
            params,
            storage(1, true),
            storage(2, true),
            storage(3, false),
            storage(4, false),
            storage(5, false),
        ],
    })
}

fn pipeline(device: &wgpu::Device, layout: &wgpu::BindGroupLayout) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::include_wgsl!("voxelize.wgsl"));
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("qvis slicer"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("qvis slicer"),
        layout: Some(&pipeline_layout),
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    })
}

/// A buffer that is replaced by a larger one only when a batch needs more.
struct Reused {
    label: &'static str,
    usage: BufferUsages,
    buffer: Option<wgpu::Buffer>,
}

impl Reused {
    const fn new(label: &'static str, usage: BufferUsages) -> Self {
        Self {
            label,
            usage,
            buffer: None,
        }
    }

    /// The buffer, of at least `size` bytes (grown by a quarter to spare reallocations).
    fn at_least(&mut self, device: &wgpu::Device, size: u64) -> &wgpu::Buffer {
        if self.buffer.as_ref().is_some_and(|b| b.size() < size) {
            self.buffer = None;
        }
        self.buffer.get_or_insert_with(|| {
            let max = device.limits().max_buffer_size;
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(self.label),
                size: (size + size / 4).next_multiple_of(256).min(max).max(size),
                usage: self.usage,
                mapped_at_creation: false,
            })
        })
    }
}

/// The buffers of one batch in flight; two sets alternate so that reading
/// one batch back overlaps with the GPU's work on the next.
struct Set {
    grid: Reused,
    uncertain: Reused,
    count: Reused,
    readback: Reused,
}

impl Set {
    const fn new() -> Self {
        let storage = BufferUsages::STORAGE.union(BufferUsages::COPY_SRC);
        Self {
            grid: Reused::new("qvis grid", storage.union(BufferUsages::COPY_DST)),
            uncertain: Reused::new("qvis uncertain pairs", storage),
            count: Reused::new(
                "qvis uncertain count",
                storage.union(BufferUsages::COPY_DST),
            ),
            readback: Reused::new(
                "qvis readback",
                BufferUsages::MAP_READ.union(BufferUsages::COPY_DST),
            ),
        }
    }
}

/// Every buffer the slicer reuses across batches and calls.
pub(super) struct Buffers {
    records: Reused,
    starts: Reused,
    params: Reused,
    sets: [Set; 2],
    /// Uncertain pairs one batch can list.
    pub uncertain_capacity: u64,
}

/// A submitted batch whose readback is being mapped.
pub(super) struct InFlight {
    index: wgpu::SubmissionIndex,
    readback: wgpu::Buffer,
    mapped: mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>,
    uncertain_capacity: u64,
    grid_bytes: u64,
}

/// What a batch computed.
pub(super) struct Readback {
    /// Occupancy words of every frame of the batch, in the CPU's u64 layout.
    pub grid: Vec<u64>,
    /// Uncertain pairs listed: (record, column).
    pub uncertain: Vec<[u32; 2]>,
    /// Uncertain pairs found (more than listed when the list overflowed).
    pub uncertain_found: u64,
}

impl Buffers {
    pub const fn new(uncertain_capacity: u64) -> Self {
        let upload = BufferUsages::STORAGE.union(BufferUsages::COPY_DST);
        Self {
            records: Reused::new("qvis triangles", upload),
            starts: Reused::new("qvis starts", upload),
            params: Reused::new(
                "qvis params",
                BufferUsages::UNIFORM.union(BufferUsages::COPY_DST),
            ),
            sets: [Set::new(), Set::new()],
            uncertain_capacity,
        }
    }

    /// Upload the batch, encode its dispatches and readback copies, submit,
    /// and start mapping the readback.
    pub fn submit(&mut self, gpu: &Gpu, batch: &Prepared, set: usize) -> InFlight {
        let (device, queue) = (&gpu.device, &gpu.queue);
        let records = upload(&mut self.records, gpu, bytemuck::cast_slice(&batch.records));
        let starts = upload(&mut self.starts, gpu, bytemuck::cast_slice(&batch.starts));
        let params = upload(
            &mut self.params,
            gpu,
            &params_bytes(batch, gpu.params_stride),
        );
        let params = (params.0, size_of::<Params>() as u64);
        let grid_bytes = batch.plan.grid_words * 4;
        let uncertain_bytes = self.uncertain_capacity * 8;
        let buffers = &mut self.sets[set];
        let grid = buffers.grid.at_least(device, grid_bytes);
        let uncertain = buffers.uncertain.at_least(device, uncertain_bytes);
        let count = buffers.count.at_least(device, 4);
        let readback = buffers
            .readback
            .at_least(device, COUNT_BYTES + uncertain_bytes + grid_bytes);
        let bindings = [
            params,
            records,
            starts,
            (grid, grid_bytes),
            (uncertain, uncertain_bytes),
            (count, 4),
        ];
        let bind_group = bind_group(gpu, &bindings);
        let mut encoder = device.create_command_encoder(&Default::default());
        encoder.clear_buffer(grid, 0, Some(grid_bytes));
        encoder.clear_buffer(count, 0, None);
        encode_dispatches(&mut encoder, gpu, &bind_group, batch);
        encoder.copy_buffer_to_buffer(count, 0, readback, 0, 4);
        encoder.copy_buffer_to_buffer(uncertain, 0, readback, COUNT_BYTES, uncertain_bytes);
        encoder.copy_buffer_to_buffer(grid, 0, readback, COUNT_BYTES + uncertain_bytes, grid_bytes);
        let index = queue.submit([encoder.finish()]);
        let (sender, mapped) = mpsc::channel();
        let total = COUNT_BYTES + uncertain_bytes + grid_bytes;
        readback.map_async(wgpu::MapMode::Read, 0..total, move |result| {
            // The receiver only goes away when the batch was abandoned on an error.
            let _ = sender.send(result);
        });
        InFlight {
            index,
            readback: readback.clone(),
            mapped,
            uncertain_capacity: self.uncertain_capacity,
            grid_bytes,
        }
    }
}

impl InFlight {
    /// Wait for a batch and copy out what it computed.
    pub fn finish(self, gpu: &Gpu) -> Result<Readback, GpuError> {
        let error = |message: String| GpuError::Gpu {
            adapter: describe(&gpu.info),
            message,
        };
        let wait = wgpu::PollType::Wait {
            submission_index: Some(self.index),
            timeout: None,
        };
        gpu.device
            .poll(wait)
            .map_err(|e| error(format!("waiting for a batch: {e}")))?;
        let mapped = match self.mapped.try_recv() {
            Ok(result) => result,
            Err(_) => {
                gpu.device
                    .poll(wgpu::PollType::wait_indefinitely())
                    .map_err(|e| error(format!("waiting for a readback: {e}")))?;
                self.mapped
                    .try_recv()
                    .map_err(|_| error("the readback was never mapped".into()))?
            }
        };
        mapped.map_err(|e| error(format!("mapping the readback: {e}")))?;
        let readback = &self.readback;
        let uncertain_bytes = self.uncertain_capacity * 8;
        let total = COUNT_BYTES + uncertain_bytes + self.grid_bytes;
        let view = readback
            .get_mapped_range(0..total)
            .map_err(|e| error(format!("reading the readback: {e}")))?;
        let out = parse(&view, self.uncertain_capacity);
        drop(view);
        readback.unmap();
        Ok(out)
    }
}

/// Write `bytes` into the reused buffer, growing it first; the buffer and the
/// size to bind (at least 256 bytes, so an empty batch still binds).
fn upload<'a>(buffer: &'a mut Reused, gpu: &Gpu, bytes: &[u8]) -> (&'a wgpu::Buffer, u64) {
    let size = (bytes.len() as u64).max(256);
    let buffer = buffer.at_least(&gpu.device, size);
    if !bytes.is_empty() {
        gpu.queue.write_buffer(buffer, 0, bytes);
    }
    (buffer, size)
}

/// The dispatches' uniform blocks, one per `stride` bytes.
fn params_bytes(batch: &Prepared, stride: u64) -> Vec<u8> {
    let stride = stride as usize;
    let mut bytes = vec![0; stride * batch.dispatches.len()];
    for (chunk, dispatch) in bytes.chunks_exact_mut(stride).zip(&batch.dispatches) {
        chunk[..size_of::<Params>()].copy_from_slice(bytemuck::bytes_of(&dispatch.params));
    }
    bytes
}

fn bind_group(gpu: &Gpu, bindings: &[(&wgpu::Buffer, u64); 6]) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = (0u32..)
        .zip(bindings)
        .map(|(binding, &(buffer, size))| wgpu::BindGroupEntry {
            binding,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer,
                offset: 0,
                size: NonZeroU64::new(size),
            }),
        })
        .collect();
    gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("qvis slicer"),
        layout: &gpu.layout,
        entries: &entries,
    })
}

fn encode_dispatches(
    encoder: &mut wgpu::CommandEncoder,
    gpu: &Gpu,
    bind_group: &wgpu::BindGroup,
    batch: &Prepared,
) {
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&gpu.pipeline);
    for (k, dispatch) in batch.dispatches.iter().enumerate() {
        let offset = k as u64 * gpu.params_stride;
        pass.set_bind_group(0, bind_group, &[offset as u32]);
        pass.dispatch_workgroups(dispatch.groups[0], dispatch.groups[1], 1);
    }
}

/// Split the readback: count, uncertain pairs, then the grid as u64 words
/// (little endian: u64 word w = u32 word 2w | u32 word 2w+1 << 32).
fn parse(bytes: &[u8], uncertain_capacity: u64) -> Readback {
    let word = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let found = u64::from(word(&bytes[..4]));
    let listed = found.min(uncertain_capacity) as usize;
    let start = COUNT_BYTES as usize;
    let uncertain = bytes[start..start + listed * 8]
        .chunks_exact(8)
        .map(|pair| [word(&pair[..4]), word(&pair[4..])])
        .collect();
    let grid_start = start + uncertain_capacity as usize * 8;
    let grid = bytes[grid_start..]
        .chunks_exact(8)
        .map(|w| u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]]))
        .collect();
    Readback {
        grid,
        uncertain,
        uncertain_found: found,
    }
}
