//! Snapped lines, and pencils sampled in a mode, through the batch engine.
//!
//! Pencils sampled in a [`Mode`] draw each round together: every sample of
//! the round goes through the [batch engine](crate::query::engine) in its
//! nearest grid, answered as a segment query in that mode is ([`Hybrid`]:
//! proven where the archive proves it, its ends exact), so that look-ups
//! of one direction run side by side. A proven answer, or the reference's,
//! is the same in every grid, so the runner-up grid (in the same mode) is
//! asked only about the [compared](super::COMPARED_EVERY) samples that
//! approximate mode guessed: δ counts the guesses that depend on the grid,
//! and is 0 in certified mode, which guesses none. Samples and their order
//! are those of [`Pencil::estimate_until`]. (Pencils sampled from the
//! columns alone went this way too, and ran up to 1.45× slower per core than
//! one at a time in direction order, which is how they are answered now.)
//!
//! Snapped lines ([`answer_lines_until`]) are answered in batches in the
//! columns or in a mode alike ([`Sampler`]).

use rayon::prelude::*;

use super::snap::CellLines;
use super::{COMPARED_EVERY, Pencil, PencilAnswer, Rounds, SegmentAnswer, compared, runner_up};
use crate::encoding::{Columns, PrefetchStage};
use crate::query::engine::{self, LookUp};
use crate::query::{
    Answerer, Checkpoint, Class, ClassCounts, Discrete, Flags, Hybrid, Index, LocalSegment, Mapped,
    Mode,
};

/// Most samples answered in one batch: their segments, entries and answers
/// (~130 bytes each, 32 MiB) stay a bounded cost however many pencils a
/// request holds.
const BATCH_SAMPLES: usize = 1 << 18;

/// What answers snapped lines.
pub(super) enum Sampler<'a, C> {
    /// The columns alone, nearest direction, ends trimmed.
    Columns(Discrete<'a, C>),
    /// A mode: proven where the archive can, the rest settled in the mode.
    Mode(&'a Hybrid<'a, C>),
}

/// A round's answers in the nearest grid.
struct Answered {
    /// Whether each sample is occluded.
    occluded: Vec<bool>,
    /// In a mode, the mode and each sample's walk flags.
    flags: Option<(Mode, Vec<Flags>)>,
}

impl Answered {
    /// Whether sample `at`'s answer is a guess, which another grid might
    /// answer otherwise: every answer from the columns alone; in a mode, the
    /// unsure samples of approximate mode (proven answers, and the
    /// reference's, are the same in every grid).
    fn guessed(&self, at: usize) -> bool {
        (self.flags.as_ref()).is_none_or(|&(mode, ref flags)| guessed(mode, flags[at]))
    }
}

impl<C: Columns> Sampler<'_, C> {
    /// Each sample answered in its nearest grid.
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

/// Each sample answered in `hybrid`'s mode in its nearest grid.
fn in_nearest<C: Columns, K: Checkpoint>(
    hybrid: &Hybrid<'_, C>,
    segments: &[LocalSegment],
    checkpoint: &K,
) -> Result<Answered, K::Stopped> {
    let flags = hybrid.flags_all(segments, checkpoint)?;
    Ok(Answered {
        occluded: hybrid.resolve_all(segments, &flags, checkpoint)?,
        flags: Some((hybrid.mode, flags)),
    })
}

/// The compared samples' answers in `hybrid`'s mode in the runner-up grid
/// (`every[at]` for each place `at` in `compared`): asked of it only where
/// the nearest grid's answer is a guess, the nearest's elsewhere.
fn in_runner_up<C: Columns, K: Checkpoint>(
    hybrid: &Hybrid<'_, C>,
    every: &[LocalSegment],
    nearest: &Answered,
    compared: &[usize],
    checkpoint: &K,
) -> Result<Vec<bool>, K::Stopped> {
    let asked: Vec<LocalSegment> = (compared.iter())
        .filter(|&&at| nearest.guessed(at))
        .map(|&at| every[at])
        .collect();
    let look = RunnerUp {
        index: hybrid.index,
        look: hybrid,
    };
    let flags: Vec<Flags> = engine::look_up_until(&look, &asked, checkpoint)?
        .into_iter()
        .map(Flags)
        .collect();
    let mut answers = hybrid.resolve_all(&asked, &flags, checkpoint)?.into_iter();
    Ok(compared
        .iter()
        .map(|&at| match nearest.guessed(at) {
            true => answers.next().expect("one per sample asked"),
            false => nearest.occluded[at],
        })
        .collect())
}

