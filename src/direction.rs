//! The direction set: K line directions covering the sphere of lines.
//!
//! A segment and its reverse have the same answer, so a direction and its
//! opposite are one *line direction*. Every line meets exactly one of the
//! three positive faces of the cube [-1, 1]³ (the face of its dominant axis,
//! after flipping the sign so that component is positive); each face is cut
//! into r × r cells, K = 3r². A cell's *centre* is a set member.
//!
//! Cube faces have no pole singularity. Uniform cells in the face coordinate
//! `a = y/x` would make corner cells five times smaller in solid angle than
//! central ones, so the face coordinate is warped by the quadratic transform
//! of Google's S2 geometry library, `α = sign(a)(√(1+3|a|) − 1)`, which is
//! cheap (one square root) and keeps cell areas within a factor of about two.
//!
//! * Ties are deterministic: the dominant axis is the first of the largest
//!   absolute components, and a coordinate exactly on a cell boundary belongs
//!   to the upper cell (the last cell keeps the face's edge).
//! * [`DirectionSet::nearest`] is O(1) and mostly one table read. Each cell
//!   is cut into s × s *sub-cells*, and each sub-cell lists the members of
//!   the cell's 3 × 3 neighbourhood (across face edges where needed) that
//!   may be nearest to one of its lines: a member is struck off when another
//!   beats it at all four corners of the sub-cell, which then holds for the
//!   whole sub-cell (below). Where one member is left, it is the answer
//!   without arithmetic; elsewhere the cell's own centre is the answer when
//!   the direction lies within half the angle to the nearest neighbouring
//!   centre (then, by the triangle inequality, none is nearer), and the
//!   members left are searched otherwise.
//! * [`DirectionSet::interpolate`] returns four directions with bilinear
//!   weights over the warped face grid (the cube-map analogue of the paper's
//!   "3 closest directions, weighted").

use glam::DVec3;

/// Unit line direction with the sign convention of the direction set.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FacePoint {
    /// Dominant axis, 0 = x, 1 = y, 2 = z.
    face: usize,
    /// Warped face coordinates in [-1, 1] (beyond for virtual points).
    alpha: [f64; 2],
}

/// A set of K = 3r² line directions.
#[derive(Clone, Debug)]
pub struct DirectionSet {
    resolution: u32,
    centres: Vec<DVec3>,
    /// For each member: the members of its 3 × 3 cell neighbourhood (itself included).
    neighbours: Vec<[u32; 9]>,
    /// log2 of the sub-cells per cell edge ([`sub_shift`]).
    sub_shift: u32,
    /// Per sub-cell, in cell order and then row order within the cell: the
    /// one member nearest to every line in it, or [`MANY`] with a mask over
    /// its cell's `neighbours` of those that may be.
    sub_cells: Vec<u32>,
    /// Per cell, squared: a direction whose |cos| to its cell's centre
    /// exceeds the cosine of half the angle to the nearest neighbouring
    /// centre is nearest to that centre (no neighbour can be nearer).
    safe_cos2: Vec<f64>,
    worst_angle: f64,
}

/// Errors of direction-set construction.
#[derive(Debug, thiserror::Error)]
pub enum DirectionError {
    /// A resolution of 0 or beyond [`MAX_RESOLUTION`].
    #[error("direction-set resolution must be between 1 and {max}, got {got}")]
    Resolution {
        /// The resolution asked for.
        got: u32,
        /// [`MAX_RESOLUTION`].
        max: u32,
    },
}

/// The largest face resolution: K = 3 · 256² = 196,608 directions.
pub const MAX_RESOLUTION: u32 = 256;

impl DirectionSet {
    /// Build the set with `resolution` × `resolution` cells per cube face.
    pub fn new(resolution: u32) -> Result<Self, DirectionError> {
        Self::check_resolution(resolution)?;
        let r = resolution as usize;
        let centres: Vec<DVec3> = (0..3 * r * r).map(|k| cell_centre(resolution, k)).collect();
        let mut set = Self {
            resolution,
            centres,
            neighbours: Vec::new(),
            sub_shift: sub_shift(resolution),
            sub_cells: Vec::new(),
            safe_cos2: Vec::new(),
            worst_angle: 0.0,
        };
        set.neighbours = (0..set.len()).map(|k| set.neighbourhood(k)).collect();
        set.sub_cells = (0..set.len()).flat_map(|k| set.sub_cells_of(k)).collect();
        set.safe_cos2 = (0..set.len())
            .map(|k| (set.spacing(k) * 0.5).cos().powi(2))
            .collect();
        set.worst_angle = set.measure_worst_angle();
        Ok(set)
    }

