//! Sure or unsure: what the archive proves about a segment, and the two
//! modes that answer from there.
//!
//! An archive built with [`Proofs`] holds, beside the columns it guesses
//! with (its slicing rule's), two layers per frame:
//!
//! * the **conservative** occupancy (every voxel a triangle meets): a piece
//!   of a segment whose voxels are all empty there meets no triangle;
//! * the **opaque stretches** (`slice::opaque`), one layer per length m in
//!   [`STRETCH_SLABS`]: voxel (i, j, s) of the m-layer is opaque when every
//!   line within [`Proofs::cone`] of the frame's direction that spans depths
//!   [s, s + m] and is inside pixel (i, j) at some depth of them meets a
//!   triangle there.
//!
//! A segment is walked once, traced (every pixel its projection crosses)
//! and untrimmed, over its part [ε, 1 − ε] (ε: the reference's
//! [`ENDPOINT_TRIM`]), in three pieces: two **end zones** of `zone` length
//! each (the endpoint tolerance, in voxel edges) and the **middle**. Each
//! piece that meets a conservative voxel is *touched*. The middle is
//! *proven occluded* when it crosses an opaque stretch lying strictly inside
//! its depth range and its direction is within the cone. So, in the walk's
//! [`Flags`]: occluded (an opaque stretch), free (nothing touched), free but
//! for its ends (what it touches lies in its end zones, or before its first
//! and after its last *clear stretch* reaching into the middle: a surface
//! it leaves or reaches, however grazing), or unsure (the middle touched
//! between two clear stretches, or none clear, and no stretch proven). A
//! clear stretch is a pixel crossed that holds no conservative voxel over
//! the depths crossed there; where no pixel is, a voxel crossed that is
//! empty (a short ray off a surface crosses one or two pixels, all holding
//! the surface's voxels, and then empty voxels above it).
//!
//! **Exact ends.** The ends of a segment free but for them — a shadow ray's
//! own surface, an ambient-occlusion ray's short reach, the voxels a grazing
//! ray shares with the surface it leaves — are answered by the exact
//! reference on those stretches alone ([`Reference::occluded_span`], cast
//! along the same ray as the whole segment, each reaching through a clear
//! stretch beyond what is touched), so a ray leaving a surface is right at any
//! angle and length, at the price of short ray casts.
//!
//! **Modes.** [`Mode::Certified`] answers an unsure segment with the exact
//! reference (so every answer equals it, the proofs being sound);
//! [`Mode::Approximate`] casts its touched ends as above and guesses from
//! the guess columns what lies between: the same walk records both.

use serde::{Deserialize, Serialize};

use super::{Index, LocalSegment, Mapped, PixelWalk, clip_to_image, slice_range};
use arrayvec::ArrayVec;

use crate::encoding::{Columns, PrefetchStage};
use crate::frame::Frame;
use crate::reference::{ENDPOINT_TRIM, Reference};

/// How unsure segments are answered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// By the archive's best guess (its slicing rule's columns): fast.
    #[default]
    Approximate,
    /// By the exact reference: every answer equals it.
    Certified,
}

impl Mode {
    /// The name on the wire and in the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Self::Approximate => "approximate",
            Self::Certified => "certified",
        }
    }
}

/// The layers that let an archive prove answers: per frame, like
/// [`Index::columns`].
#[derive(Clone, Debug, PartialEq)]
pub struct Proofs<C> {
    /// Conservative occupancy; `None` when the index's columns are
    /// conservative themselves.
    pub conservative: Option<Vec<C>>,
    /// Opaque stretches, one layer per length, lengths rising.
    pub opaque: Vec<Stretches<C>>,
    /// Radians: the stretches are opaque to lines within this angle of
    /// their frame's direction (the direction set's worst angle when built).
    pub cone: f64,
}

/// The lengths m (in slabs) of the opaque-stretch layers an archive stores:
/// a wall tilted from a frame's image plane spans more than one slab over a
/// pixel, so only a longer stretch proves it.
pub const STRETCH_SLABS: [u32; 3] = [1, 4, 16];

/// One opaque-stretch layer: voxel (i, j, s) says that every line within
/// the cone spanning depths [s, s + m] and crossing pixel (i, j) at some
/// depth of it meets a triangle there (`slice::opaque`).
#[derive(Clone, Debug, PartialEq)]
pub struct Stretches<C> {
    /// m, in slabs.
    pub slabs: u32,
    /// Per frame, like [`Index::columns`].
    pub frames: Vec<C>,
}

