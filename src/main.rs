//! The `qvis` command line.

mod cli;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "qvis",
    version,
    about = "Fast approximate quantitative visibility queries"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the scenes folder over HTTP, building missing archives in the background.
    Serve(cli::serve::ServeArgs),
    /// Load a scene, slice it, and measure both segment queries against the exact reference.
    Stats(cli::stats::StatsArgs),
    /// Build a scene's archive: slice and encode every direction, written atomically.
    Build(cli::build::BuildArgs),
    /// Answer segments from an archive (a file of segments or random ones).
    Query(cli::query::QueryArgs),
    /// Print an archive's header, sections and per-direction sizes, and verify its checksums.
    Inspect(cli::inspect::InspectArgs),
    /// Benchmark configurations against the exact reference: speed, errors, sizes, memory; CSV, Markdown, SVG.
    Bench(cli::bench::BenchArgs),
    /// Write the procedural sample scenes (pinetree, 5trees, simple scenes) as .glb files.
    Samples {
        /// Folder to write into.
        #[arg(long, default_value = "scenes")]
        out: PathBuf,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match Cli::parse().command {
        Command::Serve(args) => cli::serve::run(&args),
        Command::Stats(args) => cli::stats::run(&args),
        Command::Build(args) => cli::build::run(&args),
        Command::Query(args) => cli::query::run(&args),
        Command::Inspect(args) => cli::inspect::run(&args),
        Command::Bench(args) => cli::bench::run(&args),
        Command::Samples { out } => {
            for path in qvis::scene::samples::write_all(&out)? {
                println!("wrote {}", path.display());
            }
            Ok(())
        }
    }
}
