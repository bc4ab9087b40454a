//! `qvis query --pencils`: answer a JSON file of pencil queries.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use qvis::archive::Archive;
use qvis::query::pencil::{self, PencilAnswer, PencilQuery};
use qvis::reference::Reference;
use qvis::wire::PencilOutcome;
use serde::Serialize;

/// Segments of the exact answer that coverage is judged against.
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

pub fn run(path: &Path, archive: &Archive, tolerance: f64, exact: Option<&Path>) -> Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let queries: Vec<PencilQuery> = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a JSON array of pencil queries", path.display()))?;
    let index = archive.index();
    let start = Instant::now();
    let answers = pencil::answer_all(&queries, index.origin, |p| {
        pencil::approximate(index, p, tolerance)
    });
    let seconds = start.elapsed().as_secs_f64();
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
    eprintln!(
        "{} pencils in {:.3} s: {:.0} pencils/s",
        queries.len(),
        seconds,
        queries.len() as f64 / seconds
    );
    if let Some(scene) = exact {
        add_exact(scene, archive, &queries, &mut entries)?;
    }
    println!("{}", serde_json::to_string_pretty(&entries)?);
    Ok(())
}

/// Exact answers on the same samples, and on 4,096 samples for coverage.
fn add_exact(
    scene_path: &Path,
    archive: &Archive,
    queries: &[PencilQuery],
    entries: &mut [Entry],
) -> Result<()> {
    let scene = super::scene_of_archive(archive, scene_path)?;
    let reference = Reference::new(&scene);
    let start = Instant::now();
    let same = pencil::answer_all(queries, scene.origin, |_| pencil::exact(&reference));
    eprintln!(
        "exact, same samples: {:.0} pencils/s",
        queries.len() as f64 / start.elapsed().as_secs_f64()
    );
    let dense: Vec<PencilQuery> = queries
        .iter()
        .map(|q| PencilQuery {
            samples: Some(TRUTH_SAMPLES),
            tolerance: None,
            max_samples: None,
            ..q.clone()
        })
        .collect();
    let truth = pencil::answer_all(&dense, scene.origin, |_| pencil::exact(&reference));
    let (mut covered, mut widened, mut counted) = (0, 0, 0);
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
        entry.exact = Some(same);
        counted += 1;
        covered += usize::from(inside(answer.ci95));
        widened += usize::from(inside(answer.ci95_with_discretization));
    }
    let share = |n: usize| 100.0 * n as f64 / counted.max(1) as f64;
    eprintln!(
        "coverage of the exact {TRUTH_SAMPLES}-segment answer: 95% CI {:.1}%, widened by the discretization term {:.1}% ({counted} pencils)",
        share(covered),
        share(widened)
    );
    Ok(())
}
