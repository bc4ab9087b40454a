//! `qvis bench`: speed, accuracy, size and memory of every configuration
//! of a sweep, measured in one run against the exact reference.
//!
//! Why one run: the machine is shared and noisy, so a throughput means
//! something only beside the exact reference's on the same segments, the
//! same threads and the same minute; and an accuracy figure only beside the
//! speed it was bought with. For each scene the exact side is prepared once
//! ([`run::Exact`]: reference, workloads, exact answers and speeds, dense
//! pencil answers), then each build of the [`Sweep`] is written as a real
//! archive and opened (what the server serves, read in place from the mapped
//! file), and each query is measured against it ([`run::measure_config`]):
//! from the columns alone, or in a [`crate::query::Mode`] over the proof
//! layers (built only where a mode is asked). The columns' pencils are
//! answered twice, by samples and by coarse rays (over pyramids built once
//! per configuration), each beside the exact reference on the same samples.
//!
//! * [`config`] — what is swept ([`Config`] = build × query, [`Sweep`]);
//! * [`measure`] — one function per measurement (median timing on one and
//!   all threads, segment confusion via [`crate::stats::Confusion`], pencil
//!   error and coverage, coarse rays' confidence, resident memory, machine,
//!   date);
//! * [`run`] — the per-scene driver and the workloads;
//! * [`report`] — [`Row`], `bench.csv`, `summary.md`, Pareto fronts;
//! * [`plot`] — the SVG plots;
//! * [`scaling`] — the forest family and `--scaling`.

pub mod config;
pub mod measure;
pub mod plot;
pub mod report;
pub mod run;
pub mod scaling;

use std::path::{Path, PathBuf};

pub use config::{BuildConfig, Config, QueryConfig, Sizing, Sweep};
pub use measure::{Machine, Pools, Speed, Versus};
pub use report::Row;
pub use run::{Workload, bench_scene};

use crate::archive::ArchiveError;
use crate::query::NoProofs;
use crate::query::pencil::PencilError;

/// Errors of a benchmark run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// An archive could not be built or opened.
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// A mode was asked of an archive built without proof layers.
    #[error(transparent)]
    NoProofs(#[from] NoProofs),
    /// A pencil query was refused.
    #[error("pencil query refused: {0}")]
    Pencil(PencilError),
    /// Embree refused the scene.
    #[cfg(feature = "embree")]
    #[error(transparent)]
    Embree(#[from] crate::embree::EmbreeError),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("{path}: plotting failed: {message}")]
    Plot {
        /// The plot's file.
        path: PathBuf,
        /// The plotter's message.
        message: String,
    },
}

impl BenchError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            source,
        }
    }
}

/// Write `text` to `dir/name`, creating `dir`; the path written.
pub fn write_file(dir: &Path, name: &str, text: &str) -> Result<PathBuf, BenchError> {
    std::fs::create_dir_all(dir).map_err(|e| BenchError::io(dir, e))?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| BenchError::io(&path, e))?;
    Ok(path)
}
