//! Embree (feature `embree`) answers as the obvhs reference does.
#![cfg(feature = "embree")]

mod common;
use common::scenes::sample;

use qvis::embree::Embree;
use qvis::query::Answerer;
use qvis::reference::Reference;
use qvis::scene::Scene;
use qvis::workload::{self, AreaLight};

const SAMPLES: [&str; 5] = [
    "5trees",
    "closed_box",
    "ground_box",
    "pinetree",
    "thin_walls",
];

/// On every sample scene and 4 × 100,000 segments (uniform in the bounds,
/// shadow rays from surfaces, short ambient rays, long ones across), the two
/// exact casters disagree on fewer than 1 in 10⁴: only grazing segments,
/// where each decides an edge, a vertex or a hit at t ≈ ε by its own f32
/// arithmetic. Measured: 9 of 2·10⁶ segments (4.5·10⁻⁶), all on pinetree.
#[test]
fn embree_agrees_with_the_reference_on_the_samples() {
    let n = 100_000;
    let (mut disagreements, mut total) = (0usize, 0usize);
    for name in SAMPLES {
        let scene = sample(name);
        let (reference, embree) = (Reference::new(&scene), Embree::new(&scene).unwrap());
        let bounds = &scene.local_bounds;
        let workloads = [
            workload::uniform_in_box(bounds, n, 1),
            workload::shadow(&scene.triangles, &AreaLight::above(bounds), n, 2),
            workload::ambient_occlusion(&scene.triangles, bounds, n, 3),
            workload::long_across(bounds, n, 4),
        ];
        let mut of_scene = 0;
        for segments in &workloads {
            let exact = reference.answer_batch(segments).occluded;
            let other = embree.answer_batch(segments).occluded;
            assert_eq!(exact.len(), other.len());
            of_scene += exact.iter().zip(&other).filter(|(a, b)| a != b).count();
            total += segments.len();
        }
        println!("{name}: {of_scene} disagreements in {} segments", 4 * n);
        disagreements += of_scene;
    }
    let rate = disagreements as f64 / total as f64;
    println!("Embree vs obvhs: {disagreements} of {total} segments differ ({rate:.2e})");
    assert!(rate < 1e-4, "disagreement rate {rate:.2e}");
}

/// Both ends trimmed: a segment from a face out, or from face to face of
/// the closed box, is not blocked by the faces it starts and ends on;
/// one through a wall is; a point and an empty scene block nothing.
#[test]
fn embree_trims_the_ends_and_handles_degenerate_input() {
    let scene = sample("closed_box");
    let embree = Embree::new(&scene).unwrap();
    let world = |p: [f64; 3]| glam::DVec3::from(p) - scene.origin;
    let (on_face, inside, outside) = (world([-1.0, 0.2, 0.3]), world([0.0; 3]), world([2.0; 3]));
    assert!(!embree.occluded(on_face, inside));
    assert!(!embree.occluded(on_face, world([1.0, 0.2, 0.3])));
    assert!(embree.occluded(inside, outside));
    assert!(!embree.occluded(inside, inside));
    let empty = Scene::from_world("empty", &[], Default::default());
    assert!(!Embree::new(&empty).unwrap().occluded(inside, outside));
}
