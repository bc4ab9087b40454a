//! Approximate segment queries against the discretization.
//!
//! A segment maps to (direction, pixel, s1, s2): the member of the direction
//! set nearest to its line, the frame of that member, and the voxel
//! coordinates of its ends in that frame. Two variants answer from there:
//!
//! * [`Variant::Midpoint`] — the paper's: the one column under the segment's
//!   midpoint, slices between its two ends. One lookup; its error grows with
//!   the angle between the segment and the set direction.
//! * [`Variant::Traced`] — follows the segment's projection on the image plane
//!   across every pixel it crosses, each pixel with the slices the segment
//!   spans inside it, so it tests exactly the voxels the segment passes
//!   through. The direction approximation then costs nothing in accuracy; it
//!   costs a few more lookups (L · sin δ / pixel, few when the set is fine).
//!
//! **Endpoint tolerance.** Both variants trim `tolerance` voxel edges (the
//! voxel's longest edge, measured along the direction) off each end of the
//! segment before testing. A shadow ray starts on a surface, whose own voxels
//! would otherwise block it: within one pixel a surface tilted by β from the
//! image plane spans √2 · tan β pixels of depth, plus one voxel for the
//! conservative boundary. The default, [`DEFAULT_ENDPOINT_TOLERANCE`] = 3,
//! frees every ray leaving a surface at 30° or more from it; measured on a
//! ground plane by `cargo test --release --test segments tolerance_sweep --
//! --ignored --nocapture` (at 3: 2.6% of rays at 20–30° blocked, 32% at
//! 10–20°; 8 frees all above 10°). The price: segments shorter than twice the
//! tolerance are free, and an occluder within the tolerance of an end is missed.
//!
//! Both variants answer on the part of the segment within the scene's bounds
//! grown by half their diagonal: far ends are cut off (so the midpoint is the
//! midpoint of that part), which keeps voxel coordinates precise: answers
//! stay exact for ends up to 10^15 from the scene; beyond, f64 cancellation
//! in the cut moves the cut ends (an ulp of 10^17 is 16), and answers up to
//! ±[`MAX_COORDINATE`] are only promised not to fail.
//!
//! Zero-length segments and segments that miss the frame are free; non-finite
//! input is rejected by [`Segment::to_local`], and a tolerance that is not a
//! finite number ≥ 0 by [`check_tolerance`], before any of this runs.
//!
//! Batches go through an [`Answerer`]: [`Index::answerer`]
//! here, the exact reference beside it. They run in blocks, each after a
//! [`Checkpoint`] (see [`Cancel`]), so that a cancelled batch stops within a
//! block: [`BLOCK`] segments on the per-segment path, a chunk of at most
//! 64 Ki segments per thread in the batch engine (`engine.rs`: grouped by
//! direction).

mod answer;
mod cancel;
mod classify;
pub mod coarse;
mod engine;
pub mod pencil;

pub use answer::{Answer, Answerer, Answers, DirectionMode, Discrete, per_segment};
pub use cancel::{Cancel, Cancelled, Checkpoint, Never};
pub use classify::{
    Class, ClassCounts, Flags, Hybrid, Mode, NoProofs, Proofs, STRETCH_SLABS, Stretches,
};

use glam::{DVec3, Vec3};
use rayon::prelude::*;

use crate::direction::{DirectionSet, LANES};
use crate::encoding::Columns;
use crate::frame::{Frame, FrameParams, FrameSizing};
use crate::scene::{Bounds, Scene};
use crate::slice::{Occupancy, SliceRule, cpu, opaque};

/// Default endpoint tolerance, in voxel edges.
pub const DEFAULT_ENDPOINT_TOLERANCE: f64 = 3.0;

/// Largest absolute coordinate a query accepts (keeps every product finite in f64 and f32).
pub const MAX_COORDINATE: f32 = 1e18;

/// Is `x` within ±[`MAX_COORDINATE`]? Compared in f32, the precision of a
/// segment's ends, so that a bound of 1e18 written in f64 passes too.
pub fn within_max_coordinate(x: f64) -> bool {
    (x.abs() as f32) <= MAX_COORDINATE
}

/// Segments answered between two checkpoints of a batch (and the smallest
/// piece of parallel work): milliseconds of work.
pub const BLOCK: usize = 4096;

/// A segment in world space, as clients send it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// One end.
    pub p0: Vec3,
    /// The other end.
    pub p1: Vec3,
}

