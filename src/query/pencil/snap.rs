//! Pencils answered along the direction set ([`Method::Snapped`]).
//!
//! A segment along a member of the direction set runs down a single column
//! of that member's frame: answering it is one column look-up, not a walk
//! across the frame. So a pencil is answered by one such *line* per
//! direction cell through which one end (the *pivot*) sees the other (the
//! *landing* end): the line of the cell's centre direction, from the pivot
//! to where it meets the landing end's plane. Each line stands for every
//! segment from the pivot within its cell, a ray that is coarse in
//! direction (at most the set's
//! [worst angle](crate::direction::DirectionSet::worst_angle) off), and is
//! weighted by the landing end's area its cell holds: the cell's solid
//! angle times the area per solid angle where it lands (r² / cos θ), so
//! the visibility is by area, as samples measure it.
//!
//! * **Pivot:** the end that is a point (it has no plane to land on), else
//!   the start; both ends points (one segment), or a pivot in the landing
//!   plane, and the pencil is sampled as drawn ([`Method::Samples`]).
//! * **Cells:** those whose centre line from the pivot's centre lands on
//!   the other end ([`DirectionSet::cells_in_cone`], then a hit test); an
//!   end seen between cell centres gets the line of the cell nearest to
//!   its centre. A pivot with an area sends each line from its own
//!   stratified point (Sobol, by the line's place); one that then misses
//!   the landing end is dropped.
//! * **Budget:** at most the budget's S lines; an end seen through more
//!   cells keeps S of them, evenly spaced in the cells' order.
//! * **Error:** the lines as weighted draws: the standard error is their
//!   weighted spread, and where all agree the binomial interval of as many
//!   draws as the weights are worth. The discretization term is the share
//!   of neighbouring lines (one cell apart in a row of a face) whose
//!   answers differ: how much the answer moves one cell over.

use glam::DVec3;

use super::shape::Region;
use super::{FormFactors, Pencil, PencilAnswer, Stop, form_factor};
use crate::direction::DirectionSet;
use crate::query::LocalSegment;

/// A pencil answered by one line per direction cell through which its
/// pivot sees the other end.
#[derive(Clone, Debug)]
pub(super) struct CellLines {
    /// One segment per line, from `from` to `to`.
    pub(super) segments: Vec<LocalSegment>,
    /// Each one's weight: its cell's solid angle times the landing end's
    /// area per solid angle where its line lands.
    weights: Vec<f64>,
    /// Pairs of lines of neighbouring cells, whose answers' disagreement
    /// is the discretization term.
    neighbours: Vec<[u32; 2]>,
}

impl CellLines {
    /// The lines of `pencil`'s cells, at most `most`; `None` where its
    /// samples are to be answered as drawn.
    pub(super) fn of(pencil: &Pencil, directions: &DirectionSet, most: usize) -> Option<Self> {
        let (pivot, landing, reversed) = match (&pencil.from, &pencil.to) {
            (from, to) if !matches!(to, Region::Point { .. }) => (from, to, false),
            (from, to) if !matches!(from, Region::Point { .. }) => (to, from, true),
            _ => return None,
        };
        let plane = (landing.centre(), landing.normal()?);
        let apex = pivot.centre();
        let mut lines = centre_lines(directions, apex, landing, plane)?;
        if lines.len() > most {
            let n = lines.len();
            lines = (0..most).map(|m| lines[m * n / most]).collect();
        }
        let scramble = super::scramble_seed(pencil.seed, 0);
        let row = directions.resolution() as usize;
        let mut built = Self {
            segments: Vec::with_capacity(lines.len()),
            weights: Vec::with_capacity(lines.len()),
            neighbours: Vec::new(),
        };
        let mut previous: Option<(usize, u32)> = None;
        for (m, &(k, line)) in lines.iter().enumerate() {
            let start = match pivot {
                Region::Point { .. } => apex,
                _ => {
                    let [a, b, ..] = sobol_burley::sample_4d(m as u32, 0, scramble);
                    pivot.sample([a, b].map(f64::from))
                }
            };
            let Some((t, hit)) = landing_on(plane, start, line) else {
                continue;
            };
            if !(t > 0.0 && (lines.len() == 1 || landing.contains(hit))) {
                continue;
            }
            let at = built.segments.len() as u32;
            if let Some((before, was)) = previous.filter(|&(before, _)| before / row == k / row) {
                debug_assert!(before < k);
                built.neighbours.push([was, at]);
            }
            previous = Some((k, at));
            let normal = plane.1;
            built
                .weights
                .push(directions.solid_angle(k) * t * t / line.dot(normal).abs());
            built.segments.push(match reversed {
                false => LocalSegment { p0: start, p1: hit },
                true => LocalSegment { p0: hit, p1: start },
            });
        }
        (!built.segments.is_empty()).then_some(built)
    }
}

