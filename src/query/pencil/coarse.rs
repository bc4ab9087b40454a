//! Pencils answered by coarse rays ([`Method::Coarse`]).
//!
//! A pencil is the set of segments joining its two ends; its visibility is
//! the share of those segments (uniform by area on both ends) that are free.
//! Each end is cut into triangles (a polygon into its fan, a disk into the
//! regular octagon of the same area), so a *sub-pencil* — a piece of one end against
//! a piece of the other — is the convex bundle of segments between two
//! triangles (or a point). Its segments at parameter t lie in the box
//! `(1 − t)·box(from) + t·box(to)` of a direction frame, so a run of t maps
//! to one [coarse ray](crate::query::coarse) of that frame (pieces grow with
//! the bundle's footprint, each about twice as wide as the last).
//!
//! A sub-pencil is answered in the frame of the direction nearest to its
//! axis: **free** when every one of its coarse rays is free (every segment
//! passes through free voxels only), **blocked** when one of them is blocked
//! (every column across the bundle is occupied within a window so short that
//! no segment leaves its column there), and otherwise split in four (the end
//! with the longer edge) until it stands for at most [`LEAF_SEGMENTS`] of the
//! budget's S segments. Such a leaf draws that many segments (Sobol points on
//! its two pieces) and answers them one by one, as [`Method::Samples`] would.
//! A sub-pencil is tested only where a verdict is expected to pay: where
//! the share of the pencil's verdicts at its level that decided (Laplace's rule),
//! times the segments it stands for, exceeds a verdict's cost in segments
//! ([`VERDICT_SEGMENTS`]). An untested one is a leaf, whatever its size, so
//! in clutter a pencil is mostly sampled and open scenes keep their verdicts.
//! A child's segments are some of its parent's at the same t, so it tests
//! only the run of t where its parent's coarse rays were not free (a leaf's
//! segments are still answered whole: answered over that run alone, they
//! were measured faster but less accurate on Sponza).
//!
//! **Surfaces.** An end on a surface (a point with a normal, a polygon, a
//! disk) lies in voxels of that surface, which would make every coarse ray
//! next to it mixed, or blocked: a surface would shadow its own pencils.
//! So within a zone of 2 · max(tolerance, √3) voxel edges of such an end
//! (coarse rays are cut where it ends; where the zones of both ends
//! overlap, both surfaces are left out), the voxels with no corner more
//! than max(tolerance, √3) voxel edges in front of its tangent plane do not
//! count ([`verdict_near`](crate::query::coarse::Pyramid::verdict_near)), and
//! a box wider than its column reads is then never blocked (its blocks
//! cannot leave voxels out). √3 edges, a voxel's diagonal, is as far as the
//! surface's own voxels reach. Segments trim the tolerance along themselves
//! instead, so the two may differ: for an occluder hugging the surface
//! within the zone, and below a tolerance of √3, where segments see their
//! surface's own voxels.
//!
//! **Modes.** In approximate mode a leaf's segments are answered as
//! segments are in that mode ([`Hybrid`]: proven, ends exact, the rest
//! guessed), with their classes, and the runner-up grid is asked only
//! about the guessed ones; the coarse rays still decide from the guess
//! columns, so certified mode, which promises the exact reference's answer
//! on the pencil's samples, refuses coarse pencils.
//!
//! **Budgets.** S is the budget's sample count, or a tolerance budget's
//! maximum: refinement is by the sample budget alone, and a tolerance
//! budget reports whether the final interval met it.
//!
//! **Error.** Free and blocked sub-pencils carry no sampling error; the leaves
//! are strata of a stratified sample, each with its own variance (the
//! Bernoulli variance of its draws; ¼ for a single draw), so the standard
//! error is theirs alone and the interval uses the normal quantile. The
//! `confidence` is the share of the pencil that coarse rays decided; the
//! discretization term is measured on the leaves' segments only (every
//! [`COMPARED_EVERY`]th of them answered in the runner-up direction's grid
//! too, as samples are), the part of the pencil that runs near geometry.
//! The unoccluded form factor is the one [`Method::Samples`] finds (the kernel
//! needs no look-ups); the visible share of it comes from the sub-pencils'
//! centres (a midpoint rule), its error from the visibility's.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::form_factor;
use super::shape::Region;
use super::{
    Budget, COMPARED_EVERY, FormFactors, Pencil, PencilAnswer, SegmentAnswer, Stop, approximate,
    in_mode, scramble_seed, unanimous_reach,
};
use crate::encoding::Columns;
use crate::frame::Frame;
use crate::query::coarse::{CoarseRay, Pyramids, Verdict};
use crate::query::{Checkpoint, ClassCounts, Hybrid, Index, LocalSegment};

