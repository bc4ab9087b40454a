//! The wire contract of segment and pencil batches (`proto/wire.md`): every
//! record, request and reply, defined once and spoken by both the server
//! (`server::queries`) and the client.
//!
//! Binary bodies are bare arrays of fixed-size little-endian f32 records:
//! 24-byte segments, 32-byte Embree-style rays; replies are a bitmask of
//! occlusion bits or f32 visibilities. Decoding reads each record into a
//! fixed array, with no allocation per record.

use glam::{DVec3, Vec3};
use serde::{Deserialize, Serialize, Serializer};

use crate::query::pencil::{PencilAnswer, PencilError, PencilQuery};
use crate::query::{Answers, ClassCounts, LocalSegment, Mode, QueryError, Segment, Variant};
use crate::scene::Bounds;

/// Bytes per segment record: `p0.x p0.y p0.z p1.x p1.y p1.z` (files and
/// HTTP bodies alike).
pub const SEGMENT_BYTES: usize = 4 * 6;

/// Bytes per Embree-style ray record: origin xyz, tnear, direction xyz, tfar.
pub const RAY_BYTES: usize = 4 * 8;

/// A JSON number beyond f32's range: the server reads it as +∞ (JSON has no infinity).
const JSON_INFINITY: f64 = 1e39;

/// Bytes that are not what the wire promises.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    /// A body that is not whole records.
    #[error("{bytes} bytes of {}: not a whole number of {}-byte records", layout.name(), layout.record_bytes())]
    Length {
        /// Its length.
        bytes: usize,
        /// The record type expected.
        layout: Layout,
    },
    /// Record `index` (counted from 0 over the whole batch) is not a usable query.
    #[error("segment {index}: {error}")]
    Record {
        /// Its position in the batch.
        index: usize,
        /// Why it is refused.
        error: QueryError,
    },
    /// A bitmask reply of the wrong length.
    #[error("a bitmask of {bytes} bytes for {n} queries")]
    Bitmask {
        /// Its length.
        bytes: usize,
        /// Queries in the batch.
        n: usize,
    },
    /// A visibility reply of the wrong length.
    #[error("{bytes} bytes of visibilities for {n} queries")]
    Visibilities {
        /// Its length.
        bytes: usize,
        /// Queries in the batch.
        n: usize,
    },
}

/// The record type of a binary body.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// 24-byte segment records ([`SEGMENT_BYTES`]).
    Segments,
    /// 32-byte ray records ([`RAY_BYTES`]).
    Rays,
}

impl Layout {
    /// The name on the wire (the `layout` parameter).
    pub fn name(self) -> &'static str {
        match self {
            Self::Segments => "segments",
            Self::Rays => "rays",
        }
    }

    /// Bytes per record.
    pub fn record_bytes(self) -> usize {
        match self {
            Self::Segments => SEGMENT_BYTES,
            Self::Rays => RAY_BYTES,
        }
    }
}

/// An Embree-style ray; an infinite `tfar` ends beyond the scene's bounds (and needs a non-zero direction).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct Ray {
    /// World-space origin.
    pub origin: [f32; 3],
    /// Direction; its length scales `tnear` and `tfar`.
    pub direction: [f32; 3],
    /// Start parameter along the direction (default 0).
    #[serde(default)]
    pub tnear: f32,
    /// End parameter; +∞ runs past the scene.
    #[serde(serialize_with = "far_as_json")]
    pub tfar: f32,
}

/// JSON cannot say ∞: an infinite `tfar` goes out as a number beyond f32's range.
fn far_as_json<S: Serializer>(tfar: &f32, s: S) -> Result<S::Ok, S::Error> {
    match tfar.is_finite() {
        true => s.serialize_f32(*tfar),
        false => s.serialize_f64(JSON_INFINITY.copysign(f64::from(*tfar))),
    }
}

impl Ray {
    /// From a binary record: Embree's `RTCRay` order.
    fn from_record([ox, oy, oz, tnear, dx, dy, dz, tfar]: [f32; 8]) -> Self {
        Self {
            origin: [ox, oy, oz],
            tnear,
            direction: [dx, dy, dz],
            tfar,
        }
    }

    fn to_record(self) -> [f32; 8] {
        let ([ox, oy, oz], [dx, dy, dz]) = (self.origin, self.direction);
        [ox, oy, oz, self.tnear, dx, dy, dz, self.tfar]
    }

