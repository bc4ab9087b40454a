//! The batch-answer seam: a batch of local segments in, typed answers out.
//!
//! Every caller that answers segments in bulk — `qvis query`, the server's
//! segment endpoint, `qvis stats`, `qvis bench`, pencils — goes through an
//! [`Answerer`], whichever side answers: the discretization ([`Discrete`]:
//! an [`Index`] with its [`QueryOptions`] and [`DirectionMode`]) or the exact
//! reference ([`Reference`](crate::reference::Reference)). A batch engine
//! replaces [`Answerer::answer_batch_until`] and keeps [`Answerer::answer`]
//! as its per-segment oracle (nearest-direction batches of [`Discrete`] go
//! through [`engine`](super::engine), in coherent order); three-valued answers (free / occluded / unsure)
//! and their shares per batch join [`Answer`] and [`Answers`].
//!
//! Occlusion travels as bits end to end: an answer's `occluded` is decided
//! once, by the answerer, and never read back from a visibility.

use std::borrow::Cow;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::classify::{ClassCounts, Flags, Hybrid};
use super::{BLOCK, Checkpoint, Index, LocalSegment, Mapped, Never, QueryOptions, Variant, engine};
use crate::direction::LANES;
use crate::encoding::{Columns, PrefetchStage};

/// How each segment picks its direction(s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DirectionMode {
    /// The one member of the direction set nearest to the segment: all or nothing.
    #[default]
    Nearest,
    /// The weighted few nearest directions: a graded visibility.
    Interpolated,
}

impl DirectionMode {
    /// [`Interpolated`](Self::Interpolated) when `interpolate`, else [`Nearest`](Self::Nearest).
    pub fn interpolating(interpolate: bool) -> Self {
        match interpolate {
            true => Self::Interpolated,
            false => Self::Nearest,
        }
    }
}

/// One segment's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Answer {
    /// The segment is blocked (all or nothing, whatever the grading).
    pub occluded: bool,
    /// Visibility in [0, 1]: 1 free, 0 occluded, between for answers
    /// weighted over several directions.
    pub visibility: f64,
}

impl Answer {
    /// An all-or-nothing answer.
    pub fn all_or_nothing(occluded: bool) -> Self {
        Self {
            occluded,
            visibility: if occluded { 0.0 } else { 1.0 },
        }
    }
}

/// The answers to a batch, in the batch's order. Built by answerers only,
/// so that fields (per-segment classes, class shares) can join it.
#[derive(Clone, Debug, Default, PartialEq)]
#[non_exhaustive]
pub struct Answers {
    /// Segment k is occluded.
    pub occluded: Vec<bool>,
    /// Graded visibilities, as f32 (what the wire carries), from an answerer
    /// that [grades](Answerer::graded); `None` when every answer is all or nothing.
    pub visibility: Option<Vec<f32>>,
    /// How many segments the archive proved free or occluded, and how many
    /// it was unsure of, from a [`Hybrid`] answerer; `None` from others.
    pub classes: Option<ClassCounts>,
}

impl Answers {
    /// The visibility of each segment: the graded ones, or 1 free and 0 occluded.
    pub fn visibility(&self) -> Cow<'_, [f32]> {
        match &self.visibility {
            Some(graded) => Cow::Borrowed(graded),
            None => Cow::Owned(all_or_nothing(&self.occluded)),
        }
    }

    /// [`visibility`](Self::visibility), owned.
    pub fn into_visibility(self) -> Vec<f32> {
        self.visibility
            .unwrap_or_else(|| all_or_nothing(&self.occluded))
    }
}

fn all_or_nothing(occluded: &[bool]) -> Vec<f32> {
    occluded
        .iter()
        .map(|&o| if o { 0.0 } else { 1.0 })
        .collect()
}

/// Answers segments, one at a time or in batches.
pub trait Answerer: Sync {
    /// One segment's answer: the per-segment path, and the oracle that a
    /// batch engine's answers must equal bit for bit.
    fn answer(&self, segment: &LocalSegment) -> Answer;

    /// Whether answers are graded visibilities rather than all or nothing
    /// (so that batches keep them).
    fn graded(&self) -> bool {
        false
    }

    /// Answer a batch in parallel on the current rayon pool, in pieces that
    /// each pass `checkpoint` first, so a cancelled batch stops within a
    /// piece per thread: by default [`per_segment`] in blocks of [`BLOCK`].
    fn answer_batch_until<K: Checkpoint>(
        &self,
        segments: &[LocalSegment],
        checkpoint: &K,
    ) -> Result<Answers, K::Stopped> {
        per_segment(self, segments, checkpoint)
    }

