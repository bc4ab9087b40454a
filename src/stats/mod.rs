//! `qvis stats`: what a scene discretizes into, and how well it answers.
//!
//! Slices every frame of a direction set on the CPU, then classifies random
//! segments (uniform in the bounding box enlarged by 10%, fixed seed) with
//! both segment-query variants and with the exact reference, single-threaded
//! and in the same run, so every throughput stands beside its error.

use std::fmt;
use std::time::{Duration, Instant};

use crate::direction::{DirectionError, DirectionSet};
use crate::encoding::{Columns, EncodingKind, FrameColumns};
use crate::frame::{FrameError, FrameParams, FrameSizing};
use crate::query::{Answerer, DirectionMode, Index, LocalSegment, QueryOptions, Variant};
use crate::reference::Reference;
use crate::scene::Scene;
use crate::slice::SliceRule;
use crate::workload;

pub mod table;

/// What to measure.
#[derive(Clone, Copy, Debug)]
pub struct StatsConfig {
    /// Cells per cube face of the direction set (K = 3r²).
    pub direction_resolution: u32,
    /// Pixels per side and slices of every frame.
    pub frame: FrameParams,
    /// Random segments to classify.
    pub segments: usize,
    /// Seed of the random segments.
    pub seed: u64,
    /// Voxel edges trimmed off each end of a segment.
    pub endpoint_tolerance: f64,
    /// The encoding the segment queries read.
    pub encoding: EncodingKind,
    /// Which voxels a triangle occupies.
    pub slicing: SliceRule,
}

impl Default for StatsConfig {
    fn default() -> Self {
        Self {
            direction_resolution: 8,
            frame: FrameParams::default(),
            segments: 100_000,
            seed: 1,
            endpoint_tolerance: crate::query::DEFAULT_ENDPOINT_TOLERANCE,
            encoding: EncodingKind::Runs,
            slicing: SliceRule::default(),
        }
    }
}

/// Errors of `qvis stats` parameters.
#[derive(Debug, thiserror::Error)]
pub enum StatsError {
    /// A bad direction-set resolution.
    #[error(transparent)]
    Direction(#[from] DirectionError),
    /// Bad frame parameters.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// The classifying thread pool could not start.
    #[error("no thread to classify on: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
}

/// Disagreements of an approximate classifier with the exact reference.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Confusion {
    /// Segments compared.
    pub segments: usize,
    /// Approximate says occluded, exact says free.
    pub false_occluded: usize,
    /// Approximate says free, exact says occluded.
    pub false_free: usize,
}

impl Confusion {
    /// Compare answers segment by segment.
    pub fn of(approx: &[bool], exact: &[bool]) -> Self {
        let mut c = Self {
            segments: exact.len(),
            ..Self::default()
        };
        for (&a, &e) in approx.iter().zip(exact) {
            c.false_occluded += usize::from(a && !e);
            c.false_free += usize::from(!a && e);
        }
        c
    }

    /// Fraction of segments misclassified either way.
    pub fn rate(&self) -> f64 {
        self.fraction(self.false_occluded + self.false_free)
    }

    /// Fraction of segments wrongly said occluded.
    pub fn false_occluded_rate(&self) -> f64 {
        self.fraction(self.false_occluded)
    }

    /// Fraction of segments wrongly said free.
    pub fn false_free_rate(&self) -> f64 {
        self.fraction(self.false_free)
    }

    fn fraction(&self, n: usize) -> f64 {
        n as f64 / self.segments.max(1) as f64
    }
}

/// One classifier's measurement.
#[derive(Clone, Debug)]
pub struct Classifier {
    /// "exact", "midpoint" or "traced".
    pub name: &'static str,
    /// Wall time of the batch.
    pub seconds: f64,
    /// Its disagreements with the reference.
    pub confusion: Confusion,
}

/// Everything `qvis stats` prints.
#[derive(Clone, Debug)]
pub struct StatsReport {
    /// What was measured.
    pub config: StatsConfig,
    /// K, the directions.
    pub directions: usize,
    /// The largest angle from a line to its nearest member, in degrees.
    pub worst_angle_degrees: f64,
    /// Pixels (n_u, n_v) of the first frame.
    pub frame_pixels: (u32, u32),
    /// Occupied voxels over all frames.
    pub occupied_voxels: u64,
    /// Voxels over all frames.
    pub total_voxels: u64,
    /// Bytes of all frames as dense grids.
    pub grid_bytes: usize,
    /// Bytes of all frames in the chosen encoding, and the time to encode them.
    pub encoded_bytes: usize,
    /// Wall time of encoding.
    pub encoding: Duration,
    /// Wall time of slicing.
    pub slicing: Duration,
    /// Wall time of building the reference's BVH.
    pub reference_build: Duration,
    /// Segments the reference finds occluded.
    pub exact_occluded: usize,
    /// The reference's own timing (no disagreements).
    pub exact: Classifier,
    /// Each approximate variant's measurement.
    pub approximate: Vec<Classifier>,
}

impl StatsReport {
    /// The confusion of the approximate classifier called `name` ("midpoint" or "traced").
    pub fn confusion(&self, name: &str) -> Option<Confusion> {
        self.approximate
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.confusion)
    }
}

