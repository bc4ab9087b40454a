//! The exact reference: an obvhs compressed wide BVH over the scene's triangles.
//!
//! A segment p0 → p1 is occluded when a triangle meets it at a parameter
//! t ∈ [ε, 1 − ε] with ε = [`ENDPOINT_TRIM`]: both ends are trimmed by the
//! same small fraction of the segment's length, so a segment that starts or
//! ends on a surface (a shadow ray) is not blocked by that surface's own f32
//! rounding. Every caller — tests, `qvis stats`, benchmarks — uses this one
//! rule; it is the ground truth that every accuracy figure is measured against.

use std::time::Duration;

use glam::{DVec3, Vec3A};
use obvhs::ray::{Ray, RayHit};
use obvhs::{BvhBuildParams, cwbvh::CwBvh, cwbvh::builder::build_cwbvh_from_tris};

use crate::query::{Answer, Answerer, LocalSegment};
use crate::scene::Scene;

/// Fraction of a segment's length trimmed from each end before intersecting.
pub const ENDPOINT_TRIM: f64 = 1e-4;

/// An any-hit BVH ray caster over a scene's local triangles.
pub struct Reference {
    bvh: CwBvh,
    /// Triangles in the BVH's primitive order, so leaves read them in sequence.
    triangles: Vec<obvhs::triangle::Triangle>,
}

impl Reference {
    /// Build the BVH (obvhs's medium preset, parallel).
    pub fn new(scene: &Scene) -> Self {
        let triangles: Vec<obvhs::triangle::Triangle> = scene
            .triangles
            .iter()
            .map(|t| obvhs::triangle::Triangle {
                v0: t[0].into(),
                v1: t[1].into(),
                v2: t[2].into(),
            })
            .collect();
        let bvh = build_cwbvh_from_tris(
            &triangles,
            BvhBuildParams::medium_build(),
            &mut Duration::default(),
        );
        let triangles = bvh
            .primitive_indices
            .iter()
            .map(|&i| triangles[i as usize])
            .collect();
        Self { bvh, triangles }
    }

    /// Bytes of the BVH and its triangles.
    pub fn size_bytes(&self) -> usize {
        size_of_val(self.bvh.nodes.as_slice())
            + size_of_val(self.bvh.primitive_indices.as_slice())
            + size_of_val(self.triangles.as_slice())
    }

    /// The nearest hit along a local ray from `origin` in unit `direction`:
    /// its distance and the unit normal of the triangle hit (for renderers
    /// that need primary hits beside their visibility queries).
    pub fn closest_hit(&self, origin: DVec3, direction: DVec3) -> Option<(f64, DVec3)> {
        let ray = Ray::new(
            Vec3A::from(origin.as_vec3()),
            Vec3A::from(direction.as_vec3() + 0.0),
            0.0,
            f32::INFINITY,
        );
        let mut hit = RayHit::none();
        self.bvh
            .ray_traverse(ray, &mut hit, |ray, id| self.triangles[id].intersect(ray));
        let triangle = self.triangles.get(hit.primitive_id as usize)?;
        Some((
            f64::from(hit.t),
            triangle.compute_normal().as_dvec3().normalize(),
        ))
    }

    /// Is the segment between local points `p0` and `p1` occluded?
    pub fn occluded(&self, p0: DVec3, p1: DVec3) -> bool {
        self.occluded_span(p0, p1, ENDPOINT_TRIM, 1.0 - ENDPOINT_TRIM)
    }

    /// Does a triangle meet `p0 + (p1 − p0)·t` at some t in [t0, t1]? Cast
    /// from `p0` along the same ray as [`occluded`](Self::occluded), so
    /// that spans covering [ε, 1 − ε] answer as the whole segment does.
    pub fn occluded_span(&self, p0: DVec3, p1: DVec3, t0: f64, t1: f64) -> bool {
        let delta = p1 - p0;
        let length = delta.length();
        if length == 0.0 || self.triangles.is_empty() || t0 > t1 {
            return false;
        }
        // + 0.0 turns −0.0 (also what a tiny f64 rounds to) into +0.0: obvhs
        // sorts octants by `< 0.0` but inverts by sign bit, and misses on a mix.
        let direction = Vec3A::from((delta / length).as_vec3() + 0.0);
        let ray = Ray::new(
            Vec3A::from(p0.as_vec3()),
            direction,
            (length * t0) as f32,
            (length * t1) as f32,
        );
        !self
            .bvh
            .ray_traverse_miss(ray, |ray, id| self.triangles[id].intersect(ray))
    }
}

/// The exact answers: all or nothing, never graded.
impl Answerer for Reference {
    fn answer(&self, segment: &LocalSegment) -> Answer {
        Answer::all_or_nothing(self.occluded(segment.p0, segment.p1))
    }
}