    /// Validate and move to local coordinates. A ray ends at origin +
    /// tfar·direction; an infinite `tfar` ends beyond `bounds` (local),
    /// farther than the query's own cut, so the cut and not an endpoint trim
    /// decides, along its normalized direction (so it needs one).
    pub fn to_local(&self, origin: DVec3, bounds: &Bounds) -> Result<LocalSegment, QueryError> {
        let (o, d) = (
            Vec3::from_array(self.origin),
            Vec3::from_array(self.direction),
        );
        if self.tfar != f32::INFINITY {
            return Segment::new(o + d * self.tnear, o + d * self.tfar).to_local(origin);
        }
        let start = Segment::new(o + d * self.tnear, d).to_local(origin)?;
        let direction = d.as_dvec3().normalize_or_zero();
        if direction == DVec3::ZERO {
            return Err(QueryError::NoDirection(d));
        }
        let reach = 2.0 * bounds.diagonal();
        Ok(LocalSegment {
            p0: start.p0,
            p1: start.p0 + direction * (start.p0.length() + reach),
        })
    }
}

/// Options of a segment batch (JSON fields or binary query parameters).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema, utoipa::IntoParams))]
#[cfg_attr(feature = "server", into_params(parameter_in = Query))]
pub struct SegmentOptions {
    /// Answer with visibilities over the interpolated directions.
    #[serde(default)]
    pub interpolate: bool,
    /// Answer with the exact reference instead.
    #[serde(default)]
    pub exact: bool,
    /// The query variant (default: traced).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<Variant>,
    /// Endpoint tolerance in voxel edges, a finite number ≥ 0 (default 3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
    /// Binary bodies: `segments` (24-byte records, the default) or `rays` (32-byte records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<Layout>,
    /// Classify each segment from the archive's proof layers and answer the
    /// unsure ones by the best guess (`approximate`) or the exact reference
    /// (`certified`: every answer equals it); the class counts come back
    /// (JSON `classes`, binary `X-Qvis-Classes`). Absent: the columns alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<Mode>,
}

impl SegmentOptions {
    /// The query string of a binary batch.
    pub fn query_string(&self) -> String {
        let mut query = format!("interpolate={}&exact={}", self.interpolate, self.exact);
        if let Some(layout) = self.layout {
            query += &format!("&layout={}", layout.name());
        }
        if let Some(variant) = self.variant {
            query += &format!("&variant={}", variant.name());
        }
        if let Some(tolerance) = self.tolerance {
            query += &format!("&tolerance={tolerance}");
        }
        if let Some(mode) = self.mode {
            query += &format!("&mode={}", mode.name());
        }
        query
    }
}

/// A JSON segment batch.
#[derive(Debug, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SegmentsRequest {
    /// `[x0, y0, z0, x1, y1, z1]` per segment.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub segments: Vec<[f32; 6]>,
    /// Embree-style rays, answered like segments from origin + tnear·direction to origin + tfar·direction.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rays: Vec<Ray>,
    /// How to answer.
    #[serde(flatten)]
    pub options: SegmentOptions,
}

impl SegmentsRequest {
    /// A binary body of `options.layout` records (segments by default).
    pub fn decode(body: &[u8], options: SegmentOptions) -> Result<Self, WireError> {
        let mut request = Self {
            options,
            ..Self::default()
        };
        match options.layout.unwrap_or(Layout::Segments) {
            Layout::Segments => {
                request.segments = records(body, Layout::Segments)?.collect();
            }
            Layout::Rays => {
                request.rays = records(body, Layout::Rays)?.map(Ray::from_record).collect();
            }
        }
        Ok(request)
    }

    /// Queries in the batch.
    pub fn len(&self) -> usize {
        self.segments.len() + self.rays.len()
    }

    /// No query in the batch.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every query, validated and in local coordinates (`origin`, `bounds`):
    /// segments first, then rays.
    pub fn to_local(&self, origin: DVec3, bounds: &Bounds) -> Result<Vec<LocalSegment>, WireError> {
        let segments = self
            .segments
            .iter()
            .map(|&s| Segment::from_array(s).to_local(origin));
        let rays = self.rays.iter().map(|r| r.to_local(origin, bounds));
        // Allocated once: collecting `Result`s would grow the vector by doubling.
        let mut local = Vec::with_capacity(self.len());
        for (index, s) in segments.chain(rays).enumerate() {
            local.push(s.map_err(|error| WireError::Record { index, error })?);
        }
        Ok(local)
    }
}

/// The JSON answer to a segment batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SegmentsResponse {
    /// All-or-nothing answers.
    Occluded {
        /// Segment k is occluded.
        occluded: Vec<bool>,
        /// With a `mode`: how many segments the archive proved free
        /// (`free`, `free_but_ends`) or occluded, and how many were unsure.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        classes: Option<ClassCounts>,
    },
    /// Graded answers (`interpolate`).
    Visibility {
        /// Visibility of segment k, in [0, 1].
        visibility: Vec<f32>,
    },
}

