//! `qvis bench`: the sweep over scenes and configurations, or the scaling
//! study, with a progress bar; writes CSV, Markdown and SVG into one folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, Result};
use indicatif::{ProgressBar, ProgressStyle};
use qvis::bench::report::{self, Context, Row};
use qvis::bench::{self, Machine, Pools, Sweep, measure, plot, scaling};
use qvis::scene::Scene;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Scenes (.gltf, .glb or .obj); default: scenes/pinetree.glb scenes/5trees.glb
    /// (unless --scaling is given alone).
    scenes: Vec<PathBuf>,
    /// The full sweep (every combination of r, sizing, slicing, encoding and
    /// query mode; long) instead of the small default one.
    #[arg(long)]
    full: bool,
    /// Measure throughput against triangle count on a generated forest
    /// (10^4 to 2.1·10^6 triangles) instead of sweeping the scenes.
    #[arg(long)]
    scaling: bool,
    /// Largest forest of --scaling, in triangles.
    #[arg(long, default_value_t = 2_100_000)]
    scaling_max: usize,
    /// Output folder (default: results/<YYYY-MM-DD>, UTC).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Segments per workload (default: the sweep's, 100,000; full 200,000).
    #[arg(long)]
    segments: Option<usize>,
    /// Point → light pencils (default: the sweep's, 500; full 1,000).
    #[arg(long)]
    pencils: Option<usize>,
    /// Timed passes per measurement, the median reported (default 5; full 7).
    #[arg(long)]
    passes: Option<usize>,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let start = Instant::now();
    let date = measure::today();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(&date));
    let mut sweep = if args.full {
        Sweep::full()
    } else {
        Sweep::small()
    };
    sweep.segments = args.segments.unwrap_or(sweep.segments);
    sweep.pencils = args.pencils.unwrap_or(sweep.pencils);
    sweep.passes = args.passes.unwrap_or(sweep.passes).max(1);
    let machine = Machine::detect();
    let pools = Pools::new()?;
    let scratch = bench::run::scratch_dir();
    let ctx = Context {
        date: &date,
        machine: &machine,
        sweep: sweep.name,
        segments: sweep.segments,
        pencils: sweep.pencils,
        passes: sweep.passes,
        truth_samples: sweep.truth_samples,
    };
    let result = (|| {
        let sweep_scenes = !args.scaling || !args.scenes.is_empty();
        if sweep_scenes {
            run_scenes(args, &sweep, &pools, &scratch, &out, &ctx)?;
        }
        if args.scaling {
            run_scaling(args, &sweep, &pools, &scratch, &out, &ctx)?;
        }
        anyhow::Ok(())
    })();
    let _ = std::fs::remove_dir_all(&scratch);
    result?;
    eprintln!(
        "bench finished in {:.1} s ({} cores, {}); results in {}",
        start.elapsed().as_secs_f64(),
        machine.cores,
        machine.cpu,
        out.display()
    );
    Ok(())
}

fn progress_bar(steps: usize) -> Result<ProgressBar> {
    Ok(
        ProgressBar::new(steps as u64).with_style(ProgressStyle::with_template(
            "{bar:30} {pos}/{len} {elapsed} elapsed, ETA {eta} {wide_msg}",
        )?),
    )
}

fn run_scenes(
    args: &BenchArgs,
    sweep: &Sweep,
    pools: &Pools,
    scratch: &Path,
    out: &Path,
    ctx: &Context<'_>,
) -> Result<()> {
    let paths: Vec<PathBuf> = if args.scenes.is_empty() {
        ["scenes/pinetree.glb", "scenes/5trees.glb"]
            .map(PathBuf::from)
            .to_vec()
    } else {
        args.scenes.clone()
    };
    let bar = progress_bar(paths.len() * (1 + sweep.steps()))?;
    let mut rows: Vec<Row> = Vec::new();
    for path in &paths {
        bar.set_message(format!("loading {}", path.display()));
        let scene = Scene::load(path).with_context(|| format!("loading {}", path.display()))?;
        bar.inc(1);
        let scene_rows = bench::bench_scene(&scene, sweep, pools, scratch, &mut |step| {
            bar.set_message(step.to_owned());
            bar.inc(1);
        })?;
        rows.extend(scene_rows);
        // Written after every scene, so a long run leaves results behind as it goes.
        write_scene_outputs(&rows, out, ctx)?;
    }
    bar.finish_and_clear();
    let summary = report::summary(&rows, ctx);
    print!("{summary}");
    eprintln!(
        "wrote {}/bench.csv, summary.md and the plots",
        out.display()
    );
    Ok(())
}

fn write_scene_outputs(rows: &[Row], out: &Path, ctx: &Context<'_>) -> Result<()> {
    bench::write_file(out, "bench.csv", &report::csv(rows))?;
    bench::write_file(out, "summary.md", &report::summary(rows, ctx))?;
    let mut scenes: Vec<&str> = rows.iter().map(|r| r.scene.as_str()).collect();
    scenes.dedup();
    for scene in scenes {
        let of: Vec<&Row> = rows.iter().filter(|r| r.scene == scene).collect();
        plot::segments(&of, &out.join(format!("segments_{scene}.svg")))?;
        plot::pencils(&of, &out.join(format!("pencils_{scene}.svg")))?;
    }
    Ok(())
}

fn run_scaling(
    args: &BenchArgs,
    sweep: &Sweep,
    pools: &Pools,
    scratch: &Path,
    out: &Path,
    ctx: &Context<'_>,
) -> Result<()> {
    let mut targets: Vec<usize> = scaling::TARGETS
        .into_iter()
        .filter(|&t| t <= args.scaling_max)
        .collect();
    if targets.is_empty() {
        targets.push(args.scaling_max);
    }
    let bar = progress_bar(scaling::steps(&targets))?;
    let rows = scaling::run(&targets, sweep, pools, scratch, &mut |step| {
        bar.set_message(step.to_owned());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    bench::write_file(out, "scaling.csv", &report::csv(&rows))?;
    let summary = report::scaling_summary(&rows, ctx, scaling::NOTE);
    bench::write_file(out, "scaling.md", &summary)?;
    plot::scaling(&rows, &out.join("scaling.svg"))?;
    print!("{summary}");
    eprintln!(
        "wrote {}/scaling.csv, scaling.md and scaling.svg",
        out.display()
    );
    Ok(())
}