    /// Whether [`new`](Self::new) takes `resolution`, without building
    /// the set (its tables take tens of milliseconds and more).
    pub fn check_resolution(resolution: u32) -> Result<(), DirectionError> {
        if resolution == 0 || resolution > MAX_RESOLUTION {
            return Err(DirectionError::Resolution {
                got: resolution,
                max: MAX_RESOLUTION,
            });
        }
        Ok(())
    }

    /// Cells per face edge.
    pub fn resolution(&self) -> u32 {
        self.resolution
    }

    /// Number of directions K.
    pub fn len(&self) -> usize {
        self.centres.len()
    }

    /// Always false: a set has at least three directions.
    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    /// The unit direction of member `k` (its dominant component positive).
    pub fn direction(&self, k: usize) -> DVec3 {
        self.centres[k]
    }

    /// Largest angle (radians) from any line direction to its nearest member.
    pub fn worst_angle(&self) -> f64 {
        self.worst_angle
    }

    /// Index of the member nearest to the line of `d` (any non-zero, finite vector).
    #[inline]
    pub fn nearest(&self, d: DVec3) -> usize {
        let d = scaled(d);
        self.settle(self.containing_sub_cell(d), d)
    }

    /// [`nearest`](Self::nearest) of each of `lines`, bit for bit, in one
    /// pass of branch-free arithmetic over all of them (which the compiler
    /// runs in vector lanes, their divisions and square roots overlapping)
    /// and one pass that settles each cell.
    #[inline]
    pub fn nearest_lanes(&self, lines: &[DVec3; LANES]) -> [usize; LANES] {
        let (cells, scaled_lines) = self.cells_of_lanes(lines);
        std::array::from_fn(|l| self.settle(cells[l], scaled_lines[l]))
    }

    /// Each line scaled and the sub-cell it falls in: eight lanes to a register
    /// where the CPU has AVX-512, four with AVX2, two (SSE) elsewhere.
    #[inline]
    fn cells_of_lanes(&self, lines: &[DVec3; LANES]) -> ([usize; LANES], [DVec3; LANES]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx512() {
            // SAFETY: the features it is compiled for were just detected.
            return unsafe { self.cells_of_lanes_avx512(lines) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the feature it is compiled for was just detected.
            return unsafe { self.cells_of_lanes_avx2(lines) };
        }
        self.cells_of_lanes_portable(lines)
    }

    /// [`cells_of_lanes_portable`](Self::cells_of_lanes_portable) compiled
    /// for AVX-512, eight lanes to a register: IEEE arithmetic without
    /// contraction, so each lane's result is the portable one bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq")]
    fn cells_of_lanes_avx512(&self, lines: &[DVec3; LANES]) -> ([usize; LANES], [DVec3; LANES]) {
        self.cells_of_lanes_portable(lines)
    }

    /// The same, compiled for AVX2: four lanes to a register, on CPUs
    /// without AVX-512 (17% less time than two lanes in the `mapping`
    /// microbench on an AMD EPYC).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn cells_of_lanes_avx2(&self, lines: &[DVec3; LANES]) -> ([usize; LANES], [DVec3; LANES]) {
        self.cells_of_lanes_portable(lines)
    }

    /// The lane pass: [`scaled`] and [`containing_sub_cell`](Self::containing_sub_cell)
    /// of each line, a loop without branches that the compiler vectorizes.
    #[inline(always)]
    fn cells_of_lanes_portable(&self, lines: &[DVec3; LANES]) -> ([usize; LANES], [DVec3; LANES]) {
        let (mut cells, mut scaled_lines) = ([0usize; LANES], [DVec3::ZERO; LANES]);
        for ((cell, s), &d) in cells.iter_mut().zip(&mut scaled_lines).zip(lines) {
            *s = scaled(d);
            *cell = self.containing_sub_cell(*s);
        }
        (cells, scaled_lines)
    }

    /// The member nearest to the line of `d` (scaled), whose line falls in
    /// sub-cell `sub`.
    #[inline]
    fn settle(&self, sub: usize, d: DVec3) -> usize {
        let entry = self.sub_cells[sub];
        if entry & MANY == 0 {
            return entry as usize;
        }
        let cell = sub >> (2 * self.sub_shift);
        // |d̂ · c| > the cell's safe cosine, without normalizing d: both sides squared.
        let dot = d.dot(self.centres[cell]);
        if dot * dot > self.safe_cos2[cell] * d.length_squared() {
            return cell;
        }
        let hood = &self.neighbours[cell];
        // The mask's set bits, lowest first: the members left.
        let mut mask = entry & !MANY;
        let left = std::iter::from_fn(|| {
            let n = (mask != 0).then(|| mask.trailing_zeros())?;
            mask &= mask - 1;
            Some(hood[n as usize])
        });
        self.best_of(d.normalize(), left)
    }

