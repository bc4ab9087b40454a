//! The queries of one call, from whichever form a segment method was given:
//! `segments` of shape (N, 6), `p0` and `p1` of shape (N, 3), or Embree's
//! ray form `org`, `dir` (N, 3), `tnear` and `tfar` (N,) or scalars.
//!
//! Arrays are read through `numpy.ascontiguousarray(x, dtype=float32)`, which
//! hands a C-contiguous float32 array over as it is (no copy) and converts
//! anything else (float64, lists, strided views) once. Shapes are checked
//! here; finiteness and range by the library's own validation
//! (`Segment::to_local`, `Ray::to_local`), so that an array and an HTTP body
//! are refused for the same reasons in the same words. An (N, 6) array is
//! converted piece by piece straight from numpy's memory ([`Local`]).

use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use qvis::query::{QueryOptions, check_tolerance};
use qvis::wire::{Layout, Ray, SegmentsRequest, WireError, encode_rays, encode_segments};
use qvis::{Archive, LocalSegment, Segment};

use crate::{errors, json};

/// The arrays a segment method was called with, as given.
pub struct Forms<'py> {
    pub segments: Option<Bound<'py, PyAny>>,
    pub p0: Option<Bound<'py, PyAny>>,
    pub p1: Option<Bound<'py, PyAny>>,
    pub org: Option<Bound<'py, PyAny>>,
    pub dir: Option<Bound<'py, PyAny>>,
    pub tnear: Option<Bound<'py, PyAny>>,
    pub tfar: Option<Bound<'py, PyAny>>,
}

const FORMS: &str =
    "give segments (N, 6), or p0 and p1 (N, 3), or org and dir (N, 3) with tfar (and tnear)";

impl Forms<'_> {
    /// The batch: segments in the first two forms, rays in the third.
    pub fn request(&self) -> PyResult<SegmentsRequest> {
        let rays_only = self.tnear.is_some() || self.tfar.is_some();
        let request = match (&self.segments, &self.p0, &self.p1, &self.org, &self.dir) {
            (Some(s), None, None, None, None) if !rays_only => SegmentsRequest {
                segments: rows::<6>(s, "segments")?,
                ..SegmentsRequest::default()
            },
            (None, Some(p0), Some(p1), None, None) if !rays_only => SegmentsRequest {
                segments: pairs(&rows::<3>(p0, "p0")?, &rows::<3>(p1, "p1")?)?,
                ..SegmentsRequest::default()
            },
            (None, None, None, Some(org), Some(dir)) => SegmentsRequest {
                rays: self.rays(&rows::<3>(org, "org")?, &rows::<3>(dir, "dir")?)?,
                ..SegmentsRequest::default()
            },
            _ => return Err(errors::value(FORMS)),
        };
        Ok(request)
    }

    fn rays(&self, org: &[[f32; 3]], dir: &[[f32; 3]]) -> PyResult<Vec<Ray>> {
        same_length(org.len(), dir.len(), "org", "dir")?;
        let n = org.len();
        let tfar = match &self.tfar {
            Some(tfar) => per_ray(tfar, n, "tfar")?,
            None => return Err(errors::value(FORMS)),
        };
        let tnear = match &self.tnear {
            Some(tnear) => per_ray(tnear, n, "tnear")?,
            None => vec![0.0; n],
        };
        Ok((0..n)
            .map(|k| Ray {
                origin: org[k],
                direction: dir[k],
                tnear: tnear[k],
                tfar: tfar[k],
            })
            .collect())
    }
}

/// `value` as a C-contiguous float32 array, without a copy when it is one.
fn float32<'py>(value: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let py = value.py();
    let numpy = py.import("numpy")?;
    let dtype = numpy.getattr("float32")?;
    let array = numpy.call_method1("ascontiguousarray", (value, dtype))?;
    Ok(array.cast_into::<PyArrayDyn<f32>>()?.readonly())
}

/// `value` as an (N, `W`) float32 array, its shape checked.
fn table<'py, const W: usize>(
    value: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let array = float32(value)?;
    let shape = array.shape();
    if shape.len() != 2 || shape[1] != W {
        return Err(errors::value(format!(
            "{name} must have shape (N, {W}), not {}",
            tuple(shape)
        )));
    }
    Ok(array)
}

