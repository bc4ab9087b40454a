//! Hard cases: rays leaving and ending on surfaces, grazing rays, edge-on
//! walls and sub-voxel gaps, cube-map seams and corners, trivial and huge
//! segments, translation and scaling, bad triangles, empty scenes, shared
//! edges and vertices, f32 extremes and bad pencils.
//!
//! Every case compares with the exact reference where that applies and runs
//! under both slicing rules where the rule matters. Small direction sets and
//! frames keep the whole file to a few seconds. Run with `--nocapture` to see
//! the measured counts the asserts leave free.

use std::f64::consts::{PI, TAU};
use std::panic::{AssertUnwindSafe, catch_unwind};

use glam::{DVec3, Vec3};
use qvis::direction::orthonormal_basis;
use qvis::direction::{DirectionSet, line_angle};
use qvis::frame::{FrameParams, FrameSizing};
use qvis::query::pencil::shape::Shape;
use qvis::query::pencil::{self, PencilError, PencilQuery};
use qvis::query::{
    DEFAULT_ENDPOINT_TOLERANCE, Index, LocalSegment, MAX_COORDINATE, QueryError, QueryOptions,
    Segment, Variant,
};
use qvis::reference::Reference;
use qvis::scene::{LoadStats, Scene};
use qvis::slice::{Occupancy, SliceRule};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

mod common;
use common::scenes::{local, scene_moved, scene_of};

const RULES: [SliceRule; 2] = [SliceRule::Conservative, SliceRule::Sampled];
const VARIANTS: [Variant; 2] = [Variant::Midpoint, Variant::Traced];

type Tri = [Vec3; 3];

// ---------------------------------------------------------------- helpers

/// The quad a → b → c → d as two triangles sharing the diagonal a–c.
fn quad(a: Vec3, b: Vec3, c: Vec3, d: Vec3) -> [Tri; 2] {
    [[a, b, c], [a, c, d]]
}

/// Axis-aligned box [lo, hi] as 12 triangles.
fn cuboid(lo: Vec3, hi: Vec3) -> Vec<Tri> {
    let mut out = Vec::new();
    for axis in 0..3 {
        for side in [lo[axis], hi[axis]] {
            let corner = |a: bool, b: bool| {
                let (ka, kb) = ((axis + 1) % 3, (axis + 2) % 3);
                let mut p = Vec3::ZERO;
                p[axis] = side;
                p[ka] = if a { hi[ka] } else { lo[ka] };
                p[kb] = if b { hi[kb] } else { lo[kb] };
                p
            };
            out.extend(quad(
                corner(false, false),
                corner(true, false),
                corner(true, true),
                corner(false, true),
            ));
        }
    }
    out
}

/// The square [-half, half]² of the plane y = 0.
fn ground(half: f32) -> [Tri; 2] {
    let p = |x: f32, z: f32| Vec3::new(x * half, 0.0, z * half);
    quad(p(-1.0, -1.0), p(1.0, -1.0), p(1.0, 1.0), p(-1.0, 1.0))
}

/// Two thin pillars in opposite corners of a 20 m ground, from y0 to y1:
/// they give a flat scene height without coming near the test segments.
fn pillars(y0: f32, y1: f32) -> Vec<Tri> {
    let mut out = cuboid(Vec3::new(9.5, y0, 9.5), Vec3::new(10.0, y1, 10.0));
    out.extend(cuboid(
        Vec3::new(-10.0, y0, -10.0),
        Vec3::new(-9.5, y1, -9.5),
    ));
    out
}

/// Two small cubes at (±6)³ that make the bounds of a small scene 3D.
fn anchors() -> Vec<Tri> {
    let mut out = cuboid(Vec3::splat(6.0), Vec3::splat(6.25));
    out.extend(cuboid(Vec3::splat(-6.25), Vec3::splat(-6.0)));
    out
}

/// A 20 m ground, a 2 m box on it, a lower box and a 6 m pillar: every
/// coordinate on a 1/4 grid, so exact in f32 at 10^6 and after scaling by 2^±10.
fn ground_box() -> Vec<Tri> {
    let mut out = ground(10.0).to_vec();
    out.extend(cuboid(Vec3::new(-1.0, 0.0, -1.0), Vec3::new(1.0, 2.0, 1.0)));
    out.extend(cuboid(Vec3::new(3.0, 0.0, 2.0), Vec3::new(4.5, 1.25, 5.0)));
    out.extend(cuboid(Vec3::new(8.5, 0.0, 8.5), Vec3::new(9.25, 6.0, 9.25)));
    out
}

/// A UV sphere of radius `radius` at the origin, `n` segments around and
/// n / 2 rings, no degenerate pole triangles.
fn sphere(radius: f64, n: usize) -> Vec<Tri> {
    let m = n / 2;
    let point = |i: usize, j: usize| {
        let (theta, phi) = (PI * j as f64 / m as f64, TAU * i as f64 / n as f64);
        let p = DVec3::new(
            theta.sin() * phi.cos(),
            theta.cos(),
            theta.sin() * phi.sin(),
        );
        (p * radius).as_vec3()
    };
    let mut out = Vec::new();
    for j in 0..m {
        for i in 0..n {
            let (a, b, c, d) = (
                point(i, j),
                point(i + 1, j),
                point(i + 1, j + 1),
                point(i, j + 1),
            );
            if j > 0 {
                out.push([a, b, c]);
            }
            if j + 1 < m {
                out.push([a, c, d]);
            }
        }
    }
    out
}

fn params(resolution: u32) -> FrameParams {
    FrameParams {
        resolution,
        slices: resolution - 1,
    }
}

/// A dense index over `r` × `r` cells per cube face, fixed square frames.
fn build(scene: &Scene, r: u32, resolution: u32, rule: SliceRule) -> Index<Occupancy> {
    Index::build_with(
        scene,
        DirectionSet::new(r).unwrap(),
        FrameSizing::Fixed(params(resolution)),
        rule,
    )
}

fn opts(variant: Variant) -> QueryOptions {
    QueryOptions {
        variant,
        endpoint_tolerance: DEFAULT_ENDPOINT_TOLERANCE,
    }
}

/// The longest voxel edge of any frame.
fn voxel_edge(index: &Index<Occupancy>) -> f64 {
    index
        .frames
        .iter()
        .map(|f| f.voxel.max_element())
        .fold(0.0, f64::max)
}

/// Run `f`, turning a panic into a failure that names the case.
fn no_panic<T>(what: &str, f: impl FnOnce() -> T) -> T {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|_| panic!("{what}: panicked"))
}

/// A point on a random triangle of `triangles` and that triangle's unit
/// normal, oriented away from the origin.
fn on_triangles(rng: &mut Pcg64, triangles: &[Tri]) -> (DVec3, DVec3) {
    let [a, b, c] = triangles[rng.random_range(0..triangles.len())].map(Vec3::as_dvec3);
    let (mut s, mut t) = (rng.random::<f64>(), rng.random::<f64>());
    if s + t > 1.0 {
        (s, t) = (1.0 - s, 1.0 - t);
    }
    let p = a + (b - a) * s + (c - a) * t;
    let n = (b - a).cross(c - a).normalize();
    let away = if n.dot(a + b + c) > 0.0 { n } else { -n };
    (p, away)
}

/// `n` segments leaving points of `surface` (point, unit normal) at an
/// elevation of `min_elevation`..90° above it, of lengths in `lengths`,
/// whose far end `keep` accepts. In world f32 coordinates.
fn leaving(
    n: usize,
    seed: u64,
    min_elevation: f64,
    lengths: (f64, f64),
    mut surface: impl FnMut(&mut Pcg64) -> (DVec3, DVec3),
    keep: impl Fn(DVec3) -> bool,
) -> Vec<(Vec3, Vec3)> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let (p, normal) = surface(&mut rng);
        let (t1, t2) = orthonormal_basis(normal);
        let elevation = rng.random_range(min_elevation..90.0f64).to_radians();
        let azimuth = rng.random_range(0.0..TAU);
        let tangent = t1 * azimuth.cos() + t2 * azimuth.sin();
        let d = normal * elevation.sin() + tangent * elevation.cos();
        let q = p + d * rng.random_range(lengths.0..lengths.1);
        if keep(q) {
            out.push((p.as_vec3(), q.as_vec3()));
        }
    }
    out
}

