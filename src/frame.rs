//! Frames: the voxel grid of one set direction.
//!
//! For a direction w the frame holds an orthonormal basis (u, v, w), an image
//! rectangle in (u, v) that tightly covers the scene's projection, cut into
//! n_u × n_v square pixels, and d slices along w covering the scene's extent.
//! Points map to *voxel coordinates* (x, y, z): voxel (i, j, s) is the closed
//! box [i, i+1] × [j, j+1] × [s, s+1].
//!
//! Everything is computed in f64 from the scene's local (centred) f32
//! coordinates, so a scene translated far from the origin gets the same
//! frames, and one scaled by a power of two gets frames scaled exactly: no
//! absolute epsilon appears anywhere.

use glam::{DAffine3, DMat3, DVec3};

use crate::scene::Scene;

/// Kept here for callers of the old path; the basis lives with directions.
use crate::direction::orthonormal_basis;

/// How finely a frame samples the scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameParams {
    /// Pixels along the longer side of the image rectangle.
    pub resolution: u32,
    /// Slices along the direction; 2^m − 1 so the depth tree is perfectly balanced.
    pub slices: u32,
}

impl Default for FrameParams {
    fn default() -> Self {
        Self {
            resolution: 128,
            slices: 127,
        }
    }
}

/// Errors of frame construction.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// A slice count that is not 2^m − 1 in range.
    #[error("slice count must be 2^m − 1 between 1 and {MAX_SLICES}, got {0}")]
    Slices(u32),
    /// A resolution out of range.
    #[error("image resolution must be between 1 and {MAX_RESOLUTION}, got {0}")]
    Resolution(u32),
}

/// Largest slice count (2^16 − 1).
pub const MAX_SLICES: u32 = 65_535;

/// Voxel edges along the scene's diagonal at the default sizing: a power of
/// two, so a scene scaled by a power of two gets the same grid. The one home
/// of this default; the server's `build.voxel_fraction` in
/// `config/default.toml` is its inverse (a test checks they agree).
pub const DEFAULT_DIAGONAL_VOXELS: u32 = 256;
/// Largest image resolution.
pub const MAX_RESOLUTION: u32 = 8_192;

impl FrameParams {
    /// Check the parameters' ranges.
    pub fn validate(&self) -> Result<(), FrameError> {
        // The resolution first: the default slice count follows from it.
        if self.resolution == 0 || self.resolution > MAX_RESOLUTION {
            return Err(FrameError::Resolution(self.resolution));
        }
        if self.slices == 0 || self.slices > MAX_SLICES || !(self.slices + 1).is_power_of_two() {
            return Err(FrameError::Slices(self.slices));
        }
        Ok(())
    }
}

/// The voxel grid of one direction.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Unit direction w (the slicing axis).
    pub w: DVec3,
    /// Unit image axis u, orthogonal to w.
    pub u: DVec3,
    /// Unit image axis v, orthogonal to w and u.
    pub v: DVec3,
    /// Lowest (u, v, w) projection of the grid, in local scene coordinates.
    pub min: DVec3,
    /// Pixel edge length and slice thickness: the voxel's size along u, v, w.
    pub voxel: DVec3,
    /// Pixels along u.
    pub nu: u32,
    /// Pixels along v.
    pub nv: u32,
    /// Slices along w (2^m − 1).
    pub slices: u32,
    /// Local scene coordinates → voxel coordinates, precomposed for the hot path.
    voxel_from_local: DAffine3,
}

/// How a frame's resolution and slice count are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameSizing {
    /// The same resolution and slice count for every direction.
    Fixed(FrameParams),
    /// Per direction, as many pixels and slices (2^m − 1) as cover the
    /// scene's tight extents with voxels of about this edge length (local
    /// units; the pixel is at most this, a slice at most this thick).
    VoxelSize(f64),
}

impl FrameSizing {
    /// The sizing that optional flags ask for: a voxel edge, or a fixed
    /// resolution and slice count (128 pixels and the slices matching the
    /// resolution when one is left out); `None` when no flag is given.
    pub fn from_flags(
        resolution: Option<u32>,
        slices: Option<u32>,
        voxel: Option<f64>,
    ) -> Result<Option<Self>, String> {
        match (resolution, slices, voxel) {
            (None, None, None) => Ok(None),
            (None, None, Some(size)) if size.is_finite() && size > 0.0 => {
                Ok(Some(Self::VoxelSize(size)))
            }
            (None, None, Some(size)) => Err(format!(
                "the voxel size must be a positive length, got {size}"
            )),
            (_, _, Some(_)) => {
                Err("give a voxel size or a resolution and slice count, not both".into())
            }
            (resolution, slices, None) => {
                let resolution = resolution.unwrap_or(128);
                // Beyond 2³¹ there is no power of two in u32; `validate`
                // refuses such a resolution anyway.
                let slices = slices.unwrap_or_else(|| {
                    resolution
                        .checked_next_power_of_two()
                        .map_or(u32::MAX, |p| p - 1)
                });
                let params = FrameParams { resolution, slices };
                params.validate().map_err(|e| e.to_string())?;
                Ok(Some(Self::Fixed(params)))
            }
        }
    }

    /// The default: voxels of 1/[`DEFAULT_DIAGONAL_VOXELS`] of the scene's diagonal.
    pub fn default_for(scene: &Scene) -> Self {
        let diagonal = scene.local_bounds.diagonal();
        // An empty scene has no diagonal; any size gives its one empty voxel.
        Self::VoxelSize(if diagonal.is_finite() && diagonal > 0.0 {
            diagonal / f64::from(DEFAULT_DIAGONAL_VOXELS)
        } else {
            1.0
        })
    }
}

