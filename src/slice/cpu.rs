//! Conservative CPU slicing, parallel over bands of pixel rows (rayon).
//!
//! A closed voxel box [i, i+1] × [j, j+1] × [s, s+1] meets a triangle exactly
//! when the triangle's part inside the column prism [i, i+1] × [j, j+1] × ℝ
//! reaches into the slab [s, s+1]. That part is convex, so its depth range is
//! the min and max z of the polygon left after clipping the triangle (in 3D,
//! so edge-on triangles need no special case) to the prism's four sides; all
//! slices that range touches are occupied. Clipping to the row strip first and
//! then to each column makes the cost proportional to the columns covered.
//!
//! # Rounding
//!
//! Exact arithmetic would not make this rule robust: a vertex or a sample
//! computed on the triangle is itself rounded, so a point that lands on a
//! pixel corner may belong, exactly, to the neighbouring column (issue 11).
//! So every voxel box is grown by an allowance ε, and the slicer marks each
//! voxel whose closed box the triangle meets, or misses by less than about ε.
//!
//! The bound that sizes ε, in f64 (u = 2⁻⁵³), with M the largest magnitude of
//! the triangle's coordinates and of the grid's planes: a clip's inside tests
//! are exact (signs of differences); a new point's parameter t has a relative
//! error under 3u and its other coordinates are within 4uM of the segment's
//! point at that t, so it lies within η = 10uM (max norm) of the exact
//! crossing of the segment between the clip's inputs. By induction over the
//! four clips, each point of the triangle inside the column lies within 4η of
//! the computed polygon as long as every plane is moved outward by more than
//! 3η (plus its own rounding, uM), and the depth range is off by at most 4η.
//! ε = 2⁻⁴⁴·M = 512uM covers that ten times over: every voxel the exact
//! triangle meets, or that a point computed on it within a few ulps lies in,
//! is marked, and no voxel it misses by more than 2ε. ε is 10⁻¹¹ voxel in a
//! 256-pixel frame, far below the f32 rounding of the scene's vertices, so the
//! voxels it adds are only those the triangle grazes within rounding.
//!
//! Each rayon task owns a band of rows of the grid, so no voxel needs a lock
//! or an atomic; triangles are binned to the bands their rows span.

use glam::DVec3;
use rayon::prelude::*;

use super::{Occupancy, SliceRule, set_range};
use crate::frame::Frame;
use crate::scene::Scene;

/// Rows of the grid per parallel task.
pub(super) const BAND_ROWS: usize = 4;

/// ε per unit of coordinate magnitude: 2⁻⁴⁴ = 512u (module doc, "Rounding").
pub(super) const TOLERANCE_PER_UNIT: f64 = 1.0 / 17_592_186_044_416.0;

/// The allowance ε by which [`slice`] grows every voxel box of `frame` for
/// `tri` (voxel coordinates): 2⁻⁴⁴ · the largest magnitude of its coordinates
/// and of the grid's planes (module doc, "Rounding").
pub fn tolerance(tri: &[DVec3; 3], frame: &Frame) -> f64 {
    let planes = f64::from(frame.nu.max(frame.nv).max(frame.slices)) + 1.0;
    let magnitude = tri
        .iter()
        .map(|p| p.abs().max_element())
        .fold(planes, f64::max);
    magnitude * TOLERANCE_PER_UNIT
}

/// The conservative occupancy grid of `frame` over the scene.
pub fn slice(scene: &Scene, frame: &Frame) -> Occupancy {
    slice_with(scene, frame, SliceRule::Conservative)
}

/// The occupancy grid of `frame` over the scene under `rule`.
pub fn slice_with(scene: &Scene, frame: &Frame, rule: SliceRule) -> Occupancy {
    let voxel_tris: Vec<[DVec3; 3]> = scene
        .triangles
        .par_iter()
        .map(|tri| tri.map(|p| frame.to_voxel(p.as_dvec3())))
        .collect();
    let mut grid = Occupancy::new(frame.nu, frame.nv, frame.slices);
    let bins = bin_by_band(&voxel_tris, frame, 0.0);
    let words_per_column = grid.words_per_column();
    let band_words = BAND_ROWS * frame.nu as usize * words_per_column;
    let raster = Raster {
        frame,
        words_per_column,
    };
    grid.words
        .par_chunks_mut(band_words)
        .zip(bins.par_iter())
        .enumerate()
        .for_each(|(band, (words, bin))| {
            let first_row = (band * BAND_ROWS) as u32;
            for &t in bin {
                let tri = &voxel_tris[t as usize];
                match rule {
                    SliceRule::Conservative => raster.triangle(tri, first_row, words),
                    SliceRule::Sampled => raster.sampled(tri, first_row, words),
                }
            }
        });
    grid
}