/// Pencils sampled in `hybrid`'s mode, answered in batches of rounds, in
/// `pencils`' order. `checkpoint` is passed by every chunk of the engine's
/// work.
pub(super) fn estimate_all_until<C: Columns, K: Checkpoint>(
    hybrid: &Hybrid<'_, C>,
    pencils: &[&Pencil],
    checkpoint: &K,
) -> Result<Vec<PencilAnswer>, K::Stopped> {
    let mut answers = Vec::with_capacity(pencils.len());
    for batch in batches(pencils, |p| p.budget.max_segments() as usize) {
        answers.extend(rounds_until(hybrid, batch, checkpoint)?);
    }
    Ok(answers)
}

/// `items` cut into runs whose `size`s sum to at most [`BATCH_SAMPLES`]
/// (at least one item each).
fn batches<T>(items: &[T], size: impl Fn(&T) -> usize) -> Vec<&[T]> {
    let mut runs = Vec::new();
    let mut start = 0;
    while start < items.len() {
        let (mut end, mut total) = (start + 1, size(&items[start]));
        while end < items.len() && total + size(&items[end]) <= BATCH_SAMPLES {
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
/// batches of at most [`BATCH_SAMPLES`] lines.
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
                classes: (answered.flags.as_ref()).map(|(_, flags)| ClassCounts::of(&flags[lines])),
            });
            at += pencil.segments.len();
        }
    }
    Ok(answers)
}

/// Every pencil's rounds until each is settled, each round of all pencils
/// still sampling answered as one batch.
fn rounds_until<C: Columns, K: Checkpoint>(
    hybrid: &Hybrid<'_, C>,
    pencils: &[&Pencil],
    checkpoint: &K,
) -> Result<Vec<PencilAnswer>, K::Stopped> {
    let mut answers: Vec<Option<PencilAnswer>> = vec![None; pencils.len()];
    let mut open: Vec<(usize, Rounds)> =
        pencils.iter().map(|p| Rounds::new(p)).enumerate().collect();
    while !open.is_empty() {
        let drawn: Vec<Vec<(u32, LocalSegment)>> =
            open.par_iter().map(|(_, r)| round_samples(r)).collect();
        let total = drawn.iter().map(Vec::len).sum();
        let mut every = Vec::with_capacity(total);
        let mut compared_at = Vec::with_capacity(total.div_ceil(COMPARED_EVERY as usize));
        for (at, &(i, seg)) in drawn.iter().flatten().enumerate() {
            every.push(seg);
            if compared(i) {
                compared_at.push(at);
            }
        }
        let nearest = in_nearest(hybrid, &every, checkpoint)?;
        let runner_up = in_runner_up(hybrid, &every, &nearest, &compared_at, checkpoint)?;
        let pieces = answer_pieces(&drawn, &nearest, &runner_up);
        let settled: Vec<Option<PencilAnswer>> = (open.par_iter_mut().zip(&drawn).zip(pieces))
            .map(|(((_, rounds), drawn), piece)| {
                count_round(rounds, drawn, piece);
                rounds.settle()
            })
            .collect();
        let mut still = Vec::with_capacity(open.len());
        for ((p, rounds), answer) in open.into_iter().zip(settled) {
            match answer {
                Some(answer) => answers[p] = Some(answer),
                None => still.push((p, rounds)),
            }
        }
        open = still;
    }
    Ok(answers.into_iter().flatten().collect())
}

/// One pencil's share of a round's answers.
struct Piece<'a> {
    /// In the nearest grid, a sample each.
    occluded: &'a [bool],
    /// In the runner-up grid, a compared sample each.
    runner_up: &'a [bool],
    /// The nearest grid's walk flags, a sample each, in a mode.
    flags: Option<&'a [Flags]>,
}

/// Each pencil's share of a round's answers, by the samples it drew.
fn answer_pieces<'a>(
    drawn: &[Vec<(u32, LocalSegment)>],
    nearest: &'a Answered,
    occluded_runner_up: &'a [bool],
) -> Vec<Piece<'a>> {
    let (mut at, mut at_compared) = (0, 0);
    drawn
        .iter()
        .map(|samples| {
            let n = samples.len();
            let c = samples.iter().filter(|&&(i, _)| compared(i)).count();
            let piece = Piece {
                occluded: &nearest.occluded[at..at + n],
                runner_up: &occluded_runner_up[at_compared..at_compared + c],
                flags: nearest.flags.as_ref().map(|(_, f)| &f[at..at + n]),
            };
            (at, at_compared) = (at + n, at_compared + c);
            piece
        })
        .collect()
}

