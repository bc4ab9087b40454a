//! Pencils: the average visibility between a point and an area, or two
//! areas — the fraction of unoccluded segments — always with its error.
//!
//! **Sampling.** Segments join points drawn on the two ends by an
//! Owen-scrambled Sobol sequence (`sobol_burley`): one 4D point per segment,
//! two coordinates for each end, so S segments stratify both areas jointly.
//! The sequence is deterministic for a seed.
//!
//! **Error.** R = 8 independent scrambles (replicates) each contribute S/R
//! segments; the estimate is the mean of the replicate means, its standard
//! error their spread over √R, and the 95% interval uses Student's t with
//! R − 1 degrees of freedom. That is the honest interval for randomized QMC
//! (the i.i.d. formula would overstate the error of stratified samples or, for
//! unlucky scenes, understate it). Where every sample agrees (all free or
//! all blocked) the replicates carry no spread and that interval would be a
//! point however few the samples; there the exact binomial interval of that
//! many equal outcomes is reported instead ([`interval`]), and a tolerance
//! budget keeps sampling until it is narrow enough too.
//!
//! **Discretization uncertainty.** Sampling noise is not the only error: the
//! voxel grid itself may misclassify. Every [`COMPARED_EVERY`]th segment of
//! a replicate is also answered in the frame of the runner-up direction, a
//! differently oriented grid; the share of those segments whose answer
//! changes, δ, measures how much of the pencil runs
//! within about a voxel of geometry, where the discrete answer is fragile.
//! It is reported beside the interval, and an interval widened by δ on both
//! sides. (Conservative slicing errs one way — towards occluded — and δ does
//! not see a bias both grids share; the tests measure the coverage of both
//! intervals against the exact reference.)
//!
//! **Budgets.** A fixed sample count, or a tolerance on the interval's
//! half-width with a maximum count: the replicates then double their samples
//! in rounds until the tolerance or the maximum is reached. Either way a
//! pencil draws at most [`Budget::max_segments`] segments, known before any
//! is drawn (servers cap their sum per request), and passes a
//! [`Checkpoint`] every [`CHECK_EVERY`] samples, so that a cancelled batch
//! stops within milliseconds even inside one large pencil.
//!
//! **Order.** [`approximate_all_until`] answers sampled pencils one at a
//! time, in parallel, in order of their axis's nearest direction, so that
//! consecutive pencils read the same frames' columns. Through the batch
//! [engine](crate::query::engine), round by round, the same samples and
//! answers cost 1.1–1.45× more per core (`docs/notes/pencils.md`,
//! "Pencils alone again" and "Pencils in a mode alone too");
//! only snapped lines go through it (`snap.rs`).
//!
//! **Modes.** A pencil with a [`Mode`] answers each sample as a segment query
//! in that mode ([`Hybrid`]: proven, ends exact, the rest settled in the
//! mode) and counts their classes: certified pencils are the exact
//! reference's on the same samples. The runner-up grid answers in the same
//! mode, asked only about the samples the mode guessed ([`in_mode`]).
//! Coarse pencils in approximate mode answer their leaves' segments so
//! (the coarse rays still decide from the guess columns); certified mode
//! refuses them.
//!
//! **Snapped lines** ([`Method::Snapped`], `snap.rs`): a pencil is first
//! answered by one line per direction cell through which one end sees the
//! other, each one column look-up; where at least four lines all agree
//! that is the answer, and otherwise its samples answer it as above. In
//! approximate mode each line is answered as a segment is in that mode
//! (its ends exact); certified mode refuses lines, which stand for whole
//! cells rather than the pencil's samples.
//!
//! **Form factors** ([`form_factor`]): from a point with a normal, the
//! closed-form unoccluded factor, and the visibility-weighted one as that
//! times the kernel-weighted visibility of the samples (a ratio estimator,
//! exact when nothing occludes); between two areas, both from the samples.

pub mod coarse;
pub mod form_factor;
pub mod shape;
mod snap;

use std::ops::Range;
use std::sync::OnceLock;

use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::direction::DirectionSet;
use crate::encoding::Columns;
use crate::query::coarse::PyramidSource;
use crate::query::engine::LookUp;
use crate::query::{
    Answerer, Checkpoint, Class, ClassCounts, DirectionMode, Flags, Hybrid, Index, LocalSegment,
    Mode, Never, QueryOptions, Variant,
};
use crate::reference::Reference;
pub use coarse::{CoarseAnswerer, CoarseReport, Method};
use shape::{Region, Shape};
use snap::{CellLines, Sampler};

/// Independent scrambles behind every interval.
pub const REPLICATES: u32 = 8;
/// Student's t, 97.5% quantile, R − 1 = 7 degrees of freedom.
const T_975: f64 = 2.364_624;
/// Samples when a query names no budget.
pub const DEFAULT_SAMPLES: u32 = 64;

/// Most kernel samples behind coarse rays' unoccluded form factor between
/// areas (about a millisecond of work, between two checkpoints).
pub const KERNEL_SAMPLES: u32 = 65_536;

/// The maximum of a tolerance budget when a query names none.
pub const DEFAULT_MAX_SAMPLES: u32 = 4096;
/// Largest sample count (the Sobol sequence holds 2^16 points per replicate).
pub const MAX_SAMPLES: u32 = REPLICATES * 65_536;
/// One sample in this many (of each replicate: samples 0, 4, 8, …) is also
/// answered in the runner-up grid for the discretization term. δ is a mean
/// over samples, which a quarter of them estimate well, at a quarter of
/// the second look-up's cost.
pub const COMPARED_EVERY: u32 = 4;
/// Samples of one replicate drawn between two checkpoints.
pub const CHECK_EVERY: u32 = 1024;
/// Rounds of at least this many samples are answered on every thread
/// ([`Pencil::estimate_until`]): a pencil this large alone would leave
/// the others idle, while many smaller ones share the threads anyway.
pub const PARALLEL_ROUND: usize = 8 * CHECK_EVERY as usize;