/// A validated segment in the scene's local coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalSegment {
    /// One end, world − origin.
    pub p0: DVec3,
    /// The other end, world − origin.
    pub p1: DVec3,
}

/// Errors of query input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum QueryError {
    /// NaN or infinite coordinates.
    #[error("segment end point {0} is not finite")]
    NonFinite(Vec3),
    /// A coordinate beyond ±[`MAX_COORDINATE`].
    #[error("segment end point {0} lies beyond ±{MAX_COORDINATE:e}")]
    OutOfRange(Vec3),
    /// A ray without an end needs a direction to run along.
    #[error("an infinite ray needs a direction; {0} has none")]
    NoDirection(Vec3),
    /// A tolerance that is negative, NaN or infinite.
    #[error("endpoint tolerance {0} is not a finite number ≥ 0")]
    Tolerance(f64),
}

/// An endpoint tolerance, if usable: a negative one would extend segments
/// past their ends, and an infinite one would answer every segment free.
pub fn check_tolerance(tolerance: f64) -> Result<f64, QueryError> {
    match tolerance.is_finite() && tolerance >= 0.0 {
        true => Ok(tolerance),
        false => Err(QueryError::Tolerance(tolerance)),
    }
}

impl Segment {
    /// The segment from `p0` to `p1`.
    pub fn new(p0: Vec3, p1: Vec3) -> Self {
        Self { p0, p1 }
    }

    /// From `[x0, y0, z0, x1, y1, z1]`, the order of every wire format.
    #[inline]
    pub fn from_array([x0, y0, z0, x1, y1, z1]: [f32; 6]) -> Self {
        Self::new(Vec3::new(x0, y0, z0), Vec3::new(x1, y1, z1))
    }

    /// `[x0, y0, z0, x1, y1, z1]`.
    pub fn to_array(&self) -> [f32; 6] {
        let ([x0, y0, z0], [x1, y1, z1]) = (self.p0.to_array(), self.p1.to_array());
        [x0, y0, z0, x1, y1, z1]
    }

    /// Validate and move into local coordinates (world − `origin`, in f64).
    /// Inlined: bulk callers run it once per record.
    #[inline]
    pub fn to_local(&self, origin: DVec3) -> Result<LocalSegment, QueryError> {
        for p in [self.p0, self.p1] {
            if !p.is_finite() {
                return Err(QueryError::NonFinite(p));
            }
            if p.abs().max_element() > MAX_COORDINATE {
                return Err(QueryError::OutOfRange(p));
            }
        }
        Ok(LocalSegment {
            p0: self.p0.as_dvec3() - origin,
            p1: self.p1.as_dvec3() - origin,
        })
    }
}

/// Which segment query to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// The paper's: the column under the segment's midpoint.
    Midpoint,
    /// Every column the segment's projection crosses.
    Traced,
}

impl Variant {
    /// The name on the wire and in the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Self::Midpoint => "midpoint",
            Self::Traced => "traced",
        }
    }
}

/// How to answer segment queries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QueryOptions {
    /// Which columns a segment reads.
    pub variant: Variant,
    /// Voxel edges trimmed off each end of a segment.
    pub endpoint_tolerance: f64,
}

impl Default for QueryOptions {
    fn default() -> Self {
        Self {
            variant: Variant::Traced,
            endpoint_tolerance: DEFAULT_ENDPOINT_TOLERANCE,
        }
    }
}

/// The discretization of a scene: a direction set and, per member, a frame
/// and the encoded columns of that frame.
pub struct Index<C> {
    /// World position of local zero (the scene's origin).
    pub origin: DVec3,
    /// The scene's local bounds.
    pub local_bounds: Bounds,
    /// [`cut_area`] of the local bounds, where far segment ends are cut.
    pub(crate) cut: Bounds,
    /// The direction set; member k owns `frames[k]` and `columns[k]`.
    pub directions: DirectionSet,
    /// Member k's voxel grid.
    pub frames: Vec<Frame>,
    /// Member k's encoded columns.
    pub columns: Vec<C>,
    /// The layers that prove answers, if the index has them.
    pub proofs: Option<Proofs<C>>,
}

impl Index<Occupancy> {
    /// Slice every frame of the scene conservatively on the CPU into dense grids.
    pub fn build(scene: &Scene, directions: DirectionSet, params: FrameParams) -> Self {
        Self::build_with(
            scene,
            directions,
            FrameSizing::Fixed(params),
            SliceRule::Conservative,
        )
    }

