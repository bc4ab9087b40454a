//! Rows of results and what is written from them: `bench.csv` (every
//! figure, one row per scene × configuration × workload or pencil sample
//! count and method) and `summary.md` (Markdown tables and Pareto fronts),
//! both made from the rows alone so that the two can never disagree.

use std::fmt::Write as _;

use super::config::{Config, QueryConfig};
use super::measure::{CoarseFigures, Machine, PencilError, Speed, Versus};
use crate::query::ClassCounts;
use crate::query::pencil::Method;
use crate::stats::Confusion;

/// What one build cost and produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BuildResult {
    /// Directions built (K).
    pub directions: usize,
    /// Summed over threads.
    pub slicing_cpu_seconds: f64,
    /// CPU seconds of encoding, summed over threads.
    pub encoding_cpu_seconds: f64,
    /// Slice, encode, write, fsync and rename, on all threads.
    pub wall_seconds: f64,
    /// Bytes of the archive file.
    pub archive_bytes: u64,
    /// Whether it holds the proof layers (built only for a mode).
    pub proofs: bool,
}

impl BuildResult {
    /// Archive bytes per direction.
    pub fn bytes_per_direction(&self) -> f64 {
        self.archive_bytes as f64 / self.directions.max(1) as f64
    }
}

/// What a row measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Measured {
    /// Segment queries of one workload against the exact answers.
    Segments {
        /// The workload's name.
        workload: &'static str,
        /// Disagreements with the exact answers.
        confusion: Confusion,
    },
    /// Point → light pencils at S segments against the dense exact answer.
    Pencils {
        /// S, segments per pencil.
        samples: u32,
        /// The error against the dense answer.
        error: PencilError,
        /// How qvis answered them.
        method: Method,
        /// Answered by coarse rays or snapped lines: what they decided.
        /// `None`: by the S samples alone, as the exact reference answers.
        coarse: Option<CoarseFigures>,
    },
}

/// One line of `bench.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// The scene's name.
    pub scene: String,
    /// Its triangles.
    pub triangles: usize,
    /// The configuration and its build, or `None` for the exact reference.
    pub config: Option<(Config, BuildResult)>,
    /// What was measured.
    pub measured: Measured,
    /// Segments or pencils answered per pass.
    pub items: usize,
    /// Threads of the all-threads pool.
    pub threads: usize,
    /// Items per second.
    pub speed: Speed,
    /// Segments per second of the same configuration answered segment by
    /// segment (the engine's oracle), for a configuration's segment rows.
    pub per_segment: Option<Speed>,
    /// The exact reference's items per second on the same items.
    pub exact: Speed,
    /// Embree's speed on the same items and this row's disagreements with
    /// its answers (feature `embree`; segment rows).
    pub embree: Option<Versus>,
    /// How many segments the archive proved free or occluded, for the
    /// segment rows of a configuration with a mode.
    pub classes: Option<ClassCounts>,
    /// Resident set size while querying, bytes.
    pub resident_bytes: u64,
}

/// Name of the exact reference in tables.
pub const EXACT: &str = "exact (obvhs)";

impl Row {
    /// The configuration's name, or [`EXACT`].
    pub fn label(&self) -> String {
        self.config
            .map_or_else(|| EXACT.to_owned(), |(c, _)| c.to_string())
    }

    /// "uniform", "shadow", ... or "pencils S=64", "pencils S=64 coarse".
    pub fn workload(&self) -> String {
        format!("{}{}", self.exact_workload(), self.by_method())
    }

    /// " coarse" or " snapped" for a pencil row answered so, else nothing:
    /// the default method goes unnamed, as in the reports before coarse rays.
    fn by_method(&self) -> String {
        match self.method() {
            Some(method) if method != Method::Samples => format!(" {}", method.name()),
            _ => String::new(),
        }
    }