/// Errors of pencil queries.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum PencilError {
    /// A shape that is not usable (degenerate, non-finite, ...).
    #[error("bad shape: {0}")]
    Shape(String),
    /// A sample budget out of range.
    #[error("bad budget: {0}")]
    Budget(String),
    /// The shapes are so large, so small or so close that an estimate or a
    /// form factor is not a finite number.
    #[error(
        "the answer for these shapes is not finite (a form factor overflows, or a shape is too small to sample)"
    )]
    NotFinite,
    /// A mode that cannot answer this pencil here.
    #[error("mode: {0}")]
    Mode(String),
    /// A method that does not combine with the query's other choices.
    #[error("method: {0}")]
    Method(String),
}

/// A pencil query, as clients send it (JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PencilQuery {
    /// Where segments start.
    pub from: Shape,
    /// Where segments end.
    pub to: Shape,
    /// A fixed number of segments (rounded up to a multiple of 8).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u32>,
    /// Or: sample until the 95% interval's half-width is at most this...
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
    /// ...or this many segments are used (default 4096; only with a tolerance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_samples: Option<u32>,
    /// Seed of the sample sequence: equal queries give equal answers.
    #[serde(default)]
    pub seed: u32,
    /// Nearest direction or interpolated, per segment.
    #[serde(default)]
    pub directions: DirectionMode,
    /// The segment query (default: traced).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    /// Samples alone (the default), coarse rays, or one line per direction
    /// cell (snapped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<Method>,
    /// Answer each sample in a mode (sure or unsure, exact ends; needs an
    /// archive with proof layers and the scene) instead of from the
    /// columns alone, its ends trimmed. Samples of nearest-direction traced
    /// segments only, and in approximate mode snapped lines and the
    /// segments of coarse rays' leaves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<Mode>,
}

/// How many segments to draw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Budget {
    /// Exactly this many segments (whole replicates).
    Samples(u32),
    /// Until the 95% interval's half-width is at most `half_width`, within `max_samples`.
    Tolerance {
        /// The target half-width.
        half_width: f64,
        /// The most segments drawn.
        max_samples: u32,
    },
}

impl Budget {
    /// The most segments the budget may draw: its count or maximum, rounded
    /// up to whole replicates.
    pub fn max_segments(&self) -> u32 {
        let (Budget::Samples(n) | Budget::Tolerance { max_samples: n, .. }) = *self;
        n.div_ceil(REPLICATES) * REPLICATES
    }
}

/// Why sampling stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Stop {
    /// The requested sample count was drawn.
    Samples,
    /// The interval reached the tolerance.
    ToleranceMet,
    /// The maximum count was reached first.
    MaxSamples,
}

/// Form factors of a pencil, beside its visibility.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct FormFactors {
    /// Without occlusion.
    pub unoccluded: f64,
    /// Standard error of `unoccluded` (0 when it is the closed form).
    pub unoccluded_std_error: f64,
    /// With the visibility of every sample weighting its kernel.
    pub weighted: f64,
    /// Standard error of `weighted`.
    pub weighted_std_error: f64,
}

/// The answer to a pencil query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct PencilAnswer {
    /// Average visibility in [0, 1].
    pub visibility: f64,
    /// Segments drawn.
    pub segments: u32,
    /// Standard error over the replicates.
    pub std_error: f64,
    /// 95% confidence interval of the sampling error, clamped to [0, 1]
    /// (where every sample agreed: the binomial interval of that many
    /// equal samples, ≈ 3.7/segments wide, not a point).
    pub ci95: [f64; 2],
    /// Share of segments whose answer changes in the runner-up direction's grid
    /// (measured on every fourth sample of a replicate; by coarse rays, on the
    /// leaves' samples; in a mode, only its guesses can change: 0 when certified;
    /// 0 where snapped lines answered, all agreeing).
    pub discretization: f64,
    /// `ci95` widened by `discretization` on both sides.
    pub ci95_with_discretization: [f64; 2],
    /// Why sampling stopped.
    pub stop: Stop,
    /// With normals on both ends: the form factors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub form_factors: Option<FormFactors>,
    /// Answered by coarse rays: what they decided.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coarse: Option<CoarseReport>,
    /// Answered in a mode: how many samples (or, where snapped lines
    /// answered, lines) the archive proved free, free but for their ends,
    /// or occluded, and of how many it was unsure (answered by the
    /// reference when certified, guessed when approximate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub classes: Option<ClassCounts>,
}

/// One segment's answer: visibility in [0, 1], and in the runner-up grid.
#[derive(Clone, Copy, Debug)]
pub struct SegmentAnswer {
    /// Visibility in the chosen grid.
    pub visibility: f64,
    /// Visibility in the runner-up direction's grid.
    pub alternative: f64,
    /// In a mode, the segment's class.
    pub class: Option<Class>,
}

impl SegmentAnswer {
    /// An answer that no grid would change (the exact reference's, or a
    /// segment of no length), without a class.
    pub fn settled(visibility: f64) -> Self {
        Self {
            visibility,
            alternative: visibility,
            class: None,
        }
    }
}

