//! Conservative slicing on the GPU (wgpu, Vulkan backend), bit for bit equal
//! to [`cpu::slice`].
//!
//! # Method
//!
//! For each frame the CPU maps the triangles to voxel coordinates in f64
//! ([`Frame::to_voxel`], the same expression the CPU slicer uses) and gives
//! each one a *column box*: the columns its x and y ranges, grown by twice its
//! margin d (below), touch. It uploads the vertices in f32 relative to an
//! integer *anchor* (the box's first column and row, the floor of its lowest
//! z), so the GPU works with numbers no larger than the triangle's extent.
//! A compute shader (`voxelize.wgsl`) runs one invocation per (triangle,
//! column) pair of the boxes: it clips the triangle to the column prism with
//! Sutherland–Hodgman exactly as the CPU does (x ≥ i, x ≤ i+1, y ≥ j,
//! y ≤ j+1, the clipped coordinate set exactly to the plane value) and turns
//! the depth range into slices `ceil(zmin) − 1 ..= floor(zmax)`, clamped, which
//! it sets with `atomicOr` in a u32 storage buffer (two u32 per u64 word of
//! [`Occupancy`], little endian).
//!
//! # Agreement with the f64 CPU slicer
//!
//! WGSL has no f64. The f32 result can differ from the CPU's where the
//! triangle passes within rounding error of a column side or of a slice
//! boundary: the vertices are rounded to f32 (error ≤ u·M, u = 2⁻²⁴ the unit
//! roundoff and M the largest anchored coordinate or plane offset, at most the
//! triangle's extent + 4), and every clip step rounds its subtraction,
//! division (2.5 ULP in WGSL) and interpolation. Run backwards, the f32 clip
//! is the exact clip of a triangle moved by at most E ≈ 41·u·M against planes
//! moved by at most E. So each pair is clipped twice, to the prism grown by
//! d = 2⁻¹⁷·M = 128·u·M (> 2E) and to the prism shrunk by d, and the depth
//! ranges are grown and shrunk by d: the grown one contains the slices the
//! CPU marks for the pair and the shrunk one is contained in them. (The CPU
//! grows every voxel box by its rounding allowance ε, [`cpu::tolerance`]; for
//! a triangle that reaches the grid ε ≤ 2⁻⁴⁴·(n + 2 + extent), n the grid's
//! largest side, which stays below d − 2E ≥ 2⁻¹⁹·(extent + 4) for any grid
//! under 2²⁶ voxels a side, so the containments hold with it.) When the
//! two agree they *are* the CPU's slices and the GPU sets them; when they do
//! not (the triangle is within about d of a boundary, or clipping overflowed
//! its 8 points) the pair is listed as *uncertain*, and the CPU replays it in
//! f64 with the CPU slicer's own operations (`cpu::column_slices`). The occupancy is the
//! union over pairs, so the result equals `cpu::slice` bit for bit; the tests
//! hold it to that on the sample scenes and on random soups with edge-on,
//! tiny, huge and near-degenerate triangles (they still pass with d = u·M
//! and fail with d = 0, so the margin has ample headroom). The uncertain
//! pairs are a small fraction (see [`GpuStats`]; about 0.1 % of the pairs for
//! 5trees over 192 directions) since d is 5·10⁻⁵ voxel for a triangle 3
//! voxels across and 3·10⁻³ for one across a 256-pixel frame.
//!
//! # Throughput
//!
//! Frames are processed in batches: one submission computes every frame of a
//! batch (as many as fit [`GpuConfig::batch_grid_bytes`] and
//! [`GpuConfig::batch_triangles`]; a frame with more triangles is spread over
//! batches and OR-ed), with one dispatch per frame or per
//! [`GpuConfig::dispatch_items`] pairs. Buffers are kept and reused across
//! batches and calls. Two sets of per-batch buffers alternate: batch k+1 is
//! prepared and submitted before batch k is read back and its uncertain pairs
//! replayed, so the CPU's part overlaps the GPU's.

mod device;
mod plan;

use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use rayon::prelude::*;

use self::device::{Buffers, Gpu, InFlight, Readback};
use self::plan::{Caps, Prepared};
use super::{Occupancy, cpu, set_range};
use crate::frame::Frame;
use crate::scene::{Scene, Triangle};

/// The environment variable that makes a missing adapter an error where a
/// check would otherwise be skipped (see [`gpu_required`]).
pub const REQUIRE_GPU_VAR: &str = "QVIS_REQUIRE_GPU";

