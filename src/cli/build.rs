//! `qvis build`: a scene file to an archive, with a progress bar.

use std::ops::ControlFlow;
use std::path::PathBuf;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use qvis::archive::{self, BuildParams};
use qvis::encoding::EncodingKind;
use qvis::frame::FrameSizing;
use qvis::scene::Scene;
use qvis::slice::SliceRule;

#[derive(clap::Args)]
pub struct BuildArgs {
    /// Scene file (.gltf, .glb or .obj).
    scene: PathBuf,
    /// The archive to write (replaced atomically if it exists).
    #[arg(short, long)]
    out: PathBuf,
    /// Cells per cube face of the direction set (K = 3r² directions).
    #[arg(long, default_value_t = archive::DEFAULT_DIRECTION_RESOLUTION)]
    directions: u32,
    /// Pixels along every frame's longer image side (default: from --voxel).
    #[arg(long)]
    resolution: Option<u32>,
    /// Slices of every frame, 2^m − 1 (default: from --voxel).
    #[arg(long)]
    slices: Option<u32>,
    /// Voxel edge in scene units; each direction gets the pixels and slices
    /// that cover the scene with it (default: 1/256 of the scene's diagonal).
    #[arg(long, conflicts_with_all = ["resolution", "slices"])]
    voxel: Option<f64>,
    /// Which voxels a triangle occupies.
    #[arg(long, value_enum, default_value_t = SliceRule::default())]
    slicing: SliceRule,
    /// How each frame's columns are stored.
    #[arg(long, value_enum, default_value_t = EncodingKind::Runs)]
    encoding: EncodingKind,
    /// Leave out the proof layers (conservative occupancy, opaque slabs):
    /// a smaller archive that answers without a mode only.
    #[arg(long)]
    no_proofs: bool,
}

pub fn run(args: &BuildArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    super::stats::print_scene(&scene);
    let params = BuildParams {
        direction_resolution: args.directions,
        sizing: FrameSizing::from_flags(args.resolution, args.slices, args.voxel)
            .map_err(anyhow::Error::msg)?,
        encoding: args.encoding,
        slicing: args.slicing,
        proofs: !args.no_proofs,
    };
    if let Some(estimate) = archive::estimate(&scene, &params, rayon::current_num_threads()) {
        println!("estimate: {estimate}");
    }
    let bar = ProgressBar::new(0).with_style(ProgressStyle::with_template(
        "{bar:40} {pos}/{len} directions, {elapsed} elapsed, ETA {eta}",
    )?);
    let report = archive::build(&scene, &params, &args.out, |p| {
        bar.set_length(p.directions_total as u64);
        bar.set_position(p.directions_done as u64);
        ControlFlow::Continue(())
    })?;
    bar.finish_and_clear();
    println!(
        "wrote {}: {:.2} MB, {} directions ({:.1} KB each), {} encoding, built in {:.2} s (slicing {:.2} s, encoding {:.2} s of CPU time)",
        report.path.display(),
        report.bytes as f64 / 1e6,
        report.directions,
        report.bytes as f64 / 1024.0 / report.directions as f64,
        args.encoding.name(),
        report.total.as_secs_f64(),
        report.slicing.as_secs_f64(),
        report.encoding.as_secs_f64()
    );
    Ok(())
}
