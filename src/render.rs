//! Preview images of visibility: a pinhole camera's primary hits, then for
//! each hit a bundle of visibility segments — ambient-occlusion rays over its
//! hemisphere, or shadow rays to a quad light — answered by any
//! [`Answerer`]. The discretization and the exact reference answer the same
//! segments, so their images differ by the discretization's error alone.
//!
//! Primary hits come from the exact reference's closest-hit caster (a preview
//! needs surface points; qvis answers visibility, not hits). Everything here
//! is in a scene's local coordinates, those of its [`Reference`] and
//! [`Index`](crate::Index): callers subtract the scene's origin. Used by the
//! server's render endpoint and by the `render` example.

use glam::DVec3;
use rayon::prelude::*;

use crate::query::pencil::form_factor::point_to_polygon;
use crate::query::{Answers, Checkpoint, LocalSegment};
use crate::reference::Reference;

/// A pinhole camera, y up.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    /// Where it looks from.
    pub eye: DVec3,
    forward: DVec3,
    right: DVec3,
    up: DVec3,
    /// tan(vertical field of view / 2).
    tan_half: f64,
    /// Width over height.
    aspect: f64,
}

impl Camera {
    /// Looking from `eye` at `target` with a vertical field of view of
    /// `fov_degrees`; straight up or down, the image's right is +x. `None`
    /// when the two points are the same (there is no direction between them).
    pub fn looking_at(eye: DVec3, target: DVec3, fov_degrees: f64, aspect: f64) -> Option<Self> {
        let forward = crate::direction::unit(target - eye)?;
        let right = forward.cross(DVec3::Y).try_normalize().unwrap_or(DVec3::X);
        Some(Self {
            eye,
            forward,
            right,
            up: right.cross(forward),
            tan_half: (fov_degrees.to_radians() / 2.0).tan(),
            aspect,
        })
    }

    /// The unit direction through the centre of pixel (x, y), y down.
    pub fn direction(&self, x: u32, y: u32, width: u32, height: u32) -> DVec3 {
        let u = (2.0 * (f64::from(x) + 0.5) / f64::from(width) - 1.0) * self.tan_half * self.aspect;
        let v = (1.0 - 2.0 * (f64::from(y) + 0.5) / f64::from(height)) * self.tan_half;
        (self.forward + self.right * u + self.up * v).normalize()
    }
}

/// A primary hit: where the pixel's ray meets the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// The point hit.
    pub position: DVec3,
    /// The unit normal of the triangle hit, turned to face the camera.
    pub normal: DVec3,
}

/// Each pixel's primary hit (row by row, y down), `None` where the ray
/// misses; in parallel rows that each pass `checkpoint` first.
pub fn primary_hits_until<K: Checkpoint>(
    reference: &Reference,
    camera: &Camera,
    (width, height): (u32, u32),
    checkpoint: &K,
) -> Result<Vec<Option<Hit>>, K::Stopped> {
    let rows: Vec<Vec<Option<Hit>>> = (0..height)
        .into_par_iter()
        .map(|y| {
            checkpoint.check()?;
            Ok((0..width)
                .map(|x| {
                    let direction = camera.direction(x, y, width, height);
                    let (t, normal) = reference.closest_hit(camera.eye, direction)?;
                    Some(Hit {
                        position: camera.eye + direction * t,
                        normal: if normal.dot(direction) > 0.0 {
                            -normal
                        } else {
                            normal
                        },
                    })
                })
                .collect())
        })
        .collect::<Result<_, _>>()?;
    Ok(rows.into_iter().flatten().collect())
}

/// What lights the hits, in local coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Lighting {
    /// Cosine-weighted rays of length `radius` over each hit's hemisphere:
    /// the share that escapes is the hit's ambient occlusion.
    AmbientOcclusion {
        /// Length of every ray.
        radius: f64,
    },
    /// A parallelogram light, `corner` + s · `edges[0]` + t · `edges[1]`:
    /// rays to points spread over it; the share that arrives is the hit's
    /// visibility of the light (its soft shadow).
    QuadLight {
        /// One corner.
        corner: DVec3,
        /// The two edges from that corner.
        edges: [DVec3; 2],
    },
}

