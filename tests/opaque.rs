//! Opaque stretches: every line of the cone through an opaque voxel of an
//! m-layer hits the scene inside the stretch (the exact reference says so),
//! and simple sheets, flat or tilted, are proven where the argument says
//! they can be.

mod common;

use std::time::Instant;

use common::scenes::{real_models, sample, scene_of};
use glam::{BVec3, DVec2, DVec3, Vec3};
use qvis::frame::Frame;
use qvis::query::{
    Class, DEFAULT_ENDPOINT_TOLERANCE, Hybrid, Index, LocalSegment, Mode, Proofs, Stretches,
};
use qvis::reference::ENDPOINT_TRIM;
use qvis::scene::Scene;
use qvis::slice::{Occupancy, Topology, cpu, opaque_slabs, opaque_stretches};
use qvis::workload::uniform_in_box;
use qvis::{DirectionSet, FrameParams, FrameSizing, Reference, SliceRule};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

/// Depth margin of a test segment beyond the stretch, in slices: more than the
/// reference trims from each end (10⁻⁴ of the length), so the reference
/// looks at the whole stretch.
const DEPTH_MARGIN: f64 = 3e-4;

/// The frame of member `k` of the 13-resolution set at the default sizing,
/// and the set's worst angle.
fn frame_of(scene: &Scene, k: usize) -> (Frame, f64) {
    let set = DirectionSet::new(13).unwrap();
    let frame = Frame::sized(scene, set.direction(k), FrameSizing::default_for(scene));
    (frame, set.worst_angle())
}

/// A random unit direction within `cone` of `w`, uniform in solid angle.
fn in_cone(rng: &mut Pcg64, frame: &Frame, cone: f64) -> DVec3 {
    let cos = 1.0 - rng.random::<f64>() * (1.0 - cone.cos());
    let sin = (1.0 - cos * cos).max(0.0).sqrt();
    let azimuth = rng.random::<f64>() * std::f64::consts::TAU;
    let d = frame.w * cos + (frame.u * azimuth.cos() + frame.v * azimuth.sin()) * sin;
    if rng.random::<bool>() { d } else { -d }
}

/// The local segment of the line through voxel point `p` in direction `d`
/// between depths `z0` and `z1` (voxel coordinates).
fn between_depths(frame: &Frame, p: DVec3, d: DVec3, z0: f64, z1: f64) -> (DVec3, DVec3) {
    let at = |z: f64| frame.to_local(p) + d * ((z - p.z) * frame.voxel.z / d.dot(frame.w));
    (at(z0), at(z1))
}

/// The opaque voxels of a grid.
fn voxels(grid: &Occupancy) -> Vec<[u32; 3]> {
    let mut out = Vec::new();
    for j in 0..grid.nv() {
        for i in 0..grid.nu() {
            for s in 0..grid.slices() {
                if grid.get(i, j, s) {
                    out.push([i, j, s]);
                }
            }
        }
    }
    out
}

/// Random lines of the cone through random opaque voxels of the m-layers:
/// the reference must find a hit between the stretch's depths. Returns the
/// opaque voxels seen and the lines tested.
fn check_lines(scene: &Scene, directions: &[usize], lines: usize, rng: &mut Pcg64) -> [usize; 2] {
    let reference = Reference::new(scene);
    let topology = Topology::new(scene);
    let (mut seen, mut tested) = (0, 0);
    for &k in directions {
        let (frame, cone) = frame_of(scene, k);
        let conservative = cpu::slice(scene, &frame);
        for m in [1, 2, 4, 8] {
            let opaque = opaque_stretches(scene, &topology, &frame, cone, m);
            let all = voxels(&opaque);
            for &[i, j, s] in &all {
                assert!(
                    (s..s + m).any(|s| conservative.get(i, j, s)),
                    "{k}: opaque ({i}, {j}, {s}) of the {m}-layer is empty"
                );
            }
            seen += all.len();
            if all.is_empty() {
                continue;
            }
            tested += lines;
            for _ in 0..lines {
                let [i, j, s] = all[rng.random_range(0..all.len())];
                let (x, y) = (rng.random::<f64>(), rng.random::<f64>());
                let z = rng.random::<f64>() * f64::from(m);
                let p = DVec3::new(f64::from(i) + x, f64::from(j) + y, f64::from(s) + z);
                let d = in_cone(rng, &frame, cone);
                let (z0, z1) = (f64::from(s) - DEPTH_MARGIN, f64::from(s + m) + DEPTH_MARGIN);
                let (p0, p1) = between_depths(&frame, p, d, z0, z1);
                assert!(
                    reference.occluded(p0, p1),
                    "direction {k}: the line through {p} along {d} misses opaque ({i}, {j}, {s}) of the {m}-layer"
                );
            }
        }
    }
    [seen, tested]
}

