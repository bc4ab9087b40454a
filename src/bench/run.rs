//! One scene's benchmark: the exact side once, then every build of the
//! sweep and every query against it.
//!
//! The exact reference's answers, speeds and dense pencil answers do not
//! depend on the configuration, so [`Exact::prepare`] computes them once per
//! scene and every configuration is compared with the same numbers.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use glam::DVec3;

use super::BenchError;
use super::config::{BuildConfig, Config, QueryConfig, Sweep};
use super::measure::{self, CoarseFigures, PencilError, Pools, Speed, Versus};
use super::report::{BuildResult, Measured, Row};
use crate::archive::{self, Archive, BuildParams, Verify};
use crate::encoding::{Columns, FrameColumns};
use crate::query::coarse::Pyramids;
use crate::query::pencil::{self, Method, PencilAnswer, PencilQuery, shape::Shape};
use crate::query::{
    Answerer, DEFAULT_ENDPOINT_TOLERANCE, DirectionMode, Hybrid, Index, LocalSegment, Mode,
    QueryOptions,
};
use crate::reference::Reference;
use crate::scene::Scene;
use crate::workload::{self, AreaLight};

/// The segment workloads, each deterministic per seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Workload {
    /// Both ends uniform in the bounds enlarged by 10% (the paper's test).
    Uniform,
    /// From lit surface points to an area light above the scene.
    Shadow,
    /// Short hemisphere rays from surface points (5% of the diagonal).
    Ambient,
    /// Across the whole scene, between opposite faces of the enlarged bounds.
    Long,
}

impl Workload {
    /// Every workload, in report order.
    pub const ALL: [Self; 4] = [Self::Uniform, Self::Shadow, Self::Ambient, Self::Long];

    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Uniform => "uniform",
            Self::Shadow => "shadow",
            Self::Ambient => "ambient",
            Self::Long => "long",
        }
    }

    /// `n` segments of this workload in `scene`'s local coordinates.
    pub fn generate(self, scene: &Scene, n: usize, seed: u64) -> Vec<LocalSegment> {
        let bounds = &scene.local_bounds;
        match self {
            Self::Uniform => workload::uniform_in_box(bounds, n, seed),
            Self::Shadow => workload::shadow(&scene.triangles, &AreaLight::above(bounds), n, seed),
            Self::Ambient => workload::ambient_occlusion(&scene.triangles, bounds, n, seed),
            Self::Long => workload::long_across(bounds, n, seed),
        }
    }
}

/// A second exact caster timed beside the reference: a batch's answers.
pub type Caster = Box<dyn Fn(&[LocalSegment]) -> Vec<bool> + Send + Sync>;

/// Embree over `scene` where the feature `embree` is on, else `None`: the
/// ray caster users would compare with, measured in the same run.
pub fn embree(scene: &Scene) -> Result<Option<Caster>, BenchError> {
    #[cfg(feature = "embree")]
    {
        let embree = crate::embree::Embree::new(scene)?;
        Ok(Some(Box::new(move |s: &[LocalSegment]| {
            embree.answer_batch(s).occluded
        })))
    }
    #[cfg(not(feature = "embree"))]
    {
        let _ = scene;
        Ok(None)
    }
}

/// One workload with the exact answers and speed.
pub struct ExactSegments {
    /// The workload.
    pub workload: Workload,
    /// Its segments, local coordinates.
    pub segments: Vec<LocalSegment>,
    /// The exact answers.
    pub occluded: Vec<bool>,
    /// The exact reference's speed on them.
    pub speed: Speed,
    /// Embree's speed beside it and the reference's disagreements with
    /// Embree, where measured.
    pub embree: Option<Versus>,
}

/// Point → light pencils at one sample count, with the exact side.
pub struct ExactPencils {
    /// S, segments per pencil.
    pub samples: u32,
    /// The exact reference's speed on the same samples (pencils per second).
    pub speed: Speed,
    /// The exact reference's own error at this S: sampling error only.
    pub error: PencilError,
}

