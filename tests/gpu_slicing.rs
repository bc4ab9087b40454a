//! The GPU slicer against the CPU slicer: the same occupancy, bit for bit, on
//! every sample scene and on random triangle soups (edge-on, tiny, huge,
//! near-degenerate and grid-aligned triangles), many directions per call.
//!
//! Without a GPU adapter each test prints a line and passes, unless
//! `QVIS_REQUIRE_GPU=1` or `CI=true` is set, when each fails; CI installs
//! Mesa's lavapipe (a Vulkan CPU device) and sets it, so they run there.

use std::path::Path;
use std::sync::OnceLock;

use glam::DVec3;
use qvis::direction::DirectionSet;
use qvis::frame::{Frame, FrameParams};
use qvis::scene::{LoadStats, Scene};
use qvis::slice::gpu::{GpuConfig, GpuError, GpuSlicer, compare_with_cpu};
use qvis::slice::overlap::triangle_meets_box;
use qvis::slice::{Occupancy, cpu};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

/// The shared slicer, or `None` when there is no adapter and none is required.
fn slicer() -> Option<&'static GpuSlicer> {
    static SLICER: OnceLock<Option<GpuSlicer>> = OnceLock::new();
    SLICER.get_or_init(|| open(GpuConfig::default())).as_ref()
}

/// A slicer of `config`: `None` when there is no adapter and none is
/// required; any other failure fails the test.
fn open(config: GpuConfig) -> Option<GpuSlicer> {
    let slicer = GpuSlicer::open_or_skip(config).unwrap_or_else(|e| panic!("GPU slicer: {e}"))?;
    let info = slicer.adapter_info();
    println!(
        "adapter: {} ({:?}, {:?}, driver {} {})",
        info.name, info.backend, info.device_type, info.driver, info.driver_info
    );
    Some(slicer)
}

fn frames(scene: &Scene, set: &DirectionSet, params: FrameParams) -> Vec<Frame> {
    (0..set.len())
        .map(|k| Frame::new(scene, set.direction(k), params))
        .collect()
}

/// Voxels where the grids differ, as (i, j, s, cpu bit).
fn differences(cpu: &Occupancy, gpu: &Occupancy) -> Vec<(u32, u32, u32, bool)> {
    let mut out = Vec::new();
    for j in 0..cpu.nv() {
        for i in 0..cpu.nu() {
            if cpu.column(i, j) == gpu.column(i, j) {
                continue;
            }
            for s in 0..cpu.slices() {
                if cpu.get(i, j, s) != gpu.get(i, j, s) {
                    out.push((i, j, s, cpu.get(i, j, s)));
                }
            }
        }
    }
    out
}

/// Is the voxel box grown by `eps` met by a triangle, and the box shrunk by
/// `eps` met by none (the voxel lies within `eps` of the geometry's boundary)?
fn within_tolerance(scene: &Scene, frame: &Frame, (i, j, s): (u32, u32, u32), eps: f64) -> bool {
    let lo = DVec3::new(f64::from(i), f64::from(j), f64::from(s));
    let tris: Vec<[DVec3; 3]> = scene
        .triangles
        .iter()
        .map(|t| t.map(|p| frame.to_voxel(p.as_dvec3())))
        .collect();
    let grown = tris
        .iter()
        .any(|t| triangle_meets_box(t, lo - eps, lo + 1.0 + eps));
    let shrunk = tris
        .iter()
        .any(|t| triangle_meets_box(t, lo + eps, lo + 1.0 - eps));
    grown && !shrunk
}