/// How a pencil is answered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// S sampled segments, each answered alone (the default: the most
    /// accurate).
    #[default]
    Samples,
    /// Coarse rays decide what they can; sampled leaves answer the rest.
    Coarse,
    /// One line per direction cell through which one end sees the other,
    /// at most S, each one column look-up (`snap.rs`): up to 2× faster
    /// than samples, a little less accurate; in approximate mode, up to 2×
    /// faster than samples in it, nearly as accurate.
    Snapped,
}

impl Method {
    /// The name on the wire and in the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Self::Samples => "samples",
            Self::Coarse => "coarse",
            Self::Snapped => "snapped",
        }
    }
}

/// What answering by coarse rays (or snapped lines) did, beside the answer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct CoarseReport {
    /// Share of the pencil that coarse rays decided (free or blocked), in
    /// [0, 1]; snapped: 1 where its lines agreed and answered it, 0 where
    /// they differed and its samples did.
    pub confidence: f64,
    /// Sub-pencils tested with coarse rays; snapped: its lines.
    pub sub_pencils: u32,
    /// Deepest refinement level reached (0: the whole pencil; snapped: 1
    /// where its samples answered it).
    pub levels: u32,
}

/// A mixed sub-pencil standing for more than this many of the budget's
/// segments is split in four (its children tested where [`Odds`] expects a
/// verdict to pay), one standing for fewer is a leaf: at 2, children of a
/// single segment drew more than their share, and area pencils took 1.47×
/// the instructions (callgrind, breakfast room, S = 64) for the same error
/// (`docs/notes/pencils.md`, "Fewer verdicts").
pub const LEAF_SEGMENTS: f64 = 4.0;

/// What a verdict must be expected to spare, in segments of a leaf
/// (callgrind, breakfast room, S = 64: ~10 k instructions a verdict,
/// 2–3 k a leaf's segment). At 3 point pencils took 3% fewer
/// instructions, but a half-wall at S = 1024 was left to samples whole on
/// its open side (`coarse_rays_see_a_wall_and_a_wall_edge`): sub-pencils
/// of 8 segments stopped being tested after one mixed verdict at their
/// level. At 4 they were never tested, and it took 16% more
/// (`docs/notes/pencils.md`, "The threshold landed is 2, not 3").
const VERDICT_SEGMENTS: f64 = 2.0;

/// Normal 97.5% quantile: the leaves are many strata, not 8 replicates.
const Z_975: f64 = 1.959_964;

/// Boxes within this many times max(tolerance, [`OWN_VOXEL`]) voxel edges
/// of an end on a surface leave out the surface's own voxels.
const NEAR_ZONE: f64 = 2.0;

/// The least margin, in voxel edges, by which the voxels of an end's
/// surface are left out: √3, the diagonal of a voxel over its longest edge
/// (no corner of a voxel that a plane meets lies farther from it).
const OWN_VOXEL: f64 = 1.732_050_807_568_877_2;

/// Sub-pencils tested between two checkpoints.
const CHECK_EVERY: u32 = 256;

/// One end of a sub-pencil: a triangle, or a point (three equal corners).
#[derive(Clone, Copy, Debug)]
struct Piece {
    corners: [DVec3; 3],
}

impl Piece {
    fn point(p: DVec3) -> Self {
        Self { corners: [p; 3] }
    }

    /// Longest edge (0 for a point).
    fn size(&self) -> f64 {
        let [a, b, c] = self.corners;
        (a - b).length().max((b - c).length()).max((c - a).length())
    }

    fn centre(&self) -> DVec3 {
        self.corners.iter().sum::<DVec3>() / 3.0
    }

    /// The four halves-by-edge (equal areas).
    fn split(&self) -> [Piece; 4] {
        let [a, b, c] = self.corners;
        let (ab, bc, ca) = ((a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5);
        [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]].map(|corners| Piece { corners })
    }

    /// The point at unit-square `u`, uniform by area.
    fn sample(&self, u: [f64; 2]) -> DVec3 {
        let [a, b, c] = self.corners;
        let s = u[0].sqrt();
        a * (1.0 - s) + b * (s * (1.0 - u[1])) + c * (s * u[1])
    }
}

/// A region's corners: a point, a polygon's vertices, or for a disk the
/// regular octagon of the same area.
fn outline(region: &Region) -> Vec<DVec3> {
    const SIDES: f64 = 8.0;
    let same_area =
        (std::f64::consts::PI / (0.5 * SIDES * (std::f64::consts::TAU / SIDES).sin())).sqrt();
    region.outline_with(SIDES as u32, same_area)
}

