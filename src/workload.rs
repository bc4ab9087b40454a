//! Segment workloads for measurements and tests, deterministic per seed.

use glam::DVec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use crate::query::LocalSegment;
use crate::scene::Bounds;

/// `n` segments with both ends uniform in `bounds` enlarged by 10% (the paper's test).
pub fn uniform_in_box(bounds: &Bounds, n: usize, seed: u64) -> Vec<LocalSegment> {
    let area = bounds.scaled(1.1);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut point = || {
        let t = DVec3::new(rng.random(), rng.random(), rng.random());
        area.min + area.size() * t
    };
    (0..n)
        .map(|_| LocalSegment {
            p0: point(),
            p1: point(),
        })
        .collect()
}
