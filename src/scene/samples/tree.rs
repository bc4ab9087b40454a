//! One parameterised tree generator for every tree of the samples.
//!
//! A tree is a tapered trunk (a cone of [`TRUNK_STACKS`] stacks) with levels
//! of branches (thin cones) whose length follows the [`Crown`] profile, and
//! clusters of blades (needles or leaves) along each branch. All arithmetic is
//! f64 with `+ - * / sqrt floor round` only, which IEEE 754 fixes to the bit;
//! angles go through [`sin_cos_turns`] instead of the platform's libm.

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::direction::orthonormal_basis;

/// A world-space triangle in f64, rounded to f32 once at the end.
pub type Tri = [DVec3; 3];

/// Stacks of the trunk cone: enough rings that its taper reads as a trunk.
const TRUNK_STACKS: usize = 4;
/// Sides of every branch cone: a branch is thin, so its roundness matters little.
const BRANCH_SIDES: usize = 5;
/// Branches start at this fraction of the crown profile at least, so the top
/// levels still carry a short shoot rather than nothing.
const MIN_EXTENT: f64 = 0.12;
/// The highest branch level sits at this fraction of the crown, below the apex.
const CROWN_TOP: f64 = 0.94;
/// Blade clusters sit along the outer part of a branch, from this fraction of its length.
const FOLIAGE_START: f64 = 0.3;

/// How branch length varies with height in the crown.
#[derive(Clone, Copy, Debug)]
pub enum Crown {
    /// Longest at the bottom, to nothing at the top: a pine.
    Cone,
    /// Longest half-way up: a broad deciduous tree.
    Ellipsoid,
    /// Nearly constant, rounded off at the top: a poplar.
    Column,
    /// A quarter circle, longest at the bottom with a round top: a bush.
    Dome,
}

impl Crown {
    /// Relative branch length at crown height `t` (0 = crown base, 1 = top).
    fn extent(self, t: f64) -> f64 {
        let t = t.clamp(0.0, 1.0);
        match self {
            Self::Cone => 1.0 - t,
            Self::Ellipsoid => 2.0 * (t * (1.0 - t)).sqrt(),
            Self::Column => 1.0 - t * t * t * t,
            Self::Dome => (1.0 - t * t).sqrt(),
        }
    }
}

/// The thin element of foliage.
#[derive(Clone, Copy, Debug)]
pub enum Blade {
    /// One long thin triangle, pointed at its base, `width` wide at its tip.
    Needle,
    /// A diamond of two triangles along its midrib, `width` wide at 35% of its length.
    Leaf,
}

/// Foliage of one branch.
#[derive(Clone, Copy, Debug)]
pub struct Foliage {
    pub blade: Blade,
    /// Blade length, m (jittered by ±20%).
    pub length: f64,
    /// Blade width, m.
    pub width: f64,
    /// Clusters along a branch, the last one at its tip.
    pub clusters: usize,
    /// Blades per cluster, all starting at the cluster point.
    pub per_cluster: usize,
    /// Half-angle of the cone around the branch direction that blades point into, in turns.
    pub spread: f64,
}

/// Everything that makes one tree differ from another.
#[derive(Clone, Copy, Debug)]
pub struct TreeShape {
    /// Height of the trunk apex, m.
    pub height: f64,
    /// Trunk radius at the ground, m.
    pub trunk_radius: f64,
    pub trunk_sides: usize,
    /// Lowest branches at this fraction of the height.
    pub crown_base: f64,
    pub crown: Crown,
    /// Branch levels (whorls for a pine).
    pub levels: usize,
    pub branches_per_level: usize,
    /// Length of the longest branch, m (jittered by ±15%).
    pub branch_length: f64,
    /// Upward slope of branches: rise over horizontal run.
    pub branch_rise: f64,
    pub foliage: Foliage,
    /// Seed of the tree's own Pcg64 stream.
    pub seed: u64,
}

