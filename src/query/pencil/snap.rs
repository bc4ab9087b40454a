//! Pencils answered along the direction set ([`Method::Snapped`](super::Method::Snapped)).
//!
//! A segment along a member of the direction set runs down a single column
//! of that member's frame: answering it is one column look-up, not a walk
//! across the frame. So a pencil is first answered by one such *line* per
//! direction cell through which one end (the *pivot*) sees the other (the
//! *landing* end): the line of the cell's centre direction, from the pivot
//! to where it meets the landing end's plane. Each line stands for every
//! segment from the pivot within its cell, a ray that is coarse in
//! direction (at most the set's
//! [worst angle](crate::direction::DirectionSet::worst_angle) off).
//!
//! * **Sure or not:** a pencil with at least [`FEWEST_AGREEING`] lines,
//!   all agreeing (all free or all blocked), takes their answer, with the
//!   binomial interval of as many equal draws as lines and no
//!   discretization term. Lines that differ mean a shadow's edge crosses
//!   the pencil, which lines a cell apart would place coarsely; fewer lines
//!   leave room for an occluder to slip between them. Such a pencil is
//!   sampled as drawn ([`Method::Samples`](super::Method::Samples)). The
//!   answer's `coarse` report says which (`confidence` 1 or 0) where the
//!   pencil had lines; one with none carries no report.
//! * **In approximate mode** each line is answered as a segment is in that
//!   mode (proven where the archive proves it, its ends exact, the rest
//!   guessed), and an answer by lines reports their classes; pencils the
//!   lines leave are sampled in the mode. Certified mode refuses lines: a
//!   line stands for its whole cell, so the answer would not be the exact
//!   reference's on the pencil's samples.
//! * **Pivot:** the end that is a point (it has no plane to land on), else
//!   the start; both ends points (one segment), or a pivot in the landing
//!   plane, and the pencil has no lines.
//! * **Cells:** those whose centre line from the pivot's centre lands on
//!   the other end ([`DirectionSet::cells_in_cone`], then a hit test). A
//!   pivot with an area sends each line from its own stratified point
//!   (Sobol, by the line's place); one that then misses the landing end is
//!   dropped.
//! * **Budget:** at most the budget's S lines: where the end is seen
//!   through more cells, the cells are thinned by a stride in both axes
//!   before they are tested, then cut to S by a hash of their index.
//! * **Form factors:** those samples find unoccluded (the closed form from
//!   a point, else the kernel at the budget's samples), times the
//!   visibility.

use glam::DVec3;

use super::shape::Region;
use super::{FormFactors, Pencil, PencilAnswer, Stop};
use crate::direction::DirectionSet;
use crate::encoding::Columns;
use crate::query::{Answerer, Checkpoint, ClassCounts, Discrete, Flags, Hybrid, LocalSegment};

/// Fewest lines whose agreement answers a pencil: the 2 × 2 cells around
/// a direction. A light seen through fewer cells is small enough for an
/// occluder to slip between their centres (measured: on the renderer
/// example's soft shadows, mean error 0.051 when one line sufficed, 0.021
/// with four, samples' 0.0195).
pub(super) const FEWEST_AGREEING: usize = 4;

/// A pencil's lines, one per direction cell through which its pivot sees
/// the other end.
#[derive(Clone, Debug)]
pub(super) struct CellLines {
    /// One segment per line, from `from` to `to`.
    pub(super) segments: Vec<LocalSegment>,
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
        let lines = centre_lines(directions, apex, landing, plane, most)?;
        let scramble = super::scramble_seed(pencil.seed, 0);
        let segments: Vec<LocalSegment> = (lines.iter().enumerate())
            .filter_map(|(m, &(line, hit))| {
                let (start, hit) = match pivot {
                    Region::Point { .. } => (apex, hit),
                    _ => {
                        let [a, b, ..] = sobol_burley::sample_4d(m as u32, 0, scramble);
                        let start = pivot.sample([a, b].map(f64::from));
                        let (t, hit) = landing_on(plane, start, line)?;
                        (t > 0.0 && landing.contains(hit)).then_some((start, hit))?
                    }
                };
                Some(match reversed {
                    false => LocalSegment { p0: start, p1: hit },
                    true => LocalSegment { p0: hit, p1: start },
                })
            })
            .collect();
        (segments.len() >= FEWEST_AGREEING).then_some(Self { segments })
    }

    /// The pencil's answer where all its lines agree, `visible` or not:
    /// that visibility, with the binomial interval of as many equal draws
    /// as lines, and the form factors samples would find unoccluded.
    pub(super) fn answer(&self, pencil: &Pencil, visible: bool) -> PencilAnswer {
        let visibility = f64::from(u8::from(visible));
        let lines = self.segments.len() as u32;
        let ci = super::interval(visibility, 0.0, lines, 0.0);
        let form_factors = pencil.from.normal().and(pencil.to.normal()).map(|_| {
            let (unoccluded, unoccluded_std_error) = match pencil.unoccluded_from_point() {
                Some(closed) => (closed, 0.0),
                None => pencil.unoccluded_by_samples(),
            };
            FormFactors {
                unoccluded,
                unoccluded_std_error,
                weighted: unoccluded * visibility,
                weighted_std_error: unoccluded_std_error * visibility,
            }
        });
        PencilAnswer {
            visibility,
            segments: lines,
            std_error: 0.0,
            ci95: ci,
            discretization: 0.0,
            ci95_with_discretization: ci,
            stop: Stop::Samples,
            form_factors,
            coarse: None,
            classes: None,
        }
    }
}