    /// The workload of the exact reference's row on the same items: the
    /// [`Row::workload`] but for the method, since the exact reference
    /// answers a pencil's S samples whichever method the row used.
    pub fn exact_workload(&self) -> String {
        match self.measured {
            Measured::Segments { workload, .. } => workload.to_owned(),
            Measured::Pencils { samples, .. } => format!("pencils S={samples}"),
        }
    }

    /// How the pencils were answered, for a pencil row.
    pub fn method(&self) -> Option<Method> {
        match self.measured {
            Measured::Pencils { method, .. } => Some(method),
            Measured::Segments { .. } => None,
        }
    }

    /// What coarse rays or snapped lines did, for a pencil row answered by them.
    pub fn coarse(&self) -> Option<CoarseFigures> {
        match self.measured {
            Measured::Pencils { coarse, .. } => coarse,
            Measured::Segments { .. } => None,
        }
    }

    /// The segment confusion, for a segment row.
    pub fn confusion(&self) -> Option<Confusion> {
        match self.measured {
            Measured::Segments { confusion, .. } => Some(confusion),
            Measured::Pencils { .. } => None,
        }
    }

    /// The sample count and error, for a pencil row.
    pub fn pencil_error(&self) -> Option<(u32, PencilError)> {
        match self.measured {
            Measured::Pencils { samples, error, .. } => Some((samples, error)),
            Measured::Segments { .. } => None,
        }
    }

    /// The [`ClassCounts`] as shares of the items: free, free but for the
    /// ends, occluded, unsure.
    pub fn class_shares(&self) -> Option<[f64; 4]> {
        let c = self.classes?;
        let n = self.items.max(1) as f64;
        Some([c.free, c.free_but_ends, c.occluded, c.unsure].map(|k| k as f64 / n))
    }