/// A validated pencil in local coordinates, with its budget.
#[derive(Clone, Debug)]
pub struct Pencil {
    /// Where segments start.
    pub from: Region,
    /// Where segments end.
    pub to: Region,
    /// How many segments to draw.
    pub budget: Budget,
    /// Seed of the sample sequence.
    pub seed: u32,
    /// Nearest direction or interpolated.
    pub directions: DirectionMode,
    /// The segment query.
    pub variant: Variant,
    /// Coarse rays or samples alone.
    pub method: Method,
    /// The mode each sample is answered in, if any.
    pub mode: Option<Mode>,
}

impl PencilQuery {
    /// Validate shapes and budget; `origin` is the scene's local origin.
    pub fn validate(&self, origin: DVec3) -> Result<Pencil, PencilError> {
        self.check_mode()?;
        if self.method == Some(Method::Snapped) && self.directions != DirectionMode::Nearest {
            return Err(PencilError::Method(
                "snapped lines are each answered in their nearest direction; \
                 they do not combine with interpolated directions"
                    .into(),
            ));
        }
        Ok(Pencil {
            from: self.from.to_region(origin)?,
            to: self.to.to_region(origin)?,
            budget: self.budget()?,
            seed: self.seed,
            directions: self.directions,
            variant: self.variant.unwrap_or(Variant::Traced),
            method: self.method.unwrap_or_default(),
            mode: self.mode,
        })
    }

    /// A mode answers segments in their nearest direction, traced: samples,
    /// or in approximate mode snapped lines and coarse rays' leaves too. It
    /// refuses to be combined with anything else, and certified pencils
    /// with snapped lines or coarse rays, whose answer would then not be
    /// the exact reference's on their samples.
    fn check_mode(&self) -> Result<(), PencilError> {
        let Some(mode) = self.mode else {
            return Ok(());
        };
        let other = [
            (
                self.directions != DirectionMode::Nearest,
                "interpolated directions",
            ),
            (
                mode == Mode::Certified && self.method == Some(Method::Coarse),
                "coarse rays (a coarse ray decides from the guess columns for all the \
                 segments it stands for, so the answer would not be the exact reference's \
                 on the pencil's samples)",
            ),
            (
                mode == Mode::Certified && self.method == Some(Method::Snapped),
                "snapped lines (each line stands for a whole direction cell, so the answer \
                 would not be the exact reference's on the pencil's samples)",
            ),
            (
                self.variant == Some(Variant::Midpoint),
                "the midpoint variant",
            ),
        ];
        match other.into_iter().find(|&(asked, _)| asked) {
            Some((_, what)) => Err(PencilError::Mode(format!(
                "{} answers samples of traced nearest-direction segments; it does not combine with {what}",
                mode.name()
            ))),
            None => Ok(()),
        }
    }

    /// The most segments answering this query may draw; 0 when it is refused
    /// for its budget (and so draws none).
    pub fn max_segments(&self) -> u32 {
        self.budget().map_or(0, |b| b.max_segments())
    }

    fn budget(&self) -> Result<Budget, PencilError> {
        fn bad<T>(what: String) -> Result<T, PencilError> {
            Err(PencilError::Budget(what))
        }
        let count = |n: u32| match n {
            0 => bad("the sample count must be positive".into()),
            n if n > MAX_SAMPLES => bad(format!("at most {MAX_SAMPLES} samples, got {n}")),
            n => Ok(n),
        };
        match (self.samples, self.tolerance) {
            (Some(_), Some(_)) => bad("give samples or tolerance, not both".into()),
            (_, None) if self.max_samples.is_some() => {
                bad("max_samples bounds a tolerance; without one, give samples".into())
            }
            (Some(n), None) => Ok(Budget::Samples(count(n)?)),
            (None, Some(t)) if t.is_finite() && t > 0.0 => Ok(Budget::Tolerance {
                half_width: t,
                max_samples: count(self.max_samples.unwrap_or(DEFAULT_MAX_SAMPLES))?,
            }),
            (None, Some(t)) => bad(format!("tolerance {t} is not positive")),
            (None, None) => Ok(Budget::Samples(DEFAULT_SAMPLES)),
        }
    }
}

/// Per-replicate running sums.
#[derive(Clone, Copy, Default)]
struct Sums {
    n: u32,
    visibility: f64,
    changed: f64,
    /// Samples also answered in the runner-up grid.
    compared: u32,
    kernel: f64,
    weighted_kernel: f64,
}

impl Sums {
    /// Count sample `i`: segment `seg`, answered `reply` (whose
    /// alternative counts only where `i` is [compared](compared)),
    /// between ends with these normals (where both have one).
    fn add(&mut self, i: u32, seg: &LocalSegment, reply: SegmentAnswer, normals: Normals) {
        self.visibility += reply.visibility;
        if compared(i) {
            self.changed += (reply.visibility - reply.alternative).abs();
            self.compared += 1;
        }
        if let (Some(nx), Some(ny)) = normals {
            let k = form_factor::kernel(seg.p0, nx, seg.p1, ny);
            self.kernel += k;
            self.weighted_kernel += k * reply.visibility;
        }
    }
}

/// Whether sample `i` of a replicate is also answered in the runner-up grid.
fn compared(i: u32) -> bool {
    i.is_multiple_of(COMPARED_EVERY)
}

/// The normals of a pencil's two ends.
type Normals = (Option<DVec3>, Option<DVec3>);

/// A pencil's sampling, round by round: each round asks every replicate
/// for its samples up to a count, and after the answers the budget either
/// settles the pencil or doubles the count ([`Pencil::estimate_until`]).
struct Rounds<'a> {
    pencil: &'a Pencil,
    sums: [Sums; REPLICATES as usize],
    scrambles: [u32; REPLICATES as usize],
    normals: Normals,
    /// Samples per replicate once this round is drawn.
    per_replicate: u32,
    /// Why sampling stops once the count reaches the budget's end.
    stop: Stop,
    /// The classes of the samples so far, when they are answered in a mode.
    classes: Option<ClassCounts>,
}