/// A region's outline as pieces (a point, or the fan of triangles from its
/// first corner) with their shares of its area.
fn pieces(outline: &[DVec3]) -> Vec<(Piece, f64)> {
    let v0 = outline[0];
    if outline.len() < 3 {
        return vec![(Piece::point(v0), 1.0)];
    }
    let area = |k: usize| (outline[k] - v0).cross(outline[k + 1] - v0).length();
    let total: f64 = (1..outline.len() - 1).map(area).sum();
    if total.is_nan() || total <= 0.0 {
        // Too small for its corners to differ (a disk of radius 1e-20 far
        // from the origin): a point, as every segment from it sees it.
        return vec![(Piece::point(v0), 1.0)];
    }
    (1..outline.len() - 1)
        .map(|k| {
            let corners = [v0, outline[k], outline[k + 1]];
            (Piece { corners }, area(k) / total)
        })
        .collect()
}

/// A sub-pencil: a piece of each end, and its share of the pencil.
#[derive(Clone, Copy, Debug)]
struct Node {
    from: Piece,
    to: Piece,
    weight: f64,
    level: u32,
    /// The parameters t (from `from` to `to`) of its segments not yet
    /// proven free: its parent's coarse rays over the rest were free, and
    /// its segments are some of its parent's, at the same t.
    open: Span,
}

/// A range [t0, t1] of segment parameters; empty when t0 > t1.
type Span = [f64; 2];

/// Every parameter.
const WHOLE: Span = [0.0, 1.0];

fn overlaps(a: Span, b: Span) -> bool {
    a[0] <= b[1] && b[0] <= a[1]
}

fn hull(a: Span, b: Span) -> Span {
    [a[0].min(b[0]), a[1].max(b[1])]
}

/// How often this pencil's tested sub-pencils were decided, level by
/// level (a sub-pencil's chance of being decided grows as it narrows), so
/// that a sub-pencil is tested only where that is expected to pay: in
/// clutter (Sponza's disks, 7% decided) most verdicts cost more than the
/// segments they spare.
#[derive(Default)]
struct Odds {
    /// Per level (the deepest counting for all below): verdicts, and of
    /// them, those decided.
    tested: [u32; ODDS_LEVELS],
    decided: [u32; ODDS_LEVELS],
}

/// Levels with odds of their own.
const ODDS_LEVELS: usize = 8;

impl Odds {
    fn record(&mut self, level: u32, verdict: Verdict) {
        let l = (level as usize).min(ODDS_LEVELS - 1);
        self.tested[l] += 1;
        self.decided[l] += u32::from(verdict != Verdict::Mixed);
    }

    /// Whether a sub-pencil at `level` standing for `segments` of the
    /// budget is worth a verdict: decided as often as the pencil's others
    /// at its level so far (Laplace's rule of succession), it spares its
    /// segments.
    fn worth_testing(&self, level: u32, segments: f64) -> bool {
        let l = (level as usize).min(ODDS_LEVELS - 1);
        let decided = f64::from(self.decided[l] + 1) / f64::from(self.tested[l] + 2);
        decided * segments > VERDICT_SEGMENTS
    }
}

/// Running sums of an estimate by coarse rays.
#[derive(Default)]
struct Tally {
    /// Σ weight over the answered sub-pencils (1 but for rounding).
    weight: f64,
    visibility: f64,
    variance: f64,
    decided: f64,
    /// Σ weight over the leaves.
    leaf_weight: f64,
    /// Over the leaf segments compared in the runner-up grid: Σ of their
    /// weights (a leaf's weight over its draws), and of those weights
    /// times the change in their answer.
    compared_weight: f64,
    compared_changed: f64,
    segments: u32,
    sub_pencils: u32,
    levels: u32,
    leaves: u32,
    /// In a mode, the classes of the leaves' segments.
    classes: Option<ClassCounts>,
    /// Σ weight · kernel at the sub-pencils' centres, and weighted by visibility.
    kernel: f64,
    weighted_kernel: f64,
}

impl Tally {
    /// The discretization term: the leaves' share of the pencil times the
    /// share of their compared weight whose answer changed in the
    /// runner-up grid (a ratio estimate of Σ weight · change over every
    /// leaf segment).
    fn discretization(&self) -> f64 {
        match self.compared_weight > 0.0 {
            true => self.leaf_weight * self.compared_changed / self.compared_weight,
            false => 0.0,
        }
    }
}

