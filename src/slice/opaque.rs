//! Opaque stretches: voxels that every line of a direction's cone crossing
//! them provably hits (DESIGN: *opaque stretch*), m slices deep.
//!
//! Voxel (i, j, s) of the *m-layer* is *opaque* for a cone angle θ when
//! every line whose direction is within θ of the frame's w (as a line: ±w),
//! and that lies in the closed pixel P = [i, i+1] × [j, j+1] at some depth
//! z* ∈ [s, s+m], meets a triangle at a depth in [s, s+m]. A segment whose
//! depth range contains the stretch (strictly, for the reference's end trim)
//! is then occluded: that margin is the caller's business. The 1-layer is
//! the *opaque slabs*; deeper layers prove walls tilted too far for one slab.
//!
//! # The argument
//!
//! Work in voxel coordinates, where such a line drifts sideways by at most
//! m · (slice thickness / pixel) · tan θ pixels over the stretch: the
//! *reach* r. Let K be the stretch s ≤ z ≤ s + m and S the 2-chain
//! Σ_T (T ∩ K) of the scene's triangles clipped to it, each oriented by its
//! vertex order. The projection along w pushes S to a chain of the image
//! plane: a *degree* function, at y the signed count of clipped triangles
//! over y (an edge-on one counts nothing), locally constant off the
//! projection of ∂S.
//!
//! *Where ∂S lies.* ∂(T ∩ K) is the part of T's edges inside K plus a chain
//! in T ∩ ∂K (in every case, a triangle lying on a plane of ∂K included). An
//! edge's part inside K depends on the edge alone, so the directed edge a → b
//! of one triangle cancels b → a of another ([`OpenEdges`]: vertices matched
//! by their f32 bits): ∂S lies in the *open* edges (net count non-zero:
//! open boundaries, inconsistent winding) inside K and in the sections of
//! triangles by the planes z = s and z = s + m. The planes between are no
//! boundary: T ∩ K is the sum of its m slabs' pieces, whose sections there
//! cancel in pairs, so the degree is also the sum of the slabs' degrees.
//!
//! *Why that proves a hit.* Let Q = [i − r, i + 1 + r] × [j − r, j + 1 + r]
//! ⊇ P ⊕ disk(r), and suppose no piece of that boundary projects into Q.
//! Then the degree is one integer k on Q, and k = ∫_Q degree / area(Q) = the
//! signed areas of the projected clipped triangles inside Q, summed, over
//! area(Q). Take a line direction d within θ of w and z* ∈ [s, s+m]; turn
//! d back to w along the great circle (staying in the cone), projecting
//! onto the plane z = z* along each direction of the way. Each projection
//! moves a point of K by at most r from where w takes it, so no point of ∂S
//! ever lands in P: the degree over P is the same k along the whole homotopy.
//! If k ≠ 0, every line through P at depth z* in direction d crosses S, that
//! is, meets a triangle inside the stretch. Folds, holes, overlapping sheets
//! and clipped triangles need no case: they are in the degree or in ∂S.
//!
//! *One sheet at a time.* Any set of triangles may stand for S: a line that
//! meets a triangle of the set meets the scene. Take a *sheet*: the
//! triangles of one component (connected through shared edges, vertices
//! matched as above) that face one way along w (projected area ≥ 0, or
//! < 0, as computed: any split is a valid choice of S). Its boundary is its
//! edges whose copies within the sheet do not cancel — mostly the
//! component's open edges and its outline against the other facing — plus
//! its sections; and its degree does not cancel, since every layer of it
//! over a point counts the same sign (up to the rounding of that sign for
//! triangles seen nearly edge-on, which costs proofs, not soundness). A stretch is opaque when
//! some sheet proves it alone. So a closed or two-sided wall thinner than
//! the stretch is proven by its front (the whole wall's degree there is 0),
//! and a curtain's or a statue's open edge in front of a wall no longer
//! hides the wall's proof. (A surface that folds over Q, proven whole but
//! not by either facing, is rare: proving both ways adds 0.1% of Sponza's
//! occluded segments at twice the work, `stretch_layers_prove_segments`.)
//!
//! What this does not prove: a wall whose depth over Q spans more than the
//! stretch (its sections by the end planes cross Q), a surface lying on an
//! end plane (its section is all of it), and lines grazing an open edge or
//! a winding seam or an outline of the sheet (a mesh stitched from
//! separately wound parts keeps its seams as boundary), or passing between
//! sheets that only together cover Q. Q grows with m, and so does a wall's depth span over
//! it: a plane tilted by β from the image plane spans
//! c · tan β · (pixel / slice) · (1 + 2r) slices over Q, c ∈ [1, √2] by its
//! azimuth, which stays below m − 1 for m large enough exactly when
//! tan β < 1 / (2c · tan θ).
//!
//! # Rounding
//!
//! Every decision errs towards "not opaque". The computed voxel-coordinate
//! vertices and clipped points lie within ε ([`cpu::tolerance`], module doc
//! there) of the exact ones. So a boundary piece *poisons* every stretch
//! whose Q grown by ε it may meet: an open edge is clipped to each slab
//! grown by ε, a plane section is taken as the triangle's part within ε of
//! the plane (which keeps every point of the exact section), both projected
//! and clipped against the grown square. The exact degree on an unpoisoned
//! Q is then an integer k. Areas are summed slab by slab: each piece's
//! computed area is off by less than 6ε · side(Q) (the boundary moved by ε,
//! plus the shoelace's rounding, which is far smaller), so the sum over at
//! most one piece per triangle and slab is within 6mNε of k · area(Q) for N
//! triangles of the sheet, at most the scene's (the sums themselves, per
//! slab and then over the stretch's m slabs, add less than planes · N · 2⁻⁵³:
//! one triangle's pieces project to disjoint parts of Q). A frame where 24mNε ≥ 1 (beyond 10⁷ / m
//! triangles in the largest grids) is left all transparent; otherwise the
//! nearest integer is k. A residual beyond 2⁻²⁰ is refused as well: the
//! argument rules it out, and it costs nothing.
//!
//! # Work
//!
//! Like the conservative slicer, each rayon task owns a band of rows, with
//! the triangles whose rows, grown by the reach, meet it, and takes them
//! sheet by sheet. It poisons first, for every triangle of the sheet, then
//! adds areas only to the slabs that some live stretch holds, sets the bits
//! the sheet proves and clears what it wrote. Each column keeps the depths
//! a sheet wrote there, and settling, reading and clearing visit only
//! those (plus m − 1 slabs): the work is proportional to the (triangle,
//! slab, pixel) triples touched and the columns' written depths, less the
//! slabs already given up.
//!
//! [`cpu::tolerance`]: super::cpu::tolerance