/// Errors of the GPU slicer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter; the caller may fall back to the CPU.
    #[error("no GPU adapter on the Vulkan backend (install mesa-vulkan-drivers): {0}")]
    NoAdapter(#[source] wgpu::RequestAdapterError),
    #[error(
        "no GPU adapter on the Vulkan backend (install mesa-vulkan-drivers), and one is \
         required ({REQUIRE_GPU_VAR}=1 or CI=true): {0}"
    )]
    /// No adapter, and the environment requires one.
    Required(#[source] wgpu::RequestAdapterError),
    /// The adapter would not open a device.
    #[error("{adapter}: cannot open the device: {source}")]
    Device {
        /// The adapter's name.
        adapter: String,
        /// wgpu's error.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// A GPU operation failed.
    #[error("{adapter}: {message}")]
    Gpu {
        /// The adapter's name.
        adapter: String,
        /// What failed.
        message: String,
    },
    #[error(
        "a frame of {columns} columns × {slices} slices needs {bytes} bytes of occupancy; \
         a batch holds at most {limit}"
    )]
    /// A frame too large for one batch's occupancy buffer.
    FrameTooLarge {
        /// Its columns (n_u · n_v).
        columns: usize,
        /// Its slices.
        slices: u32,
        /// Occupancy bytes it needs.
        bytes: u64,
        /// Bytes a batch may hold.
        limit: u64,
    },
}

/// Sizes of the slicer's batches; each is clamped to what the device binds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GpuConfig {
    /// Triangles uploaded per batch (64 bytes each).
    pub batch_triangles: usize,
    /// Occupancy bytes computed per batch: frames per submission = this / one frame's grid.
    pub batch_grid_bytes: u64,
    /// (triangle, column) pairs per dispatch.
    pub dispatch_items: u64,
    /// Uncertain pairs a batch can list at first; the list grows when a batch overflows it.
    pub uncertain_pairs: u64,
}

impl Default for GpuConfig {
    fn default() -> Self {
        Self {
            batch_triangles: 1 << 20,
            batch_grid_bytes: 64 << 20,
            dispatch_items: 1 << 30,
            uncertain_pairs: 1 << 16,
        }
    }
}

/// What one [`GpuSlicer::slice_frames_with_stats`] call did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuStats {
    /// Submissions (batches), retries included.
    pub submissions: usize,
    /// Compute dispatches.
    pub dispatches: usize,
    /// (triangle, column) pairs the GPU tested.
    pub pairs: u64,
    /// Pairs the GPU could not decide in f32 and the CPU replayed in f64.
    pub uncertain: u64,
    /// Batches run again because their uncertain list overflowed.
    pub retries: usize,
}

/// The GPU slicer: an open device, its pipeline and its reusable buffers.
pub struct GpuSlicer {
    gpu: Gpu,
    caps: Caps,
    /// Largest uncertain list the device binds.
    max_uncertain: u64,
    buffers: Mutex<Buffers>,
}

impl GpuSlicer {
    /// Open the Vulkan adapter with the default batch sizes.
    pub fn new() -> Result<Self, GpuError> {
        Self::with_config(GpuConfig::default())
    }

