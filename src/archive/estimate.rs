//! What a build will cost, known before it starts.
//!
//! A server must refuse a build that would exhaust its memory or hold its
//! worker for hours *before* the first allocation, so the estimate reads only
//! the scene and the parameters, and samples: for a spread of directions, the
//! frame is sized and each triangle (or an even subsample of them) is
//! projected into it, counting the pixel columns and slice words its box
//! covers; the rest is extrapolated. The CPU
//! slicer's cost is linear in those counts, in the triangles transformed per
//! frame and in the grid's words (zeroed, then scanned by the encoder); the
//! constants below were fitted to CPU builds of the sample and real scenes on
//! the 2-core reference machine. It is a guard against builds that would run
//! for hours, not a schedule. Peak memory is bounded above:
//! a batch of occupancy grids in flight (the writer slices two directions per
//! thread at a time), each as large as any frame's can be, with their
//! encodings and per-frame triangle copies, plus the scene itself.

use glam::DVec3;

use super::BuildParams;
use crate::direction::DirectionSet;
use crate::frame::{Frame, FrameParams, FrameSizing, MAX_RESOLUTION, MAX_SLICES};
use crate::query::STRETCH_SLABS;
use crate::scene::Scene;

/// Directions whose slicing work is counted; the rest are extrapolated.
const SAMPLED_DIRECTIONS: usize = 12;
/// Triangles counted per sampled direction; beyond it an even subsample.
const SAMPLED_TRIANGLES: usize = 50_000;

/// Fitted CPU costs in seconds: per triangle per frame (projection and
/// binning), per covered column (clipping), per slice word set, per grid
/// word (zeroing and encoding). On the sample scenes, Sponza and the fern at
/// the defaults the estimate is 1.5–3× the measured CPU time (an overestimate,
/// as a guard should be): pine tree 5 s against 1.6 s, 5trees 6 against 2.6,
/// the fern 4 against 1.6, Sponza 33 against 19, the breakfast room 28
/// against 18 (`qvis build` prints the estimate, `/usr/bin/time` the rest).
const SECONDS_PER_TRIANGLE_FRAME: f64 = 40e-9;
const SECONDS_PER_COLUMN: f64 = 20e-9;
const SECONDS_PER_SET_WORD: f64 = 5e-9;
const SECONDS_PER_GRID_WORD: f64 = 80e-9;

/// With proof layers, the build's CPU time over the columns' alone: the
/// conservative pass (for a sampled rule) and the opaque stretches
/// ([`STRETCH_SLABS`]), proven sheet by sheet, whose clipping per
/// (triangle, slab, pixel) dominates. Measured on the defaults with the
/// layers {1, 4, 16}, CPU seconds with proofs over the estimate without:
/// breakfast room 1,479 / 28 (beside a test run), Sponza 1,165 / 33
/// (`docs/notes/modes.md`); 60 keeps the guard an overestimate on both.
const PROOFS_COST_FACTOR: f64 = 60.0;

/// Bytes per triangle: the scene's f32 copy, the loader's f64 world copy
/// (freed before slicing, but its peak counts), and per frame in flight the
/// slicer's f64 voxel copy and its row bins; with proofs, the scene's
/// topology (edge copies, their runs, components) and each frame's sheets.
const SCENE_BYTES_PER_TRIANGLE: f64 = 36.0 + 72.0;
const FRAME_BYTES_PER_TRIANGLE: f64 = 72.0 + 8.0;
const TOPOLOGY_BYTES_PER_TRIANGLE: f64 = 24.0 + 24.0 + 4.0;
const SHEETS_BYTES_PER_TRIANGLE: f64 = 8.0 + 1.0;

/// A build's estimated cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BuildEstimate {
    /// Peak resident bytes.
    pub peak_memory_bytes: u64,
    /// CPU seconds summed over threads (wall time is about this over the cores).
    pub cpu_seconds: f64,
    /// Directions (frames) in the archive.
    pub directions: usize,
    /// Voxels of all frames together.
    pub voxels: f64,
    /// The largest frame's occupancy grid, in bytes.
    pub largest_grid_bytes: u64,
}

impl std::fmt::Display for BuildEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} directions, {:.3e} voxels, peak memory ≈ {}, CPU time ≈ {:.0} s",
            self.directions,
            self.voxels,
            human_bytes(self.peak_memory_bytes as f64),
            self.cpu_seconds
        )
    }
}