/// The three surfaces of the shadow-ray cases, with segments leaving them:
/// (name, triangles, segments from the surface).
/// A named scene and the rays that leave its surface.
type SurfaceCase = (&'static str, Vec<Tri>, Vec<(Vec3, Vec3)>);

fn surface_cases() -> Vec<SurfaceCase> {
    // A ground plane (with corner pillars for height), rays at ≥ 30°.
    let mut plane = ground(10.0).to_vec();
    plane.extend(pillars(0.0, 6.0));
    let ground_rays = leaving(
        1500,
        1,
        30.0,
        (3.0, 6.0),
        |rng| {
            let p = DVec3::new(
                rng.random_range(-3.0..3.0),
                0.0,
                rng.random_range(-3.0..3.0),
            );
            (p, DVec3::Y)
        },
        |_| true,
    );
    // A tessellated sphere, rays within 30° of the outward facet normal.
    let ball = sphere(1.0, 24);
    let ball_rays = leaving(
        1500,
        2,
        60.0,
        (0.4, 1.5),
        |rng| on_triangles(rng, &ball),
        |_| true,
    );
    // The inside of a closed box, rays leaving a wall inward at ≥ 30°,
    // starting ≥ 1 m from the wall's edges and ending ≥ 0.75 m from every wall.
    let room = cuboid(Vec3::splat(-4.0), Vec3::splat(4.0));
    let room_rays = leaving(
        1500,
        3,
        30.0,
        (1.0, 5.0),
        |rng| {
            let axis = rng.random_range(0..3usize);
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let mut p = DVec3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            p[axis] = 4.0 * side;
            let mut inward = DVec3::ZERO;
            inward[axis] = -side;
            (p, inward)
        },
        |q| q.abs().max_element() <= 3.25,
    );
    vec![
        ("ground", plane, ground_rays),
        ("sphere", ball, ball_rays),
        ("inside a box", room, room_rays),
    ]
}

/// Segments that must be free: the exact reference and the traced variant at
/// the default tolerance, under both rules, call every one free. The
/// midpoint variant's count is printed, not asserted.
fn assert_all_free(name: &str, triangles: &[Tri], rays: &[(Vec3, Vec3)]) {
    let scene = scene_of(triangles);
    let reference = Reference::new(&scene);
    let segments: Vec<LocalSegment> = rays.iter().map(|&(a, b)| local(&scene, a, b)).collect();
    if let Some(s) = segments.iter().find(|s| reference.occluded(s.p0, s.p1)) {
        panic!("{name}: the exact reference blocks {s:?}");
    }
    for rule in RULES {
        let index = build(&scene, 6, 64, rule);
        // Most segments must be longer than both trims, or the case is void.
        let trim = 2.0 * DEFAULT_ENDPOINT_TOLERANCE * voxel_edge(&index);
        let long = segments
            .iter()
            .filter(|s| (s.p1 - s.p0).length() > trim)
            .count();
        assert!(
            long * 2 > segments.len(),
            "{name}: only {long} segments outlast the trims"
        );
        for variant in VARIANTS {
            let blocked: Vec<&LocalSegment> = segments
                .iter()
                .filter(|s| index.occluded(s, &opts(variant)))
                .collect();
            eprintln!(
                "{name} {rule:?} {variant:?}: {} of {} blocked",
                blocked.len(),
                segments.len()
            );
            if variant == Variant::Traced {
                assert!(
                    blocked.is_empty(),
                    "{name} {rule:?} traced: {} of {} blocked, first {:?}",
                    blocked.len(),
                    segments.len(),
                    blocked[0]
                );
            }
        }
    }
}

// ------------------------------------------------------- leaving surfaces

#[test]
fn segments_leaving_a_surface_are_not_self_occluded() {
    for (name, triangles, rays) in surface_cases() {
        assert_all_free(name, &triangles, &rays);
    }
}

#[test]
fn segments_ending_on_a_surface_are_free() {
    for (name, triangles, rays) in surface_cases() {
        let mut reversed: Vec<(Vec3, Vec3)> = rays.iter().map(|&(a, b)| (b, a)).collect();
        if name == "ground" {
            // Straight down from a light onto the ground.
            let mut rng = Pcg64::seed_from_u64(4);
            reversed.extend((0..200).map(|_| {
                let (x, z) = (rng.random_range(-5.0..5.0f32), rng.random_range(-5.0..5.0));
                (Vec3::new(x, 5.0, z), Vec3::new(x, 0.0, z))
            }));
        }
        assert_all_free(&format!("{name}, reversed"), &triangles, &reversed);
    }
}

// --------------------------------------------------------------- grazing

/// Segments within ±3° of a large plane, their middles −5..5 voxel edges
/// from it. Those staying more than 2 voxel edges away touch no voxel the
/// plane occupies, so the traced variant must call them free under both
/// rules; those crossing it well inside must be occluded under the
/// conservative rule. The rest is measured and printed.
#[test]
fn grazing_segments_near_a_large_plane() {
    let mut triangles = ground(10.0).to_vec();
    triangles.extend(pillars(-3.0, 3.0));
    let scene = scene_of(&triangles);
    let reference = Reference::new(&scene);
    for rule in RULES {
        let index = build(&scene, 6, 64, rule);
        let edge = voxel_edge(&index);
        let mut rng = Pcg64::seed_from_u64(21);
        // [far, near, crossing] × [midpoint agrees, traced agrees, total]
        let mut counts = [[0usize; 3]; 3];
        for _ in 0..3000 {
            let mid = DVec3::new(
                rng.random_range(-2.0..2.0),
                0.0,
                rng.random_range(-2.0..2.0),
            );
            let azimuth = rng.random_range(0.0..TAU);
            let elevation = rng.random_range(-3.0..3.0f64).to_radians();
            let height = rng.random_range(-5.0..5.0) * edge;
            let d = DVec3::new(
                azimuth.cos() * elevation.cos(),
                elevation.sin(),
                azimuth.sin() * elevation.cos(),
            );
            let centre = mid + DVec3::Y * height;
            let (p0, p1) = ((centre - d * 6.0).as_vec3(), (centre + d * 6.0).as_vec3());
            let seg = local(&scene, p0, p1);
            let exact = reference.occluded(seg.p0, seg.p1);
            let [midpoint, traced] = VARIANTS.map(|v| index.occluded(&seg, &opts(v)));
            let crossing = p0.y * p1.y <= 0.0;
            let class = if crossing {
                2
            } else if f64::from(p0.y.abs().min(p1.y.abs())) > 2.0 * edge {
                0
            } else {
                1
            };
            counts[class][0] += usize::from(midpoint == exact);
            counts[class][1] += usize::from(traced == exact);
            counts[class][2] += 1;
            if class == 0 {
                assert!(
                    !exact,
                    "exact blocks a segment clear of the plane: {p0} {p1}"
                );
                assert!(
                    !traced,
                    "{rule:?}: traced blocks {p0} → {p1}, clear by > 2 voxels"
                );
            }
            let t = f64::from(p0.y / (p0.y - p1.y));
            if crossing && (0.2..=0.8).contains(&t) {
                assert!(exact, "exact misses a crossing {p0} {p1}");
                if rule == SliceRule::Conservative {
                    assert!(traced, "{rule:?}: traced misses a crossing {p0} → {p1}");
                }
            }
        }
        for (name, c) in ["> 2 voxels", "≤ 2 voxels", "crossing"].iter().zip(counts) {
            eprintln!(
                "grazing {rule:?} {name}: midpoint agrees {}/{}, traced {}/{}",
                c[0], c[2], c[1], c[2]
            );
        }
    }
}

// --------------------------------------------------- thin walls and gaps

/// The member of `set` whose direction is `d` exactly.
fn member(set: &DirectionSet, d: DVec3) -> usize {
    (0..set.len())
        .find(|&k| set.direction(k) == d)
        .unwrap_or_else(|| panic!("{d} is not a member"))
}

/// A wall of zero thickness (one quad) parallel to a set direction: the +y
/// axis (an exact member when r is odd) and a member off every axis.
/// Segments crossing it nearly along that direction are answered in the
/// frame where the wall is edge-on. The conservative rule keeps the wall
/// (every voxel it touches), so the traced variant calls them occluded, as
/// the exact reference does. The midpoint variant looks at one column only:
/// the segment's midpoint lies within an f32 rounding of the wall, in the
/// pixel on either side of it, so its answers are printed. The sampled rule
/// drops edge-on triangles (its documented trade-off); printed too.
#[test]
fn thin_walls_seen_edge_on() {
    let set = DirectionSet::new(5).unwrap();
    let y = member(&set, DVec3::Y);
    let k = set.nearest(DVec3::new(1.0, 0.45, 0.2));
    let w = set.direction(k);
    assert!(w.abs().max_element() < 0.99, "an off-axis member");
    for (k, w) in [(y, DVec3::Y), (k, w)] {
        let (u, n) = orthonormal_basis(w);
        let corner = |a: f64, b: f64| ((w * a + u * b) * 4.0).as_vec3();
        let mut triangles = quad(
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        )
        .to_vec();
        triangles.extend(anchors());
        let scene = scene_of(&triangles);
        let reference = Reference::new(&scene);
        let crossing: Vec<LocalSegment> = [0.3, -1.1, 2.0]
            .iter()
            .flat_map(|&b| {
                [0.25, -0.1].map(|tilt| {
                    let p = |s: f64| (w * 3.0 * s + n * tilt * s + u * b).as_vec3();
                    local(&scene, p(-1.0), p(1.0))
                })
            })
            .collect();
        // In the wall's plane, and parallel to it three voxel edges away.
        let p = |s: f64, off: f64| (w * 3.0 * s + n * off + u * 0.3).as_vec3();
        let coplanar = local(&scene, p(-1.0, 0.0), p(1.0, 0.0));
        for rule in RULES {
            let index = build(&scene, 5, 64, rule);
            let offset = 3.0 * voxel_edge(&index);
            let beside = local(&scene, p(-1.0, offset), p(1.0, offset));
            for seg in &crossing {
                assert_eq!(
                    index.directions.nearest(seg.p1 - seg.p0),
                    k,
                    "answered edge-on"
                );
                assert!(
                    reference.occluded(seg.p0, seg.p1),
                    "exact: through the wall"
                );
                for variant in VARIANTS {
                    let got = index.occluded(seg, &opts(variant));
                    eprintln!("edge-on wall along {w:.3} {rule:?} {variant:?}: occluded {got}");
                    if rule == SliceRule::Conservative && variant == Variant::Traced {
                        assert!(got, "traced: {seg:?} passes an edge-on wall");
                    }
                }
            }
            for variant in VARIANTS {
                let o = opts(variant);
                assert!(
                    !index.occluded(&beside, &o),
                    "{rule:?} {variant:?}: beside the wall"
                );
                let got = index.occluded(&coplanar, &o);
                eprintln!(
                    "in the wall's plane {w:.3} {rule:?} {variant:?}: occluded {got}, exact {}",
                    reference.occluded(coplanar.p0, coplanar.p1)
                );
                if rule == SliceRule::Conservative {
                    assert!(
                        got,
                        "conservative: the wall touches every voxel of its plane"
                    );
                }
            }
        }
    }
}

/// Two walls in the plane x = 0 with a gap along z, and segments through the
/// gap nearly along x. A gap narrower than a pixel cannot hold a whole
/// pixel, so under the conservative rule the pixel the segment crosses
/// touches a wall: the gap is closed and the segment occluded (the exact
/// reference calls it free). A gap six pixels wide stays open under both rules.
#[test]
fn gaps_narrower_than_a_voxel_are_closed_under_the_conservative_rule() {
    let set = DirectionSet::new(5).unwrap();
    let x = member(&set, DVec3::X);
    let wall = |z0: f32, z1: f32| {
        let p = |y: f32, z: f32| Vec3::new(0.0, y, z);
        quad(p(-4.0, z0), p(4.0, z0), p(4.0, z1), p(-4.0, z1))
    };
    // The X frame's pixel: anchors span 12.5 m over 64 pixels.
    let pixel = 12.5 / 64.0;
    for (gap, open) in [
        (0.4 * pixel, false),
        (0.9 * pixel, false),
        (6.0 * pixel, true),
    ] {
        for shift in [0.0, 0.3, 0.5, 0.77] {
            let c = (shift * pixel) as f32;
            let g = gap as f32;
            let mut triangles = wall(-4.0, c - g / 2.0).to_vec();
            triangles.extend(wall(c + g / 2.0, 4.0));
            triangles.extend(anchors());
            let scene = scene_of(&triangles);
            let reference = Reference::new(&scene);
            let segments = [
                local(&scene, Vec3::new(-3.0, -0.25, c), Vec3::new(3.0, 0.25, c)),
                local(&scene, Vec3::new(-3.0, 0.0, c), Vec3::new(3.0, 0.0, c)),
            ];
            for rule in RULES {
                let index = build(&scene, 5, 64, rule);
                assert!((index.frames[x].voxel.x - pixel).abs() < 1e-9 * pixel);
                for seg in &segments {
                    assert_eq!(index.directions.nearest(seg.p1 - seg.p0), x);
                    assert!(
                        !reference.occluded(seg.p0, seg.p1),
                        "exact: the gap is open"
                    );
                    for variant in VARIANTS {
                        let got = index.occluded(seg, &opts(variant));
                        eprintln!(
                            "gap {:.2} px at {shift} px {rule:?} {variant:?}: occluded {got}",
                            gap / pixel
                        );
                        if open {
                            assert!(!got, "{rule:?} {variant:?}: a 6-pixel gap is open");
                        } else if rule == SliceRule::Conservative {
                            assert!(got, "{variant:?}: a sub-pixel gap is closed, {seg:?}");
                        }
                    }
                }
            }
        }
    }
}

// ---------------------------------------------------------- directions

/// Directions on the axes, the cube's edges and corners, the cell
/// boundaries of face 0, each negated and with each component moved one
/// ulp up and down (a zero moves to ± the smallest subnormal).
fn special_directions(r: u32) -> Vec<DVec3> {
    let mut base = Vec::new();
    for axis in 0..3 {
        let mut d = DVec3::ZERO;
        d[axis] = 1.0;
        base.push(d);
        for s in [1.0, -1.0] {
            d[(axis + 1) % 3] = s;
            base.push(d);
        }
    }
    for sy in [1.0, -1.0] {
        for sz in [1.0, -1.0] {
            base.push(DVec3::new(1.0, sy, sz));
        }
    }
    for k in 0..=r {
        // Face coordinate of the warped cell boundary α = 2k / r − 1.
        let alpha = 2.0 * f64::from(k) / f64::from(r) - 1.0;
        let a = (((alpha.abs() + 1.0).powi(2) - 1.0) / 3.0).copysign(alpha);
        base.push(DVec3::new(1.0, a, 0.0));
        base.push(DVec3::new(1.0, a, a));
    }
    let mut out = Vec::new();
    for d in base {
        out.extend([d, -d]);
        for axis in 0..3 {
            for step in [f64::next_up, f64::next_down] {
                let mut e = d;
                e[axis] = step(e[axis]);
                out.extend([e, -e]);
            }
        }
    }
    out
}

/// The member nearest to the line of `d` by brute force, and its angle.
fn brute_nearest(set: &DirectionSet, d: DVec3) -> (usize, f64) {
    (0..set.len())
        .map(|k| (k, line_angle(d.normalize(), set.direction(k))))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
}

/// nearest() and interpolate() at one direction: in range, truly nearest
/// (up to ties), the same for d and −d, weights finite, ≥ 0, summing to 1.
fn check_lookup(set: &DirectionSet, d: DVec3) {
    let k = set.nearest(d);
    assert!(k < set.len(), "r={} nearest({d:?}) = {k}", set.resolution());
    let angle = line_angle(d.normalize(), set.direction(k));
    let (best, best_angle) = brute_nearest(set, d);
    assert!(
        angle <= best_angle + 1e-12,
        "r={} {d:?}: nearest {k} at {angle}, but {best} at {best_angle}",
        set.resolution()
    );
    assert!(
        angle <= set.worst_angle() + 1e-12,
        "{d:?} beyond the worst angle"
    );
    assert_eq!(set.nearest(-d), k, "{d:?}: a line has one nearest member");
    let weights = set.interpolate(d);
    let mut sum = 0.0;
    for (m, w) in weights {
        assert!(m < set.len(), "{d:?}: interpolate member {m}");
        assert!(w.is_finite() && w >= 0.0, "{d:?}: weight {w}");
        sum += w;
    }
    assert!((sum - 1.0).abs() < 1e-12, "{d:?}: weights sum to {sum}");
}

/// A 2 m box around the world origin and anchors at (±6)³, indexed under
/// `rule`. The box is off-centre so that lines through the origin along the
/// axes, edges and corners do not meet its faces on their diagonals (the
/// exact reference may miss such hits, see the shared-edge case).
fn box_index(r: u32, rule: SliceRule) -> (Scene, Index<Occupancy>, Reference) {
    let mut triangles = cuboid(Vec3::new(-0.7, -1.2, -0.9), Vec3::new(1.3, 0.8, 1.1));
    triangles.extend(anchors());
    let scene = scene_of(&triangles);
    let index = build(&scene, r, 64, rule);
    let reference = Reference::new(&scene);
    (scene, index, reference)
}

/// Segments along `d` (exactly: local ends ±4·d, so p1 − p0 = 8·d): one
/// through the world origin inside the box, occluded; one 3.5 m beside it,
/// free. Every answer must be that of the frame `nearest` names, agree with
/// the exact reference, and `visibility` must be 0 and 1 (to rounding: the
/// weights sum to 1 within an ulp or two).
fn check_answers(index: &Index<Occupancy>, reference: &Reference, d: DVec3) {
    let (side, _) = orthonormal_basis(d.normalize());
    let centre = -index.origin; // the world origin, where the box is
    for (offset, blocked) in [(DVec3::ZERO, true), (side * 3.5, false)] {
        let seg = LocalSegment {
            p0: centre + offset - d * 4.0,
            p1: centre + offset + d * 4.0,
        };
        if !reference_sees_negative_zero(&seg) {
            assert_eq!(reference.occluded(seg.p0, seg.p1), blocked, "exact {d:?}");
        }
        let k = index.directions.nearest(seg.p1 - seg.p0);
        for variant in VARIANTS {
            let o = opts(variant);
            let got = index.occluded(&seg, &o);
            assert_eq!(got, index.occluded_in(k, &seg, &o), "{d:?}: frame {k}");
            assert_eq!(got, blocked, "{variant:?} {d:?}: offset {offset}");
            let v = index.visibility(&seg, &o);
            let want = if blocked { 0.0 } else { 1.0 };
            assert!(
                (v - want).abs() < 1e-12,
                "{variant:?} {d:?}: visibility {v}"
            );
        }
    }
}

/// Does the f32 ray direction the exact reference derives for `seg` have a
/// −0.0 component? obvhs then misses (see
/// `the_exact_reference_ignores_the_sign_of_zero`), so those comparisons are skipped.
fn reference_sees_negative_zero(seg: &LocalSegment) -> bool {
    let delta = seg.p1 - seg.p0;
    let direction = (delta / delta.length()).as_vec3();
    direction
        .to_array()
        .iter()
        .any(|c| *c == 0.0 && c.is_sign_negative())
}

/// A segment straight through a wall, its ends differing only in the sign
/// of a zero coordinate: the exact reference must call it occluded whatever
/// that sign. obvhs's `safe_inverse` gives −0.0 a negative inverse while its
/// octant test (`dir < 0.0`) calls it positive, and the traversal misses.
#[test]
fn the_exact_reference_ignores_the_sign_of_zero() {
    let v = Vec3::new;
    let wall = quad(
        v(0.0, -1.0, -1.0),
        v(0.0, 1.0, -1.0),
        v(0.0, 1.0, 1.0),
        v(0.0, -1.0, 1.0),
    );
    let scene = scene_of(&wall);
    assert_eq!(scene.origin, DVec3::ZERO);
    let reference = Reference::new(&scene);
    for (p0, p1) in [
        (v(4.0, 0.0, 0.3), v(-4.0, 0.0, 0.3)),
        (v(4.0, 0.0, 0.3), v(-4.0, -0.0, 0.3)),
        (v(4.0, 0.3, -0.0), v(-4.0, 0.3, 0.0)),
    ] {
        let seg = local(&scene, p0, p1);
        assert!(reference.occluded(seg.p0, seg.p1), "{p0:?} → {p1:?}");
    }
    // The same through an f64 component too small for f32.
    let seg = LocalSegment {
        p0: DVec3::new(4.0, 1e-300, 0.3),
        p1: DVec3::new(-4.0, -1e-300, 0.3),
    };
    assert!(reference.occluded(seg.p0, seg.p1), "{seg:?}");
}

#[test]
fn directions_on_axes_edges_corners_and_one_ulp_off() {
    for r in 4..8 {
        let set = DirectionSet::new(r).unwrap();
        let directions = special_directions(r);
        for &d in &directions {
            check_lookup(&set, d);
        }
        for rule in RULES {
            let (_, index, reference) = box_index(r, rule);
            for &d in &directions {
                check_answers(&index, &reference, d);
            }
        }
    }
}

/// Where the nearest member changes under a rotation of one ulp: bisect the
/// arc between a member and its runner-up down to adjacent directions. Both
/// sides must be valid near-ties and give the same answers, each that of a
/// valid frame.
#[test]
fn directions_where_the_nearest_member_switches() {
    let mut rng = Pcg64::seed_from_u64(31);
    let mut starts = vec![
        DVec3::new(1.0, 0.999, 0.3),
        DVec3::new(1.0, 0.98, 0.97),
        DVec3::new(1.0, 1.02, 0.1),
        DVec3::new(-0.2, 1.0, -1.0),
    ];
    starts.extend((0..12).map(|_| {
        DVec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
    }));
    for r in [4, 5] {
        let set = DirectionSet::new(r).unwrap();
        let boxes = RULES.map(|rule| box_index(r, rule));
        for &start in &starts {
            let a = set.nearest(start);
            let ca = set.direction(a);
            let runner_up = (0..set.len())
                .filter(|&k| k != a)
                .min_by(|&i, &j| {
                    line_angle(start.normalize(), set.direction(i))
                        .total_cmp(&line_angle(start.normalize(), set.direction(j)))
                })
                .unwrap();
            let cb = set.direction(runner_up) * set.direction(runner_up).dot(ca).signum();
            let at = |t: f64| (ca * (1.0 - t) + cb * t).normalize();
            let (mut lo, mut hi) = (0.0, 1.0);
            assert_eq!(set.nearest(at(lo)), a);
            assert_ne!(set.nearest(at(hi)), a, "{start}: the runner-up's centre");
            for _ in 0..80 {
                let m = 0.5 * (lo + hi);
                if set.nearest(at(m)) == a {
                    lo = m
                } else {
                    hi = m
                }
            }
            let (before, after) = (at(lo), at(hi));
            let (ka, kb) = (set.nearest(before), set.nearest(after));
            assert_ne!(ka, kb);
            assert!(line_angle(before, after) < 1e-12, "a tiny rotation");
            // A near-tie: both members are equally near on both sides.
            let gap = line_angle(before, set.direction(ka)) - line_angle(before, set.direction(kb));
            assert!(gap.abs() < 1e-9, "r={r} {start}: not a tie ({gap})");
            for d in [before, after] {
                check_lookup(&set, d);
                for (_, index, reference) in &boxes {
                    check_answers(index, reference, d);
                }
            }
        }
    }
}

/// nearest() takes "any non-zero, finite vector": the answer must not depend
/// on the vector's length, also where its squared length under- or overflows
/// (scales whose product is exact, so the direction itself does not change).
#[test]
fn nearest_does_not_depend_on_the_vector_length() {
    let set = DirectionSet::new(5).unwrap();
    let mut rng = Pcg64::seed_from_u64(41);
    let mut ds = special_directions(5);
    ds.extend((0..50).map(|_| {
        DVec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
    }));
    for d in ds {
        let k = set.nearest(d);
        let scales = [
            1e-200,
            1e-170,
            1e-150,
            1e150,
            1e160,
            1e200,
            f64::MIN_POSITIVE,
        ];
        for scale in scales {
            if d * scale / scale != d {
                continue; // a subnormal component was lost: another direction
            }
            let got = no_panic("nearest", || set.nearest(d * scale));
            // Equal, or an exact tie broken by one ulp of the rescaling.
            let (a, b) = (
                line_angle(d.normalize(), set.direction(got)),
                line_angle(d.normalize(), set.direction(k)),
            );
            assert!(
                got == k || (a - b).abs() < 1e-12,
                "nearest({:?}) = {got} vs nearest({d:?}) = {k}",
                d * scale
            );
        }
    }
}

// ------------------------------------------------- trivial and huge ones

/// Zero-length segments, segments outside the bounds, from outside to
/// inside, and segments a million times longer than the scene.
#[test]
fn trivial_outside_and_huge_segments() {
    let scene = scene_of(&ground_box());
    let reference = Reference::new(&scene);
    let size = scene.local_bounds.diagonal() as f32;
    let far = 1e6 * size;
    let v = Vec3::new;
    // (from, to, occluded, compare with the exact reference)
    let cases = [
        // Zero length: inside the box, on the ground, in the open, outside.
        (v(0.0, 1.0, 0.0), v(0.0, 1.0, 0.0), false, true),
        (v(5.0, 0.0, 5.0), v(5.0, 0.0, 5.0), false, true),
        (v(5.0, 1.0, -5.0), v(5.0, 1.0, -5.0), false, true),
        (v(50.0, 1.0, 0.0), v(50.0, 1.0, 0.0), false, true),
        // Entirely outside the bounds.
        (v(100.0, 50.0, 0.0), v(100.0, -50.0, 0.0), false, true),
        (v(-30.0, 1.0, 0.0), v(-12.0, 1.0, 0.0), false, true),
        (v(-5.0, 7.0, -5.0), v(5.0, 9.0, 5.0), false, true),
        // From outside: into the box, to the open, onto the ground.
        (v(50.0, 1.0, 0.3), v(-5.0, 1.0, 0.0), true, true),
        (v(50.0, 1.0, -5.0), v(5.0, 1.0, -5.0), false, true),
        (v(-5.0, 30.0, -5.0), v(-5.0, 0.0, -5.0), false, true),
        // A million times the scene: through the box, above it, from the open.
        (v(-far, 1.0, 0.5), v(far, 1.0, -0.5), true, false),
        (v(-far, 3.0, 0.0), v(far, 3.0, 0.5), false, false),
        (v(5.0, 1.0, -5.0), v(far, 1.0, -5.0), false, false),
        (v(-5.0, 1.0, 5.0), v(-5.0, far, 5.0), false, false),
        // From 4 m beyond the box to far away through it.
        (v(5.0, 1.0, 0.0), v(-far, 1.0, 0.0), true, false),
    ];
    for rule in RULES {
        let index = build(&scene, 4, 64, rule);
        for &(p0, p1, blocked, exact) in &cases {
            let seg = local(&scene, p0, p1);
            let reference_says = reference.occluded(seg.p0, seg.p1);
            if exact {
                assert_eq!(reference_says, blocked, "exact {p0} → {p1}");
            } else {
                eprintln!("exact {p0} → {p1}: occluded {reference_says}");
            }
            for variant in VARIANTS {
                let o = opts(variant);
                let got = index.occluded(&seg, &o);
                let v = index.visibility(&seg, &o);
                eprintln!("{rule:?} {variant:?} {p0} → {p1}: occluded {got}, visibility {v}");
                // The midpoint variant reads the one column under the midpoint
                // of the segment's part near the scene: for these long
                // segments that column may miss the box, so only the traced
                // variant is held to the exact answer.
                if variant == Variant::Traced {
                    assert_eq!(got, blocked, "{rule:?} {variant:?} {p0} → {p1}");
                    let visible = if blocked { 0.0 } else { 1.0 };
                    assert!((v - visible).abs() < 1e-12, "{rule:?} {variant:?}: {v}");
                }
            }
        }
    }
}

/// Segments through the box whose ends lie up to 10^15 away: the traced
/// variant still calls them occluded (the query cuts off the far ends before
/// computing voxel coordinates). Beyond, f64 cancellation in the cut (an ulp
/// of 10^17 is 16) moves the cut ends by more than the box: those answers are
/// only required not to panic, up to ±`MAX_COORDINATE`. Found: before the cut
/// existed, segments past ~10^17 were called free.
#[test]
fn segments_up_to_the_largest_coordinate_through_the_box() {
    let scene = scene_of(&ground_box());
    let lengths = (6..=17).map(|e| 10f32.powi(e)).chain([MAX_COORDINATE]);
    for rule in RULES {
        let index = build(&scene, 4, 64, rule);
        for l in lengths.clone() {
            for (p0, p1) in [
                (Vec3::new(-l, 1.0, 0.25), Vec3::new(l, 1.0, 0.25)),
                (Vec3::new(-l, 1.0, -l), Vec3::new(l, 1.0, l)),
                (Vec3::splat(-l), Vec3::splat(l)),
            ] {
                let seg = local(&scene, p0, p1);
                for variant in VARIANTS {
                    let got = no_panic("occluded", || index.occluded(&seg, &opts(variant)));
                    if variant == Variant::Traced && l <= 1e15 {
                        assert!(got, "{rule:?} {variant:?}: {p0} → {p1}");
                    }
                }
            }
        }
    }
}

// ------------------------------------------------ translation and scale

/// Midpoint, traced, traced visibility and exact answers per segment.
fn all_answers(
    triangles: &[Tri],
    segments: &[(Vec3, Vec3)],
    offset: f32,
    scale: f32,
    rule: SliceRule,
) -> Vec<(bool, bool, u64, bool)> {
    let scene = scene_moved(triangles, offset, scale);
    let index = build(&scene, 4, 64, rule);
    let reference = Reference::new(&scene);
    let moved = |p: Vec3| p * scale + Vec3::splat(offset);
    segments
        .iter()
        .map(|&(p0, p1)| {
            let s = local(&scene, moved(p0), moved(p1));
            (
                index.occluded(&s, &opts(Variant::Midpoint)),
                index.occluded(&s, &opts(Variant::Traced)),
                index.visibility(&s, &opts(Variant::Traced)).to_bits(),
                reference.occluded(s.p0, s.p1),
            )
        })
        .collect()
}

/// Random segment ends in the scene's box; on a 1/4 grid when `grid`.
fn random_ends(n: usize, seed: u64, grid: bool) -> Vec<(Vec3, Vec3)> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut p = || {
        let q = Vec3::new(
            rng.random_range(-11.0..11.0),
            rng.random_range(-1.0..7.0),
            rng.random_range(-11.0..11.0),
        );
        if grid { (q * 4.0).round() / 4.0 } else { q }
    };
    (0..n).map(|_| (p(), p())).collect()
}

