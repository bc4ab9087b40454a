//! Deterministic procedural sample scenes, written to `scenes/` as `.glb`.
//!
//! All scenes are in metres with y up. Two are after the test scenes of
//! Chrysanthou, Cohen-Or and Lischinski, "Fast Approximate Quantitative
//! Visibility for Complex Scenes" (1998); three are simple scenes whose
//! visibility answers are known by construction:
//!
//! | name         | triangles | content |
//! |--------------|-----------|---------|
//! | `pinetree`   | 7,784     | an 8 m pine: tapered trunk, 12 whorls of 5 branches, tufts of 10 cm × 3 mm needles |
//! | `5trees`     | 25,882    | two pines, a broad leafy tree, a poplar and a bush on a 40 m × 40 m ground grid |
//! | `ground_box` | 14        | a 20 m × 20 m ground square at y = 0 and a 2 m box standing on it at the origin |
//! | `thin_walls` | 60        | five closed walls 1/64 m thick, 4 m × 3 m, in the planes x = -4, -2, 0, 2, 4 |
//! | `closed_box` | 12        | the closed shell of the cube [-1, 1]³ |
//!
//! The needles and leaves are the point of the trees: geometry a few
//! millimetres thin, which a discretization must not lose. Every sample lists
//! segments with known answers in [`known_segments`]; those of the trees only
//! cross the trunk below the crown, the ground, or empty space, so they do not
//! depend on where the random foliage falls.
//!
//! # Determinism
//!
//! The same name gives the same bytes on every run and machine: the trees draw
//! from [`rand_pcg::Pcg64`] streams with fixed seeds, one per tree, turning
//! raw `u64` outputs into floats themselves; geometry is computed in f64 with
//! `+ - * / sqrt` and a Taylor-series sine (`tree::sin_cos_turns`) instead of the
//! platform's libm, then rounded to f32 once; the glb writer numbers vertices
//! in order of first use and writes little endian. No hash-map iteration,
//! time or threads reach the output. The simple scenes use only coordinates
//! that f32 holds exactly (multiples of 1/128).

mod glb;
mod tree;

use std::path::{Path, PathBuf};

use glam::{DVec3, Vec3};

pub use glb::glb_from_triangles;
use tree::{Blade, Crown, Foliage, TreeShape, Tri};

/// A segment from `from` to `to` whose answer is known by construction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KnownSegment {
    /// One end, world space.
    pub from: [f32; 3],
    /// The other end, world space.
    pub to: [f32; 3],
    /// True when scene triangles block the segment.
    pub blocked: bool,
}

const fn blocked(from: [f32; 3], to: [f32; 3]) -> KnownSegment {
    KnownSegment {
        from,
        to,
        blocked: true,
    }
}

const fn free(from: [f32; 3], to: [f32; 3]) -> KnownSegment {
    KnownSegment {
        from,
        to,
        blocked: false,
    }
}

/// One sample: how to build it and what is known about it.
struct Sample {
    name: &'static str,
    build: fn(&mut Vec<Tri>),
    known: &'static [KnownSegment],
}

const SAMPLES: &[Sample] = &[
    Sample {
        name: "pinetree",
        build: pinetree,
        known: PINETREE_SEGMENTS,
    },
    Sample {
        name: "5trees",
        build: five_trees,
        known: FIVE_TREES_SEGMENTS,
    },
    Sample {
        name: "ground_box",
        build: ground_box,
        known: GROUND_BOX_SEGMENTS,
    },
    Sample {
        name: "thin_walls",
        build: thin_walls,
        known: THIN_WALLS_SEGMENTS,
    },
    Sample {
        name: "closed_box",
        build: closed_box,
        known: CLOSED_BOX_SEGMENTS,
    },
];

/// The name of every sample, in the order [`write_all`] writes them.
pub const SAMPLE_NAMES: &[&str] = &sample_names();

const fn sample_names() -> [&'static str; SAMPLES.len()] {
    let mut names = [""; SAMPLES.len()];
    let mut i = 0;
    while i < SAMPLES.len() {
        names[i] = SAMPLES[i].name;
        i += 1;
    }
    names
}

