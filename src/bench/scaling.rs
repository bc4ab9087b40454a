//! `qvis bench --scaling`: one look at growing triangle counts.
//!
//! The family is a forest of the sample pine (`pinetree`, 7,784 triangles,
//! from the sample tree generator) on a ground grid: each instance rotated
//! about its trunk, scaled by 0.8–1.25, leaning up to 4°, and jittered on a
//! 6 m grid, so the density — and so the look and the share of occluded
//! segments — stays the same while the forest and its triangle count grow,
//! from about 10⁴ to 2.1 · 10⁶ triangles. Generated in memory, never written.
//!
//! qvis runs at the archive defaults except the direction set: r = 8
//! (192 directions instead of 507), because build time is slicing time,
//! linear in triangles × directions, and the largest forest must build in
//! about a minute on 2 cores. Queries are the uniform workload on one thread.

use glam::{DMat3, DVec3};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use super::BenchError;
use super::config::{BuildConfig, Config, QueryConfig, Sweep};
use super::measure::{self, Pools};
use super::report::{Measured, Row};
use super::run::{Workload, build_archive};
use crate::query::{Answerer, QueryOptions};
use crate::reference::Reference;
use crate::scene::{LoadStats, Scene, samples};

/// Triangle counts the family aims at (each rounded up to whole trees).
pub const TARGETS: [usize; 6] = [10_000, 30_000, 100_000, 300_000, 1_000_000, 2_100_000];

/// Distance between neighbouring trees, m.
const SPACING: f64 = 6.0;

/// The build every forest gets.
pub const BUILD: BuildConfig = BuildConfig {
    direction_resolution: 8,
    ..BuildConfig::DEFAULT
};

/// A note for the summary on what the family is and what was fixed.
pub const NOTE: &str = "Scenes: forests of the sample pine (rotated, scaled 0.8–1.25, leaning ≤ 4°, \
    on a jittered 6 m grid over a ground grid), generated in memory; qvis at the archive defaults \
    except r = 8 (192 directions), to keep the slicing of the largest forest near a minute on 2 \
    cores; traced, nearest direction.";

/// A forest of `trees` pines, deterministic per seed.
pub fn forest(trees: usize, seed: u64) -> Scene {
    let pine: Vec<[DVec3; 3]> = samples::sample_triangles("pinetree")
        .expect("pinetree is a sample")
        .iter()
        .map(|t| t.map(|p| p.as_dvec3()))
        .collect();
    let columns = (trees as f64).sqrt().ceil().max(1.0) as usize;
    let rows = trees.div_ceil(columns);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut world = Vec::with_capacity(trees * pine.len() + 2 * columns * rows);
    for k in 0..trees {
        let (i, j) = ((k % columns) as f64, (k / columns) as f64);
        let jitter = DVec3::new(rng.random::<f64>() - 0.5, 0.0, rng.random::<f64>() - 0.5);
        let base = DVec3::new(i * SPACING, 0.0, j * SPACING) + jitter * (0.3 * SPACING);
        let scale = 0.8 + 0.45 * rng.random::<f64>();
        let turn = DMat3::from_rotation_y(std::f64::consts::TAU * rng.random::<f64>());
        let lean_axis = DVec3::new(rng.random::<f64>() - 0.5, 0.0, rng.random::<f64>() - 0.5)
            .try_normalize()
            .unwrap_or(DVec3::X);
        let lean = DMat3::from_axis_angle(lean_axis, 4f64.to_radians() * rng.random::<f64>());
        let m = lean * turn * scale;
        world.extend(pine.iter().map(|t| t.map(|p| base + m * p)));
    }
    // The ground: one 2-triangle square per grid cell, under every tree.
    for i in 0..columns {
        for j in 0..rows {
            let (x0, z0) = ((i as f64 - 0.5) * SPACING, (j as f64 - 0.5) * SPACING);
            let (x1, z1) = (x0 + SPACING, z0 + SPACING);
            let [a, b, c, d] = [
                DVec3::new(x0, 0.0, z0),
                DVec3::new(x0, 0.0, z1),
                DVec3::new(x1, 0.0, z1),
                DVec3::new(x1, 0.0, z0),
            ];
            world.push([a, b, c]);
            world.push([a, c, d]);
        }
    }
    let tris = world.len();
    Scene::from_world(format!("forest-{tris}"), &world, LoadStats::default())
}

/// Trees for a triangle target.
pub fn trees_for(target: usize) -> usize {
    let per_tree = samples::sample_triangles("pinetree").map_or(7_784, |t| t.len());
    target.div_ceil(per_tree).max(1)
}

/// The scaling rows: per forest, qvis and the exact reference on the
/// uniform workload (both pools measured; the plot and table read 1 thread).
pub fn run(
    targets: &[usize],
    sweep: &Sweep,
    pools: &Pools,
    scratch: &std::path::Path,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<Row>, BenchError> {
    std::fs::create_dir_all(scratch).map_err(|e| BenchError::io(scratch, e))?;
    let mut rows = Vec::new();
    for &target in targets {
        progress(&format!("forest of ~{target} triangles: generate"));
        let scene = forest(trees_for(target), sweep.seed);
        progress(&format!("{}: exact reference", scene.name));
        let reference = Reference::new(&scene);
        let segments = Workload::Uniform.generate(&scene, sweep.segments, sweep.seed);
        let exact = reference.answer_batch(&segments).occluded;
        progress(&format!("{}: build {BUILD}", scene.name));
        let path = scratch.join(format!("{}.qvis", scene.name));
        let (archive, build) = build_archive(&scene, &BUILD, false, &path)?;
        progress(&format!("{}: query", scene.name));
        let index = archive.index();
        let mode = QueryConfig::TRACED;
        let options = QueryOptions {
            variant: mode.variant,
            ..QueryOptions::default()
        };
        let answerer = index.answerer(options, mode.directions);
        let result = measure::segments(
            pools,
            sweep.passes,
            &segments,
            &exact,
            &answerer,
            &reference,
            super::run::embree(&scene)?.as_ref(),
        );
        rows.push(Row {
            scene: scene.name.clone(),
            triangles: scene.triangles.len(),
            config: Some((
                Config {
                    build: BUILD,
                    query: mode,
                },
                build,
            )),
            measured: Measured::Segments {
                workload: Workload::Uniform.name(),
                confusion: result.confusion,
            },
            items: segments.len(),
            threads: pools.threads(),
            speed: result.speed,
            per_segment: Some(result.per_segment),
            exact: result.exact,
            embree: result.embree,
            classes: result.classes,
            resident_bytes: measure::resident_bytes(),
        });
        drop(archive);
        std::fs::remove_file(&path).map_err(|e| BenchError::io(&path, e))?;
    }
    Ok(rows)
}

/// Progress steps of [`run`] for `targets`.
pub fn steps(targets: &[usize]) -> usize {
    4 * targets.len()
}