use std::ops::RangeInclusive;

use glam::{DVec3, Vec3};
use petgraph::unionfind::UnionFind;
use rayon::prelude::*;

use super::Occupancy;
use super::cpu::{BAND_ROWS, Polygon, TOLERANCE_PER_UNIT, bin_by_band, tolerance};
use crate::frame::Frame;
use crate::scene::Scene;

/// A triangle or a segment clipped to a slab and a square: at most 3 + 6
/// vertices in exact arithmetic; the rest is room for rounding near a plane
/// (a larger array costs time: every clip copies it).
type Piece = Polygon<12>;

/// Largest |degree − k| accepted (module doc, "Rounding").
const RESIDUAL: f64 = 1.0 / 1_048_576.0;

/// What the degree argument needs of the scene's meshes, built once per
/// scene and shared by all its frames: the copies of each edge (vertices
/// matched by f32 bits, −0 as +0) and the components they connect.
pub struct Topology {
    /// The scene's directed edges, 2 · (3t + k) + reversed for the edge of
    /// triangle t from vertex k to k + 1 (mod 3), sorted so that the copies
    /// of one edge are adjacent.
    edges: Vec<u64>,
    /// Where each run of copies of one edge ends in `edges`.
    ends: Vec<usize>,
    /// A label per triangle, shared by exactly the triangles connected to it
    /// through shared edges.
    component: Vec<u32>,
}