impl Frame {
    /// The frame of unit direction `w` over the scene's triangles.
    pub fn new(scene: &Scene, w: DVec3, params: FrameParams) -> Self {
        Self::sized(scene, w, FrameSizing::Fixed(params))
    }

    /// The frame of unit direction `w`, sized as `sizing` says.
    pub fn sized(scene: &Scene, w: DVec3, sizing: FrameSizing) -> Self {
        let (u, v) = orthonormal_basis(w);
        let (lo, hi) = projected_bounds(scene, u, v, w);
        // A flat scene seen edge-on has a zero extent; give every axis a floor
        // relative to the scene's size (a power of two, so scaling stays exact).
        let floor = scene.local_bounds.diagonal().max(f64::MIN_POSITIVE) * (-20f64).exp2();
        let extent = (hi - lo).max(DVec3::splat(floor));
        let params = match sizing {
            FrameSizing::Fixed(params) => params,
            FrameSizing::VoxelSize(size) => params_for_voxel(extent, size),
        };
        let pixel = extent.x.max(extent.y) / f64::from(params.resolution);
        let nu = pixels_for(extent.x, pixel, params.resolution);
        let nv = pixels_for(extent.y, pixel, params.resolution);
        let thickness = extent.z / f64::from(params.slices);
        let size = DVec3::new(f64::from(nu) * pixel, f64::from(nv) * pixel, extent.z);
        let min = (hi + lo) * 0.5 - size * 0.5;
        Self::from_parts(
            w,
            u,
            v,
            min,
            DVec3::new(pixel, pixel, thickness),
            [nu, nv, params.slices],
        )
    }

    /// Reassemble a frame from its basis, grid corner, voxel size and counts.
    pub fn from_parts(
        w: DVec3,
        u: DVec3,
        v: DVec3,
        min: DVec3,
        voxel: DVec3,
        [nu, nv, slices]: [u32; 3],
    ) -> Self {
        // Rows u / pixel, v / pixel, w / thickness; then the grid's corner moves to 0.
        let rows = DMat3::from_cols(u / voxel.x, v / voxel.y, w / voxel.z).transpose();
        Self {
            w,
            u,
            v,
            min,
            voxel,
            nu,
            nv,
            slices,
            voxel_from_local: DAffine3::from_mat3_translation(rows, -min / voxel),
        }
    }

    /// Voxel coordinates of a local scene point.
    #[inline]
    pub fn to_voxel(&self, p: DVec3) -> DVec3 {
        self.voxel_from_local.transform_point3(p)
    }

    /// Local scene point of voxel coordinates `p`: the inverse of
    /// [`Frame::to_voxel`], up to rounding.
    pub fn to_local(&self, p: DVec3) -> DVec3 {
        let q = self.min + p * self.voxel;
        self.u * q.x + self.v * q.y + self.w * q.z
    }

    /// Slices in one voxel edge: the depth of the voxel's longest edge, in slices.
    #[inline]
    pub fn slices_per_edge(&self) -> f64 {
        self.voxel.max_element() / self.voxel.z
    }

    /// Number of pixels (columns).
    pub fn columns(&self) -> usize {
        self.nu as usize * self.nv as usize
    }
}

/// The lowest and highest (u, v, w) projections of the scene's vertices.
fn projected_bounds(scene: &Scene, u: DVec3, v: DVec3, w: DVec3) -> (DVec3, DVec3) {
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    for p in scene.triangles.iter().flatten() {
        let p = p.as_dvec3();
        let q = DVec3::new(p.dot(u), p.dot(v), p.dot(w));
        lo = lo.min(q);
        hi = hi.max(q);
    }
    (lo, hi)
}

/// Resolution and slice count (2^m − 1) covering `extent` with voxels of edge `size`.
fn params_for_voxel(extent: DVec3, size: f64) -> FrameParams {
    // `max` before `min`: a NaN ratio (an empty scene) becomes one cell.
    let cells = |length: f64| (length / size).ceil().max(1.0).min(f64::from(u32::MAX)) as u32;
    let resolution = cells(extent.x.max(extent.y)).min(MAX_RESOLUTION);
    let slices = (cells(extent.z).min(MAX_SLICES) + 1).next_power_of_two() - 1;
    FrameParams { resolution, slices }
}

/// Pixels needed to cover `extent` with pixels of size `pixel`, at least one.
fn pixels_for(extent: f64, pixel: f64, resolution: u32) -> u32 {
    ((extent / pixel).ceil() as u32).clamp(1, resolution)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resolution_beyond_any_power_of_two_is_refused_as_a_resolution() {
        for resolution in [MAX_RESOLUTION + 1, 1 << 31, 3_000_000_000, u32::MAX] {
            let refused = FrameSizing::from_flags(Some(resolution), None, None).unwrap_err();
            assert!(refused.contains("resolution"), "{resolution}: {refused}");
        }
    }

    #[test]
    fn slice_counts_must_be_balanced() {
        let ok = FrameParams {
            resolution: 64,
            slices: 127,
        };
        assert!(ok.validate().is_ok());
        for slices in [0, 2, 128, 65_536] {
            assert!(FrameParams { slices, ..ok }.validate().is_err());
        }
        assert!(
            FrameParams {
                resolution: 0,
                ..ok
            }
            .validate()
            .is_err()
        );
    }
}
