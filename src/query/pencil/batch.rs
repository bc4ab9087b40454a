//! Sampled pencils through the batch engine.
//!
//! Answered one pencil at a time, a pencil's S samples are S lone segments
//! (and S more in the runner-up grid), each paying its column look-ups
//! cold. Here many pencils draw each round together: every sample of the
//! round goes through the [batch engine](crate::query::engine) in its
//! nearest grid, and every [compared](super::COMPARED_EVERY) one in its
//! runner-up grid too, so that look-ups of one direction run side by side.
//! Samples, their order and their answers are those of
//! [`Pencil::estimate_until`] with [`approximate`](super::approximate), so
//! the estimates are equal to the last bit (tests/pencils.rs).

use rayon::prelude::*;

use super::{Pencil, PencilAnswer, Rounds, SegmentAnswer, compared, runner_up};
use crate::encoding::{Columns, PrefetchStage};
use crate::query::engine::{self, LookUp};
use crate::query::{
    Answerer, Checkpoint, DirectionMode, Discrete, Index, LocalSegment, Mapped, QueryOptions,
};

/// Most samples answered in one batch: their segments, entries and answers
/// (~130 bytes each, 32 MiB) stay a bounded cost however many pencils a
/// request holds.
const BATCH_SAMPLES: usize = 1 << 18;

/// Nearest-direction pencils sampled with `options`, answered in batches of
/// rounds, in `pencils`' order. `checkpoint` is passed by every chunk of the
/// engine's work.
pub(super) fn estimate_all_until<C: Columns, K: Checkpoint>(
    index: &Index<C>,
    pencils: &[&Pencil],
    options: QueryOptions,
    checkpoint: &K,
) -> Result<Vec<PencilAnswer>, K::Stopped> {
    let mut answers = Vec::with_capacity(pencils.len());
    let mut start = 0;
    while start < pencils.len() {
        // Pencils whose whole budgets fit one batch (at least one pencil).
        let mut end = start + 1;
        let mut samples = pencils[start].budget.max_segments() as usize;
        while end < pencils.len() {
            samples += pencils[end].budget.max_segments() as usize;
            if samples > BATCH_SAMPLES {
                break;
            }
            end += 1;
        }
        answers.extend(rounds_until(
            index,
            &pencils[start..end],
            options,
            checkpoint,
        )?);
        start = end;
    }
    Ok(answers)
}

/// Every pencil's rounds until each is settled, each round of all pencils
/// still sampling answered as one batch.
fn rounds_until<C: Columns, K: Checkpoint>(
    index: &Index<C>,
    pencils: &[&Pencil],
    options: QueryOptions,
    checkpoint: &K,
) -> Result<Vec<PencilAnswer>, K::Stopped> {
    let nearest = index.answerer(options, DirectionMode::Nearest);
    let runner_up = RunnerUp(index.answerer(options, DirectionMode::Nearest));
    let mut answers: Vec<Option<PencilAnswer>> = vec![None; pencils.len()];
    let mut open: Vec<(usize, Rounds)> =
        pencils.iter().map(|p| Rounds::new(p)).enumerate().collect();
    while !open.is_empty() {
        let drawn: Vec<Vec<(u32, LocalSegment)>> =
            open.par_iter().map(|(_, r)| round_samples(r)).collect();
        let every: Vec<LocalSegment> = drawn.iter().flatten().map(|&(_, seg)| seg).collect();
        let compared: Vec<LocalSegment> = (drawn.iter().flatten())
            .filter(|&&(i, _)| compared(i))
            .map(|&(_, seg)| seg)
            .collect();
        let occluded = nearest.answer_batch_until(&every, checkpoint)?.occluded;
        let occluded_runner_up = engine::look_up_until(&runner_up, &compared, checkpoint)?;
        let pieces = answer_pieces(&drawn, &occluded, &occluded_runner_up);
        let settled: Vec<Option<PencilAnswer>> = (open.par_iter_mut().zip(&drawn).zip(pieces))
            .map(|(((_, rounds), drawn), (occluded, runner_up))| {
                count_round(rounds, drawn, occluded, runner_up);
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

/// Each pencil's share of a round's answers, in the nearest grid and in
/// the runner-up grid, by the samples it drew.
fn answer_pieces<'a>(
    drawn: &[Vec<(u32, LocalSegment)>],
    occluded: &'a [bool],
    occluded_runner_up: &'a [u64],
) -> Vec<(&'a [bool], &'a [u64])> {
    let (mut at, mut at_compared) = (0, 0);
    drawn
        .iter()
        .map(|samples| {
            let n = samples.len();
            let c = samples.iter().filter(|&&(i, _)| compared(i)).count();
            let piece = (
                &occluded[at..at + n],
                &occluded_runner_up[at_compared..at_compared + c],
            );
            (at, at_compared) = (at + n, at_compared + c);
            piece
        })
        .collect()
}

/// Count a pencil's round: its `drawn` samples, in the order
/// [`round_samples`] drew them, with their answers in the nearest grid and,
/// for the compared samples, in the runner-up grid.
fn count_round(
    rounds: &mut Rounds,
    drawn: &[(u32, LocalSegment)],
    occluded: &[bool],
    occluded_runner_up: &[u64],
) {
    let wanted: Vec<_> = rounds.wanted().collect();
    let (mut drawn, mut occluded) = (drawn.iter(), occluded.iter());
    let mut runner_up = occluded_runner_up.iter();
    for (r, range) in wanted {
        for (&(i, seg), &o) in drawn.by_ref().take(range.len()).zip(occluded.by_ref()) {
            let visibility = visibility(o);
            let alternative = match compared(i) {
                true => visibility_of(*runner_up.next().expect("one per compared sample")),
                false => visibility,
            };
            let reply = SegmentAnswer {
                visibility,
                alternative,
            };
            rounds.add(r, i, &seg, reply);
        }
    }
}

/// 1 for a free answer, 0 for an occluded one.
fn visibility(occluded: bool) -> f64 {
    if occluded { 0.0 } else { 1.0 }
}

/// [`visibility`] of an engine's answer word.
fn visibility_of(word: u64) -> f64 {
    visibility(word != 0)
}

/// The samples a pencil's round still needs, replicate by replicate: each
/// sample's index in its replicate, and its segment.
fn round_samples(rounds: &Rounds) -> Vec<(u32, LocalSegment)> {
    rounds
        .wanted()
        .flat_map(|(r, range)| range.map(move |i| (i, rounds.segment(r, i))))
        .collect()
}

/// A segment's answer in the grid of its runner-up direction, for the
/// engine: [`approximate`](super::approximate)'s alternative. Only the
/// mapping differs from the nearest direction's look-up.
struct RunnerUp<'a, C>(Discrete<'a, C>);

impl<C: Columns> LookUp for RunnerUp<'_, C> {
    fn directions(&self) -> usize {
        self.0.directions()
    }

    /// The cut part in the runner-up's frame (or, where every interpolation
    /// member is the nearest, in the nearest's: the answer itself).
    #[inline]
    fn map(&self, segment: &LocalSegment) -> Option<Mapped> {
        let index = self.0.index;
        let part = index.near_part(segment)?;
        match runner_up(index, segment.p1 - segment.p0) {
            Some(k) => Some(index.map_in(k, &part)),
            None => index.map_nearest(segment),
        }
    }

    #[inline]
    fn prefetch(&self, k: usize, i: u32, j: u32, stage: PrefetchStage) {
        self.0.prefetch(k, i, j, stage);
    }

    #[inline]
    fn look_up(&self, mapped: &Mapped) -> u64 {
        self.0.look_up(mapped)
    }
}
