//! Form factors for radiosity clients.
//!
//! The unoccluded form factor from a differential area at x (unit normal n)
//! to a polygon is Lambert's closed form
//!
//! > F = (1 / 2π) · Σᵢ θᵢ · n · (rᵢ × rᵢ₊₁) / |rᵢ × rᵢ₊₁|,  rᵢ = vᵢ − x,
//!
//! θᵢ the angle between rᵢ and rᵢ₊₁, after clipping the polygon to the
//! half-space in front of x. Between two areas, and for the visibility-weighted
//! form factors, the pencil's own samples estimate the kernel
//! cos θₓ cos θᵧ / (π r²) (see `super`).

use std::f64::consts::PI;

use glam::DVec3;

/// Unoccluded form factor from a differential area at `x` with unit normal `n` to `polygon`.
pub fn point_to_polygon(x: DVec3, n: DVec3, polygon: &[DVec3]) -> f64 {
    if in_plane_of(x, polygon) {
        return 0.0;
    }
    let visible = clip_in_front(x, n, polygon);
    let m = visible.len();
    if m < 3 {
        return 0.0;
    }
    let sum: f64 = (0..m)
        .map(|i| {
            let (a, b) = (visible[i] - x, visible[(i + 1) % m] - x);
            let c = a.cross(b);
            let length = c.length();
            if length == 0.0 {
                return 0.0;
            }
            length.atan2(a.dot(b)) * n.dot(c) / length
        })
        .sum();
    (sum / (2.0 * PI)).abs()
}

/// Does `x` lie in the polygon's plane, within rounding (10⁻¹² of the
/// largest coordinate)? Every segment from x to the polygon then runs along
/// it, so the kernel (cos θᵧ = 0) vanishes, as sampled pencils find; Lambert's
/// sum would instead give 1 or 0 by the rounding of which side x lies on,
/// whichever way its normal faced. (The coordinates are local: a point put
/// on a light's plane in world coordinates much larger than the scene's
/// local ones may be off it by more than that, and is answered as off.)
fn in_plane_of(x: DVec3, polygon: &[DVec3]) -> bool {
    let Some(normal) = crate::direction::unit(super::shape::winding_cross(polygon)) else {
        return true; // no area: nothing to see
    };
    let largest = (polygon.iter())
        .map(|v| v.abs().max_element())
        .fold(x.abs().max_element(), f64::max);
    normal.dot(polygon[0] - x).abs() <= 1e-12 * largest
}

/// The form-factor kernel cos θₓ cos θᵧ / (π r²) between two points with
/// normals; 0 where either faces away.
pub fn kernel(x: DVec3, nx: DVec3, y: DVec3, ny: DVec3) -> f64 {
    let d = y - x;
    let r2 = d.length_squared();
    if r2 == 0.0 {
        return 0.0;
    }
    let cos_x = nx.dot(d).max(0.0);
    let cos_y = (-ny.dot(d)).max(0.0);
    cos_x * cos_y / (PI * r2 * r2)
}

/// The part of a convex polygon where n · (p − x) ≥ 0 (Sutherland–Hodgman).
fn clip_in_front(x: DVec3, n: DVec3, polygon: &[DVec3]) -> Vec<DVec3> {
    let side = |p: DVec3| n.dot(p - x);
    let mut out = Vec::with_capacity(polygon.len() + 1);
    for (i, &a) in polygon.iter().enumerate() {
        let b = polygon[(i + 1) % polygon.len()];
        let (sa, sb) = (side(a), side(b));
        if sa >= 0.0 {
            out.push(a);
        }
        if (sa >= 0.0) != (sb >= 0.0) {
            out.push(a + (b - a) * (sa / (sa - sb)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_under_a_huge_square_sees_form_factor_one() {
        let s = 1e6;
        let square = [
            DVec3::new(-s, -s, 1.0),
            DVec3::new(s, -s, 1.0),
            DVec3::new(s, s, 1.0),
            DVec3::new(-s, s, 1.0),
        ];
        let f = point_to_polygon(DVec3::ZERO, DVec3::Z, &square);
        assert!((f - 1.0).abs() < 1e-5, "{f}");
    }

    #[test]
    fn a_point_in_the_polygons_plane_sees_nothing_whichever_way_it_faces() {
        let square = [
            DVec3::new(-1.0, 0.0, -1.0),
            DVec3::new(1.0, 0.0, -1.0),
            DVec3::new(1.0, 0.0, 1.0),
            DVec3::new(-1.0, 0.0, 1.0),
        ];
        for x in [
            DVec3::ZERO,
            DVec3::new(0.3, 1e-17, 0.2),
            DVec3::new(5.0, 0.0, 0.0),
        ] {
            for n in [DVec3::Y, -DVec3::Y, DVec3::X] {
                assert_eq!(point_to_polygon(x, n, &square), 0.0, "{x} facing {n}");
            }
        }
        // Off the plane, the closed form holds: nearly all of the
        // hemisphere facing the square, none of the other; also 10⁻³ under
        // a square a million wide.
        let below = DVec3::new(0.0, -1e-6, 0.0);
        assert!(point_to_polygon(below, DVec3::Y, &square) > 0.999_99);
        assert_eq!(point_to_polygon(below, -DVec3::Y, &square), 0.0);
        let wide = square.map(|v| v * 1e6 + DVec3::new(0.0, 1e-3, 0.0));
        assert!(point_to_polygon(DVec3::ZERO, DVec3::Y, &wide) > 0.999_99);
    }

    #[test]
    fn a_polygon_behind_the_point_contributes_nothing() {
        let tri = [
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(1.0, 0.0, -1.0),
            DVec3::new(0.0, 1.0, -1.0),
        ];
        assert_eq!(point_to_polygon(DVec3::ZERO, DVec3::Z, &tri), 0.0);
    }
}