impl<'a> Rounds<'a> {
    fn new(pencil: &'a Pencil) -> Self {
        let (per_replicate, stop) = match pencil.budget {
            Budget::Samples(n) => (n.div_ceil(REPLICATES), Stop::Samples),
            Budget::Tolerance { max_samples, .. } => {
                (4.min(max_samples.div_ceil(REPLICATES)), Stop::MaxSamples)
            }
        };
        Self {
            pencil,
            sums: [Sums::default(); REPLICATES as usize],
            scrambles: std::array::from_fn(|r| scramble_seed(pencil.seed, r as u32)),
            normals: (pencil.from.normal(), pencil.to.normal()),
            per_replicate,
            stop,
            classes: None,
        }
    }

    /// The samples this round still needs: per replicate, the indices.
    fn wanted(&self) -> impl Iterator<Item = (usize, std::ops::Range<u32>)> + '_ {
        (self.sums.iter().enumerate()).map(|(r, s)| (r, s.n..self.per_replicate.max(s.n)))
    }

    /// Sample `i` of replicate `r`: one 4D Sobol point, two coordinates per end.
    fn segment(&self, r: usize, i: u32) -> LocalSegment {
        let [a, b, c, d] = sobol_burley::sample_4d(i, 0, self.scrambles[r]).map(f64::from);
        LocalSegment {
            p0: self.pencil.from.sample([a, b]),
            p1: self.pencil.to.sample([c, d]),
        }
    }

    /// Count sample `i` (segment `seg`) of replicate `r`, answered `reply`.
    fn add(&mut self, r: usize, i: u32, seg: &LocalSegment, reply: SegmentAnswer) {
        self.sums[r].add(i, seg, reply, self.normals);
        if let Some(class) = reply.class {
            self.classes.get_or_insert_default().add(class);
        }
    }

    /// The answer with what is counted so far.
    fn answer(&self, stop: Stop) -> PencilAnswer {
        PencilAnswer {
            classes: self.classes,
            ..self.pencil.answer(&self.sums, stop)
        }
    }

    /// After a round is drawn: the answer, or `None` when the budget asks
    /// for another round (and the count per replicate is doubled for it).
    fn settle(&mut self) -> Option<PencilAnswer> {
        for s in &mut self.sums {
            s.n = s.n.max(self.per_replicate);
        }
        let Budget::Tolerance {
            half_width,
            max_samples,
        } = self.pencil.budget
        else {
            return Some(self.answer(self.stop));
        };
        let (mean, se) = mean_and_error(self.sums.map(|s| s.visibility / f64::from(s.n)));
        let [below, above] = reaches(mean, se, self.per_replicate * REPLICATES);
        if below + above <= 2.0 * half_width {
            return Some(self.answer(Stop::ToleranceMet));
        }
        if self.per_replicate * REPLICATES >= max_samples {
            return Some(self.answer(Stop::MaxSamples));
        }
        self.per_replicate = (2 * self.per_replicate).min(max_samples.div_ceil(REPLICATES));
        None
    }
}

impl Pencil {
    /// Estimate the pencil, answering each segment with `answer`, told
    /// whether the segment's alternative counts (one sample in
    /// [`COMPARED_EVERY`]: elsewhere the answer may skip it).
    pub fn estimate(
        &self,
        answer: impl Fn(&LocalSegment, bool) -> SegmentAnswer + Sync,
    ) -> PencilAnswer {
        let Ok(estimate) = self.estimate_until(answer, &Never);
        estimate
    }

    /// [`estimate`](Self::estimate), stopping early when `checkpoint` says
    /// so: it is passed every [`CHECK_EVERY`] samples of a replicate. A
    /// round of at least [`PARALLEL_ROUND`] samples is answered on every
    /// thread, a chunk of one replicate's samples each, and counted in
    /// order after, so the answer does not depend on the thread count.
    pub fn estimate_until<K: Checkpoint>(
        &self,
        answer: impl Fn(&LocalSegment, bool) -> SegmentAnswer + Sync,
        checkpoint: &K,
    ) -> Result<PencilAnswer, K::Stopped> {
        let mut rounds = Rounds::new(self);
        loop {
            let chunks: Vec<(usize, Range<u32>)> = (rounds.wanted())
                .flat_map(|(r, range)| {
                    let end = range.end;
                    let starts = range.step_by(CHECK_EVERY as usize);
                    starts.map(move |i| (r, i..end.min(i + CHECK_EVERY)))
                })
                .collect();
            let samples: usize = chunks.iter().map(|(_, chunk)| chunk.len()).sum();
            if samples >= PARALLEL_ROUND {
                let answer_chunk = |(r, chunk): &(usize, Range<u32>)| {
                    checkpoint.check()?;
                    let answered = chunk.clone().map(|i| {
                        let seg = rounds.segment(*r, i);
                        (i, seg, answer(&seg, compared(i)))
                    });
                    Ok(answered.collect::<Vec<_>>())
                };
                let answered: Vec<_> = chunks
                    .par_iter()
                    .map(answer_chunk)
                    .collect::<Result<_, _>>()?;
                for ((r, _), chunk) in chunks.iter().zip(answered) {
                    for (i, seg, reply) in chunk {
                        rounds.add(*r, i, &seg, reply);
                    }
                }
            } else {
                for (r, chunk) in chunks {
                    checkpoint.check()?;
                    for i in chunk {
                        let seg = rounds.segment(r, i);
                        rounds.add(r, i, &seg, answer(&seg, compared(i)));
                    }
                }
            }
            if let Some(answer) = rounds.settle() {
                return Ok(answer);
            }
        }
    }

