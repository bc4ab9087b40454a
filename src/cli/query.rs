//! `qvis query`: answer segments from an archive, optionally beside the exact reference.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use qvis::archive::{Archive, Residence, Verify};
use qvis::bench::measure::cpu_seconds;
use qvis::query::{
    Answerer, Answers, ClassCounts, DirectionMode, Hybrid, LocalSegment, Mode, QueryOptions,
    Variant,
};
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::stats::Confusion;
use qvis::wire::{decode_segments, encode_f32s};
use qvis::workload;

#[derive(clap::Args)]
pub struct QueryArgs {
    /// The archive to query.
    pub(super) archive: PathBuf,
    /// File of segments: 24-byte records of six little-endian f32 (p0, p1), no header.
    #[arg(long, conflicts_with_all = ["random", "pencils"], required_unless_present_any = ["random", "pencils", "random_pencils"])]
    segments: Option<PathBuf>,
    /// Generate this many segments of --workload.
    #[arg(long, conflicts_with = "pencils")]
    random: Option<usize>,
    /// What --random generates: segments uniform in the scene's bounds
    /// enlarged by 10%, or (with --exact, which has the triangles) shadow
    /// rays from lit surface points to a light above the scene, or
    /// ambient-occlusion rays (5% of the diagonal) off surface points.
    #[arg(long, value_enum, default_value_t = Workload::Uniform, requires = "random")]
    workload: Workload,
    /// A JSON array of pencil queries (the HTTP API's); prints a JSON array of answers.
    #[arg(long, conflicts_with = "random_pencils")]
    pub(super) pencils: Option<PathBuf>,
    /// Generate this many pencils from lit surface points (--pencil-ends)
    /// to a light under the scene's top (a quarter of its width and depth,
    /// at 80% of its height); needs --exact SCENE, which has the surfaces.
    #[arg(long, requires = "exact", conflicts_with_all = ["segments", "random"])]
    pub(super) random_pencils: Option<usize>,
    /// What generated pencils start from: a surface point or a small disk.
    #[arg(long, value_enum, default_value_t = workload::PencilEnds::Point, requires = "random_pencils")]
    pub(super) pencil_ends: workload::PencilEnds,
    /// Segments per generated pencil (S).
    #[arg(long, default_value_t = qvis::query::pencil::DEFAULT_SAMPLES, requires = "random_pencils")]
    pub(super) samples: u32,
    /// Answer every pencil by samples, coarse rays or snapped lines (one
    /// per direction cell), whatever the queries say (default: as they
    /// say; a query that names no method is answered by samples).
    #[arg(long, value_enum)]
    pub(super) method: Option<qvis::query::pencil::Method>,
    /// Seed of --random.
    #[arg(long, default_value_t = 1)]
    pub(super) seed: u64,
    /// Write the answers here: one byte per segment (1 = occluded), or with
    /// --interpolate one little-endian f32 visibility per segment.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Answer with the visibility over the interpolated directions.
    #[arg(long)]
    interpolate: bool,
    /// The segment query: traced (every column crossed, more accurate) or the paper's midpoint.
    #[arg(long, value_enum, default_value_t = Variant::Traced)]
    variant: Variant,
    /// Voxel edges trimmed off each end of a segment; with --mode, the
    /// length of each end zone that the reference answers where it is not
    /// proven free.
    #[arg(long, default_value_t = qvis::query::DEFAULT_ENDPOINT_TOLERANCE)]
    pub(super) tolerance: f64,
    /// Classify each segment from the archive's proof layers (free,
    /// occluded or unsure, the ends answered exactly) and answer the unsure
    /// ones by the best guess (approximate) or the exact reference
    /// (certified, every answer equal to it). With pencils, every sample
    /// (and, in approximate mode, every snapped line and every segment of a
    /// coarse pencil's leaves) of every pencil is answered so. Needs --exact
    /// SCENE; without it, answers come from the columns alone, ends trimmed.
    #[arg(long, value_enum, requires = "exact", conflicts_with_all = ["interpolate"])]
    pub(super) mode: Option<Mode>,
    /// Query threads (default: all cores).
    #[arg(long)]
    pub(super) threads: Option<usize>,
    /// Also run the exact reference on this scene file, in the same process.
    #[arg(long)]
    pub(super) exact: Option<PathBuf>,
    /// Verify each direction's checksums on first use instead of all at open.
    #[arg(long)]
    lazy: bool,
    /// Read the archive into memory (on 2 MiB pages where the kernel gives
    /// them) instead of mapping it: fewer TLB misses per look-up.
    #[arg(long)]
    preload: bool,
}