    /// [`answer_batch_until`](Self::answer_batch_until) for work nobody cancels.
    fn answer_batch(&self, segments: &[LocalSegment]) -> Answers {
        let Ok(answers) = self.answer_batch_until(segments, &Never);
        answers
    }
}

/// A batch answered segment by segment with [`Answerer::answer`], in
/// parallel blocks of [`BLOCK`] segments that each pass `checkpoint` first.
pub fn per_segment<A: Answerer + ?Sized, K: Checkpoint>(
    answerer: &A,
    segments: &[LocalSegment],
    checkpoint: &K,
) -> Result<Answers, K::Stopped> {
    let mut occluded = vec![false; segments.len()];
    let mut visibility = vec![0.0f32; segments.len()];
    occluded
        .par_chunks_mut(BLOCK)
        .zip(visibility.par_chunks_mut(BLOCK))
        .zip(segments.par_chunks(BLOCK))
        .try_for_each(|((occluded, visibility), block)| {
            checkpoint.check()?;
            for ((o, v), s) in occluded.iter_mut().zip(visibility).zip(block) {
                let answer = answerer.answer(s);
                *o = answer.occluded;
                *v = answer.visibility as f32;
            }
            Ok(())
        })?;
    Ok(Answers {
        occluded,
        visibility: answerer.graded().then_some(visibility),
        classes: None,
    })
}

/// The discretization answering with fixed options.
pub struct Discrete<'a, C> {
    /// The index asked.
    pub index: &'a Index<C>,
    /// The query variant and endpoint tolerance.
    pub options: QueryOptions,
    /// Nearest direction or interpolated.
    pub directions: DirectionMode,
}

impl<C> Index<C> {
    /// This index as an [`Answerer`] with `options`, in direction mode `directions`.
    pub fn answerer(&self, options: QueryOptions, directions: DirectionMode) -> Discrete<'_, C> {
        Discrete {
            index: self,
            options,
            directions,
        }
    }
}

impl<C: Columns> Answerer for Discrete<'_, C> {
    /// Interpolated, a segment counts occluded when less than half of the
    /// directions' weight sees it free.
    fn answer(&self, segment: &LocalSegment) -> Answer {
        match self.directions {
            DirectionMode::Nearest => {
                Answer::all_or_nothing(self.index.occluded(segment, &self.options))
            }
            DirectionMode::Interpolated => {
                let visibility = self.index.visibility(segment, &self.options);
                Answer {
                    occluded: visibility < 0.5,
                    visibility,
                }
            }
        }
    }

    fn graded(&self) -> bool {
        self.directions == DirectionMode::Interpolated
    }

    /// Nearest-direction batches of [`engine::SMALL`] segments or more (up
    /// to 2³² − 1) go through the batch engine, which stops within a chunk of up to 64 Ki
    /// segments per thread when cancelled; others segment by segment.
    fn answer_batch_until<K: Checkpoint>(
        &self,
        segments: &[LocalSegment],
        checkpoint: &K,
    ) -> Result<Answers, K::Stopped> {
        match self.directions {
            DirectionMode::Nearest
                if (engine::SMALL..=engine::LARGEST).contains(&segments.len()) =>
            {
                let answers = engine::look_up_until(self, segments, checkpoint)?;
                Ok(Answers {
                    occluded: answers.into_iter().map(|a| a != 0).collect(),
                    visibility: None,
                    classes: None,
                })
            }
            _ => per_segment(self, segments, checkpoint),
        }
    }
}

/// Nearest-direction occlusion bits, for the engine.
impl<C: Columns> engine::LookUp for Discrete<'_, C> {
    fn directions(&self) -> usize {
        self.index.frames.len()
    }

    #[inline]
    fn map(&self, segment: &LocalSegment) -> Option<Mapped> {
        self.index.map_nearest(segment)
    }

    #[inline]
    fn map_lanes(&self, segments: &[LocalSegment; LANES], mapped: &mut impl FnMut(usize, Mapped)) {
        self.index.map_nearest_lanes(segments, mapped);
    }

    #[inline]
    fn map_in(&self, k: usize, segment: &LocalSegment) -> Option<Mapped> {
        self.index.map_part_in(k, segment)
    }

    #[inline]
    fn pixel_read(&self, mapped: &Mapped) -> u32 {
        super::pixel_read(mapped, self.options.variant)
    }

    #[inline]
    fn prefetch(&self, k: usize, i: u32, j: u32, stage: PrefetchStage) {
        self.index.columns[k].prefetch(i, j, stage);
    }

    /// A walk's columns; a midpoint look-up reads only the column prefetched for it.
    fn streamed<'s>(&'s self, k: usize, f: &mut dyn FnMut(&'s [u8])) {
        if self.options.variant == Variant::Traced {
            self.index.columns[k].arrays(f);
        }
    }

    #[inline]
    fn look_up(&self, mapped: &Mapped) -> u64 {
        u64::from(self.index.occluded_mapped(mapped, &self.options))
    }
}