/// Count a pencil's round: its `drawn` samples, in the order
/// [`round_samples`] drew them, with their answers in `piece`.
fn count_round(rounds: &mut Rounds, drawn: &[(u32, LocalSegment)], piece: Piece) {
    let wanted: Vec<_> = rounds.wanted().collect();
    let (mut drawn, mut occluded) = (drawn.iter(), piece.occluded.iter());
    let mut runner_up = piece.runner_up.iter();
    for (r, range) in wanted {
        for (&(i, seg), &o) in drawn.by_ref().take(range.len()).zip(occluded.by_ref()) {
            let seen = visibility(o);
            let alternative = match compared(i) {
                true => visibility(*runner_up.next().expect("one per compared sample")),
                false => seen,
            };
            let reply = SegmentAnswer {
                visibility: seen,
                alternative,
            };
            rounds.add(r, i, &seg, reply);
        }
    }
    if let Some(flags) = piece.flags {
        rounds.add_classes(ClassCounts::of(flags));
    }
}

/// 1 for a free answer, 0 for an occluded one.
fn visibility(occluded: bool) -> f64 {
    if occluded { 0.0 } else { 1.0 }
}

/// The samples a pencil's round still needs, replicate by replicate: each
/// sample's index in its replicate, and its segment.
fn round_samples(rounds: &Rounds) -> Vec<(u32, LocalSegment)> {
    let count = rounds.wanted().map(|(_, range)| range.len()).sum();
    let mut samples = Vec::with_capacity(count);
    for (r, range) in rounds.wanted() {
        samples.extend(range.map(|i| (i, rounds.segment(r, i))));
    }
    samples
}

/// Is an answer with these flags in `mode` a guess, which another grid
/// might answer otherwise? Only approximate mode's unsure ones: proven
/// answers, and the reference's, are the same in every grid.
fn guessed(mode: Mode, flags: Flags) -> bool {
    mode == Mode::Approximate && flags.class() == Class::Unsure
}

/// Segment answers in `hybrid`'s mode one at a time (the leaves of coarse
/// pencils), each with its class. The alternative is the runner-up grid's
/// answer in the same mode where the segment is compared and the mode
/// guessed, the answer itself elsewhere, as batches ask it
/// ([`in_runner_up`]).
pub(super) fn in_mode<'a, C: Columns>(
    hybrid: &'a Hybrid<'a, C>,
) -> impl Fn(&LocalSegment, bool) -> (SegmentAnswer, Class) + 'a {
    let runner_up = RunnerUp {
        index: hybrid.index,
        look: hybrid,
    };
    move |segment, compared| {
        let visible = |flags| f64::from(u8::from(!hybrid.resolve(segment, flags)));
        let flags = hybrid.flags(segment);
        let visibility = visible(flags);
        let alternative = match compared && guessed(hybrid.mode, flags) {
            true => visible(Flags(runner_up.look_up_one(segment))),
            false => visibility,
        };
        let answer = SegmentAnswer {
            visibility,
            alternative,
        };
        (answer, flags.class())
    }
}

/// A segment's answer in the grid of its runner-up direction, for the
/// engine: a mode's alternative. Only the mapping differs from the nearest
/// direction's look-up `look`.
struct RunnerUp<'a, C, L> {
    index: &'a Index<C>,
    look: &'a L,
}

impl<C: Columns, L: LookUp> RunnerUp<'_, C, L> {
    /// One segment's look-up, as the engine answers it (0 where it maps
    /// to nothing).
    fn look_up_one(&self, segment: &LocalSegment) -> u64 {
        self.map(segment).map_or(0, |mapped| self.look_up(&mapped))
    }
}

impl<C: Columns, L: LookUp> LookUp for RunnerUp<'_, C, L> {
    fn directions(&self) -> usize {
        self.look.directions()
    }

    /// The segment in the runner-up's frame (or, where every interpolation
    /// member is the nearest, in the nearest's: the answer itself).
    #[inline]
    fn map(&self, segment: &LocalSegment) -> Option<Mapped> {
        // Only a segment with a part has a direction to ask the runner-up of.
        self.index.near_part(segment)?;
        match runner_up(self.index, segment.p1 - segment.p0) {
            Some(k) => self.look.map_in(k, segment),
            None => self.look.map(segment),
        }
    }

    #[inline]
    fn map_in(&self, k: usize, segment: &LocalSegment) -> Option<Mapped> {
        self.look.map_in(k, segment)
    }

    #[inline]
    fn pixel_read(&self, mapped: &Mapped) -> u32 {
        self.look.pixel_read(mapped)
    }

    #[inline]
    fn prefetch(&self, k: usize, i: u32, j: u32, stage: PrefetchStage) {
        self.look.prefetch(k, i, j, stage);
    }

    fn streamed<'s>(&'s self, k: usize, f: &mut dyn FnMut(&'s [u8])) {
        self.look.streamed(k, f);
    }

    #[inline]
    fn look_up(&self, mapped: &Mapped) -> u64 {
        self.look.look_up(mapped)
    }
}