/// Slice the scene and measure both variants against the exact reference.
pub fn measure(scene: &Scene, config: &StatsConfig) -> Result<StatsReport, StatsError> {
    config.frame.validate()?;
    let directions = DirectionSet::new(config.direction_resolution)?;
    let worst_angle_degrees = directions.worst_angle().to_degrees();
    let (index, slicing) = timed(|| {
        Index::build_with(
            scene,
            directions,
            FrameSizing::Fixed(config.frame),
            config.slicing,
        )
    });
    let (encoded, encoding) =
        timed(|| index.map_columns(|grid| FrameColumns::build(config.encoding, grid)));
    let (reference, reference_build) = timed(|| Reference::new(scene));
    let segments = workload::uniform_in_box(&scene.local_bounds, config.segments, config.seed);
    // One thread, so that throughputs compare one core each.
    let single = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;

    let (exact, seconds) = classify(&single, &reference, &segments);
    let exact_classifier = Classifier {
        name: "exact (obvhs)",
        seconds: seconds.as_secs_f64(),
        confusion: Confusion::of(&exact, &exact),
    };
    let approximate = [(Variant::Midpoint, "midpoint"), (Variant::Traced, "traced")]
        .into_iter()
        .map(|(variant, name)| {
            let options = QueryOptions {
                variant,
                endpoint_tolerance: config.endpoint_tolerance,
            };
            let answerer = encoded.answerer(options, DirectionMode::Nearest);
            let (answers, seconds) = classify(&single, &answerer, &segments);
            Classifier {
                name,
                seconds: seconds.as_secs_f64(),
                confusion: Confusion::of(&answers, &exact),
            }
        })
        .collect();

    Ok(StatsReport {
        config: *config,
        directions: index.directions.len(),
        worst_angle_degrees,
        frame_pixels: (index.frames[0].nu, index.frames[0].nv),
        occupied_voxels: index.columns.iter().map(|c| c.count_occupied()).sum(),
        total_voxels: index
            .frames
            .iter()
            .map(|f| f.columns() as u64 * u64::from(f.slices))
            .sum(),
        grid_bytes: index.columns.iter().map(|c| c.size_bytes()).sum(),
        encoded_bytes: encoded.columns.iter().map(|c| c.size_bytes()).sum(),
        encoding,
        slicing,
        reference_build,
        exact_occluded: exact.iter().filter(|&&o| o).count(),
        exact: exact_classifier,
        approximate,
    })
}

/// Every segment's occlusion and the time taken, on `pool`.
fn classify(
    pool: &rayon::ThreadPool,
    answerer: &impl Answerer,
    segments: &[LocalSegment],
) -> (Vec<bool>, Duration) {
    timed(|| pool.install(|| answerer.answer_batch(segments).occluded))
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, Duration) {
    let start = Instant::now();
    let out = f();
    (out, start.elapsed())
}

impl fmt::Display for StatsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "directions      {} (r = {}), worst angle to nearest {:.3}°",
            self.directions, c.direction_resolution, self.worst_angle_degrees
        )?;
        writeln!(
            f,
            "frames          resolution {}, {} slices (first frame {} × {} pixels)",
            c.frame.resolution, c.frame.slices, self.frame_pixels.0, self.frame_pixels.1
        )?;
        writeln!(
            f,
            "occupied voxels {} of {} ({:.3}%), dense grids {:.1} MB",
            self.occupied_voxels,
            self.total_voxels,
            100.0 * self.occupied_voxels as f64 / self.total_voxels.max(1) as f64,
            self.grid_bytes as f64 / 1e6
        )?;
        writeln!(
            f,
            "encoding        {}: {:.2} MB ({:.1} KB per frame), encoded in {:.3} s",
            c.encoding.name(),
            self.encoded_bytes as f64 / 1e6,
            self.encoded_bytes as f64 / 1024.0 / self.directions as f64,
            self.encoding.as_secs_f64()
        )?;
        writeln!(
            f,
            "slicing (CPU)   {:?}: {:.3} s for all frames, {:.2} ms per frame; exact BVH build {:.3} s",
            c.slicing,
            self.slicing.as_secs_f64(),
            self.slicing.as_secs_f64() * 1e3 / self.directions as f64,
            self.reference_build.as_secs_f64()
        )?;
        writeln!(
            f,
            "segments        {} uniform in the bounds enlarged by 10% (seed {}), {:.2}% occluded (exact); endpoint tolerance {} voxels; one thread",
            c.segments,
            c.seed,
            100.0 * self.exact_occluded as f64 / c.segments.max(1) as f64,
            c.endpoint_tolerance
        )?;
        writeln!(
            f,
            "{:<14} {:>12} {:>10} {:>10} {:>10} {:>10}",
            "classifier", "M seg/s", "× exact", "wrong %", "false occ", "false free"
        )?;
        for cl in std::iter::once(&self.exact).chain(&self.approximate) {
            let rate = c.segments as f64 / cl.seconds / 1e6;
            writeln!(
                f,
                "{:<14} {:>12.2} {:>10.2} {:>10.3} {:>9.3}% {:>9.3}%",
                cl.name,
                rate,
                self.exact.seconds / cl.seconds,
                100.0 * cl.confusion.rate(),
                100.0 * cl.confusion.false_occluded_rate(),
                100.0 * cl.confusion.false_free_rate()
            )?;
        }
        Ok(())
    }
}