/// The chains a frame proves one at a time (module doc, "One sheet at a
/// time"): each triangle's sheet, and which of its edges are open in it.
struct Sheets {
    /// Per triangle, its sheet: component and facing.
    label: Vec<u64>,
    /// Bit k of triangle t: its edge from vertex k to k + 1 is open in its
    /// sheet (the copies there do not cancel).
    open: Vec<u8>,
}

impl Topology {
    /// The edges and components of the scene's triangles (a parallel sort
    /// of the 3N directed edges).
    pub fn new(scene: &Scene) -> Self {
        let key = |p: Vec3| (p + Vec3::ZERO).to_array().map(f32::to_bits);
        let mut keyed: Vec<([u32; 3], [u32; 3], u64)> = scene
            .triangles
            .par_iter()
            .enumerate()
            .flat_map_iter(|(t, tri)| {
                (0..3).map(move |k| {
                    let (a, b) = (key(tri[k]), key(tri[(k + 1) % 3]));
                    let id = ((t * 3 + k) as u64) << 1;
                    if a <= b { (a, b, id) } else { (b, a, id | 1) }
                })
            })
            .collect();
        keyed.par_sort_unstable_by_key(|&(a, b, _)| (a, b));
        let mut components = UnionFind::<u32>::new(scene.triangles.len());
        let mut ends = Vec::new();
        for copies in keyed.chunk_by(|x, y| (x.0, x.1) == (y.0, y.1)) {
            for e in &copies[1..] {
                components.union(triangle_of(copies[0].2), triangle_of(e.2));
            }
            ends.push(ends.last().unwrap_or(&0) + copies.len());
        }
        Self {
            edges: keyed.into_iter().map(|e| e.2).collect(),
            ends,
            component: components.into_labeling(),
        }
    }

    /// Number of open triangle edges: those whose copies do not cancel.
    pub fn open_edges(&self) -> usize {
        let open = self.open_in(|t| self.component[t].into());
        open.iter().map(|b| b.count_ones() as usize).sum()
    }

    /// Number of connected components.
    pub fn components(&self) -> usize {
        let mut labels = self.component.clone();
        labels.sort_unstable();
        labels.dedup();
        labels.len()
    }

    /// The sheets of triangles in voxel coordinates: each component's
    /// triangles facing one way along the frame's w (projected area ≥ 0,
    /// or < 0).
    fn sheets(&self, tris: &[[DVec3; 3]]) -> Sheets {
        let label: Vec<u64> = (tris.par_iter().zip(&self.component))
            .map(|(tri, &c)| u64::from(c) << 1 | u64::from(projected_area(tri) < 0.0))
            .collect();
        let open = self.open_in(|t| label[t]);
        Sheets { label, open }
    }

    /// For each triangle, the edges whose copies among the triangles of its
    /// label do not cancel.
    fn open_in(&self, label: impl Fn(usize) -> u64) -> Vec<u8> {
        let mut open = vec![0u8; self.component.len()];
        let mut copies = Vec::new();
        let mut start = 0;
        for &end in &self.ends {
            copies.clear();
            copies.extend(
                self.edges[start..end]
                    .iter()
                    .map(|&e| (label(triangle_of(e) as usize), e)),
            );
            copies.sort_unstable();
            for same in copies.chunk_by(|a, b| a.0 == b.0) {
                let net: i64 = same.iter().map(|&(_, e)| 1 - 2 * (e & 1) as i64).sum();
                if net != 0 {
                    for &(_, e) in same {
                        let edge = (e >> 1) as usize;
                        open[edge / 3] |= 1 << (edge % 3);
                    }
                }
            }
            start = end;
        }
        open
    }
}

/// The triangle of a directed edge of [`Topology::edges`].
fn triangle_of(edge: u64) -> u32 {
    ((edge >> 1) / 3) as u32
}