pub fn run(args: &QueryArgs) -> Result<()> {
    let verify = if args.lazy {
        Verify::Lazy
    } else {
        Verify::AtOpen
    };
    let archive = Archive::open_in(&args.archive, verify, Residence::preloading(args.preload))?;
    if args.pencils.is_some() || args.random_pencils.is_some() {
        archive.verify_all()?;
        return super::pencils::run(args, &archive);
    }
    // The scene and its reference are built before the clock starts.
    let exact = match &args.exact {
        Some(path) => {
            let scene = super::scene_of_archive(&archive, path)?;
            let reference = Reference::new(&scene);
            Some((scene, reference))
        }
        None => None,
    };
    let segments = load_segments(args, &archive, exact.as_ref().map(|(s, _)| s))?;
    archive.check_segments(&segments, args.interpolate)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()?;
    let options = QueryOptions {
        variant: args.variant,
        endpoint_tolerance: args.tolerance,
    };
    let index = archive.index();
    let hybrid = match (args.mode, &exact) {
        (Some(mode), Some((_, reference))) => {
            Some(Hybrid::new(index, reference, mode, args.tolerance)?)
        }
        _ => None,
    };
    let discrete = index.answerer(options, DirectionMode::interpolating(args.interpolate));
    let (start, cpu_start) = (Instant::now(), cpu_seconds());
    let answers = pool.install(|| match &hybrid {
        Some(hybrid) => hybrid.answer_batch(&segments),
        None => discrete.answer_batch(&segments),
    });
    let seconds = start.elapsed().as_secs_f64();
    let how = match args.mode {
        Some(mode) => format!("{} mode", mode.name()),
        None if args.interpolate => format!("{:?}, interpolated", args.variant),
        None => format!("{:?}", args.variant),
    };
    println!(
        "{} segments in {:.3} s{}: {:.2} M segments/s on {} threads ({how})",
        segments.len(),
        seconds,
        cpu_note(cpu_start),
        segments.len() as f64 / seconds / 1e6,
        pool.current_num_threads(),
    );
    if let Some(classes) = &answers.classes {
        println!("{}", class_shares(classes));
    }
    if let Some(out) = &args.out {
        write_answers(out, &answers, args.interpolate)?;
    }
    if let Some((scene, reference)) = &exact {
        compare_exact(scene, reference, &segments, &answers, seconds, &pool)?;
    }
    Ok(())
}

/// What `--random` generates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Workload {
    /// Both ends uniform in the scene's bounds enlarged by 10%.
    Uniform,
    /// From lit surface points to a light above the scene.
    Shadow,
    /// Short rays off surface points over the normal's hemisphere.
    AmbientOcclusion,
}

/// `free F%, free but for the ends E%, occluded O%, unsure U%`.
pub(super) fn class_shares(c: &ClassCounts) -> String {
    let share = |n: u64| 100.0 * n as f64 / c.total().max(1) as f64;
    format!(
        "classes: free {:.2}%, free but for the ends {:.2}%, occluded {:.2}%, unsure {:.2}%",
        share(c.free),
        share(c.free_but_ends),
        share(c.occluded),
        share(c.unsure)
    )
}

