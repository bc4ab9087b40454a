//! The CPU side of a submission: which frames and triangles go into each
//! batch, the triangles' anchored f32 records, and the split into dispatches.

use std::ops::Range;

use bytemuck::{Pod, Zeroable};
use glam::DVec3;
use rayon::prelude::*;

use super::GpuError;
use crate::frame::Frame;
use crate::scene::{Scene, Triangle};

/// Margin per unit of a triangle's coordinate magnitude: 2^-17 = 128 u, with
/// u = 2^-24 the unit roundoff of f32 (see the module doc of `gpu`).
const MARGIN_PER_UNIT: f64 = 1.0 / 131_072.0;

/// Threads per workgroup of the shader.
pub(super) const WORKGROUP: u32 = 64;

/// How much one batch and one dispatch may hold.
#[derive(Clone, Copy, Debug)]
pub(super) struct Caps {
    /// Triangle records per batch.
    pub records: usize,
    /// u32 words of occupancy per batch.
    pub grid_words: u64,
    /// (triangle, column) pairs per dispatch.
    pub items: u64,
    /// Workgroups per dispatch dimension.
    pub groups_per_dimension: u32,
}

/// One frame's share of a batch: a range of the scene's triangles.
#[derive(Clone, Debug)]
pub(super) struct Piece {
    pub frame: usize,
    pub tris: Range<usize>,
    /// First record of the piece in the batch's record list.
    pub record_start: usize,
    /// First u32 word of the frame's grid in the batch's grid buffer.
    pub grid_base: u64,
}

/// The frames and triangles of one submission, in frame order, at most one
/// piece per frame.
#[derive(Clone, Debug, Default)]
pub(super) struct BatchPlan {
    pub pieces: Vec<Piece>,
    pub records: usize,
    pub grid_words: u64,
}

/// u32 words of a frame's grid on the GPU.
pub(super) fn grid_words(frame: &Frame) -> u64 {
    frame.columns() as u64 * 2 * u64::from(frame.slices.div_ceil(64))
}

/// Split the work into batches that fit `caps`; a frame with more triangles
/// than a batch holds is spread over several (its pieces are OR-ed together).
pub(super) fn batches(
    frames: &[Frame],
    triangles: usize,
    caps: &Caps,
) -> Result<Vec<BatchPlan>, GpuError> {
    let mut out = Vec::new();
    let mut current = BatchPlan::default();
    for (f, frame) in frames.iter().enumerate() {
        let words = grid_words(frame);
        if words > caps.grid_words {
            return Err(GpuError::FrameTooLarge {
                columns: frame.columns(),
                slices: frame.slices,
                bytes: words * 4,
                limit: caps.grid_words * 4,
            });
        }
        let mut start = 0;
        loop {
            if current.grid_words + words > caps.grid_words || current.records == caps.records {
                out.push(std::mem::take(&mut current));
            }
            let take = (triangles - start).min(caps.records - current.records);
            current.pieces.push(Piece {
                frame: f,
                tris: start..start + take,
                record_start: current.records,
                grid_base: current.grid_words,
            });
            current.grid_words += words;
            current.records += take;
            start += take;
            if start == triangles {
                break;
            }
        }
    }
    if !current.pieces.is_empty() {
        out.push(current);
    }
    Ok(out)
}

/// A triangle as the shader reads it (`Triangle` in `voxelize.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct Record {
    /// Vertices relative to `cell`; `points[0][3]` is the margin d.
    points: [[f32; 4]; 3],
    /// Anchor (first column, first row, base slice) and columns per row.
    cell: [i32; 4],
}

/// One dispatch's uniform block (`Params` in `voxelize.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct Params {
    pub tri_base: u32,
    pub tri_count: u32,
    pub items: u32,
    pub grid_base: u32,
    pub nu: u32,
    pub slices: u32,
    pub column_words: u32,
    pub groups_x: u32,
}

/// One dispatch: its uniforms and its workgroup grid.
#[derive(Clone, Copy, Debug)]
pub(super) struct Dispatch {
    pub params: Params,
    pub groups: [u32; 2],
}

/// A batch ready to upload.
pub(super) struct Prepared {
    pub plan: BatchPlan,
    pub records: Vec<Record>,
    /// For each record, its first pair counted from the start of its dispatch.
    pub starts: Vec<u32>,
    pub dispatches: Vec<Dispatch>,
    /// (triangle, column) pairs tested.
    pub pairs: u64,
}