impl SegmentsResponse {
    /// Visibilities with `interpolate`, occlusion bits otherwise.
    pub fn new(answers: Answers, interpolate: bool) -> Self {
        match interpolate {
            true => Self::Visibility {
                visibility: answers.into_visibility(),
            },
            false => Self::Occluded {
                occluded: answers.occluded,
                classes: answers.classes,
            },
        }
    }

    /// Answers in the batch.
    pub fn len(&self) -> usize {
        match self {
            Self::Occluded { occluded, .. } => occluded.len(),
            Self::Visibility { visibility } => visibility.len(),
        }
    }

    /// No answer in the batch.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The header that carries a binary answer's [`ClassCounts`] in a mode.
pub const CLASSES_HEADER: &str = "x-qvis-classes";

/// `free=N, free_but_ends=N, occluded=N, unsure=N`: the value of [`CLASSES_HEADER`].
pub fn classes_header(c: &ClassCounts) -> String {
    format!(
        "free={}, free_but_ends={}, occluded={}, unsure={}",
        c.free, c.free_but_ends, c.occluded, c.unsure
    )
}

/// The counts of a [`CLASSES_HEADER`] value, if well formed.
pub fn parse_classes_header(value: &str) -> Option<ClassCounts> {
    let mut counts = ClassCounts::default();
    for field in value.split(',') {
        let (name, n) = field.trim().split_once('=')?;
        let n: u64 = n.parse().ok()?;
        *match name {
            "free" => &mut counts.free,
            "free_but_ends" => &mut counts.free_but_ends,
            "occluded" => &mut counts.occluded,
            "unsure" => &mut counts.unsure,
            _ => return None,
        } = n;
    }
    Some(counts)
}

/// The binary answer to a segment batch: f32 visibilities with
/// `interpolate`, an occlusion bitmask otherwise.
pub fn encode_answers(answers: Answers, interpolate: bool) -> Vec<u8> {
    match interpolate {
        true => encode_f32s(&answers.into_visibility()),
        false => encode_bitmask(&answers.occluded),
    }
}

/// The records of `bytes`, each read into a fixed array.
fn records<const N: usize>(
    bytes: &[u8],
    layout: Layout,
) -> Result<impl Iterator<Item = [f32; N]> + '_, WireError> {
    if !bytes.len().is_multiple_of(4 * N) {
        return Err(WireError::Length {
            bytes: bytes.len(),
            layout,
        });
    }
    Ok(bytes.chunks_exact(4 * N).map(|r| {
        std::array::from_fn(|k| {
            f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]])
        })
    }))
}

fn encode<const N: usize>(records: impl ExactSizeIterator<Item = [f32; N]>) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(4 * N * records.len());
    for record in records {
        bytes.extend(record.iter().flat_map(|v| v.to_le_bytes()));
    }
    bytes
}

/// Segments from 24-byte records (a segment file or body).
pub fn decode_segments(bytes: &[u8]) -> Result<Vec<Segment>, WireError> {
    Ok(records(bytes, Layout::Segments)?
        .map(Segment::from_array)
        .collect())
}

/// Segments as 24-byte records.
pub fn encode_segments(segments: &[Segment]) -> Vec<u8> {
    encode(segments.iter().map(Segment::to_array))
}

/// Rays as 32-byte records.
pub fn encode_rays(rays: &[Ray]) -> Vec<u8> {
    encode(rays.iter().map(|r| r.to_record()))
}

/// One bit per query, LSB first: bit k % 8 of byte k / 8, 1 = occluded.
pub fn encode_bitmask(occluded: &[bool]) -> Vec<u8> {
    let mut mask = vec![0u8; occluded.len().div_ceil(8)];
    for (n, _) in occluded.iter().enumerate().filter(|(_, o)| **o) {
        mask[n / 8] |= 1 << (n % 8);
    }
    mask
}

/// The bits of [`encode_bitmask`] for `n` queries.
pub fn decode_bitmask(bytes: &[u8], n: usize) -> Result<Vec<bool>, WireError> {
    if bytes.len() != n.div_ceil(8) {
        return Err(WireError::Bitmask {
            bytes: bytes.len(),
            n,
        });
    }
    Ok((0..n).map(|k| bytes[k / 8] >> (k % 8) & 1 == 1).collect())
}

/// Little-endian f32s, one per query.
pub fn encode_f32s(values: &[f32]) -> Vec<u8> {
    encode(values.iter().map(|&v| [v]))
}