#[test]
fn translation_and_power_of_two_scaling_change_no_answer() {
    let triangles = ground_box();
    let segments = random_ends(2000, 51, true);
    for rule in RULES {
        let base = all_answers(&triangles, &segments, 0.0, 1.0, rule);
        assert!(
            base.iter().any(|a| a.1) && base.iter().any(|a| !a.1),
            "mixed answers"
        );
        for (offset, scale) in [
            (1e6, 1.0),
            (-1e6, 1.0),
            (0.0, (-10f32).exp2()),
            (0.0, 1024.0),
        ] {
            let moved = all_answers(&triangles, &segments, offset, scale, rule);
            let differ: Vec<usize> = (0..segments.len())
                .filter(|&i| moved[i] != base[i])
                .collect();
            assert!(
                differ.is_empty(),
                "{rule:?}: {} answers change at offset {offset}, scale {scale}; first {:?}: {:?} vs {:?}",
                differ.len(),
                segments[differ[0]],
                moved[differ[0]],
                base[differ[0]]
            );
        }
    }
}

/// Arbitrary f32 coordinates (random triangles among the ground box, random
/// segment ends) rounded to f32 after a translation of ±10^6: each variant
/// misclassifies, against the exact reference of the translated scene, at
/// most one percentage point more than untranslated.
#[test]
fn arbitrary_coordinates_translated_far_keep_their_accuracy() {
    let mut rng = Pcg64::seed_from_u64(61);
    let mut triangles = ground_box();
    for _ in 0..300 {
        let c = Vec3::new(
            rng.random_range(-9.0..9.0),
            rng.random_range(0.0..5.0),
            rng.random_range(-9.0..9.0),
        );
        let mut corner = || c + Vec3::new(rng.random(), rng.random(), rng.random()) - 0.5;
        triangles.push([corner(), corner(), corner()]);
    }
    let segments = random_ends(4000, 62, false);
    let rate = |answers: &[(bool, bool, u64, bool)], pick: fn(&(bool, bool, u64, bool)) -> bool| {
        answers.iter().filter(|a| pick(a) != a.3).count() as f64 / answers.len() as f64
    };
    type Pick = fn(&(bool, bool, u64, bool)) -> bool;
    let picks: [(&str, Pick); 2] = [("midpoint", |a| a.0), ("traced", |a| a.1)];
    for rule in RULES {
        let base = all_answers(&triangles, &segments, 0.0, 1.0, rule);
        for offset in [1e6, -1e6] {
            let moved = all_answers(&triangles, &segments, offset, 1.0, rule);
            for (name, pick) in picks {
                let (r0, r1) = (rate(&base, pick), rate(&moved, pick));
                eprintln!(
                    "{rule:?} {name}: {:.2}% wrong at 0, {:.2}% at {offset}",
                    100.0 * r0,
                    100.0 * r1
                );
                assert!(r1 <= r0 + 0.01, "{rule:?} {name} at {offset}: {r1} vs {r0}");
            }
        }
    }
}