/// Everything exact about one scene, shared by all its configurations.
pub struct Exact<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// Its exact reference.
    pub reference: Reference,
    /// Embree over the same triangles, where the feature is on.
    pub embree: Option<Caster>,
    /// Each workload, answered exactly.
    pub segments: Vec<ExactSegments>,
    /// Receivers (point, normal) of the pencils, local coordinates.
    pub receivers: Vec<(DVec3, DVec3)>,
    /// The area light the pencils aim at: [`AreaLight::overhead`], above a
    /// room's floor and under its ceiling, where [`AreaLight::above`] would
    /// leave a closed room's inside in the dark.
    pub light: AreaLight,
    /// Each sample count, answered exactly.
    pub pencils: Vec<ExactPencils>,
    /// The exact answer with `truth_samples` segments, per receiver.
    pub truth: Vec<PencilAnswer>,
}

impl<'a> Exact<'a> {
    /// Build the reference, generate the workloads, and measure the exact
    /// side: segment answers and speeds, the dense pencil answers, and the
    /// exact pencil speeds at every sample count of the sweep.
    pub fn prepare(scene: &'a Scene, sweep: &Sweep, pools: &Pools) -> Result<Self, BenchError> {
        let reference = Reference::new(scene);
        let embree = embree(scene)?;
        let segments = Workload::ALL
            .iter()
            .enumerate()
            .map(|(k, &workload)| {
                let segments = workload.generate(scene, sweep.segments, sweep.seed + k as u64);
                let obvhs = || reference.answer_batch(&segments).occluded;
                let (mut measured, theirs) = measure::throughputs_beside(
                    pools,
                    sweep.passes,
                    &segments,
                    &[&obvhs],
                    embree.as_ref(),
                );
                let (occluded, speed) = measured.pop().unwrap_or_default();
                ExactSegments {
                    embree: theirs.map(|theirs| Versus::of(&occluded, theirs)),
                    workload,
                    segments,
                    occluded,
                    speed,
                }
            })
            .collect();
        let light = AreaLight::overhead(&scene.local_bounds);
        let receivers =
            workload::lit_surface_points(&scene.triangles, &light, sweep.pencils, sweep.seed + 100);
        let mut exact = Self {
            scene,
            reference,
            embree,
            segments,
            receivers,
            light,
            pencils: Vec::new(),
            truth: Vec::new(),
        };
        let dense = exact.queries(sweep.truth_samples, QueryConfig::TRACED, Method::Samples);
        exact.truth = pools
            .all
            .install(|| exact.answer_exact(&dense))
            .map_err(BenchError::Pencil)?;
        for &samples in &sweep.samples {
            let queries = exact.queries(samples, QueryConfig::TRACED, Method::Samples);
            let (answers, speed) = measure::throughput(pools, sweep.passes, queries.len(), || {
                exact.answer_exact(&queries)
            });
            let error = PencilError::of(&answers.map_err(BenchError::Pencil)?, &exact.truth);
            exact.pencils.push(ExactPencils {
                samples,
                speed,
                error,
            });
        }
        Ok(exact)
    }

    /// The point → light pencils at `samples` segments each, asked as `query`
    /// (its variant, directions and mode) and answered by `method`.
    pub fn queries(&self, samples: u32, query: QueryConfig, method: Method) -> Vec<PencilQuery> {
        let origin = self.scene.origin;
        let world = |p: DVec3| (p + origin).to_array();
        let to = self.light.shape(origin);
        self.receivers
            .iter()
            .enumerate()
            .map(|(k, &(position, normal))| PencilQuery {
                from: Shape::Point {
                    position: world(position),
                    normal: Some(normal.to_array()),
                },
                to: to.clone(),
                samples: Some(samples),
                tolerance: None,
                max_samples: None,
                seed: k as u32,
                directions: query.directions,
                variant: Some(query.variant),
                method: Some(method),
                mode: query.mode,
            })
            .collect()
    }

    fn answer_exact(
        &self,
        queries: &[PencilQuery],
    ) -> Result<Vec<PencilAnswer>, pencil::PencilError> {
        pencil::answer_all(queries, self.scene.origin, |_| {
            pencil::exact(&self.reference)
        })
        .into_iter()
        .collect()
    }