/// The opaque slabs of `frame` for lines within `cone` radians of its
/// direction: [`opaque_stretches`] one slice deep.
pub fn opaque_slabs(scene: &Scene, topology: &Topology, frame: &Frame, cone: f64) -> Occupancy {
    opaque_stretches(scene, topology, frame, cone, 1)
}

/// The opaque stretches of `m` slices of `frame` for lines within `cone`
/// radians of its direction (module doc): bit s of column (i, j) says that
/// voxel (i, j, s) of the *m-layer*, the stretch [s, s + m] over pixel
/// (i, j), is opaque. `topology` is the scene's. A cone outside [0, π/2),
/// m = 0 and m beyond the frame's slices prove nothing.
pub fn opaque_stretches(
    scene: &Scene,
    topology: &Topology,
    frame: &Frame,
    cone: f64,
    m: u32,
) -> Occupancy {
    let mut layers = opaque_layers(scene, topology, frame, cone, &[m]);
    layers.pop().expect("one layer asked, one made")
}

/// [`opaque_stretches`] for each length in `slabs`, in order: the frame's
/// voxel-coordinate triangles and its sheets are made once for all.
pub fn opaque_layers(
    scene: &Scene,
    topology: &Topology,
    frame: &Frame,
    cone: f64,
    slabs: &[u32],
) -> Vec<Occupancy> {
    let provable = |m: u32| {
        let fits = (1..=frame.slices).contains(&m)
            && within_rounding_budget(scene.triangles.len(), frame, m);
        reach(frame, cone, m).filter(|_| fits)
    };
    let mut sheets = None;
    let mut layers = Vec::with_capacity(slabs.len());
    for &m in slabs {
        let mut grid = Occupancy::new(frame.nu, frame.nv, frame.slices);
        if let Some(reach) = provable(m) {
            let (tris, sheets) = sheets.get_or_insert_with(|| {
                let tris: Vec<[DVec3; 3]> = scene
                    .triangles
                    .par_iter()
                    .map(|tri| tri.map(|p| frame.to_voxel(p.as_dvec3())))
                    .collect();
                let sheets = topology.sheets(&tris);
                (tris, sheets)
            });
            prove(&mut grid, tris, sheets, frame, reach, m);
        }
        layers.push(grid);
    }
    layers
}

/// Set the bits of `grid`, the m-layer of `frame`, that some sheet proves.
fn prove(
    grid: &mut Occupancy,
    tris: &[[DVec3; 3]],
    sheets: &Sheets,
    frame: &Frame,
    reach: f64,
    m: u32,
) {
    let bins = bin_by_band(tris, frame, reach);
    let words_per_column = grid.words_per_column();
    let band_words = BAND_ROWS * frame.nu as usize * words_per_column;
    grid.words
        .par_chunks_mut(band_words)
        .zip(bins.into_par_iter())
        .enumerate()
        .for_each(|(band, (words, mut bin))| {
            let rows = (words.len() / (frame.nu as usize * words_per_column)) as u32;
            let first_row = (band * BAND_ROWS) as u32;
            let mut degrees = Degrees::new(frame, first_row, rows, reach, m);
            let sheet = |t: &u32| sheets.label[*t as usize];
            bin.sort_unstable_by_key(|t| (sheet(t), *t));
            for triangles in bin.chunk_by(|a, b| sheet(a) == sheet(b)) {
                for &t in triangles {
                    degrees.poison_triangle(&tris[t as usize], sheets.open[t as usize]);
                }
                degrees.settle();
                for &t in triangles {
                    degrees.add(&tris[t as usize]);
                }
                degrees.write(words, words_per_column);
                degrees.clear();
            }
        });
}

/// The reach r of a line within `cone` of w over `m` slices, in pixels;
/// `None` when the cone proves nothing.
fn reach(frame: &Frame, cone: f64, m: u32) -> Option<f64> {
    (0.0..std::f64::consts::FRAC_PI_2)
        .contains(&cone)
        .then(|| f64::from(m) * frame.voxel.z * cone.tan() / frame.voxel.x)
        .filter(|r| r.is_finite())
}