/// GPU slicing of `frames` equals CPU slicing of each, bit for bit. On a
/// mismatch, say for the first voxels whether they lie within 1e-4 voxel.
fn assert_matches_cpu(slicer: &GpuSlicer, scene: &Scene, frames: &[Frame], label: &str) {
    let (gpu, stats) = slicer
        .slice_frames_with_stats(scene, frames)
        .unwrap_or_else(|e| panic!("{label}: {e}"));
    assert_eq!(gpu.len(), frames.len());
    let mut report = Vec::new();
    for (k, (frame, grid)) in frames.iter().zip(&gpu).enumerate() {
        let cpu = cpu::slice(scene, frame);
        let diff = differences(&cpu, grid);
        if let Some(&(i, j, s, cpu_bit)) = diff.first() {
            let near = within_tolerance(scene, frame, (i, j, s), 1e-4);
            report.push(format!(
                "frame {k} (w = {}): {} voxels differ, first ({i}, {j}, {s}) cpu={cpu_bit}, \
                 within 1e-4: {near}",
                frame.w,
                diff.len()
            ));
        }
    }
    assert!(report.is_empty(), "{label}:\n{}", report.join("\n"));
    println!("{label}: {} frames identical; {stats:?}", frames.len());
}

#[test]
fn adapter_is_vulkan() {
    // A server's workers share one slicer.
    fn shareable<T: Send + Sync>() {}
    shareable::<GpuSlicer>();
    let Some(slicer) = slicer() else { return };
    assert_eq!(slicer.adapter_info().backend, wgpu::Backend::Vulkan);
}