#[test]
fn every_line_of_the_cone_through_an_opaque_voxel_hits_the_stretch() {
    let mut rng = Pcg64::seed_from_u64(14);
    let directions: Vec<usize> = (0..507).step_by(46).collect();
    let (mut seen, mut tested) = (0, 0);
    for name in [
        "5trees",
        "thin_walls",
        "closed_box",
        "ground_box",
        "pinetree",
    ] {
        let [found, lines] = check_lines(&sample(name), &directions, 2_000, &mut rng);
        println!("{name}: {found} opaque voxels, {lines} lines");
        (seen, tested) = (seen + found, tested + lines);
    }
    assert!(seen > 40_000, "too few opaque voxels to test: {seen}");
    assert!(tested >= 200_000, "too few lines: {tested}");
}

/// Slack beyond Q in the expectations: pixels within it of a decision are
/// not asserted either way.
const SLACK: f64 = 1e-6;

/// Sheets seen straight down z: the frame of w = z over the sheets plus an
/// edge-on wall beside them that gives the grid 31 slices over z ∈ [0, 10]
/// (the sheets' z keep clear of slab planes), its m-layer for a cone and
/// that layer's reach.
struct Straight {
    scene: Scene,
    frame: Frame,
    grid: Occupancy,
    reach: f64,
}

const CONE: f64 = 0.3;

impl Straight {
    /// The slabs for `CONE`.
    fn new(sheets: &[[Vec3; 3]]) -> Self {
        Self::layer(sheets, CONE, 1)
    }

    fn layer(sheets: &[[Vec3; 3]], cone: f64, m: u32) -> Self {
        let mut triangles = sheets.to_vec();
        let wall = [[11.0, 0.0, 0.0], [11.0, 0.0, 10.0], [11.5, 0.0, 5.0]];
        triangles.push(wall.map(Vec3::from));
        let scene = scene_of(&triangles);
        let params = FrameParams {
            resolution: 64,
            slices: 31,
        };
        let frame = Frame::new(&scene, DVec3::Z, params);
        let grid = opaque_stretches(&scene, &Topology::new(&scene), &frame, cone, m);
        let reach = f64::from(m) * frame.voxel.z * cone.tan() / frame.voxel.x;
        Self {
            scene,
            frame,
            grid,
            reach,
        }
    }

    /// The image-plane point of world (x, y) and the slab of world depth z.
    fn image(&self, x: f64, y: f64) -> DVec2 {
        let p = DVec3::new(x, y, 5.0) - self.scene.origin;
        self.frame.to_voxel(p).truncate()
    }

    fn slab(&self, z: f64) -> u32 {
        let p = DVec3::new(0.0, 0.0, z) - self.scene.origin;
        self.frame.to_voxel(p).z as u32
    }

    /// Pixels whose square Q, grown by `extra`, is inside the world
    /// rectangle, and those whose grown Q meets it.
    fn pixels(&self, lo: (f64, f64), hi: (f64, f64), extra: f64) -> [Vec<[u32; 2]>; 2] {
        let (a, b) = (self.image(lo.0, lo.1), self.image(hi.0, hi.1));
        let (lo, hi) = (a.min(b), a.max(b));
        let (mut inside, mut meets) = (Vec::new(), Vec::new());
        for j in 0..self.frame.nv {
            for i in 0..self.frame.nu {
                let (q0, q1) = self.square([i, j], extra);
                if q0.cmpge(lo).all() && q1.cmple(hi).all() {
                    inside.push([i, j]);
                }
                if q1.cmpge(lo).all() && q0.cmple(hi).all() {
                    meets.push([i, j]);
                }
            }
        }
        [inside, meets]
    }

