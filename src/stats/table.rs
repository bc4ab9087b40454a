//! `qvis stats --table`: the paper's Tables 1–2 for one direction, for every
//! encoding, with build times and column-query throughput.
//!
//! Rows are slice counts d ∈ {127, 255, 511}, columns image resolutions
//! n ∈ {128, 256, 512} (pixels along the image's longer side; the shorter side
//! follows the scene's projection, so a cell holds n_u × n_v ≤ n² columns).
//! Queries are random parallel rays, as in the paper: a uniform pixel and a
//! uniform slice range s1 ≤ s2, the same for every encoding of a cell.

use std::fmt;
use std::time::Instant;

use glam::DVec3;

use crate::encoding::{Columns, EncodingKind, FrameColumns};
use crate::frame::{Frame, FrameParams};
use crate::scene::Scene;
use crate::slice::cpu;

/// The image resolutions of the table's rows.
pub const RESOLUTIONS: [u32; 3] = [128, 256, 512];
/// The slice counts of the table's columns.
pub const SLICES: [u32; 3] = [127, 255, 511];

/// One encoding at one (n, d) cell.
#[derive(Clone, Debug)]
pub struct Cell {
    /// The encoding.
    pub kind: EncodingKind,
    /// Its bytes.
    pub bytes: usize,
    /// Seconds to encode the frame.
    pub build_seconds: f64,
    /// Column queries per second.
    pub queries_per_second: f64,
    /// Depth-tree classify steps per query (mean, max); `None` for other encodings.
    pub steps: Option<(f64, u32)>,
}

/// All cells of the table, for one direction.
#[derive(Clone, Debug)]
pub struct EncodingTable {
    /// The scene's name.
    pub scene: String,
    /// The frame's direction.
    pub direction: DVec3,
    /// Column queries timed per cell.
    pub queries: usize,
    /// `cells[row][column]` holds one entry per encoding, in [`EncodingKind::ALL`] order.
    pub cells: Vec<Vec<Vec<Cell>>>,
}

/// Slice the scene along `direction` at every (n, d) and measure each encoding.
pub fn measure(scene: &Scene, direction: DVec3, queries: usize, seed: u64) -> EncodingTable {
    let cells = SLICES
        .iter()
        .map(|&slices| {
            RESOLUTIONS
                .iter()
                .map(|&resolution| {
                    let params = FrameParams { resolution, slices };
                    measure_cell(scene, direction, params, queries, seed)
                })
                .collect()
        })
        .collect();
    EncodingTable {
        scene: scene.name.clone(),
        direction,
        queries,
        cells,
    }
}

fn measure_cell(
    scene: &Scene,
    direction: DVec3,
    params: FrameParams,
    queries: usize,
    seed: u64,
) -> Vec<Cell> {
    let frame = Frame::new(scene, direction, params);
    let grid = cpu::slice(scene, &frame);
    let rays = crate::workload::column_queries(&frame, queries, seed);
    EncodingKind::ALL
        .iter()
        .map(|&kind| {
            let start = Instant::now();
            let columns = FrameColumns::build(kind, &grid);
            let build_seconds = start.elapsed().as_secs_f64();
            let start = Instant::now();
            let hits = rays
                .iter()
                .filter(|&&(i, j, s1, s2)| columns.occluded(i, j, s1, s2))
                .count();
            let queries_per_second = queries as f64 / start.elapsed().as_secs_f64();
            std::hint::black_box(hits);
            let steps = match &columns {
                FrameColumns::DepthTree(tree) => Some(step_counts(tree, &rays)),
                _ => None,
            };
            Cell {
                kind,
                bytes: columns.size_bytes(),
                build_seconds,
                queries_per_second,
                steps,
            }
        })
        .collect()
}

/// Mean and maximum classify steps over the rays.
fn step_counts(tree: &crate::encoding::DepthTree, rays: &[(u32, u32, u32, u32)]) -> (f64, u32) {
    let (mut total, mut max) = (0u64, 0u32);
    for &(i, j, s1, s2) in rays {
        let (_, steps) = tree.classify(i, j, s1 + 1, s2 + 1);
        total += u64::from(steps);
        max = max.max(steps);
    }
    (total as f64 / rays.len().max(1) as f64, max)
}

impl EncodingTable {
    fn write_grid(
        &self,
        f: &mut fmt::Formatter<'_>,
        title: &str,
        value: impl Fn(&[Cell]) -> String,
    ) -> fmt::Result {
        writeln!(f, "\n{title}")?;
        write!(f, "{:>8}", "d \\ n")?;
        RESOLUTIONS.iter().try_for_each(|n| write!(f, "{n:>22}"))?;
        writeln!(f)?;
        for (row, slices) in self.cells.iter().zip(SLICES) {
            write!(f, "{slices:>8}")?;
            row.iter()
                .try_for_each(|cell| write!(f, "{:>22}", value(cell)))?;
            writeln!(f)?;
        }
        Ok(())
    }
}

impl fmt::Display for EncodingTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = self.direction;
        writeln!(
            f,
            "{}: one direction ({:.3}, {:.3}, {:.3}); {} random parallel rays per cell, one thread",
            self.scene, w.x, w.y, w.z, self.queries
        )?;
        for (k, kind) in EncodingKind::ALL.iter().enumerate() {
            self.write_grid(f, &format!("size in KB, {}", kind.name()), |c| {
                format!("{:.0}", c[k].bytes as f64 / 1024.0)
            })?;
        }
        let per_encoding = |value: fn(&Cell) -> String| {
            move |cells: &[Cell]| cells.iter().map(value).collect::<Vec<_>>().join(" / ")
        };
        let names = EncodingKind::ALL.map(EncodingKind::name).join(" / ");
        self.write_grid(
            f,
            &format!("build ms, {names}"),
            per_encoding(|c| format!("{:.1}", c.build_seconds * 1e3)),
        )?;
        self.write_grid(
            f,
            &format!("M queries/s, {names}"),
            per_encoding(|c| format!("{:.1}", c.queries_per_second / 1e6)),
        )?;
        self.write_grid(
            f,
            "depth-tree classify steps per query, mean / max",
            |cells| {
                cells
                    .iter()
                    .find_map(|c| c.steps)
                    .map(|(mean, max)| format!("{mean:.2} / {max}"))
                    .unwrap_or_default()
            },
        )
    }
}