/// Pencils of one index, answered by coarse rays.
pub struct CoarseAnswerer<'a, C> {
    index: &'a Index<C>,
    pyramids: &'a Pyramids,
    /// Endpoint tolerance, voxel edges.
    tolerance: f64,
}

impl<'a, C: Columns> CoarseAnswerer<'a, C> {
    /// `pyramids` must be the index's ([`Pyramids::build`]).
    pub fn new(index: &'a Index<C>, pyramids: &'a Pyramids, tolerance: f64) -> Self {
        assert_eq!(
            index.frames.len(),
            pyramids.frames.len(),
            "another index's pyramids"
        );
        Self {
            index,
            pyramids,
            tolerance,
        }
    }

    /// The pencil's answer, passing `checkpoint` every 256 sub-pencils:
    /// its leaves' segments answered from the columns alone, or in
    /// `mode`'s (which must answer from this index).
    pub fn estimate_until<K: Checkpoint>(
        &self,
        pencil: &Pencil,
        mode: Option<&Hybrid<'_, C>>,
        checkpoint: &K,
    ) -> Result<PencilAnswer, K::Stopped> {
        match mode {
            Some(hybrid) => {
                assert!(
                    std::ptr::eq(hybrid.index, self.index),
                    "another index's mode"
                );
                self.estimate_by(pencil, &in_mode(hybrid), true, checkpoint)
            }
            None => {
                let sampled = approximate(self.index, pencil, self.tolerance);
                self.estimate_by(pencil, &sampled, false, checkpoint)
            }
        }
    }

    /// [`estimate_until`](Self::estimate_until) with each leaf segment
    /// answered by `sampled` (with its class: counted when `in_mode`).
    fn estimate_by<K: Checkpoint>(
        &self,
        pencil: &Pencil,
        sampled: &impl Fn(&LocalSegment, bool) -> SegmentAnswer,
        in_mode: bool,
        checkpoint: &K,
    ) -> Result<PencilAnswer, K::Stopped> {
        let budget = f64::from(pencil.budget.max_segments());
        let normals = (pencil.from.normal(), pencil.to.normal());
        let surfaces = [surface(&pencil.from), surface(&pencil.to)];
        let outlines = [outline(&pencil.from), outline(&pencil.to)];
        let (from_pieces, to_pieces) = (pieces(&outlines[0]), pieces(&outlines[1]));
        // Level 0 is the whole pencil, tested first when it is more than one piece.
        let level = u32::from(from_pieces.len() * to_pieces.len() > 1);
        let mut stack: Vec<Node> = from_pieces
            .into_iter()
            .flat_map(|(from, a)| {
                to_pieces.iter().map(move |&(to, b)| Node {
                    from,
                    to,
                    weight: a * b,
                    level,
                    open: WHOLE,
                })
            })
            .collect();
        let mut tally = Tally {
            classes: in_mode.then(ClassCounts::default),
            ..Tally::default()
        };
        let mut odds = Odds::default();
        // The whole pencil first: when it is decided, so is every piece.
        let whole = match stack.len() {
            1 => None,
            _ => {
                tally.sub_pencils += 1;
                let (verdict, open) = self.verdict(&outlines[0], &outlines[1], &surfaces, WHOLE);
                odds.record(0, verdict);
                stack.iter_mut().for_each(|node| node.open = open);
                Some(verdict).filter(|&v| v != Verdict::Mixed)
            }
        };
        while let Some(node) = stack.pop() {
            if tally.sub_pencils.is_multiple_of(CHECK_EVERY) {
                checkpoint.check()?;
            }
            let points = node.from.size() == 0.0 && node.to.size() == 0.0;
            let segments = node.weight * budget;
            // An untested sub-pencil is a leaf, whatever its size.
            let tested = whole.is_none() && !points && odds.worth_testing(node.level, segments);
            let (verdict, open) = match whole {
                Some(decided) => (decided, node.open),
                None if tested => {
                    tally.sub_pencils += 1;
                    tally.levels = tally.levels.max(node.level);
                    let (from, to) = (&node.from.corners, &node.to.corners);
                    let (verdict, open) = self.verdict(from, to, &surfaces, node.open);
                    odds.record(node.level, verdict);
                    (verdict, open)
                }
                None => (Verdict::Mixed, node.open),
            };
            let visible = match verdict {
                Verdict::Free => 1.0,
                Verdict::Blocked => 0.0,
                Verdict::Mixed if tested && segments > LEAF_SEGMENTS => {
                    stack.extend(split(&node, open));
                    continue;
                }
                Verdict::Mixed => {
                    let draws = if points { 1.0 } else { segments.floor() };
                    let leaf = self.leaf(
                        &node,
                        draws.max(1.0) as u32,
                        pencil.seed,
                        sampled,
                        &mut tally,
                    );
                    tally.leaves += 1;
                    leaf
                }
            };
            if verdict != Verdict::Mixed {
                tally.decided += node.weight;
            }
            tally.weight += node.weight;
            tally.visibility += node.weight * visible;
            if let (Some(nx), Some(ny)) = normals {
                let k =
                    node.weight * form_factor::kernel(node.from.centre(), nx, node.to.centre(), ny);
                tally.kernel += k;
                tally.weighted_kernel += k * visible;
            }
        }
        Ok(answer(pencil, &tally))
    }