    /// The columns of `bench.csv`, named, in order.
    pub fn fields(&self) -> Vec<(&'static str, String)> {
        let opt = |v: Option<String>| v.unwrap_or_default();
        let num = |v: f64| format!("{v:.6}");
        let config = self.config.map(|(c, _)| c);
        let build = self.config.map(|(_, b)| b);
        let confusion = self.confusion();
        let pencil = self.pencil_error();
        let coarse = self.coarse();
        let ratio = self.speed.ratio(&self.exact);
        let per_segment = self.per_segment;
        let embree = self.embree;
        let speed_of = |s: Option<Speed>, pick: fn(Speed) -> f64| opt(s.map(|s| num(pick(s))));
        let ratio_to = |s: Option<Speed>, pick: fn(Speed) -> f64| {
            opt(s.map(|s| num(pick(self.speed.ratio(&s)))))
        };
        let embree_speed = embree.map(|e| e.speed);
        let share = |k: usize| opt(self.class_shares().map(|s| num(s[k])));
        vec![
            ("scene", self.scene.clone()),
            ("triangles", self.triangles.to_string()),
            ("config", self.label()),
            (
                "direction_resolution",
                opt(config.map(|c| c.build.direction_resolution.to_string())),
            ),
            ("directions", opt(build.map(|b| b.directions.to_string()))),
            ("sizing", opt(config.map(|c| c.build.sizing.to_string()))),
            (
                "encoding",
                opt(config.map(|c| c.build.encoding.name().to_owned())),
            ),
            (
                "slicing",
                opt(config.map(|c| format!("{:?}", c.build.slicing).to_lowercase())),
            ),
            (
                "variant",
                opt(config.map(|c| c.query.variant_name().to_owned())),
            ),
            (
                "direction_mode",
                opt(config.map(|c| c.query.directions_name().to_owned())),
            ),
            ("mode", opt(config.map(|c| c.query.mode_name().to_owned()))),
            (
                "slicing_cpu_s",
                opt(build.map(|b| num(b.slicing_cpu_seconds))),
            ),
            (
                "encoding_cpu_s",
                opt(build.map(|b| num(b.encoding_cpu_seconds))),
            ),
            ("build_wall_s", opt(build.map(|b| num(b.wall_seconds)))),
            (
                "archive_bytes",
                opt(build.map(|b| b.archive_bytes.to_string())),
            ),
            (
                "bytes_per_direction",
                opt(build.map(|b| format!("{:.0}", b.bytes_per_direction()))),
            ),
            ("proofs", opt(build.map(|b| b.proofs.to_string()))),
            (
                "kind",
                match self.measured {
                    Measured::Segments { .. } => "segments".into(),
                    Measured::Pencils { .. } => "pencils".into(),
                },
            ),
            ("workload", self.workload()),
            ("samples", opt(pencil.map(|(s, _)| s.to_string()))),
            ("method", opt(self.method().map(|m| m.name().to_owned()))),
            ("items", self.items.to_string()),
            ("threads", self.threads.to_string()),
            ("per_s_1_thread", num(self.speed.single)),
            ("per_s_all_threads", num(self.speed.all)),
            ("exact_per_s_1_thread", num(self.exact.single)),
            ("exact_per_s_all_threads", num(self.exact.all)),
            ("ratio_1_thread", num(ratio.single)),
            ("ratio_all_threads", num(ratio.all)),
            (
                "per_segment_per_s_1_thread",
                speed_of(per_segment, |s| s.single),
            ),
            (
                "per_segment_per_s_all_threads",
                speed_of(per_segment, |s| s.all),
            ),
            (
                "ratio_per_segment_1_thread",
                ratio_to(per_segment, |s| s.single),
            ),
            (
                "embree_per_s_1_thread",
                speed_of(embree_speed, |s| s.single),
            ),
            (
                "embree_per_s_all_threads",
                speed_of(embree_speed, |s| s.all),
            ),
            (
                "ratio_embree_1_thread",
                ratio_to(embree_speed, |s| s.single),
            ),
            (
                "ratio_embree_all_threads",
                ratio_to(embree_speed, |s| s.all),
            ),
            (
                "wrong_rate_vs_embree",
                opt(embree.map(|e| num(e.confusion.rate()))),
            ),
            ("wrong_rate", opt(confusion.map(|c| num(c.rate())))),
            (
                "false_occluded_rate",
                opt(confusion.map(|c| num(c.false_occluded_rate()))),
            ),
            (
                "false_free_rate",
                opt(confusion.map(|c| num(c.false_free_rate()))),
            ),
            ("free_share", share(0)),
            ("free_but_ends_share", share(1)),
            ("occluded_share", share(2)),
            ("unsure_share", share(3)),
            (
                "mean_abs_error",
                opt(pencil.map(|(_, e)| num(e.mean_absolute))),
            ),
            ("rms_error", opt(pencil.map(|(_, e)| num(e.rms)))),
            ("coverage", opt(pencil.map(|(_, e)| num(e.coverage)))),
            (
                "coverage_widened",
                opt(pencil.map(|(_, e)| num(e.coverage_widened))),
            ),
            (
                "discretization",
                opt(pencil.map(|(_, e)| num(e.discretization))),
            ),
            ("confidence", opt(coarse.map(|c| num(c.confidence)))),
            (
                "pyramid_bytes",
                opt(coarse.map(|c| c.pyramid_bytes.to_string())),
            ),
            ("rss_bytes", self.resident_bytes.to_string()),
        ]
    }
}

/// `rows` as CSV with a header line (RFC 4180 quoting where needed).
pub fn csv(rows: &[Row]) -> String {
    let quote = |s: &str| {
        if s.contains([',', '"', '\n']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_owned()
        }
    };
    let mut out = String::new();
    let Some(first) = rows.first() else {
        return out;
    };
    let header: Vec<&str> = first.fields().iter().map(|(k, _)| *k).collect();
    out.push_str(&header.join(","));
    out.push('\n');
    for row in rows {
        let values: Vec<String> = row.fields().iter().map(|(_, v)| quote(v)).collect();
        out.push_str(&values.join(","));
        out.push('\n');
    }
    out
}