fn sample(name: &str) -> Option<&'static Sample> {
    SAMPLES.iter().find(|s| s.name == name)
}

/// World-space triangles of the sample `name`, or `None` for an unknown name.
pub fn sample_triangles(name: &str) -> Option<Vec<[Vec3; 3]>> {
    let sample = sample(name)?;
    let mut world = Vec::new();
    (sample.build)(&mut world);
    Some(world.iter().map(|tri| tri.map(|p| p.as_vec3())).collect())
}

/// The `.glb` bytes of the sample `name`, or `None` for an unknown name.
pub fn sample_glb(name: &str) -> Option<Vec<u8>> {
    sample_triangles(name).map(|triangles| glb_from_triangles(&triangles))
}

/// Segments of the sample `name` with known answers (empty for an unknown name).
pub fn known_segments(name: &str) -> &'static [KnownSegment] {
    sample(name).map_or(&[], |s| s.known)
}

/// Write every sample scene into `dir` as `<name>.glb`, returning the paths written.
pub fn write_all(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    SAMPLE_NAMES
        .iter()
        .map(|name| {
            let path = dir.join(format!("{name}.glb"));
            let bytes = sample_glb(name).expect("every listed sample builds");
            std::fs::write(&path, bytes)?;
            Ok(path)
        })
        .collect()
}

/// Pine needles: 10 cm long, 3 mm wide, in tufts of 11 at 11 points per branch.
const NEEDLES: Foliage = Foliage {
    blade: Blade::Needle,
    length: 0.1,
    width: 0.003,
    clusters: 11,
    per_cluster: 11,
    spread: 0.2,
};

/// The pine of `pinetree` (and, taller, of `5trees`): 12 whorls of 5
/// near-horizontal branches under a conical crown from 1.2 m to 8 m.
const PINE: TreeShape = TreeShape {
    height: 8.0,
    trunk_radius: 0.2,
    trunk_sides: 32,
    crown_base: 0.15,
    crown: Crown::Cone,
    levels: 12,
    branches_per_level: 5,
    branch_length: 2.6,
    branch_rise: 0.1,
    foliage: NEEDLES,
    seed: 1,
};

/// One pine at the origin; 7,784 triangles (the paper's had 7,779 polygons).
///
/// Known: a segment at y = 7/16 m through the trunk is blocked; segments
/// above the 8 m apex or more than 4 m from the trunk are free.
fn pinetree(out: &mut Vec<Tri>) {
    tree::grow(&PINE, DVec3::ZERO, out);
}

const PINETREE_SEGMENTS: &[KnownSegment] = &[
    blocked([-3.0, 0.4375, 0.046875], [3.0, 0.4375, 0.046875]),
    free([-6.0, 9.0, 0.0], [6.0, 9.0, 0.0]),
    free([4.0, 0.5, -4.0], [4.0, 8.0, -4.0]),
    free([-5.0, 0.25, 5.0], [5.0, 7.5, 5.0]),
];