impl Lighting {
    /// The light's outline (corners in order), for its form factor.
    fn polygon(corner: DVec3, [a, b]: [DVec3; 2]) -> [DVec3; 4] {
        [corner, corner + a, corner + a + b, corner + b]
    }

    /// The unoccluded light a hit receives: 1 for ambient occlusion, the
    /// point-to-polygon form factor for a quad light (0 facing away).
    fn unoccluded(&self, hit: &Hit) -> f64 {
        match *self {
            Self::AmbientOcclusion { .. } => 1.0,
            Self::QuadLight { corner, edges } => {
                point_to_polygon(hit.position, hit.normal, &Self::polygon(corner, edges))
            }
        }
    }

    /// Segment j of a hit's bundle, from its lifted start, for the 2D sample `u`.
    fn segment(&self, start: DVec3, normal: DVec3, u: [f64; 2]) -> LocalSegment {
        let end = match *self {
            Self::AmbientOcclusion { radius } => {
                let (t, b) = normal.any_orthonormal_pair();
                let (r, phi) = (u[0].sqrt(), std::f64::consts::TAU * u[1]);
                let z = (1.0 - u[0]).max(0.0).sqrt();
                start + (t * (r * phi.cos()) + b * (r * phi.sin()) + normal * z) * radius
            }
            Self::QuadLight { corner, edges } => corner + edges[0] * u[0] + edges[1] * u[1],
        };
        LocalSegment { p0: start, p1: end }
    }
}

/// The visibility segments of every pixel that receives light: `samples`
/// per pixel, bundle after bundle in pixel order, drawn from an
/// Owen-scrambled Sobol sequence seeded by the pixel (so every answerer is
/// asked the same segments).
pub struct Probes {
    /// The segments, `samples` per lit pixel.
    pub segments: Vec<LocalSegment>,
    /// The pixel of each bundle.
    pixels: Vec<usize>,
    samples: usize,
    /// The unoccluded light of every pixel (0 for misses).
    unoccluded: Vec<f64>,
}

impl Probes {
    /// The bundles of `hits` under `lighting`; each segment starts `lift`
    /// above its surface, clear of the hit position's rounding.
    pub fn new(hits: &[Option<Hit>], lighting: &Lighting, samples: u32, lift: f64) -> Self {
        let unoccluded: Vec<f64> = hits
            .iter()
            .map(|h| h.as_ref().map_or(0.0, |h| lighting.unoccluded(h)))
            .collect();
        let lit: Vec<(usize, Hit)> = hits
            .iter()
            .enumerate()
            .filter_map(|(k, h)| h.filter(|_| unoccluded[k] > 0.0).map(|h| (k, h)))
            .collect();
        let segments = lit
            .par_iter()
            .flat_map_iter(|&(k, hit)| {
                let start = hit.position + hit.normal * lift;
                (0..samples).map(move |j| {
                    let [a, b, ..] = sobol_burley::sample_4d(j, 0, k as u32).map(f64::from);
                    lighting.segment(start, hit.normal, [a, b])
                })
            })
            .collect();
        Self {
            segments,
            pixels: lit.into_iter().map(|(k, _)| k).collect(),
            samples: samples as usize,
            unoccluded,
        }
    }

    /// Pixels that receive light (have a bundle).
    pub fn lit(&self) -> usize {
        self.pixels.len()
    }

    /// Per pixel, the free share of its bundle given `answers` to
    /// [`segments`](Self::segments); 1 for pixels without one.
    pub fn visibility(&self, answers: &Answers) -> Vec<f64> {
        let mut visibility = vec![1.0; self.unoccluded.len()];
        for (&k, free) in self.pixels.iter().zip(self.free_shares(answers)) {
            visibility[k] = free;
        }
        visibility
    }

