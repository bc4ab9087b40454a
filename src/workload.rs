//! Segment workloads for measurements and tests, deterministic per seed.

use glam::DVec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use crate::query::LocalSegment;
use crate::query::pencil::{PencilQuery, shape::Shape};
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

/// A parallelogram light `corner + s·edges[0] + t·edges[1]`, s, t ∈ [0, 1],
/// in the scene's local coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AreaLight {
    /// One corner.
    pub corner: DVec3,
    /// The two edges from it.
    pub edges: [DVec3; 2],
}

impl AreaLight {
    /// The light of the pencil tests, for a y-up scene: half the box's width
    /// and depth, centred over it, 20% of its height above its top (at least
    /// 5% of the diagonal, so a flat scene still gets a light off its plane).
    /// Its winding faces down, towards the scene.
    pub fn above(bounds: &Bounds) -> Self {
        let size = bounds.size();
        let c = bounds.centre();
        let top = bounds.max.y + (0.2 * size.y).max(0.05 * bounds.diagonal());
        Self {
            corner: DVec3::new(c.x - size.x / 4.0, top, c.z - size.z / 4.0),
            edges: [
                DVec3::new(size.x / 2.0, 0.0, 0.0),
                DVec3::new(0.0, 0.0, size.z / 2.0),
            ],
        }
    }

    /// A light inside the scene, for a y-up scene: a quarter of the box's
    /// width and depth, centred over it at 80% of its height, facing down —
    /// above the floor of a room, under its ceiling.
    pub fn overhead(bounds: &Bounds) -> Self {
        let size = bounds.size();
        let c = bounds.centre();
        Self {
            corner: DVec3::new(
                c.x - size.x / 8.0,
                bounds.min.y + 0.8 * size.y,
                c.z - size.z / 8.0,
            ),
            edges: [
                DVec3::new(size.x / 4.0, 0.0, 0.0),
                DVec3::new(0.0, 0.0, size.z / 4.0),
            ],
        }
    }

    /// The light as a pencil end, in world coordinates (`origin`: the
    /// scene's local zero).
    pub fn shape(&self, origin: DVec3) -> Shape {
        Shape::Parallelogram {
            corner: (self.corner + origin).to_array(),
            edges: self.edges.map(|e| e.to_array()),
        }
    }

    /// The point at unit-square coordinates `u` (uniform by area).
    pub fn point(&self, u: [f64; 2]) -> DVec3 {
        self.corner + self.edges[0] * u[0] + self.edges[1] * u[1]
    }

    /// The light's centre.
    pub fn centre(&self) -> DVec3 {
        self.point([0.5, 0.5])
    }
}

/// Points uniform by area on a scene's triangles, each with its triangle's
/// unit normal (from the winding: glTF's front face is counter-clockwise).
pub struct SurfaceSampler<'a> {
    triangles: &'a [crate::scene::Triangle],
    /// Cumulative area share of the triangles, ending at 1.
    cdf: Vec<f64>,
}

impl<'a> SurfaceSampler<'a> {
    /// `None` when the triangles have no area at all.
    pub fn new(triangles: &'a [crate::scene::Triangle]) -> Option<Self> {
        let areas: Vec<f64> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|p| p.as_dvec3());
                0.5 * (b - a).cross(c - a).length()
            })
            .collect();
        let total: f64 = areas.iter().sum();
        if !(total > 0.0 && total.is_finite()) {
            return None;
        }
        let mut acc = 0.0;
        let cdf = areas
            .iter()
            .map(|a| {
                acc += a / total;
                acc
            })
            .collect();
        Some(Self { triangles, cdf })
    }

    /// The point and unit normal at uniform numbers `u` ∈ [0, 1)³: `u[0]`
    /// picks the triangle by area, `u[1]`, `u[2]` the point in it.
    pub fn sample(&self, u: [f64; 3]) -> (DVec3, DVec3) {
        let k = self
            .cdf
            .partition_point(|&c| c <= u[0])
            .min(self.cdf.len() - 1);
        let [a, b, c] = self.triangles[k].map(|p| p.as_dvec3());
        let s = u[1].sqrt();
        let point = a * (1.0 - s) + b * (s * (1.0 - u[2])) + c * (s * u[2]);
        (point, (b - a).cross(c - a).normalize())
    }
}