fn load_segments(
    args: &QueryArgs,
    archive: &Archive,
    scene: Option<&Scene>,
) -> Result<Vec<LocalSegment>> {
    let index = archive.index();
    if let Some(n) = args.random {
        let (bounds, seed) = (&index.local_bounds, args.seed);
        let triangles = || match scene {
            Some(scene) => Ok(&scene.triangles),
            None => Err(anyhow::anyhow!(
                "--workload {:?} needs --exact SCENE",
                args.workload
            )),
        };
        return Ok(match args.workload {
            Workload::Uniform => workload::uniform_in_box(bounds, n, seed),
            Workload::Shadow => {
                let light = workload::AreaLight::above(bounds);
                workload::shadow(triangles()?, &light, n, seed)
            }
            Workload::AmbientOcclusion => {
                workload::ambient_occlusion(triangles()?, bounds, n, seed)
            }
        });
    }
    let Some(path) = &args.segments else {
        bail!("give --segments FILE or --random N");
    };
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let segments = decode_segments(&bytes).with_context(|| path.display().to_string())?;
    segments
        .iter()
        .enumerate()
        .map(|(n, s)| {
            s.to_local(index.origin)
                .with_context(|| format!("{}: segment {n}", path.display()))
        })
        .collect()
}

fn write_answers(path: &Path, answers: &Answers, interpolate: bool) -> Result<()> {
    let bytes: Vec<u8> = if interpolate {
        encode_f32s(&answers.visibility())
    } else {
        answers.occluded.iter().map(|&o| u8::from(o)).collect()
    };
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Run the exact reference (and Embree, with the feature `embree`) on the
/// same segments and print speeds and errors side by side.
fn compare_exact(
    scene: &Scene,
    reference: &Reference,
    segments: &[LocalSegment],
    answers: &Answers,
    seconds: f64,
    pool: &rayon::ThreadPool,
) -> Result<()> {
    // The archive's local frame and the scene's are the same origin (same content).
    let exact = time_caster("exact (obvhs)", pool, segments.len(), seconds, || {
        reference.answer_batch(segments).occluded
    });
    let c = Confusion::of(&answers.occluded, &exact);
    let mean_error = answers
        .visibility()
        .iter()
        .zip(&exact)
        .map(|(&v, &e)| (f64::from(v) - if e { 0.0 } else { 1.0 }).abs())
        .sum::<f64>()
        / segments.len().max(1) as f64;
    println!(
        "misclassified {}, mean |visibility error| {:.4}",
        shares(&c),
        mean_error
    );
    if let Some(embree) = qvis::bench::run::embree(scene)? {
        let theirs = time_caster("Embree", pool, segments.len(), seconds, || embree(segments));
        let differ = Confusion::of(&theirs, &exact);
        println!(
            "against Embree: misclassified {}; Embree differs from obvhs on {:.4}% ({} segments)",
            shares(&Confusion::of(&answers.occluded, &theirs)),
            100.0 * differ.rate(),
            differ.false_occluded + differ.false_free
        );
    }
    Ok(())
}

/// Run an exact caster on `pool` and print its rate, its CPU time and how
/// many times as fast qvis was (`seconds` for the same `items`); its answers.
fn time_caster(
    name: &str,
    pool: &rayon::ThreadPool,
    items: usize,
    seconds: f64,
    work: impl Fn() -> Vec<bool> + Send,
) -> Vec<bool> {
    let (start, cpu_start) = (Instant::now(), cpu_seconds());
    let answers = pool.install(work);
    let own = start.elapsed().as_secs_f64();
    println!(
        "{name}{}: {:.2} M segments/s; qvis is {:.2}× {name}",
        cpu_note(cpu_start),
        items as f64 / own / 1e6,
        own / seconds
    );
    answers
}

/// `W% (false occluded O%, false free F%)`.
fn shares(c: &Confusion) -> String {
    format!(
        "{:.3}% (false occluded {:.3}%, false free {:.3}%)",
        100.0 * c.rate(),
        100.0 * c.false_occluded_rate(),
        100.0 * c.false_free_rate()
    )
}

/// ` (C s of CPU)`: the CPU time this process spent since `start`, where the system tells.
fn cpu_note(start: Option<f64>) -> String {
    match (start, cpu_seconds()) {
        (Some(start), Some(now)) => format!(" ({:.3} s of CPU)", now - start),
        _ => String::new(),
    }
}