/// Indices of the points no other point beats on both axes (higher speed
/// and lower error, one of them strictly), fastest first.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    let dominates =
        |a: (f64, f64), b: (f64, f64)| a.0 >= b.0 && a.1 <= b.1 && (a.0 > b.0 || a.1 < b.1);
    let mut front: Vec<usize> = (0..points.len())
        .filter(|&i| !points.iter().any(|&p| dominates(p, points[i])))
        .collect();
    front.sort_by(|&a, &b| points[b].0.total_cmp(&points[a].0));
    front
}

/// The distinct values of `key` over `items`, in order of first appearance.
fn distinct<T, K: PartialEq>(items: &[T], key: impl Fn(&T) -> K) -> Vec<K> {
    let mut out: Vec<K> = Vec::new();
    for item in items {
        let k = key(item);
        if !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

fn mega(v: f64) -> String {
    format!("{:.2}", v / 1e6)
}

fn percent(v: f64) -> String {
    format!("{:.1}", 100.0 * v)
}

/// A thousands-separated integer.
fn count(v: f64) -> String {
    let digits = format!("{:.0}", v.max(0.0));
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// One Markdown table.
fn table(out: &mut String, header: &[String], body: &[Vec<String>]) {
    let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
    out.push_str(&line(header));
    let rule: Vec<String> = header.iter().map(|_| "---".to_owned()).collect();
    out.push_str(&line(&rule));
    for row in body {
        out.push_str(&line(row));
    }
    out.push('\n');
}

/// What the summary says about how the figures were taken.
pub struct Context<'a> {
    /// When the figures were taken.
    pub date: &'a str,
    /// Where.
    pub machine: &'a Machine,
    /// The sweep's name.
    pub sweep: &'a str,
    /// Segments per workload.
    pub segments: usize,
    /// Pencils per sample count.
    pub pencils: usize,
    /// Timed passes per measurement.
    pub passes: usize,
    /// Segments of the exact pencil answers.
    pub truth_samples: u32,
}

/// `summary.md`: per scene, the builds, the segment workloads, the pencils
/// and the Pareto fronts.
pub fn summary(rows: &[Row], ctx: &Context<'_>) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# qvis bench, {}\n", ctx.date);
    let _ = writeln!(
        out,
        "Machine: {} cores, {}. Sweep `{}`: {} segments per workload, {} point → light pencils, \
         medians of {} passes; throughputs on 1 thread and on all {} threads; errors against the \
         exact reference (obvhs), pencils against the exact answer with {} segments.\n",
        ctx.machine.cores,
        ctx.machine.cpu,
        ctx.sweep,
        count(ctx.segments as f64),
        count(ctx.pencils as f64),
        ctx.passes,
        rows.first().map_or(ctx.machine.cores, |r| r.threads),
        count(f64::from(ctx.truth_samples)),
    );
    for scene in distinct(rows, |r| r.scene.clone()) {
        let of_scene: Vec<&Row> = rows.iter().filter(|r| r.scene == scene).collect();
        let _ = writeln!(
            out,
            "## {scene} ({} triangles)\n",
            count(of_scene[0].triangles as f64)
        );
        builds_table(&mut out, &of_scene);
        segments_table(&mut out, &of_scene);
        modes_table(&mut out, &of_scene);
        casters_table(&mut out, &of_scene);
        pencils_table(&mut out, &of_scene);
        coarse_table(&mut out, &of_scene);
        fronts(&mut out, &of_scene);
    }
    out
}

fn builds_table(out: &mut String, rows: &[&Row]) {
    out.push_str("### Builds\n\n");
    let builds = distinct(rows, |r| r.config.map(|(c, b)| (c.build, b)));
    let header = [
        "build",
        "K",
        "slicing s (CPU)",
        "encoding s (CPU)",
        "build s (wall)",
        "archive MB",
        "KB / direction",
        "RSS MB querying",
        "proof layers",
    ]
    .map(String::from);
    let body: Vec<Vec<String>> = builds
        .into_iter()
        .flatten()
        .map(|(build, b)| {
            let rss = rows
                .iter()
                .filter(|r| r.config.is_some_and(|(c, _)| c.build == build))
                .map(|r| r.resident_bytes)
                .max()
                .unwrap_or(0);
            vec![
                build.to_string(),
                b.directions.to_string(),
                format!("{:.2}", b.slicing_cpu_seconds),
                format!("{:.2}", b.encoding_cpu_seconds),
                format!("{:.2}", b.wall_seconds),
                format!("{:.1}", b.archive_bytes as f64 / 1e6),
                format!("{:.1}", b.bytes_per_direction() / 1024.0),
                format!("{:.0}", rss as f64 / 1e6),
                if b.proofs { "yes" } else { "no" }.to_owned(),
            ]
        })
        .collect();
    table(out, &header, &body);
}

fn segments_table(out: &mut String, rows: &[&Row]) {
    let seg: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.confusion().is_some())
        .collect();
    let workloads = distinct(&seg, |r| r.workload());
    out.push_str(
        "### Segments\n\nPer workload: M segments/s on 1 / all threads (× the exact reference \
         on 1 thread) · wrong % (false occluded / false free).\n\n",
    );
    let mut header = vec!["config".to_owned()];
    header.extend(workloads.iter().cloned());
    let body: Vec<Vec<String>> = distinct(&seg, |r| r.label())
        .into_iter()
        .map(|label| {
            let mut cells = vec![label.clone()];
            for w in &workloads {
                let cell = seg
                    .iter()
                    .find(|r| r.label() == label && &r.workload() == w);
                cells.push(cell.map_or_else(String::new, |r| {
                    let c = r.confusion().unwrap_or_default();
                    let ratio = r.speed.ratio(&r.exact).single;
                    format!(
                        "{} / {} ({:.2}×) · {} ({} / {})",
                        mega(r.speed.single),
                        mega(r.speed.all),
                        ratio,
                        percent(c.rate()),
                        percent(c.false_occluded_rate()),
                        percent(c.false_free_rate())
                    )
                }));
            }
            cells
        })
        .collect();
    table(out, &header, &body);
}

/// Per workload, each build's configurations with a mode beside the same
/// build's traced columns: what a mode's proofs cost or buy, and how much of
/// the batch they settle.
fn modes_table(out: &mut String, rows: &[&Row]) {
    let moded_builds = distinct(rows, |r| {
        r.config
            .filter(|(c, _)| c.query.mode.is_some())
            .map(|(c, _)| c.build)
    });
    let compared = |r: &Row| {
        r.confusion().is_some()
            && r.config.is_some_and(|(c, _)| {
                moded_builds.contains(&Some(c.build))
                    && (c.query.mode.is_some() || c.query == QueryConfig::TRACED)
            })
    };
    let seg: Vec<&Row> = rows.iter().copied().filter(|r| compared(r)).collect();
    if !seg.iter().any(|r| r.classes.is_some()) {
        return;
    }
    out.push_str(
        "### Modes: speed against error\n\nPer workload, each mode beside the same build's \
         columns alone (traced): M segments/s on 1 / all threads, × obvhs on 1 thread (timed in \
         the same passes), wrong % (false occluded / false free, of all segments), and the share \
         of segments the proof layers found free, free but for their ends (answered exactly \
         there), occluded, or were unsure of (certified: answered by obvhs; approximate: \
         guessed from the columns between the stretches touched from each end).\n\n",
    );
    let header = [
        "workload",
        "build",
        "mode",
        "M segments/s",
        "× obvhs",
        "wrong %",
        "false occluded %",
        "false free %",
        "free %",
        "free but ends %",
        "occluded %",
        "unsure %",
    ]
    .map(String::from);
    let fine = |v: f64| format!("{:.3}", 100.0 * v);
    let mut body = Vec::new();
    for w in distinct(&seg, |r| r.workload()) {
        for r in seg.iter().filter(|r| r.workload() == w) {
            let Some((config, _)) = r.config else {
                continue;
            };
            let c = r.confusion().unwrap_or_default();
            let mode = match config.query.mode {
                Some(m) => m.name().to_owned(),
                None => format!("— (columns, {})", config.query),
            };
            let mut cells = vec![
                w.clone(),
                config.build.to_string(),
                mode,
                format!("{} / {}", mega(r.speed.single), mega(r.speed.all)),
                format!("{:.2}×", r.speed.ratio(&r.exact).single),
                fine(c.rate()),
                fine(c.false_occluded_rate()),
                fine(c.false_free_rate()),
            ];
            let shares = r.class_shares();
            cells.extend((0..4).map(|k| shares.map_or_else(String::new, |s| percent(s[k]))));
            body.push(cells);
        }
    }
    table(out, &header, &body);
}

/// Per configuration and workload, the batch engine beside its own
/// per-segment path and the exact ray casters timed in the same passes.
fn casters_table(out: &mut String, rows: &[&Row]) {
    let seg: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.confusion().is_some())
        .collect();
    let Some(threads) = seg.first().map(|r| r.threads) else {
        return;
    };
    let _ = writeln!(
        out,
        "### Engine beside the ray casters\n\nM segments/s on 1 / {threads} threads, each timed in \
         the same passes: the batch (the engine, for nearest-direction modes), the same answerer \
         segment by segment, obvhs and Embree (feature `embree`); the batch's speed-ups on 1 \
         thread; wrong % against obvhs (against Embree).\n"
    );
    let pair = |s: Speed| format!("{} / {}", mega(s.single), mega(s.all));
    let times = |r: &Row, s: Option<Speed>| {
        s.map_or_else(String::new, |s| format!("{:.2}×", r.speed.ratio(&s).single))
    };
    let header = [
        "config",
        "workload",
        "batch",
        "per segment",
        "obvhs",
        "Embree",
        "÷ per segment",
        "÷ obvhs",
        "÷ Embree",
        "wrong % (vs Embree)",
    ]
    .map(String::from);
    let embree_speed = |r: &Row| r.embree.map(|e| e.speed);
    let body: Vec<Vec<String>> = seg
        .iter()
        .map(|r| {
            let c = r.confusion().unwrap_or_default();
            let versus = r.embree.map_or_else(String::new, |e| {
                format!(" ({:.3})", 100.0 * e.confusion.rate())
            });
            vec![
                r.label(),
                r.workload(),
                pair(r.speed),
                r.per_segment.map_or_else(String::new, pair),
                pair(r.exact),
                embree_speed(r).map_or_else(String::new, pair),
                times(r, r.per_segment),
                times(r, Some(r.exact)),
                times(r, embree_speed(r)),
                format!("{:.3}{versus}", 100.0 * c.rate()),
            ]
        })
        .collect();
    table(out, &header, &body);
}