    /// Four members with bilinear weights (≥ 0, summing to 1) for the line of `d`.
    /// Members may repeat near cube corners, where neighbouring cells coincide.
    pub fn interpolate(&self, d: DVec3) -> [(usize, f64); 4] {
        let p = face_point(d);
        let r = f64::from(self.resolution);
        let grid = p.alpha.map(|a| (a + 1.0) * 0.5 * r - 0.5);
        let base = grid.map(f64::floor);
        let frac = [grid[0] - base[0], grid[1] - base[1]];
        let corner = |di: f64, dj: f64| {
            let (i, j) = (base[0] + di, base[1] + dj);
            if (0.0..r).contains(&i) && (0.0..r).contains(&j) {
                // A cell of this face: its centre lies half a cell inside
                // it, so the round trip below would land on it again.
                let n = self.resolution as usize;
                return (p.face * n + j as usize) * n + i as usize;
            }
            // Past the face's edge, the virtual point finds the cell of
            // the face it wraps onto.
            let alpha = [(i + 0.5) / r * 2.0 - 1.0, (j + 0.5) / r * 2.0 - 1.0];
            self.containing_cell(unwarp(FacePoint {
                face: p.face,
                alpha,
            }))
        };
        [
            (corner(0.0, 0.0), (1.0 - frac[0]) * (1.0 - frac[1])),
            (corner(1.0, 0.0), frac[0] * (1.0 - frac[1])),
            (corner(0.0, 1.0), (1.0 - frac[0]) * frac[1]),
            (corner(1.0, 1.0), frac[0] * frac[1]),
        ]
    }

    /// Members whose cells may hold a line through the convex cone spanned
    /// by `polygon` (vectors from the apex: a planar convex polygon's
    /// corners, seen from a point off its plane), once each, in order. Per
    /// face and sign, the polygon is clipped to the face's pyramid of lines
    /// and the cells of its clipped corners' bounding box are taken: a
    /// superset of the cone's cells, for callers to test. Where those boxes
    /// hold more than `most` cells, only the cells whose row and column are
    /// multiples of one stride are taken, at least `most` of them, evenly
    /// spread.
    pub fn cells_in_cone(&self, polygon: &[DVec3], most: usize) -> Vec<usize> {
        let r = self.resolution as usize;
        let cell = |alpha: f64| (((alpha + 1.0) * 0.5 * r as f64) as usize).min(r - 1);
        let mut boxes = Vec::new();
        for face in 0..3 {
            for sign in [1.0, -1.0] {
                // A face's pyramid holds only lines with sign · v[face] > 0.
                if !polygon.iter().any(|v| sign * v[face] > 0.0) {
                    continue;
                }
                if let Some([lo, hi]) = face_box(&clip_to_face(polygon, face, sign), face) {
                    boxes.push((face, lo.map(cell), hi.map(cell)));
                }
            }
        }
        let held: usize = (boxes.iter())
            .map(|(_, lo, hi)| (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1))
            .sum();
        // held / stride² ≥ most: at least `most` cells are taken.
        let stride = ((held as f64 / most.max(1) as f64).sqrt() as usize).max(1);
        let mut out = Vec::new();
        for (face, lo, hi) in boxes {
            for j in (lo[1]..=hi[1]).step_by(stride) {
                out.extend(
                    (lo[0]..=hi[0])
                        .step_by(stride)
                        .map(|i| (face * r + j) * r + i),
                );
            }
        }
        // Both signs of a face land on its cells: a cone wider than a
        // right angle may list some twice.
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The cell of the cube map that the line of `d` falls in.
    #[inline]
    fn containing_cell(&self, d: DVec3) -> usize {
        let (face, [i, j]) = grid_point(d, self.resolution as usize, 1);
        let r = self.resolution as usize;
        (face * r + j) * r + i
    }

    /// The index in `sub_cells` of the sub-cell that the line of `d` falls
    /// in: that of [`containing_cell`](Self::containing_cell), since the
    /// grid's coordinates are the cell grid's times 2^shift exactly.
    #[inline]
    fn containing_sub_cell(&self, d: DVec3) -> usize {
        let shift = self.sub_shift;
        let (face, [i, j]) = grid_point(d, self.resolution as usize, 1 << shift);
        let r = self.resolution as usize;
        let cell = (face * r + (j >> shift)) * r + (i >> shift);
        let within = ((j & ((1 << shift) - 1)) << shift) | (i & ((1 << shift) - 1));
        (cell << (2 * shift)) | within
    }

    /// The sub-cells of cell `k`, in row order: the members of the cell's
    /// neighbourhood that may be nearest to a line in each.
    ///
    /// A sub-cell is a rectangle of its face (the warp acts on each
    /// coordinate alone), so its lines are the cone over its four corners,
    /// and every line in it is a positive combination of them. Where `d · c`
    /// keeps one sign at all four corners for centres `a` and `b`, |d · a| −
    /// |d · b| is linear over that cone: if it exceeds [`STRUCK_OFF`] at
    /// every corner, `a` is nearer than `b` to every line of the sub-cell,
    /// and `b` is struck off. Repeated members (near cube corners) keep
    /// their first place.
    fn sub_cells_of(&self, k: usize) -> impl Iterator<Item = u32> + use<'_> {
        let (face, i, j) = self.cell_coords(k);
        let hood = self.neighbours[k];
        let sides = 1usize << self.sub_shift;
        let fine = (self.resolution as usize * sides) as f64;
        let alpha = |n: usize| n as f64 / fine * 2.0 - 1.0;
        // The neighbourhood's dot products with each corner of the cell's
        // grid of sub-cells, in row order: corners are shared.
        let corners = sides + 1;
        let dots: Vec<[f64; 9]> = (0..corners * corners)
            .map(|c| {
                let (x, y) = (i * sides + c % corners, j * sides + c / corners);
                let corner = unwarp(FacePoint {
                    face,
                    alpha: [alpha(x), alpha(y)],
                });
                hood.map(|m| corner.dot(self.centres[m as usize]))
            })
            .collect();
        (0..sides * sides).map(move |sub| {
            let (x, y) = (sub % sides, sub / sides);
            let at = [(x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1)]
                .map(|(x, y)| &dots[y * corners + x]);
            let cosines: [Option<[f64; 4]>; 9] =
                std::array::from_fn(|n| one_sign(at.map(|dots| dots[n])));
            // The cell's own centre (the middle of its neighbourhood) first:
            // it beats most of the others, so the search stops there.
            let rivals = std::iter::once(4).chain(0..hood.len());
            let struck = |n: usize| {
                hood[..n].contains(&hood[n])
                    || (rivals.clone()).any(|m| hood[m] != hood[n] && beats(cosines[m], cosines[n]))
            };
            let left = (0..hood.len()).filter(|&n| !struck(n));
            let mask: u32 = left.map(|n| 1 << n).sum();
            match mask.count_ones() {
                1 => hood[mask.trailing_zeros() as usize],
                _ => MANY | mask,
            }
        })
    }