    /// The corners of pixel (i, j)'s square Q grown by `extra`.
    fn square(&self, [i, j]: [u32; 2], extra: f64) -> (DVec2, DVec2) {
        let grow = self.reach + extra;
        let q0 = DVec2::new(f64::from(i), f64::from(j)) - grow;
        (q0, q0 + 1.0 + 2.0 * grow)
    }

    fn opaque(&self, [i, j]: [u32; 2], z: f64) -> bool {
        self.grid.get(i, j, self.slab(z))
    }
}

/// The two triangles of the rectangle [x0, x1] × [y0, y1] at depth z,
/// counter-clockwise seen from +z, or the second one reversed.
fn quad(x0: f32, x1: f32, y0: f32, y1: f32, z: f32, consistent: bool) -> [[Vec3; 3]; 2] {
    let [a, b, c, d] = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]].map(|[x, y]| Vec3::new(x, y, z));
    let second = if consistent { [a, c, d] } else { [a, d, c] };
    [[a, b, c], second]
}

#[test]
fn a_quad_facing_the_direction_is_opaque_over_its_interior() {
    let view = Straight::new(&quad(0.0, 10.0, 0.0, 10.0, 3.1, true));
    let [inside, _] = view.pixels((0.0, 0.0), (10.0, 10.0), SLACK);
    assert!(inside.len() > 500, "{} pixels", inside.len());
    for &pixel in &inside {
        assert!(view.opaque(pixel, 3.1), "{pixel:?}");
    }
    // Nothing else: the quad's slab beyond its interior, other slabs, the wall.
    let [at_most, _] = view.pixels((0.0, 0.0), (10.0, 10.0), -SLACK);
    assert!(view.grid.count_occupied() <= at_most.len() as u64);
}