impl<C> Proofs<C> {
    /// The same proofs with each layer re-encoded.
    pub fn map_layers<D>(&self, encode: impl Fn(&C) -> D) -> Proofs<D> {
        Proofs {
            conservative: self
                .conservative
                .as_ref()
                .map(|layer| layer.iter().map(&encode).collect()),
            opaque: self
                .opaque
                .iter()
                .map(|layer| Stretches {
                    slabs: layer.slabs,
                    frames: layer.frames.iter().map(&encode).collect(),
                })
                .collect(),
            cone: self.cone,
        }
    }
}

/// What one walk found about a segment: classification bits in the low
/// byte, and where its first clear stretch ends and its last one begins
/// ([`Flags::clear_between`]). [`Flags::FREE`] is nothing found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Flags(pub u64);

/// How far past its stretch's inner end, in the walked part's parameter,
/// each cast of [`Class::FreeButEnds`] reaches. Casting more of [ε, 1 − ε]
/// finds only hits that the whole cast finds, and the margin keeps a hit on
/// a stretch's border — a pixel corner the walk crosses in a cell of no
/// length, an end zone's bound — clear of the f32 rounding of the cast's
/// end (about 10⁻⁷ of the ray's length and origin).
const CAST_SLACK: f64 = 1e-4;

/// Where the stretch proven free between a segment's touched ends is
/// shorter than this share of the walked part, the reference casts the
/// segment whole instead of its two ends.
const WHOLE_CAST_BELOW: f64 = 0.5;

/// Steps of the walked part's parameter in a stored clear mark (24 bits).
const CLEAR_STEPS: f64 = ((1u64 << 24) - 1) as f64;

impl Flags {
    /// Nothing touched: provably free.
    pub const FREE: Self = Self(0);
    /// The first end zone meets a conservative voxel.
    pub const FIRST_END: u64 = 1;
    /// The second end zone meets a conservative voxel.
    pub const SECOND_END: u64 = 2;
    /// The middle meets a conservative voxel.
    pub const MIDDLE: u64 = 4;
    /// The middle crosses an opaque stretch: provably occluded.
    pub const OPAQUE: u64 = 8;
    /// Too short for a middle: the first end zone is the whole segment.
    pub const SHORT: u64 = 16;
    /// A guess voxel lies in the middle between two clear pixels reaching
    /// into it: the approximate guess for an unsure segment is occluded.
    pub const GUESSED: u64 = 32;
    /// Some stretch reaching into the middle is clear: a pixel crossed (or
    /// the part outside the frame's box), or where no pixel is, a voxel
    /// crossed (then only if [`INTERIOR`](Self::INTERIOR) is not set).
    pub const CLEARED: u64 = 64;
    /// A stretch of the middle between two clear stretches meets a
    /// conservative voxel. Without it, what a [`CLEARED`](Self::CLEARED)
    /// walk touches lies in its end zones or before its first clear
    /// stretch or after its last: the stretches from each end that the
    /// reference answers ([`Class::FreeButEnds`]).
    pub const INTERIOR: u64 = 128;

    fn has(self, bits: u64) -> bool {
        self.0 & bits != 0
    }

    /// With [`CLEARED`](Self::CLEARED): where, in the walked part's
    /// parameter, the first clear stretch ends (rounded up) and the last
    /// one begins (rounded down). The stretches outside these cover what
    /// the segment touches from each end on and reach a whole clear stretch
    /// beyond it, so a hit on a clear stretch's border, or on the frame's
    /// box (outside which all counts as clear), is not left to the rounding
    /// of a cast's end.
    pub fn clear_between(self) -> (f64, f64) {
        let mark = |shift: u32| ((self.0 >> shift) & 0xff_ffff) as f64 / CLEAR_STEPS;
        (mark(8), mark(32))
    }

    fn with_clear(self, first: f64, last: f64) -> Self {
        let mark = |t: f64| t.clamp(0.0, 1.0) * CLEAR_STEPS;
        let (first, last) = (mark(first).ceil() as u64, mark(last).floor() as u64);
        Self(self.0 | Self::CLEARED | first << 8 | last << 32)
    }