    fn answer(&self, sums: &[Sums; REPLICATES as usize], stop: Stop) -> PencilAnswer {
        let (visibility, std_error) = mean_and_error(sums.map(|s| s.visibility / f64::from(s.n)));
        let segments: u32 = sums.iter().map(|s| s.n).sum();
        let compared: u32 = sums.iter().map(|s| s.compared).sum();
        let discretization =
            sums.iter().map(|s| s.changed).sum::<f64>() / f64::from(compared.max(1));
        let ci = |widen: f64| interval(visibility, std_error, segments, widen);
        PencilAnswer {
            visibility,
            segments,
            std_error,
            ci95: ci(0.0),
            discretization,
            ci95_with_discretization: ci(discretization),
            stop,
            form_factors: self.form_factors(sums),
            coarse: None,
            classes: None,
        }
    }

    /// The unoccluded form factor in closed form, where the pencil leaves a
    /// point with a normal.
    fn unoccluded_from_point(&self) -> Option<f64> {
        match self.from {
            Region::Point {
                position,
                normal: Some(n),
            } => Some(form_factor::point_to_polygon(
                position,
                n,
                &self.to.outline(),
            )),
            _ => None,
        }
    }

    /// The unoccluded form factor between two areas with normals, and its
    /// standard error, from the kernel alone at the budget's
    /// [`max_segments`](Budget::max_segments) Sobol samples, at most
    /// [`KERNEL_SAMPLES`]: what sampling finds at the same points (for a
    /// fixed budget up to that), without a look-up (coarse rays' estimate).
    fn unoccluded_by_samples(&self) -> (f64, f64) {
        let (Some(nx), Some(ny)) = (self.from.normal(), self.to.normal()) else {
            return (0.0, 0.0);
        };
        let rounds = Rounds::new(self);
        let per_replicate = self.budget.max_segments().min(KERNEL_SAMPLES) / REPLICATES;
        let area = self.to.area();
        mean_and_error(std::array::from_fn::<_, { REPLICATES as usize }, _>(|r| {
            let kernel: f64 = (0..per_replicate)
                .map(|i| rounds.segment(r, i))
                .map(|seg| form_factor::kernel(seg.p0, nx, seg.p1, ny))
                .sum();
            area * kernel / f64::from(per_replicate)
        }))
    }

    fn form_factors(&self, sums: &[Sums; REPLICATES as usize]) -> Option<FormFactors> {
        // Form factors need both ends' normals.
        self.from.normal().and(self.to.normal())?;
        if let Some(closed) = self.unoccluded_from_point() {
            let ratio = sums.map(|s| {
                if s.kernel > 0.0 {
                    s.weighted_kernel / s.kernel
                } else {
                    1.0
                }
            });
            let (r, se) = mean_and_error(ratio);
            return Some(FormFactors {
                unoccluded: closed,
                unoccluded_std_error: 0.0,
                weighted: closed * r,
                weighted_std_error: closed * se,
            });
        }
        let area = self.to.area();
        let (unoccluded, u_se) = mean_and_error(sums.map(|s| area * s.kernel / f64::from(s.n)));
        let (weighted, w_se) =
            mean_and_error(sums.map(|s| area * s.weighted_kernel / f64::from(s.n)));
        Some(FormFactors {
            unoccluded,
            unoccluded_std_error: u_se,
            weighted,
            weighted_std_error: w_se,
        })
    }
}

/// Answer many queries in parallel (each one sequentially, so answers do not
/// depend on the thread count); `answers_for` makes a pencil's segment oracle.
/// A query is refused for bad input, or for form factors that overflow.
pub fn answer_all<F>(
    queries: &[PencilQuery],
    origin: DVec3,
    answers_for: impl Fn(&Pencil) -> F + Sync,
) -> Vec<Result<PencilAnswer, PencilError>>
where
    F: Fn(&LocalSegment, bool) -> SegmentAnswer + Sync,
{
    let Ok(answers) = answer_all_until(queries, origin, answers_for, &Never);
    answers
}

/// [`answer_all`], stopping early when `checkpoint` says so.
pub fn answer_all_until<F, K: Checkpoint>(
    queries: &[PencilQuery],
    origin: DVec3,
    answers_for: impl Fn(&Pencil) -> F + Sync,
    checkpoint: &K,
) -> Result<Vec<Result<PencilAnswer, PencilError>>, K::Stopped>
where
    F: Fn(&LocalSegment, bool) -> SegmentAnswer + Sync,
{
    estimate_all_until(queries, origin, checkpoint, |pencil| {
        pencil.estimate_until(answers_for(pencil), checkpoint)
    })
}