    /// The exact reference's rows: one per workload and per sample count.
    /// Its speed is the median of every time it was measured: once here in
    /// [`Exact::prepare`], and once beside each configuration in `measured`
    /// (the rows of [`measure_config`], pencils of either method), so the
    /// one figure that every configuration is compared with rests on the
    /// most passes. Embree's speed, where measured, is taken the same way.
    pub fn rows(&self, pools: &Pools, measured: &[Row]) -> Vec<Row> {
        let rss = measure::resident_bytes();
        let median_of = |own: Speed, workload: &str, of: fn(&Row) -> Option<Speed>| {
            let beside = measured.iter().filter(|r| r.exact_workload() == workload);
            let (mut single, mut all): (Vec<f64>, Vec<f64>) = std::iter::once(own)
                .chain(beside.filter_map(of))
                .map(|s| (s.single, s.all))
                .unzip();
            Speed {
                single: measure::median(&mut single),
                all: measure::median(&mut all),
            }
        };
        let median_speed = |own: Speed, workload: &str| median_of(own, workload, |r| Some(r.exact));
        let segment_rows = self.segments.iter().map(|s| {
            let measured = Measured::Segments {
                workload: s.workload.name(),
                confusion: crate::stats::Confusion::of(&s.occluded, &s.occluded),
            };
            let mut row = Row {
                measured,
                items: s.segments.len(),
                ..self.row(None, pools, s.speed, rss)
            };
            row.exact = median_speed(s.speed, &row.workload());
            row.speed = row.exact;
            row.embree = s.embree.map(|e| Versus {
                speed: median_of(e.speed, &row.workload(), |r| r.embree.map(|e| e.speed)),
                ..e
            });
            row
        });
        let pencil_rows = self.pencils.iter().map(|p| {
            let measured = Measured::Pencils {
                samples: p.samples,
                error: p.error,
                method: Method::Samples,
                coarse: None,
            };
            let mut row = Row {
                measured,
                items: self.receivers.len(),
                ..self.row(None, pools, p.speed, rss)
            };
            row.exact = median_speed(p.speed, &row.workload());
            row.speed = row.exact;
            row
        });
        segment_rows.chain(pencil_rows).collect()
    }

    /// A row of this scene with everything but the measurement filled in.
    fn row(
        &self,
        config: Option<(Config, BuildResult)>,
        pools: &Pools,
        exact: Speed,
        resident_bytes: u64,
    ) -> Row {
        Row {
            scene: self.scene.name.clone(),
            triangles: self.scene.triangles.len(),
            config,
            measured: Measured::Segments {
                workload: "",
                confusion: Default::default(),
            },
            items: 0,
            threads: pools.threads(),
            speed: Speed::default(),
            per_segment: None,
            exact,
            embree: None,
            classes: None,
            resident_bytes,
        }
    }
}

/// Build `build`'s archive at `path`, with the proof layers when `proofs`,
/// and open it: the archive the server would serve, read in place from the
/// mapped file.
pub fn build_archive(
    scene: &Scene,
    build: &BuildConfig,
    proofs: bool,
    path: &Path,
) -> Result<(Archive, BuildResult), BenchError> {
    let params = BuildParams {
        direction_resolution: build.direction_resolution,
        sizing: Some(build.sizing.for_scene(scene)),
        encoding: build.encoding,
        slicing: build.slicing,
        proofs,
    };
    let report = archive::build(scene, &params, path, |_| ControlFlow::Continue(()))?;
    let archive = Archive::open(path, Verify::AtOpen)?;
    let result = BuildResult {
        directions: report.directions,
        slicing_cpu_seconds: report.slicing.as_secs_f64(),
        encoding_cpu_seconds: report.encoding.as_secs_f64(),
        wall_seconds: report.total.as_secs_f64(),
        archive_bytes: report.bytes,
        proofs,
    };
    Ok((archive, result))
}

/// One configuration's rows: every workload, then every sample count by
/// samples and by coarse rays, each timed pass by pass against the exact
/// reference on the same items (the exact speed in a row is the one
/// measured beside it, not the scene's).
/// A configuration with a mode answers the segments with [`Hybrid`], and
/// its pencils by samples in that mode, and in approximate mode by coarse
/// rays (their leaves' segments in the mode) and snapped lines too.
pub fn measure_config<C: Columns>(
    exact: &Exact<'_>,
    index: &Index<C>,
    pyramids: &Pyramids,
    config: Config,
    build: BuildResult,
    sweep: &Sweep,
    pools: &Pools,
) -> Result<Vec<Row>, BenchError> {
    let measuring = Measuring {
        exact,
        config,
        build,
        sweep,
        pools,
    };
    if let Some(mode) = config.query.mode {
        let hybrid = Hybrid::new(index, &exact.reference, mode, DEFAULT_ENDPOINT_TOLERANCE)?;
        let mut rows = measuring.segments(&hybrid);
        // Certified pencils are the exact reference's on their samples: no
        // lines, no coarse rays.
        let methods: &[Method] = match mode {
            Mode::Approximate => &[Method::Samples, Method::Coarse, Method::Snapped],
            Mode::Certified => &[Method::Samples],
        };
        rows.extend(measuring.pencils(index, pyramids, methods)?);
        return Ok(rows);
    }
    let options = QueryOptions {
        variant: config.query.variant,
        endpoint_tolerance: DEFAULT_ENDPOINT_TOLERANCE,
    };
    let mut rows = measuring.segments(&index.answerer(options, config.query.directions));
    // Snapped lines are answered in their nearest direction only.
    let methods: &[Method] = match config.query.directions {
        DirectionMode::Nearest => &[Method::Samples, Method::Coarse, Method::Snapped],
        DirectionMode::Interpolated => &[Method::Samples, Method::Coarse],
    };
    rows.extend(measuring.pencils(index, pyramids, methods)?);
    Ok(rows)
}