    /// The member of `candidates` nearest to unit `d`; ties go to the lowest
    /// index, and a NaN `d` gets the first candidate (a valid index always).
    fn best_of(&self, d: DVec3, candidates: impl IntoIterator<Item = u32>) -> usize {
        let mut candidates = candidates.into_iter();
        let first = candidates.next().expect("a candidate") as usize;
        let mut best = (d.dot(self.centres[first]).abs(), first);
        for k in candidates {
            let k = k as usize;
            let cos = d.dot(self.centres[k]).abs();
            // NaN never wins: a NaN `d` keeps the first candidate.
            if cos > best.0 || (cos == best.0 && k < best.1) {
                best = (cos, k);
            }
        }
        best.1
    }

    /// Members of the 3 × 3 neighbourhood of cell `k`, found by stepping the
    /// cell's warped coordinates one cell each way and looking up the cell of
    /// that virtual point (which lands on the adjacent face past an edge).
    fn neighbourhood(&self, k: usize) -> [u32; 9] {
        let (face, i, j) = self.cell_coords(k);
        let r = f64::from(self.resolution);
        let mut out = [0u32; 9];
        for (n, slot) in out.iter_mut().enumerate() {
            let di = (n % 3) as f64 - 1.0;
            let dj = (n / 3) as f64 - 1.0;
            let alpha = [
                (i as f64 + di + 0.5) / r * 2.0 - 1.0,
                (j as f64 + dj + 0.5) / r * 2.0 - 1.0,
            ];
            *slot = self.containing_cell(unwarp(FacePoint { face, alpha })) as u32;
        }
        out
    }

    fn cell_coords(&self, k: usize) -> (usize, usize, usize) {
        let r = self.resolution as usize;
        (k / (r * r), k % r, (k / r) % r)
    }

    /// Smallest angle between member `k` and any of its neighbours.
    fn spacing(&self, k: usize) -> f64 {
        self.neighbours[k]
            .iter()
            .filter(|&&n| n as usize != k)
            .map(|&n| line_angle(self.centres[k], self.centres[n as usize]))
            .fold(std::f64::consts::FRAC_PI_2, f64::min)
    }

    /// The worst angle: the covering radius of the centres, which is attained
    /// at a vertex of their spherical Voronoi diagram. Each such vertex is the
    /// circumcentre of three mutually neighbouring centres, so the largest
    /// distance from any neighbour triple's circumcentre to its nearest member
    /// is the exact figure.
    fn measure_worst_angle(&self) -> f64 {
        let mut worst: f64 = 0.0;
        for (k, hood) in self.neighbours.iter().enumerate() {
            let a = self.centres[k];
            let others: Vec<DVec3> = hood
                .iter()
                .filter(|&&n| n as usize != k)
                .map(|&n| self.centres[n as usize])
                .map(|c| c * c.dot(a).signum())
                .collect();
            for (x, &b) in others.iter().enumerate() {
                for &c in &others[x + 1..] {
                    let normal = (b - a).cross(c - a);
                    if normal.length_squared() > 1e-30 {
                        let p = normal.normalize();
                        let nearest = self.centres[self.nearest(p)];
                        worst = worst.max(line_angle(p, nearest));
                    }
                }
            }
        }
        worst
    }
}