    /// The class these flags put a segment in.
    pub fn class(self) -> Class {
        let ends_only = self.has(Self::CLEARED) && !self.has(Self::INTERIOR);
        if self.has(Self::OPAQUE) {
            Class::Occluded
        } else if self.has(Self::MIDDLE) && !ends_only {
            Class::Unsure
        } else if self.has(Self::MIDDLE | Self::FIRST_END | Self::SECOND_END) {
            Class::FreeButEnds
        } else {
            Class::Free
        }
    }
}

/// What the archive alone knows about a segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Class {
    /// Every voxel it crosses is empty: provably free.
    Free,
    /// Provably free but for its ends, which the reference answers: its end
    /// zones, and what it touches from each end on up to its first and from
    /// its last clear stretch reaching into the middle (the surface a ray
    /// leaves at a grazing angle stays in its voxels beyond the end zone),
    /// each cast on through that clear stretch.
    FreeButEnds,
    /// It crosses an opaque stretch: provably occluded.
    Occluded,
    /// Neither.
    Unsure,
}

/// How many segments of a batch fell in each [`Class`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct ClassCounts {
    /// Provably free.
    pub free: u64,
    /// Provably free but for their ends (answered exactly): the end zones
    /// and the stretches touched from each end on.
    pub free_but_ends: u64,
    /// Provably occluded.
    pub occluded: u64,
    /// Answered by the reference (certified) or the guess (approximate).
    pub unsure: u64,
}

impl ClassCounts {
    /// The counts of `flags`.
    pub fn of(flags: &[Flags]) -> Self {
        let mut counts = Self::default();
        flags.iter().for_each(|f| counts.add(f.class()));
        counts
    }

    /// Count one segment of `class`.
    pub fn add(&mut self, class: Class) {
        *match class {
            Class::Free => &mut self.free,
            Class::FreeButEnds => &mut self.free_but_ends,
            Class::Occluded => &mut self.occluded,
            Class::Unsure => &mut self.unsure,
        } += 1;
    }

    /// Segments counted.
    pub fn total(&self) -> u64 {
        self.free + self.free_but_ends + self.occluded + self.unsure
    }
}

impl std::ops::AddAssign for ClassCounts {
    fn add_assign(&mut self, other: Self) {
        self.free += other.free;
        self.free_but_ends += other.free_but_ends;
        self.occluded += other.occluded;
        self.unsure += other.unsure;
    }
}

/// The ε-trimmed part of a segment that the walk classifies: what the
/// reference tests of it.
#[inline]
pub(crate) fn trimmed(segment: &LocalSegment) -> LocalSegment {
    let delta = segment.p1 - segment.p0;
    LocalSegment {
        p0: segment.p0 + delta * ENDPOINT_TRIM,
        p1: segment.p0 + delta * (1.0 - ENDPOINT_TRIM),
    }
}

impl<C: Columns> Index<C> {
    /// Walk a segment [mapped](Index::map_nearest) from its [`trimmed`]
    /// part, with end zones of `zone` local units.
    /// `cone_cos2`: cos² of [`Proofs::cone`]; `mode`: where the walk may stop.
    pub(crate) fn classify_mapped(
        &self,
        proofs: &Proofs<C>,
        mapped: &Mapped,
        zone: f64,
        cone_cos2: f64,
        mode: Mode,
    ) -> Flags {
        let Mapped { k, q0, q1 } = *mapped;
        let frame = &self.frames[k];
        let layers = self.layers(proofs, k);
        let delta = q1 - q0;
        let world = delta * frame.voxel;
        let length = world.length();
        let end = zone / length;
        let within_cone = world.z * world.z >= cone_cos2 * length * length;
        layers.walk(q0, delta, end, within_cone, mode)
    }
}

impl<C> Index<C> {
    /// Frame `k`'s layers.
    fn layers<'a>(&'a self, proofs: &'a Proofs<C>, k: usize) -> Layers<'a, C> {
        Layers {
            frame: &self.frames[k],
            conservative: proofs.conservative.as_ref().map(|l| &l[k]),
            opaque: &proofs.opaque,
            k,
            guess: &self.columns[k],
        }
    }
}

/// One frame's layers, as one walk reads them.
struct Layers<'a, C> {
    frame: &'a Frame,
    /// `None`: the guess columns are conservative.
    conservative: Option<&'a C>,
    opaque: &'a [Stretches<C>],
    /// The frame's index, in `opaque`.
    k: usize,
    guess: &'a C,
}

