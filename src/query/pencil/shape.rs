//! Pencil end shapes: a point, or an area (triangle, parallelogram, planar
//! convex polygon of up to 16 vertices, disk), validated into regions that
//! map the unit square onto themselves uniformly by area.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::PencilError;
use crate::direction::orthonormal_basis;
use crate::query::{MAX_COORDINATE, within_max_coordinate};

/// Most vertices of a polygon.
pub const MAX_VERTICES: usize = 16;

/// One end of a pencil, in world coordinates, as clients send it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// A point; the normal (of the surface it lies on) enables form factors.
    Point {
        /// The point, world space.
        position: [f64; 3],
        /// Unit normal of its surface, if any.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        normal: Option<[f64; 3]>,
    },
    /// A triangle.
    Triangle {
        /// Its corners, world space.
        vertices: [[f64; 3]; 3],
    },
    /// `corner + s·edges[0] + t·edges[1]`, s, t ∈ [0, 1]: the usual area light.
    Parallelogram {
        /// One corner, world space.
        corner: [f64; 3],
        /// The two edges from it.
        edges: [[f64; 3]; 2],
    },
    /// A planar convex polygon, vertices in order (its winding gives its normal).
    Polygon {
        /// Corners in order, world space.
        vertices: Vec<[f64; 3]>,
    },
    /// A disk.
    Disk {
        /// Its centre, world space.
        centre: [f64; 3],
        /// Its normal (any length but zero).
        normal: [f64; 3],
        /// Its radius, > 0.
        radius: f64,
    },
}

/// A validated shape in the scene's local coordinates.
#[derive(Clone, Debug, PartialEq)]
pub enum Region {
    /// A point.
    Point {
        /// Local position.
        position: DVec3,
        /// Unit normal, if given.
        normal: Option<DVec3>,
    },
    /// Convex, planar; `cdf` holds the cumulative area share of the fan
    /// triangles (vertex 0, k, k + 1).
    Polygon {
        /// Local corners, in order.
        vertices: Vec<DVec3>,
        /// Unit normal, by the winding.
        normal: DVec3,
        /// Area.
        area: f64,
        /// Cumulative area shares of the fan triangles.
        cdf: Vec<f64>,
    },
    /// A disk.
    Disk {
        /// Local centre.
        centre: DVec3,
        /// Unit normal.
        normal: DVec3,
        /// Radius.
        radius: f64,
        /// Unit axes spanning its plane.
        basis: (DVec3, DVec3),
    },
}

impl Shape {
    /// Validate and move to local coordinates (world − `origin`).
    pub fn to_region(&self, origin: DVec3) -> Result<Region, PencilError> {
        let local = |p: &[f64; 3]| finite(p).map(|p| p - origin);
        match self {
            Shape::Point { position, normal } => Ok(Region::Point {
                position: local(position)?,
                normal: normal.as_ref().map(unit).transpose()?,
            }),
            Shape::Triangle { vertices } => {
                polygon(vertices.iter().map(local).collect::<Result<_, _>>()?)
            }
            Shape::Parallelogram { corner, edges } => {
                let (c, a, b) = (local(corner)?, finite(&edges[0])?, finite(&edges[1])?);
                polygon(vec![c, c + a, c + a + b, c + b])
            }
            Shape::Polygon { vertices } => {
                if vertices.len() > MAX_VERTICES {
                    return Err(PencilError::Shape(format!(
                        "a polygon has at most {MAX_VERTICES} vertices, got {}",
                        vertices.len()
                    )));
                }
                polygon(vertices.iter().map(local).collect::<Result<_, _>>()?)
            }
            Shape::Disk {
                centre,
                normal,
                radius,
            } => {
                // Bounded like coordinates, so that its area and samples stay finite.
                if !(*radius > 0.0 && within_max_coordinate(*radius)) {
                    return Err(PencilError::Shape(format!(
                        "disk radius {radius:?} is not in (0, {MAX_COORDINATE:e}]"
                    )));
                }
                let normal = unit(normal)?;
                Ok(Region::Disk {
                    centre: local(centre)?,
                    normal,
                    radius: *radius,
                    basis: orthonormal_basis(normal),
                })
            }
        }
    }
}

fn finite(p: &[f64; 3]) -> Result<DVec3, PencilError> {
    let v = DVec3::from_array(*p);
    if p.iter().all(|&c| within_max_coordinate(c)) {
        Ok(v)
    } else {
        Err(PencilError::Shape(format!(
            "{p:?} is not a finite, bounded point"
        )))
    }
}

fn unit(n: &[f64; 3]) -> Result<DVec3, PencilError> {
    crate::direction::unit(finite(n)?)
        .ok_or_else(|| PencilError::Shape("a normal must not be zero".into()))
}

