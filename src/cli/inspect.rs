//! `qvis inspect`: what an archive holds, with every checksum verified.

use std::path::PathBuf;

use anyhow::Result;
use qvis::archive::{Archive, SectionKind, Verify};
use qvis::encoding::{Columns, FrameColumns};

#[derive(clap::Args)]
pub struct InspectArgs {
    /// The archive to inspect.
    archive: PathBuf,
    /// List every direction's size, not only the summary.
    #[arg(long)]
    all: bool,
}

pub fn run(args: &InspectArgs) -> Result<()> {
    let archive = Archive::open(&args.archive, Verify::Lazy)?;
    let h = archive.header();
    let version = String::from_utf8_lossy(&h.tool_version);
    println!(
        "archive         {} ({} bytes)",
        args.archive.display(),
        archive.size_bytes()
    );
    println!(
        "format          version {}, written by qvis {}",
        h.version,
        version.trim_end_matches('\0')
    );
    println!(
        "scene           {} triangles, content hash {}",
        h.triangle_count,
        h.content_hash_hex()
    );
    println!("origin          {:?}", h.origin);
    println!("local bounds    {:?} .. {:?}", h.bounds_min, h.bounds_max);
    let set = &archive.index().directions;
    println!(
        "directions      {} (r = {}), worst angle {:.3}°",
        h.directions,
        h.direction_resolution,
        set.worst_angle().to_degrees()
    );
    println!(
        "encoding        {}, {:?} slicing",
        archive.encoding().name(),
        archive.slicing()
    );
    print_layers(&archive);
    print_pyramids(&archive);
    print_sections(&archive);
    print_directions(&archive, args.all);
    archive.verify_all()?;
    println!(
        "checksums       all {} sections verified",
        archive.sections().len()
    );
    Ok(())
}

/// The coarse-ray pyramids (built in memory, not stored), level by level.
fn print_pyramids(archive: &Archive) {
    let levels = archive.pyramids().level_bytes();
    let list: Vec<String> = levels
        .iter()
        .zip(qvis::query::coarse::FIRST_LEVEL..)
        .map(|(bytes, level)| format!("{}²: {bytes}", 1u32 << level))
        .collect();
    println!(
        "pyramids        {} bytes in memory (coarse rays; blocks of {})",
        levels.iter().sum::<usize>(),
        list.join(", ")
    );
}

/// The bytes of each layer: the columns, and the proof layers if any.
fn print_layers(archive: &Archive) {
    let index = archive.index();
    let bytes = |layer: &[FrameColumns]| layer.iter().map(Columns::size_bytes).sum::<usize>();
    println!("columns         {} bytes", bytes(&index.columns));
    match &index.proofs {
        None => println!("proof layers    none (no --mode answers; rebuild to add them)"),
        Some(proofs) => {
            if let Some(conservative) = &proofs.conservative {
                println!("conservative    {} bytes", bytes(conservative));
            }
            for layer in &proofs.opaque {
                println!(
                    "opaque × {:<5} {} bytes: stretches of {} slabs, for lines within {:.3}° of their direction",
                    layer.slabs,
                    bytes(&layer.frames),
                    layer.slabs,
                    proofs.cone.to_degrees()
                );
            }
        }
    }
}

fn print_sections(archive: &Archive) {
    println!("sections        {} in the table", archive.sections().len());
    for kind in SectionKind::ALL {
        let of_kind = archive.sections().iter().filter(|s| s.kind == kind.code());
        let (count, bytes) = of_kind.fold((0, 0u64), |(n, b), s| (n + 1, b + s.length));
        if count > 0 {
            println!(
                "  {:<13} {count:>6} sections {:>14} bytes",
                kind.name(),
                bytes
            );
        }
    }
}

fn print_directions(archive: &Archive, all: bool) {
    let index = archive.index();
    let mut sizes: Vec<u64> = (0..index.frames.len())
        .map(|k| archive.direction_bytes(k))
        .collect();
    if all {
        for (k, (frame, bytes)) in index.frames.iter().zip(&sizes).enumerate() {
            let w = frame.w;
            println!(
                "  direction {k:>5} ({:+.4}, {:+.4}, {:+.4}) {:>4} × {:>4} × {:>5} voxels {bytes:>10} bytes",
                w.x, w.y, w.z, frame.nu, frame.nv, frame.slices
            );
        }
    }
    sizes.sort_unstable();
    let pick = |q: f64| sizes[((sizes.len() - 1) as f64 * q) as usize] as f64 / 1024.0;
    println!(
        "per direction   KB min {:.1}, median {:.1}, max {:.1}",
        pick(0.0),
        pick(0.5),
        pick(1.0)
    );
}