/// The flag of a [`DirectionSet`] sub-cell entry that holds a mask of
/// candidates rather than a member (members number fewer than 2^31).
const MANY: u32 = 1 << 31;

/// Most sub-cell entries a set holds, 128 KiB of them: the sub-cells per
/// cell edge are the largest power of two within it (8 at the default
/// resolution, 13; one cell each from a resolution of 105).
const SUB_CELL_ENTRIES: usize = 1 << 15;

/// By how much, at least, a sub-cell's corner must be nearer one centre
/// than another for the farther to be struck off: far above the rounding
/// of a cosine (~1e-16), so a line's computed nearest member is never one
/// struck off, even where rounding puts it in a sub-cell beside its own.
const STRUCK_OFF: f64 = 1e-12;

/// log2 of the sub-cells per cell edge at `resolution` ([`SUB_CELL_ENTRIES`]).
fn sub_shift(resolution: u32) -> u32 {
    let cells = 3 * (resolution as usize).pow(2);
    let per_cell = (SUB_CELL_ENTRIES / cells).max(1);
    per_cell.ilog2() / 2
}

/// `dots` (a centre's dot products with a sub-cell's corners) as |cos|,
/// where they keep one sign across the corners: then |cos| is linear over
/// the sub-cell's cone; `None` where they do not.
fn one_sign(dots: [f64; 4]) -> Option<[f64; 4]> {
    if dots.iter().all(|&x| x > 0.0) {
        return Some(dots);
    }
    dots.iter().all(|&x| x < 0.0).then(|| dots.map(|x| -x))
}

/// Is the centre of `a` nearer than that of `b` at every corner, by
/// [`STRUCK_OFF`] ([`one_sign`] of each: both linear over the sub-cell)?
fn beats(a: Option<[f64; 4]>, b: Option<[f64; 4]>) -> bool {
    let (Some(a), Some(b)) = (a, b) else {
        return false;
    };
    (0..4).all(|c| a[c] - b[c] > STRUCK_OFF)
}

/// The face of the line of `d` (scaled) and its point's cell on a grid of
/// `r · sides` cells per face edge, `sides` a power of two. Multiplying by
/// it is exact, so the cell on the coarse grid is the fine one shifted.
#[inline]
fn grid_point(d: DVec3, r: usize, sides: usize) -> (usize, [usize; 2]) {
    let p = face_point(d);
    let cells = p.alpha.map(|a| {
        // Truncation is the floor where it matters (x ≥ 0); below, both clamp to 0.
        let x = (a + 1.0) * 0.5 * r as f64 * sides as f64;
        (x as usize).min(r * sides - 1)
    });
    (p.face, cells)
}

/// Angle between the lines of unit vectors `a` and `b`, in [0, π/2].
pub fn line_angle(a: DVec3, b: DVec3) -> f64 {
    // atan2 of |cross| and |dot| stays accurate for tiny angles, unlike acos.
    a.cross(b).length().atan2(a.dot(b).abs())
}

fn cell_centre(resolution: u32, k: usize) -> DVec3 {
    let r = resolution as usize;
    let (face, i, j) = (k / (r * r), k % r, (k / r) % r);
    let alpha = [i, j].map(|x| (x as f64 + 0.5) / r as f64 * 2.0 - 1.0);
    unwarp(FacePoint { face, alpha })
}

/// The part of the cone over `polygon` within face `face`'s pyramid of
/// lines on side `sign` (`sign · v[face] ≥ |v[other]|` for both other
/// axes), by Sutherland–Hodgman against its four planes through the apex.
fn clip_to_face(polygon: &[DVec3], face: usize, sign: f64) -> Vec<DVec3> {
    // A vector, not a fixed capacity: rounding can make a plane cut nearly
    // collinear corners many times, each cut adding one.
    let mut kept = polygon.to_vec();
    for other in [(face + 1) % 3, (face + 2) % 3] {
        for side in [1.0, -1.0] {
            let inside = |v: DVec3| sign * v[face] - side * v[other];
            let mut next = Vec::with_capacity(kept.len() + 1);
            for (n, &a) in kept.iter().enumerate() {
                let b = kept[(n + 1) % kept.len()];
                let (da, db) = (inside(a), inside(b));
                if da >= 0.0 {
                    next.push(a);
                }
                if (da >= 0.0) != (db >= 0.0) {
                    next.push(a + (b - a) * (da / (da - db)));
                }
            }
            kept = next;
            if kept.is_empty() {
                return kept;
            }
        }
    }
    kept
}