// ------------------------------------------------------ scene ingestion

/// Degenerate (repeated and collinear vertices, or collapsing in f32),
/// duplicate and non-finite triangles: the bad ones are dropped and counted,
/// duplicates kept, and every answer is the clean scene's.
#[test]
fn degenerate_duplicate_and_non_finite_triangles() {
    let clean = ground_box();
    let mut dirty = clean.clone();
    let v = Vec3::new;
    let degenerate = [
        [v(1.0, 2.0, 3.0), v(1.0, 2.0, 3.0), v(2.0, 1.0, 0.0)],
        [v(0.0, 1.0, 0.0), v(1.0, 1.0, 0.0), v(2.0, 1.0, 0.0)],
        [v(4.0, 4.0, 4.0); 3],
    ];
    let non_finite = [
        [v(0.0, 0.0, 0.0), v(f32::NAN, 0.0, 0.0), v(0.0, 1.0, 0.0)],
        [
            v(0.0, 0.0, 0.0),
            v(0.0, f32::INFINITY, 0.0),
            v(0.0, 1.0, 0.0),
        ],
        [
            v(f32::NEG_INFINITY, 0.0, 0.0),
            v(0.0, 0.0, 1.0),
            v(0.0, 1.0, 0.0),
        ],
        [v(f32::NAN, f32::NAN, f32::NAN); 3],
    ];
    dirty.extend(degenerate);
    dirty.extend(non_finite);
    dirty.extend(clean.iter().take(6).copied()); // duplicates
    let mut world: Vec<[DVec3; 3]> = dirty.iter().map(|t| t.map(Vec3::as_dvec3)).collect();
    // Distinct in f64, one point once rounded to local f32.
    let p = DVec3::new(2.0, 1.0, 2.0);
    world.push([p, p + DVec3::splat(1e-12), p + DVec3::new(1e-12, 0.0, 0.0)]);
    let dirty_scene = Scene::from_world("dirty", &world, LoadStats::default());
    let clean_scene = scene_of(&clean);
    let stats = &dirty_scene.stats;
    assert_eq!(stats.triangles_read, world.len());
    assert_eq!(stats.dropped_non_finite, non_finite.len());
    assert_eq!(stats.dropped_degenerate, degenerate.len() + 1);
    assert_eq!(stats.kept(), clean.len() + 6);
    assert_eq!(dirty_scene.triangles.len(), clean.len() + 6);
    assert_eq!(dirty_scene.origin, clean_scene.origin);
    assert_eq!(dirty_scene.local_bounds, clean_scene.local_bounds);
    let segments = random_ends(2000, 71, false);
    for rule in RULES {
        let answers = |scene: &Scene| {
            let index = build(scene, 4, 64, rule);
            let reference = Reference::new(scene);
            segments
                .iter()
                .map(|&(a, b)| {
                    let s = local(scene, a, b);
                    let [m, t] = VARIANTS.map(|v| index.occluded(&s, &opts(v)));
                    (m, t, reference.occluded(s.p0, s.p1))
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(answers(&dirty_scene), answers(&clean_scene), "{rule:?}");
    }
}

fn empty_scenes() -> Vec<Scene> {
    let nan = DVec3::splat(f64::NAN);
    let p = DVec3::new(1.0, 2.0, 3.0);
    vec![
        Scene::from_world("empty", &[], LoadStats::default()),
        Scene::from_world(
            "all dropped",
            &[[nan, p, p], [p, p, p * 2.0]],
            LoadStats::default(),
        ),
    ]
}

/// Queries on an index of an empty scene: all free, visibility 1.
fn assert_empty_index_is_free(index: &Index<Occupancy>, scene: &Scene, what: &str) {
    let v = Vec3::new;
    for (p0, p1) in [
        (v(0.0, 0.0, 0.0), v(1.0, 1.0, 1.0)),
        (v(-1e6, 2.0, 3.0), v(1e6, 2.0, 3.0)),
        (v(1.0, 2.0, 3.0), v(1.0, 2.0, 3.0)),
    ] {
        let seg = local(scene, p0, p1);
        for variant in VARIANTS {
            let o = opts(variant);
            assert!(
                !no_panic(what, || index.occluded(&seg, &o)),
                "{what}: {p0} → {p1}"
            );
            assert_eq!(no_panic(what, || index.visibility(&seg, &o)), 1.0, "{what}");
        }
    }
}

/// Scene::from_world with no triangles (or none left): Index::build and the
/// exact reference must not panic, and every segment is free.
#[test]
fn an_empty_scene_builds_and_everything_is_free() {
    for scene in empty_scenes() {
        assert!(scene.triangles.is_empty());
        let what = scene.name.clone();
        let index = no_panic(&what, || {
            Index::build(&scene, DirectionSet::new(4).unwrap(), params(32))
        });
        assert_empty_index_is_free(&index, &scene, &what);
        let sampled = no_panic(&what, || build(&scene, 4, 32, SliceRule::Sampled));
        assert_empty_index_is_free(&sampled, &scene, &what);
        let reference = no_panic(&what, || Reference::new(&scene));
        assert!(!no_panic(&what, || reference.occluded(DVec3::ZERO, DVec3::ONE)));
    }
}

/// The same with the default sizing (voxels of 1/256 of the diagonal).
#[test]
fn an_empty_scene_builds_with_the_default_sizing() {
    for scene in empty_scenes() {
        let what = format!("{}, default sizing", scene.name);
        for rule in RULES {
            let sizing = FrameSizing::default_for(&scene);
            let index = no_panic(&what, || {
                Index::build_with(&scene, DirectionSet::new(4).unwrap(), sizing, rule)
            });
            assert_empty_index_is_free(&index, &scene, &what);
        }
    }
}

/// One triangle: crossed perpendicularly and obliquely through its centroid,
/// passed beside, and met in its own plane (printed: the exact reference and
/// the sampled rule see nothing there, the conservative rule sees the touch).
#[test]
fn a_single_triangle() {
    let v = Vec3::new;
    let scene = scene_of(&[[v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0)]]);
    let reference = Reference::new(&scene);
    let c = v(2.0 / 3.0, 2.0 / 3.0, 0.0);
    let cases = [
        (c - Vec3::Z, c + Vec3::Z, true),
        (c - v(1.0, 0.5, 1.0), c + v(1.0, 0.5, 1.0), true),
        (v(1.5, 1.5, -1.0), v(1.5, 1.5, 1.0), false),
        (v(0.1, 0.1, 0.5), v(1.2, 0.4, 0.8), false),
    ];
    let coplanar = local(&scene, v(-1.0, 0.5, 0.0), v(3.0, 0.5, 0.0));
    for rule in RULES {
        let index = build(&scene, 5, 64, rule);
        for &(p0, p1, blocked) in &cases {
            let seg = local(&scene, p0, p1);
            assert_eq!(
                reference.occluded(seg.p0, seg.p1),
                blocked,
                "exact {p0} → {p1}"
            );
            for variant in VARIANTS {
                let got = index.occluded(&seg, &opts(variant));
                assert_eq!(got, blocked, "{rule:?} {variant:?} {p0} → {p1}");
            }
        }
        for variant in VARIANTS {
            let got = index.occluded(&coplanar, &opts(variant));
            eprintln!(
                "single triangle, coplanar {rule:?} {variant:?}: occluded {got}, exact {}",
                reference.occluded(coplanar.p0, coplanar.p1)
            );
        }
    }
}

// ---------------------------------------------- shared edges and vertices

/// Segments exactly through the shared diagonal of a two-triangle quad and
/// through vertices and edges shared by several triangles of a 2 × 2 grid
/// of quads: occluded under the conservative rule by both variants. The
/// exact reference's misses are counted and printed, not asserted; so are
/// the sampled rule's: it lets a segment slip through a surface where it
/// clips a column's corner (README, "Slicing rules"), and the shared vertex
/// at the scene's centre is a pixel corner of every frame with an even
/// pixel count, where an interior point of one triangle leaks the same way.
#[test]
fn segments_through_shared_edges_and_vertices() {
    let v = Vec3::new;
    let p = |x: f32, y: f32| v(x, y, 0.0);
    let single = quad(p(-1.0, -1.0), p(1.0, -1.0), p(1.0, 1.0), p(-1.0, 1.0)).to_vec();
    let mut grid = Vec::new();
    for (x, y) in [(-1.0, -1.0), (0.0, -1.0), (-1.0, 0.0), (0.0, 0.0)] {
        grid.extend(quad(
            p(x, y),
            p(x + 1.0, y),
            p(x + 1.0, y + 1.0),
            p(x, y + 1.0),
        ));
    }
    let on_diagonal = [p(0.0, 0.0), p(0.25, 0.25), p(-0.5, -0.5), p(0.625, 0.625)];
    // The centre vertex (6 triangles), an edge midpoint inside, and a vertex
    // on the grid's border.
    let on_grid = [
        p(0.0, 0.0),
        p(0.5, 0.0),
        p(0.0, -0.5),
        p(1.0, 0.0),
        p(0.5, 0.5),
    ];
    // Half-segments, all exact in f32 and well beyond both endpoint trims.
    let offsets = [
        v(0.0, 0.0, 4.0),
        v(1.0, 0.5, 4.0),
        v(-2.0, 1.0, 2.0),
        v(4.0, 4.0, 1.0),
    ];
    for (name, triangles, points) in [
        ("quad", single, &on_diagonal[..]),
        ("grid", grid, &on_grid[..]),
    ] {
        let mut all = triangles;
        all.extend(anchors());
        let scene = scene_of(&all);
        let reference = Reference::new(&scene);
        let segments: Vec<LocalSegment> = points
            .iter()
            .flat_map(|&c| offsets.map(|o| local(&scene, c - o, c + o)))
            .collect();
        let misses = segments
            .iter()
            .filter(|s| !reference.occluded(s.p0, s.p1))
            .count();
        eprintln!(
            "{name}: the exact reference misses {misses} of {}",
            segments.len()
        );
        for r in [4, 5] {
            for rule in RULES {
                let index = build(&scene, r, 64, rule);
                let mut leaks = 0;
                for seg in &segments {
                    for variant in VARIANTS {
                        let got = index.occluded(seg, &opts(variant));
                        match rule {
                            SliceRule::Conservative => {
                                assert!(got, "{name} r={r} {rule:?} {variant:?}: {seg:?}")
                            }
                            SliceRule::Sampled => leaks += usize::from(!got),
                        }
                    }
                }
                if rule == SliceRule::Sampled {
                    eprintln!(
                        "{name} r={r} sampled: {leaks} of {} answers free",
                        2 * segments.len()
                    );
                }
            }
        }
    }
}

// ------------------------------------------------------- f32 extremes

/// The error `Segment::to_local` documents for these ends, if any: the first
/// end that is not finite, or beyond ±MAX_COORDINATE.
fn expected_error(p0: Vec3, p1: Vec3) -> Option<QueryError> {
    [p0, p1].into_iter().find_map(|p| {
        if !p.is_finite() {
            Some(QueryError::NonFinite(p))
        } else if p.abs().max_element() > MAX_COORDINATE {
            Some(QueryError::OutOfRange(p))
        } else {
            None
        }
    })
}

fn same_error(a: &QueryError, b: &QueryError) -> bool {
    let bits = |p: &Vec3| p.to_array().map(f32::to_bits);
    match (a, b) {
        (QueryError::NonFinite(x), QueryError::NonFinite(y))
        | (QueryError::OutOfRange(x), QueryError::OutOfRange(y)) => bits(x) == bits(y),
        _ => false,
    }
}

/// Subnormals, zeros, ±f32::MAX, ±MAX_COORDINATE and one ulp beyond, NaNs
/// and infinities as segment ends: `to_local` rejects exactly the documented
/// ones, and every accepted segment gets an answer (a bool, a visibility in
/// [0, 1]) without a panic; tiny segments are free.
#[test]
fn f32_extremes_as_segment_ends() {
    let sub = f32::from_bits(1);
    let values = [
        0.0,
        -0.0,
        sub,
        -sub,
        f32::MIN_POSITIVE,
        f32::MIN_POSITIVE / 2.0,
        1.0,
        -1.0,
        MAX_COORDINATE,
        -MAX_COORDINATE,
        MAX_COORDINATE.next_up(),
        -MAX_COORDINATE.next_up(),
        f32::MAX,
        -f32::MAX,
        f32::NAN,
        -f32::NAN,
        f32::from_bits(0x7f80_0001),
        f32::INFINITY,
        f32::NEG_INFINITY,
    ];
    let points: Vec<Vec3> = values
        .iter()
        .flat_map(|&x| {
            [
                Vec3::splat(x),
                Vec3::new(x, 1.0, 0.25),
                Vec3::new(0.5, x, -0.25),
                Vec3::new(0.5, 1.0, x),
            ]
        })
        .collect();
    let scene = scene_of(&ground_box());
    let reference = Reference::new(&scene);
    let indices = RULES.map(|rule| build(&scene, 4, 32, rule));
    let mut accepted = 0;
    for &p0 in &points {
        for &p1 in &points {
            let got = no_panic("to_local", || Segment::new(p0, p1).to_local(scene.origin));
            match (got, expected_error(p0, p1)) {
                (Err(e), Some(want)) => {
                    assert!(same_error(&e, &want), "{p0} {p1}: {e:?}, want {want:?}")
                }
                (Ok(_), Some(want)) => panic!("{p0} → {p1} accepted, want {want:?}"),
                (Err(e), None) => panic!("{p0} → {p1} rejected: {e:?}"),
                (Ok(seg), None) => {
                    accepted += 1;
                    let what = format!("{p0} → {p1}");
                    no_panic(&what, || reference.occluded(seg.p0, seg.p1));
                    for index in &indices {
                        for variant in VARIANTS {
                            let o = opts(variant);
                            let blocked = no_panic(&what, || index.occluded(&seg, &o));
                            let v = no_panic(&what, || index.visibility(&seg, &o));
                            assert!((0.0..=1.0).contains(&v), "{what}: visibility {v}");
                            if (seg.p1 - seg.p0).length() < 1e-3 {
                                assert!(!blocked && v == 1.0, "{what}: tiny but occluded");
                            }
                        }
                    }
                }
            }
        }
    }
    assert!(accepted > 1000, "{accepted} accepted");
    // Through the box at y = 1 from −MAX_COORDINATE to +MAX_COORDINATE: printed.
    let huge = local(
        &scene,
        Vec3::new(-MAX_COORDINATE, 1.0, 0.25),
        Vec3::new(MAX_COORDINATE, 1.0, 0.25),
    );
    for (index, rule) in indices.iter().zip(RULES) {
        for variant in VARIANTS {
            eprintln!(
                "±1e18 through the box {rule:?} {variant:?}: occluded {}",
                index.occluded(&huge, &opts(variant))
            );
        }
    }
}

// ---------------------------------------------------------------- pencils

fn pencil_query(from: Shape, to: Shape) -> PencilQuery {
    PencilQuery {
        from,
        to,
        samples: Some(64),
        tolerance: None,
        max_samples: None,
        seed: 3,
        directions: Default::default(),
        variant: None,
        method: None,
        mode: None,
    }
}

fn point(position: [f64; 3]) -> Shape {
    Shape::Point {
        position,
        normal: None,
    }
}

fn light() -> Shape {
    Shape::Parallelogram {
        corner: [-1.0, 5.0, -1.0],
        edges: [[2.0, 0.0, 0.0], [0.0, 0.0, 2.0]],
    }
}

/// Pencils with NaN, infinite, unbounded or zero-area shapes, zero normals
/// and bad budgets: `PencilError` from validation and from `answer_all`
/// with both oracles, never a panic.
#[test]
fn bad_pencils_are_errors() {
    let nan = f64::NAN;
    let inf = f64::INFINITY;
    let tri = |vertices: [[f64; 3]; 3]| Shape::Triangle { vertices };
    let disk = |centre: [f64; 3], normal: [f64; 3], radius: f64| Shape::Disk {
        centre,
        normal,
        radius,
    };
    let bad_shapes = vec![
        point([nan, 1.0, 0.0]),
        point([0.0, inf, 0.0]),
        point([0.0, 0.0, 1e19]),
        Shape::Point {
            position: [0.0, 1.0, 0.0],
            normal: Some([0.0, 0.0, 0.0]),
        },
        Shape::Point {
            position: [0.0, 1.0, 0.0],
            normal: Some([nan, 1.0, 0.0]),
        },
        tri([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 0.0]]),
        tri([[0.0, 1.0, 0.0]; 3]),
        tri([[0.0, 1.0, 0.0], [1e-200, 1.0, 0.0], [0.0, 1.0, 1e-200]]),
        tri([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.5, 1.0, 1e-14]]),
        tri([[0.0, 1.0, 0.0], [nan, 1.0, 0.0], [0.0, 2.0, 0.0]]),
        Shape::Parallelogram {
            corner: [0.0, 1.0, 0.0],
            edges: [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        },
        Shape::Parallelogram {
            corner: [0.0, 1.0, 0.0],
            edges: [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
        },
        Shape::Parallelogram {
            corner: [0.0, 1.0, 0.0],
            edges: [[1.0, 0.0, 0.0], [0.0, nan, 0.0]],
        },
        Shape::Parallelogram {
            corner: [0.0, 1.0, 0.0],
            edges: [[inf, 0.0, 0.0], [0.0, 1.0, 0.0]],
        },
        Shape::Polygon { vertices: vec![] },
        Shape::Polygon {
            vertices: vec![[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]],
        },
        Shape::Polygon {
            vertices: vec![[0.0, 1.0, 0.0]; 5],
        },
        Shape::Polygon {
            vertices: vec![[0.0, 1.0, 0.0], [nan; 3], [1.0, 1.0, 1.0]],
        },
        Shape::Polygon {
            vertices: (0..17)
                .map(|k| {
                    let a = TAU * f64::from(k) / 17.0;
                    [a.cos(), 1.0, a.sin()]
                })
                .collect(),
        },
        disk([0.0, 1.0, 0.0], [0.0, 1.0, 0.0], 0.0),
        disk([0.0, 1.0, 0.0], [0.0, 1.0, 0.0], -1.0),
        disk([0.0, 1.0, 0.0], [0.0, 1.0, 0.0], nan),
        disk([0.0, 1.0, 0.0], [0.0, 1.0, 0.0], inf),
        disk([0.0, 1.0, 0.0], [0.0, 0.0, 0.0], 1.0),
        disk([nan, 1.0, 0.0], [0.0, 1.0, 0.0], 1.0),
    ];
    let mut queries = Vec::new();
    for shape in bad_shapes {
        queries.push(pencil_query(shape.clone(), light()));
        queries.push(pencil_query(light(), shape));
    }
    let shape_errors = queries.len();
    let good = || pencil_query(point([0.0, 0.5, 0.0]), light());
    let budgets = [
        (Some(0), None, None),
        (Some(pencil::MAX_SAMPLES + 1), None, None),
        (Some(64), Some(0.01), None),
        (None, Some(nan), None),
        (None, Some(-0.1), None),
        (None, Some(0.0), None),
        (None, Some(inf), None),
        (None, Some(0.01), Some(0)),
    ];
    for (samples, tolerance, max_samples) in budgets {
        queries.push(PencilQuery {
            samples,
            tolerance,
            max_samples,
            ..good()
        });
    }
    let scene = scene_of(&ground_box());
    let index = build(&scene, 4, 32, SliceRule::Sampled);
    let reference = Reference::new(&scene);
    let approximate = no_panic("answer_all", || {
        pencil::answer_all(&queries, scene.origin, |p| {
            pencil::approximate(&index, p, DEFAULT_ENDPOINT_TOLERANCE)
        })
    });
    let exact = no_panic("answer_all", || {
        pencil::answer_all(&queries, scene.origin, |_| pencil::exact(&reference))
    });
    for (i, q) in queries.iter().enumerate() {
        let validated = no_panic("validate", || q.validate(scene.origin));
        for got in [
            validated.as_ref().map(|_| ()),
            approximate[i].as_ref().map(|_| ()),
            exact[i].as_ref().map(|_| ()),
        ] {
            match got {
                Err(PencilError::Shape(_)) if i < shape_errors => {}
                Err(PencilError::Budget(_)) if i >= shape_errors => {}
                other => panic!("query {i} {q:?}: {other:?}"),
            }
        }
    }
}

/// Valid pencils at the edges of the domain: a point to itself, two points
/// 10^-200 apart (a segment far shorter than the tolerance: free), ends at
/// ±10¹⁸ (the documented bound, written in f64: a review found it refused)
/// and disks of radius 10^-300 and 10¹⁸. No panic, visibility in [0, 1].
#[test]
fn extreme_valid_pencils_do_not_panic() {
    let scene = scene_of(&ground_box());
    let o = scene.origin.to_array();
    let m = 1e18;
    let queries = vec![
        pencil_query(point(o), point(o)),
        pencil_query(point(o), point([o[0] + 1e-200, o[1], o[2]])),
        pencil_query(
            point([o[0], o[1], o[2] + 1e-200]),
            point([o[0] + 1e-200, o[1] + 1e-200, o[2]]),
        ),
        pencil_query(point([-m, 1.0, 0.25]), point([m, 1.0, 0.25])),
        pencil_query(point([-m, -m, -m]), light()),
        pencil_query(
            Shape::Disk {
                centre: [5.0, 0.5, 5.0],
                normal: [0.0, 1.0, 0.0],
                radius: 1e-300,
            },
            light(),
        ),
        pencil_query(
            Shape::Disk {
                centre: [5.0, 0.5, 5.0],
                normal: [0.0, 1.0, 0.0],
                radius: m,
            },
            light(),
        ),
    ];
    for rule in RULES {
        let index = build(&scene, 4, 32, rule);
        let answers = no_panic("answer_all", || {
            pencil::answer_all(&queries, scene.origin, |p| {
                pencil::approximate(&index, p, DEFAULT_ENDPOINT_TOLERANCE)
            })
        });
        for (q, a) in queries.iter().zip(answers) {
            let a = a.unwrap_or_else(|e| panic!("{q:?}: {e}"));
            assert!(
                (0.0..=1.0).contains(&a.visibility),
                "{q:?}: {}",
                a.visibility
            );
        }
        let tiny = &queries[1..3];
        for a in pencil::answer_all(tiny, scene.origin, |p| {
            pencil::approximate(&index, p, DEFAULT_ENDPOINT_TOLERANCE)
        }) {
            assert_eq!(
                a.unwrap().visibility,
                1.0,
                "shorter than the tolerance: free"
            );
        }
    }
}