    /// Draw `draws` segments between the node's pieces and answer each;
    /// the node's mean visibility.
    fn leaf(
        &self,
        node: &Node,
        draws: u32,
        seed: u32,
        sampled: &impl Fn(&LocalSegment, bool) -> SegmentAnswer,
        tally: &mut Tally,
    ) -> f64 {
        let scramble = scramble_seed(seed, tally.leaves);
        let draw_weight = node.weight / f64::from(draws);
        let mut sum = 0.0;
        for i in 0..draws {
            let [a, b, c, d] = sobol_burley::sample_4d(i, 0, scramble).map(f64::from);
            let seg = LocalSegment {
                p0: node.from.sample([a, b]),
                p1: node.to.sample([c, d]),
            };
            // Every COMPARED_EVERY-th segment of the pencil's leaves, as samples.
            let compared = (tally.segments + i).is_multiple_of(COMPARED_EVERY);
            let reply = sampled(&seg, compared);
            if let (Some(class), Some(counts)) = (reply.class, &mut tally.classes) {
                counts.add(class);
            }
            sum += reply.visibility;
            if compared {
                tally.compared_weight += draw_weight;
                tally.compared_changed +=
                    draw_weight * (reply.visibility - reply.alternative).abs();
            }
        }
        let n = f64::from(draws);
        let mean = sum / n;
        // A leaf whose samples all agree has no spread, yet its visibility
        // is not known to be 0 or 1: its variance is that of the binomial
        // interval of `draws` equal outcomes ([`super::interval`]).
        let spread = match draws {
            1 => 0.25,
            _ if sum == 0.0 || sum == n => (unanimous_reach(draws) / Z_975).powi(2),
            _ => mean * (1.0 - mean) / (n - 1.0),
        };
        tally.variance += node.weight * node.weight * spread;
        tally.leaf_weight += node.weight;
        tally.segments += draws;
        mean
    }