fn pencils_table(out: &mut String, rows: &[&Row]) {
    let pen: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.pencil_error().is_some())
        .collect();
    if pen.is_empty() {
        return;
    }
    let workloads = distinct(&pen, |r| r.workload());
    out.push_str(
        "### Pencils\n\nPer sample count S, by samples, by coarse rays (`coarse`) and by snapped \
         lines (`snapped`): pencils/s \
         on all threads (× exact) · mean absolute / RMS error · 95% interval coverage % (plain / \
         widened by the discretization term).\n\n",
    );
    let mut header = vec!["config".to_owned()];
    header.extend(workloads.iter().cloned());
    let body: Vec<Vec<String>> = distinct(&pen, |r| r.label())
        .into_iter()
        .map(|label| {
            let mut cells = vec![label.clone()];
            for w in &workloads {
                let cell = pen
                    .iter()
                    .find(|r| r.label() == label && &r.workload() == w);
                cells.push(cell.map_or_else(String::new, |r| {
                    let (_, e) = r.pencil_error().unwrap_or_default();
                    format!(
                        "{} ({:.2}×) · {:.3} / {:.3} · {:.0} / {:.0}",
                        count(r.speed.all),
                        r.speed.ratio(&r.exact).all,
                        e.mean_absolute,
                        e.rms,
                        100.0 * e.coverage,
                        100.0 * e.coverage_widened
                    )
                }));
            }
            cells
        })
        .collect();
    table(out, &header, &body);
}

