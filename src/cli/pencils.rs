//! `qvis query --pencils FILE | --random-pencils N`: answer pencil queries,
//! optionally beside the exact reference on the same samples and a dense
//! exact truth.

use std::time::Instant;

use anyhow::{Context, Result};
use qvis::archive::Archive;
use qvis::bench::measure::cpu_seconds;
use qvis::query::pencil::{self, Method, PencilAnswer, PencilError, PencilQuery};
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::wire::PencilOutcome;
use qvis::workload;
use serde::Serialize;

use super::query::QueryArgs;

/// Segments of the exact answer that errors and coverage are judged against.
const TRUTH_SAMPLES: u32 = 4096;

/// One output entry.
#[derive(Serialize)]
struct Entry {
    answer: PencilOutcome,
    /// The exact reference on the same samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    exact: Option<PencilAnswer>,
    /// approximate − exact on the same samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<f64>,
    /// The exact visibility with 4,096 segments, and whether each interval covers it.
    #[serde(skip_serializing_if = "Option::is_none")]
    truth: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    covered: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    covered_with_discretization: Option<bool>,
}

/// Wall and CPU seconds of `work`.
fn timed<T>(work: impl FnOnce() -> T) -> (T, f64, Option<f64>) {
    let (start, cpu) = (Instant::now(), cpu_seconds());
    let out = work();
    let cpu = cpu.zip(cpu_seconds()).map(|(a, b)| b - a);
    (out, start.elapsed().as_secs_f64(), cpu)
}

/// "S s wall: N/s wall, N/s per CPU second" for `n` items (the seconds
/// too, which a few large pencils' rates would round away).
fn rates(n: usize, wall: f64, cpu: Option<f64>) -> String {
    let per = |s: f64| n as f64 / s.max(1e-9);
    match cpu {
        Some(cpu) => format!(
            "{wall:.3} s wall: {:.0}/s wall, {:.0}/s per CPU second",
            per(wall),
            per(cpu)
        ),
        None => format!("{wall:.3} s wall: {:.0}/s wall", per(wall)),
    }
}

pub fn run(args: &QueryArgs, archive: &Archive) -> Result<()> {
    let scene = match &args.exact {
        Some(path) => Some(super::scene_of_archive(archive, path)?),
        None => None,
    };
    let mut queries = load_queries(args, scene.as_ref())?;
    if let Some(method) = args.method {
        queries.iter_mut().for_each(|q| q.method = Some(method));
    }
    if let Some(mode) = args.mode {
        queries.iter_mut().for_each(|q| q.mode = Some(mode));
    }
    // Built before the timing: pencils in a mode answer with it.
    let reference = scene.as_ref().map(Reference::new);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()?;
    let index = archive.index();
    // Built before the timing, where a query asks for coarse rays.
    if queries.iter().any(|q| q.method == Some(Method::Coarse)) {
        let (pyramids, seconds, _) = timed(|| pool.install(|| archive.pyramids()));
        eprintln!(
            "coarse-ray pyramids: {:.1} MB, built in {seconds:.2} s",
            pyramids.size_bytes() as f64 / 1e6
        );
    }
    let (answers, wall, cpu) = timed(|| {
        pool.install(|| {
            let reference = reference.as_ref();
            pencil::approximate_all(index, archive, reference, &queries, args.tolerance)
        })
    });
    eprintln!(
        "{} pencils: {}",
        queries.len(),
        rates(queries.len(), wall, cpu)
    );
    print_coarse_summary(&answers);
    print_class_summary(&answers);
    let mut entries: Vec<Entry> = answers
        .into_iter()
        .map(|a| Entry {
            answer: PencilOutcome::from(a),
            exact: None,
            error: None,
            truth: None,
            covered: None,
            covered_with_discretization: None,
        })
        .collect();
    if let (Some(scene), Some(reference)) = (&scene, &reference) {
        pool.install(|| add_exact(scene, reference, &queries, &mut entries));
    }
    println!("{}", serde_json::to_string_pretty(&entries)?);
    Ok(())
}