/// The twelve triangles of the box [lo, hi], wound outwards.
fn closed_box(lo: Vec3, hi: Vec3) -> Vec<[Vec3; 3]> {
    let corner = |[x, y, z]: [u8; 3]| Vec3::select(BVec3::new(x == 1, y == 1, z == 1), hi, lo);
    let faces = [
        [[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]],
        [[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
        [[0, 0, 0], [0, 0, 1], [0, 1, 1], [0, 1, 0]],
        [[1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 0, 1]],
        [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]],
        [[0, 1, 0], [0, 1, 1], [1, 1, 1], [1, 1, 0]],
    ];
    faces
        .iter()
        .flat_map(|face| {
            let [a, b, c, d] = face.map(corner);
            [[a, b, c], [a, c, d]]
        })
        .collect()
}

#[test]
fn a_closed_box_thinner_than_a_slab_is_proven_by_its_front() {
    // Both faces in one slab: the whole box's degree there is +1 − 1 = 0,
    // its front sheet's (the top and the edge-on sides) is 1, with its
    // outline along the box's rim.
    let walls = closed_box(Vec3::new(0.0, 0.0, 2.95), Vec3::new(10.0, 10.0, 3.2));
    let view = Straight::new(&walls);
    assert_eq!(view.slab(2.95), view.slab(3.2));
    assert_eq!(
        Topology::new(&view.scene).open_edges(),
        3,
        "the box is closed"
    );
    let [inside, _] = view.pixels((0.0, 0.0), (10.0, 10.0), SLACK);
    assert!(inside.len() > 500, "{} pixels", inside.len());
    for pixel in &inside {
        assert!(view.opaque(*pixel, 3.0), "{pixel:?} under the box");
    }
    let [_, rim] = view.pixels((0.0, 0.0), (10.0, 10.0), -SLACK);
    let [at_most, _] = view.pixels((0.0, 0.0), (10.0, 10.0), -SLACK);
    for pixel in rim.iter().filter(|p| !at_most.contains(p)) {
        assert!(!view.opaque(*pixel, 3.0), "{pixel:?} on the rim");
    }
}

#[test]
fn a_winding_seam_is_boundary_but_each_side_still_proves() {
    let view = Straight::new(&quad(0.0, 10.0, 0.0, 10.0, 3.1, false));
    assert_eq!(Topology::new(&view.scene).open_edges(), 4 + 2 + 3);
    let [inside, _] = view.pixels((0.0, 0.0), (10.0, 10.0), SLACK);
    let (a, b) = (view.image(0.0, 0.0), view.image(10.0, 10.0));
    // Does Q grown by `extra` meet the diagonal from a to b?
    let crosses = |pixel: [u32; 2], extra: f64| {
        let (q0, q1) = view.square(pixel, extra);
        let (t0, t1) = ((q0 - a) / (b - a), (q1 - a) / (b - a));
        t0.x <= t1.y && t0.y <= t1.x
    };
    let (mut seam, mut sides) = (0, 0);
    for &pixel in &inside {
        if crosses(pixel, -SLACK) {
            seam += 1;
            assert!(!view.opaque(pixel, 3.1), "seam pixel {pixel:?} proven");
        } else if !crosses(pixel, SLACK) {
            sides += 1;
            assert!(view.opaque(pixel, 3.1), "side pixel {pixel:?} not proven");
        }
    }
    assert!(seam > 20 && sides > 400, "{seam} seam, {sides} side pixels");
}

#[test]
fn pixels_near_a_hole_are_not_opaque() {
    let outer = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
    let inner = [[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]];
    let at = |[x, y]: [f32; 2]| Vec3::new(x, y, 3.1);
    let ring: Vec<[Vec3; 3]> = (0..4)
        .flat_map(|k| {
            let (o0, o1) = (at(outer[k]), at(outer[(k + 1) % 4]));
            let (i0, i1) = (at(inner[k]), at(inner[(k + 1) % 4]));
            [[o0, o1, i1], [o0, i1, i0]]
        })
        .collect();
    let view = Straight::new(&ring);
    let [inside, _] = view.pixels((0.0, 0.0), (10.0, 10.0), SLACK);
    let [_, over_hole] = view.pixels((4.0, 4.0), (6.0, 6.0), -SLACK);
    for pixel in &over_hole {
        assert!(!view.opaque(*pixel, 3.1), "{pixel:?} over the hole");
    }
    let [_, near_hole] = view.pixels((4.0, 4.0), (6.0, 6.0), SLACK);
    let solid: Vec<_> = inside.iter().filter(|p| !near_hole.contains(p)).collect();
    assert!(solid.len() > 400);
    for &&pixel in &solid {
        assert!(view.opaque(pixel, 3.1), "{pixel:?} on the ring");
    }
}

/// Sheet A at z = 3.0 over x ∈ [0, `a_to`] and sheet B at z = 3.15 over
/// x ∈ [`b_from`, 10]: apart in depth, within one slab.
fn two_sheets(a_to: f32, b_from: f32) -> Straight {
    let mut sheets = quad(0.0, a_to, 0.0, 10.0, 3.0, true).to_vec();
    sheets.extend(quad(b_from, 10.0, 0.0, 10.0, 3.15, true));
    let view = Straight::new(&sheets);
    assert_eq!(view.slab(3.0), view.slab(3.15));
    view
}

#[test]
fn a_sheet_proves_what_it_covers_across_another_sheets_edge() {
    // Overlapping in projection over x ∈ [4.5, 5.5]. Each sheet is its own
    // component, so A's edge at x = 5.5 poisons A alone, and B, whose edges
    // are far, proves the pixels there (and A those along B's edge).
    let view = two_sheets(5.5, 4.5);
    let [inside, _] = view.pixels((0.0, 0.0), (10.0, 10.0), SLACK);
    let [on_edges, _] = view.pixels((4.5, 0.0), (5.5, 10.0), -SLACK);
    assert!(inside.len() > 500 && !on_edges.is_empty());
    for pixel in &inside {
        assert!(view.opaque(*pixel, 3.0), "{pixel:?} under a sheet");
    }
}

#[test]
fn two_sheets_that_only_together_cover_a_pixel_do_not_prove_it() {
    // Abutting in projection: a tilted line can pass between them at x = 5.
    let view = two_sheets(5.0, 5.0);
    let [_, seam] = view.pixels((5.0, 0.0), (5.0, 10.0), -SLACK);
    for pixel in &seam {
        assert!(!view.opaque(*pixel, 3.0), "{pixel:?} on the seam");
    }
    let [inside, _] = view.pixels((0.0, 0.0), (10.0, 10.0), SLACK);
    let [_, near_seam] = view.pixels((5.0, 0.0), (5.0, 10.0), SLACK);
    let clear: Vec<_> = inside.iter().filter(|p| !near_seam.contains(p)).collect();
    assert!(clear.len() > 400 && !seam.is_empty());
    for &&pixel in &clear {
        assert!(view.opaque(pixel, 3.0), "{pixel:?} under one sheet");
    }
}

/// A wall tilted by `degrees` from the image plane about the y axis: world
/// x ∈ [0.5, 4.5], y ∈ [0, 10], rising from z = 1.1 along x.
fn tilted(degrees: f64) -> [[Vec3; 3]; 2] {
    let rise = (4.0 * degrees.to_radians().tan()) as f32;
    let (a, b) = (Vec3::new(0.5, 0.0, 1.1), Vec3::new(4.5, 0.0, 1.1 + rise));
    let (c, d) = (Vec3::new(4.5, 10.0, 1.1 + rise), Vec3::new(0.5, 10.0, 1.1));
    [[a, b, c], [a, c, d]]
}

/// The voxels of the m-layer over a tilted wall that the argument proves
/// (Q grown by `extra` inside the wall's projection, its depth over Q
/// strictly inside the stretch): with `extra` = SLACK those the slicer
/// must mark, with −SLACK all it may mark.
fn proven(view: &Straight, wall: &[[Vec3; 3]; 2], m: u32, extra: f64) -> Vec<[u32; 3]> {
    let [a, b, _] = wall[0].map(|p| view.frame.to_voxel(p.as_dvec3() - view.scene.origin));
    let d = view
        .frame
        .to_voxel(wall[1][2].as_dvec3() - view.scene.origin);
    // Depth is affine over the image: a.z + gx · (x − a.x) + gy · (y − a.y).
    let (gx, gy) = ((b.z - a.z) / (b.x - a.x), (d.z - a.z) / (d.y - a.y));
    let depth = |x: f64, y: f64| a.z + gx * (x - a.x) + gy * (y - a.y);
    let [inside, _] = view.pixels((0.5, 0.0), (4.5, 10.0), extra);
    let mut out = Vec::new();
    for pixel in inside {
        let (q0, q1) = view.square(pixel, extra);
        let corners = [
            depth(q0.x, q0.y),
            depth(q1.x, q0.y),
            depth(q0.x, q1.y),
            depth(q1.x, q1.y),
        ];
        let lo = corners.iter().copied().fold(f64::INFINITY, f64::min) - extra;
        let hi = corners.iter().copied().fold(f64::NEG_INFINITY, f64::max) + extra;
        let first = ((hi - f64::from(m)).floor() + 1.0).max(0.0);
        let last = (lo.ceil() - 1.0).min(f64::from(view.frame.slices - m));
        if first <= last {
            out.extend((first as u32..=last as u32).map(|s| [pixel[0], pixel[1], s]));
        }
    }
    out
}

/// The tilted wall's m-layer is what the argument gives, up to `SLACK`;
/// returns the voxels proven.
fn check_tilted(degrees: f64, cone: f64, m: u32) -> usize {
    let wall = tilted(degrees);
    let view = Straight::layer(&wall, cone, m);
    let must = proven(&view, &wall, m, SLACK);
    for &[i, j, s] in &must {
        assert!(
            view.grid.get(i, j, s),
            "{degrees}°, m = {m}: ({i}, {j}, {s}) not proven"
        );
    }
    let may = proven(&view, &wall, m, -SLACK);
    for [i, j, s] in voxels(&view.grid) {
        assert!(
            may.contains(&[i, j, s]),
            "{degrees}°, m = {m}: ({i}, {j}, {s}) proven"
        );
    }
    must.len()
}

#[test]
fn a_wall_tilted_by_45_degrees_is_opaque_in_a_deep_enough_stretch() {
    // Reach 0.58 px per slice, depth 0.53 slices per px: the wall spans
    // 0.53 · (1 + 1.16 m) slices over Q, more than one slab, less than
    // m − 1 (room over every pixel) from m = 5 on.
    assert_eq!(check_tilted(45.0, CONE, 1), 0);
    check_tilted(45.0, CONE, 2);
    let deep = check_tilted(45.0, CONE, 8);
    assert!(deep > 300, "{deep} voxels");
}

#[test]
fn a_wall_tilted_by_60_degrees_needs_a_narrower_cone() {
    // tan 60° > 1 / (2 tan 0.3): no stretch is deep enough for this cone.
    for m in [1, 4, 16] {
        assert_eq!(check_tilted(60.0, CONE, m), 0, "m = {m}");
    }
    // At 0.1 rad: 0.92 · (1 + 0.38 m) slices over Q, below m − 1 from m = 4.
    assert_eq!(check_tilted(60.0, 0.1, 1), 0);
    let deep = check_tilted(60.0, 0.1, 4);
    assert!(deep > 300, "{deep} voxels");
}

/// The share of the conservative occupancy that is opaque, and the time per
/// frame on this machine's threads: `cargo test --release --test opaque --
/// --ignored --nocapture` (`RAYON_NUM_THREADS=1` for one core).
#[test]
#[ignore]
fn opaque_share_and_time() {
    let mut scenes = vec![("5trees".to_string(), sample("5trees"))];
    for (model, path) in real_models(&["sponza/Sponza.gltf"]) {
        scenes.push((model.to_string(), Scene::load(&path).unwrap()));
    }
    let set = DirectionSet::new(13).unwrap();
    for (name, scene) in scenes {
        let start = Instant::now();
        let topology = Topology::new(&scene);
        let edge_time = start.elapsed();
        let (mut opaque, mut occupied, mut time, mut slicing) = (0, 0, 0.0, 0.0);
        let directions: Vec<usize> = (0..set.len()).step_by(25).collect();
        for &k in &directions {
            let frame = Frame::sized(&scene, set.direction(k), FrameSizing::default_for(&scene));
            let start = Instant::now();
            let grid = opaque_slabs(&scene, &topology, &frame, set.worst_angle());
            time += start.elapsed().as_secs_f64();
            opaque += grid.count_occupied();
            let start = Instant::now();
            occupied += cpu::slice(&scene, &frame).count_occupied();
            slicing += start.elapsed().as_secs_f64();
        }
        println!(
            "{name}: {} triangles, {} open edges, {} components ({edge_time:.2?}); {} frames: opaque {opaque} of {occupied} conservative ({:.1} %), {:.0} ms per frame (conservative slicing: {:.0} ms)",
            scene.triangles.len(),
            topology.open_edges(),
            topology.components(),
            directions.len(),
            100.0 * opaque as f64 / occupied as f64,
            1e3 * time / directions.len() as f64,
            1e3 * slicing / directions.len() as f64
        );
    }
}

/// The layer sets compared by `stretch_layers_prove_segments`.
const LAYER_SETS: [&[u32]; 6] = [
    &[1],
    &[1, 2],
    &[1, 4],
    &[1, 2, 4],
    &[1, 4, 16],
    &[1, 2, 4, 8, 16],
];

/// The share of random segments that the m-layers prove occluded, per set of
/// layers, on the real scenes at a reduced direction set (r = 6, default
/// sizing): `cargo test --release --test opaque stretch_layers -- --ignored
/// --nocapture`. The proof rule is the walk's (`query::classify`), one
/// stretch depth at a time: the traced middle crosses pixel (i, j) over
/// depths [z0, z1], and stretch s of the m-layer is opaque there with
/// max(⌊Za⌋ + 1, ⌈z0⌉ − m) ≤ s ≤ min(⌈Zb⌉ − 1 − m, ⌊z1⌋), [Za, Zb] the
/// middle's depths.
#[test]
#[ignore]
fn stretch_layers_prove_segments() {
    let models = ["sponza/Sponza.gltf", "breakfast-room/BreakfastRoom.gltf"];
    let depths: Vec<u32> = vec![1, 2, 4, 8, 16];
    for (model, path) in real_models(&models) {
        let scene = Scene::load(&path).unwrap();
        let set = DirectionSet::new(6).unwrap();
        let cone = set.worst_angle();
        let sizing = FrameSizing::default_for(&scene);
        let mut index = Index::build_with(&scene, set, sizing, SliceRule::Conservative);
        let topology = Topology::new(&scene);
        let mut layers = Vec::new();
        for &m in &depths {
            let start = Instant::now();
            let grids: Vec<Occupancy> = (index.frames.iter())
                .map(|f| opaque_stretches(&scene, &topology, f, cone, m))
                .collect();
            let per_frame = start.elapsed().as_secs_f64() / index.frames.len() as f64;
            let voxels: u64 = grids.iter().map(Occupancy::count_occupied).sum();
            println!(
                "{model}: m = {m}: {voxels} opaque voxels, {:.0} ms per frame",
                per_frame * 1e3
            );
            layers.push(grids);
        }
        let reference = Reference::new(&scene);
        let segments = uniform_in_box(&scene.local_bounds, 100_000, 1);
        // The library's own walk over the 1-layer, to hold the copy here to.
        index.proofs = Some(Proofs {
            conservative: None,
            opaque: vec![Stretches {
                slabs: 1,
                frames: layers[0].clone(),
            }],
            cone,
        });
        let walk = ProofWalk::new(&index, cone);
        let (mut occluded, mut proven) = (0, vec![0u64; LAYER_SETS.len()]);
        let mut library = 0;
        let hybrid = Hybrid::new(
            &index,
            &reference,
            Mode::Certified,
            DEFAULT_ENDPOINT_TOLERANCE,
        )
        .unwrap();
        for segment in &segments {
            let truth = reference.occluded(segment.p0, segment.p1);
            occluded += u64::from(truth);
            library += u64::from(hybrid.flags(segment).class() == Class::Occluded);
            let by_depth: Vec<bool> = (depths.iter().zip(&layers))
                .map(|(&m, grids)| walk.proves(segment, m, grids))
                .collect();
            for (set, count) in LAYER_SETS.iter().zip(&mut proven) {
                let yes = set
                    .iter()
                    .any(|m| by_depth[depths.iter().position(|d| d == m).unwrap()]);
                assert!(
                    !yes || truth,
                    "{model}: {segment:?} proven by {set:?}, free in truth"
                );
                *count += u64::from(yes);
            }
        }
        let share = |n: u64| 100.0 * n as f64 / segments.len() as f64;
        println!(
            "{model}: {} directions, cone {:.2}°, {} triangles; occluded in truth {:.1} %; the library's certified walk over the stored layers proves {:.1} %",
            index.frames.len(),
            cone.to_degrees(),
            scene.triangles.len(),
            share(occluded),
            share(library)
        );
        for (set, &count) in LAYER_SETS.iter().zip(&proven) {
            println!(
                "{model}: layers {set:?}: {:.1} % proven ({:.1} % of the occluded)",
                share(count),
                100.0 * count as f64 / occluded as f64
            );
        }
    }
}

/// The walk's proof rule for one layer depth at a time (module doc of
/// `query::classify`; a copy for this measurement).
struct ProofWalk<'a> {
    index: &'a Index<Occupancy>,
    cone_cos2: f64,
    /// End-zone length, local units.
    zone: f64,
}