/// The bounding box, in warped coordinates of face `face`, of lines
/// already clipped to that face; `None` when there are none.
fn face_box(clipped: &[DVec3], face: usize) -> Option<[[f64; 2]; 2]> {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for v in clipped.iter().filter(|v| v[face] != 0.0) {
        let coords = [(face + 1) % 3, (face + 2) % 3].map(|axis| warp(v[axis] / v[face]));
        for c in 0..2 {
            lo[c] = lo[c].min(coords[c].clamp(-1.0, 1.0));
            hi[c] = hi[c].max(coords[c].clamp(-1.0, 1.0));
        }
    }
    (lo[0] <= hi[0] && lo[1] <= hi[1]).then_some([lo, hi])
}

/// Whether this CPU runs [`DirectionSet::cells_of_lanes_avx512`]: the
/// features it is compiled for (std caches the answer).
#[cfg(target_arch = "x86_64")]
#[inline]
fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512dq")
}

/// Lines that [`DirectionSet::nearest_lanes`] maps at once: as many f64
/// lanes as one AVX-512 register holds.
pub const LANES: usize = 8;

/// `d` scaled to a largest component of 1, so that no square below under-
/// or overflows (a division: the reciprocal of a subnormal overflows).
#[inline]
fn scaled(d: DVec3) -> DVec3 {
    d / d.abs().max_element()
}

/// The face and warped coordinates of the line of `d`.
#[inline]
fn face_point(d: DVec3) -> FacePoint {
    let a = d.abs();
    // The face's axis, then the next two axes in cyclic order.
    let (face, main, first, second) = if a.x >= a.y && a.x >= a.z {
        (0, d.x, d.y, d.z)
    } else if a.y >= a.z {
        (1, d.y, d.z, d.x)
    } else {
        (2, d.z, d.x, d.y)
    };
    // One division (exact where callers scaled `main` to ±1).
    let inverse = 1.0 / main;
    let alpha = [first * inverse, second * inverse].map(warp);
    FacePoint { face, alpha }
}

/// S2's quadratic transform from the face coordinate to the warped one.
#[inline]
fn warp(a: f64) -> f64 {
    ((1.0 + 3.0 * a.abs()).sqrt() - 1.0).copysign(a)
}

/// Inverse of [`warp`].
fn unwarp_coord(alpha: f64) -> f64 {
    let s = alpha.abs() + 1.0;
    ((s * s - 1.0) / 3.0).copysign(alpha)
}

/// The unit direction of a (possibly virtual, off-face) face point.
fn unwarp(p: FacePoint) -> DVec3 {
    let mut d = DVec3::ZERO;
    d[p.face] = 1.0;
    d[(p.face + 1) % 3] = unwarp_coord(p.alpha[0]);
    d[(p.face + 2) % 3] = unwarp_coord(p.alpha[1]);
    d.normalize()
}

/// The unit vector along `v`, or `None` when it has no direction (zero, or
/// not finite). Scaled to its largest component first: squared, the
/// components of a tiny vector (2e-162) underflow, and `normalize` returned
/// a vector of length 0.9 or 1.125.
pub fn unit(v: DVec3) -> Option<DVec3> {
    let largest = v.abs().max_element();
    (v.is_finite() && largest > 0.0).then(|| (v / largest).normalize())
}