/// For each band of rows, the triangles whose row range, grown by ε and by
/// `reach` (pixels), meets it.
pub(super) fn bin_by_band(tris: &[[DVec3; 3]], frame: &Frame, reach: f64) -> Vec<Vec<u32>> {
    let bands = (frame.nv as usize).div_ceil(BAND_ROWS);
    let mut bins = vec![Vec::new(); bands];
    for (t, tri) in tris.iter().enumerate() {
        let grow = tolerance(tri, frame) + reach;
        let (lo, hi) = span(tri.map(|p| p.y), frame.nv, grow);
        if lo <= hi {
            for bin in &mut bins[lo as usize / BAND_ROWS..=hi as usize / BAND_ROWS] {
                bin.push(t as u32);
            }
        }
    }
    bins
}

/// The cells `[k − ε, k + 1 + ε]` of a grid of `n` that the closed range of
/// `values` touches (empty when `lo > hi`).
fn span(values: [f64; 3], n: u32, eps: f64) -> (i64, i64) {
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    cell_range(min, max, n, eps)
}

/// Cells `[k − ε, k + 1 + ε]` of a grid of `n` unit cells touched by the
/// closed interval [min, max].
pub(super) fn cell_range(min: f64, max: f64, n: u32, eps: f64) -> (i64, i64) {
    let top = f64::from(n) - 1.0;
    let lo = ((min - eps).ceil() - 1.0).clamp(0.0, f64::from(n));
    let hi = (max + eps).floor().clamp(-1.0, top);
    (lo as i64, hi as i64)
}

/// Writes triangles into one band of rows.
struct Raster<'a> {
    frame: &'a Frame,
    words_per_column: usize,
}

impl Raster<'_> {
    fn triangle(&self, tri: &[DVec3; 3], first_row: u32, words: &mut [u64]) {
        let rows = (words.len() / (self.frame.nu as usize * self.words_per_column)) as u32;
        let eps = tolerance(tri, self.frame);
        let (lo, hi) = span(tri.map(|p| p.y), first_row + rows, eps);
        let lo = lo.max(i64::from(first_row));
        let whole = Polygon::<8>::from_points(tri);
        for j in lo..=hi {
            let strip = whole.clip_cell(1, j as f64, eps);
            if strip.is_empty() {
                continue;
            }
            let row = (j as u32 - first_row) as usize;
            let (ilo, ihi) = strip.cell_range(0, self.frame.nu, eps);
            for i in ilo..=ihi {
                let cell = strip.clip_cell(0, i as f64, eps);
                let (s1, s2) = cell.cell_range(2, self.frame.slices, eps);
                if s1 <= s2 {
                    let start = (row * self.frame.nu as usize + i as usize) * self.words_per_column;
                    let column = &mut words[start..start + self.words_per_column];
                    set_range(column, s1 as u32, s2 as u32);
                }
            }
        }
    }
}

impl Raster<'_> {
    /// The sampled rule: each pixel-centre line the triangle's projection
    /// covers (edges included, so closed surfaces keep no holes) is occupied
    /// in the one slice where it meets the triangle.
    fn sampled(&self, tri: &[DVec3; 3], first_row: u32, words: &mut [u64]) {
        let [a, b, c] = *tri;
        let area = (b - a).x * (c - a).y - (b - a).y * (c - a).x;
        if area == 0.0 {
            return; // edge-on: it blocks no ray parallel to the direction
        }
        let rows = (words.len() / (self.frame.nu as usize * self.words_per_column)) as u32;
        let (zmin, zmax) = (a.z.min(b.z).min(c.z), a.z.max(b.z).max(c.z));
        let (jlo, jhi) = centre_range(tri.map(|p| p.y), first_row, first_row + rows);
        let (ilo, ihi) = centre_range(tri.map(|p| p.x), 0, self.frame.nu);
        for j in jlo..jhi {
            for i in ilo..ihi {
                let p = glam::DVec2::new(f64::from(i) + 0.5, f64::from(j) + 0.5);
                let edge = |u: DVec3, v: DVec3| {
                    ((v.x - u.x) * (p.y - u.y) - (v.y - u.y) * (p.x - u.x)) / area
                };
                let (wa, wb, wc) = (edge(b, c), edge(c, a), edge(a, b));
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                let z = (wa * a.z + wb * b.z + wc * c.z).clamp(zmin, zmax);
                let s = (z.max(0.0) as u32).min(self.frame.slices - 1);
                let start = ((j - first_row) as usize * self.frame.nu as usize + i as usize)
                    * self.words_per_column;
                set_range(&mut words[start..start + self.words_per_column], s, s);
            }
        }
    }
}