/// Estimate the cost of building `scene`'s archive with `params` on `threads`
/// threads, without allocating anything the size of the build. `None` when
/// the parameters are invalid (the build itself says why).
pub fn estimate(scene: &Scene, params: &BuildParams, threads: usize) -> Option<BuildEstimate> {
    let directions = DirectionSet::new(params.direction_resolution).ok()?;
    let sizing = params
        .sizing
        .unwrap_or_else(|| FrameSizing::default_for(scene));
    let count = directions.len();
    let step = count.div_ceil(SAMPLED_DIRECTIONS).max(1);
    let triangle_stride = scene.triangles.len().div_ceil(SAMPLED_TRIANGLES).max(1);
    let (mut sampled, mut work_seconds, mut voxels, mut grid_words) = (0usize, 0.0, 0.0, 0.0);
    for k in (0..count).step_by(step) {
        let frame = Frame::sized(scene, directions.direction(k), sizing);
        let (columns, words) = covered(scene, &frame, triangle_stride);
        work_seconds +=
            (columns * SECONDS_PER_COLUMN + words * SECONDS_PER_SET_WORD) * triangle_stride as f64;
        voxels += frame.columns() as f64 * f64::from(frame.slices);
        grid_words += frame.columns() as f64 * f64::from(frame.slices.div_ceil(64));
        sampled += 1;
    }
    let scale = count as f64 / sampled.max(1) as f64;
    let triangles = scene.triangles.len() as f64;
    let columns_seconds = scale * (work_seconds + grid_words * SECONDS_PER_GRID_WORD)
        + triangles * count as f64 * SECONDS_PER_TRIANGLE_FRAME;
    let cpu_seconds = match params.proofs {
        true => columns_seconds * PROOFS_COST_FACTOR,
        false => columns_seconds,
    };
    let in_flight = (2 * threads.max(1)).min(count) as f64;
    let grid_bytes = largest_grid_words(scene, sizing) * 8.0;
    // A grid, and an encoding no larger than it, per direction in flight;
    // with proofs, a conservative grid and a stretch grid per layer beside
    // them.
    let (grids, scene_bytes, frame_bytes) = match params.proofs {
        true => (
            3.0 + STRETCH_SLABS.len() as f64,
            SCENE_BYTES_PER_TRIANGLE + TOPOLOGY_BYTES_PER_TRIANGLE,
            FRAME_BYTES_PER_TRIANGLE + SHEETS_BYTES_PER_TRIANGLE,
        ),
        false => (2.0, SCENE_BYTES_PER_TRIANGLE, FRAME_BYTES_PER_TRIANGLE),
    };
    let peak = triangles * scene_bytes + in_flight * (grids * grid_bytes + triangles * frame_bytes);
    Some(BuildEstimate {
        peak_memory_bytes: saturate(peak),
        cpu_seconds,
        directions: count,
        voxels: voxels * scale,
        largest_grid_bytes: saturate(grid_bytes),
    })
}

/// An upper bound on any frame's grid words: no projection of the scene is
/// longer than its bounds' diagonal, so no frame needs more pixels per side
/// or slices than that diagonal in voxels (within the sizing's caps).
fn largest_grid_words(scene: &Scene, sizing: FrameSizing) -> f64 {
    let params = match sizing {
        FrameSizing::Fixed(params) => params,
        FrameSizing::VoxelSize(size) => {
            let cells = (scene.local_bounds.diagonal() / size)
                .ceil()
                .clamp(1.0, 1e9) as u32;
            FrameParams {
                resolution: cells.min(MAX_RESOLUTION),
                slices: (cells.min(MAX_SLICES) + 1).next_power_of_two() - 1,
            }
        }
    };
    f64::from(params.resolution).powi(2) * f64::from(params.slices.div_ceil(64))
}

/// Columns and slice words covered by the boxes of every `stride`-th
/// triangle in `frame`.
fn covered(scene: &Scene, frame: &Frame, stride: usize) -> (f64, f64) {
    let limits = DVec3::new(
        f64::from(frame.nu),
        f64::from(frame.nv),
        f64::from(frame.slices),
    );
    let (mut columns, mut words) = (0.0, 0.0);
    for tri in scene.triangles.iter().step_by(stride) {
        let v = tri.map(|p| frame.to_voxel(p.as_dvec3()));
        let lo = v[0].min(v[1]).min(v[2]).floor().max(DVec3::ZERO);
        let hi = v[0].max(v[1]).max(v[2]).ceil().min(limits);
        let extent = (hi - lo).max(DVec3::ONE);
        let cells = extent.x * extent.y;
        columns += cells;
        // Each column gets the triangle's depth run there: its depth range
        // spread over the longer image side, in 64-slice words.
        words += cells * (1.0 + extent.z / extent.x.max(extent.y) / 64.0);
    }
    (columns, words)
}

fn saturate(bytes: f64) -> u64 {
    if bytes >= u64::MAX as f64 {
        u64::MAX
    } else {
        bytes.max(0.0) as u64
    }
}

/// Bytes as KiB, MiB, GiB, ... with three decimals.
fn human_bytes(bytes: f64) -> String {
    const UNITS: [&str; 7] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut value = bytes;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.3} {}", UNITS[unit])
}
