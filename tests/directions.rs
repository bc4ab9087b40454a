//! The direction set against brute force.

use glam::DVec3;
use qvis::direction::{DirectionSet, LANES, line_angle};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

const RESOLUTIONS: [u32; 7] = [1, 2, 3, 4, 7, 8, 16];

fn brute_nearest(set: &DirectionSet, d: DVec3) -> usize {
    let d = d.normalize();
    (0..set.len())
        .min_by(|&a, &b| {
            let (ca, cb) = (d.dot(set.direction(a)).abs(), d.dot(set.direction(b)).abs());
            cb.total_cmp(&ca).then(a.cmp(&b))
        })
        .unwrap()
}

fn random_directions(n: usize, seed: u64) -> Vec<DVec3> {
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            loop {
                let p = DVec3::new(rng.random(), rng.random(), rng.random()) * 2.0 - 1.0;
                if p.length_squared() <= 1.0 && p.length_squared() > 1e-6 {
                    break p.normalize();
                }
            }
        })
        .collect()
}

/// Axes, face diagonals, cube corners, and points exactly on cell boundaries.
fn boundary_directions(set: &DirectionSet) -> Vec<DVec3> {
    let mut out = Vec::new();
    for x in [-1.0, 0.0, 1.0] {
        for y in [-1.0, 0.0, 1.0] {
            for z in [-1.0, 0.0, 1.0] {
                let d = DVec3::new(x, y, z);
                if d != DVec3::ZERO {
                    out.push(d);
                }
            }
        }
    }
    // Midpoints between every member and its neighbours lie on cell edges or near them.
    for k in 0..set.len() {
        for n in 0..set.len().min(64) {
            let m = set.direction(k) + set.direction(n);
            if m.length_squared() > 1e-12 {
                out.push(m);
            }
        }
    }
    out
}

/// The nearest member, compared with brute force; members within a few ulps
/// of each other are ties (the lookup rescales `d`, which moves the last bit).
fn assert_nearest(set: &DirectionSet, d: DVec3) {
    let fast = set.nearest(d);
    let brute = brute_nearest(set, d);
    let d = d.normalize();
    let (cf, cb) = (
        d.dot(set.direction(fast)).abs(),
        d.dot(set.direction(brute)).abs(),
    );
    assert!(
        fast == brute || (cf - cb).abs() <= 4.0 * f64::EPSILON,
        "r={} d={d}: nearest {fast} (cos {cf}) but brute force {brute} (cos {cb})",
        set.resolution()
    );
}

#[test]
fn nearest_equals_brute_force() {
    for r in RESOLUTIONS {
        let set = DirectionSet::new(r).unwrap();
        for d in random_directions(20_000, u64::from(r)) {
            assert_nearest(&set, d);
        }
        for d in boundary_directions(&set) {
            assert_nearest(&set, d);
        }
    }
}

/// Lines mapped together are mapped as each alone, bit for bit: random
/// lines at every scale (the lane pass scales them as `nearest` does), cell
/// boundaries, and what a lane without a segment asks.
#[test]
fn nearest_lanes_equal_nearest() {
    for r in RESOLUTIONS {
        let set = DirectionSet::new(r).unwrap();
        let scales = [1.0, 1e-300, 1e300, 3.7e-5];
        let lines: Vec<DVec3> = random_directions(4_000, u64::from(r) + 100)
            .into_iter()
            .zip(scales.iter().cycle())
            .map(|(d, &scale)| d * scale)
            .chain(boundary_directions(&set))
            .chain([DVec3::X, -DVec3::Y, DVec3::new(0.0, 0.0, -5e-324)])
            .collect();
        for lane in lines.chunks_exact(LANES) {
            let lane: &[DVec3; LANES] = lane.try_into().unwrap();
            let alone = lane.map(|d| set.nearest(d));
            assert_eq!(set.nearest_lanes(lane), alone, "r={r} {lane:?}");
        }
    }
}

#[test]
fn antipodal_directions_share_an_entry() {
    let set = DirectionSet::new(8).unwrap();
    for d in random_directions(10_000, 7)
        .into_iter()
        .chain(boundary_directions(&set))
    {
        assert_eq!(set.nearest(d), set.nearest(-d), "{d}");
        assert_eq!(set.interpolate(d), set.interpolate(-d), "{d}");
    }
}

#[test]
fn interpolation_weights_are_a_partition_of_unity() {
    for r in RESOLUTIONS {
        let set = DirectionSet::new(r).unwrap();
        for d in random_directions(5_000, 11)
            .into_iter()
            .chain(boundary_directions(&set))
        {
            let weights = set.interpolate(d);
            assert!(
                weights.iter().all(|&(k, w)| w >= 0.0 && k < set.len()),
                "{d}: {weights:?}"
            );
            let sum: f64 = weights.iter().map(|&(_, w)| w).sum();
            assert!((sum - 1.0).abs() < 1e-12, "{d}: weights sum to {sum}");
            // The heaviest member is close: within two cells' worth of angle.
            let (k, _) = weights
                .iter()
                .copied()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(line_angle(d.normalize(), set.direction(k)) <= 3.0 * set.worst_angle());
        }
    }
}

#[test]
fn worst_angle_matches_a_brute_force_estimate() {
    for r in [2, 4, 8] {
        let set = DirectionSet::new(r).unwrap();
        let sampled = random_directions(200_000, 3)
            .into_iter()
            .map(|d| line_angle(d, set.direction(brute_nearest(&set, d))))
            .fold(0.0, f64::max);
        let reported = set.worst_angle();
        assert!(
            sampled <= reported * 1.000_001,
            "r={r}: sampled {sampled} > reported {reported}"
        );
        assert!(
            sampled >= reported * 0.9,
            "r={r}: reported {reported} far above sampled {sampled}"
        );
    }
}

#[test]
fn worst_angle_shrinks_with_resolution() {
    let angles: Vec<f64> = [4, 8, 16, 32]
        .map(|r| DirectionSet::new(r).unwrap().worst_angle())
        .to_vec();
    for pair in angles.windows(2) {
        let ratio = pair[0] / pair[1];
        assert!(
            (1.8..2.2).contains(&ratio),
            "halving the cell should halve the angle: {angles:?}"
        );
    }
}
