//! Scenes made from triangles in the tests, and segments in their frame.
#![allow(dead_code)] // each test binary uses a different part

use glam::{DVec3, Vec3};
use qvis::query::{LocalSegment, Segment};
use qvis::scene::{LoadStats, Scene};

/// A scene of world-space triangles.
pub fn scene_of(triangles: &[[Vec3; 3]]) -> Scene {
    scene_moved(triangles, 0.0, 1.0)
}

/// A scene of the triangles scaled by `scale`, then moved by `offset` on every axis.
pub fn scene_moved(triangles: &[[Vec3; 3]], offset: f32, scale: f32) -> Scene {
    let world: Vec<[DVec3; 3]> = triangles
        .iter()
        .map(|t| t.map(|p| (p * scale + Vec3::splat(offset)).as_dvec3()))
        .collect();
    Scene::from_world("test", &world, LoadStats::default())
}

/// The segment p0 → p1 (world space) in the scene's local coordinates.
pub fn local(scene: &Scene, p0: Vec3, p1: Vec3) -> LocalSegment {
    Segment::new(p0, p1).to_local(scene.origin).unwrap()
}