impl<'a> ProofWalk<'a> {
    fn new(index: &'a Index<Occupancy>, cone: f64) -> Self {
        let edge = (index.frames.iter())
            .map(|f| f.voxel.max_element())
            .fold(0.0, f64::max);
        Self {
            index,
            cone_cos2: cone.cos().powi(2),
            zone: edge * DEFAULT_ENDPOINT_TOLERANCE,
        }
    }

    /// Does an opaque stretch of the m-layers `grids` prove the segment?
    fn proves(&self, segment: &LocalSegment, m: u32, grids: &[Occupancy]) -> bool {
        let delta = segment.p1 - segment.p0;
        let (p0, p1) = (
            segment.p0 + delta * ENDPOINT_TRIM,
            segment.p0 + delta * (1.0 - ENDPOINT_TRIM),
        );
        let k = self.index.directions.nearest(p1 - p0);
        let (frame, grid) = (&self.index.frames[k], &grids[k]);
        let (q0, q1) = (frame.to_voxel(p0), frame.to_voxel(p1));
        let delta = q1 - q0;
        let world = delta * frame.voxel;
        let length = world.length();
        let end = self.zone / length;
        if end >= 0.5 || world.z * world.z < self.cone_cos2 * length * length {
            return false;
        }
        let depth = |t: f64| q0.z + delta.z * t;
        let (za, zb) = (
            depth(end).min(depth(1.0 - end)),
            depth(end).max(depth(1.0 - end)),
        );
        let m = f64::from(m);
        let top = f64::from(frame.slices) - m;
        pixels(frame, q0, delta).any(|(i, j, t0, t1)| {
            let (from, to) = (t0.max(end), t1.min(1.0 - end));
            let (z0, z1) = (depth(from).min(depth(to)), depth(from).max(depth(to)));
            let lo = (za.floor() + 1.0).max(z0.ceil() - m).max(0.0);
            let hi = (zb.ceil() - 1.0 - m).min(z1.floor()).min(top);
            from <= to && lo <= hi && (lo as u32..=hi as u32).any(|s| grid.get(i, j, s))
        })
    }
}