/// Per sample count, each configuration's pencils by coarse rays or
/// snapped lines beside the same configuration's by samples and the exact
/// reference on the same samples: what they buy in speed and what they
/// cost in error.
fn coarse_table(out: &mut String, rows: &[&Row]) {
    let coarse: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.coarse().is_some())
        .collect();
    if coarse.is_empty() {
        return;
    }
    out.push_str(
        "### Pencils: coarse rays and snapped lines against samples and the exact reference\n\n\
         Per sample count S, configuration and method: pencils/s on 1 thread by samples, by the \
         method and by the exact reference (timed in the method's passes, on the same S \
         samples), the method's speed-ups, the mean absolute error of each against the dense \
         exact answer, the 95% interval coverage, the mean share of a pencil that coarse rays or \
         lines decided (the rest was sampled), and the coarse-ray pyramids' size in memory.\n\n",
    );
    let header = [
        "S",
        "config",
        "method",
        "samples /s",
        "method /s",
        "exact /s",
        "method ÷ exact",
        "method ÷ samples",
        "MAE samples",
        "MAE method",
        "MAE exact",
        "coverage % samples / method",
        "confidence %",
        "pyramids MB",
    ]
    .map(String::from);
    let beside = |r: &Row, exact: bool| {
        rows.iter().copied().find(|o| {
            o.workload() == r.exact_workload()
                && o.config.is_none() == exact
                && (exact || o.label() == r.label())
        })
    };
    let error = |r: Option<&Row>| r.and_then(Row::pencil_error).map(|(_, e)| e);
    let mae =
        |r: Option<&Row>| error(r).map_or_else(String::new, |e| format!("{:.4}", e.mean_absolute));
    let coverage = |r: Option<&Row>| error(r).map_or_else(String::new, |e| percent(e.coverage));
    let mut body = Vec::new();
    for w in distinct(&coarse, |r| r.exact_workload()) {
        for &r in coarse.iter().filter(|r| r.exact_workload() == w) {
            let (samples, exact) = (beside(r, false), beside(r, true));
            let figures = r.coarse().unwrap_or_default();
            let times = |o: Option<Speed>| {
                o.map_or_else(String::new, |o| format!("{:.2}×", r.speed.ratio(&o).single))
            };
            body.push(vec![
                r.pencil_error().map_or(0, |(s, _)| s).to_string(),
                r.label(),
                r.method().map_or_else(String::new, |m| m.name().to_owned()),
                samples.map_or_else(String::new, |s| count(s.speed.single)),
                count(r.speed.single),
                count(r.exact.single),
                times(Some(r.exact)),
                times(samples.map(|s| s.speed)),
                mae(samples),
                mae(Some(r)),
                mae(exact),
                format!("{} / {}", coverage(samples), coverage(Some(r))),
                percent(figures.confidence),
                format!("{:.1}", figures.pyramid_bytes as f64 / 1e6),
            ]);
        }
    }
    table(out, &header, &body);
}