impl<'a, C: Columns> Layers<'a, C> {
    /// The flags of `q0 + delta·t`, t ∈ [0, 1], with end zones of `end` in t.
    /// The walk stops once the answer is settled: at an opaque stretch, or
    /// in [`Mode::Approximate`] at a guess voxel between clear pixels. In
    /// [`Mode::Certified`] it walks on past touched pixels that prove
    /// nothing, since a later one may prove the segment occluded (with the
    /// sheets' proofs this halved Sponza's unsure share at the same speed:
    /// the pixels walked cost less than the reference casts saved).
    fn walk(
        &self,
        q0: glam::DVec3,
        delta: glam::DVec3,
        end: f64,
        within_cone: bool,
        mode: Mode,
    ) -> Flags {
        let short = end >= 0.5;
        let (middle_from, middle_to) = (end, 1.0 - end);
        let walked = Walked {
            q0,
            delta,
            middle: (middle_from, middle_to),
            approximate: mode == Mode::Approximate,
        };
        // The middle's depth range, where opaque stretches must lie.
        let middle = walked.depths(middle_from, middle_to);
        let mut flags = if short { Flags::SHORT } else { 0 };
        let Some(((start, stop), cells)) = crossings(self.frame, q0, delta) else {
            return Flags(flags);
        };
        // Clear stretches: the first and the last; a touched stretch or a
        // guess voxel after the first counts once another clear stretch
        // follows it (outside the box is clear).
        let mut clear = Clear::new(start, walked.middle);
        for (i, j, t0, t1) in cells {
            if short {
                if self.touches(i, j, walked.depths(t0, t1)) {
                    return Flags(flags | Flags::FIRST_END);
                }
                continue;
            }
            let mut touched = false;
            for (from, to, bit) in [
                (0.0, middle_from, Flags::FIRST_END),
                (middle_to, 1.0, Flags::SECOND_END),
            ] {
                let (from, to) = (t0.max(from), t1.min(to));
                if from <= to && self.touches(i, j, walked.depths(from, to)) {
                    flags |= bit;
                    touched = true;
                }
            }
            let (from, to) = (t0.max(middle_from), t1.min(middle_to));
            if from <= to {
                let (z0, z1) = walked.depths(from, to);
                if self.touches(i, j, (z0, z1)) {
                    flags |= Flags::MIDDLE;
                    touched = true;
                    if within_cone && self.opaque_between(i, j, (z0, z1), middle) {
                        return Flags(flags | Flags::OPAQUE);
                    }
                    clear.touched();
                    if walked.approximate && clear.guessing() && self.guessed(i, j, (z0, z1)) {
                        clear.guess.pending = true;
                    }
                }
            }
            if !touched {
                clear.pixel(t0, t1);
                if clear.guess.seen {
                    break;
                }
            } else if clear.needs_voxels() {
                clear.keep_touched((i, j, t0, t1));
            }
        }
        if stop < 1.0 {
            clear.pixel(stop, 1.0);
        }
        let voxels = match (clear.needs_voxels(), &clear.touched_before) {
            (true, Some(touched)) => Some(self.voxel_split(touched, &walked)),
            _ => None,
        };
        clear.into_flags(Flags(flags), voxels)
    }

    /// The split by clear voxels of a walk whose pixels are none clear (but
    /// in its end zones, which do not count): its touched pixels' voxels in
    /// order.
    fn voxel_split(&self, touched: &[Crossing], walked: &Walked) -> Split {
        let mut split = Split::new(walked.middle);
        for &(i, j, t0, t1) in touched {
            self.clear_voxels(i, j, (t0, t1), walked, &mut split);
            if split.touch.seen {
                break; // it cannot split the segment any more
            }
        }
        split
    }