impl Prepared {
    /// Transform the batch's triangles (in parallel) and cut its dispatches.
    pub fn new(scene: &Scene, frames: &[Frame], plan: BatchPlan, caps: &Caps) -> Self {
        let mut records = vec![Record::zeroed(); plan.records];
        let mut items = vec![0u32; plan.records];
        for piece in &plan.pieces {
            let frame = &frames[piece.frame];
            let range = piece.record_start..piece.record_start + piece.tris.len();
            records[range.clone()]
                .par_iter_mut()
                .zip(&mut items[range])
                .zip(&scene.triangles[piece.tris.clone()])
                .for_each(|((record, pairs), tri)| {
                    (*record, *pairs) = make_record(&voxel_triangle(frame, tri), frame);
                });
        }
        let mut prepared = Self {
            plan,
            records,
            starts: Vec::with_capacity(items.len()),
            dispatches: Vec::new(),
            pairs: items.iter().map(|&n| u64::from(n)).sum(),
        };
        for k in 0..prepared.plan.pieces.len() {
            prepared.cut_dispatches(k, frames, &items, caps);
        }
        prepared
    }

    /// Dispatches of piece `k`, each of at most `caps.items` pairs.
    fn cut_dispatches(&mut self, k: usize, frames: &[Frame], items: &[u32], caps: &Caps) {
        let piece = &self.plan.pieces[k];
        let frame = &frames[piece.frame];
        let records = piece.record_start..piece.record_start + piece.tris.len();
        let params = Params {
            tri_base: piece.record_start as u32,
            tri_count: 0,
            items: 0,
            grid_base: piece.grid_base as u32,
            nu: frame.nu,
            slices: frame.slices,
            column_words: 2 * frame.slices.div_ceil(64),
            groups_x: 0,
        };
        let mut current = params;
        for r in records {
            if current.tri_count > 0 && u64::from(current.items + items[r]) > caps.items {
                self.push_dispatch(current, caps);
                current = Params {
                    tri_base: r as u32,
                    ..params
                };
            }
            self.starts.push(current.items);
            current.items += items[r];
            current.tri_count += 1;
        }
        self.push_dispatch(current, caps);
    }

    fn push_dispatch(&mut self, mut params: Params, caps: &Caps) {
        if params.items == 0 {
            return;
        }
        let groups = params.items.div_ceil(WORKGROUP);
        let x = groups.min(caps.groups_per_dimension);
        params.groups_x = x;
        self.dispatches.push(Dispatch {
            params,
            groups: [x, groups.div_ceil(x)],
        });
    }

    /// The piece and the scene triangle of a batch record.
    pub fn triangle_of(&self, record: usize) -> (usize, usize) {
        let pieces = &self.plan.pieces;
        let k = pieces.partition_point(|p| p.record_start <= record) - 1;
        (k, pieces[k].tris.start + record - pieces[k].record_start)
    }
}

/// A scene triangle in the frame's voxel coordinates, exactly as `cpu::slice` computes it.
pub(super) fn voxel_triangle(frame: &Frame, tri: &Triangle) -> [DVec3; 3] {
    tri.map(|p| frame.to_voxel(p.as_dvec3()))
}

/// The record of a voxel-coordinate triangle and its number of pairs.
///
/// Its column box is every column the closed x and y ranges grown by 2d
/// touch, clamped to the grid; the anchor is the box's first column and row
/// and the floor of the lowest z, so the shader sees coordinates and plane
/// offsets of magnitude at most the triangle's extent + 4, which is what its
/// margin d is proportional to.
fn make_record(tri: &[DVec3; 3], frame: &Frame) -> (Record, u32) {
    let lo = tri[0].min(tri[1]).min(tri[2]);
    let hi = tri[0].max(tri[1]).max(tri[2]);
    let margin = MARGIN_PER_UNIT * ((hi - lo).max_element() + 4.0);
    let (i0, i1) = cells(lo.x - 2.0 * margin, hi.x + 2.0 * margin, frame.nu);
    let (j0, j1) = cells(lo.y - 2.0 * margin, hi.y + 2.0 * margin, frame.nv);
    let anchor = DVec3::new(i0 as f64, j0 as f64, lo.z.floor());
    let width = (i1 - i0 + 1).max(0);
    let height = (j1 - j0 + 1).max(0);
    let mut points = tri.map(|p| relative(p - anchor));
    points[0][3] = margin as f32;
    let record = Record {
        points,
        cell: [i0 as i32, j0 as i32, anchor.z as i32, width.max(1) as i32],
    };
    (record, (width * height) as u32)
}

/// A relative point in f32; magnitudes below 1e-30 become 0 so the GPU never
/// meets a subnormal input (an error far below the margin).
fn relative(p: DVec3) -> [f32; 4] {
    let flush = |x: f64| if x.abs() < 1e-30 { 0.0 } else { x as f32 };
    [flush(p.x), flush(p.y), flush(p.z), 0.0]
}

/// Cells of a grid of `n` touched by the closed interval [min, max], as `cpu` counts them.
fn cells(min: f64, max: f64, n: u32) -> (i64, i64) {
    let lo = (min.ceil() - 1.0).clamp(0.0, f64::from(n));
    let hi = max.floor().clamp(-1.0, f64::from(n) - 1.0);
    (lo as i64, hi as i64)
}