/// The Pareto front of every workload: segments on (1-thread speed, wrong
/// rate), pencils on (all-threads speed, mean absolute error), by samples,
/// by coarse rays and by snapped lines on one front per S (the same
/// pencils, answered each way). The exact reference takes part: with no
/// segment error, it beats every configuration slower than itself (its pencils do have an error, the
/// sampling error at S, measured the same way); `with_exact` false leaves
/// it out, for the trade-offs among configurations.
pub fn fronts_of<'a>(rows: &[&'a Row], with_exact: bool) -> Vec<(String, Vec<&'a Row>)> {
    let rows: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| with_exact || r.config.is_some())
        .collect();
    distinct(&rows, |r| r.exact_workload())
        .into_iter()
        .map(|w| {
            let of: Vec<&Row> = rows
                .iter()
                .copied()
                .filter(|r| r.exact_workload() == w)
                .collect();
            let points: Vec<(f64, f64)> = of.iter().map(|r| speed_and_error(r)).collect();
            let front = pareto_front(&points).into_iter().map(|i| of[i]).collect();
            (w, front)
        })
        .collect()
}

/// The two axes of a row's Pareto front.
pub fn speed_and_error(r: &Row) -> (f64, f64) {
    match r.measured {
        Measured::Segments { confusion, .. } => (r.speed.single, confusion.rate()),
        Measured::Pencils { error, .. } => (r.speed.all, error.mean_absolute),
    }
}