    /// Slice every frame, sized and sliced as given, on the CPU.
    pub fn build_with(
        scene: &Scene,
        directions: DirectionSet,
        sizing: FrameSizing,
        rule: SliceRule,
    ) -> Self {
        let frames: Vec<Frame> = (0..directions.len())
            .map(|k| Frame::sized(scene, directions.direction(k), sizing))
            .collect();
        let columns = frames
            .iter()
            .map(|f| cpu::slice_with(scene, f, rule))
            .collect();
        Self {
            origin: scene.origin,
            local_bounds: scene.local_bounds,
            cut: cut_area(&scene.local_bounds),
            directions,
            frames,
            columns,
            proofs: None,
        }
    }
}

impl Index<Occupancy> {
    /// [`build_with`](Self::build_with), with the [`Proofs`] that classify
    /// segments: conservative occupancy (where `rule` is another) and
    /// opaque stretches ([`STRETCH_SLABS`]) for the direction set's worst angle.
    pub fn build_proven(
        scene: &Scene,
        directions: DirectionSet,
        sizing: FrameSizing,
        rule: SliceRule,
    ) -> Self {
        let mut index = Self::build_with(scene, directions, sizing, rule);
        let topology = opaque::Topology::new(scene);
        let cone = index.directions.worst_angle();
        let frames = &index.frames;
        let mut opaque: Vec<Stretches<Occupancy>> = (classify::STRETCH_SLABS.iter())
            .map(|&m| Stretches {
                slabs: m,
                frames: Vec::new(),
            })
            .collect();
        for f in frames {
            let layers = opaque::opaque_layers(scene, &topology, f, cone, &classify::STRETCH_SLABS);
            for (layer, grid) in opaque.iter_mut().zip(layers) {
                layer.frames.push(grid);
            }
        }
        index.proofs = Some(Proofs {
            conservative: (rule != SliceRule::Conservative).then(|| {
                frames
                    .iter()
                    .map(|f| cpu::slice_with(scene, f, SliceRule::Conservative))
                    .collect()
            }),
            opaque,
            cone,
        });
        index
    }
}

impl<C> Index<C> {
    /// The same discretization with each frame's columns re-encoded.
    pub fn map_columns<D>(&self, encode: impl Fn(&C) -> D + Send + Sync) -> Index<D>
    where
        C: Sync,
        D: Send,
    {
        Index {
            origin: self.origin,
            local_bounds: self.local_bounds,
            cut: self.cut,
            directions: self.directions.clone(),
            frames: self.frames.clone(),
            columns: self.columns.par_iter().map(&encode).collect(),
            proofs: self.proofs.as_ref().map(|p| p.map_layers(&encode)),
        }
    }
}

impl<C: Columns> Index<C> {
    /// Is the segment occluded, answered in the frame of its nearest direction?
    pub fn occluded(&self, seg: &LocalSegment, options: &QueryOptions) -> bool {
        self.map_nearest(seg)
            .is_some_and(|mapped| self.occluded_mapped(&mapped, options))
    }

    /// The per-segment set-up of [`occluded`](Self::occluded): the cut part
    /// in the frame of its nearest direction, or `None` when it is free
    /// without looking. Split off so that a batch can sort on it and then
    /// look up with [`occluded_mapped`](Self::occluded_mapped), computing it once.
    #[inline]
    pub(crate) fn map_nearest(&self, seg: &LocalSegment) -> Option<Mapped> {
        let part = self.near_part(seg)?;
        Some(self.map_in(self.nearest_to(&part), &part))
    }

    /// The member nearest to a cut part's direction.
    #[inline]
    fn nearest_to(&self, part: &LocalSegment) -> usize {
        self.directions.nearest(part.p1 - part.p0)
    }

    /// Every direction whose frame a query of `seg` may read: the nearest
    /// to its cut part and to its trimmed part (a mode's walk), or with
    /// `interpolate` the four interpolated directions of its cut part.
    pub fn directions_read(
        &self,
        seg: &LocalSegment,
        interpolate: bool,
    ) -> impl Iterator<Item = usize> + use<C> {
        let (nearest, interpolated) = match (self.near_part(seg), interpolate) {
            (None, _) => ([None; 2], None),
            (Some(part), true) => (
                [None; 2],
                Some(self.directions.interpolate(part.p1 - part.p0)),
            ),
            (Some(part), false) => {
                let trimmed = self.near_part(&classify::trimmed(seg));
                let trimmed = trimmed.map(|part| self.nearest_to(&part));
                ([Some(self.nearest_to(&part)), trimmed], None)
            }
        };
        let interpolated = interpolated.into_iter().flatten().map(|(k, _)| k);
        nearest.into_iter().flatten().chain(interpolated)
    }