    /// Pixel (i, j), crossed over [t0, t1] and touched there, told to
    /// `split` voxel by voxel: a voxel of it the walk crosses may still be
    /// clear (a ray leaving a surface crosses the surface's own voxels and
    /// then empty ones in the same pixel), and a clear voxel proves its
    /// stretch free as a clear pixel does. In the walk's order; a column of
    /// more than [`RUNS_WITHIN`](crate::encoding::RUNS_WITHIN) runs
    /// there counts as touched throughout.
    fn clear_voxels(
        &self,
        i: u32,
        j: u32,
        (t0, t1): (f64, f64),
        walked: &Walked,
        split: &mut Split,
    ) {
        let (mf, mt) = walked.middle;
        // A touched stretch counts where it meets the middle: the end
        // zones are cast whatever they hold.
        let touch = |split: &mut Split, ta: f64, tb: f64| {
            if ta.max(mf) <= tb.min(mt) {
                split.touched();
            }
        };
        let (za, zb) = walked.depths(t0, t1);
        let runs = slice_range(za, zb, self.frame.slices)
            .and_then(|(s1, s2)| self.layer().runs_within(i, j, s1, s2));
        let (Some(runs), true) = (runs, walked.delta.z != 0.0) else {
            return touch(split, t0, t1);
        };
        // Each run's range of t (clamped, so never reversed by rounding).
        let at = |z: f64| (z - walked.q0.z) / walked.delta.z;
        let pieces = runs.as_slice().iter().map(|&[first, last]| {
            let (a, b) = (at(f64::from(first)), at(f64::from(last) + 1.0));
            (a.min(b).clamp(t0, t1), a.max(b).clamp(t0, t1))
        });
        let mut cursor = t0;
        let mut visit = |(ta, tb): (f64, f64)| {
            if ta > cursor {
                split.stretch(cursor, ta);
            }
            touch(split, ta, tb);
            cursor = cursor.max(tb);
        };
        match walked.delta.z > 0.0 {
            true => pieces.for_each(&mut visit),
            false => pieces.rev().for_each(&mut visit),
        }
        if cursor < t1 {
            split.stretch(cursor, t1);
        }
    }

    /// The conservative layer.
    fn layer(&self) -> &'a C {
        self.conservative.unwrap_or(self.guess)
    }

    /// Call `f` with the arrays of the layers a walk reads, for streaming:
    /// the conservative columns, then each opaque-stretch layer's.
    fn arrays<'s>(&self, f: &mut dyn FnMut(&'s [u8]))
    where
        'a: 's,
    {
        self.layer().arrays(f);
        self.opaque
            .iter()
            .for_each(|layer| layer.frames[self.k].arrays(f));
    }

    /// Is a guess voxel of pixel (i, j) within depths `z0..=z1`?
    fn guessed(&self, i: u32, j: u32, (z0, z1): (f64, f64)) -> bool {
        match self.conservative {
            None => true, // the guess columns are what `touches` just read
            Some(_) => occupied(self.guess, self.frame, i, j, z0, z1),
        }
    }

    /// Is a conservative voxel of pixel (i, j) within depths `z0..=z1`?
    fn touches(&self, i: u32, j: u32, (z0, z1): (f64, f64)) -> bool {
        occupied(self.layer(), self.frame, i, j, z0, z1)
    }

    /// Does the middle cross an opaque stretch in pixel (i, j) there, at
    /// depths [z0, z1]? For m slabs, some s with [s, s + m] meeting
    /// [z0, z1] and strictly inside the middle's depth range [za, zb].
    /// The longest stretches are asked first: on Sponza's uniform segments
    /// the 16-layer proves 89% of the pixels proven, so this order reads
    /// 22% fewer columns than the shortest first.
    fn opaque_between(&self, i: u32, j: u32, (z0, z1): (f64, f64), (za, zb): (f64, f64)) -> bool {
        let top = f64::from(self.frame.slices) - 1.0;
        self.opaque.iter().rev().any(|layer| {
            let m = f64::from(layer.slabs);
            let lo = (za.floor() + 1.0).max(z0.ceil() - m).max(0.0);
            let hi = (zb.ceil() - 1.0 - m).min(z1.floor()).min(top);
            // `as` after the clamps: both in [0, slices − 1] when lo ≤ hi.
            lo <= hi && layer.frames[self.k].occluded(i, j, lo as u32, hi as u32)
        })
    }
}

/// What a walk's pixels share: the walked part `q0 + delta·t`, t ∈ [0, 1],
/// its middle's range of t, and whether it looks for guess voxels
/// ([`Mode::Approximate`]).
struct Walked {
    q0: glam::DVec3,
    delta: glam::DVec3,
    middle: (f64, f64),
    approximate: bool,
}

impl Walked {
    /// The depths spanned over t ∈ [from, to], in ascending order.
    fn depths(&self, from: f64, to: f64) -> (f64, f64) {
        let (z0, z1) = (
            self.q0.z + self.delta.z * from,
            self.q0.z + self.delta.z * to,
        );
        (z0.min(z1), z0.max(z1))
    }
}