    /// The node's coarse rays in the frame nearest to its axis; the boxes
    /// near an end on a `surface` do not count the voxels it fills.
    fn verdict(
        &self,
        from: &[DVec3],
        to: &[DVec3],
        surfaces: &[Option<Surface>; 2],
        open: Span,
    ) -> (Verdict, Span) {
        let mixed = (Verdict::Mixed, open);
        let centre = |points: &[DVec3]| points.iter().sum::<DVec3>() / points.len() as f64;
        let axis = centre(to) - centre(from);
        if !(axis.length_squared() > 0.0 && axis.is_finite()) {
            return mixed;
        }
        let k = self.index.directions.nearest(axis);
        let frame = &self.index.frames[k];
        let (a, b) = (Corners::mapped(from, frame), Corners::mapped(to, frame));
        let (a_all, b_all) = (a.all(), b.all());
        let depths = a_all
            .iter()
            .flat_map(|p| b_all.iter().map(move |q| q.z - p.z));
        let (near, far) = depths.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), dz| {
            (lo.min(dz), hi.max(dz))
        });
        let tolerance = frame.slices_per_edge() * self.tolerance;
        // Every segment must run the same way along the frame, longer than both trims.
        let shortest = if near > 0.0 { near } else { -far };
        let long_enough = shortest > 2.0 * tolerance; // false for NaN too
        if !long_enough {
            return mixed;
        }
        let slope = a_all
            .iter()
            .flat_map(|p| b_all.iter().map(move |q| *q - *p))
            .map(|d| d.x.abs().max(d.y.abs()) / d.z.abs())
            .fold(0.0, f64::max);
        let window_slices = (1.0 / slope).min(f64::from(u32::MAX)) as u32;
        // The surface's own voxels reach up to a voxel's diagonal in front
        // of it, whatever the tolerance: below that, they blocked the
        // pencils leaving it, with certainty (a fully visible pencil
        // answered 0 at tolerance 0.5).
        let own = self.tolerance.max(OWN_VOXEL);
        let margin = own * frame.voxel.max_element();
        let centres = [centre(from), centre(to)].map(|c| frame.to_voxel(c));
        let mut planes =
            [0, 1].map(|e| surfaces[e].and_then(|s| s.plane(frame, centres[1 - e], margin)));
        // Pieces grow from the smaller end.
        let (mut smaller, mut larger) = (a.bounds(), b.bounds());
        let swapped = lateral(larger) < lateral(smaller);
        if swapped {
            std::mem::swap(&mut smaller, &mut larger);
            planes.swap(0, 1);
        }
        let trim = tolerance / shortest;
        let near = NEAR_ZONE * own * frame.slices_per_edge() / shortest;
        let bundle = Bundle {
            from: smaller,
            to: larger,
        };
        let (pyramid, columns) = (&self.pyramids.frames[k], &self.index.columns[k]);
        let (mut all_free, mut untested): (bool, Span) = (true, [1.0, 0.0]);
        // Cut where the near zones end, so that no box that leaves a
        // surface's voxels out reaches beyond its zone.
        let first_cut = near.min(1.0 - trim);
        let second_cut = (1.0 - near).clamp(first_cut, 1.0 - trim);
        let rays = (bundle.coarse_rays(trim, first_cut))
            .chain(bundle.coarse_rays(first_cut, second_cut))
            .chain(bundle.coarse_rays(second_cut, 1.0 - trim));
        for (t, ray) in rays {
            let span = if swapped { [1.0 - t[1], 1.0 - t[0]] } else { t };
            if !overlaps(span, open) {
                continue; // proven free by the parent
            }
            // The surfaces whose near zone the box lies in (both, where the
            // zones overlap: then each leaves its own voxels out).
            let zone = [t[0] < near, t[1] > 1.0 - near];
            let near_planes = [0, 1].map(|e| planes[e].as_ref().filter(|_| zone[e]));
            let near_surface = near_planes.iter().any(Option::is_some);
            let verdict = match near_surface {
                true => pyramid.verdict_near(columns, &ray, window_slices, |i, j| {
                    Plane::counted_by_all(&near_planes, i, j)
                }),
                false => pyramid.verdict(columns, &ray, window_slices),
            };
            match verdict {
                Verdict::Blocked => return (Verdict::Blocked, open),
                Verdict::Mixed => all_free = false,
                Verdict::Free => {}
            }
            // Free but for a surface's voxels is not proof enough for the
            // segments of a child or a leaf: they look again.
            if verdict == Verdict::Mixed || near_surface {
                untested = hull(untested, span);
            }
        }
        match all_free {
            true => (Verdict::Free, untested),
            false => (Verdict::Mixed, untested),
        }
    }
}

/// The node's four children, the end with the longer edge split; `open`
/// where their parent's coarse rays were not free.
fn split(node: &Node, open: Span) -> [Node; 4] {
    let level = node.level + 1;
    let weight = node.weight / 4.0;
    if node.from.size() >= node.to.size() {
        node.from.split().map(|from| Node {
            from,
            weight,
            level,
            open,
            ..*node
        })
    } else {
        node.to.split().map(|to| Node {
            to,
            weight,
            level,
            open,
            ..*node
        })
    }
}

/// A pencil end's surface: a point of it and its unit normal (local).
#[derive(Clone, Copy, Debug)]
struct Surface {
    point: DVec3,
    normal: DVec3,
}

/// The surface a region lies on, if its normal is known.
fn surface(region: &Region) -> Option<Surface> {
    let point = match region {
        Region::Point { position, .. } => *position,
        Region::Polygon { vertices, .. } => vertices[0],
        Region::Disk { centre, .. } => *centre,
    };
    region.normal().map(|normal| Surface { point, normal })
}

/// A surface's plane in a frame's voxel coordinates: `m·q − offset` is
/// the signed distance of voxel point q from it (local units), positive on
/// the side the pencil leaves to, less the margin: voxels with no corner
/// more than the margin in front of the plane are the surface's own.
struct Plane {
    m: DVec3,
    offset: f64,
}