/// The pixels that `q0 + delta·t`, t ∈ [0, 1], crosses inside the frame's
/// box, each with its range of t: Liang–Barsky, then a grid walk.
fn pixels(frame: &Frame, q0: DVec3, delta: DVec3) -> impl Iterator<Item = (u32, u32, f64, f64)> {
    let size = DVec3::new(
        f64::from(frame.nu),
        f64::from(frame.nv),
        f64::from(frame.slices),
    );
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for axis in 0..3 {
        let (a, b) = (
            (0.0 - q0[axis]) / delta[axis],
            (size[axis] - q0[axis]) / delta[axis],
        );
        if delta[axis] == 0.0 {
            if q0[axis] < 0.0 || q0[axis] > size[axis] {
                hi = -1.0;
            }
            continue;
        }
        (lo, hi) = (lo.max(a.min(b)), hi.min(a.max(b)));
    }
    let start = q0 + delta * lo;
    let piece = delta * (hi - lo).max(0.0);
    let mut cell = [start.x.floor() as i64, start.y.floor() as i64];
    let mut step = [0i64; 2];
    let mut next = [f64::INFINITY; 2];
    let mut per_cell = [f64::INFINITY; 2];
    for axis in 0..2 {
        let (p, d) = (start[axis], piece[axis]);
        if d != 0.0 {
            let boundary = if d > 0.0 { p.floor() + 1.0 } else { p.floor() };
            (step[axis], per_cell[axis], next[axis]) =
                (d.signum() as i64, 1.0 / d.abs(), (boundary - p) / d);
        }
    }
    let mut t = if lo <= hi { 0.0 } else { f64::INFINITY };
    let mut budget = frame.nu + frame.nv + 2;
    std::iter::from_fn(move || {
        while t <= 1.0 && budget > 0 {
            budget -= 1;
            let axis = usize::from(next[1] < next[0]);
            let exit = next[axis].min(1.0);
            let (enter, at) = (t, cell);
            t = if exit >= 1.0 { f64::INFINITY } else { exit };
            cell[axis] += step[axis];
            next[axis] += per_cell[axis];
            if at[0] >= 0
                && at[1] >= 0
                && at[0] < i64::from(frame.nu)
                && at[1] < i64::from(frame.nv)
            {
                let back = |u: f64| lo + (hi - lo) * u;
                return Some((at[0] as u32, at[1] as u32, back(enter), back(exit)));
            }
        }
        None
    })
}