/// `n` points on the scene's surfaces that face the light (normal towards
/// its centre), with their normals: the receivers of shadow rays and of
/// point → light pencils. Points stay on the surface; the endpoint tolerance
/// (and the reference's endpoint trim) keep a surface from shadowing itself.
/// Fewer than `n` when few surfaces face the light (at most 64 n draws).
pub fn lit_surface_points(
    triangles: &[crate::scene::Triangle],
    light: &AreaLight,
    n: usize,
    seed: u64,
) -> Vec<(DVec3, DVec3)> {
    let Some(sampler) = SurfaceSampler::new(triangles) else {
        return Vec::new();
    };
    let mut rng = Pcg64::seed_from_u64(seed);
    let target = light.centre();
    (0..64 * n)
        .map(|_| sampler.sample([rng.random(), rng.random(), rng.random()]))
        .filter(|(p, normal)| normal.dot(target - *p) > 0.0)
        .take(n)
        .collect()
}

/// What a generated pencil joins to its light.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum PencilEnds {
    /// A lit surface point with its normal.
    Point,
    /// A disk on a lit surface (radius 1% of the scene's diagonal), facing
    /// the light.
    Area,
}

/// Pencils from `n` lit surface points ([`lit_surface_points`]) to `light`,
/// `samples` segments each, seed k for the k-th: the receivers of
/// [`PencilEnds`], in world coordinates (`origin`: the scene's local zero).
pub fn pencils(
    scene: &crate::scene::Scene,
    light: &AreaLight,
    ends: PencilEnds,
    n: usize,
    samples: u32,
    seed: u64,
) -> Vec<PencilQuery> {
    let origin = scene.origin;
    let radius = 0.01 * scene.local_bounds.diagonal();
    lit_surface_points(&scene.triangles, light, n, seed)
        .into_iter()
        .enumerate()
        .map(|(k, (position, normal))| {
            let (centre, normal) = ((position + origin).to_array(), normal.to_array());
            let from = match ends {
                PencilEnds::Point => Shape::Point {
                    position: centre,
                    normal: Some(normal),
                },
                PencilEnds::Area => Shape::Disk {
                    centre,
                    normal,
                    radius,
                },
            };
            PencilQuery {
                from,
                to: light.shape(origin),
                samples: Some(samples),
                tolerance: None,
                max_samples: None,
                seed: k as u32,
                directions: Default::default(),
                variant: None,
                method: None,
                mode: None,
            }
        })
        .collect()
}

/// Shadow rays: from `n` lit surface points ([`lit_surface_points`]) to
/// points uniform on the area light.
pub fn shadow(
    triangles: &[crate::scene::Triangle],
    light: &AreaLight,
    n: usize,
    seed: u64,
) -> Vec<LocalSegment> {
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x5AD0_5AD0);
    lit_surface_points(triangles, light, n, seed)
        .into_iter()
        .map(|(p0, _)| LocalSegment {
            p0,
            p1: light.point([rng.random(), rng.random()]),
        })
        .collect()
}

/// Ambient-occlusion rays: `n` short segments (5% of the bounds' diagonal)
/// from surface points uniform by area, uniform over the hemisphere around
/// the surface's normal.
pub fn ambient_occlusion(
    triangles: &[crate::scene::Triangle],
    bounds: &Bounds,
    n: usize,
    seed: u64,
) -> Vec<LocalSegment> {
    let Some(sampler) = SurfaceSampler::new(triangles) else {
        return Vec::new();
    };
    let length = 0.05 * bounds.diagonal();
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let (p0, normal) = sampler.sample([rng.random(), rng.random(), rng.random()]);
            let d = unit_sphere([rng.random(), rng.random()]);
            let d = if d.dot(normal) < 0.0 { -d } else { d };
            LocalSegment {
                p0,
                p1: p0 + d * length,
            }
        })
        .collect()
}