/// Is the summed area of one voxel's pieces, at most one per triangle and
/// slab of the stretch, sure to be within 1/4 of area(Q) of the exact one
/// (module doc, "Rounding")?
fn within_rounding_budget(triangles: usize, frame: &Frame, m: u32) -> bool {
    let planes = f64::from(frame.nu.max(frame.nv).max(frame.slices)) + 1.0;
    24.0 * f64::from(m) * triangles as f64 * planes * TOLERANCE_PER_UNIT < 1.0
}

/// The voxels of one band of rows.
#[derive(Clone, Copy)]
struct Band {
    first_row: u32,
    rows: u32,
    nu: u32,
}

/// One column that a polygon's projection, grown, may meet: the polygon's
/// row strip, clipped to the column only when asked (the caller may know
/// the answer cannot matter).
struct Cell<'a> {
    strip: &'a Piece,
    i: f64,
    grow: f64,
}

impl Cell<'_> {
    /// The part of the polygon over the grown pixel, if any.
    fn piece(&self) -> Option<Piece> {
        Some(self.strip.clip_cell(0, self.i, self.grow)).filter(|p| !p.is_empty())
    }
}

impl Band {
    /// Calls `f` with each column of the band (its index in the band) whose
    /// pixel grown by `grow` the polygon's row strips reach.
    fn cells(&self, poly: &Piece, grow: f64, mut f: impl FnMut(usize, Cell<'_>)) {
        if poly.is_empty() {
            return;
        }
        let (lo, hi) = poly.cell_range(1, self.first_row + self.rows, grow);
        for j in lo.max(i64::from(self.first_row))..=hi {
            let strip = poly.clip_cell(1, j as f64, grow);
            if strip.is_empty() {
                continue;
            }
            let row = (j as u32 - self.first_row) as usize * self.nu as usize;
            let (ilo, ihi) = strip.cell_range(0, self.nu, grow);
            for i in ilo..=ihi {
                let cell = Cell {
                    strip: &strip,
                    i: i as f64,
                    grow,
                };
                f(row + i as usize, cell);
            }
        }
    }
}

/// Per voxel of a band, for one sheet at a time: ∫_Q degree over each
/// slab, and which stretches a boundary piece may meet. Each column keeps
/// the depths the sheet wrote there, and only those are read and cleared,
/// so a sheet costs what it touches.
struct Degrees<'a> {
    frame: &'a Frame,
    band: Band,
    reach: f64,
    /// Slabs per stretch.
    m: u32,
    /// ∫_Q degree of slab k of column c, at c · slices + k (column-major).
    area: Vec<f64>,
    /// Stretch s of column c, at c · slices + s: a boundary piece may meet
    /// its Q (only s ≤ slices − m are stretches).
    poisoned: Vec<bool>,
    /// Slab k of column c: every stretch holding it is poisoned, so its
    /// area is never read (and not computed).
    dead: Vec<bool>,
    /// The columns the sheet has written, each once.
    touched: Vec<usize>,
    /// Per column: the slabs and stretches the sheet wrote there, or
    /// [`NOTHING`].
    written: Vec<Depths>,
    /// Scratch per column: the first live stretch at or after each depth,
    /// and the prefix sums of the slabs' areas.
    next_live: Vec<usize>,
    prefix: Vec<f64>,
}

/// Slab and stretch indices lo..=hi of one column.
#[derive(Clone, Copy, PartialEq)]
struct Depths {
    lo: usize,
    hi: usize,
}

/// No depth written.
const NOTHING: Depths = Depths {
    lo: usize::MAX,
    hi: 0,
};

impl<'a> Degrees<'a> {
    fn new(frame: &'a Frame, first_row: u32, rows: u32, reach: f64, m: u32) -> Self {
        let band = Band {
            first_row,
            rows,
            nu: frame.nu,
        };
        let columns = rows as usize * frame.nu as usize;
        let voxels = columns * frame.slices as usize;
        Self {
            frame,
            band,
            reach,
            m,
            area: vec![0.0; voxels],
            poisoned: vec![false; voxels],
            dead: vec![false; voxels],
            touched: Vec::new(),
            written: vec![NOTHING; columns],
            next_live: Vec::new(),
            prefix: Vec::new(),
        }
    }