/// Append the triangles of a tree standing at `base` to `out`.
///
/// The triangle count depends on the shape only, never on the random draws:
/// `trunk_sides * (2 * TRUNK_STACKS - 1) + levels * branches_per_level *
/// (BRANCH_SIDES + clusters * per_cluster * triangles per blade)`.
pub fn grow(shape: &TreeShape, base: DVec3, out: &mut Vec<Tri>) {
    let mut jitter = Jitter::new(shape.seed);
    let trunk = Cone {
        base,
        axis: DVec3::Y,
        length: shape.height,
        radius: shape.trunk_radius,
        sides: shape.trunk_sides,
        stacks: TRUNK_STACKS,
    };
    trunk.emit(out);
    let levels = shape.levels as f64;
    for level in 0..shape.levels {
        let t = (level as f64 + 0.5 + jitter.spread(0.3)) / levels;
        let y = shape.height * (shape.crown_base + (1.0 - shape.crown_base) * t * CROWN_TOP);
        let reach = shape.branch_length * shape.crown.extent(t).max(MIN_EXTENT);
        let phase = jitter.unit();
        for j in 0..shape.branches_per_level {
            let azimuth = (j as f64 + phase + jitter.spread(0.2)) / shape.branches_per_level as f64;
            let (sin, cos) = sin_cos_turns(azimuth);
            let rise = shape.branch_rise + jitter.spread(0.1);
            let branch = Branch {
                start: base + DVec3::new(0.0, y, 0.0),
                dir: DVec3::new(cos, rise, sin).normalize(),
                length: reach * (1.0 + jitter.spread(0.15)),
            };
            branch.emit(&shape.foliage, &mut jitter, out);
        }
    }
}

/// One branch: a thin cone carrying blade clusters.
struct Branch {
    start: DVec3,
    /// Unit direction.
    dir: DVec3,
    length: f64,
}

impl Branch {
    /// Branches thicken with length (2% of it, at least 6 mm) so that short
    /// top shoots stay visible and long ones do not look like wires.
    fn emit(&self, foliage: &Foliage, jitter: &mut Jitter, out: &mut Vec<Tri>) {
        let cone = Cone {
            base: self.start,
            axis: self.dir,
            length: self.length,
            radius: (0.02 * self.length).max(0.006),
            sides: BRANCH_SIDES,
            stacks: 1,
        };
        cone.emit(out);
        for c in 0..foliage.clusters {
            let f =
                FOLIAGE_START + (1.0 - FOLIAGE_START) * (c + 1) as f64 / foliage.clusters as f64;
            let at = self.start + self.dir * (self.length * f);
            for _ in 0..foliage.per_cluster {
                let dir = jitter.direction_in_cone(self.dir, foliage.spread);
                let side = jitter.perpendicular(dir);
                let length = foliage.length * (1.0 + jitter.spread(0.2));
                emit_blade(foliage, at, dir * length, side * foliage.width, out);
            }
        }
    }
}

/// A blade from `at` along `along` (its full length), `across` its full width.
fn emit_blade(foliage: &Foliage, at: DVec3, along: DVec3, across: DVec3, out: &mut Vec<Tri>) {
    let tip = at + along;
    let half = across * 0.5;
    match foliage.blade {
        Blade::Needle => out.push([at, tip - half, tip + half]),
        Blade::Leaf => {
            let widest = at + along * 0.35;
            out.push([at, widest + half, tip]);
            out.push([at, tip, widest - half]);
        }
    }
}

/// A cone around `axis` from `base`, in `stacks` rings of linearly shrinking
/// radius ending in the apex at `base + axis * length`.
struct Cone {
    base: DVec3,
    /// Unit axis.
    axis: DVec3,
    length: f64,
    radius: f64,
    sides: usize,
    stacks: usize,
}