    /// The free share of each bundle.
    fn free_shares<'a>(&'a self, answers: &'a Answers) -> impl Iterator<Item = f64> + 'a {
        answers
            .occluded
            .chunks(self.samples.max(1))
            .map(|bundle| bundle.iter().filter(|&&o| !o).count() as f64 / bundle.len() as f64)
    }

    /// How `approximate` answers differ from `exact` on these segments.
    pub fn compare(&self, approximate: &Answers, exact: &Answers) -> Comparison {
        let count = |f: fn(bool, bool) -> bool| {
            let n = approximate
                .occluded
                .iter()
                .zip(&exact.occluded)
                .filter(|&(&a, &e)| f(a, e))
                .count();
            n as f64 / self.segments.len().max(1) as f64
        };
        let error: f64 = self
            .free_shares(approximate)
            .zip(self.free_shares(exact))
            .map(|(a, e)| (a - e).abs())
            .sum();
        Comparison {
            mean_error: error / self.lit().max(1) as f64,
            false_occluded: count(|a, e| a && !e),
            false_free: count(|a, e| !a && e),
        }
    }
}

/// How approximate answers differ from the exact ones on the same probes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    /// Mean absolute difference of the free share, over lit pixels.
    pub mean_error: f64,
    /// Share of segments called occluded that are free.
    pub false_occluded: f64,
    /// Share of segments called free that are occluded.
    pub false_free: f64,
}

/// Background of pixels whose ray misses the scene.
const SKY: [f64; 3] = [0.55, 0.70, 0.90];
/// Light every hit gets, beside what its probes answer.
const AMBIENT: f64 = 0.08;

/// Linear RGB per pixel: sky for misses, a grey surface lit by its
/// unoccluded light times its `visibility` (from [`Probes::visibility`]),
/// exposed so that the brightest unoccluded pixel is near white, with a
/// touch of the normal so that shapes read.
pub fn shade(hits: &[Option<Hit>], probes: &Probes, visibility: &[f64]) -> Vec<[f64; 3]> {
    let brightest = probes.unoccluded.iter().copied().fold(0.0, f64::max);
    let exposure = if brightest > 0.0 {
        0.85 / brightest
    } else {
        0.0
    };
    hits.iter()
        .zip(&probes.unoccluded)
        .zip(visibility)
        .map(|((hit, &unoccluded), &v)| match hit {
            None => SKY,
            Some(h) => {
                let tint = 0.9 + 0.1 * h.normal.y;
                [(AMBIENT + exposure * unoccluded * v) * tint; 3]
            }
        })
        .collect()
}

/// Per pixel, |a − b| × `gain` in colour: red where `a` is darker, cyan where brighter.
pub fn difference(a: &[f64], b: &[f64], gain: f64) -> Vec<[f64; 3]> {
    a.iter()
        .zip(b)
        .map(|(a, b)| {
            let d = (a - b) * gain;
            [(-d).max(0.0), d.max(0.0), d.max(0.0)]
        })
        .collect()
}