/// Answer many queries from an index as each one asks: by coarse rays
/// (over the index's `pyramids`, asked for only when a query needs them),
/// by samples alone, or by samples in a mode (which needs the scene's
/// exact `reference` and the index's proofs; without them such a pencil is
/// refused). Snapped lines go through the batch engine together
/// ([`snap`]); every other pencil is answered alone, in parallel, in
/// order of its axis's direction. Stops early when `checkpoint` says so.
pub fn approximate_all_until<C: Columns, K: Checkpoint>(
    index: &Index<C>,
    pyramids: &impl PyramidSource,
    reference: Option<&Reference>,
    queries: &[PencilQuery],
    tolerance: f64,
    checkpoint: &K,
) -> Result<Vec<Result<PencilAnswer, PencilError>>, K::Stopped> {
    checkpoint.check()?;
    let mut pencils: Vec<_> = queries
        .par_iter()
        .map(|q| q.validate(index.origin))
        .collect();
    let lines = cell_lines(&index.directions, &mut pencils);
    let mut answers: Vec<Option<Result<PencilAnswer, PencilError>>> =
        pencils.iter().map(|_| None).collect();
    // Snapped pencils whose lines differ, sampled instead, and the reports
    // their answers are to carry.
    let mut refined = Vec::new();
    for variant in [Variant::Midpoint, Variant::Traced] {
        let options = QueryOptions {
            variant,
            endpoint_tolerance: tolerance,
        };
        let sampler = Sampler::Columns(index.answerer(options, DirectionMode::Nearest));
        let asks = |p: &Pencil| p.mode.is_none() && p.variant == variant;
        let (pencils, answers) = (&mut pencils, &mut answers);
        refined.extend(answer_lines(
            &sampler, asks, pencils, &lines, answers, checkpoint,
        )?);
    }
    let hybrids = [Mode::Approximate, Mode::Certified].map(|mode| {
        let hybrid = match reference {
            Some(r) => Hybrid::new(index, r, mode, tolerance).map_err(|e| e.to_string()),
            None => Err("answering in a mode needs the scene's exact reference, \
                         which this caller does not hold"
                .to_string()),
        };
        (mode, hybrid)
    });
    for &(mode, ref hybrid) in &hybrids {
        let asks = |p: &Pencil| p.mode == Some(mode);
        match hybrid {
            Ok(hybrid) => {
                let (pencils, answers) = (&mut pencils, &mut answers);
                let sampler = Sampler::Mode(hybrid);
                refined.extend(answer_lines(
                    &sampler, asks, pencils, &lines, answers, checkpoint,
                )?);
            }
            Err(why) => refuse_where(
                &pencils,
                asks,
                &PencilError::Mode(why.clone()),
                &mut answers,
            ),
        }
    }
    let hybrid_in = |mode: Mode| {
        let (_, hybrid) = (hybrids.iter().find(|(m, _)| *m == mode)).expect("every mode");
        (hybrid.as_ref()).expect("pencils in a mode that no mode answers were refused above")
    };
    let coarse = OnceLock::new();
    let coarse =
        || coarse.get_or_init(|| CoarseAnswerer::new(index, pyramids.pyramids(), tolerance));
    let alone = |pencil: &Pencil| match (pencil.method, pencil.mode) {
        // Coarse pencils are approximate or in no mode (`validate`
        // refuses certified ones).
        (Method::Coarse, mode) => coarse().estimate_until(pencil, mode.map(hybrid_in), checkpoint),
        (Method::Samples | Method::Snapped, None) => {
            pencil.estimate_until(approximate(index, pencil, tolerance), checkpoint)
        }
        (Method::Samples | Method::Snapped, Some(mode)) => {
            pencil.estimate_until(in_mode(hybrid_in(mode)), checkpoint)
        }
    };
    // Pencils answered alone go in order of their axis's nearest direction,
    // so that consecutive ones read the same frames' columns and pyramids
    // (coarse pencils from random points of the breakfast room to its
    // light ran 1.4–1.6× slower in their callers' order); answers come
    // back in the callers' order.
    let places = by_axis_direction(&index.directions, &pencils, &answers);
    let mut pencils: Vec<_> = pencils.into_iter().map(Some).collect();
    let ordered: Vec<_> = (places.iter()).flat_map(|&n| pencils[n].take()).collect();
    let answered_alone: Vec<_> = (ordered.into_par_iter())
        .map(|pencil| estimate_one(pencil, checkpoint, alone))
        .collect::<Result<_, _>>()?;
    for (n, answer) in places.into_iter().zip(answered_alone) {
        answers[n] = Some(answer);
    }
    for (n, report) in refined {
        if let Some(Ok(answer)) = &mut answers[n] {
            answer.coarse = Some(report);
        }
    }
    Ok((answers.into_iter())
        .map(|a| a.expect("every pencil is answered"))
        .collect())
}

/// The places of the pencils not yet answered, ordered by the member
/// nearest to the axis between their ends' centres (refused pencils
/// first); ties keep the callers' order.
fn by_axis_direction(
    directions: &DirectionSet,
    pencils: &[Result<Pencil, PencilError>],
    answers: &[Option<Result<PencilAnswer, PencilError>>],
) -> Vec<usize> {
    let nearest = |n: usize| match &pencils[n] {
        Ok(p) => {
            let axis = p.to.centre() - p.from.centre();
            match axis.length_squared() > 0.0 && axis.is_finite() {
                true => directions.nearest(axis) + 1,
                false => 0,
            }
        }
        Err(_) => 0,
    };
    let mut places: Vec<(usize, usize)> = (0..pencils.len())
        .into_par_iter()
        .filter(|&n| answers[n].is_none())
        .map(|n| (nearest(n), n))
        .collect();
    places.sort_unstable();
    places.into_iter().map(|(_, n)| n).collect()
}

/// Each snapped pencil's [lines, one per direction cell](snap::CellLines);
/// one that has none (between two points, from a pivot in the other end's
/// plane, or through fewer than [`snap::FEWEST_AGREEING`] cells) is sampled
/// as drawn instead ([`Method::Samples`]).
fn cell_lines(
    directions: &DirectionSet,
    pencils: &mut [Result<Pencil, PencilError>],
) -> Vec<Option<CellLines>> {
    pencils
        .par_iter_mut()
        .map(|pencil| {
            let pencil = pencil.as_mut().ok()?;
            if pencil.method != Method::Snapped {
                return None;
            }
            let most = pencil.budget.max_segments() as usize;
            let lines = CellLines::of(pencil, directions, most);
            if lines.is_none() {
                pencil.method = Method::Samples;
            }
            lines
        })
        .collect()
}