    /// [`map_nearest`](Self::map_nearest) of each of `segments`, with
    /// their nearest directions found together
    /// ([`DirectionSet::nearest_lanes`](crate::direction::DirectionSet::nearest_lanes)),
    /// handed to `mapped` with its lane where it needs a look-up.
    #[inline]
    pub(crate) fn map_nearest_lanes(
        &self,
        segments: &[LocalSegment; LANES],
        mapped: &mut impl FnMut(usize, Mapped),
    ) {
        // Filled in place: `array::map` builds its result aside and copies it.
        let (mut parts, mut lines) = ([None; LANES], [DVec3::X; LANES]);
        for ((part, line), segment) in parts.iter_mut().zip(&mut lines).zip(segments) {
            *part = self.near_part(segment);
            // A lane without a part asks for any line; its answer is dropped.
            if let Some(part) = part {
                *line = part.p1 - part.p0;
            }
        }
        let nearest = self.directions.nearest_lanes(&lines);
        for (lane, part) in parts.iter().enumerate() {
            if let Some(part) = part {
                mapped(lane, self.map_in(nearest[lane], part));
            }
        }
    }

    /// The segment's cut part in the frame of member `k`, or `None` when
    /// nothing of it is left to look up.
    #[inline]
    pub(crate) fn map_part_in(&self, k: usize, seg: &LocalSegment) -> Option<Mapped> {
        Some(self.map_in(k, &self.near_part(seg)?))
    }

    /// Fraction of the segment's visibility over the interpolated directions:
    /// 1 when every weighted direction sees it free, 0 when every one blocks it.
    pub fn visibility(&self, seg: &LocalSegment, options: &QueryOptions) -> f64 {
        let Some(part) = self.near_part(seg) else {
            return 1.0;
        };
        self.directions
            .interpolate(part.p1 - part.p0)
            .iter()
            .filter(|&&(k, _)| !self.occluded_part(k, &part, options))
            .map(|&(_, weight)| weight)
            .sum()
    }

    /// Is the segment occluded in the frame of member `k`? Answered on the
    /// same part of the segment as [`occluded`](Self::occluded).
    pub fn occluded_in(&self, k: usize, seg: &LocalSegment, options: &QueryOptions) -> bool {
        self.near_part(seg)
            .is_some_and(|part| self.occluded_part(k, &part, options))
    }

    /// The one look-up behind every answer: `part` (already cut by
    /// [`near_part`](Self::near_part)) in the frame of member `k`.
    fn occluded_part(&self, k: usize, part: &LocalSegment, options: &QueryOptions) -> bool {
        self.occluded_mapped(&self.map_in(k, part), options)
    }

    /// `part` in the voxel coordinates of member `k`'s frame.
    #[inline]
    fn map_in(&self, k: usize, part: &LocalSegment) -> Mapped {
        let frame = &self.frames[k];
        Mapped {
            k,
            q0: frame.to_voxel(part.p0),
            q1: frame.to_voxel(part.p1),
        }
    }

    /// The column look-ups of a segment already [mapped](Self::map_nearest).
    #[inline]
    pub(crate) fn occluded_mapped(&self, mapped: &Mapped, options: &QueryOptions) -> bool {
        let Mapped { k, q0, q1 } = *mapped;
        let frame = &self.frames[k];
        let columns = &self.columns[k];
        let tolerance = frame.slices_per_edge() * options.endpoint_tolerance;
        match options.variant {
            Variant::Midpoint => midpoint(frame, columns, q0, q1, tolerance),
            Variant::Traced => traced(frame, columns, q0, q1, tolerance),
        }
    }

