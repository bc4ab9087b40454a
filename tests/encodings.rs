//! The encodings against the dense bits they encode.

mod common;
use common::scenes::sample;

use proptest::prelude::*;
use qvis::direction::DirectionSet;
use qvis::encoding::depth_tree::pull;
use qvis::encoding::quadtree::QuadForestBuilder;
use qvis::encoding::{Columns, EncodingKind, FrameColumns, RUNS_WITHIN};
use qvis::frame::FrameParams;
use qvis::query::{Answerer, DirectionMode, Index, QueryOptions, Variant};
use qvis::slice::Occupancy;
use qvis::workload;

/// A 1 × 1 grid holding one column.
fn column_grid(bits: &[bool]) -> Occupancy {
    let mut grid = Occupancy::new(1, 1, bits.len() as u32);
    for (s, _) in bits.iter().enumerate().filter(|(_, b)| **b) {
        grid.set(0, 0, s as u32);
    }
    grid
}

/// Columns of d = 2^m − 1 slices, m = 1..=9, of varied density and shape.
fn column() -> impl Strategy<Value = Vec<bool>> {
    (1u32..=9, 0.0f64..1.0, 0u8..6).prop_flat_map(|(m, density, shape)| {
        let d = (1usize << m) - 1;
        prop::collection::vec(prop::bool::weighted(density), d).prop_map(move |mut bits| {
            match shape {
                0 => bits.fill(false),
                1 => bits.fill(true),
                2 => bits
                    .iter_mut()
                    .enumerate()
                    .for_each(|(s, b)| *b = s % 2 == 0),
                3 => {
                    bits.fill(false);
                    bits[0] = true;
                    bits[d - 1] = true;
                }
                _ => {}
            }
            bits
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn every_encoding_agrees_with_a_linear_scan(bits in column()) {
        let grid = column_grid(&bits);
        let d = bits.len() as u32;
        let encodings = EncodingKind::ALL.map(|k| FrameColumns::build(k, &grid));
        // Every pair for short columns; a stride for long ones keeps the case fast.
        let stride = (d / 64).max(1) as usize;
        for s1 in (0..d).step_by(stride) {
            for s2 in s1..d {
                let scan = bits[s1 as usize..=s2 as usize].iter().any(|&b| b);
                for e in &encodings {
                    prop_assert_eq!(e.occluded(0, 0, s1, s2), scan, "{:?} d={} [{}, {}]", e.kind(), d, s1, s2);
                }
            }
        }
    }

    /// Every encoding's occupied runs within a range of slices are those of
    /// a scan, clipped to the range, or `None` past `RUNS_WITHIN` runs.
    #[test]
    fn every_encoding_finds_the_runs_a_scan_finds(bits in column()) {
        let grid = column_grid(&bits);
        let d = bits.len() as u32;
        let encodings = EncodingKind::ALL.map(|k| FrameColumns::build(k, &grid));
        let stride = (d / 32).max(1) as usize;
        for s1 in (0..d).step_by(stride) {
            for s2 in (s1..d).step_by(stride) {
                let mut runs: Vec<[u32; 2]> = Vec::new();
                for s in (s1..=s2).filter(|&s| bits[s as usize]) {
                    match runs.last_mut() {
                        Some(run) if run[1] + 1 == s => run[1] = s,
                        _ => runs.push([s, s]),
                    }
                }
                let scan = (runs.len() <= RUNS_WITHIN).then_some(runs);
                for e in &encodings {
                    let found = e.runs_within(0, 0, s1, s2).map(|r| r.as_slice().to_vec());
                    prop_assert_eq!(&found, &scan, "{:?} d={} [{}, {}]", e.kind(), d, s1, s2);
                }
            }
        }
        // Outside the frame: no runs.
        for e in &encodings {
            prop_assert_eq!(e.runs_within(1, 0, 0, d - 1).map(|r| r.len()), Some(0));
        }
    }

    /// After the pull, v(x) = min { p ∈ [x, hi(x)] occupied, not held by an
    /// ancestor }, and every occupied voxel is held exactly once.
    #[test]
    fn the_pull_invariant_holds(bits in column()) {
        let grid = column_grid(&bits);
        let d = bits.len() as u32;
        let mut values = vec![0u16; d as usize + 1];
        pull(grid.column(0, 0), d, &mut values);
        let occupied = |p: u32| bits[p as usize - 1];
        for x in 1..=d {
            let hi = x + (1 << x.trailing_zeros()) - 1;
            let held_above: Vec<u32> = ancestors(x, d).map(|a| u32::from(values[a as usize])).collect();
            let expected = (x..=hi).find(|&p| occupied(p) && !held_above.contains(&p)).unwrap_or(0);
            prop_assert_eq!(u32::from(values[x as usize]), expected, "node {} of d={}", x, d);
        }
        let mut held: Vec<u32> = values.iter().filter(|&&v| v != 0).map(|&v| u32::from(v)).collect();
        held.sort_unstable();
        let all: Vec<u32> = (1..=d).filter(|&p| occupied(p)).collect();
        prop_assert_eq!(held, all);
    }

    #[test]
    fn quadtree_round_trip(nu in 1u32..40, nv in 1u32..40, kind in 0u8..4, seed in any::<u64>()) {
        let mut state = seed | 1;
        let mut next = move || { state ^= state << 13; state ^= state >> 7; state ^= state << 17; state };
        let images: Vec<Vec<u16>> = (0..3).map(|_| {
            (0..nu * nv).map(|p| {
                let (i, j) = (p % nu, p / nu);
                match kind {
                    0 => 0,
                    1 => next() as u16,
                    2 => if i < nu / 2 && j >= nv / 3 { 9 } else { 0 },
                    _ => if next() % 10 == 0 { (i / 4 + j / 4) as u16 } else { ((i / 8) * 3) as u16 },
                }
            }).collect()
        }).collect();
        let mut builder = QuadForestBuilder::new(nu, nv);
        images.iter().for_each(|img| builder.push(img));
        let forest = builder.finish();
        prop_assert!(forest.validate().is_ok());
        for (k, img) in images.iter().enumerate() {
            for p in 0..nu * nv {
                prop_assert_eq!(forest.get(k, p % nu, p / nu), img[p as usize]);
            }
        }
    }
}

/// Ancestors of in-order node x in a tree over 1..=d.
fn ancestors(x: u32, d: u32) -> impl Iterator<Item = u32> {
    let root = d.div_ceil(2);
    let mut node = root;
    std::iter::from_fn(move || {
        if node == x {
            return None;
        }
        let current = node;
        let half = (1u32 << node.trailing_zeros()) / 2;
        node = if x < node { node - half } else { node + half };
        Some(current)
    })
}

#[test]
fn out_of_range_queries_never_panic() {
    let mut grid = Occupancy::new(3, 2, 7);
    grid.set(2, 1, 6);
    for kind in EncodingKind::ALL {
        let e = FrameColumns::build(kind, &grid);
        assert!(
            e.occluded(2, 1, 0, 100),
            "{kind:?}: s2 clamps to the last slice"
        );
        assert!(e.occluded(2, 1, 6, 6));
        for (i, j, s1, s2) in [
            (3, 0, 0, 6),
            (0, 2, 0, 6),
            (u32::MAX, u32::MAX, 0, 6),
            (2, 1, 7, 9),
            (2, 1, 6, 5),
            (2, 1, u32::MAX, u32::MAX),
        ] {
            assert!(
                !e.occluded(i, j, s1, s2),
                "{kind:?} ({i}, {j}, {s1}, {s2}) is free"
            );
        }
    }
}

#[test]
fn encodings_answer_like_the_dense_grid_on_sample_scenes() {
    for name in ["pinetree", "5trees", "thin_walls"] {
        let scene = sample(name);
        let dense = Index::build(
            &scene,
            DirectionSet::new(4).unwrap(),
            FrameParams::default(),
        );
        let segments = workload::uniform_in_box(&scene.local_bounds, 100_000, 21);
        for variant in [Variant::Midpoint, Variant::Traced] {
            let options = QueryOptions {
                variant,
                ..QueryOptions::default()
            };
            let nearest = DirectionMode::Nearest;
            let expected = dense
                .answerer(options, nearest)
                .answer_batch(&segments)
                .occluded;
            for kind in EncodingKind::ALL {
                let encoded = dense.map_columns(|grid| FrameColumns::build(kind, grid));
                let got = encoded
                    .answerer(options, nearest)
                    .answer_batch(&segments)
                    .occluded;
                let differ = got.iter().zip(&expected).filter(|(a, b)| a != b).count();
                assert_eq!(
                    differ, 0,
                    "{name} {variant:?} {kind:?}: {differ} answers differ from the dense grid"
                );
            }
        }
    }
}