#[test]
fn sample_scenes_match_cpu() {
    let Some(slicer) = slicer() else { return };
    let mut paths: Vec<_> = std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes"))
        .expect("scenes/")
        .map(|e| e.expect("scenes/ entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
    paths.sort();
    assert!(paths.len() >= 5, "sample scenes missing: {paths:?}");
    let cases = [
        // The three axes: geometry lies exactly on voxel boundaries.
        (
            1,
            FrameParams {
                resolution: 32,
                slices: 31,
            },
        ),
        (
            2,
            FrameParams {
                resolution: 64,
                slices: 63,
            },
        ),
        (
            3,
            FrameParams {
                resolution: 128,
                slices: 127,
            },
        ),
    ];
    for path in &paths {
        let scene = Scene::load(path).expect("sample scene");
        for (r, params) in cases {
            let set = DirectionSet::new(r).expect("direction set");
            let label = format!("{} r={r} {params:?}", path.display());
            assert_matches_cpu(slicer, &scene, &frames(&scene, &set, params), &label);
        }
    }
}

#[test]
fn five_trees_at_256_matches_cpu() {
    let Some(slicer) = slicer() else { return };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/5trees.glb");
    let scene = Scene::load(&path).expect("5trees");
    let set = DirectionSet::new(2).expect("direction set");
    let params = FrameParams {
        resolution: 256,
        slices: 255,
    };
    let all = frames(&scene, &set, params);
    assert_matches_cpu(slicer, &scene, &all[..4], "5trees 256/255");
}

fn point(rng: &mut Pcg64, scale: f64) -> DVec3 {
    DVec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    ) * scale
}

/// A unit vector not parallel to `w`.
fn across(w: DVec3, rng: &mut Pcg64) -> DVec3 {
    loop {
        let v = point(rng, 1.0);
        let v = v - w * v.dot(w);
        if v.length() > 0.1 {
            return v.normalize();
        }
    }
}

/// One triangle of a random kind: ordinary, tiny, huge, a sliver, edge-on to
/// `w`, or lying on an axis plane at a grid-friendly coordinate.
fn random_triangle(rng: &mut Pcg64, w: DVec3) -> [DVec3; 3] {
    let p = point(rng, 1.0);
    match rng.random_range(0..7u32) {
        0 => [p, point(rng, 1.0), point(rng, 1.0)],
        1 => {
            let size = 10f64.powf(rng.random_range(-6.0..-2.0));
            [p, p + point(rng, size), p + point(rng, size)]
        }
        2 => [point(rng, 3.0), point(rng, 3.0), point(rng, 3.0)],
        3 => {
            let q = point(rng, 1.0);
            let size = 10f64.powf(rng.random_range(-9.0..-4.0));
            let off = point(rng, size);
            [p, q, p + (q - p) * rng.random_range(0.0..1.0) + off]
        }
        4 => {
            let e = across(w, rng);
            let (a, b) = (rng.random_range(0.1..1.0), rng.random_range(0.1..1.0));
            [p, p + w * a, p + e * b + w * rng.random_range(-1.0..1.0)]
        }
        5 => {
            let axis = rng.random_range(0..3usize);
            let c = f64::from(rng.random_range(-4..=4i32)) * 0.25;
            let mut t = [p, point(rng, 1.0), point(rng, 1.0)];
            t.iter_mut().for_each(|v| v[axis] = c);
            t
        }
        _ => {
            // Nearly edge-on: the edge-on case tilted by a tiny angle.
            let e = across(w, rng);
            let tilt = across(e, rng) * 10f64.powf(rng.random_range(-8.0..-3.0));
            [p, p + w + tilt, p + e * 0.5]
        }
    }
}

fn soup(rng: &mut Pcg64, triangles: usize, w: DVec3) -> Scene {
    let world: Vec<[DVec3; 3]> = (0..triangles).map(|_| random_triangle(rng, w)).collect();
    Scene::from_world("soup", &world, LoadStats::default())
}

#[test]
fn random_soups_match_cpu() {
    let Some(slicer) = slicer() else { return };
    let mut rng = Pcg64::seed_from_u64(0x5eed);
    let params = [
        FrameParams {
            resolution: 9,
            slices: 7,
        },
        FrameParams {
            resolution: 37,
            slices: 31,
        },
        FrameParams {
            resolution: 64,
            slices: 127,
        },
        FrameParams {
            resolution: 200,
            slices: 63,
        },
    ];
    for round in 0..24 {
        let set = DirectionSet::new(rng.random_range(1..=3)).expect("direction set");
        // Edge-on triangles are built for one direction of the set.
        let w = set.direction(rng.random_range(0..set.len()));
        let triangles = rng.random_range(1..120);
        let scene = soup(&mut rng, triangles, w);
        let params = params[round % params.len()];
        let label = format!("soup {round} {params:?}");
        assert_matches_cpu(slicer, &scene, &frames(&scene, &set, params), &label);
    }
}

#[test]
fn far_and_scaled_soups_match_cpu() {
    let Some(slicer) = slicer() else { return };
    let mut rng = Pcg64::seed_from_u64(7);
    let set = DirectionSet::new(2).expect("direction set");
    let params = FrameParams {
        resolution: 48,
        slices: 31,
    };
    for (offset, scale) in [(1e6, 1.0), (0.0, 1e-5), (-3e3, 1e4)] {
        let w = set.direction(3);
        let world: Vec<[DVec3; 3]> = (0..60)
            .map(|_| random_triangle(&mut rng, w).map(|p| p * scale + offset))
            .collect();
        let scene = Scene::from_world("far", &world, LoadStats::default());
        let label = format!("offset {offset} scale {scale}");
        assert_matches_cpu(slicer, &scene, &frames(&scene, &set, params), &label);
    }
}

/// Tiny batches: frames spread over batches, many dispatches, an uncertain
/// list that overflows and is grown; the result is still the CPU's.
#[test]
fn tiny_batches_split_and_retry() {
    if slicer().is_none() {
        return;
    }
    let config = GpuConfig {
        batch_triangles: 5,
        batch_grid_bytes: 40 * 40 * 8 * 3,
        dispatch_items: 50,
        uncertain_pairs: 1,
    };
    let slicer = open(config).expect("adapter seen above");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/thin_walls.glb");
    let scene = Scene::load(&path).expect("thin_walls");
    let set = DirectionSet::new(1).expect("direction set");
    let params = FrameParams {
        resolution: 40,
        slices: 31,
    };
    let frames = frames(&scene, &set, params);
    assert_matches_cpu(&slicer, &scene, &frames, "tiny batches");
    let (_, stats) = slicer
        .slice_frames_with_stats(&scene, &frames)
        .expect("slicing");
    assert!(stats.submissions > frames.len(), "{stats:?}");
    assert!(stats.dispatches > stats.submissions, "{stats:?}");
    assert!(stats.uncertain > 0, "{stats:?}");
    let retried = GpuSlicer::with_config(config)
        .expect("adapter seen above")
        .slice_frames_with_stats(&scene, &frames)
        .expect("slicing")
        .1
        .retries;
    assert!(retried > 0, "the uncertain list never overflowed");
}

#[test]
fn a_frame_larger_than_a_batch_is_an_error() {
    if slicer().is_none() {
        return;
    }
    let slicer = open(GpuConfig {
        batch_grid_bytes: 1024,
        ..GpuConfig::default()
    })
    .expect("adapter seen above");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/closed_box.glb");
    let scene = Scene::load(&path).expect("closed_box");
    let frame = Frame::new(&scene, DVec3::Z, FrameParams::default());
    let err = slicer.slice(&scene, &frame).expect_err("too large");
    assert!(matches!(err, GpuError::FrameTooLarge { .. }), "{err}");
}

#[test]
fn empty_and_single_frame_calls() {
    let Some(slicer) = slicer() else { return };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/ground_box.glb");
    let scene = Scene::load(&path).expect("ground_box");
    assert!(
        slicer
            .slice_frames(&scene, &[])
            .expect("no frames")
            .is_empty()
    );
    let frame = Frame::new(
        &scene,
        DVec3::new(1.0, 2.0, 3.0).normalize(),
        FrameParams::default(),
    );
    assert_eq!(
        slicer.slice(&scene, &frame).expect("one frame"),
        cpu::slice(&scene, &frame)
    );
}

/// CPU vs GPU slicing time of 5trees over 192 directions at 128/127 and
/// 256/255: `cargo test --release --test gpu_slicing -- --ignored --nocapture`.
#[test]
#[ignore = "a timing run, not a check"]
fn five_trees_timings() {
    let Some(slicer) = slicer() else { return };
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/5trees.glb");
    let scene = Scene::load(&path).expect("5trees");
    let set = DirectionSet::new(8).expect("direction set");
    for (resolution, slices) in [(128, 127), (256, 255)] {
        let params = FrameParams { resolution, slices };
        let frames = frames(&scene, &set, params);
        let comparison = compare_with_cpu(slicer, &scene, &frames).expect("slicing");
        println!("5trees {resolution}/{slices}: {comparison}");
        assert!(comparison.identical);
    }
}

/// Issue 11's case (an edge through a pixel corner, to rounding): the GPU,
/// like the CPU, keeps the voxel whose closed box holds the edge's midpoint.
#[test]
fn pixel_corner_case_matches_cpu() {
    let Some(slicer) = slicer() else { return };
    // The f32 vertices of tests/slicing.rs's case, exactly.
    let tri = [
        glam::Vec3::new(0.22867264, 0.60115325, 0.88296235),
        glam::Vec3::new(-0.30404854, 0.0, 0.75490296),
        glam::Vec3::new(-0.3469978, -0.35809958, 0.49804166),
    ]
    .map(glam::Vec3::as_dvec3);
    let scene = Scene::from_world("corner", &[tri], LoadStats::default());
    let w = DVec3::new(0.1649867767462984, 0.8246768668176561, -0.8746776853970999);
    let params = FrameParams {
        resolution: 32,
        slices: 31,
    };
    let frame = Frame::new(&scene, w.normalize(), params);
    let grid = slicer.slice(&scene, &frame).expect("slicing");
    assert!(grid.get(10, 16, 15));
    assert_matches_cpu(slicer, &scene, &[frame], "issue 11");
}