/// The snapped pencils that `asks` with `lines`, answered by them into
/// their places in `answers` where their lines (at least
/// [`snap::FEWEST_AGREEING`]) agree (all free or all blocked). Where they
/// differ, an edge of a shadow crosses the pencil, which lines a cell apart
/// place coarsely: such a pencil is sampled as drawn instead
/// ([`Method::Samples`], left unanswered here), and its place is returned
/// with the report its answer is to carry.
fn answer_lines<C: Columns, K: Checkpoint>(
    sampler: &Sampler<'_, C>,
    asks: impl Fn(&Pencil) -> bool,
    pencils: &mut [Result<Pencil, PencilError>],
    lines: &[Option<CellLines>],
    answers: &mut [Option<Result<PencilAnswer, PencilError>>],
    checkpoint: &K,
) -> Result<Vec<(usize, CoarseReport)>, K::Stopped> {
    let places: Vec<usize> = (0..pencils.len())
        .filter(|&n| lines[n].is_some() && answers[n].is_none())
        .filter(|&n| pencils[n].as_ref().is_ok_and(&asks))
        .collect();
    let asked: Vec<&CellLines> = (places.iter()).flat_map(|&n| lines[n].as_ref()).collect();
    let answered = snap::answer_lines_until(sampler, &asked, checkpoint)?;
    let mut refined = Vec::new();
    for ((n, pencil_lines), answered) in places.into_iter().zip(asked).zip(answered) {
        let Ok(pencil) = &mut pencils[n] else {
            continue;
        };
        let occluded = &answered.occluded;
        let agree = occluded.iter().all(|&o| o == occluded[0]);
        let report = CoarseReport {
            confidence: f64::from(u8::from(agree)),
            sub_pencils: occluded.len() as u32,
            levels: u32::from(!agree),
        };
        if agree {
            let answer = pencil_lines.answer(pencil, !occluded[0]);
            let answer = PencilAnswer {
                coarse: Some(report),
                classes: answered.classes,
                ..answer
            };
            answers[n] = Some(answer.check_finite());
        } else {
            pencil.method = Method::Samples;
            refined.push((n, report));
        }
    }
    Ok(refined)
}

/// The pencils that `asks`, refused with `error`.
fn refuse_where(
    pencils: &[Result<Pencil, PencilError>],
    asks: impl Fn(&Pencil) -> bool,
    error: &PencilError,
    answers: &mut [Option<Result<PencilAnswer, PencilError>>],
) {
    for (pencil, answer) in pencils.iter().zip(answers) {
        if pencil.as_ref().is_ok_and(&asks) {
            *answer = Some(Err(error.clone()));
        }
    }
}

/// [`approximate_all_until`] without a checkpoint.
pub fn approximate_all<C: Columns>(
    index: &Index<C>,
    pyramids: &impl PyramidSource,
    reference: Option<&Reference>,
    queries: &[PencilQuery],
    tolerance: f64,
) -> Vec<Result<PencilAnswer, PencilError>> {
    let Ok(answers) = approximate_all_until(index, pyramids, reference, queries, tolerance, &Never);
    answers
}

/// Validate each query and answer it with `estimate`, in parallel.
fn estimate_all_until<K: Checkpoint>(
    queries: &[PencilQuery],
    origin: DVec3,
    checkpoint: &K,
    estimate: impl Fn(&Pencil) -> Result<PencilAnswer, K::Stopped> + Sync,
) -> Result<Vec<Result<PencilAnswer, PencilError>>, K::Stopped> {
    queries
        .par_iter()
        .map(|q| estimate_one(q.validate(origin), checkpoint, &estimate))
        .collect()
}

/// One validated query answered by `estimate` after passing `checkpoint`;
/// a query refused for its input, or for form factors that overflow, is
/// answered with the refusal.
fn estimate_one<K: Checkpoint>(
    pencil: Result<Pencil, PencilError>,
    checkpoint: &K,
    estimate: impl Fn(&Pencil) -> Result<PencilAnswer, K::Stopped>,
) -> Result<Result<PencilAnswer, PencilError>, K::Stopped> {
    checkpoint.check()?;
    match pencil {
        Ok(pencil) => Ok(estimate(&pencil)?.check_finite()),
        Err(e) => Ok(Err(e)),
    }
}

impl PencilAnswer {
    /// The answer, if every number in it is finite (JSON has no NaN or ∞).
    fn check_finite(self) -> Result<Self, PencilError> {
        let [lo, hi] = self.ci95;
        let [wide_lo, wide_hi] = self.ci95_with_discretization;
        let estimates = [
            self.visibility,
            self.std_error,
            lo,
            hi,
            self.discretization,
            wide_lo,
            wide_hi,
        ];
        let form_factors = self.form_factors.iter().flat_map(|f| {
            [
                f.unoccluded,
                f.unoccluded_std_error,
                f.weighted,
                f.weighted_std_error,
            ]
        });
        let confidence = self.coarse.iter().map(|c| c.confidence);
        let finite = (estimates.into_iter())
            .chain(form_factors)
            .chain(confidence)
            .all(f64::is_finite);
        match finite {
            true => Ok(self),
            false => Err(PencilError::NotFinite),
        }
    }
}