    /// The part of the segment inside the scene's bounds grown by half their
    /// diagonal on every side, or `None` when nothing (or no direction) is left. Far ends are
    /// cut off so that voxel coordinates stay small and precise however long
    /// the segment; the margin keeps every cut end much farther from the
    /// geometry than any endpoint tolerance, so the trims change nothing.
    fn near_part(&self, seg: &LocalSegment) -> Option<LocalSegment> {
        let delta = seg.p1 - seg.p0;
        if !has_direction(delta) {
            return None;
        }
        let area = &self.cut;
        let inside = |p: DVec3| p.cmpge(area.min).all() && p.cmple(area.max).all();
        if inside(seg.p0) && inside(seg.p1) {
            return Some(*seg); // the common case, without a division
        }
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for axis in 0..3 {
            let (p, d) = (seg.p0[axis], delta[axis]);
            if d == 0.0 {
                if p < area.min[axis] || p > area.max[axis] {
                    return None;
                }
                continue;
            }
            let (a, b) = ((area.min[axis] - p) / d, (area.max[axis] - p) / d);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        if t0 >= t1 {
            return None;
        }
        let part = if t0 == 0.0 && t1 == 1.0 {
            *seg
        } else {
            LocalSegment {
                p0: seg.p0 + delta * t0,
                p1: seg.p0 + delta * t1,
            }
        };
        has_direction(part.p1 - part.p0).then_some(part)
    }
}

/// The pixel whose column a look-up of `mapped` in `variant` reads first,
/// `j << 16 | i`, for prefetching: the midpoint's, or a walk's first (where
/// a walk stops when that column is occluded; prefetching the midpoint's
/// as well measured no faster, each pixel costing a tile look-up). `as`
/// saturates, and takes NaN to 0: a point outside the frame names a pixel
/// outside it or the wrong one, which costs one useless prefetch, never a
/// wrong answer.
#[inline]
pub(crate) fn pixel_read(mapped: &Mapped, variant: Variant) -> u32 {
    let Mapped { q0, q1, .. } = *mapped;
    let at = match variant {
        Variant::Midpoint => (q0 + q1) * 0.5,
        Variant::Traced => q0,
    };
    u32::from(at.y as u16) << 16 | u32::from(at.x as u16)
}

/// The scene's local bounds grown by half their diagonal on every side:
/// what [`Index::near_part`] keeps of a segment.
pub(crate) fn cut_area(local_bounds: &Bounds) -> Bounds {
    let margin = DVec3::splat(0.5 * local_bounds.diagonal());
    Bounds {
        min: local_bounds.min - margin,
        max: local_bounds.max + margin,
    }
}

/// A segment's cut part in voxel coordinates of member `k`'s frame: all that
/// its column look-ups need.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Mapped {
    pub k: usize,
    pub q0: DVec3,
    pub q1: DVec3,
}

/// Does `delta` have a direction? Not when it is zero, so short that its
/// square underflows, or not finite (possible only for callers that build a
/// [`LocalSegment`] themselves, never through [`Segment::to_local`]).
#[inline]
fn has_direction(delta: DVec3) -> bool {
    let length = delta.length_squared();
    length > 0.0 && length.is_finite()
}

/// The paper's query: the column under the midpoint, between the trimmed ends.
fn midpoint<C: Columns>(frame: &Frame, columns: &C, q0: DVec3, q1: DVec3, tolerance: f64) -> bool {
    let (za, zb) = (q0.z.min(q1.z) + tolerance, q0.z.max(q1.z) - tolerance);
    let mid = (q0 + q1) * 0.5;
    let Some((i, j)) = pixel(frame, mid.x, mid.y) else {
        return false;
    };
    slice_range(za, zb, frame.slices).is_some_and(|(s1, s2)| columns.occluded(i, j, s1, s2))
}

/// Every column the segment crosses, each over the slices it spans there.
fn traced<C: Columns>(frame: &Frame, columns: &C, q0: DVec3, q1: DVec3, tolerance: f64) -> bool {
    let delta = q1 - q0;
    let trim = if tolerance > 0.0 {
        tolerance / delta.z.abs()
    } else {
        0.0
    };
    let Some((start, end)) = clip_to_image(frame, q0, delta, trim, 1.0 - trim) else {
        return false;
    };
    // Walk the clipped piece, parameterised afresh over [0, 1]: a parameter of
    // the whole segment could not resolve one pixel of a very long segment.
    let a = q0 + delta * start;
    let piece = delta * (end - start);
    let mut walk = PixelWalk::new(a, piece, frame);
    let cells = std::iter::from_fn(|| walk.next(frame)).filter_map(|(i, j, t0, t1)| {
        let (z0, z1) = (a.z + piece.z * t0, a.z + piece.z * t1);
        slice_range(z0.min(z1), z0.max(z1), frame.slices).map(|(s1, s2)| (i, j, s1, s2))
    });
    columns.any_occluded(cells)
}