/// One configuration being measured: what its rows are compared with and
/// filed under.
struct Measuring<'e, 's> {
    exact: &'e Exact<'s>,
    config: Config,
    build: BuildResult,
    sweep: &'e Sweep,
    pools: &'e Pools,
}

impl Measuring<'_, '_> {
    /// A row of this configuration, the exact speed measured beside it.
    fn row(&self, exact_speed: Speed) -> Row {
        let config = Some((self.config, self.build));
        let rss = measure::resident_bytes();
        self.exact.row(config, self.pools, exact_speed, rss)
    }

    /// `answerer`'s rows, one per segment workload.
    fn segments(&self, answerer: &impl Answerer) -> Vec<Row> {
        let exact = self.exact;
        exact
            .segments
            .iter()
            .map(|e| {
                let result = measure::segments(
                    self.pools,
                    self.sweep.passes,
                    &e.segments,
                    &e.occluded,
                    answerer,
                    &exact.reference,
                    exact.embree.as_ref(),
                );
                Row {
                    measured: Measured::Segments {
                        workload: e.workload.name(),
                        confusion: result.confusion,
                    },
                    items: e.segments.len(),
                    speed: result.speed,
                    per_segment: Some(result.per_segment),
                    embree: result.embree,
                    classes: result.classes,
                    ..self.row(result.exact)
                }
            })
            .collect()
    }

    /// The pencil rows of a configuration: per sample count, one by each
    /// of `methods` (`pyramids`: the index's).
    fn pencils<C: Columns>(
        &self,
        index: &Index<C>,
        pyramids: &Pyramids,
        methods: &[Method],
    ) -> Result<Vec<Row>, BenchError> {
        let mut rows = Vec::new();
        for e in &self.exact.pencils {
            for &method in methods {
                rows.push(self.pencil_row(index, pyramids, e.samples, method)?);
            }
        }
        Ok(rows)
    }

    /// The pencils at `samples` segments answered by `method`
    /// ([`pencil::approximate_all`]), timed pass by pass against the exact
    /// reference on the same samples, with their error against the dense
    /// exact answer.
    fn pencil_row<C: Columns>(
        &self,
        index: &Index<C>,
        pyramids: &Pyramids,
        samples: u32,
        method: Method,
    ) -> Result<Row, BenchError> {
        let exact = self.exact;
        let queries = exact.queries(samples, self.config.query, method);
        let (answers, speed, exact_speed) = measure::paired(
            self.pools,
            self.sweep.passes,
            queries.len(),
            || {
                let reference = Some(&exact.reference);
                let tolerance = DEFAULT_ENDPOINT_TOLERANCE;
                pencil::approximate_all(index, pyramids, reference, &queries, tolerance)
                    .into_iter()
                    .collect::<Result<Vec<_>, _>>()
            },
            || exact.answer_exact(&queries),
        );
        let answers = answers.map_err(BenchError::Pencil)?;
        let coarse = match method {
            Method::Samples => None,
            Method::Coarse => Some(CoarseFigures::of(&answers, pyramids.size_bytes())),
            Method::Snapped => Some(CoarseFigures::of(&answers, 0)),
        };
        Ok(Row {
            measured: Measured::Pencils {
                samples,
                error: PencilError::of(&answers, &exact.truth),
                method,
                coarse,
            },
            items: queries.len(),
            speed,
            ..self.row(exact_speed)
        })
    }
}