/// Validate a convex planar polygon and prepare its fan sampling.
fn polygon(vertices: Vec<DVec3>) -> Result<Region, PencilError> {
    let bad = |what: String| Err(PencilError::Shape(what));
    if vertices.len() < 3 {
        return bad(format!(
            "a polygon needs 3 vertices, got {}",
            vertices.len()
        ));
    }
    let v0 = vertices[0];
    let cross = winding_cross(&vertices);
    let twice_area = cross.length();
    let extent = vertices
        .iter()
        .map(|v| (*v - v0).length())
        .fold(0.0, f64::max);
    let has_area = twice_area > 1e-12 * extent * extent; // false for NaN too
    let Some(normal) = crate::direction::unit(cross).filter(|_| has_area) else {
        return bad("the polygon has zero area".into());
    };
    if vertices
        .iter()
        .any(|v| (*v - v0).dot(normal).abs() > 1e-6 * extent)
    {
        return bad("the polygon is not planar".into());
    }
    let n = vertices.len();
    let convex = (0..n).all(|i| {
        let (a, b, c) = (vertices[i], vertices[(i + 1) % n], vertices[(i + 2) % n]);
        (b - a).cross(c - b).dot(normal) >= -1e-12 * extent * extent
    });
    if !convex || !winds_once(&vertices, normal) {
        return bad("the polygon is not convex (or its vertices are out of order)".into());
    }
    let areas: Vec<f64> = (1..n - 1)
        .map(|k| 0.5 * (vertices[k] - v0).cross(vertices[k + 1] - v0).length())
        .collect();
    let area: f64 = areas.iter().sum();
    let cdf = areas
        .iter()
        .scan(0.0, |acc, a| {
            *acc += a / area;
            Some(*acc)
        })
        .collect();
    Ok(Region::Polygon {
        vertices,
        normal,
        area,
        cdf,
    })
}

/// Twice the vector area of a planar polygon, by its fan from the first
/// vertex: its direction is the normal its winding gives.
pub(super) fn winding_cross(vertices: &[DVec3]) -> DVec3 {
    let v0 = vertices[0];
    (vertices.windows(2))
        .map(|e| (e[0] - v0).cross(e[1] - v0))
        .sum()
}

/// Does the closed polygon turn once around `normal`? Its turns between
/// consecutive edges (zero-length ones skipped) sum to 2π for a simple
/// convex polygon, and to 4π or more for one that winds twice (a square
/// listed twice, a pentagram), whose every turn is as convex as a simple
/// polygon's.
fn winds_once(vertices: &[DVec3], normal: DVec3) -> bool {
    let n = vertices.len();
    let edges: Vec<DVec3> = (0..n)
        .map(|i| vertices[(i + 1) % n] - vertices[i])
        .filter(|e| *e != DVec3::ZERO)
        .collect();
    let turning: f64 = (0..edges.len())
        .map(|i| {
            let (a, b) = (edges[i], edges[(i + 1) % edges.len()]);
            a.cross(b).dot(normal).atan2(a.dot(b))
        })
        .sum();
    (turning - std::f64::consts::TAU).abs() < 1.0 // false for NaN too
}

impl Region {
    /// Area of the region (0 for a point).
    pub fn area(&self) -> f64 {
        match self {
            Region::Point { .. } => 0.0,
            Region::Polygon { area, .. } => *area,
            Region::Disk { radius, .. } => std::f64::consts::PI * radius * radius,
        }
    }

    /// The unit normal, where the region has one.
    pub fn normal(&self) -> Option<DVec3> {
        match self {
            Region::Point { normal, .. } => *normal,
            Region::Polygon { normal, .. } | Region::Disk { normal, .. } => Some(*normal),
        }
    }

    /// The region's centre: a point's position, a polygon's mean corner,
    /// a disk's centre.
    pub fn centre(&self) -> DVec3 {
        match self {
            Region::Point { position, .. } => *position,
            Region::Polygon { vertices, .. } => {
                vertices.iter().sum::<DVec3>() / vertices.len() as f64
            }
            Region::Disk { centre, .. } => *centre,
        }
    }

    /// Whether `p`, a point of the region's plane, lies in it (never for
    /// a point region).
    pub fn contains(&self, p: DVec3) -> bool {
        match self {
            Region::Point { .. } => false,
            Region::Polygon {
                vertices, normal, ..
            } => (0..vertices.len()).all(|k| {
                let (a, b) = (vertices[k], vertices[(k + 1) % vertices.len()]);
                (b - a).cross(p - a).dot(*normal) >= 0.0
            }),
            Region::Disk { centre, radius, .. } => {
                (p - *centre).length_squared() <= radius * radius
            }
        }
    }