/// The pixel containing image point (x, y), if it is inside the frame.
#[inline]
fn pixel(frame: &Frame, x: f64, y: f64) -> Option<(u32, u32)> {
    let inside = x >= 0.0 && y >= 0.0 && x < f64::from(frame.nu) && y < f64::from(frame.nv);
    inside.then_some((x as u32, y as u32))
}

/// Slices `s1..=s2` covering depths [za, zb], clipped to the frame; `None` if empty.
#[inline]
fn slice_range(za: f64, zb: f64, slices: u32) -> Option<(u32, u32)> {
    let top = f64::from(slices);
    let overlaps = za <= zb && zb >= 0.0 && za < top; // false for NaN depths too
    if !overlaps {
        return None;
    }
    let s1 = za.max(0.0) as u32;
    let s2 = (zb.min(top - 0.5) as u32).min(slices - 1);
    Some((s1, s2))
}

/// Clip the parameter range [t0, t1] of `q0 + delta·t` to the frame's box
/// (Liang–Barsky); `None` when nothing is left.
fn clip_to_image(frame: &Frame, q0: DVec3, delta: DVec3, t0: f64, t1: f64) -> Option<(f64, f64)> {
    let size = DVec3::new(
        f64::from(frame.nu),
        f64::from(frame.nv),
        f64::from(frame.slices),
    );
    let inside = |p: DVec3| p.cmpge(DVec3::ZERO).all() && p.cmple(size).all();
    if inside(q0) && inside(q0 + delta) {
        // The common case, without six divisions: on every axis, one exit
        // parameter is ≤ 0 and the other ≥ 1 (up to an ulp, which the walk's
        // own frame test absorbs), so [t0, t1] is left as it is.
        return (t0 <= t1).then_some((t0, t1));
    }
    let (mut lo, mut hi) = (t0, t1);
    for axis in 0..3 {
        let (p, d, n) = (q0[axis], delta[axis], size[axis]);
        if d == 0.0 {
            if p < 0.0 || p > n {
                return None;
            }
            continue;
        }
        let (a, b) = ((0.0 - p) / d, (n - p) / d);
        lo = lo.max(a.min(b));
        hi = hi.min(a.max(b));
    }
    (lo <= hi).then_some((lo, hi))
}

/// A 2D grid walk (Amanatides–Woo) over the pixels that `start + dir·t`,
/// t ∈ [0, 1], crosses.
struct PixelWalk {
    cell: [i64; 2],
    step: [i64; 2],
    /// Parameter at which the walk crosses the next boundary on each axis.
    next: [f64; 2],
    /// Parameter per pixel on each axis.
    delta: [f64; 2],
    t: f64,
    /// Cells left before the walk must have left the frame (guards against rounding).
    budget: u32,
}

impl PixelWalk {
    fn new(start: DVec3, dir: DVec3, frame: &Frame) -> Self {
        let mut walk = Self {
            cell: [0; 2],
            step: [0; 2],
            next: [f64::INFINITY; 2],
            delta: [f64::INFINITY; 2],
            t: 0.0,
            budget: frame.nu + frame.nv + 2,
        };
        for axis in 0..2 {
            let (p, d) = (start[axis], dir[axis]);
            walk.cell[axis] = p.floor() as i64;
            if d != 0.0 {
                let boundary = if d > 0.0 { p.floor() + 1.0 } else { p.floor() };
                walk.step[axis] = d.signum() as i64;
                walk.delta[axis] = 1.0 / d.abs();
                walk.next[axis] = (boundary - p) / d;
            }
        }
        walk
    }

    /// The next pixel inside the frame and the parameter range spent in it.
    fn next(&mut self, frame: &Frame) -> Option<(u32, u32, f64, f64)> {
        while self.t <= 1.0 && self.budget > 0 {
            self.budget -= 1;
            let axis = usize::from(self.next[1] < self.next[0]);
            let exit = self.next[axis].min(1.0);
            let (enter, cell) = (self.t, self.cell);
            self.t = if exit >= 1.0 { f64::INFINITY } else { exit };
            self.cell[axis] += self.step[axis];
            self.next[axis] += self.delta[axis];
            let inside = cell[0] >= 0
                && cell[1] >= 0
                && cell[0] < i64::from(frame.nu)
                && cell[1] < i64::from(frame.nv);
            if inside {
                return Some((cell[0] as u32, cell[1] as u32, enter, exit));
            }
        }
        None
    }
}