/// The whole benchmark of one scene. Archives are written under `scratch`
/// and removed once measured; `progress` hears the name of each step
/// ([`Sweep::steps`] in all) before it starts.
pub fn bench_scene(
    scene: &Scene,
    sweep: &Sweep,
    pools: &Pools,
    scratch: &Path,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<Row>, BenchError> {
    progress(&format!("{}: exact reference", scene.name));
    let exact = Exact::prepare(scene, sweep, pools)?;
    let mut rows = Vec::new();
    std::fs::create_dir_all(scratch).map_err(|e| BenchError::io(scratch, e))?;
    for (build, queries) in &sweep.builds {
        progress(&format!("{}: build {build}", scene.name));
        let path = scratch.join(format!("{}.qvis", sanitize(&scene.name)));
        let proofs = Sweep::needs_proofs(queries);
        let (archive, result) = build_archive(scene, build, proofs, &path)?;
        // Built once per build, untimed, as a served archive keeps them.
        let pyramids = pools.all.install(|| archive.pyramids());
        for &query in queries {
            let config = Config {
                build: *build,
                query,
            };
            progress(&format!("{}: {config}", scene.name));
            let index: &Index<FrameColumns> = archive.index();
            rows.extend(measure_config(
                &exact, index, pyramids, config, result, sweep, pools,
            )?);
        }
        drop(archive);
        std::fs::remove_file(&path).map_err(|e| BenchError::io(&path, e))?;
    }
    let mut all = exact.rows(pools, &rows);
    all.extend(rows);
    Ok(all)
}

/// A file name made of the scene's name (letters, digits, `-`, `_` kept).
fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '_' => c,
            _ => '_',
        })
        .collect()
}