/// A pixel (i, j) crossed and the range [t0, t1] of the parameter spent in it.
type Crossing = (u32, u32, f64, f64);

/// The pixels that `q0 + delta·t`, t ∈ [0, 1], crosses inside the frame;
/// and the range of t inside the frame's box. `None` when it misses the box.
fn crossings(
    frame: &Frame,
    q0: glam::DVec3,
    delta: glam::DVec3,
) -> Option<((f64, f64), impl Iterator<Item = Crossing> + '_)> {
    let (start, stop) = clip_to_image(frame, q0, delta, 0.0, 1.0)?;
    // Walked afresh over [0, 1] (see `traced`), then mapped back.
    let mut cells = PixelWalk::new(q0 + delta * start, delta * (stop - start), frame);
    let back = move |t: f64| start + (stop - start) * t.min(1.0);
    let visits = std::iter::from_fn(move || cells.next(frame))
        .map(move |(i, j, t0, t1)| (i, j, back(t0), back(t1)));
    Some(((start, stop), visits))
}

fn occupied<C: Columns>(layer: &C, frame: &Frame, i: u32, j: u32, z0: f64, z1: f64) -> bool {
    slice_range(z0, z1, frame.slices).is_some_and(|(s1, s2)| layer.occluded(i, j, s1, s2))
}

/// The clear stretches of a walk, as it goes: its clear pixels, and where
/// no pixel is clear, its clear voxels.
struct Clear {
    /// Clear pixels (and the part outside the frame's box).
    pixels: Split,
    /// The touched pixels crossed while no pixel is clear: their clear
    /// voxels split a segment none of whose pixels is clear (a short ray
    /// off a surface, whose pixels all hold some of the surface's voxels),
    /// read once the walk ends so (a walk proven occluded, or reaching a
    /// clear pixel, never reads them); `None` once there are more than
    /// [`TOUCHED_KEPT`].
    touched_before: Option<ArrayVec<Crossing, TOUCHED_KEPT>>,
    /// A guess voxel between two clear pixels.
    guess: BetweenClear,
}

/// Touched pixels a walk keeps for its clear voxels: ambient-occlusion
/// rays cross one to three.
const TOUCHED_KEPT: usize = 8;

/// Where a walk's clear stretches of one kind split it: the first and the
/// last, and whether the middle touches a conservative voxel between them.
/// Only stretches that reach into the middle count: the end zones are cast
/// whatever they hold, so a touched stretch of the middle with nothing but
/// end zone between it and its end belongs to that end's cast.
struct Split {
    /// The middle's range of t.
    middle: (f64, f64),
    /// Where the first clear stretch ends and the last one begins.
    first: Option<f64>,
    last: f64,
    /// A touched stretch of the middle between two clear ones.
    touch: BetweenClear,
}

/// Something a walk met after its first clear stretch, which lies between
/// two clear stretches once another follows it.
#[derive(Default)]
struct BetweenClear {
    /// Met since the last clear stretch.
    pending: bool,
    /// Met between two clear stretches.
    seen: bool,
}

impl BetweenClear {
    /// A clear stretch follows.
    fn settle(&mut self) {
        self.seen |= self.pending;
        self.pending = false;
    }
}

impl Split {
    fn new(middle: (f64, f64)) -> Self {
        Self {
            middle,
            first: None,
            last: 0.0,
            touch: BetweenClear::default(),
        }
    }

    /// Whether a clear stretch over [t0, t1] counts: it reaches into the middle.
    fn counts(&self, t0: f64, t1: f64) -> bool {
        let (from, to) = self.middle;
        t1 > from && t0 < to
    }

    /// A clear stretch over [t0, t1].
    fn stretch(&mut self, t0: f64, t1: f64) {
        if !self.counts(t0, t1) {
            return; // within an end zone
        }
        self.first.get_or_insert(t1);
        self.last = t0;
        self.touch.settle();
    }

    /// A stretch of the middle that meets a conservative voxel.
    fn touched(&mut self) {
        self.touch.pending |= self.first.is_some();
    }

    /// Whether it leaves every touched stretch of the middle to the ends.
    fn ends_only(&self) -> bool {
        self.first.is_some() && !self.touch.seen
    }
}