/// Walk flags, for the engine.
impl<C: Columns> engine::LookUp for Hybrid<'_, C> {
    fn directions(&self) -> usize {
        self.index.frames.len()
    }

    #[inline]
    fn map(&self, segment: &LocalSegment) -> Option<Mapped> {
        self.index.map_nearest(&super::classify::trimmed(segment))
    }

    #[inline]
    fn map_lanes(&self, segments: &[LocalSegment; LANES], mapped: &mut impl FnMut(usize, Mapped)) {
        let trimmed = segments.map(|segment| super::classify::trimmed(&segment));
        self.index.map_nearest_lanes(&trimmed, mapped);
    }

    #[inline]
    fn map_in(&self, k: usize, segment: &LocalSegment) -> Option<Mapped> {
        self.index
            .map_part_in(k, &super::classify::trimmed(segment))
    }

    #[inline]
    fn pixel_read(&self, mapped: &Mapped) -> u32 {
        super::pixel_read(mapped, Variant::Traced)
    }

    #[inline]
    fn prefetch(&self, k: usize, i: u32, j: u32, stage: PrefetchStage) {
        Hybrid::prefetch(self, k, i, j, stage);
    }

    fn streamed<'s>(&'s self, k: usize, f: &mut dyn FnMut(&'s [u8])) {
        Hybrid::streamed(self, k, f);
    }

    #[inline]
    fn look_up(&self, mapped: &Mapped) -> u64 {
        self.flags_mapped(mapped).0
    }
}

/// Proven answers where the archive can prove them, the rest settled in
/// the mode: through the engine for batches of [`engine::SMALL`] or more.
impl<C: Columns> Answerer for Hybrid<'_, C> {
    fn answer(&self, segment: &LocalSegment) -> Answer {
        Answer::all_or_nothing(self.resolve(segment, self.flags(segment)))
    }

    fn answer_batch_until<K: Checkpoint>(
        &self,
        segments: &[LocalSegment],
        checkpoint: &K,
    ) -> Result<Answers, K::Stopped> {
        let flags = self.flags_all(segments, checkpoint)?;
        Ok(Answers {
            occluded: self.resolve_all(segments, &flags, checkpoint)?,
            visibility: None,
            classes: Some(ClassCounts::of(&flags)),
        })
    }
}

impl<C: Columns> Hybrid<'_, C> {
    /// Each segment's walk [flags](Hybrid::flags): through the engine for
    /// batches of [`engine::SMALL`] or more.
    pub(crate) fn flags_all<K: Checkpoint>(
        &self,
        segments: &[LocalSegment],
        checkpoint: &K,
    ) -> Result<Vec<Flags>, K::Stopped> {
        Ok(
            if (engine::SMALL..=engine::LARGEST).contains(&segments.len()) {
                let words = engine::look_up_until(self, segments, checkpoint)?;
                words.into_iter().map(Flags).collect()
            } else {
                segments.par_iter().map(|s| self.flags(s)).collect()
            },
        )
    }

    /// Each segment [resolved](Hybrid::resolve) from its walk's `flags`, in
    /// parallel blocks that each pass `checkpoint` first.
    pub(crate) fn resolve_all<K: Checkpoint>(
        &self,
        segments: &[LocalSegment],
        flags: &[Flags],
        checkpoint: &K,
    ) -> Result<Vec<bool>, K::Stopped> {
        let mut occluded = vec![false; segments.len()];
        occluded
            .par_chunks_mut(BLOCK)
            .zip(segments.par_chunks(BLOCK).zip(flags.par_chunks(BLOCK)))
            .try_for_each(|(occluded, (block, flags))| {
                checkpoint.check()?;
                for ((o, s), &f) in occluded.iter_mut().zip(block).zip(flags) {
                    *o = self.resolve(s, f);
                }
                Ok(())
            })?;
        Ok(occluded)
    }
}