/// The rows of an (N, `W`) array.
fn rows<const W: usize>(value: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<[f32; W]>> {
    let array = table::<W>(value, name)?;
    Ok(contiguous(&array)?.as_chunks::<W>().0.to_vec())
}

/// One value per ray: an (N,) array, or one value (a scalar) for all.
fn per_ray(value: &Bound<'_, PyAny>, n: usize, name: &str) -> PyResult<Vec<f32>> {
    let array = float32(value)?;
    let values = contiguous(&array)?;
    match (array.ndim(), values) {
        (0 | 1, &[one]) => Ok(vec![one; n]),
        (1, values) if values.len() == n => Ok(values.to_vec()),
        _ => Err(errors::value(format!(
            "{name} must be a number or have shape ({n},), not {}",
            tuple(array.shape())
        ))),
    }
}

/// A shape as Python writes it: `(3,)`, `(3, 5)`.
fn tuple(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn contiguous<'a>(array: &'a PyReadonlyArrayDyn<'_, f32>) -> PyResult<&'a [f32]> {
    array.as_slice().map_err(errors::value)
}

/// Segments `p0[k] → p1[k]`.
fn pairs(p0: &[[f32; 3]], p1: &[[f32; 3]]) -> PyResult<Vec<[f32; 6]>> {
    same_length(p0.len(), p1.len(), "p0", "p1")?;
    Ok(p0
        .iter()
        .zip(p1)
        .map(|(&[x0, y0, z0], &[x1, y1, z1])| [x0, y0, z0, x1, y1, z1])
        .collect())
}

fn same_length(a: usize, b: usize, name_a: &str, name_b: &str) -> PyResult<()> {
    match a == b {
        true => Ok(()),
        false => Err(errors::value(format!(
            "{name_a} and {name_b} must have the same length, not {a} and {b}"
        ))),
    }
}

/// A call's batch on its way to an archive: the common (N, 6) array, read
/// in place and converted piece by piece, or any other form converted whole.
pub enum Local<'py> {
    /// An (N, 6) float32 array, in numpy's memory.
    Rows(PyReadonlyArrayDyn<'py, f32>),
    /// Validated segments in the archive's local coordinates.
    Converted(Vec<LocalSegment>),
}

impl<'py> Local<'py> {
    /// The batch of `forms` for `archive`; a ray or a segment of another form
    /// that is not finite or out of range is a `ValueError` naming it.
    pub fn of(forms: &Forms<'py>, archive: &Archive) -> PyResult<Self> {
        let index = archive.index();
        match forms {
            Forms {
                segments: Some(segments),
                p0: None,
                p1: None,
                org: None,
                dir: None,
                tnear: None,
                tfar: None,
            } => Ok(Self::Rows(table::<6>(segments, "segments")?)),
            _ => Ok(Self::Converted(
                forms
                    .request()?
                    .to_local(index.origin, &index.local_bounds)
                    .map_err(errors::value)?,
            )),
        }
    }

    /// Segments in the batch.
    pub fn len(&self) -> usize {
        match self {
            Self::Rows(array) => array.shape()[0],
            Self::Converted(segments) => segments.len(),
        }
    }

    /// Segments `range` validated and local, converted into `buffer` when
    /// they are rows; a row that is not finite or out of range is a
    /// `ValueError` naming it.
    pub fn piece<'a>(
        &'a self,
        range: std::ops::Range<usize>,
        archive: &Archive,
        buffer: &'a mut Vec<LocalSegment>,
    ) -> PyResult<&'a [LocalSegment]> {
        let array = match self {
            Self::Converted(segments) => return Ok(&segments[range]),
            Self::Rows(array) => array,
        };
        let (rows, _) = contiguous(array)?.as_chunks::<6>();
        let origin = archive.index().origin;
        buffer.clear();
        buffer.reserve(range.len());
        for (index, &row) in rows[range.clone()].iter().enumerate() {
            // `to_local` is inlined across the crate boundary: a call per
            // row would cost more than its arithmetic.
            match Segment::from_array(row).to_local(origin) {
                Ok(segment) => buffer.push(segment),
                Err(error) => {
                    let index = range.start + index;
                    return Err(errors::value(WireError::Record { index, error }));
                }
            }
        }
        Ok(buffer)
    }
}

/// The batch as a binary body (`proto/wire.md`) and its record layout.
pub fn body(request: &SegmentsRequest) -> (Layout, Vec<u8>) {
    match request.rays.is_empty() {
        true => {
            let segments: Vec<Segment> = request
                .segments
                .iter()
                .map(|&s| Segment::from_array(s))
                .collect();
            (Layout::Segments, encode_segments(&segments))
        }
        false => (Layout::Rays, encode_rays(&request.rays)),
    }
}

/// The options of a segment method, checked.
pub fn options(variant_name: &str, tolerance: f64) -> PyResult<QueryOptions> {
    Ok(QueryOptions {
        variant: json::named(variant_name, "variant", "\"traced\" or \"midpoint\"")?,
        endpoint_tolerance: check_tolerance(tolerance).map_err(errors::value)?,
    })
}