/// A scratch folder for archives, unique to this process.
pub fn scratch_dir() -> PathBuf {
    std::env::temp_dir().join(format!("qvis-bench-{}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::config::Sizing;
    use crate::bench::{plot, report};
    use crate::encoding::EncodingKind;
    use crate::scene::{LoadStats, samples};
    use crate::slice::SliceRule;

    /// A whole (tiny) run on a sample scene: every row is there, the exact
    /// reference agrees with itself, the certified mode with it too, every
    /// moded row's classes cover its segments, each configuration of the
    /// columns answers pencils by coarse rays beside samples, and the CSV,
    /// summary and plots are written.
    #[test]
    fn a_tiny_sweep_runs_end_to_end() {
        let world: Vec<[DVec3; 3]> = samples::sample_triangles("ground_box")
            .unwrap()
            .iter()
            .map(|t| t.map(|p| p.as_dvec3()))
            .collect();
        let scene = Scene::from_world("ground_box", &world, LoadStats::default());
        let build = BuildConfig {
            direction_resolution: 3,
            sizing: Sizing::Fraction(32),
            encoding: EncodingKind::Runs,
            slicing: SliceRule::Sampled,
        };
        let sweep = Sweep {
            builds: vec![(
                build,
                [
                    [QueryConfig::TRACED, QueryConfig::MIDPOINT],
                    QueryConfig::MODES,
                ]
                .concat(),
            )],
            segments: 2000,
            pencils: 20,
            samples: vec![16],
            truth_samples: 256,
            passes: 1,
            ..Sweep::small()
        };
        let pools = Pools::new().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut steps = 0;
        let rows = bench_scene(
            &scene,
            &sweep,
            &pools,
            &dir.path().join("scratch"),
            &mut |_| steps += 1,
        )
        .unwrap();
        assert_eq!(steps, sweep.steps());
        // exact × (4 workloads + 1 sample count), 2 configurations × (4
        // workloads + 1 sample count × 3 methods), and the 2 modes × (4
        // workloads + 1 sample count by samples), approximate's also by
        // coarse rays and snapped lines.
        assert_eq!(rows.len(), 5 + 2 * 7 + 2 * 5 + 2);
        assert!(rows.iter().all(|r| r.config.is_none_or(|(_, b)| b.proofs)));
        for r in rows.iter().filter(|r| r.config.is_none()) {
            if let Some(c) = r.confusion() {
                assert_eq!(c.rate(), 0.0);
            }
        }
        for r in rows.iter().filter(|r| r.confusion().is_some()) {
            assert_eq!(r.per_segment.is_some(), r.config.is_some(), "{r:?}");
            assert_eq!(r.embree.is_some(), cfg!(feature = "embree"), "{r:?}");
        }
        for r in rows.iter().filter(|r| r.config.is_some()) {
            assert!(r.speed.single > 0.0 && r.exact.single > 0.0, "{r:?}");
            if let Some(c) = r.confusion() {
                assert!(c.rate() < 0.5, "{}: {c:?}", r.workload());
            }
        }
        let coarse: Vec<&Row> = rows.iter().filter(|r| r.coarse().is_some()).collect();
        assert_eq!(coarse.len(), 2 * 2 + 2);
        for r in &coarse {
            let (_, e) = r.pencil_error().unwrap();
            let c = r.coarse().unwrap();
            assert!(r.items > 0 && r.speed.single > 0.0, "{r:?}");
            assert!(
                e.mean_absolute.is_finite() && e.mean_absolute <= 1.0,
                "{r:?}"
            );
            let method = r.method().unwrap();
            assert!((0.0..=1.0).contains(&c.confidence), "{r:?}");
            assert_eq!(c.pyramid_bytes > 0, method == Method::Coarse, "{r:?}");
            assert_eq!(r.workload(), format!("pencils S=16 {}", method.name()));
        }
        let mode_of = |r: &Row| r.config.and_then(|(c, _)| c.query.mode);
        let moded: Vec<&Row> = (rows.iter())
            .filter(|r| mode_of(r).is_some() && r.confusion().is_some())
            .collect();
        assert_eq!(moded.len(), 2 * 4);
        for r in &moded {
            let c = r.confusion().unwrap();
            let shares = r.class_shares().unwrap();
            assert!((shares.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{r:?}");
            assert_eq!(r.classes.unwrap().total() as usize, r.items);
            if r.config.unwrap().0.query.mode == Some(crate::query::Mode::Certified) {
                assert_eq!(c.rate(), 0.0, "{}: {c:?}", r.workload());
            }
        }
        assert!(
            rows.iter()
                .all(|r| r.classes.is_some() == moded.contains(&r))
        );
        // Certified pencils are the exact reference's on the same samples.
        let pencil_error = |mode| {
            let row = rows
                .iter()
                .find(|r| r.pencil_error().is_some() && mode_of(r) == mode);
            row.and_then(|r| r.pencil_error())
                .map(|(_, e)| e.mean_absolute)
        };
        let exact_error = (rows.iter())
            .find(|r| r.config.is_none() && r.pencil_error().is_some())
            .and_then(|r| r.pencil_error())
            .map(|(_, e)| e.mean_absolute);
        assert!(exact_error.is_some());
        assert_eq!(
            pencil_error(Some(crate::query::Mode::Certified)),
            exact_error
        );
        let csv = report::csv(&rows);
        assert_eq!(csv.lines().count(), 1 + rows.len());
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        for column in ["mode", "proofs", "free_share", "free_but_ends_share"] {
            assert!(header.contains(&column), "{column}");
        }
        for column in ["method", "confidence", "pyramid_bytes", "coverage"] {
            assert!(header.contains(&column), "{column}");
        }
        for column in ["occluded_share", "unsure_share", "wrong_rate"] {
            assert!(header.contains(&column), "{column}");
        }
        let ctx = report::Context {
            date: "2000-01-01",
            machine: &measure::Machine::detect(),
            sweep: "test",
            segments: sweep.segments,
            pencils: sweep.pencils,
            passes: sweep.passes,
            truth_samples: sweep.truth_samples,
        };
        let summary = report::summary(&rows, &ctx);
        assert!(summary.contains("## ground_box") && summary.contains("Pareto"));
        assert!(summary.contains("Engine beside the ray casters"));
        assert!(summary.contains("### Modes: speed against error"));
        assert!(summary.contains("| certified |") && summary.contains("| approximate |"));
        assert!(summary.contains(
            "### Pencils: coarse rays and snapped lines against samples and the exact reference"
        ));
        assert!(summary.contains("| coarse |") && summary.contains("| snapped |"));
        let refs: Vec<&Row> = rows.iter().collect();
        plot::segments(&refs, &dir.path().join("s.svg")).unwrap();
        plot::pencils(&refs, &dir.path().join("p.svg")).unwrap();
        assert!(
            std::fs::read_to_string(dir.path().join("s.svg"))
                .unwrap()
                .starts_with("<svg")
        );
    }
}