/// A right-handed orthonormal basis (u, v) completing unit `w`.
///
/// Duff et al., "Building an Orthonormal Basis, Revisited" (JCGT 2017): one
/// `copysign` instead of a branch on the largest axis, accurate for every `w`
/// including those at or near ±z, where Frisvad's original lost precision.
pub fn orthonormal_basis(w: DVec3) -> (DVec3, DVec3) {
    let sign = 1f64.copysign(w.z);
    let a = -1.0 / (sign + w.z);
    let b = w.x * w.y * a;
    let u = DVec3::new(1.0 + sign * w.x * w.x * a, sign * b, -sign * w.x);
    let v = DVec3::new(b, sign + w.y * w.y * a, -w.y);
    (u, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every compiled variant of the lane pass gives the same cells and
    /// scaled lines, bit for bit (AVX-512 and AVX2 only where this CPU runs
    /// them; the portable one is what `nearest_lanes` uses elsewhere).
    #[test]
    fn lane_variants_agree() {
        use rand::{RngExt, SeedableRng};
        let set = DirectionSet::new(13).unwrap();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(13);
        let scales = [1.0, 1e-300, 1e300, 0.0];
        let mut coordinate = || {
            let scale = scales[rng.random_range(0..scales.len())];
            (rng.random::<f64>() * 2.0 - 1.0) * scale
        };
        for _ in 0..2_000 {
            let lines: [DVec3; LANES] = std::array::from_fn(|_| {
                DVec3::new(coordinate(), coordinate(), coordinate() + 1e-3)
            });
            let portable = set.cells_of_lanes_portable(&lines);
            let one_by_one = lines.map(|d| set.containing_sub_cell(scaled(d)));
            assert_eq!(portable.0, one_by_one, "{lines:?}");
            #[cfg(target_arch = "x86_64")]
            {
                let bits = |s: &[DVec3; LANES]| s.map(|d| d.to_array().map(f64::to_bits));
                let mut wide = Vec::new();
                if has_avx512() {
                    // SAFETY: the features were just detected.
                    wide.push(unsafe { set.cells_of_lanes_avx512(&lines) });
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the feature was just detected.
                    wide.push(unsafe { set.cells_of_lanes_avx2(&lines) });
                }
                for wide in wide {
                    assert_eq!(wide.0, portable.0, "{lines:?}");
                    assert_eq!(bits(&wide.1), bits(&portable.1), "{lines:?}");
                }
            }
        }
    }

    /// The sub-cell table strikes off no member that could be nearest: the
    /// answer is that of the cell's safe cosine and then the 3 × 3 search
    /// over its whole neighbourhood (`nearest` before the table), bit for
    /// bit, on random lines and on lines a few ulps around sub-cell corners,
    /// at resolutions whose sub-cells number 4,096 to 1 per cell.
    #[test]
    fn sub_cells_keep_the_nearest_member() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(29);
        for resolution in [1, 2, 5, 13, 26, 64] {
            let set = DirectionSet::new(resolution).unwrap();
            let fine = f64::from(resolution << set.sub_shift);
            let mut lines: Vec<DVec3> = (0..20_000)
                .map(|_| {
                    DVec3::from_array(std::array::from_fn(|_| rng.random::<f64>() * 2.0 - 1.0))
                })
                .collect();
            for _ in 0..20_000 {
                let corner =
                    [0, 1].map(|_| f64::from(rng.random_range(0..=resolution << set.sub_shift)));
                let alpha = corner.map(|c| {
                    c / fine * 2.0 - 1.0 + f64::from(rng.random_range(-4..=4)) * f64::EPSILON
                });
                let face = rng.random_range(0..3);
                lines.push(unwarp(FacePoint { face, alpha }));
            }
            for d in lines {
                let s = scaled(d);
                let cell = set.containing_cell(s);
                let dot = s.dot(set.centres[cell]);
                let searched = match dot * dot > set.safe_cos2[cell] * s.length_squared() {
                    true => cell,
                    false => set.best_of(s.normalize(), set.neighbours[cell]),
                };
                assert_eq!(set.nearest(d), searched, "{d} at r = {resolution}");
            }
        }
    }

    /// At the default resolution, 13, a sub-cell is 1/8 of a cell's edge
    /// and 72% of them settle a line without arithmetic.
    #[test]
    fn most_default_sub_cells_name_one_member() {
        let set = DirectionSet::new(13).unwrap();
        assert_eq!(set.sub_cells.len(), 507 * 64);
        let single = set.sub_cells.iter().filter(|&&e| e & MANY == 0).count();
        assert!(single * 100 >= 70 * set.sub_cells.len(), "{single}");
    }

    /// A corner cell on the direction's own face is taken by its indices;
    /// the round trip through its centre, which every corner once took,
    /// finds the same cell (at every resolution, on random lines and on
    /// lines through cell centres and edges).
    #[test]
    fn interpolation_corners_on_the_face_are_their_cells() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(17);
        for resolution in [1, 2, 5, 13, 26] {
            let set = DirectionSet::new(resolution).unwrap();
            let r = f64::from(resolution);
            let round_trip = |d: DVec3| {
                let p = face_point(d);
                let grid = p.alpha.map(|a| (a + 1.0) * 0.5 * r - 0.5);
                let base = grid.map(f64::floor);
                [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)].map(|(di, dj)| {
                    let alpha = [
                        (base[0] + di + 0.5) / r * 2.0 - 1.0,
                        (base[1] + dj + 0.5) / r * 2.0 - 1.0,
                    ];
                    set.containing_cell(unwarp(FacePoint {
                        face: p.face,
                        alpha,
                    }))
                })
            };
            let random = (0..5_000).map(|_| {
                DVec3::from_array(std::array::from_fn(|_| rng.random::<f64>() * 2.0 - 1.0))
            });
            // Lines through the centres and edges of the cells of face 0.
            let steps = (0..=4 * resolution).map(|n| f64::from(n) / (2.0 * r) - 1.0);
            let on_grid: Vec<DVec3> = (steps.clone())
                .flat_map(|a| steps.clone().map(move |b| [a, b]))
                .map(|alpha| unwarp(FacePoint { face: 0, alpha }))
                .collect();
            for d in random.chain(on_grid) {
                let cells = set.interpolate(d).map(|(k, _)| k);
                assert_eq!(cells, round_trip(d), "{d} at r = {resolution}");
            }
        }
    }

    #[test]
    fn basis_is_orthonormal_near_every_axis() {
        let ws = [
            DVec3::X,
            DVec3::Y,
            DVec3::Z,
            -DVec3::Z,
            DVec3::new(1e-12, -1e-12, -1.0).normalize(),
            DVec3::new(1.0, 1.0, 1.0).normalize(),
            DVec3::new(-0.3, 0.9, -1e-9).normalize(),
        ];
        for w in ws {
            let (u, v) = orthonormal_basis(w);
            for (a, b) in [(u, v), (u, w), (v, w)] {
                assert!(a.dot(b).abs() < 1e-14, "{w}: {a} · {b}");
            }
            for x in [u, v] {
                assert!((x.length() - 1.0).abs() < 1e-14);
            }
            assert!((u.cross(v) - w).length() < 1e-14, "right-handed at {w}");
        }
    }

    #[test]
    fn warp_round_trips() {
        for x in [-1.3, -1.0, -0.5, 0.0, 0.25, 1.0, 1.4] {
            assert!((unwarp_coord(warp(x)) - x).abs() < 1e-12);
        }
    }

    /// Every member whose centre line runs through a random triangle seen
    /// from a random point is among the cells of its cone.
    #[test]
    fn a_cone_lists_every_cell_whose_centre_it_holds() {
        use rand::{RngExt, SeedableRng};
        let set = DirectionSet::new(13).unwrap();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let mut point =
            || DVec3::from_array(std::array::from_fn(|_| rng.random::<f64>() * 2.0 - 1.0));
        for _ in 0..500 {
            let apex = point() * 0.2;
            let triangle = [point(), point(), point()].map(|c| c - apex);
            let listed = set.cells_in_cone(&triangle, usize::MAX);
            let normal = (triangle[1] - triangle[0]).cross(triangle[2] - triangle[0]);
            for k in 0..set.len() {
                let c = set.direction(k);
                let through = [c, -c].into_iter().any(|line| {
                    let t = triangle[0].dot(normal) / line.dot(normal);
                    let hit = line * t;
                    t > 0.0
                        && (0..3).all(|e| {
                            let (a, b) = (triangle[e], triangle[(e + 1) % 3]);
                            (b - a).cross(hit - a).dot(normal) >= 0.0
                        })
                });
                if through {
                    assert!(listed.contains(&k), "cell {k} of {triangle:?}");
                }
            }
            assert!(listed.windows(2).all(|w| w[0] < w[1]), "listed once each");
        }
    }

    /// A wide cone's cells are thinned by a stride in both axes: at least
    /// as many as asked for, spread over rows and columns.
    #[test]
    fn a_wide_cone_is_thinned_evenly() {
        let set = DirectionSet::new(64).unwrap();
        let square = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(x, z)| DVec3::new(x, 0.5, z));
        let all = set.cells_in_cone(&square, usize::MAX);
        let thinned = set.cells_in_cone(&square, 64);
        assert!(
            thinned.len() >= 64 && thinned.len() * 8 < all.len(),
            "{}",
            thinned.len()
        );
        let r = 64;
        let rows: std::collections::BTreeSet<_> = thinned.iter().map(|k| (k / r) % r).collect();
        let columns: std::collections::BTreeSet<_> = thinned.iter().map(|k| k % r).collect();
        assert!(
            rows.len() >= 6 && columns.len() >= 6,
            "{rows:?} {columns:?}"
        );
    }

    /// Nearly collinear corners, zig-zagging across a clipping plane by
    /// rounding's width, are cut many times: no fixed capacity holds them.
    #[test]
    fn a_cone_with_nearly_collinear_corners_is_clipped() {
        let set = DirectionSet::new(13).unwrap();
        let (a, b) = (DVec3::new(1.0, 1.0, 1.0), DVec3::new(2.0, 2.0, 1.0));
        let mut polygon = vec![DVec3::new(2.0, 1.0, 1.0), a];
        polygon.extend((1..14).map(|n| {
            let wobble = if n % 2 == 0 { 1e-13 } else { -1e-13 };
            a + (b - a) * (f64::from(n) / 14.0) + DVec3::new(wobble, 0.0, 0.0)
        }));
        polygon.push(b);
        let listed = set.cells_in_cone(&polygon, usize::MAX);
        let centre = polygon.iter().sum::<DVec3>() / polygon.len() as f64;
        assert!(listed.contains(&set.nearest(centre)), "{listed:?}");
    }

    #[test]
    fn sizes_and_bad_resolution() {
        assert_eq!(DirectionSet::new(4).unwrap().len(), 48);
        assert!(DirectionSet::new(0).is_err());
        assert!(DirectionSet::new(MAX_RESOLUTION + 1).is_err());
    }
}