/// The queries of `--pencils FILE`, or `--random-pencils N` generated.
fn load_queries(args: &QueryArgs, scene: Option<&Scene>) -> Result<Vec<PencilQuery>> {
    if let (Some(n), Some(scene)) = (args.random_pencils, scene) {
        let light = workload::AreaLight::overhead(&scene.local_bounds);
        let queries =
            workload::pencils(scene, &light, args.pencil_ends, n, args.samples, args.seed);
        anyhow::ensure!(
            !queries.is_empty(),
            "no surface of the scene faces the light"
        );
        return Ok(queries);
    }
    let path = args
        .pencils
        .as_ref()
        .context("give --pencils FILE, or --random-pencils N with --exact SCENE")?;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a JSON array of pencil queries", path.display()))
}

/// Means of what coarse rays or snapped lines did, over the pencils they answered.
fn print_coarse_summary(answers: &[Result<PencilAnswer, PencilError>]) {
    let reports: Vec<_> = answers
        .iter()
        .flatten()
        .filter_map(|a| Some((a.coarse?, a.segments)))
        .collect();
    if reports.is_empty() {
        return;
    }
    let n = reports.len() as f64;
    let mean =
        |f: &dyn Fn(&(pencil::CoarseReport, u32)) -> f64| reports.iter().map(f).sum::<f64>() / n;
    eprintln!(
        "coarse rays or snapped lines: {} pencils, decided by them {:.1}% of each on average, \
         {:.1} sub-pencils or lines and {:.1} segments per pencil (sampled, or lines)",
        reports.len(),
        100.0 * mean(&|(r, _)| r.confidence),
        mean(&|(r, _)| f64::from(r.sub_pencils)),
        mean(&|(_, s)| f64::from(*s)),
    );
}

/// The classes of all samples (snapped lines, coarse leaves' segments) of
/// the pencils answered in a mode.
fn print_class_summary(answers: &[Result<PencilAnswer, PencilError>]) {
    let total = (answers.iter().flatten().filter_map(|a| a.classes)).reduce(|mut sum, c| {
        sum += c;
        sum
    });
    if let Some(total) = total {
        eprintln!(
            "samples' (or lines') {}",
            super::query::class_shares(&total)
        );
    }
}

/// Exact answers on the same samples (timed), and on 4,096 samples: the
/// truth that errors and coverage are measured against.
fn add_exact(scene: &Scene, reference: &Reference, queries: &[PencilQuery], entries: &mut [Entry]) {
    let (same, wall, cpu) =
        timed(|| pencil::answer_all(queries, scene.origin, |_| pencil::exact(reference)));
    eprintln!("exact, same samples: {}", rates(queries.len(), wall, cpu));
    let dense: Vec<PencilQuery> = queries
        .iter()
        .map(|q| PencilQuery {
            samples: Some(TRUTH_SAMPLES),
            tolerance: None,
            max_samples: None,
            ..q.clone()
        })
        .collect();
    let truth = pencil::answer_all(&dense, scene.origin, |_| pencil::exact(reference));
    let (mut covered, mut widened, mut counted) = (0, 0, 0);
    let (mut error, mut exact_error) = (0.0, 0.0);
    for ((entry, same), truth) in entries.iter_mut().zip(same).zip(truth) {
        let (PencilOutcome::Answer(answer), Ok(same), Ok(truth)) = (&entry.answer, same, truth)
        else {
            continue;
        };
        let inside = |ci: [f64; 2]| ci[0] <= truth.visibility && truth.visibility <= ci[1];
        entry.error = Some(answer.visibility - same.visibility);
        entry.covered = Some(inside(answer.ci95));
        entry.covered_with_discretization = Some(inside(answer.ci95_with_discretization));
        entry.truth = Some(truth.visibility);
        counted += 1;
        covered += usize::from(inside(answer.ci95));
        widened += usize::from(inside(answer.ci95_with_discretization));
        error += (answer.visibility - truth.visibility).abs();
        exact_error += (same.visibility - truth.visibility).abs();
        entry.exact = Some(same);
    }
    let n = counted.max(1) as f64;
    let share = |k: usize| 100.0 * k as f64 / n;
    eprintln!(
        "mean absolute error against the exact {TRUTH_SAMPLES}-segment answer: {:.4} \
         (the exact reference on the same samples: {:.4}); coverage: 95% CI {:.1}%, \
         widened by the discretization term {:.1}% ({counted} pencils)",
        error / n,
        exact_error / n,
        share(covered),
        share(widened)
    );
}