    /// The point at unit-square coordinates `u`, uniform by area.
    pub fn sample(&self, u: [f64; 2]) -> DVec3 {
        match self {
            Region::Point { position, .. } => *position,
            Region::Polygon { vertices, cdf, .. } => {
                // Pick the fan triangle with u[0], then reuse what is left of it.
                let k = cdf.iter().position(|&c| u[0] < c).unwrap_or(cdf.len() - 1);
                let lo = if k == 0 { 0.0 } else { cdf[k - 1] };
                let s = ((u[0] - lo) / (cdf[k] - lo)).clamp(0.0, 1.0).sqrt();
                let (a, b, c) = (vertices[0], vertices[k + 1], vertices[k + 2]);
                a * (1.0 - s) + b * (s * (1.0 - u[1])) + c * (s * u[1])
            }
            Region::Disk {
                centre,
                radius,
                basis: (x, y),
                ..
            } => {
                let [dx, dy] = concentric_disk(u);
                *centre + (*x * dx + *y * dy) * *radius
            }
        }
    }

    /// A polygon approximating the region, for the closed-form form factor
    /// (a disk becomes a regular 256-gon, of area within 0.01% of the disk's).
    pub fn outline(&self) -> Vec<DVec3> {
        self.outline_with(256, 1.0)
    }

    /// The region's corners: a point, a polygon's vertices, or a disk as the
    /// regular polygon of `sides` corners at `scale` times its radius.
    pub(crate) fn outline_with(&self, sides: u32, scale: f64) -> Vec<DVec3> {
        match self {
            Region::Point { position, .. } => vec![*position],
            Region::Polygon { vertices, .. } => vertices.clone(),
            Region::Disk {
                centre,
                radius,
                basis: (x, y),
                ..
            } => (0..sides)
                .map(|k| {
                    let a = std::f64::consts::TAU * f64::from(k) / f64::from(sides);
                    *centre + (*x * a.cos() + *y * a.sin()) * (*radius * scale)
                })
                .collect(),
        }
    }
}

/// Shirley and Chiu's concentric map from the unit square to the unit disk,
/// which keeps the stratification of the square's samples.
fn concentric_disk(u: [f64; 2]) -> [f64; 2] {
    let (a, b) = (2.0 * u[0] - 1.0, 2.0 * u[1] - 1.0);
    if a == 0.0 && b == 0.0 {
        return [0.0, 0.0];
    }
    let quarter = std::f64::consts::FRAC_PI_4;
    let (r, phi) = if a.abs() > b.abs() {
        (a, quarter * (b / a))
    } else {
        (b, 2.0 * quarter - quarter * (a / b))
    };
    [r * phi.cos(), r * phi.sin()]
}

#[cfg(test)]
mod tests {
    use std::f64::consts::TAU;

    use super::*;

    fn polygon_of(vertices: &[[f64; 3]]) -> Result<Region, PencilError> {
        let vertices = vertices.to_vec();
        Shape::Polygon { vertices }.to_region(DVec3::ZERO)
    }

    #[test]
    fn polygons_that_wind_more_than_once_are_refused() {
        let square = [
            [4.0, 5.0, 4.0],
            [6.0, 5.0, 4.0],
            [6.0, 5.0, 6.0],
            [4.0, 5.0, 6.0],
        ];
        assert!(polygon_of(&square).is_ok());
        let repeated = [square[0], square[1], square[1], square[2], square[3]];
        assert!(
            polygon_of(&repeated).is_ok(),
            "a repeated vertex winds once"
        );
        let twice: Vec<_> = square.iter().chain(&square).copied().collect();
        assert!(polygon_of(&twice).is_err(), "a square listed twice");
        let pentagram: Vec<[f64; 3]> = [0, 2, 4, 1, 3]
            .map(|k| TAU * f64::from(k) / 5.0)
            .map(|a| [a.cos(), 5.0, a.sin()])
            .to_vec();
        assert!(polygon_of(&pentagram).is_err(), "a pentagram");
    }

    #[test]
    fn tiny_normals_are_unit() {
        for tiny in [2e-162, 2.5e-162, 1e-300, 5e-324] {
            let point = Shape::Point {
                position: [0.0; 3],
                normal: Some([0.0, tiny, 0.0]),
            };
            let region = point.to_region(DVec3::ZERO).unwrap();
            assert_eq!(region.normal(), Some(DVec3::Y), "normal {tiny}");
            let disk = Shape::Disk {
                centre: [0.0; 3],
                normal: [tiny, 0.0, tiny],
                radius: 1.0,
            };
            let Region::Disk { normal, basis, .. } = disk.to_region(DVec3::ZERO).unwrap() else {
                unreachable!("a disk is a disk");
            };
            for (v, w) in [(normal, normal), (basis.0, basis.0), (basis.1, basis.1)] {
                assert!((v.dot(w) - 1.0).abs() < 1e-15, "unit, normal {tiny}");
            }
            for (v, w) in [(normal, basis.0), (normal, basis.1), (basis.0, basis.1)] {
                assert!(v.dot(w).abs() < 1e-15, "orthogonal, normal {tiny}");
            }
        }
    }
}