/// The 95% interval of a visibility estimated from `segments` samples with
/// replicate standard error `std_error`, widened by `widen` on both sides
/// and clamped to [0, 1]: Student's t over the replicates, except where
/// every sample agreed (visibility 0 or 1, no spread). There the replicate
/// interval would have no width whatever the sample count, and the exact
/// binomial (Clopper–Pearson) interval of `segments` equal outcomes is
/// used: [(2.5%)^(1/n), 1] for n free samples (≈ 1 − 3.7/n), mirrored for
/// n blocked ones.
fn interval(visibility: f64, std_error: f64, segments: u32, widen: f64) -> [f64; 2] {
    let [below, above] = reaches(visibility, std_error, segments);
    [
        (visibility - below - widen).max(0.0),
        (visibility + above + widen).min(1.0),
    ]
}

/// How far [`interval`] reaches below and above the visibility, unclamped.
fn reaches(visibility: f64, std_error: f64, segments: u32) -> [f64; 2] {
    let unanimous = std_error == 0.0 && (visibility == 0.0 || visibility == 1.0);
    if !unanimous || segments == 0 {
        return [T_975 * std_error; 2];
    }
    let reach = unanimous_reach(segments);
    match visibility == 1.0 {
        true => [reach, 0.0],
        false => [0.0, reach],
    }
}

/// How far the 95% interval of a proportion reaches from 1 (or 0) when all
/// of `n` samples were free (or blocked): Clopper–Pearson's 1 − 2.5%^(1/n).
pub(super) fn unanimous_reach(n: u32) -> f64 {
    1.0 - 0.025f64.powf(1.0 / f64::from(n))
}

/// Mean and standard error of the mean of replicate values.
fn mean_and_error<const N: usize>(values: [f64; N]) -> (f64, f64) {
    let n = N as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (variance / n).sqrt())
}

/// The scramble of replicate `r` for a query seed (splitmix-style mixing, so
/// neighbouring seeds give unrelated scrambles).
fn scramble_seed(seed: u32, r: u32) -> u32 {
    let mut x = (u64::from(seed) << 32 | u64::from(r)).wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (x ^ (x >> 31)) as u32
}

/// Approximate segment answers from an index: the pencil's direction mode
/// and variant, and where `compared` the runner-up direction's grid for
/// the discretization term (the alternative is the answer itself elsewhere).
pub fn approximate<'a, C: Columns>(
    index: &'a Index<C>,
    pencil: &Pencil,
    tolerance: f64,
) -> impl Fn(&LocalSegment, bool) -> SegmentAnswer + use<'a, C> {
    let options = QueryOptions {
        variant: pencil.variant,
        endpoint_tolerance: tolerance,
    };
    let answerer = index.answerer(options, pencil.directions);
    move |seg, compared| {
        let delta = seg.p1 - seg.p0;
        if delta == DVec3::ZERO {
            return SegmentAnswer::settled(1.0);
        }
        let visibility = answerer.answer(seg).visibility;
        let alternative = match compared.then(|| runner_up(index, delta)).flatten() {
            Some(k) => f64::from(u8::from(!index.occluded_in(k, seg, &options))),
            None => visibility,
        };
        SegmentAnswer {
            visibility,
            alternative,
            class: None,
        }
    }
}

/// Segment answers in `hybrid`'s mode, each with its class (sampled
/// pencils, and coarse pencils' leaves, in a mode). A proven answer, or
/// the reference's, is the same in every grid, so the alternative is the
/// runner-up grid's answer in the same mode only where the segment is
/// compared and approximate mode guessed it: δ counts the guesses that
/// depend on the grid, and is 0 in certified mode, which guesses none.
pub(super) fn in_mode<'a, C: Columns>(
    hybrid: &'a Hybrid<'a, C>,
) -> impl Fn(&LocalSegment, bool) -> SegmentAnswer + Sync + 'a {
    move |segment, compared| {
        let visible = |flags| f64::from(u8::from(!hybrid.resolve(segment, flags)));
        let flags = hybrid.flags(segment);
        let visibility = visible(flags);
        let guessed = hybrid.mode == Mode::Approximate && flags.class() == Class::Unsure;
        let alternative = match compared && guessed {
            true => visible(Flags(runner_up_look_up(hybrid, segment))),
            false => visibility,
        };
        SegmentAnswer {
            visibility,
            alternative,
            class: Some(flags.class()),
        }
    }
}

/// A segment's look-up in `hybrid`'s mode in the grid of its runner-up
/// direction (where every interpolation member is the nearest, the
/// nearest's); 0 where it maps to nothing.
fn runner_up_look_up<C: Columns>(hybrid: &Hybrid<'_, C>, segment: &LocalSegment) -> u64 {
    // Only a segment with a part has a direction to ask the runner-up of.
    if hybrid.index.near_part(segment).is_none() {
        return 0;
    }
    let mapped = match runner_up(hybrid.index, segment.p1 - segment.p0) {
        Some(k) => hybrid.map_in(k, segment),
        None => hybrid.map(segment),
    };
    mapped.map_or(0, |mapped| hybrid.look_up(&mapped))
}

/// The heaviest interpolation member other than the nearest direction.
fn runner_up<C>(index: &Index<C>, delta: DVec3) -> Option<usize> {
    let nearest = index.directions.nearest(delta);
    index
        .directions
        .interpolate(delta)
        .into_iter()
        .filter(|&(k, _)| k != nearest)
        .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        .map(|(k, _)| k)
}

/// Exact segment answers (the same samples, exact segment tests).
pub fn exact(reference: &Reference) -> impl Fn(&LocalSegment, bool) -> SegmentAnswer + '_ {
    move |seg, _| SegmentAnswer::settled(reference.answer(seg).visibility)
}
