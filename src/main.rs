//! The `qvis` command line.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "qvis", version, about = "Fast approximate quantitative visibility queries")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Samples { out } => {
            for path in qvis::scene::samples::write_all(&out)? {
                println!("wrote {}", path.display());
            }
        }
    }
    Ok(())
}