/// The five trees of `5trees` and where each stands.
const FIVE_TREES: [(TreeShape, [f64; 2]); 5] = [
    // A tall pine.
    (
        TreeShape {
            height: 9.5,
            branch_length: 2.8,
            seed: 2,
            ..PINE
        },
        [-8.0, -6.0],
    ),
    // A young pine, shorter and sparser.
    (
        TreeShape {
            height: 5.0,
            trunk_radius: 0.12,
            trunk_sides: 16,
            levels: 9,
            branch_length: 1.5,
            foliage: Foliage {
                clusters: 7,
                ..NEEDLES
            },
            seed: 3,
            ..PINE
        },
        [7.0, -9.0],
    ),
    // A broad deciduous tree: rising branches under a round crown of 14 cm leaves.
    (
        TreeShape {
            height: 7.0,
            trunk_radius: 0.3,
            trunk_sides: 24,
            crown_base: 0.35,
            crown: Crown::Ellipsoid,
            levels: 10,
            branches_per_level: 4,
            branch_length: 3.2,
            branch_rise: 0.5,
            foliage: Foliage {
                blade: Blade::Leaf,
                length: 0.14,
                width: 0.07,
                clusters: 8,
                per_cluster: 11,
                spread: 0.25,
            },
            seed: 4,
        },
        [6.0, 6.0],
    ),
    // A poplar: thin and tall, short steep branches of small leaves.
    (
        TreeShape {
            height: 10.0,
            trunk_radius: 0.15,
            trunk_sides: 16,
            crown_base: 0.15,
            crown: Crown::Column,
            levels: 16,
            branches_per_level: 3,
            branch_length: 0.9,
            branch_rise: 1.5,
            foliage: Foliage {
                blade: Blade::Leaf,
                length: 0.08,
                width: 0.05,
                clusters: 4,
                per_cluster: 10,
                spread: 0.25,
            },
            seed: 5,
        },
        [-9.0, 8.0],
    ),
    // A bush: branches from near the ground under a dome of small leaves.
    (
        TreeShape {
            height: 1.4,
            trunk_radius: 0.05,
            trunk_sides: 12,
            crown_base: 0.05,
            crown: Crown::Dome,
            levels: 6,
            branches_per_level: 6,
            branch_length: 0.8,
            branch_rise: 0.6,
            foliage: Foliage {
                blade: Blade::Leaf,
                length: 0.07,
                width: 0.04,
                clusters: 4,
                per_cluster: 8,
                spread: 0.3,
            },
            seed: 6,
        },
        [0.5, -1.5],
    ),
];

/// Five varied trees on a 40 m × 40 m ground grid of 5 m cells; 25,882
/// triangles (the paper's had 25,816 polygons).
///
/// Known: segments through the tall pine's and the broad tree's trunks below
/// their crowns, and one through the ground, are blocked; one above every
/// tree and one at knee height clear of them are free.
fn five_trees(out: &mut Vec<Tri>) {
    ground_grid(20.0, 8, out);
    for (shape, [x, z]) in &FIVE_TREES {
        tree::grow(shape, DVec3::new(*x, 0.0, *z), out);
    }
}

const FIVE_TREES_SEGMENTS: &[KnownSegment] = &[
    blocked([-11.0, 0.4375, -5.953125], [-5.0, 0.4375, -5.953125]),
    blocked([6.046875, 1.0, 2.0], [6.046875, 1.0, 10.0]),
    blocked([11.0, 1.0, -12.5], [12.0, -1.0, -13.0]),
    free([-20.0, 12.0, -20.0], [20.0, 12.0, 20.0]),
    free([17.5, 0.5, -17.5], [17.5, 0.5, 17.5]),
];

/// A 20 m × 20 m ground square (2 triangles) and the box [-1, 1] × [0, 2] ×
/// [-1, 1] on it (12 triangles).
///
/// Known: (5, 1, 0) → (-5, 1, 0) is blocked by the box (it crosses two faces
/// at their centres, on the diagonal their two triangles share); (5, 1, 5) →
/// (5, 5, 5) is free; a segment stopping short of the box is free; one
/// crossing y = 0 is blocked by the ground.
fn ground_box(out: &mut Vec<Tri>) {
    ground_grid(10.0, 1, out);
    cuboid(DVec3::new(-1.0, 0.0, -1.0), DVec3::new(1.0, 2.0, 1.0), out);
}

const GROUND_BOX_SEGMENTS: &[KnownSegment] = &[
    blocked([5.0, 1.0, 0.0], [-5.0, 1.0, 0.0]),
    free([5.0, 1.0, 5.0], [5.0, 5.0, 5.0]),
    blocked([5.0, 1.5, 0.25], [-5.0, 0.5, -0.25]),
    free([5.0, 1.0, 0.0], [1.5, 1.0, 0.0]),
    blocked([3.0, 0.5, 3.0], [3.5, -0.5, 2.0]),
    free([0.0, 3.0, 0.0], [0.5, 2.25, 0.25]),
];

/// Wall thickness of `thin_walls`: 1/64 m, about 16 mm, exact in f32.
const WALL_THICKNESS: f64 = 1.0 / 64.0;