    /// The stretches whose boundary a triangle (voxel coordinates) may
    /// bring near Q: its sections by the planes, its open edges (the bits
    /// of `open`) inside them.
    fn poison_triangle(&mut self, tri: &[DVec3; 3], open: u8) {
        let eps = tolerance(tri, self.frame);
        let whole = Piece::from_points(tri);
        self.poison_sections(&whole, eps);
        let (s_lo, s_hi) = whole.cell_range(2, self.frame.slices, eps);
        let top = self.frame.slices - self.m;
        for k in (0..3).filter(|k| open >> k & 1 == 1) {
            let edge = Piece::from_points(&[tri[k], tri[(k + 1) % 3]]);
            for s in s_lo..=s_hi {
                let s = s as u32;
                let stretches = (s + 1).saturating_sub(self.m)..=s.min(top);
                self.poison(&edge.clip_cell(2, f64::from(s), eps), stretches, eps);
            }
        }
    }
    /// Poison the stretches that end on each plane near which the triangle
    /// passes, around its part within ε of the plane.
    fn poison_sections(&mut self, whole: &Piece, eps: f64) {
        let z = whole.points().iter().map(|p| p.z);
        let lowest = (z.clone().fold(f64::INFINITY, f64::min) - eps)
            .ceil()
            .max(0.0);
        let highest = (z.fold(f64::NEG_INFINITY, f64::max) + eps).floor();
        let highest = highest.min(f64::from(self.frame.slices));
        if lowest > highest {
            return;
        }
        let top = self.frame.slices - self.m;
        for c in lowest as u32..=highest as u32 {
            let section = whole
                .clip(2, f64::from(c) - eps, 1.0)
                .clip(2, f64::from(c) + eps, -1.0);
            if c >= self.m {
                self.poison(&section, c - self.m..=c - self.m, eps);
            }
            if c <= top {
                self.poison(&section, c..=c, eps);
            }
        }
    }

    /// Mark `stretches` of every column whose Q grown by ε the boundary
    /// piece `poly` may meet.
    fn poison(&mut self, poly: &Piece, stretches: RangeInclusive<u32>, eps: f64) {
        let slices = self.frame.slices as usize;
        let (s1, s2) = (*stretches.start() as usize, *stretches.end() as usize);
        let (poisoned, touched, written) =
            (&mut self.poisoned, &mut self.touched, &mut self.written);
        self.band.cells(poly, self.reach + eps, |c, cell| {
            let range = &mut poisoned[c * slices + s1..=c * slices + s2];
            if !range.iter().all(|&p| p) && cell.piece().is_some() {
                range.fill(true);
                note(touched, written, c, s1, s2);
            }
        });
    }

    /// Mark the dead slabs, once every boundary piece of the sheet is in:
    /// in each column, only near the stretches it poisoned.
    fn settle(&mut self) {
        let (slices, m) = (self.frame.slices as usize, self.m as usize);
        let top = slices - m;
        for &c in &self.touched {
            let Depths { lo, hi } = self.written[c];
            let poisoned = &self.poisoned[c * slices..(c + 1) * slices];
            // The first live stretch at or after lo + i (hi + 1: none
            // poisoned there, or no stretch at all).
            self.next_live.clear();
            self.next_live.resize(hi - lo + 2, hi + 1);
            for s in (lo..=hi).rev() {
                self.next_live[s - lo] = if poisoned[s] {
                    self.next_live[s + 1 - lo]
                } else {
                    s
                };
            }
            let dead = &mut self.dead[c * slices..(c + 1) * slices];
            let last_slab = (hi + m - 1).min(slices - 1);
            for (k, dead) in dead.iter_mut().enumerate().take(last_slab + 1).skip(lo) {
                let (first, last) = ((k + 1).saturating_sub(m), k.min(top));
                *dead = first >= lo && self.next_live[first - lo] > last;
            }
            self.written[c].hi = last_slab.max(hi);
        }
    }