/// Cells k in [lo, hi) whose centre k + 0.5 lies within the values' range.
fn centre_range(values: [f64; 3], lo: u32, hi: u32) -> (u32, u32) {
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let first = (min - 0.5).ceil().clamp(f64::from(lo), f64::from(hi));
    let end = ((max - 0.5).floor() + 1.0).clamp(f64::from(lo), f64::from(hi));
    (first as u32, (end as u32).max(first as u32))
}

/// The slices `s1..=s2` that [`slice`] marks in column (i, j) for `tri`
/// (voxel coordinates), or `None` when it marks none: the same clips in the
/// same order as the row-then-column pass, so the GPU slicer can replay here,
/// bit for bit, the pairs it cannot decide in f32.
#[cfg(feature = "gpu")]
pub(super) fn column_slices(tri: &[DVec3; 3], i: u32, j: u32, frame: &Frame) -> Option<(u32, u32)> {
    let eps = tolerance(tri, frame);
    let cell = Polygon::<8>::from_points(tri)
        .clip_cell(1, f64::from(j), eps)
        .clip_cell(0, f64::from(i), eps);
    let (s1, s2) = cell.cell_range(2, frame.slices, eps);
    (s1 <= s2).then_some((s1 as u32, s2 as u32))
}

/// A convex polygon of fewer than `N` vertices: a triangle (or a segment)
/// clipped by axis planes, each of which adds at most one vertex (a
/// triangle clipped by the column's four planes has at most 7).
#[derive(Clone, Copy)]
pub(super) struct Polygon<const N: usize> {
    len: usize,
    points: [DVec3; N],
}

impl<const N: usize> Polygon<N> {
    /// The polygon of `points` in order (two points: a segment, there and back).
    pub(super) fn from_points(points: &[DVec3]) -> Self {
        let mut out = Self {
            len: points.len(),
            points: [DVec3::ZERO; N],
        };
        out.points[..points.len()].copy_from_slice(points);
        out
    }

    /// Its vertices, in order.
    pub(super) fn points(&self) -> &[DVec3] {
        &self.points[..self.len]
    }

    pub(super) fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Cells `[k − ε, k + 1 + ε]` of a grid of `n` touched along `axis`
    /// (empty when lo > hi).
    pub(super) fn cell_range(&self, axis: usize, n: u32, eps: f64) -> (i64, i64) {
        if self.is_empty() {
            return (1, 0);
        }
        let values = self.points[..self.len].iter().map(|p| p[axis]);
        let min = values.clone().fold(f64::INFINITY, f64::min);
        let max = values.fold(f64::NEG_INFINITY, f64::max);
        cell_range(min, max, n, eps)
    }

    /// Keep the slab `k − ε ≤ p[axis] ≤ k + 1 + ε` of cell k along `axis`.
    pub(super) fn clip_cell(&self, axis: usize, k: f64, eps: f64) -> Self {
        let values = self.points().iter().map(|p| p[axis]);
        if values.clone().all(|x| x >= k - eps) && values.clone().all(|x| x <= k + 1.0 + eps) {
            return *self; // what both clips would return, vertex for vertex
        }
        self.clip(axis, k - eps, 1.0)
            .clip(axis, k + 1.0 + eps, -1.0)
    }

    /// Keep the closed half-space `side · (p[axis] − c) ≥ 0` (Sutherland–Hodgman).
    /// Points created on the plane get exactly `c` on that axis.
    pub(super) fn clip(&self, axis: usize, c: f64, side: f64) -> Self {
        let mut out = Self {
            len: 0,
            points: [DVec3::ZERO; N],
        };
        let inside = |p: &DVec3| side * (p[axis] - c) >= 0.0;
        for k in 0..self.len {
            let a = self.points[k];
            let b = self.points[(k + 1) % self.len];
            if inside(&a) {
                out.push(a);
            }
            if inside(&a) != inside(&b) {
                let t = (c - a[axis]) / (b[axis] - a[axis]);
                let mut p = a + (b - a) * t;
                p[axis] = c;
                out.push(p);
            }
        }
        out
    }

    fn push(&mut self, p: DVec3) {
        self.points[self.len] = p;
        self.len += 1;
    }
}