impl Surface {
    /// The plane in `frame`, facing `towards` (voxel coordinates); `None`
    /// when that point is on the plane.
    fn plane(&self, frame: &Frame, towards: DVec3, margin: f64) -> Option<Plane> {
        let n = self.normal;
        let m = DVec3::new(n.dot(frame.u), n.dot(frame.v), n.dot(frame.w)) * frame.voxel;
        let offset = m.dot(frame.to_voxel(self.point));
        let sign = match m.dot(towards) - offset {
            d if d > 0.0 => 1.0,
            d if d < 0.0 => -1.0,
            _ => return None,
        };
        Some(Plane {
            m: m * sign,
            offset: offset * sign + margin,
        })
    }
}

impl Plane {
    /// The slices of column (i, j) that every one of `planes` counts.
    fn counted_by_all(planes: &[Option<&Plane>; 2], i: u32, j: u32) -> [i64; 2] {
        (planes.iter().flatten()).fold([i64::MIN, i64::MAX], |[lo, hi], plane| {
            let [a, b] = plane.counted(i, j);
            [lo.max(a), hi.min(b)]
        })
    }

    /// The slices of column (i, j) whose voxels reach in front of the plane
    /// by more than the margin.
    fn counted(&self, i: u32, j: u32) -> [i64; 2] {
        let m = self.m;
        let lateral = m.x * f64::from(i) + m.x.max(0.0) + m.y * f64::from(j) + m.y.max(0.0);
        // Voxel s counts when m.z·s > r.
        let r = self.offset - lateral - m.z.max(0.0);
        let clamp = |x: f64| x.clamp(-1e9, 1e9) as i64;
        match m.z {
            z if z > 0.0 => [clamp((r / z).floor()) + 1, i64::MAX],
            z if z < 0.0 => [i64::MIN, clamp((r / z).ceil()) - 1],
            _ if r < 0.0 => [i64::MIN, i64::MAX],
            _ => [1, 0],
        }
    }
}

/// Lowest and highest corner of points, in voxel coordinates.
type Bounds = [DVec3; 2];

/// Most corners of a pencil end: a polygon's.
const MAX_CORNERS: usize = super::shape::MAX_VERTICES;

/// An end's corners in a frame's voxel coordinates.
struct Corners {
    points: [DVec3; MAX_CORNERS],
    len: usize,
}

impl Corners {
    fn mapped(points: &[DVec3], frame: &Frame) -> Self {
        let mut mapped = [DVec3::ZERO; MAX_CORNERS];
        for (m, p) in mapped.iter_mut().zip(points) {
            *m = frame.to_voxel(*p);
        }
        Self {
            points: mapped,
            len: points.len().min(MAX_CORNERS),
        }
    }

    fn all(&self) -> &[DVec3] {
        &self.points[..self.len]
    }

    fn bounds(&self) -> Bounds {
        let all = self.all();
        let lo = all.iter().fold(DVec3::INFINITY, |m, p| m.min(*p));
        let hi = all.iter().fold(DVec3::NEG_INFINITY, |m, p| m.max(*p));
        [lo, hi]
    }
}

/// The wider side of a box's image.
fn lateral([lo, hi]: Bounds) -> f64 {
    (hi.x - lo.x).max(hi.y - lo.y)
}

/// The segments between two boxes: at parameter t they lie in
/// `(1 − t)·from + t·to`.
struct Bundle {
    from: Bounds,
    to: Bounds,
}

impl Bundle {
    fn at(&self, t: f64) -> Bounds {
        let lerp = |a: DVec3, b: DVec3| a + (b - a) * t;
        [
            lerp(self.from[0], self.to[0]),
            lerp(self.from[1], self.to[1]),
        ]
    }

    /// Coarse rays over t ∈ [t0, t1], each with its piece of t: each piece
    /// at most twice as wide (in pixels) as where it starts, or one pixel.
    fn coarse_rays(&self, t0: f64, t1: f64) -> impl Iterator<Item = ([f64; 2], CoarseRay)> + '_ {
        // Per image axis, how fast the hull of a piece widens with its length.
        let growth = |axis: usize| {
            let high = (self.to[1][axis] - self.from[1][axis]).max(0.0);
            let low = (self.to[0][axis] - self.from[0][axis]).min(0.0);
            high - low
        };
        let rates = [growth(0), growth(1)];
        let mut start = t0;
        std::iter::from_fn(move || {
            if start >= t1 {
                return None;
            }
            let [lo, hi] = self.at(start);
            let widths = [hi.x - lo.x, hi.y - lo.y];
            let limit = (2.0 * widths[0].max(widths[1])).max(1.0);
            let step = (0..2)
                .filter(|&a| rates[a] > 0.0)
                .map(|a| (limit - widths[a]) / rates[a])
                .fold(f64::INFINITY, f64::min);
            let end = (start + step).min(t1);
            let ([a0, a1], [b0, b1]) = (self.at(start), self.at(end));
            let (lo, hi) = (a0.min(b0), a1.max(b1));
            let piece = [start, end];
            start = if end > start { end } else { t1 };
            let cells = |l: f64, h: f64| [l.floor() as i64, h.floor() as i64];
            let ray = CoarseRay {
                i: cells(lo.x, hi.x),
                j: cells(lo.y, hi.y),
                s: cells(lo.z, hi.z),
            };
            Some((piece, ray))
        })
    }
}

