//! Separating-axis triangle–box overlap (Akenine-Möller, 2001), in f64.
//!
//! The slicer does not call this per voxel (it clips per column instead,
//! which is far cheaper for large triangles); it is the independent
//! definition that the slicer's output is tested against.

use glam::DVec3;

/// Does the triangle meet the closed axis-aligned box `[lo, hi]`? Touching counts.
pub fn triangle_meets_box(tri: &[DVec3; 3], lo: DVec3, hi: DVec3) -> bool {
    let centre = (lo + hi) * 0.5;
    let half = (hi - lo) * 0.5;
    let v = tri.map(|p| p - centre);
    let edges = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
    let normal = edges[0].cross(edges[1]);
    let box_axes = [DVec3::X, DVec3::Y, DVec3::Z];
    let cross_axes = box_axes
        .iter()
        .flat_map(|a| edges.iter().map(move |e| a.cross(*e)));
    box_axes
        .into_iter()
        .chain(std::iter::once(normal))
        .chain(cross_axes)
        .all(|axis| !separates(axis, &v, half))
}

/// Is `axis` a separating axis of the centred box of half-size `half` and the triangle `v`?
fn separates(axis: DVec3, v: &[DVec3; 3], half: DVec3) -> bool {
    let p = v.map(|x| x.dot(axis));
    let radius = half.dot(axis.abs());
    p.iter().copied().fold(f64::INFINITY, f64::min) > radius
        || p.iter().copied().fold(f64::NEG_INFINITY, f64::max) < -radius
}