impl Clear {
    /// Before any pixel of a walk whose middle is `middle` (a range of t);
    /// the part enters the frame's box at `start` (what lies before is clear).
    fn new(start: f64, middle: (f64, f64)) -> Self {
        let mut clear = Self {
            pixels: Split::new(middle),
            touched_before: Some(ArrayVec::new()),
            guess: BetweenClear::default(),
        };
        if start > 0.0 {
            clear.pixel(0.0, start);
        }
        clear
    }

    /// Whether a guess voxel now could lie between two clear pixels.
    fn guessing(&self) -> bool {
        self.pixels.first.is_some() && !self.guess.seen
    }

    /// Whether the walk still needs the clear voxels of touched pixels:
    /// once a pixel is clear, the pixels split the segment or nothing does
    /// (a touched pixel of the middle between two clear pixels holds a
    /// touched voxel between clear voxels).
    fn needs_voxels(&self) -> bool {
        self.pixels.first.is_none()
    }

    /// A clear pixel (or the part outside the frame's box) over [t0, t1].
    fn pixel(&mut self, t0: f64, t1: f64) {
        self.pixels.stretch(t0, t1);
        if self.pixels.counts(t0, t1) {
            self.guess.settle();
        }
    }

    /// A pixel whose stretch of the middle meets a conservative voxel.
    fn touched(&mut self) {
        self.pixels.touched();
    }

    /// Keep a touched pixel crossed while no pixel is clear.
    fn keep_touched(&mut self, cell: Crossing) {
        let full = (self.touched_before.as_mut()).is_some_and(|kept| kept.try_push(cell).is_err());
        if full {
            self.touched_before = None;
        }
    }

    /// The flags of the walk: the clear pixels' split where a pixel is
    /// clear; where none is, the clear `voxels`' split if it leaves every
    /// touched stretch of the middle to the ends (else none, as without
    /// clear voxels: the guess for such a segment is the whole cast).
    fn into_flags(self, flags: Flags, voxels: Option<Split>) -> Flags {
        let split = match self.pixels.first {
            Some(_) => Some(&self.pixels),
            None => voxels.as_ref().filter(|split| split.ends_only()),
        };
        let Some((split, Some(first))) = split.map(|split| (split, split.first)) else {
            return flags;
        };
        let flags = flags.with_clear(first, split.last);
        let bit = |set: bool, bit: u64| if set { bit } else { 0 };
        Flags(
            flags.0 | bit(self.guess.seen, Flags::GUESSED) | bit(split.touch.seen, Flags::INTERIOR),
        )
    }
}

/// The discretization with its proofs and the exact reference, answering
/// in one [`Mode`].
pub struct Hybrid<'a, C> {
    /// The index asked; it has [`Proofs`].
    pub index: &'a Index<C>,
    proofs: &'a Proofs<C>,
    /// The exact reference over the scene the index was built from.
    pub reference: &'a Reference,
    /// How unsure segments are answered.
    pub mode: Mode,
    /// End-zone length, local units.
    zone: f64,
    /// cos² of the proofs' cone.
    cone_cos2: f64,
}

/// An index without proofs cannot classify.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "this archive holds no proof layers (built before format version 2, or with --no-proofs): \
     rebuild it with `qvis build` to answer in a mode"
)]
pub struct NoProofs;

impl<'a, C: Columns> Hybrid<'a, C> {
    /// Answer from `index` and `reference` in `mode`, with end zones of
    /// `end_edges` voxel edges (the endpoint tolerance).
    pub fn new(
        index: &'a Index<C>,
        reference: &'a Reference,
        mode: Mode,
        end_edges: f64,
    ) -> Result<Self, NoProofs> {
        let proofs = index.proofs.as_ref().ok_or(NoProofs)?;
        let edge = index
            .frames
            .iter()
            .map(|f| f.voxel.max_element())
            .fold(0.0, f64::max);
        Ok(Self {
            index,
            proofs,
            reference,
            mode,
            zone: edge * end_edges,
            cone_cos2: proofs.cone.cos().powi(2),
        })
    }

    /// The walk's flags for one segment (the per-segment path).
    pub fn flags(&self, segment: &LocalSegment) -> Flags {
        self.index
            .map_nearest(&trimmed(segment))
            .map_or(Flags::FREE, |mapped| self.flags_mapped(&mapped))
    }

    #[inline]
    pub(crate) fn flags_mapped(&self, mapped: &Mapped) -> Flags {
        self.index
            .classify_mapped(self.proofs, mapped, self.zone, self.cone_cos2, self.mode)
    }