/// The values of [`encode_f32s`] for `n` queries.
pub fn decode_f32s(bytes: &[u8], n: usize) -> Result<Vec<f32>, WireError> {
    if bytes.len() != 4 * n {
        return Err(WireError::Visibilities {
            bytes: bytes.len(),
            n,
        });
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// A JSON pencil batch.
#[derive(Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PencilsRequest {
    /// The pencils, answered in order.
    pub pencils: Vec<PencilQuery>,
    /// Answer with the exact reference (same samples) instead; a pencil in a
    /// mode or by coarse rays is then refused (400): what they report
    /// would be dropped.
    #[serde(default)]
    pub exact: bool,
    /// Endpoint tolerance in voxel edges, a finite number ≥ 0 (default 3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
}

/// The answers of a pencil batch, in order.
#[derive(Debug, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct PencilsResponse {
    /// Per pencil, its answer or why it was refused.
    pub answers: Vec<PencilOutcome>,
}

/// One pencil's answer, or why it was refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(untagged)]
pub enum PencilOutcome {
    /// The pencil's answer.
    Answer(PencilAnswer),
    /// The pencil was refused; the others are still answered.
    Refused {
        /// Why.
        error: String,
    },
}

impl From<Result<PencilAnswer, PencilError>> for PencilOutcome {
    fn from(answer: Result<PencilAnswer, PencilError>) -> Self {
        match answer {
            Ok(answer) => Self::Answer(answer),
            Err(e) => Self::Refused {
                error: e.to_string(),
            },
        }
    }
}

impl PencilOutcome {
    /// The answer, or the reason it was refused.
    pub fn into_result(self) -> Result<PencilAnswer, String> {
        match self {
            Self::Answer(answer) => Ok(answer),
            Self::Refused { error } => Err(error),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bitmasks_are_lsb_first() {
        let bits = [true, false, true, false, false, false, false, false, true];
        assert_eq!(encode_bitmask(&bits), [0b0000_0101, 0b1]);
        assert_eq!(decode_bitmask(&[0b0000_0101, 0b1], 9).unwrap(), bits);
        assert!(decode_bitmask(&[0], 9).is_err());
    }

    #[test]
    fn rays_travel_as_32_byte_records() {
        let ray = Ray {
            origin: [1.0, 2.0, 3.0],
            direction: [0.0, 1.0, 0.0],
            tnear: 0.5,
            tfar: f32::INFINITY,
        };
        let bytes = encode_rays(&[ray]);
        assert_eq!(bytes.len(), RAY_BYTES);
        assert_eq!(f32::from_le_bytes(bytes[12..16].try_into().unwrap()), 0.5);
        assert_eq!(
            f32::from_le_bytes(bytes[28..32].try_into().unwrap()),
            f32::INFINITY
        );
        let options = SegmentOptions {
            layout: Some(Layout::Rays),
            ..SegmentOptions::default()
        };
        assert_eq!(
            SegmentsRequest::decode(&bytes, options).unwrap().rays,
            [ray]
        );
        let json = serde_json::to_value(ray).unwrap();
        assert_eq!(json["tfar"], serde_json::json!(1e39));
        let back: Ray = serde_json::from_value(json).unwrap();
        assert_eq!(back, ray);
    }

    #[test]
    fn segments_round_trip_and_lengths_are_checked() {
        let segments = [
            Segment::new(Vec3::new(1.0, -2.0, 3.5), Vec3::new(0.0, 1e-30, -0.0)),
            Segment::new(Vec3::splat(f32::MAX), Vec3::splat(f32::NAN)),
        ];
        let bytes = encode_segments(&segments);
        assert_eq!(bytes.len(), 2 * SEGMENT_BYTES);
        let back = decode_segments(&bytes).unwrap();
        let bits = |s: &[Segment]| -> Vec<u32> {
            s.iter()
                .flat_map(|s| s.to_array().map(f32::to_bits))
                .collect()
        };
        assert_eq!(bits(&back), bits(&segments));
        assert_eq!(
            decode_segments(&bytes[1..]).unwrap_err().to_string(),
            "47 bytes of segments: not a whole number of 24-byte records"
        );
        let rays = SegmentOptions {
            layout: Some(Layout::Rays),
            ..SegmentOptions::default()
        };
        assert_eq!(
            SegmentsRequest::decode(&[0; 33], rays)
                .unwrap_err()
                .to_string(),
            "33 bytes of rays: not a whole number of 32-byte records"
        );
    }

    #[test]
    fn visibilities_are_little_endian_f32() {
        let values = [0.0, 0.25, 1.0];
        assert_eq!(decode_f32s(&encode_f32s(&values), 3).unwrap(), values);
        assert!(decode_f32s(&[0; 8], 3).is_err());
    }
}