/// Long segments across the whole scene: the ends on opposite faces of the
/// bounds enlarged by 10% (axis uniform, each end uniform on its face).
pub fn long_across(bounds: &Bounds, n: usize, seed: u64) -> Vec<LocalSegment> {
    let area = bounds.scaled(1.1);
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let axis = rng.random_range(0..3usize);
            let mut end = |side: f64| {
                let t = DVec3::new(rng.random(), rng.random(), rng.random());
                let mut p = area.min + area.size() * t;
                p[axis] = area.min[axis] + area.size()[axis] * side;
                p
            };
            LocalSegment {
                p0: end(0.0),
                p1: end(1.0),
            }
        })
        .collect()
}

/// The unit vector at uniform numbers `u` ∈ [0, 1)² (uniform on the sphere).
fn unit_sphere(u: [f64; 2]) -> DVec3 {
    let z = 1.0 - 2.0 * u[0];
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = std::f64::consts::TAU * u[1];
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// `n` column queries `(i, j, s1, s2)` of a frame: a uniform pixel and a
/// uniform slice range — the paper's random parallel rays.
pub fn column_queries(
    frame: &crate::frame::Frame,
    n: usize,
    seed: u64,
) -> Vec<(u32, u32, u32, u32)> {
    let mut rng = Pcg64::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let (a, b) = (
                rng.random_range(0..frame.slices),
                rng.random_range(0..frame.slices),
            );
            (
                rng.random_range(0..frame.nu),
                rng.random_range(0..frame.nv),
                a.min(b),
                a.max(b),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{LoadStats, Scene, samples};

    fn scene(name: &str) -> Scene {
        let world: Vec<[DVec3; 3]> = samples::sample_triangles(name)
            .unwrap()
            .iter()
            .map(|t| t.map(|p| p.as_dvec3()))
            .collect();
        Scene::from_world(name, &world, LoadStats::default())
    }

    #[test]
    fn shadow_rays_leave_lit_surfaces_for_the_light() {
        let scene = scene("ground_box");
        let light = AreaLight::above(&scene.local_bounds);
        let rays = shadow(&scene.triangles, &light, 500, 3);
        assert_eq!(rays.len(), 500);
        assert_eq!(
            rays,
            shadow(&scene.triangles, &light, 500, 3),
            "deterministic"
        );
        let on_light = |p: DVec3| {
            let d = p - light.corner;
            let (a, b) = (light.edges[0], light.edges[1]);
            let (s, t) = (d.dot(a) / a.length_squared(), d.dot(b) / b.length_squared());
            (-1e-9..=1.0 + 1e-9).contains(&s) && (-1e-9..=1.0 + 1e-9).contains(&t)
        };
        for r in &rays {
            assert!(on_light(r.p1), "{r:?} does not end on the light");
            assert!(r.p0.y < light.corner.y, "{r:?} starts above the light");
        }
    }

    #[test]
    fn ambient_rays_are_short_and_leave_the_front_side() {
        let scene = scene("closed_box");
        let bounds = scene.local_bounds;
        let rays = ambient_occlusion(&scene.triangles, &bounds, 1000, 5);
        let length = 0.05 * bounds.diagonal();
        for r in &rays {
            assert!(((r.p1 - r.p0).length() - length).abs() < 1e-9);
            // The box's faces wind outward, so every ray leaves the box.
            let inside = |p: DVec3| p.abs().max_element() < 1.0 - 1e-9;
            assert!(!inside(r.p1), "{r:?} points into the box");
        }
    }

    #[test]
    fn long_segments_join_opposite_faces() {
        let scene = scene("5trees");
        let area = scene.local_bounds.scaled(1.1);
        for s in long_across(&scene.local_bounds, 300, 9) {
            let on =
                |p: DVec3, side: DVec3| (0..3).filter(|&a| (p[a] - side[a]).abs() < 1e-9).count();
            let axis = (0..3).find(|&a| {
                (s.p0[a] - area.min[a]).abs() < 1e-9 && (s.p1[a] - area.max[a]).abs() < 1e-9
            });
            assert!(axis.is_some(), "{s:?}");
            assert!(on(s.p0, area.min) >= 1 && on(s.p1, area.max) >= 1);
        }
    }
}