/// Linear RGB pixels, row by row, as an 8-bit sRGB-ish PNG (gamma 2.2);
/// fails when there are not `width × height` of them.
#[cfg(feature = "server")]
pub fn encode_png(width: u32, height: u32, pixels: &[[f64; 3]]) -> std::io::Result<Vec<u8>> {
    if pixels.len() as u64 != u64::from(width) * u64::from(height) {
        return Err(std::io::Error::other(format!(
            "{} pixels for {width} × {height}",
            pixels.len()
        )));
    }
    let bytes: Vec<u8> = pixels
        .iter()
        .flatten()
        .map(|c| (c.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8)
        .collect();
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .and_then(|mut writer| writer.write_image_data(&bytes))
        .map_err(std::io::Error::other)?;
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::query::Answerer;
    use crate::scene::{LoadStats, Scene};

    /// A ground quad at y = 0 and a roof quad at y = 1 over x, z ∈ [0, 1].
    fn roofed() -> Scene {
        let quad = |y: f64, lo: f64, hi: f64| {
            let p = |x, z| DVec3::new(x, y, z);
            [
                [p(lo, lo), p(hi, lo), p(hi, hi)],
                [p(lo, lo), p(hi, hi), p(lo, hi)],
            ]
        };
        let triangles: Vec<[DVec3; 3]> = [quad(0.0, -4.0, 4.0), quad(1.0, 0.0, 1.0)]
            .concat()
            .to_vec();
        Scene::from_world("roofed", &triangles, LoadStats::default())
    }

    #[test]
    fn shade_under_a_roof_and_light_in_the_open() {
        let scene = roofed();
        let reference = Reference::new(&scene);
        let at = |x: f64, z: f64| DVec3::new(x, 0.0, z) - scene.origin;
        // Looking straight down at two ground points: under the roof, and in the open.
        let hits: Vec<Option<Hit>> = [at(0.5, 0.3), at(-3.0, -2.5)]
            .into_iter()
            .map(|p| {
                let eye = p + DVec3::new(0.0, 0.5, 0.0);
                let camera = Camera::looking_at(eye, p, 1.0, 1.0).unwrap();
                let hits = primary_hits_until(&reference, &camera, (1, 1), &crate::query::Never);
                let Ok(hits) = hits;
                hits[0]
            })
            .collect();
        assert!(hits.iter().all(Option::is_some), "{hits:?}");
        for hit in hits.iter().flatten() {
            assert!((hit.normal - DVec3::Y).length() < 1e-6, "{hit:?}");
        }
        // A light right over the roof: hidden from under it, seen from the open.
        let light = Lighting::QuadLight {
            corner: DVec3::new(0.0, 3.0, 0.0) - scene.origin,
            edges: [DVec3::X, DVec3::Z],
        };
        let ao = Lighting::AmbientOcclusion { radius: 2.0 };
        for lighting in [light, ao] {
            let probes = Probes::new(&hits, &lighting, 64, 1e-4);
            assert_eq!((probes.lit(), probes.segments.len()), (2, 128));
            let answers = reference.answer_batch(&probes.segments);
            let free: Vec<f64> = probes.free_shares(&answers).collect();
            assert!(free[0] < 0.9 && free[1] == 1.0, "{lighting:?}: {free:?}");
            let same = probes.compare(&answers, &answers);
            assert_eq!(same.mean_error + same.false_free + same.false_occluded, 0.0);
        }
    }

    #[test]
    fn a_camera_looking_straight_down_has_a_basis() {
        let camera = Camera::looking_at(DVec3::Y, DVec3::ZERO, 60.0, 1.0).unwrap();
        let d = camera.direction(0, 0, 1, 1);
        assert!((d + DVec3::Y).length() < 1e-12, "{d}");
    }

    #[test]
    fn a_camera_needs_a_direction_however_short() {
        let eye = DVec3::new(0.0, 5.0, 0.0);
        assert!(Camera::looking_at(eye, eye, 60.0, 1.0).is_none());
        // 1e-200 apart: a direction, exactly (normalized as it was, its
        // squared length underflowed to 0 and gave a NaN camera).
        let target = DVec3::new(1e-200, 5.0, 0.0);
        let camera = Camera::looking_at(eye, target, 60.0, 1.0).unwrap();
        assert_eq!(camera.forward, DVec3::X);
    }

    #[cfg(feature = "server")]
    #[test]
    fn png_size_is_checked() {
        assert!(encode_png(2, 2, &[[0.5; 3]; 3]).is_err());
        let png = encode_png(2, 2, &[[0.5; 3]; 4]).unwrap();
        assert!(png.starts_with(b"\x89PNG"));
    }
}