/// Five closed walls, each the box [c - 1/128, c + 1/128] × [0, 3] × [-2, 2]
/// for c = -4, -2, 0, 2, 4 (12 triangles each).
///
/// Known: segments along x through a wall are blocked, also a 0.5 m one
/// crossing the wall at x = 4; segments between two walls (along y or z),
/// above them (y > 3) or beside them (|z| > 2) are free.
fn thin_walls(out: &mut Vec<Tri>) {
    for c in [-4.0, -2.0, 0.0, 2.0, 4.0] {
        let half = WALL_THICKNESS / 2.0;
        cuboid(
            DVec3::new(c - half, 0.0, -2.0),
            DVec3::new(c + half, 3.0, 2.0),
            out,
        );
    }
}

const THIN_WALLS_SEGMENTS: &[KnownSegment] = &[
    blocked([-5.0, 1.5, 0.25], [5.0, 1.5, 0.25]),
    blocked([-1.0, 1.5, 0.25], [1.0, 1.25, 0.5]),
    blocked([3.75, 1.5, 0.25], [4.25, 1.5, 0.375]),
    free([-1.0, 0.5, 0.25], [-1.0, 2.5, -0.5]),
    free([1.0, 1.5, -3.0], [1.0, 1.5, 3.0]),
    free([-1.5, 1.5, 0.25], [-0.5, 1.25, 0.75]),
    free([-5.0, 3.5, 0.0], [5.0, 3.5, 0.0]),
    free([-5.0, 1.5, 2.5], [5.0, 1.5, 2.5]),
];

/// The closed shell of [-1, 1]³ (12 triangles).
///
/// Known: every segment from inside to outside is blocked, one passing
/// through is blocked, and segments wholly inside or wholly outside are free.
fn closed_box(out: &mut Vec<Tri>) {
    cuboid(DVec3::splat(-1.0), DVec3::splat(1.0), out);
}

const CLOSED_BOX_SEGMENTS: &[KnownSegment] = &[
    blocked([0.25, 0.125, -0.375], [3.0, 1.5, -2.0]),
    blocked([-0.5, 0.25, 0.75], [-3.0, -2.0, 1.5]),
    blocked([0.125, 2.0, 0.25], [0.125, -2.0, -0.25]),
    free([0.0, 0.0, 0.0], [0.5, -0.25, 0.625]),
    free([2.0, -3.0, 0.5], [2.0, 3.0, -0.5]),
];

/// Two triangles `[a, b, c]`, `[a, c, d]` of the quad `a b c d`, keeping its winding.
fn quad([a, b, c, d]: [DVec3; 4], out: &mut Vec<Tri>) {
    out.push([a, b, c]);
    out.push([a, c, d]);
}

/// The ground square [-half, half]² at y = 0 in `cells` × `cells` quads, facing +y.
fn ground_grid(half: f64, cells: usize, out: &mut Vec<Tri>) {
    let at = |i: usize| -half + 2.0 * half * i as f64 / cells as f64;
    for i in 0..cells {
        for j in 0..cells {
            let (x0, x1, z0, z1) = (at(i), at(i + 1), at(j), at(j + 1));
            quad(
                [
                    DVec3::new(x0, 0.0, z0),
                    DVec3::new(x0, 0.0, z1),
                    DVec3::new(x1, 0.0, z1),
                    DVec3::new(x1, 0.0, z0),
                ],
                out,
            );
        }
    }
}

/// The closed surface of the box [lo, hi], 12 triangles wound counter-clockwise
/// seen from outside.
fn cuboid(lo: DVec3, hi: DVec3, out: &mut Vec<Tri>) {
    for axis in 0..3 {
        // (u, v, axis) is a cyclic permutation of (x, y, z), so u × v = +axis.
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        for (plane, outward) in [(lo[axis], false), (hi[axis], true)] {
            let corner = |a: f64, b: f64| {
                let mut p = DVec3::splat(plane);
                p[u] = a;
                p[v] = b;
                p
            };
            let mut corners = [
                corner(lo[u], lo[v]),
                corner(hi[u], lo[v]),
                corner(hi[u], hi[v]),
                corner(lo[u], hi[v]),
            ];
            if !outward {
                corners.reverse();
            }
            quad(corners, out);
        }
    }
}