impl Cone {
    /// `sides * (2 * stacks - 1)` triangles: quads between rings, a fan to the apex.
    fn emit(&self, out: &mut Vec<Tri>) {
        let (u, v) = orthonormal_basis(self.axis);
        let ring_point = |stack: usize, side: usize| {
            let f = stack as f64 / self.stacks as f64;
            let (sin, cos) = sin_cos_turns(side as f64 / self.sides as f64);
            self.base
                + self.axis * (self.length * f)
                + (u * cos + v * sin) * (self.radius * (1.0 - f))
        };
        let apex = self.base + self.axis * self.length;
        for side in 0..self.sides {
            let next = (side + 1) % self.sides;
            for stack in 0..self.stacks - 1 {
                let [a, b] = [ring_point(stack, side), ring_point(stack, next)];
                let [c, d] = [ring_point(stack + 1, next), ring_point(stack + 1, side)];
                out.push([a, b, c]);
                out.push([a, c, d]);
            }
            let top = self.stacks - 1;
            out.push([ring_point(top, side), ring_point(top, next), apex]);
        }
    }
}

/// The random draws of one tree: a seeded Pcg64 whose raw 64-bit outputs are
/// turned into floats here, not by `rand`'s distributions, so that the
/// samples cannot change with a `rand` upgrade that keeps the generator.
struct Jitter(Pcg64);

impl Jitter {
    fn new(seed: u64) -> Self {
        Self(Pcg64::seed_from_u64(seed))
    }

    /// Uniform in [0, 1): the top 53 bits, scaled exactly.
    fn unit(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [-amount, amount).
    fn spread(&mut self, amount: f64) -> f64 {
        amount * (2.0 * self.unit() - 1.0)
    }

    /// A unit vector uniform in the cone of half-angle `spread` turns around unit `axis`.
    fn direction_in_cone(&mut self, axis: DVec3, spread: f64) -> DVec3 {
        let (_, cos_spread) = sin_cos_turns(spread);
        let cos = 1.0 - self.unit() * (1.0 - cos_spread);
        let sin = (1.0 - cos * cos).max(0.0).sqrt();
        axis * cos + self.perpendicular(axis) * sin
    }

    /// A unit vector perpendicular to unit `axis`, at a uniform angle around it.
    fn perpendicular(&mut self, axis: DVec3) -> DVec3 {
        let (u, v) = orthonormal_basis(axis);
        let (sin, cos) = sin_cos_turns(self.unit());
        u * cos + v * sin
    }
}

/// `(sin, cos)` of an angle of `turns` full turns, bit-identical on every platform.
///
/// `f64::sin_cos` calls the system libm, whose last bit may differ between
/// platforms and versions, and a flipped bit can survive rounding to f32.
/// Here the angle is reduced to the nearest quarter turn, leaving |x| <= π/4,
/// where the Taylor series to x^17 is accurate to about 1e-16; every step is
/// `+ - * /` or `round`, which IEEE 754 fixes to the bit.
pub fn sin_cos_turns(turns: f64) -> (f64, f64) {
    let quarter = (turns * 4.0).round();
    let x = (turns - quarter * 0.25) * std::f64::consts::TAU;
    let x2 = x * x;
    let (mut s, mut c) = (1.0, 1.0);
    for k in (1..=8).rev() {
        let k = f64::from(k);
        s = 1.0 - x2 / ((2.0 * k) * (2.0 * k + 1.0)) * s;
        c = 1.0 - x2 / ((2.0 * k - 1.0) * (2.0 * k)) * c;
    }
    let s = x * s;
    match (quarter as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_turns_matches_libm() {
        for i in -1000..=1000 {
            let turns = f64::from(i) / 337.0;
            let angle = turns * std::f64::consts::TAU;
            // libm sees `angle`, already rounded: allow for that error.
            let tolerance = 1e-15 * (1.0 + angle.abs());
            let (s, c) = sin_cos_turns(turns);
            let (es, ec) = angle.sin_cos();
            assert!(
                (s - es).abs() < tolerance && (c - ec).abs() < tolerance,
                "{turns}: {s} {c} vs {es} {ec}"
            );
        }
    }

    #[test]
    fn sin_cos_turns_is_exact_at_quarter_turns() {
        assert_eq!(sin_cos_turns(0.0), (0.0, 1.0));
        assert_eq!(sin_cos_turns(0.25), (1.0, 0.0));
        assert_eq!(sin_cos_turns(-0.5), (0.0, -1.0));
    }
}