/// The cells (with their lines, pointing from `apex` to the landing end)
/// whose centre line from `apex` lands on `landing`, whose plane is
/// `plane`: at least the one nearest to its centre. `None` when `apex`
/// lies in that plane.
fn centre_lines(
    directions: &DirectionSet,
    apex: DVec3,
    landing: &Region,
    plane: (DVec3, DVec3),
) -> Option<Vec<(usize, DVec3)>> {
    let (point, normal) = plane;
    let height = (point - apex).dot(normal);
    if height == 0.0 || !height.is_finite() {
        return None;
    }
    // Oriented towards the plane.
    let towards = |line: DVec3| line * (height * line.dot(normal)).signum();
    let cone: Vec<DVec3> = landing_outline(landing).iter().map(|&c| c - apex).collect();
    let mut cells = Vec::new();
    directions.cells_in_cone(&cone, &mut cells);
    let lines: Vec<(usize, DVec3)> = (cells.into_iter())
        .map(|k| (k, towards(directions.direction(k))))
        .filter(|&(_, line)| {
            landing_on(plane, apex, line).is_some_and(|(t, hit)| t > 0.0 && landing.contains(hit))
        })
        .collect();
    if !lines.is_empty() {
        return Some(lines);
    }
    let nearest = directions.nearest(landing.centre() - apex);
    Some(vec![(nearest, towards(directions.direction(nearest)))])
}

impl CellLines {
    /// The pencil's answer from each line's: whether it is occluded.
    pub(super) fn answer(&self, pencil: &Pencil, occluded: &[bool]) -> PencilAnswer {
        let seen: Vec<f64> = occluded.iter().map(|&o| f64::from(u8::from(!o))).collect();
        let total: f64 = self.weights.iter().sum();
        let mean = |values: &mut dyn Iterator<Item = f64>| values.sum::<f64>() / total;
        let visibility = mean(&mut self.weights.iter().zip(&seen).map(|(w, v)| w * v));
        // The lines as weighted draws: their variance about the mean, and
        // the draws they are worth where every one agrees.
        let variance = (self.weights.iter().zip(&seen))
            .map(|(w, v)| (w * (v - visibility)).powi(2))
            .sum::<f64>()
            / (total * total);
        let worth = total * total / self.weights.iter().map(|w| w * w).sum::<f64>();
        let std_error = variance.sqrt();
        let discretization = match self.neighbours.len() {
            0 => 0.0,
            n => {
                let differ = |&[a, b]: &[u32; 2]| (seen[a as usize] - seen[b as usize]).abs();
                self.neighbours.iter().map(differ).sum::<f64>() / n as f64
            }
        };
        let ci = |widen| super::interval(visibility, std_error, worth.floor() as u32, widen);
        PencilAnswer {
            visibility,
            segments: self.segments.len() as u32,
            std_error,
            ci95: ci(0.0),
            discretization,
            ci95_with_discretization: ci(discretization),
            stop: Stop::Samples,
            form_factors: self.form_factors(pencil, &seen, visibility, std_error),
            coarse: None,
            classes: None,
        }
    }

    /// Form factors where both ends have normals: the unoccluded one in
    /// closed form from a point, else from the kernel at the budget's
    /// samples; the weighted one as that times the lines' kernel-weighted
    /// visibility.
    fn form_factors(
        &self,
        pencil: &Pencil,
        seen: &[f64],
        visibility: f64,
        std_error: f64,
    ) -> Option<FormFactors> {
        let (nx, ny) = (pencil.from.normal()?, pencil.to.normal()?);
        let (unoccluded, unoccluded_std_error) = match pencil.unoccluded_from_point() {
            Some(closed) => (closed, 0.0),
            None => pencil.unoccluded_by_samples(),
        };
        let (mut kernel, mut weighted_kernel) = (0.0, 0.0);
        for ((seg, w), v) in self.segments.iter().zip(&self.weights).zip(seen) {
            let k = w * form_factor::kernel(seg.p0, nx, seg.p1, ny);
            kernel += k;
            weighted_kernel += k * v;
        }
        let share = if kernel > 0.0 {
            weighted_kernel / kernel
        } else {
            visibility
        };
        Some(FormFactors {
            unoccluded,
            unoccluded_std_error,
            weighted: unoccluded * share,
            weighted_std_error: unoccluded * std_error + unoccluded_std_error * share,
        })
    }
}

/// Where the line from `start` along `line` meets `plane`: its parameter
/// and the point; `None` when it runs parallel to it.
fn landing_on(plane: (DVec3, DVec3), start: DVec3, line: DVec3) -> Option<(f64, DVec3)> {
    let (point, normal) = plane;
    let t = (point - start).dot(normal) / line.dot(normal);
    t.is_finite().then(|| (t, start + line * t))
}

/// Corners whose cone holds every line to `landing`: a polygon's own, or
/// the octagon around a disk.
fn landing_outline(landing: &Region) -> Vec<DVec3> {
    let around = 1.0 / (std::f64::consts::PI / 8.0).cos();
    landing.outline_with(8, around)
}