fn fronts(out: &mut String, rows: &[&Row]) {
    out.push_str(
        "### Pareto fronts\n\nConfigurations no other beats on both speed and error (segments: \
         1 thread, wrong %; pencils: all threads, mean absolute error), fastest first; the exact \
         reference competes too, and the front among qvis configurations alone follows.\n\n",
    );
    let describe = |front: &[&Row]| {
        front
            .iter()
            .map(|r| {
                let (speed, error) = speed_and_error(r);
                match r.measured {
                    Measured::Segments { .. } => {
                        format!("{} ({} M/s, {}%)", r.label(), mega(speed), percent(error))
                    }
                    Measured::Pencils { .. } => format!(
                        "{}{} ({}/s, {:.3})",
                        r.label(),
                        r.by_method(),
                        count(speed),
                        error
                    ),
                }
            })
            .collect::<Vec<_>>()
            .join("; ")
    };
    let qvis_only = fronts_of(rows, false);
    for (w, front) in fronts_of(rows, true) {
        let _ = writeln!(out, "- **{w}**: {}", describe(&front));
        if let Some((_, q)) = qvis_only.iter().find(|(v, _)| *v == w) {
            let _ = writeln!(out, "  - qvis only: {}", describe(q));
        }
    }
    out.push('\n');
}

/// `scaling.md`'s table: per scene of the family, triangles, the build, and
/// the 1-thread throughput of qvis and of the exact reference (uniform workload).
pub fn scaling_summary(rows: &[Row], ctx: &Context<'_>, note: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# qvis bench --scaling, {}\n", ctx.date);
    let _ = writeln!(
        out,
        "Machine: {} cores, {}. {note} {} uniform segments, medians of {} passes.\n",
        ctx.machine.cores,
        ctx.machine.cpu,
        count(ctx.segments as f64),
        ctx.passes
    );
    let header = [
        "scene",
        "triangles",
        "config",
        "build s (wall)",
        "archive MB",
        "qvis M seg/s (1 thr)",
        "exact M seg/s (1 thr)",
        "qvis / exact",
        "qvis M seg/s (all)",
        "exact M seg/s (all)",
        "wrong % (occ / free)",
        "RSS MB",
    ]
    .map(String::from);
    let body: Vec<Vec<String>> = rows
        .iter()
        .filter_map(|r| {
            let (config, build) = r.config?;
            let c = r.confusion()?;
            Some(vec![
                r.scene.clone(),
                count(r.triangles as f64),
                config.to_string(),
                format!("{:.1}", build.wall_seconds),
                format!("{:.1}", build.archive_bytes as f64 / 1e6),
                mega(r.speed.single),
                mega(r.exact.single),
                format!("{:.2}×", r.speed.ratio(&r.exact).single),
                mega(r.speed.all),
                mega(r.exact.all),
                format!(
                    "{} ({} / {})",
                    percent(c.rate()),
                    percent(c.false_occluded_rate()),
                    percent(c.false_free_rate())
                ),
                format!("{:.0}", r.resident_bytes as f64 / 1e6),
            ])
        })
        .collect();
    table(&mut out, &header, &body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pareto_front_drops_dominated_points() {
        let points = [(3.0, 0.1), (2.0, 0.05), (1.0, 0.2), (3.0, 0.2), (4.0, 0.3)];
        assert_eq!(pareto_front(&points), vec![4, 0, 1]);
    }

    #[test]
    fn counts_have_separators() {
        assert_eq!(count(1234567.0), "1,234,567");
        assert_eq!(count(999.0), "999");
    }
}