    /// Prefetch what [`flags_mapped`](Self::flags_mapped) reads: the
    /// conservative columns.
    #[inline]
    pub(crate) fn prefetch(&self, k: usize, i: u32, j: u32, stage: PrefetchStage) {
        match &self.proofs.conservative {
            Some(layer) => layer[k].prefetch(i, j, stage),
            None => self.index.columns[k].prefetch(i, j, stage),
        }
    }

    /// [`Layers::arrays`] of frame `k`, for the engine to stream.
    pub(crate) fn streamed<'s>(&'s self, k: usize, f: &mut dyn FnMut(&'s [u8])) {
        self.index.layers(self.proofs, k).arrays(f);
    }

    /// The answer from a segment's flags: proven, or settled in the mode.
    pub fn resolve(&self, segment: &LocalSegment, flags: Flags) -> bool {
        if flags.has(Flags::OPAQUE) {
            return true;
        }
        let (p0, p1) = (segment.p0, segment.p1);
        if flags.has(Flags::MIDDLE) {
            return match (flags.class(), self.mode) {
                (Class::FreeButEnds, _) => self.touched_from_the_ends(segment, flags),
                (_, Mode::Certified) => self.reference.occluded(p0, p1),
                (_, Mode::Approximate) => {
                    flags.has(Flags::GUESSED) || self.touched_from_the_ends(segment, flags)
                }
            };
        }
        let last = 1.0 - ENDPOINT_TRIM;
        if flags.has(Flags::SHORT) {
            return flags.has(Flags::FIRST_END)
                && self.reference.occluded_span(p0, p1, ENDPOINT_TRIM, last);
        }
        let end = self.zone / (p1 - p0).length();
        let first = flags.has(Flags::FIRST_END)
            && self
                .reference
                .occluded_span(p0, p1, ENDPOINT_TRIM, ENDPOINT_TRIM + end);
        first
            || (flags.has(Flags::SECOND_END)
                && self.reference.occluded_span(p0, p1, last - end, last))
    }

    /// The stretches a segment touches from each end on (a surface it
    /// leaves or reaches, however grazing) through the next clear stretch,
    /// and its end zones, answered exactly; the rest taken as free: so
    /// exact when the middle touches nothing between its first and last
    /// clear stretches ([`Class::FreeButEnds`]), a guess in
    /// [`Mode::Approximate`] otherwise.
    fn touched_from_the_ends(&self, segment: &LocalSegment, flags: Flags) -> bool {
        let (p0, p1) = (segment.p0, segment.p1);
        let part = self.index.near_part(&trimmed(segment));
        let (Some(part), true) = (part, flags.has(Flags::CLEARED)) else {
            return self.reference.occluded(p0, p1); // no clear stretch
        };
        let (first, last) = flags.clear_between();
        // The part's parameter to the segment's.
        let delta = p1 - p0;
        let t_of = |p: glam::DVec3| (p - p0).dot(delta) / delta.length_squared();
        let (ta, tb) = (t_of(part.p0), t_of(part.p1));
        let end = self.zone / (tb - ta).abs().max(f64::MIN_POSITIVE) / delta.length();
        let first = match flags.has(Flags::FIRST_END) {
            true => first.max(end),
            false => first,
        };
        let last = match flags.has(Flags::SECOND_END) {
            true => last.min(1.0 - end),
            false => last,
        };
        let first = if first > 0.0 {
            (first + CAST_SLACK).min(1.0)
        } else {
            first
        };
        let last = if last < 1.0 {
            (last - CAST_SLACK).max(0.0)
        } else {
            last
        };
        // Two casts from the root cost more than one whole cast where they
        // would leave little between them. For a segment free but for its
        // ends the whole cast's answer is theirs (what lies between is
        // proven free); for an unsure one in approximate mode it is exact
        // where theirs was a guess.
        if last - first < WHOLE_CAST_BELOW {
            return self.reference.occluded(p0, p1);
        }
        let t = |u: f64| ta + (tb - ta) * u;
        let (trim, tail) = (ENDPOINT_TRIM, 1.0 - ENDPOINT_TRIM);
        (first > 0.0 && self.reference.occluded_span(p0, p1, trim, t(first)))
            || (last < 1.0 && self.reference.occluded_span(p0, p1, t(last), tail))
    }
}