    /// Open the Vulkan adapter with the given batch sizes.
    pub fn with_config(config: GpuConfig) -> Result<Self, GpuError> {
        let gpu = Gpu::open()?;
        let limits = gpu.device.limits();
        // The readback of a batch holds its grid and its uncertain list.
        let binding = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size / 2);
        let caps = Caps {
            records: config.batch_triangles.clamp(1, (binding / 64) as usize),
            grid_words: config.batch_grid_bytes.min(binding) / 4,
            items: config.dispatch_items.clamp(1, 1 << 31),
            groups_per_dimension: limits.max_compute_workgroups_per_dimension,
        };
        let max_uncertain = binding / 8;
        let buffers = Buffers::new(config.uncertain_pairs.clamp(1, max_uncertain));
        Ok(Self {
            gpu,
            caps,
            max_uncertain,
            buffers: Mutex::new(buffers),
        })
    }

    /// Open the Vulkan adapter for a check that needs one (the GPU tests):
    /// `Ok(None)` when there is none and none is required ([`gpu_required`]),
    /// after saying on stderr that the check is skipped; a missing adapter
    /// when one is required is [`GpuError::Required`], so CI cannot pass by
    /// skipping.
    pub fn open_or_skip(config: GpuConfig) -> Result<Option<Self>, GpuError> {
        match Self::with_config(config) {
            Ok(slicer) => Ok(Some(slicer)),
            Err(GpuError::NoAdapter(e)) if gpu_required() => Err(GpuError::Required(e)),
            Err(GpuError::NoAdapter(e)) => {
                eprintln!(
                    "skipping: {e} (install mesa-vulkan-drivers; {REQUIRE_GPU_VAR}=1 fails instead)"
                );
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// The adapter: its name, backend and device type.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.gpu.info
    }

    /// The occupancy grid of one frame.
    pub fn slice(&self, scene: &Scene, frame: &Frame) -> Result<Occupancy, GpuError> {
        let mut grids = self.slice_frames(scene, std::slice::from_ref(frame))?;
        Ok(grids.remove(0))
    }

    /// The occupancy grids of many frames of the scene, equal to [`cpu::slice`] of each.
    pub fn slice_frames(
        &self,
        scene: &Scene,
        frames: &[Frame],
    ) -> Result<Vec<Occupancy>, GpuError> {
        Ok(self.slice_frames_with_stats(scene, frames)?.0)
    }

    /// [`GpuSlicer::slice_frames`], with what it took.
    pub fn slice_frames_with_stats(
        &self,
        scene: &Scene,
        frames: &[Frame],
    ) -> Result<(Vec<Occupancy>, GpuStats), GpuError> {
        let mut buffers = self.buffers.lock().unwrap_or_else(PoisonError::into_inner);
        let scope = self.gpu.scope();
        let result = self.run(scene, frames, &mut buffers);
        // An error the device reported explains any later symptom (a failed map).
        let result = scope.check(&self.gpu.info).and(result);
        if result.is_err() {
            // A batch abandoned midway may leave a readback mapped: start afresh.
            *buffers = Buffers::new(buffers.uncertain_capacity);
        }
        result
    }

    /// Submit every batch, reading batch k back after submitting batch k+1.
    fn run(
        &self,
        scene: &Scene,
        frames: &[Frame],
        buffers: &mut Buffers,
    ) -> Result<(Vec<Occupancy>, GpuStats), GpuError> {
        let mut grids: Vec<Occupancy> = frames
            .iter()
            .map(|f| Occupancy::new(f.nu, f.nv, f.slices))
            .collect();
        let mut stats = GpuStats::default();
        let mut pending: Option<(Prepared, usize, InFlight)> = None;
        for (k, plan) in plan::batches(frames, scene.triangles.len(), &self.caps)?
            .into_iter()
            .enumerate()
        {
            let batch = Prepared::new(scene, frames, plan, &self.caps);
            let flight = buffers.submit(&self.gpu, &batch, k % 2);
            stats.submissions += 1;
            stats.dispatches += batch.dispatches.len();
            stats.pairs += batch.pairs;
            if let Some(done) = pending.replace((batch, k % 2, flight)) {
                self.complete(done, scene, frames, buffers, &mut grids, &mut stats)?;
            }
        }
        if let Some(done) = pending {
            self.complete(done, scene, frames, buffers, &mut grids, &mut stats)?;
        }
        Ok((grids, stats))
    }

    /// Read a batch back (running it again with a longer uncertain list when
    /// it overflowed), merge its grids and replay its uncertain pairs.
    fn complete(
        &self,
        (batch, set, mut flight): (Prepared, usize, InFlight),
        scene: &Scene,
        frames: &[Frame],
        buffers: &mut Buffers,
        grids: &mut [Occupancy],
        stats: &mut GpuStats,
    ) -> Result<(), GpuError> {
        loop {
            let readback = flight.finish(&self.gpu)?;
            let found = readback.uncertain_found;
            if readback.uncertain.len() as u64 == found {
                stats.uncertain += found;
                merge(&batch, &readback, scene, frames, grids);
                return Ok(());
            }
            if found > self.max_uncertain {
                slice_on_cpu(&batch, scene, frames, grids);
                return Ok(());
            }
            stats.retries += 1;
            stats.submissions += 1;
            buffers.uncertain_capacity = found.next_power_of_two().min(self.max_uncertain);
            flight = buffers.submit(&self.gpu, &batch, set);
        }
    }
}

/// Must a check that needs a GPU have one? [`REQUIRE_GPU_VAR`] decides when
/// set (`1` or `true`: yes), else `CI=true` (as CI services set it) does.
pub fn gpu_required() -> bool {
    let yes = |value: String| matches!(value.trim().to_ascii_lowercase().as_str(), "1" | "true");
    match std::env::var(REQUIRE_GPU_VAR) {
        Ok(value) => yes(value),
        Err(_) => std::env::var("CI").is_ok_and(yes),
    }
}

/// OR a batch's grids into the frames' and replay its uncertain pairs.
fn merge(
    batch: &Prepared,
    readback: &Readback,
    scene: &Scene,
    frames: &[Frame],
    grids: &mut [Occupancy],
) {
    let mut uncertain = vec![Vec::new(); batch.plan.pieces.len()];
    for &[record, column] in &readback.uncertain {
        let (piece, triangle) = batch.triangle_of(record as usize);
        uncertain[piece].push((triangle, column));
    }
    let first = batch.plan.pieces[0].frame;
    let batch_grids = &mut grids[first..first + batch.plan.pieces.len()];
    batch_grids
        .par_iter_mut()
        .zip(&batch.plan.pieces)
        .zip(uncertain)
        .for_each(|((grid, piece), pairs)| {
            let base = (piece.grid_base / 2) as usize;
            let words = &readback.grid[base..base + grid.words.len()];
            grid.words.iter_mut().zip(words).for_each(|(a, b)| *a |= b);
            let frame = &frames[piece.frame];
            for (triangle, column) in pairs {
                replay_pair(grid, frame, &scene.triangles[triangle], column);
            }
        });
}

/// Set the slices the CPU slicer marks for one (triangle, column) pair.
fn replay_pair(grid: &mut Occupancy, frame: &Frame, tri: &Triangle, column: u32) {
    let (i, j) = (column % frame.nu, column / frame.nu);
    let tri = plan::voxel_triangle(frame, tri);
    if let Some((s1, s2)) = cpu::column_slices(&tri, i, j, frame) {
        let start = grid.column_start(i, j);
        let words = grid.words_per_column;
        set_range(&mut grid.words[start..start + words], s1, s2);
    }
}

/// The fallback for a batch whose uncertain pairs exceed what the device
/// binds: its frames are sliced on the CPU.
fn slice_on_cpu(batch: &Prepared, scene: &Scene, frames: &[Frame], grids: &mut [Occupancy]) {
    for piece in &batch.plan.pieces {
        grids[piece.frame] = cpu::slice(scene, &frames[piece.frame]);
    }
}

/// CPU and GPU slicing of the same frames, timed.
#[derive(Clone, Copy, Debug)]
pub struct Comparison {
    /// Frames sliced.
    pub frames: usize,
    /// Wall time on the CPU.
    pub cpu: Duration,
    /// Wall time on the GPU.
    pub gpu: Duration,
    /// Every frame's GPU occupancy equals the CPU's.
    pub identical: bool,
    /// What the GPU did.
    pub stats: GpuStats,
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.stats;
        write!(
            f,
            "{} frames: CPU {:.3} s, GPU {:.3} s ({:.2}×), identical: {}; \
             {} submissions, {} dispatches, {} pairs, {} uncertain ({:.4}%)",
            self.frames,
            self.cpu.as_secs_f64(),
            self.gpu.as_secs_f64(),
            self.cpu.as_secs_f64() / self.gpu.as_secs_f64(),
            self.identical,
            s.submissions,
            s.dispatches,
            s.pairs,
            s.uncertain,
            100.0 * s.uncertain as f64 / s.pairs.max(1) as f64,
        )
    }
}

/// Slice `frames` with [`cpu::slice`] (one frame after another, each in
/// parallel) and with the GPU slicer (one call), and compare.
pub fn compare_with_cpu(
    slicer: &GpuSlicer,
    scene: &Scene,
    frames: &[Frame],
) -> Result<Comparison, GpuError> {
    let start = Instant::now();
    let cpu_grids: Vec<Occupancy> = frames.iter().map(|f| cpu::slice(scene, f)).collect();
    let cpu = start.elapsed();
    let start = Instant::now();
    let (gpu_grids, stats) = slicer.slice_frames_with_stats(scene, frames)?;
    let gpu = start.elapsed();
    Ok(Comparison {
        frames: frames.len(),
        cpu,
        gpu,
        identical: cpu_grids == gpu_grids,
        stats,
    })
}
