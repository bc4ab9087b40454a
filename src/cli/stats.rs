//! `qvis stats`: slice a scene and measure it against the exact reference.

use std::path::PathBuf;

use anyhow::Result;
use glam::DVec3;
use qvis::encoding::EncodingKind;
use qvis::frame::FrameParams;
use qvis::scene::Scene;
use qvis::slice::SliceRule;
use qvis::stats::{StatsConfig, table};

#[derive(clap::Args)]
pub struct StatsArgs {
    /// Scene file (.gltf, .glb or .obj).
    scene: PathBuf,
    /// Cells per cube face of the direction set (K = 3r² directions).
    #[arg(long, default_value_t = 8)]
    directions: u32,
    /// Pixels along the longer side of each frame's image.
    #[arg(long, default_value_t = 128)]
    resolution: u32,
    /// Slices per frame (2^m − 1).
    #[arg(long, default_value_t = 127)]
    slices: u32,
    /// Random segments to classify.
    #[arg(long, default_value_t = 100_000)]
    segments: usize,
    /// Seed of the random segments.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Voxel edges trimmed off each end of a segment.
    #[arg(long, default_value_t = qvis::query::DEFAULT_ENDPOINT_TOLERANCE)]
    tolerance: f64,
    /// Which voxels a triangle occupies.
    #[arg(long, value_enum, default_value_t = SliceRule::default())]
    slicing: SliceRule,
    /// The encoding the segment queries read.
    #[arg(long, value_enum, default_value_t = EncodingKind::Runs)]
    encoding: EncodingKind,
    /// Print the paper's Tables 1–2 for one direction instead: encoding sizes,
    /// build times and query rates at n ∈ {128, 256, 512} × d ∈ {127, 255, 511}.
    #[arg(long)]
    table: bool,
    /// The direction of `--table`, as x,y,z.
    #[arg(long, default_value = "0,1,0", value_parser = parse_direction)]
    direction: DVec3,
    /// Random parallel rays per cell of `--table`.
    #[arg(long, default_value_t = 1_000_000)]
    rays: usize,
}

/// Parse "x,y,z" into a unit vector.
fn parse_direction(text: &str) -> Result<DVec3, String> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("{p:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let [x, y, z] = parts[..] else {
        return Err(format!("expected x,y,z, got {text:?}"));
    };
    let d = DVec3::new(x, y, z);
    if !d.is_finite() || d.length() == 0.0 {
        return Err(format!("{text:?} is not a usable direction"));
    }
    Ok(d.normalize())
}

pub fn run(args: &StatsArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    print_scene(&scene);
    if args.table {
        print!(
            "{}",
            table::measure(&scene, args.direction, args.rays, args.seed)
        );
        return Ok(());
    }
    let config = StatsConfig {
        direction_resolution: args.directions,
        frame: FrameParams {
            resolution: args.resolution,
            slices: args.slices,
        },
        segments: args.segments,
        seed: args.seed,
        endpoint_tolerance: args.tolerance,
        encoding: args.encoding,
        slicing: args.slicing,
    };
    let report = qvis::stats::measure(&scene, &config)?;
    print!("{report}");
    Ok(())
}

pub fn print_scene(scene: &Scene) {
    let s = &scene.stats;
    println!(
        "scene           {} (content hash {})",
        scene.name,
        &scene.content_hash[..16]
    );
    println!(
        "triangles       {} read: {} kept, {} degenerate and {} non-finite dropped; {} point/line primitives skipped; {} mesh instances",
        s.triangles_read,
        s.kept(),
        s.dropped_degenerate,
        s.dropped_non_finite,
        s.skipped_point_line_primitives,
        s.mesh_instances
    );
    let b = scene.world_bounds();
    println!(
        "bounds          {:.4} .. {:.4} (size {:.4})",
        b.min,
        b.max,
        b.size()
    );
    for w in &s.warnings {
        println!("warning         {w}");
    }
}