/// The answer from the tally.
fn answer(pencil: &Pencil, tally: &Tally) -> PencilAnswer {
    // Shares of the weight answered, so that a pencil all free is exactly 1.
    let share = |x: f64| (x / tally.weight).clamp(0.0, 1.0);
    let visibility = share(tally.visibility);
    let std_error = tally.variance.sqrt();
    let discretization = tally.discretization();
    let ci = |widen: f64| {
        [
            (visibility - Z_975 * std_error - widen).max(0.0),
            (visibility + Z_975 * std_error + widen).min(1.0),
        ]
    };
    PencilAnswer {
        visibility,
        segments: tally.segments,
        std_error,
        ci95: ci(0.0),
        discretization,
        ci95_with_discretization: ci(discretization),
        stop: match pencil.budget {
            Budget::Samples(_) => Stop::Samples,
            Budget::Tolerance { half_width, .. } if Z_975 * std_error <= half_width => {
                Stop::ToleranceMet
            }
            Budget::Tolerance { .. } => Stop::MaxSamples,
        },
        form_factors: form_factors(pencil, tally, std_error),
        coarse: Some(CoarseReport {
            confidence: share(tally.decided),
            sub_pencils: tally.sub_pencils,
            levels: tally.levels,
        }),
        classes: tally.classes,
    }
}

/// Form factors: the unoccluded one as [`Method::Samples`] finds it (the
/// closed form from a point; between areas, the kernel at the budget's
/// Sobol samples, which needs no look-ups), times the share of the kernel
/// that is visible, by the midpoint rule over the sub-pencils. (The
/// unoccluded factor between areas by the midpoint rule was off by 33% for
/// two unit squares one apart, and beyond 1 for squares 0.01 apart.)
fn form_factors(pencil: &Pencil, tally: &Tally, std_error: f64) -> Option<FormFactors> {
    // Form factors need both ends' normals.
    pencil.from.normal().and(pencil.to.normal())?;
    let (unoccluded, unoccluded_std_error) = match pencil.unoccluded_from_point() {
        Some(closed) => (closed, 0.0),
        None => pencil.unoccluded_by_samples(),
    };
    // Where no sub-pencil's centres see each other, the visibility itself.
    let ratio = match tally.kernel > 0.0 {
        true => (tally.weighted_kernel / tally.kernel).clamp(0.0, 1.0),
        false => (tally.visibility / tally.weight).clamp(0.0, 1.0),
    };
    Some(FormFactors {
        unoccluded,
        unoccluded_std_error,
        weighted: unoccluded * ratio,
        weighted_std_error: (ratio * unoccluded_std_error).hypot(unoccluded * std_error),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sub-pencil is tested where its level's verdicts so far make it
    /// expected to spare more segments than a verdict costs.
    #[test]
    fn odds_test_where_a_verdict_is_expected_to_pay() {
        let mut odds = Odds::default();
        // Even odds at first: 8 segments are worth a verdict, 4 are not.
        assert!(odds.worth_testing(2, 8.0));
        assert!(!odds.worth_testing(2, 4.0));
        // Two mixed verdicts: 1/4 · 8 is not above 2 at their level, and
        // no other level has seen them.
        odds.record(2, Verdict::Mixed);
        assert!(odds.worth_testing(2, 8.0));
        odds.record(2, Verdict::Mixed);
        assert!(!odds.worth_testing(2, 8.0));
        assert!(odds.worth_testing(3, 8.0));
        // Decided verdicts win it back: 4/7 · 8 > 2.
        for verdict in [Verdict::Free, Verdict::Blocked, Verdict::Free] {
            odds.record(2, verdict);
        }
        assert!(odds.worth_testing(2, 8.0));
        // The deepest levels share their odds.
        odds.record(ODDS_LEVELS as u32 + 5, Verdict::Mixed);
        odds.record(ODDS_LEVELS as u32, Verdict::Mixed);
        assert!(!odds.worth_testing(ODDS_LEVELS as u32 - 1, 8.0));
    }
}