    /// Add a triangle (voxel coordinates): its signed area over Q, slab by
    /// slab, where the slab is not dead.
    fn add(&mut self, tri: &[DVec3; 3]) {
        let eps = tolerance(tri, self.frame);
        let whole = Piece::from_points(tri);
        let slices = self.frame.slices as usize;
        let (s_lo, s_hi) = whole.cell_range(2, self.frame.slices, eps);
        for s in s_lo..=s_hi {
            let piece = whole.clip_cell(2, s as f64, 0.0);
            let (area, dead) = (&mut self.area, &self.dead);
            let (touched, written) = (&mut self.touched, &mut self.written);
            let s = s as usize;
            self.band.cells(&piece, self.reach, |c, cell| {
                let at = c * slices + s;
                if !dead[at]
                    && let Some(cell) = cell.piece()
                {
                    area[at] += signed_area(&cell);
                    note(touched, written, c, s, s);
                }
            });
        }
    }

    /// Set the bits of the band's voxels that the sheet proves opaque: a
    /// live stretch whose degree is a non-zero integer. In each column only
    /// the stretches holding a slab the sheet wrote can have a degree.
    fn write(&mut self, words: &mut [u64], words_per_column: usize) {
        let side = 1.0 + 2.0 * self.reach;
        let (slices, m) = (self.frame.slices as usize, self.m as usize);
        for &c in &self.touched {
            let Depths { lo, hi } = self.written[c];
            let area = &self.area[c * slices..(c + 1) * slices];
            let poisoned = &self.poisoned[c * slices..(c + 1) * slices];
            let bits = &mut words[c * words_per_column..(c + 1) * words_per_column];
            // prefix[i]: the areas of slabs first..first + i.
            let first = lo.saturating_sub(m - 1);
            self.prefix.clear();
            self.prefix.push(0.0);
            let mut sum = 0.0;
            for &a in &area[first..=hi] {
                sum += a;
                self.prefix.push(sum);
            }
            let sum_to = |k: usize| self.prefix[k.min(hi + 1) - first];
            for s in (first..=hi.min(slices - m)).filter(|&s| !poisoned[s]) {
                let degree = (sum_to(s + m) - sum_to(s)) / (side * side);
                let k = degree.round();
                if k != 0.0 && (degree - k).abs() <= RESIDUAL {
                    bits[s / 64] |= 1 << (s % 64);
                }
            }
        }
    }

    /// Forget the sheet: zero what it wrote, ready for the next.
    fn clear(&mut self) {
        let slices = self.frame.slices as usize;
        for c in self.touched.drain(..) {
            let Depths { lo, hi } = std::mem::replace(&mut self.written[c], NOTHING);
            let at = c * slices + lo..=c * slices + hi;
            self.area[at.clone()].fill(0.0);
            self.poisoned[at.clone()].fill(false);
            self.dead[at].fill(false);
        }
    }
}

/// Note that the sheet wrote depths lo..=hi of column `c`.
fn note(touched: &mut Vec<usize>, written: &mut [Depths], c: usize, lo: usize, hi: usize) {
    let depths = &mut written[c];
    if *depths == NOTHING {
        touched.push(c);
    }
    depths.lo = depths.lo.min(lo);
    depths.hi = depths.hi.max(hi);
}

/// Twice the signed area of a triangle's projection on the image plane.
fn projected_area([a, b, c]: &[DVec3; 3]) -> f64 {
    (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x)
}

/// Signed area of the polygon's projection on the image plane, taken
/// relative to its first vertex so coordinates stay small.
fn signed_area(poly: &Piece) -> f64 {
    let p = poly.points();
    let o = p[0];
    let cross = |a: DVec3, b: DVec3| (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
    0.5 * p.windows(2).skip(1).map(|w| cross(w[0], w[1])).sum::<f64>()
}