/// The lines (pointing from `apex` to the landing end) of the cells whose
/// centre line from `apex` lands on `landing`, whose plane is `plane`, with
/// where they land: at most `most`. `None` when `apex` lies in that plane.
fn centre_lines(
    directions: &DirectionSet,
    apex: DVec3,
    landing: &Region,
    plane: (DVec3, DVec3),
    most: usize,
) -> Option<Vec<(DVec3, DVec3)>> {
    let (point, normal) = plane;
    let height = (point - apex).dot(normal);
    if height == 0.0 || !height.is_finite() {
        return None;
    }
    // Oriented towards the plane.
    let towards = |line: DVec3| line * (height * line.dot(normal)).signum();
    let cone: Vec<DVec3> = landing_outline(landing).iter().map(|&c| c - apex).collect();
    let cells = directions.cells_in_cone(&cone, most);
    let mut lines: Vec<(usize, DVec3, DVec3)> = (cells.into_iter())
        .filter_map(|k| {
            let line = towards(directions.direction(k));
            let (t, hit) = landing_on(plane, apex, line)?;
            (t > 0.0 && landing.contains(hit)).then_some((k, line, hit))
        })
        .collect();
    if lines.len() > most {
        // Every n-th of cells in rows would alias with the rows: a hashed
        // choice spreads over the light.
        lines.sort_unstable_by_key(|&(k, ..)| (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        lines.truncate(most);
    }
    Some(lines.into_iter().map(|(_, l, h)| (l, h)).collect())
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

/// Most lines answered in one batch: their segments, entries and answers
/// (~130 bytes each, 32 MiB) stay a bounded cost however many pencils a
/// request holds.
const BATCH_LINES: usize = 1 << 18;

/// What answers snapped lines: every line of a batch of pencils through
/// the [batch engine](crate::query::engine) together, so that look-ups of
/// one direction run side by side.
pub(super) enum Sampler<'a, C> {
    /// The columns alone, nearest direction, ends trimmed.
    Columns(Discrete<'a, C>),
    /// A mode: proven where the archive can, the rest settled in the mode.
    Mode(&'a Hybrid<'a, C>),
}

/// A batch's answers in the nearest grid.
struct Answered {
    /// Whether each line is occluded.
    occluded: Vec<bool>,
    /// In a mode, each line's walk flags.
    flags: Option<Vec<Flags>>,
}

impl<C: Columns> Sampler<'_, C> {
    /// Each line answered in its nearest grid.
    fn nearest<K: Checkpoint>(
        &self,
        segments: &[LocalSegment],
        checkpoint: &K,
    ) -> Result<Answered, K::Stopped> {
        Ok(match self {
            Self::Columns(discrete) => Answered {
                occluded: discrete.answer_batch_until(segments, checkpoint)?.occluded,
                flags: None,
            },
            Self::Mode(hybrid) => in_nearest(hybrid, segments, checkpoint)?,
        })
    }
}

/// Each line answered in `hybrid`'s mode in its nearest grid.
fn in_nearest<C: Columns, K: Checkpoint>(
    hybrid: &Hybrid<'_, C>,
    segments: &[LocalSegment],
    checkpoint: &K,
) -> Result<Answered, K::Stopped> {
    let flags = hybrid.flags_all(segments, checkpoint)?;
    Ok(Answered {
        occluded: hybrid.resolve_all(segments, &flags, checkpoint)?,
        flags: Some(flags),
    })
}

/// `items` cut into runs whose `size`s sum to at most [`BATCH_LINES`]
/// (at least one item each).
fn batches<T>(items: &[T], size: impl Fn(&T) -> usize) -> Vec<&[T]> {
    let mut runs = Vec::new();
    let mut start = 0;
    while start < items.len() {
        let (mut end, mut total) = (start + 1, size(&items[start]));
        while end < items.len() && total + size(&items[end]) <= BATCH_LINES {
            total += size(&items[end]);
            end += 1;
        }
        runs.push(&items[start..end]);
        start = end;
    }
    runs
}

/// One pencil's lines, answered.
pub(super) struct LineAnswers {
    /// Whether each line is occluded.
    pub(super) occluded: Vec<bool>,
    /// In a mode, the classes of the lines.
    pub(super) classes: Option<ClassCounts>,
}

/// Each line of each pencil's [cells](CellLines), answered by `sampler` in
/// batches of at most [`BATCH_LINES`] lines.
pub(super) fn answer_lines_until<C: Columns, K: Checkpoint>(
    sampler: &Sampler<'_, C>,
    pencils: &[&CellLines],
    checkpoint: &K,
) -> Result<Vec<LineAnswers>, K::Stopped> {
    let mut answers = Vec::with_capacity(pencils.len());
    for batch in batches(pencils, |p| p.segments.len()) {
        let every: Vec<LocalSegment> = (batch.iter())
            .flat_map(|p| p.segments.iter().copied())
            .collect();
        let answered = sampler.nearest(&every, checkpoint)?;
        let mut at = 0;
        for pencil in batch {
            let lines = at..at + pencil.segments.len();
            answers.push(LineAnswers {
                occluded: answered.occluded[lines.clone()].to_vec(),
                classes: (answered.flags.as_ref()).map(|flags| ClassCounts::of(&flags[lines])),
            });
            at += pencil.segments.len();
        }
    }
    Ok(answers)
}
